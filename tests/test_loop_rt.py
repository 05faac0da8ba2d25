"""Real-time options fail soft with a clear reason (runtime.*), and the slack collector."""

from __future__ import annotations

import gc
import os
import subprocess
import sys

import pytest

from tactiled.config import RuntimeConfig
from tactiled.runtime.rt import SlackCollector, apply_rt_options


def test_options_off_by_default():
    r = apply_rt_options(RuntimeConfig())
    # the loop thread's timer slack is always taken down: it costs nothing and every
    # timed wake-up would otherwise land up to 50 µs late
    assert r == {
        "timer_slack": "1 ns",
        "cpu_affinity": "off",
        "sched_fifo": "off",
        "mlockall": "off",
    }


def test_impossible_affinity_is_reported_not_raised(caplog):
    before = os.sched_getaffinity(0)
    r = apply_rt_options(RuntimeConfig(cpu_affinity=[4095]))
    assert r["cpu_affinity"].startswith("not applied")
    assert os.sched_getaffinity(0) == before
    assert "runtime.cpu_affinity" in caplog.text


def test_affinity_applies_to_the_calling_thread():
    before = os.sched_getaffinity(0)
    cpu = min(before)
    try:
        r = apply_rt_options(RuntimeConfig(cpu_affinity=[cpu]))
        assert r["cpu_affinity"] == f"applied [{cpu}]"
        assert os.sched_getaffinity(0) == {cpu}
    finally:
        os.sched_setaffinity(0, before)


def test_sched_fifo_applied_or_explained():
    interval = sys.getswitchinterval()
    r = apply_rt_options(RuntimeConfig(sched_fifo_priority=1))
    try:
        if r["sched_fifo"].startswith("applied"):
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
        else:
            assert r["sched_fifo"].startswith("not applied: ")
            assert os.sched_getscheduler(0) == os.SCHED_OTHER
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        sys.setswitchinterval(interval)


def test_slack_collector_collects_each_generation_on_its_schedule():
    seen = []

    def cb(phase, info):
        if phase == "start":
            seen.append(info["generation"])

    gc.callbacks.append(cb)
    enabled = gc.isenabled()
    gc.disable()  # only the collector's own collections, none of the interpreter's
    try:
        c = SlackCollector(True, mid_every=4, old_every=8)
        for _ in range(8):
            c.collect()
        SlackCollector(False).collect()
    finally:
        gc.callbacks.remove(cb)
        if enabled:
            gc.enable()
    assert seen == [0, 0, 0, 1, 0, 0, 0, 2]


def test_a_companion_started_by_the_fifo_loop_runs_sched_other(tmp_path):
    import pytest

    from tactiled.config import Config
    from tactiled.runtime.companion_link import open_companion
    from tests.helpers import wait_for

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        pytest.skip("SCHED_FIFO not permitted here")
    link = open_companion(Config(), tmp_path / "c.sock", sources={})
    try:
        link.start(0)  # started by a FIFO thread, as a restart in the daemon is
        pid = link.proc.pid
        wait_for(lambda: os.sched_getscheduler(pid) == os.SCHED_OTHER, what="companion demoted")
        assert os.sched_getscheduler(0) == os.SCHED_FIFO  # the loop thread keeps its policy
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        link.shutdown()


RELEASE_SCRIPT = """
import numpy as np
from tactiled.imaging import kernels
from tactiled.runtime.rt import release_compiler_pages


def llvm_kb():
    kb, cur = 0, ""
    for line in open("/proc/self/smaps"):
        if line[:1] in "0123456789abcdef" and "-" in line.split()[0]:
            cur = line
        elif line.startswith("Rss:") and "libllvmlite" in cur:
            kb += int(line.split()[1])
    return kb


kernels.warm()
flat = np.arange(200, dtype=np.uint8)
before = llvm_kb(), kernels.get("background")(flat, np.arange(0, 200, 7), 190)
status = release_compiler_pages()
after = llvm_kb(), kernels.get("background")(flat, np.arange(0, 200, 7), 190)
print(before[0], after[0], before[1] == after[1], status)
"""


def test_compiler_pages_are_released_and_the_kernels_still_run():
    """After the kernels are loaded, LLVM's pages leave the process; the compiled kernels
    stay. Also while another process maps the same library (a test run, `tactiled sim`):
    its shared pages are dropped from this process all the same."""
    sharer = subprocess.Popen(
        [sys.executable, "-c", "from tactiled.imaging import kernels; kernels.warm(); "
         "print(flush=True); import sys; sys.stdin.read()"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert sharer.stdout is not None
        sharer.stdout.readline()  # LLVM mapped and touched there
        out = subprocess.run(
            [sys.executable, "-c", RELEASE_SCRIPT], capture_output=True, text=True, check=True
        ).stdout.split(maxsplit=3)
    finally:
        sharer.kill()
        sharer.wait()
    before_kb, after_kb, same, status = int(out[0]), int(out[1]), out[2], out[3]
    assert before_kb > 20_000, before_kb  # LLVM was loaded (tens of MB resident)
    assert after_kb < before_kb / 4, (before_kb, after_kb, status)
    assert same == "True"
    assert status.startswith("released ("), status


def test_compiler_pages_not_loaded_is_reported():
    out = subprocess.run(
        [sys.executable, "-c", "from tactiled.runtime.rt import release_compiler_pages as r; "
         "print(r())"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    assert out == "not loaded"


HEAP_SCRIPT = """
import ctypes
from tactiled.config import RuntimeConfig
from tactiled.runtime.rt import apply_rt_options

libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = [ctypes.c_void_p]


def rss_kb():
    return int(open("/proc/self/status").read().split("VmRSS:")[1].split()[0])


def touched(n):
    p = libc.malloc(n)
    ctypes.memset(p, 1, n)
    return p


libc.free(touched(24 << 20))  # start-up frees a large block: glibc's threshold follows it
status = apply_rt_options(RuntimeConfig(mlockall=True))["mlockall"]
base = rss_kb()
libc.free(touched(4 << 20))  # a rare large temporary of the loop
print(status.startswith("applied"), rss_kb() - base)
"""


def test_a_large_block_freed_under_mlockall_leaves_the_loop():
    """With mlockall the heap is never trimmed (no re-faulting in the cycle), so a large
    block must not land there: it is mapped on its own and returned when freed."""
    out = subprocess.run(
        [sys.executable, "-c", HEAP_SCRIPT], capture_output=True, text=True, check=True
    ).stdout.split()
    if out[0] != "True":
        pytest.skip("mlockall not permitted here")
    assert int(out[1]) < 1024, f"{out[1]} kB of a freed 4 MiB block stayed resident"
