"""The loop → companion ring (tactiled/runtime/shmring.py): what goes in comes out once, in
order; a lapped reader counts what it lost; a frame goes in as header + pixels unjoined."""

from __future__ import annotations

import numpy as np
import pytest

from tactiled.runtime import link as L
from tactiled.runtime.shmring import REC_BYTES, RingReader, RingWriter


@pytest.fixture
def ring():
    w = RingWriter(64 * 1024, "test-ring")
    r = RingReader(w.fd)
    yield w, r
    r.close()
    w.close()


def test_records_come_out_once_and_in_order_across_wraps(ring):
    w, r = ring
    sent = []
    for i in range(2000):  # ~40 passes over the buffer, with wraps at varied offsets
        payload = bytes([i % 251]) * (1 + (i * 37) % 300)
        assert w.put(7, payload)
        sent.append(payload)
        if i % 5 == 4:
            got = r.read()
            assert [k for k, _ in got] == [7] * len(got)
            assert [p for _, p in got] == sent
            sent.clear()
    assert r.lost == 0


def test_a_lapped_reader_counts_the_records_it_lost(ring):
    w, r = ring
    record = 1000
    n = 3 * w.capacity // (record + REC_BYTES)  # three buffers' worth, nothing read
    for i in range(n):
        w.put(1, i.to_bytes(4, "little") * (record // 4))
    got = r.read()
    firsts = [int.from_bytes(p[:4], "little") for _, p in got]
    assert firsts == list(range(n - len(got), n))  # the newest survive, in order
    assert r.lost == n - len(got) > 0


def test_a_frame_goes_in_as_header_and_pixels(ring):
    w, r = ring
    gray = np.arange(60 * 80, dtype=np.uint32).astype(np.uint8).reshape(60, 80)
    hdr = L.FRAME_HDR.pack(1, 42, 123_456_789, *gray.shape)
    assert w.put(L.FRAME, hdr, memoryview(gray.reshape(-1)))
    [(kind, payload)] = r.read()
    assert kind == L.FRAME
    idx, seq, t_ns, h, width = L.FRAME_HDR.unpack_from(payload)
    assert (idx, seq, t_ns, h, width) == (1, 42, 123_456_789, 60, 80)
    back = np.frombuffer(payload, np.uint8, h * width, L.FRAME_HDR.size).reshape(h, width)
    np.testing.assert_array_equal(back, gray)


def test_a_record_too_large_is_refused_whole(ring):
    w, r = ring
    assert not w.put(2, b"x" * 8, b"y" * w.max_payload)
    assert w.put(2, b"ok")
    assert r.read() == [(2, b"ok")]


def test_the_frame_ring_holds_a_quarter_second_of_the_configured_cameras():
    paper = (640, 480, 60.0)
    cap = L.frame_ring_bytes([paper, paper])
    record = 640 * 480 + L.FRAME_HDR.size + REC_BYTES
    assert cap % (1 << 20) == 0
    assert 2 * 60 * L.FRAME_RING_S * record <= cap < 2 * 60 * L.FRAME_RING_S * record + (1 << 20)
    # a large frame still fits (a record may take a quarter of the ring), slow cameras too
    big = L.frame_ring_bytes([(4096, 4096, 1.0), (4096, 4096, 1.0)])
    assert RingWriter.max_payload_for(big) >= 4096 * 4096 + L.FRAME_HDR.size
