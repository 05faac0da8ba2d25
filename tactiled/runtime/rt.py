"""Real-time host options (``runtime.*``): each applied from config, each failing soft.

A host that does not permit an option (no CAP_SYS_NICE, no LimitRTPRIO, no
CAP_IPC_LOCK / LimitMEMLOCK) still runs the daemon; the log says what was and wasn't applied.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import functools
import gc
import logging
import os
import sys

from tactiled.config import RuntimeConfig

log = logging.getLogger("tactiled.rt")

MCL_CURRENT = 1
MCL_FUTURE = 2
MCL_ONFAULT = 4  # Linux ≥ 4.4
M_TRIM_THRESHOLD = -1  # mallopt parameters
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 1 << 20
GIL_SWITCH_S = 0.0001


@functools.cache
def _libc() -> ctypes.CDLL:
    """The C library, loaded once: `find_library` runs `ldconfig -p` each time it is called."""
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def _mlockall() -> str:
    """Lock what the process has touched, and all it touches from now on, in RAM.

    MCL_ONFAULT: pages already resident (all that start-up and the warm-up cycles touched) are
    locked now, the rest as they are first touched. Without it mlockall faults in and pins
    every mapped page: whole thread stacks and shared libraries the loop never runs (4x the
    memory on the twin). The C heap is then never trimmed, so memory freed in one cycle is
    reused in the next without faulting again. Blocks of 1 MiB and more are mapped and
    unmapped on their own: left to adapt, glibc's threshold follows the largest block freed
    at start-up (up to 32 MiB) and every rare large temporary would then stay in that
    never-trimmed heap for good (9 MB more in 20 s with a recording on the twin). Frames
    (300 kB) and the cycle's buffers stay in the heap.
    """
    libc = _libc()
    how = "applied (resident and future pages, locked as touched)"
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) != 0:
        if ctypes.get_errno() != errno.EINVAL:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))
        how = "applied (every mapped page: no MCL_ONFAULT on this kernel)"
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
            err = ctypes.get_errno()
            raise OSError(err, os.strerror(err))
    with contextlib.suppress(AttributeError):
        libc.mallopt(M_TRIM_THRESHOLD, 2**31 - 1)
        libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)
    return how


PR_SET_TIMERSLACK = 29
TIMER_SLACK_NS = 1


def _timer_slack(ns: int) -> bool:
    """The calling thread's timer slack (default 50 µs, which every timed wake-up adds)."""
    try:
        libc = _libc()
        return libc.prctl(PR_SET_TIMERSLACK, ns, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def apply_rt_options(rt: RuntimeConfig) -> dict[str, str]:
    """Apply affinity, SCHED_FIFO and mlockall to the calling (loop) thread / process.

    Returns ``{option: "applied ..." | "not applied: <reason>" | "off"}`` for status.
    gc freezing is separate (``freeze_gc``): it must run after start-up allocations.
    """
    result: dict[str, str] = {}
    # Deadlines are met by waking on time, not by spinning: no timer slack for the loop.
    result["timer_slack"] = f"{TIMER_SLACK_NS} ns" if _timer_slack(TIMER_SLACK_NS) else "default"
    if rt.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(rt.cpu_affinity))
            result["cpu_affinity"] = f"applied {sorted(rt.cpu_affinity)}"
            log.info("runtime.cpu_affinity: loop pinned to CPUs %s", sorted(rt.cpu_affinity))
        except (OSError, ValueError) as e:
            result["cpu_affinity"] = f"not applied: {e}"
            log.warning("runtime.cpu_affinity %s not applied: %s", rt.cpu_affinity, e)
    else:
        result["cpu_affinity"] = "off"
    if rt.sched_fifo_priority > 0:
        try:
            # pid 0 is the calling thread on Linux: only the loop thread becomes FIFO.
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt.sched_fifo_priority))
            result["sched_fifo"] = f"applied priority {rt.sched_fifo_priority}"
            # A FIFO loop thread waiting for the GIL would wait out another thread's whole
            # slice (5 ms by default): hand the GIL over within 0.1 ms instead.
            sys.setswitchinterval(GIL_SWITCH_S)
            log.info("runtime.sched_fifo_priority: loop runs SCHED_FIFO %d", rt.sched_fifo_priority)
        except OSError as e:
            result["sched_fifo"] = f"not applied: {e.strerror or e}"
            log.warning(
                "runtime.sched_fifo_priority=%d not applied: %s (needs CAP_SYS_NICE or "
                "LimitRTPRIO=%d); running SCHED_OTHER",
                rt.sched_fifo_priority,
                e.strerror or e,
                rt.sched_fifo_priority,
            )
    else:
        result["sched_fifo"] = "off"
    if rt.mlockall:
        try:
            result["mlockall"] = _mlockall()
            log.info("runtime.mlockall: %s", result["mlockall"])
        except OSError as e:
            result["mlockall"] = f"not applied: {e.strerror or e}"
            log.warning(
                "runtime.mlockall not applied: %s (needs CAP_IPC_LOCK or LimitMEMLOCK=infinity)",
                e.strerror or e,
            )
    else:
        result["mlockall"] = "off"
    return result


