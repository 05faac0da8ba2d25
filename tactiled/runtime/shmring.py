"""A single-producer, single-consumer ring of variable-length records in shared memory.

The real-time loop is the only writer: ``put`` copies a record in and never waits, never
locks and never fails — when the ring is full the oldest records are overwritten, and the
reader counts what it lost. The companion process is the only reader.

Layout (all integers little-endian u64 in the header, positions are byte counts since the
ring was created, so they only grow; the physical offset is ``pos % capacity``)::

    header: head (end of the last complete record) | tail (start of the oldest record not
            yet overwritten) | records written | writer pid | user words (8)
    data:   records, each  u32 length | u32 kind | u64 seq | payload, padded to 8 bytes

A record never wraps: one that does not fit before the end of the buffer starts at its
beginning, and the gap is marked with a ``WRAP`` header (or is too short for one). The writer
moves ``tail`` past every record it is about to overwrite *before* writing, and publishes
``head`` *after*; a reader copies a record and then re-reads ``tail``: if the record was
overwritten meanwhile, the copy is discarded and counted as lost (a seqlock in spirit).
"""

from __future__ import annotations

import collections
import mmap
import os
import struct

Buffer = bytes | bytearray | memoryview  # 1-D, one byte per item

_HDR = struct.Struct("<QQQQ8Q")
_REC = struct.Struct("<IIQ")
_U64 = struct.Struct("<Q")
HEADER_BYTES = 128
REC_BYTES = _REC.size  # 16
WRAP = 0xFFFFFFFF  # kind of the filler record at the end of the buffer
USER_WORDS = 8
_HEAD, _TAIL, _COUNT, _PID = 0, 8, 16, 24
_USER = 32


def _pad8(n: int) -> int:
    return (n + 7) & ~7


class RingWriter:
    """The writer side: it creates the memory (an anonymous ``memfd``, so nothing is left
    behind in /dev/shm when the process is killed) and owns it for its whole life; each
    reader incarnation inherits ``fd``."""

    def __init__(self, capacity_bytes: int, name: str = "tactiled-ring"):
        if capacity_bytes % 8 or capacity_bytes < 4096:
            raise ValueError("capacity_bytes must be a multiple of 8 and at least 4096")
        self.capacity = capacity_bytes
        self.fd = os.memfd_create(name, os.MFD_CLOEXEC)
        os.ftruncate(self.fd, HEADER_BYTES + capacity_bytes)
        self._map = mmap.mmap(self.fd, HEADER_BYTES + capacity_bytes)
        self._buf = memoryview(self._map)
        self._data = self._buf[HEADER_BYTES:]
        self._head = 0
        self._tail = 0
        self._count = 0
        self._starts: collections.deque[int] = collections.deque()  # record start positions
        _HDR.pack_into(self._buf, 0, 0, 0, 0, 0, *([0] * USER_WORDS))
        self.max_payload = self.max_payload_for(capacity_bytes)

    @staticmethod
    def max_payload_for(capacity_bytes: int) -> int:
        return capacity_bytes // 4 - REC_BYTES

    def put(self, kind: int, payload: Buffer, *more: Buffer) -> bool:
        """Append one record of ``payload`` and then ``more`` (1-D byte buffers, copied into
        the ring as they are: a frame goes in without a joined copy); False (and nothing
        written) only when it is too large."""
        n = len(payload) + sum(len(b) for b in more)
        if n > self.max_payload:
            return False
        size = REC_BYTES + _pad8(n)
        cap = self.capacity
        pos = self._head
        off = pos % cap
        if off + size > cap:  # no wrap inside a record: fill the rest, start at 0
            gap = cap - off
            self._reclaim(pos + gap + size)
            if gap >= REC_BYTES:
                _REC.pack_into(self._data, off, gap - REC_BYTES, WRAP, 0)
            pos += gap
            off = 0
        else:
            self._reclaim(pos + size)
        self._count += 1
        at = off + REC_BYTES
        for chunk in (payload, *more):
            end = at + len(chunk)
            self._data[at:end] = chunk
            at = end
        _REC.pack_into(self._data, off, n, kind, self._count)
        self._starts.append(pos)
        self._head = pos + size
        _U64.pack_into(self._buf, _COUNT, self._count)
        _U64.pack_into(self._buf, _HEAD, self._head)  # published last: the record is complete
        return True

    def _reclaim(self, new_end: int) -> None:
        """Advance tail past every record that [head, new_end) will overwrite."""
        limit = new_end - self.capacity
        starts = self._starts
        moved = False
        while starts and starts[0] < limit:
            starts.popleft()
            moved = True
        if moved or self._tail < limit:
            self._tail = starts[0] if starts else max(self._head, limit)
            _U64.pack_into(self._buf, _TAIL, self._tail)

    def set_user(self, i: int, value: int) -> None:
        """A word the reader can poll (e.g. the loop's cycle count as a liveness sign)."""
        _U64.pack_into(self._buf, _USER + 8 * i, value & 0xFFFFFFFFFFFFFFFF)

    def close(self) -> None:
        self._data.release()
        self._buf.release()
        self._map.close()
        os.close(self.fd)


class RingReader:
    """The reader side, on the writer's inherited fd. Starts at the writer's current head (a
    restarted companion does not replay what its predecessor already handled)."""

    def __init__(self, fd: int):
        self._map = mmap.mmap(fd, os.fstat(fd).st_size)
        self._buf = memoryview(self._map)
        self.capacity = len(self._buf) - HEADER_BYTES
        self._data = self._buf[HEADER_BYTES:]
        self.pos = _U64.unpack_from(self._buf, _HEAD)[0]
        self.lost = 0  # records overwritten before they were read
        self._seq = _U64.unpack_from(self._buf, _COUNT)[0]

    def user(self, i: int) -> int:
        return _U64.unpack_from(self._buf, _USER + 8 * i)[0]

    def read(self, max_records: int = 1024) -> list[tuple[int, bytes]]:
        """Every complete record since the last read (at most ``max_records``)."""
        out: list[tuple[int, bytes]] = []
        cap = self.capacity
        head = _U64.unpack_from(self._buf, _HEAD)[0]
        while self.pos < head and len(out) < max_records:
            tail = _U64.unpack_from(self._buf, _TAIL)[0]
            if self.pos < tail:
                self.pos = tail  # lapped: resume at the oldest record still there
            off = self.pos % cap
            if cap - off < REC_BYTES:  # a gap too short for a WRAP header
                self.pos += cap - off
                continue
            n, kind, seq = _REC.unpack_from(self._data, off)
            if kind == WRAP:
                self.pos += cap - off
                continue
            payload = bytes(self._data[off + REC_BYTES : off + REC_BYTES + n])
            if _U64.unpack_from(self._buf, _TAIL)[0] > self.pos:
                continue  # overwritten while copying: the next pass resumes at tail
            if seq != self._seq + 1:
                self.lost += max(0, seq - self._seq - 1)
            self._seq = seq
            self.pos += REC_BYTES + _pad8(n)
            out.append((kind, payload))
        return out

    def close(self) -> None:
        self._data.release()
        self._buf.release()
        self._map.close()
