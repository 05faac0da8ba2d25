"""`tactiled run --sim` as a subprocess, as systemd runs it: READY through a test
NOTIFY_SOCKET, the CLI clients against its private socket, grasp → classification,
release, estop, reset, SIGTERM (exit 0, STOPPING=1, socket removed), the watchdog, and
fuzzing of the real daemon's socket.

The test daemons run with ``runtime.sched_fifo_priority`` set (the unit's optional RT
section): CI machines are shared, and a SCHED_OTHER loop there can be starved long enough to
miss cycles for reasons that have nothing to do with the code under test. Where FIFO is not
permitted the daemon falls back to SCHED_OTHER (and says so); everything still holds.

Lateness is asserted by its cause, not its size: the loop names what it was doing when a
cycle ran late (``loop.late_cycles``). A wake-up or preemption the host delayed (a busy
2-core VM with a non-preemptible kernel can delay a SCHED_FIFO wake-up by milliseconds) is
the host's; a late cycle during the loop's own work is the code's, and fails.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tactiled.recording import Recording
from tactiled.runtime.client import Client, ClientError
from tactiled.runtime.scheduler import LateCycles
from tests.helpers import SCENARIO, Daemon, daemon_ready, wait_for


@pytest.fixture
def daemon(tmp_path, tactiled_exe):
    d = Daemon(tmp_path, tactiled_exe)
    yield d
    d.stop()


def test_daemon_lifecycle_ready_grasp_release_estop_reset_sigterm_S1_S3(daemon, tactiled_exe):
    d = daemon
    ready = daemon_ready(d)
    assert "STATUS=" in ready
    # S3: after start the drives are disabled until an explicit grasp.
    st0 = d.status()
    assert st0["daemon"]["ready"] is True and st0["state"] == "IDLE"
    assert all(a["state"] != "operation_enabled" for a in st0["axes"].values())
    r = d.cli(tactiled_exe, "status")
    assert r.returncode == 0 and "state     IDLE" in r.stdout, r.stderr
    r = d.cli(tactiled_exe, "status", "--json")
    assert json.loads(r.stdout)["daemon"]["scenario"] == SCENARIO

    # grasp: the twin's object gets classified
    st = d.grasp_until_classified(tactiled_exe)
    assert st["controller"]["object_class"] in ("soft", "medium", "hard")
    assert st["state"] == "ACTIVE"
    assert all(f["class"] for f in st["controller"]["fingers"].values())

    # watch: the live view's stream, as text lines and as the protocol's objects.
    r = d.cli(tactiled_exe, "watch", "--count", "2", "--rate", "20")
    assert r.returncode == 0 and r.stdout.count("ACTIVE") == 2, r.stdout + r.stderr
    r = d.cli(tactiled_exe, "watch", "--json", "--count", "1", "--rate", "20")
    objs = [json.loads(line) for line in r.stdout.splitlines()]
    assert {"reading", "state"} <= {o["class"] for o in objs}
    assert all(len(o["fn_n"]) == 41 for o in objs if o["class"] == "reading")

    # lift, once both fingers hold the classified object.
    wait_for(
        lambda: all(f["phase"] == "hold" for f in d.status()["controller"]["fingers"].values()),
        timeout_s=60,
        what="both fingers holding",
    )
    r = d.cli(tactiled_exe, "lift", "2", "--speed", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    wait_for(
        lambda: (d.status()["axes"]["lift"]["position_mm"] or 0) > 0.5, what="lift axis moving up"
    )

    # A recording of the grasp, by the daemon: both sensors, readings, events, CAN (S5).
    r = d.cli(tactiled_exe, "record", "--from-daemon", "--out", "held", "--frames", "10")
    assert r.returncode == 0, r.stdout + r.stderr
    root = d.tmp / "rec" / "held"
    for finger in ("left", "right"):
        rec = Recording(root / finger)
        assert len(rec) >= 10 and len(rec.readings()) >= 10
        assert next(iter(rec.frames())).gray.shape == (480, 640)
    can_lines = (root / "can.log").read_text().splitlines()
    assert can_lines and all(line.startswith("(") for line in can_lines)

    # release: the fingers open (their phase says so and they move away from the object).
    r = d.cli(tactiled_exe, "release")
    assert r.returncode == 0, r.stdout + r.stderr
    wait_for(
        lambda: all(
            f["phase"] in ("releasing", "released", "open", "idle")
            for f in d.status()["controller"]["fingers"].values()
        ),
        timeout_s=30,
        what="fingers releasing",
    )

    # estop: latched until reset; every axis quick-stopped.
    r = d.cli(tactiled_exe, "estop")
    assert r.returncode == 0, r.stdout + r.stderr
    st = wait_for(lambda: (s := d.status())["state"] == "ESTOP" and s, what="ESTOP state")
    assert st["controller"]["latched"] is not None
    r = d.cli(tactiled_exe, "grasp")
    assert r.returncode == 1 and "estop" in r.stderr, "grasp must be refused while latched"

    # reset: the latch clears, the drives stay disabled (S3 again).
    r = d.cli(tactiled_exe, "reset")
    assert r.returncode == 0, r.stdout + r.stderr
    st = wait_for(lambda: (s := d.status())["state"] == "IDLE" and s, what="IDLE after reset")
    assert st["controller"]["latched"] is None and st["fault"] is None

    # SIGTERM: quick stop, STOPPING=1, socket removed, exit 0.
    d.proc.send_signal(signal.SIGTERM)
    assert d.proc.wait(timeout=20) == 0, d.log_text()
    d.wait_message(lambda m: m.startswith("STOPPING=1"), timeout_s=5)
    assert not d.sock.exists()
    r = d.cli(tactiled_exe, "status")
    assert r.returncode == 69 and str(d.sock) in r.stderr


def test_wait_ready_and_unreachable_hint(tmp_path, tactiled_exe):
    r = subprocess.run(
        [*tactiled_exe, "wait-ready", "--timeout", "0.3", "--socket", str(tmp_path / "none.sock")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 75 and "none.sock" in r.stderr
    r = subprocess.run(
        [*tactiled_exe, "grasp", "--socket", str(tmp_path / "none.sock")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 69 and "none.sock" in r.stderr and "--socket" in r.stderr


def test_watchdog_pings_stop_while_the_loop_is_stalled_S1(tmp_path, tactiled_exe):
    d = Daemon(tmp_path, tactiled_exe, watchdog_usec=200_000)  # ping every 100 ms
    try:
        daemon_ready(d)
        for _ in range(3):
            d.wait_message(lambda m: m == "WATCHDOG=1", timeout_s=10, since=len(d.messages))
        assert d.status()["daemon"]["watchdog_interval_ms"] == 100.0
        d.call("debug.stall", {"ms": 1500})  # replies, then blocks the loop thread
        # Pings resume once the loop meets its deadlines again...
        d.wait_message(lambda m: m == "WATCHDOG=1", timeout_s=30, since=len(d.messages))
        # ...and none was sent while it was blocked: the kernel timestamps show the gap.
        pings = sorted(t for t, m in d.messages if m == "WATCHDOG=1")
        gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
        assert max(gaps) >= 1.4, gaps
        st = d.status()
        assert st["loop"]["missed_cycles"] >= 1500 // 25 - 2
        # 5 consecutive misses latch FAULT (S1) with the reason.
        assert st["fault"] is not None and "loop overrun" in st["fault"]["reason"]
        # The late cycle names its cause: the loop's own (stalled) work, not the host.
        late = st["loop"]["late_cycles"]
        assert late["n"] >= 1
        assert any(
            e["during"] == "debug.stall (blocked)" and e["late_us"] >= 1.4e6 for e in late["recent"]
        ), late
    finally:
        assert d.stop() == 0


def test_sighup_reload_applies_what_is_safe(daemon):
    d = daemon
    daemon_ready(d)
    d.cfg.write_text(
        d.base_config.replace("runtime:\n", "runtime:\n  watch_queue_max: 17\n")
        + "control:\n  f1_n: 0.6\n"
    )
    d.proc.send_signal(signal.SIGHUP)
    wait_for(lambda: "runtime.watch_queue_max" in d.log_text(), what="reload logged")
    log = d.log_text()
    assert "applied runtime.watch_queue_max" in log
    assert "NOT applied" in log and "control.f1_n" in log
    assert d.call("config.get", {"key": "runtime.watch_queue_max"}) == {
        "runtime.watch_queue_max": 17
    }
    assert d.call("config.get", {"key": "control.f1_n"}) == {"control.f1_n": 0.5}
    # A broken file is refused; the running config stays.
    d.cfg.write_text("runtime: {nope: 1}\n")
    d.proc.send_signal(signal.SIGHUP)
    wait_for(lambda: "config not reloaded" in d.log_text(), what="bad reload logged")
    assert d.status()["daemon"]["ready"] is True


def test_run_errors_are_one_line_with_their_exit_codes(tmp_path, tactiled_exe):
    """S4: a bad config exits 78 naming the key; no drives exits 66 with a hint; a socket
    path another daemon holds is refused."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("runtime:\n  overrun_fault_count: 0\n")
    r = subprocess.run(
        [
            *tactiled_exe,
            "-q",
            "run",
            "--sim",
            "--config",
            str(bad),
            "--socket",
            str(tmp_path / "s"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 78 and "runtime.overrun_fault_count" in r.stderr
    assert "Traceback" not in r.stderr
    # The rig path on a machine without drives: the virtual bus has nobody on it.
    r = subprocess.run(
        [*tactiled_exe, "-q", "run", "--socket", str(tmp_path / "s")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 66 and "no SDO answer" in r.stderr and "--sim" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "s").exists()


def test_second_daemon_on_the_same_socket_is_refused(daemon, tactiled_exe):
    daemon_ready(daemon)
    r = subprocess.run(
        [*tactiled_exe, "-q", "run", "--sim", "--socket", str(daemon.sock)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1 and "another tactiled daemon" in r.stderr
    assert daemon.status()["daemon"]["ready"] is True  # the first one is untouched


def test_script_plays_the_scenarios_operator_steps_on_the_scenario_clock(tmp_path, tactiled_exe):
    """--script: the scenario's own grasp (at 0.5 s) and lift (at 8 s) play without any
    socket request; the scenario clock starts with the core, as in `tactiled sim`."""
    d = Daemon(tmp_path, tactiled_exe, extra_args=("--script",))
    try:
        daemon_ready(d)
        st = wait_for(
            lambda: (s := d.status())["controller"]["object_class"] and s,
            timeout_s=60,
            what="classified by the scripted grasp",
        )
        assert st["state"] == "ACTIVE"
        wait_for(lambda: d.status()["controller"]["lift"]["moving"], timeout_s=60, what="lift")
        assert "scenario step at 8.00 s: lift" in d.log_text()
    finally:
        assert d.stop() == 0


RT_CONFIG = """\
runtime:
  sched_fifo_priority: 50
  mlockall: true
  overrun_fault_count: 5
"""


def _start_with_rt_options(tmp: Path, exe: list[str]) -> None:
    """One start with every real-time option: READY with no fault, and the loop's second
    heartbeat (the drives' consumers arm on the first) within a third of the consumer time."""
    can_log = tmp / "can.log"
    config = RT_CONFIG + f"servos:\n  can:\n    log_file: {can_log}\n"
    d = Daemon(tmp, exe, config=config)
    try:
        ready = daemon_ready(d)
        st = d.status()
        assert st["fault"] is None and st["state"] == "IDLE", (ready, st["fault"])
        assert st["daemon"]["rt"]["mlockall"].startswith("applied"), st["daemon"]["rt"]
        assert not st["daemon"]["rt"]["sched_fifo"].startswith("not"), st["daemon"]["rt"]
        assert st["daemon"]["rt"]["compiler_pages"].startswith("released"), st["daemon"]["rt"]
        cfg = d.call("config.get", {"key": "servos"})["servos"]
    finally:
        rc = d.stop()  # the candump log is complete once the daemon has closed it
    assert rc == 0, (tmp / "daemon.log").read_text()[-4000:]
    consumer_ms = cfg["heartbeat_ms"] * cfg["heartbeat_lost_periods"]
    beats = [
        float(line.split()[0].strip("()"))
        for line in can_log.read_text().splitlines()
        if line.split()[2].startswith("77F#")
    ]
    assert len(beats) >= 2 and (beats[1] - beats[0]) * 1e3 <= consumer_ms / 3, beats[:3]


def test_rt_options_start_ready_with_no_fault_and_heartbeat_in_time(tmp_path, tactiled_exe):
    if not _rt_permitted():
        pytest.skip("SCHED_FIFO or mlockall not permitted here")
    _start_with_rt_options(tmp_path, tactiled_exe)


@pytest.mark.sweep
def test_rt_options_start_ready_with_no_fault_10_of_10(tmp_path, tactiled_exe):
    if not _rt_permitted():
        pytest.skip("SCHED_FIFO or mlockall not permitted here")
    for i in range(10):
        (tmp_path / str(i)).mkdir()
        _start_with_rt_options(tmp_path / str(i), tactiled_exe)


def _rt_permitted() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return os.geteuid() == 0  # mlockall of the whole daemon: root (or CAP_IPC_LOCK)


def _holding(d: Daemon) -> dict:
    assert d.call("grasp")["accepted"]
    return wait_for(
        lambda: (
            (s := d.status())["controller"]["object_class"]
            and all(f["phase"] == "hold" for f in s["controller"]["fingers"].values())
            and s
        ),
        timeout_s=60,
        what="the object held",
    )


def _still_gripping(st: dict) -> None:
    """Every finger still grips the object it held: holding, or the grip adaptation raising
    (re-push) or lowering (ease) its stop force meanwhile, as it may at any time."""
    phases = {name: f["phase"] for name, f in st["controller"]["fingers"].items()}
    assert set(phases.values()) <= {"hold", "repush", "ease"}, phases


def test_killed_companion_the_grip_goes_on_and_the_socket_is_back(daemon):
    d = daemon
    daemon_ready(d)
    st = _holding(d)
    missed = st["loop"]["missed_cycles"]
    first = st["daemon"]["companion"]["pid"]
    os.kill(first, signal.SIGKILL)
    t_kill = time.monotonic()

    def answers():
        try:
            return (s := d.status())["daemon"]["companion"]["pid"] != first and s
        except Exception:
            return None

    st = wait_for(answers, timeout_s=10, what="the socket answering again")
    assert time.monotonic() - t_kill < 2.0 + 0.5  # back within 2 s (+ this poll's own cost)
    assert st["loop"]["missed_cycles"] == missed, st["loop"]
    assert st["state"] == "ACTIVE" and st["fault"] is None
    _still_gripping(st)
    assert st["daemon"]["companion"]["deaths"] == 1 and st["daemon"]["companion"]["starts"] == 2


def test_full_disk_ends_the_recording_never_the_grip(tmp_path, tactiled_exe):
    rec = tmp_path / "rec"
    rec.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(rec)], capture_output=True
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.decode().strip()}")
    try:
        d = Daemon(tmp_path, tactiled_exe)
        try:
            daemon_ready(d)
            _holding(d)
            d.call("record.start", {"name": "full"})
            st = wait_for(
                lambda: (s := d.status())["daemon"]["recording"]["state"] == "failed" and s,
                timeout_s=60,
                what="the recording failed",
            )
            assert "No space left" in st["daemon"]["recording"]["failure"], st["daemon"]
            assert st["state"] == "ACTIVE" and st["fault"] is None
            assert st["loop"]["missed_consecutive"] < 5
            _still_gripping(st)
            r = d.cli(tactiled_exe, "status")
            assert r.returncode == 0 and "failed" in r.stdout, r.stdout
        finally:
            rc = d.stop()
            assert rc == 0, (tmp_path / "daemon.log").read_text()[-4000:]
    finally:
        subprocess.run(["umount", "-l", str(rec)], check=False)


def test_sigusr1_is_a_local_estop(daemon):
    d = daemon
    daemon_ready(d)
    d.proc.send_signal(signal.SIGUSR1)
    st = wait_for(lambda: (s := d.status())["state"] == "ESTOP" and s, what="ESTOP after SIGUSR1")
    assert "SIGUSR1" in str(st["controller"]["latched"])


# The fuzzed daemon lives for the rest of the module: these tests come last.
@pytest.fixture(scope="module")
def fuzz_daemon(tmp_path_factory):
    exe = Path(sys.executable).with_name("tactiled")  # as the tactiled_exe fixture finds it
    d = Daemon(
        tmp_path_factory.mktemp("dz"),
        [str(exe)] if exe.exists() else [sys.executable, "-m", "tactiled"],
    )
    daemon_ready(d)
    yield d
    assert d.stop() == 0


_lines = st.one_of(
    st.binary(max_size=200),
    st.builds(
        lambda m, p, i: json.dumps({"id": i, "method": m, "params": p}).encode(),
        st.sampled_from(["status", "config.get", "lift", "watch", "grasp", "estop", "reset", "x"]),
        st.dictionaries(
            st.sampled_from(["mm", "rate_hz", "key", "speed_mm_s", "zz"]),
            st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=4)),
            max_size=2,
        ),
        st.one_of(st.none(), st.integers(), st.text(max_size=4)),
    ),
    st.just(b"{" * 70_000),  # a huge line
    st.just(
        json.dumps(
            {"id": 1, "method": "status", "params": {f"k{i}": i for i in range(6000)}}
        ).encode()[:65000]
    ),  # costly to parse
    st.just(b'{"id": 3, "method": "status", "par'),  # truncated
)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(lines=st.lists(_lines, min_size=1, max_size=5))
def test_fuzzing_the_real_daemon_never_crashes_it_nor_delays_its_loop_S4(fuzz_daemon, lines):
    d = fuzz_daemon
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(20)
    s.connect(str(d.sock))
    s.sendall(b"\n".join(x.replace(b"\n", b" ") for x in lines) + b"\n")
    s.close()  # hang up without reading: the daemon must cope
    st_ = d.status()
    assert d.proc.poll() is None
    fault = st_["fault"]
    assert fault is None or "loop overrun" not in fault["reason"], fault
    # No cycle ran late because of the loop's own work (the requests, their replies): what
    # lateness there is comes from the host (a wake-up or preemption on a busy machine).
    late = st_["loop"]["late_cycles"]
    own = {k: n for k, n in late["by_cause"].items() if not LateCycles.is_host(k)}
    assert not own, late


def test_connection_flood_on_the_real_daemon(fuzz_daemon):
    d = fuzz_daemon
    conns = []
    for _ in range(100):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(20)
        try:
            s.connect(str(d.sock))
        except BlockingIOError:  # listen backlog full: the kernel refuses, the daemon lives
            s.close()
            continue
        conns.append(s)
    for s in conns:
        s.close()

    def status_when_admitted():
        try:
            return d.status()
        except ClientError as e:  # the daemon has not yet seen every hang-up: "busy"
            assert e.code == "busy", e
            return None

    st_ = wait_for(status_when_admitted, what="admitted again after the flood")
    assert d.proc.poll() is None and st_["daemon"]["socket"]["connections"] >= len(conns)
    fault = st_["fault"]
    assert fault is None or "loop overrun" not in fault["reason"], fault


def test_estop_gets_through_64_idle_clients(fuzz_daemon, tactiled_exe):
    d = fuzz_daemon
    idle = []
    try:
        for _ in range(64):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.settimeout(20)
            s.connect(str(d.sock))
            assert b"VERSION" in s.makefile("rb").readline()  # admitted, and holding a slot
            idle.append(s)
        t0 = time.monotonic()
        with Client.connect(d.sock, timeout_s=5) as c:
            r = c.call("estop")
        took_s = time.monotonic() - t0
        assert r["accepted"] and took_s < 0.1, took_s
        r = d.cli(tactiled_exe, "estop")  # the CLI through a reserved slot too
        assert r.returncode == 0, r.stderr
        r = d.cli(tactiled_exe, "status")
        assert r.returncode == 0 and "ESTOP" in r.stdout, r.stdout + r.stderr
    finally:
        for s in idle:
            s.close()
    wait_for(lambda: d.call("reset")["accepted"], what="reset after the estop")
