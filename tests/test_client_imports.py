"""Operator commands start instantly: a client imports the client code only (issue: every
`tactiled status` loaded OpenCV, numba and canopen on the rig host)."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("numpy", "cv2", "numba", "canopen", "can", "cantools", "scipy", "matplotlib")

PROBE = """
import sys
from tactiled import cli
try:
    cli.main({argv!r})
except SystemExit:
    pass
print("LOADED:" + ",".join(sorted(m for m in sys.modules if m.split(".")[0] in {heavy!r})))
"""


@pytest.mark.parametrize(
    "argv",
    [
        ["status", "--socket", "/nonexistent/c.sock"],
        ["watch", "--count", "1", "--socket", "/nonexistent/c.sock"],
        ["grasp", "--socket", "/nonexistent/c.sock"],
        ["release", "--socket", "/nonexistent/c.sock"],
        ["reset", "--socket", "/nonexistent/c.sock"],
        ["estop", "--socket", "/nonexistent/c.sock"],
        ["lift", "5", "--socket", "/nonexistent/c.sock"],
        ["wait-ready", "--timeout", "0.1", "--socket", "/nonexistent/c.sock"],
        ["record", "--from-daemon", "--out", "x", "--socket", "/nonexistent/c.sock"],
        ["status", "--help"],
    ],
)
def test_client_commands_import_no_heavy_module(argv):
    loaded = _loaded(argv, HEAVY)
    assert loaded == "", f"{argv[0]} imported {loaded}"


def _loaded(argv: list[str], modules: tuple[str, ...]) -> str:
    """Which of ``modules`` (top-level names) `tactiled ARGV` imported, comma-separated."""
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(argv=argv, heavy=set(modules))],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout.rsplit("LOADED:", 1)[1].strip()


# Standard modules an operator command need not pay for: typing and dataclasses (the protocol
# types are plain classes), shutil (argparse's width), logging (only with -v/-q).
SLOW_STDLIB = ("typing", "dataclasses", "shutil", "logging")


@pytest.mark.parametrize("command", ["status", "estop", "grasp", "watch", "status --help"])
def test_operator_commands_skip_slow_standard_modules(command):
    loaded = _loaded([*command.split(), "--socket", "/nonexistent/c.sock"], SLOW_STDLIB)
    assert loaded == "", f"{command} imported {loaded}"


def test_the_probe_sees_heavy_imports_when_they_happen():
    """The checks above can fail: a command that loads the camera stack (and logging) is
    seen."""
    assert "numpy" in _loaded(["servo", "--help"], HEAVY).split(",")
    assert "logging" in _loaded(["servo", "--help"], SLOW_STDLIB).split(",")
