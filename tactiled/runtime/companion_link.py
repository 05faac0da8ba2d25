"""The loop process's side of the companion: start it, feed it, hear its requests, restart it.

The companion process (``tactiled.runtime.companion``) owns everything that is not real-time
work: the control socket, JSON encoding of replies and ``watch`` streams, recording writers
(PNG, csv, can.log). The loop thread reaches it only through calls that cannot block:

- ``publish_*``/``reply``: a record into a shared-memory ring (``shmring``; full → the oldest
  records are overwritten, and the companion counts them);
- ``take_requests``: non-blocking ``recv`` on a ``SOCK_SEQPACKET`` pair until it is empty;
- ``supervise``: ``waitpid(WNOHANG)``; a dead companion is started again (the listening
  socket, the rings and the loop are unaffected: clients that connect meanwhile wait in the
  listen backlog).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

from tactiled.config import Config
from tactiled.runtime import link as L
from tactiled.runtime.server import bind_control_socket, remove_control_socket
from tactiled.runtime.shmring import RingWriter
from tactiled.types import Event, Frame, TactileReading

log = logging.getLogger("tactiled.daemon")

RESTART_BACKOFF_NS = (0, 200_000_000, 1_000_000_000)  # after a 1st, 2nd, 3rd+ death in a row
HEALTHY_NS = 10_000_000_000  # a companion alive this long resets the backoff


class CanTap:
    """A python-can listener on the servo bus (``CanIO.taps``) that queues the frames for the
    companion's can.log: the loop thread never touches a file."""

    def __init__(self) -> None:
        self.pending: list[tuple] = []

    def on_message_received(self, m: Any) -> None:
        self.pending.append(
            (
                round(m.timestamp * 1e9),
                m.arbitration_id,
                m.is_extended_id,
                m.is_remote_frame,
                m.is_error_frame,
                m.dlc,
                bytes(m.data),
                m.is_rx,
                m.channel,
            )
        )


def open_companion(
    cfg: Config,
    socket_path: Path,
    *,
    sources: dict[str, str],
    calibrations: dict[str, Any] | None = None,
    can_io: Any = None,
    debug_methods: bool = False,
) -> CompanionLink:
    """Bind the control socket, write what the companion reads at its start (the effective
    config, each sensor's calibration, which recordings carry) and start it. ``close()``
    undoes all of it."""
    listen, inode, socket_gid = bind_control_socket(socket_path, cfg.runtime.socket_group)
    boot_dir = Path(tempfile.mkdtemp(prefix=".tactiled-companion-", dir=socket_path.parent))
    try:
        config_file = boot_dir / "config.yaml"
        config_file.write_text(cfg.to_yaml())
        calibration_files = {}
        for finger, cal in (calibrations or {}).items():
            cal_path = boot_dir / f"calibration-{finger}.yaml"
            cal.save(cal_path)
            calibration_files[finger] = str(cal_path)
        boot = {
            "boot_dir": str(boot_dir),
            "config_file": str(config_file),
            "calibration_files": calibration_files,
            "sources": sources,
            "can_bus": can_io is not None,
            "socket_gid": socket_gid,
            "debug_methods": debug_methods,
            "log_level": logging.getLevelName(logging.getLogger().level).lower(),
            "cpus": sorted(os.sched_getaffinity(0)),  # before the loop pins itself
        }
        sensors = [(c.width_px, c.height_px, c.fps) for c in (cfg.camera.left, cfg.camera.right)]
        link = CompanionLink(
            boot, listen, can_io=can_io, frame_ring_bytes=L.frame_ring_bytes(sensors)
        )
        link._cleanup = lambda: (
            listen.close(),
            remove_control_socket(socket_path, inode),
            shutil.rmtree(boot_dir, ignore_errors=True),
        )
        return link
    except BaseException:
        listen.close()
        remove_control_socket(socket_path, inode)
        shutil.rmtree(boot_dir, ignore_errors=True)
        raise


