"""What the loop process and its companion say to each other (both sides import this).

Loop → companion: records in two shared-memory rings (``shmring``), written by the loop
without locks or waits — ``MSG_*`` records in the message ring, camera frames (only while a
recording wants them) in the frame ring. Payloads are ``marshal`` data: C-speed to encode in
the loop, and only plain values (dicts, lists, numbers, strings, bytes) cross.

Companion → loop: one datagram per message on a ``SOCK_SEQPACKET`` socket pair, which the
loop reads without blocking once per wake-up: ``("req", tag, method, params, who)``,
``("watch", rate_hz)``, ``("record", frames, can)``.
"""

from __future__ import annotations

import array
import marshal
import struct
from typing import Any

from tactiled.runtime.shmring import REC_BYTES

# message ring
MSG_REPLY = 1  # (tag, reply object)
MSG_READING = 2  # reading tuple (see reading_tuple)
MSG_EVENT = 3  # Event.to_json()
MSG_STATE = 4  # the loop's status dict, with "t_ns"
MSG_CAN = 5  # [(t_ns, arbitration_id, extended, remote, error, dlc, data, rx, channel)]
MSG_CONFIG = 6  # reloaded settings the companion applies: {"recording": {...}, ...}
# frame ring
FRAME = 10

FRAME_HDR = struct.Struct("<BxxxIqII")  # finger index, seq, t_ns, height, width
FINGER_CODES = ("left", "right")

MSG_RING_BYTES = 4 << 20
# The frame ring holds this long of every sensor's frames at its configured size and rate:
# over a hundred of the companion's drain periods (2 ms). A slow disk is the recorder's
# queue's to ride out (runtime/recorder.py, 4 s per sensor), not the ring's.
FRAME_RING_S = 0.25
FRAME_RING_MIN_FRAMES = 8  # and at least this many of the largest: a record is ≤ 1/4 ring
DGRAM_MAX = 65536


def frame_ring_bytes(sensors: list[tuple[int, int, float]]) -> int:
    """Frame-ring capacity for sensors of (width_px, height_px, fps): FRAME_RING_S of all
    their frames, at least FRAME_RING_MIN_FRAMES of the largest, in whole MiB."""
    record = [w * h + FRAME_HDR.size + REC_BYTES for w, h, _ in sensors]
    per_s = sum(n * fps for n, (_, _, fps) in zip(record, sensors, strict=True))
    need = max(per_s * FRAME_RING_S, FRAME_RING_MIN_FRAMES * max(record))
    return -(-int(need) // (1 << 20)) << 20


def dumps(obj: Any) -> bytes:
    """marshal, and where a value is not a core type (numpy scalars, enums) its plain form."""
    try:
        return marshal.dumps(obj)
    except ValueError:
        return marshal.dumps(plain(obj))


def plain(o: Any) -> Any:
    if o is None or isinstance(o, bool | int | float | str | bytes):
        return o
    if isinstance(o, dict):
        return {str(k): plain(v) for k, v in o.items()}
    if isinstance(o, list | tuple | set | frozenset):
        return [plain(v) for v in o]
    if hasattr(o, "tolist"):  # numpy arrays and scalars, without importing numpy here
        return plain(o.tolist())
    if hasattr(o, "value") and hasattr(o, "name"):  # enums
        return plain(o.value)
    return str(o)


def loads(data: bytes) -> Any:
    return marshal.loads(data)


def reading_tuple(finger: str, r: Any) -> tuple:
    """One TactileReading as plain values (per-element arrays as float64 bytes)."""
    return (
        finger,
        int(r.seq),
        int(r.t_ns),
        float(r.fmax_n),
        float(r.ftotal_n),
        float(r.x_g_mm),
        float(r.y_g_mm),
        r.health.rejected,
        r.fn_n.astype("<f8", copy=False).tobytes(),
        r.ft_n.astype("<f8", copy=False).tobytes(),
    )


def _floats(data: bytes) -> list[float]:
    a = array.array("d")
    a.frombytes(data)
    return a.tolist()


def reading_object(t: tuple, t_ns: int) -> dict[str, Any]:
    """A ``watch`` stream object for one fingertip's reading (from ``reading_tuple``)."""
    finger, seq, frame_t_ns, fmax, ftotal, xg, yg, rejected, fn, ft = t
    ft_n = _floats(ft)
    return {
        "class": "reading",
        "t_ns": t_ns,
        "finger": finger,
        "seq": seq,
        "frame_t_ns": frame_t_ns,
        "fmax_n": round(fmax, 4),
        "ftotal_n": round(ftotal, 4),
        "x_g_mm": round(xg, 5),
        "y_g_mm": round(yg, 5),
        "fn_n": [round(v, 3) for v in _floats(fn)],
        "ft_n": [[round(ft_n[2 * i], 4), round(ft_n[2 * i + 1], 4)] for i in range(len(ft_n) // 2)],
        "rejected": rejected,
    }
