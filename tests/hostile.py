"""Shared pieces of the hostile-input tests: run the CLI in-process and check the property
every boundary promises (issue 14): the exit code is a documented one and never 70, stderr
is at most one line, and the command ends within a time bound (a FIFO or a huge allocation
would otherwise hang or stall it).
"""

from __future__ import annotations

import contextlib
import gc
import io
import json
import os
import random
import re
import signal
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

from tactiled.cli import main
from tactiled.errors import Exit

# What a hostile input may end in: every documented code but a bug (70) and Ctrl-C (130).
ALLOWED = {int(c) for c in Exit} - {int(Exit.SOFTWARE), int(Exit.INTERRUPTED)}


class Hung(BaseException):
    """Raised by the alarm: a BaseException so the CLI's `except Exception` cannot eat it."""


@dataclass
class Outcome:
    code: int
    stderr: str
    seconds: float
    stdout: str = ""


def run_cli(argv: list[str], timeout_s: float = 30.0) -> Outcome:
    """`tactiled ARGV` in this process, stdin closed, stdout and stderr captured."""

    def _alarm(signum, frame):
        # What a later look needs: was this process computing (CPU ≈ wall: a slow path) or
        # starved (CPU ≪ wall: the host, or another thread holding the GIL), and where was it.
        cpu_s = time.process_time() - cpu0
        threads = sorted(t.name for t in threading.enumerate())
        said = out.getvalue().strip().splitlines()[-2:]
        raise Hung(
            f"tactiled {' '.join(argv)} still running after {timeout_s:g} s (process CPU "
            f"{cpu_s:.1f} s, load average {os.getloadavg()[0]:.1f}, threads {threads}, last "
            f"output {said})"
        )

    out, err = io.StringIO(), io.StringIO()
    cpu0 = time.process_time()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    # Libraries in C (libpng, OpenCV) write to file descriptor 2 itself: catch that too.
    native = tempfile.TemporaryFile()  # noqa: SIM115 - closed below, after fd 2 is back
    saved_fd = os.dup(2)
    os.dup2(native.fileno(), 2)
    t0 = time.perf_counter()
    try:
        with (
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
            open(os.devnull) as devnull,
            _stdin(devnull),
        ):
            code = main(argv)
            gc.collect()  # objects left behind that warn on collection warn now, on this stderr
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        os.dup2(saved_fd, 2)
        os.close(saved_fd)
    native.seek(0)
    stderr = err.getvalue() + native.read().decode("utf-8", "replace")
    native.close()
    return Outcome(int(code), stderr, time.perf_counter() - t0, out.getvalue())


@contextlib.contextmanager
def _stdin(f):
    import sys

    old, sys.stdin = sys.stdin, f
    try:
        yield
    finally:
        sys.stdin = old


def check(o: Outcome, what: str) -> None:
    """The property of every boundary."""
    assert o.code in ALLOWED, f"{what}: exit {o.code} is not allowed here: {o.stderr!r}"
    lines = o.stderr.splitlines()
    assert len(lines) <= 1, f"{what}: stderr is {len(lines)} lines: {o.stderr!r}"
    if o.code not in (Exit.OK, Exit.FAILURE):  # 1: the negative result is the report
        assert len(lines) == 1, f"{what}: exit {o.code} without a message"


@dataclass
class Tally:
    """Examples and exit codes seen per boundary (printed by `-s`, written to
    $TACTILED_FUZZ_REPORT as JSON lines when set)."""

    name: str
    codes: Counter = field(default_factory=Counter)

    def add(self, o: Outcome) -> None:
        self.codes[o.code] += 1

    def report(self) -> None:
        n = sum(self.codes.values())
        line = {"boundary": self.name, "examples": n, "codes": dict(sorted(self.codes.items()))}
        print(f"\nfuzz {self.name}: {n} examples, exit codes {line['codes']}")
        path = os.environ.get("TACTILED_FUZZ_REPORT")
        if path:
            with open(path, "a", encoding="utf-8") as f:
                f.write(json.dumps(line) + "\n")