class CompanionLink:
    def __init__(
        self,
        boot: dict[str, Any],
        listen_sock: socket.socket,
        *,
        frame_ring_bytes: int,
        can_io: Any = None,
        clock: Any = None,
    ):
        self.boot = dict(boot)
        self.listen_sock = listen_sock
        self.msgs = RingWriter(L.MSG_RING_BYTES, "tactiled-msgs")
        self.frames = RingWriter(frame_ring_bytes, "tactiled-frames")
        self.can_io = can_io
        self.clock = clock
        self.proc: subprocess.Popen | None = None
        self._sock: socket.socket | None = None  # the loop's end of the request pair
        self.watch_rate_hz = 0.0
        self.record_frames = False
        self._tap: CanTap | None = None
        self.starts = 0
        self.deaths = 0
        self._dead_in_row = 0
        self._started_ns = 0
        self._restart_at_ns: int | None = None
        self.dropped_requests = 0
        self._dir = Path(boot["boot_dir"])
        self._cleanup: Any = None
        self._closed = False

    # ------------------------------------------------------------------ process
    def start(self, now_ns: int) -> None:
        """Start (or restart) the companion; takes a few ms (vfork + exec)."""
        self._close_pair()
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        ours.setblocking(False)
        self._sock = ours
        fds = {
            "listen_fd": self.listen_sock.fileno(),
            "req_fd": theirs.fileno(),
            "msg_fd": self.msgs.fd,
            "frame_fd": self.frames.fd,
        }
        boot = {**self.boot, **fds, "loop_pid": os.getpid(), "incarnation": self.starts + 1}
        path = self._dir / "boot.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(boot))
        os.replace(tmp, path)
        for fd in fds.values():
            os.set_inheritable(fd, True)
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "tactiled.runtime.companion", str(path)],
                pass_fds=tuple(fds.values()),
                stdin=subprocess.DEVNULL,
                close_fds=True,
            )
        finally:
            theirs.close()
        self.starts += 1
        self._started_ns = now_ns
        self._restart_at_ns = None
        # What the companion asked for belongs to the one that died: a new one asks again.
        self.watch_rate_hz = 0.0
        self._set_recording(False, False)
        log.info("companion started (pid %d)", self.proc.pid)

    def supervise(self, now_ns: int) -> None:
        """Call about once a second from the loop: restart a companion that died."""
        if self.proc is None:
            return
        if self._restart_at_ns is None:
            rc = self.proc.poll()
            if rc is None:
                if now_ns - self._started_ns > HEALTHY_NS:
                    self._dead_in_row = 0
                return
            self.deaths += 1
            self._dead_in_row += 1
            delay = RESTART_BACKOFF_NS[min(self._dead_in_row - 1, len(RESTART_BACKOFF_NS) - 1)]
            log.error(
                "companion (pid %d) exited %s; the loop keeps controlling; restarting in %.1f s",
                self.proc.pid,
                rc,
                delay / 1e9,
            )
            self._restart_at_ns = now_ns + delay
            self._set_recording(False, False)
        if now_ns >= self._restart_at_ns:
            try:
                self.start(now_ns)
            except OSError as e:
                log.error("companion restart failed: %s; trying again", e)
                self._restart_at_ns = now_ns + RESTART_BACKOFF_NS[-1]

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def status(self) -> dict[str, Any]:
        return {
            "pid": self.proc.pid if self.proc is not None else None,
            "alive": self.alive,
            "starts": self.starts,
            "deaths": self.deaths,
            "dropped_requests": self.dropped_requests,
        }

    def shutdown(self, timeout_s: float = 1.5) -> None:
        """Tell the companion to finish (its recording drains) and wait for it, bounded;
        then remove the socket and the boot files. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self.proc is not None:
            # SIGTERM, not a ring message: a companion still starting has no reader yet.
            with contextlib.suppress(ProcessLookupError):
                self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                log.error("companion did not stop in %.1f s: killed", timeout_s)
                self.proc.kill()
                with contextlib.suppress(subprocess.TimeoutExpired):
                    self.proc.wait(timeout=1.0)
        self._set_recording(False, False)
        self._close_pair()
        self.msgs.close()
        self.frames.close()
        if self._cleanup is not None:
            self._cleanup()

    def _close_pair(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    # ------------------------------------------------------------------ companion → loop
    def take_requests(self, max_n: int) -> list[tuple[Any, str, dict[str, Any], str]]:
        """Requests waiting for the loop: (tag, method, params, who). Never blocks."""
        out: list[tuple[Any, str, dict[str, Any], str]] = []
        sock = self._sock
        if sock is None:
            return out
        for _ in range(max_n * 2):
            try:
                data = sock.recv(L.DGRAM_MAX)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if not data:
                break
            try:
                msg = L.loads(data)
                kind = msg[0]
            except (ValueError, EOFError, TypeError, IndexError):
                self.dropped_requests += 1
                continue
            if kind == "req":
                _, tag, method, params, who = msg
                out.append((tag, method, params, who))
                if len(out) >= max_n:
                    break
            elif kind == "watch":
                self.watch_rate_hz = float(msg[1])
            elif kind == "record":
                self._set_recording(bool(msg[1]), bool(msg[2]))
        return out

    def _set_recording(self, frames: bool, can_log: bool) -> None:
        self.record_frames = frames
        taps = getattr(self.can_io, "taps", None)
        if can_log and self._tap is None and taps is not None:
            self._tap = CanTap()
            taps.append(self._tap)
        elif not can_log and self._tap is not None:
            with contextlib.suppress(ValueError):
                taps.remove(self._tap)  # type: ignore[union-attr]
            self._tap = None

    # ------------------------------------------------------------------ loop → companion
    def reply(self, tag: Any, obj: dict[str, Any]) -> None:
        self.msgs.put(L.MSG_REPLY, L.dumps((tag, obj)))

    def publish_reading(self, finger: str, reading: TactileReading) -> None:
        self.msgs.put(L.MSG_READING, L.dumps(L.reading_tuple(finger, reading)))

    def publish_event(self, event: Event) -> None:
        self.msgs.put(L.MSG_EVENT, L.dumps(event.to_json()))

    def publish_state(self, state: dict[str, Any]) -> None:
        self.msgs.put(L.MSG_STATE, L.dumps(state))

    def publish_config(self, settings: dict[str, Any]) -> None:
        self.msgs.put(L.MSG_CONFIG, L.dumps(settings))

    def publish_frame(self, finger: str, frame: Frame) -> None:
        g = frame.gray
        h, w = g.shape[:2]
        hdr = L.FRAME_HDR.pack(L.FINGER_CODES.index(finger), frame.seq, frame.t_ns, h, w)
        # the pixels go into the ring as they are: no 300 kB copies for the allocator to churn
        self.frames.put(L.FRAME, hdr, memoryview(g.reshape(-1)))

    def flush_can(self) -> None:
        """The CAN frames of this wake-up, as one record."""
        tap = self._tap
        if tap is not None and tap.pending:
            self.msgs.put(L.MSG_CAN, L.dumps(tap.pending))
            tap.pending = []