def trim_heap() -> None:
    """Give the C heap that start-up freed back to the OS (``malloc_trim``): building the
    parts allocates and frees tens of MB, which mlockall would otherwise pin."""
    with contextlib.suppress(OSError, AttributeError):  # not glibc: nothing to trim
        _libc().malloc_trim(0)


MADV_DONTNEED = 4
MADV_PAGEOUT = 21  # Linux ≥ 5.4
COMPILER_LIBRARY = "libllvmlite"  # numba's LLVM: one shared library of ~100 MB


def release_compiler_pages(smaps_path: str = "/proc/self/smaps") -> str:
    """Unlock LLVM's pages and drop them from the process once every kernel is compiled.

    The compiled kernels live in their own anonymous pages; LLVM itself (70–110 MB resident
    after loading or compiling the kernels) runs only to compile them, which happens before
    the loop starts. Its read-only mappings that hold only clean file pages are dropped
    (``MADV_DONTNEED``: a later touch reads them back from the page cache, even while another
    process maps the library); the rest (relocated data) is only offered to the kernel
    (``MADV_PAGEOUT``, which keeps what it cannot write back). Returns the status text; never
    raises.
    """
    if "llvmlite" not in sys.modules:
        return "not loaded"
    try:
        libc = _libc()
        libc.munlock.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
        libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
        before_kb = _rss_kb()
        for addr, size, clean in _library_mappings(smaps_path, COMPILER_LIBRARY):
            libc.munlock(addr, size)  # fails harmlessly where nothing was locked
            libc.madvise(addr, size, MADV_DONTNEED if clean else MADV_PAGEOUT)
        freed_mb = max(0, before_kb - _rss_kb()) / 1024
    except (OSError, AttributeError, ValueError) as e:
        return f"kept: {e}"
    log.info("runtime: JIT compiler pages released (%.0f MB)", freed_mb)
    return f"released ({freed_mb:.0f} MB of LLVM's pages dropped after the kernels were loaded)"


def _library_mappings(smaps_path: str, library: str) -> list[tuple[int, int, bool]]:
    """(address, size, clean) of each mapping of `library`: clean when it is not writable and
    holds no private dirty or anonymous page (so dropping its pages loses nothing)."""
    out: list[tuple[int, int, bool]] = []
    current: list | None = None
    with open(smaps_path) as f:
        for line in f:
            fields = line.split()
            if not fields:
                continue
            if "-" in fields[0] and len(fields) >= 5 and ":" not in fields[0]:  # a mapping
                current = None
                if len(fields) > 5 and library in fields[5]:
                    lo, hi = (int(x, 16) for x in fields[0].split("-"))
                    current = [lo, hi - lo, "w" not in fields[1]]
                    out.append(current)  # type: ignore[arg-type]
            elif current is not None and fields[0] in ("Private_Dirty:", "Anonymous:"):
                current[2] = current[2] and int(fields[1]) == 0
    return [(a, n, bool(c)) for a, n, c in out]


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def freeze_gc(enabled: bool) -> str:
    """After start-up: move every live object to the permanent generation and stop automatic
    collection, so the loop never pauses for a full collection; ``collect_in_slack`` does the
    young-generation work when the loop has time."""
    if not enabled:
        return "off"
    gc.collect()
    gc.freeze()
    gc.disable()
    log.info(
        "runtime.gc_freeze: %d objects frozen; collection only in slack time", gc.get_freeze_count()
    )
    return f"applied ({gc.get_freeze_count()} objects frozen)"


class SlackCollector:
    """Garbage collection done by the loop in its slack time, generation by generation.

    With automatic collection off, the young generation is collected every cycle, the middle
    one every ``mid_every`` cycles and the old (unfrozen) one every ``old_every`` cycles, so
    reference cycles are still reclaimed, each collection bounded by what recent cycles
    allocated.
    """

    def __init__(self, enabled: bool, mid_every: int = 40, old_every: int = 2400):
        self.enabled = enabled
        self.mid_every = mid_every
        self.old_every = old_every
        self._n = 0

    def collect(self) -> None:
        if not self.enabled:
            return
        self._n += 1
        if self._n % self.old_every == 0:
            gc.collect(2)
        elif self._n % self.mid_every == 0:
            gc.collect(1)
        else:
            gc.collect(0)


def demote_current_thread() -> None:
    """Run the calling helper thread (socket, recording writers) under SCHED_OTHER.

    Threads inherit their creator's policy: without this, the JSON encoding and PNG writing
    of helper threads would run at the loop's FIFO priority and compete with it for a CPU.
    Lowering one's own policy is always permitted.
    """
    if os.sched_getscheduler(0) != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