# ----------------------------------------------------------------------------- mutations
HUGE_INT = "9" * 5000  # beyond Python's 4300-digit int() limit
YAML_VALUES = [
    "-1",
    "0",
    "999",
    "1e300",
    "1.0e+308",
    "-1.0e+308",
    "1e308",
    "1.0e+999",
    ".nan",
    ".inf",
    "-.inf",
    "''",
    "[]",
    "{}",
    "null",
    "true",
    "x",
    "-0.0",
    "2147483648",
    "18446744073709551617",
    HUGE_INT,
    "[" * 300 + "]" * 300,
    "{a: {b: {c: 1}}}",
    "!!binary AAAA",
    "*nope",
    "&a [*a, *a]",
    "'\x00'",
    "2026-13-45",
    "0x7fffffff",
    "100000",
    "1e-300",
    "4097",
    "-100000",
]
CSV_VALUES = [
    "-1",
    "0",
    "999999999999",
    "1e300",
    "nan",
    "inf",
    "",
    "x",
    HUGE_INT,
    "-0",
    "1.5",
    "0x10",
    " 1",
    "1,2",
    '"',
    "\x00",
]
EDS_VALUES = [
    "$NODEID+banana",
    "0x",
    "-1",
    "99999999999999999999",
    "",
    "garbage",
    "0xFFFFFFFFFFFF",
    "$NODEID",
    "0x7",
    "7",
    "1e3",
    HUGE_INT,
    "0x6040",
    "$NODEID+0x180",
]
GARBAGE = [b"", b"\x00" * 64, bytes(range(256)), b"\xff\xfe\x00garbage", b"\x89PNG\r\n\x1a\n"]


def mutate_text(
    text: str, rnd: random.Random, sep: str, values: list[str], keep: str | None = None
) -> str:
    """One hostile change to a line-oriented text: a value replaced, a line dropped,
    duplicated or cut, or the file cut short. Lines matching `keep` are left alone."""
    lines = text.split("\n")
    kind = rnd.randrange(7)
    free = [j for j, line in enumerate(lines) if not (keep and re.search(keep, line))]
    i = rnd.choice(free)
    if kind <= 2:  # replace a value (the commonest: most bugs are in value handling)
        line = lines[i]
        m = re.match(rf"^(\s*[^{re.escape(sep)}]*{re.escape(sep)}\s*)(.*)$", line)
        v = rnd.choice(values)
        if m:
            if sep == ",":
                fields = line.split(",")
                fields[rnd.randrange(len(fields))] = v
                lines[i] = ",".join(fields)
            else:
                lines[i] = m.group(1) + v
        else:
            lines[i] = v
    elif kind == 3:
        del lines[i]
    elif kind == 4:
        lines.insert(i, lines[i])
    elif kind == 5:
        cut = rnd.randrange(len(text) + 1)
        return text[:cut]
    else:
        lines[i] = lines[i][: rnd.randrange(len(lines[i]) + 1)]
    return "\n".join(lines)


def mutate_bytes(data: bytes, rnd: random.Random) -> bytes:
    """A hostile binary file: garbage, cut short, bytes flipped, or a huge PNG header."""
    kind = rnd.randrange(5)
    if kind == 0:
        return rnd.choice(GARBAGE)
    if kind == 1:
        return data[: rnd.randrange(len(data) + 1)]
    if kind == 2:
        b = bytearray(data)
        for _ in range(rnd.randrange(1, 16)):
            b[rnd.randrange(len(b))] = rnd.randrange(256)
        return bytes(b)
    if kind == 3 and data[:8] == b"\x89PNG\r\n\x1a\n":  # IHDR claims 100000 x 100000
        return data[:16] + (100000).to_bytes(4, "big") * 2 + data[24:]
    return data + bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 64)))


def replace_with_special(path, rnd: random.Random) -> str:
    """Replace `path` with what a reader must not block on or misread: a FIFO (no writer:
    opening it blocks for ever), a directory, or a character device."""
    import shutil

    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
    kind = rnd.choice(("fifo", "directory", "device"))
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "directory":
        path.mkdir()
    else:
        path.symlink_to("/dev/zero")
    return kind


def write_mutation(path, rnd: random.Random, mutate_text_fn) -> str:
    """Write one hostile version of the text file `path`: usually a text mutation, one time
    in ten a special file, one in twenty binary garbage. Returns what was done."""
    roll = rnd.random()
    if roll < 0.1:
        return replace_with_special(path, rnd)
    if roll < 0.15:
        path.write_bytes(rnd.choice(GARBAGE))
        return "garbage"
    path.write_text(mutate_text_fn(path.read_text(encoding="utf-8")), encoding="utf-8")
    return "text"
