"""The daemon on a busy host: the loop's deadlines while everything else competes for the CPUs.

`tactiled run --sim calib-paper-box` runs as a subprocess, as systemd runs it, and grasps the
twin's box. Then, for 20 s (quick: 3 s):

- one CPU-bound process per core (each bounded in time, ended by its PID at the end);
- a daemon recording started a third of the way in (frames, readings, events, can.log);
- 10 ``status`` requests per second (a new connection each, as the CLI makes) and one
  ``watch`` client at 20 Hz.

Four runs in the same invocation: ``idle_*`` (the real-time options, no load: the
baseline), ``load_*`` (real-time options: SCHED_FIFO 50 and mlockall, as the unit's RT
section gives them), ``load_fleet_*`` (its twin: the same options and load, plus the Zenoh
bridge publishing to a subscriber in this process and the recording written as one MCAP
file) and ``load_*_other`` (no real-time options). Where SCHED_FIFO is not permitted the
RT runs go without it, and ``load_sched`` says so.

The fleet twin's bridge listens on tcp/127.0.0.1 (a free port), multicast scouting off; the
subscriber connects to it alone, is seen receiving before the grasp, and counts the payloads
it decodes under the gripper's prefix over the measured window, the object classified to
the figures' snapshot (``fleet_samples_received``, ``fleet_readings_received``: one per
controller sample and finger, ``fleet_states_received``): proof the bridge published while
the loop was measured. The MCAP file (every channel of docs/recording.md: images, readings,
events, CAN frames) is read back with the ``mcap`` library once the daemon reports it
complete: ``mcap_messages`` (all channels), ``mcap_readings``, ``mcap_images`` against
``mcap_frames_recorded`` (the daemon's count of frames written). Without the ``zenoh`` extra
the twin is skipped (``load_fleet_skipped``).

Keys: ``load_missed_cycles``, ``load_lateness_us_p99``, ``load_lateness_us_max`` (the loop's
own figures from READY on), ``load_late_causes`` (the cycles ≥ 0.5 ms late by cause,
``status.loop.late_cycles``), ``load_recording_state``, ``load_lost_frames`` (frames the
companion read too late: the frame ring overwritten), ``load_host_steal_ms`` (CPU time the
hypervisor gave other guests during the run, all CPUs, from /proc/stat: on a VM the cause of
the late ``wake-up`` no scheduling inside it prevents), ``slip_to_bus_us_p99`` (frame arrival
→ a command decided at that frame on the bus: contact, class stop and re-push decisions),
``loop_rss_mb`` and ``companion_rss_mb`` (VmRSS at the end of the RT load run; with
mlockall the loop's pages are locked as touched; LLVM's pages are dropped once the kernels are
loaded), ``loop_shared_mb`` (the part of the loop's RSS that is the shared-memory rings to the
companion, counted in both processes' RSS) and ``loop_pss_mb`` (proportional set size: shared
pages divided among the processes mapping them), ``cli_status_ms_p50`` (`tactiled status`, a whole
CLI process with its bytecode compiled, as an install has it, against the idle daemon)
against ``bare_client_ms_p50`` (a bare Python socket client doing the same request) and
``python_start_ms_p50`` (``python -c pass``: what any Python client pays first).
"""

from __future__ import annotations

import compileall
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

import tactiled
from tactiled.errors import Exit, TactiledError
from tactiled.runtime.client import Client

SCENARIO = "calib-paper-box"
FIFO_PRIORITY = 50
GRIPPER_ID = "bench"
FIRST_SAMPLE_S = 20.0  # the bridge's session is up and our subscription reached it

HOG = "import time\nend = time.monotonic() + {s}\nwhile time.monotonic() < end:\n    pass\n"
BARE_CLIENT = (
    "import json, socket, sys\n"
    "s = socket.socket(socket.AF_UNIX)\n"
    "s.connect(sys.argv[1])\n"
    "f = s.makefile('rwb')\n"
    "f.readline()\n"
    'f.write(b\'{"id": 1, "method": "status"}\\n\'); f.flush()\n'
    "json.loads(f.readline())\n"
)


def _exe() -> list[str]:
    exe = Path(sys.executable).with_name("tactiled")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "tactiled"]


def _fifo_permitted() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def end_process(proc: subprocess.Popen, timeout_s: float = 20.0) -> int:
    """SIGTERM, as systemd stops the daemon; SIGKILL when it is not gone in `timeout_s`.
    The exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _host_steal_ms(stat_path: str = "/proc/stat") -> float | None:
    """CPU time the hypervisor took from this machine's CPUs so far (/proc/stat ``steal``,
    summed over CPUs), ms; None where the kernel does not count it."""
    try:
        with open(stat_path, encoding="ascii") as f:
            fields = f.readline().split()
        return int(fields[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _rss_mb(pid: int | None, field: str = "VmRSS", path: str = "status") -> float | None:
    """A memory figure of /proc/PID/<path> in MB (VmRSS; RssShmem: its shared-memory part;
    Pss of smaps_rollup: shared pages divided among the processes that map them)."""
    if pid is None:
        return None
    try:
        with open(f"/proc/{pid}/{path}", encoding="ascii") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return round(int(line.split()[1]) / 1024, 1)
    except OSError:
        return None
    return None


class _Daemon:
    def __init__(self, tmp: Path, rt: bool, zenoh_listen: str | None = None):
        self.sock = tmp / "c.sock"
        cfg = tmp / "tactiled.yaml"
        lines = ["runtime:", "  overrun_fault_count: 5"]
        if rt:
            lines += [f"  sched_fifo_priority: {FIFO_PRIORITY}", "  mlockall: true"]
        lines += ["recording:", f"  directory: {tmp / 'rec'}"]
        if zenoh_listen is not None:  # scouting stays off: the subscriber connects here
            lines += [
                "zenoh:",
                "  enabled: true",
                f"  gripper_id: {GRIPPER_ID}",
                f"  listen: [{zenoh_listen}]",
            ]
        cfg.write_text("\n".join(lines) + "\n")
        self.log = open(tmp / "daemon.log", "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [*_exe(), "run", "--sim", SCENARIO, "--socket", str(self.sock), "--config", str(cfg)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            env={k: v for k, v in os.environ.items() if k != "NOTIFY_SOCKET"},
        )

    def call(self, method: str, params: dict | None = None, timeout_s: float = 10.0) -> Any:
        with Client.connect(self.sock, timeout_s=timeout_s) as c:
            return c.call(method, params)

    def wait_ready(self, timeout_s: float = 120.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise TactiledError(f"bench load: the daemon exited {self.proc.returncode}")
            with contextlib.suppress(TactiledError):
                st = self.call("status", timeout_s=2.0)
                if st["daemon"]["ready"]:
                    return st
            time.sleep(0.05)
        raise TactiledError("bench load: the daemon never became ready", Exit.TIMEOUT)

    def stop(self) -> None:
        end_process(self.proc)
        self.log.close()


def _hogs(n: int, seconds: float) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", HOG.format(s=seconds)]) for _ in range(n)]


def _end(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        with contextlib.suppress(ProcessLookupError):
            os.kill(p.pid, signal.SIGKILL)
    for p in procs:
        p.wait()


class _FleetSubscriber:
    """A fleet tool in the bench process: a Zenoh session connected to the daemon's
    listener only, counting the payloads it decodes under the gripper's prefix, by key."""

    def __init__(self, endpoint: str):
        from tactiled.fleet.client import FleetClient

        self.prefix = f"tactiled/{GRIPPER_ID}"
        self.client = FleetClient([endpoint])
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}  # last key segment (state, reading, ...) -> samples
        self._sub = self.client.session.declare_subscriber(f"{self.prefix}/**", self._on)

    def _on(self, sample: Any) -> None:
        from tactiled.fleet import payload as pl

        key = str(sample.key_expr)
        try:
            obj = pl.decode(sample.payload.to_bytes(), key)
        except ValueError:
            return
        if obj.get("gripper_id") != GRIPPER_ID:
            return
        kind = key.rsplit("/", 1)[-1]
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)

    def wait_first(self, proc: subprocess.Popen, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.snapshot():
            if proc.poll() is not None:
                raise TactiledError(f"bench load: the daemon exited {proc.returncode}")
            if time.monotonic() > deadline:
                raise TactiledError(
                    f"bench load: no Zenoh sample from the daemon's bridge in {timeout_s:g} s",
                    Exit.TIMEOUT,
                )
            time.sleep(0.05)

    def close(self) -> None:
        self._sub.undeclare()
        self.client.close()


def _mcap_counts(path: Path) -> dict[str, int]:
    """Messages per topic, read back with the ``mcap`` library; a file without its summary
    (not closed) is an error."""
    from mcap.reader import make_reader

    per_topic: dict[str, int] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise TactiledError(f"bench load: {path.name}: no MCAP summary (not closed)")
        for _schema, channel, _message in reader.iter_messages():
            per_topic[channel.topic] = per_topic.get(channel.topic, 0) + 1
    return per_topic


def _wait_recording_done(d: _Daemon, timeout_s: float = 30.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        rec = d.call("status")["daemon"].get("recording") or {}
        if rec.get("state") in ("complete", "failed"):
            return rec
        if time.monotonic() > deadline:
            raise TactiledError(
                f"bench load: the recording still {rec.get('state')} after {timeout_s:g} s",
                Exit.TIMEOUT,
            )
        time.sleep(0.1)


def _run(
    tmp: Path,
    rt: bool,
    load: bool,
    duration_s: float,
    keep: bool = False,
    *,
    fleet: bool = False,
    cpu_hogs: bool = True,
) -> tuple[dict[str, Any], _Daemon]:
    """One run; ``keep``: the daemon stays up for the caller, who stops it. ``fleet``: the
    Zenoh bridge publishes to a subscriber here and the recording is one MCAP file.
    ``cpu_hogs`` False: the clients and the recording without the CPU-bound processes."""
    from tactiled.bench.zenoh import free_endpoint

    endpoint = free_endpoint() if fleet else None
    d = _Daemon(tmp, rt, zenoh_listen=endpoint)
    hogs: list[subprocess.Popen] = []
    stop = threading.Event()
    threads: list[threading.Thread] = []
    counts = {"status": 0, "status_errors": 0, "watch_objects": 0}
    sub: _FleetSubscriber | None = None
    try:
        d.wait_ready()
        if endpoint is not None:
            sub = _FleetSubscriber(endpoint)
            sub.wait_first(d.proc, FIRST_SAMPLE_S)
        d.call("grasp")
        while not d.call("status")["controller"]["object_class"]:
            time.sleep(0.05)
        before = d.call("status")["loop"]
        steal_before = _host_steal_ms()
        fleet_before = sub.snapshot() if sub is not None else {}
        recording: dict[str, Any] = {}
        if load:
            if cpu_hogs:
                hogs = _hogs(os.cpu_count() or 2, duration_s + 5)

            def poll_status() -> None:
                while not stop.wait(0.1):
                    try:
                        d.call("status", timeout_s=2.0)
                        counts["status"] += 1
                    except TactiledError:
                        counts["status_errors"] += 1

            def watch() -> None:
                with contextlib.suppress(TactiledError, OSError), Client.connect(d.sock) as c:
                    c.sock.settimeout(2.0)
                    for _ in c.watch(rate_hz=20):
                        counts["watch_objects"] += 1
                        if stop.is_set():
                            return

            threads = [threading.Thread(target=t, daemon=True) for t in (poll_status, watch)]
            for t in threads:
                t.start()
            stop.wait(duration_s / 3)
            params = {"name": "bench", **({"format": "mcap"} if fleet else {})}
            recording = d.call("record.start", params)
            stop.wait(duration_s * 2 / 3)
        else:
            stop.wait(duration_s)
        st = d.call("status")
        steal_after = _host_steal_ms()
        fleet_after = sub.snapshot() if sub is not None else {}
        if load:
            d.call("record.stop")
        companion = (st["daemon"].get("companion") or {}).get("pid")
        out = {
            "missed_cycles": st["loop"]["missed_cycles"] - before["missed_cycles"],
            "lateness_us_p99": st["loop"]["lateness"]["p99_us"],
            "lateness_us_max": st["loop"]["lateness"]["max_us"],
            # each cycle ≥ 0.5 ms late by its cause: the host's (wake-up, preempted) or the loop's
            "late_causes": st["loop"]["late_cycles"]["by_cause"],
            "decision_to_bus_us_p99": st["loop"]["decision_to_bus"]["p99_us"],
            "fault": (st["fault"] or {}).get("reason"),
            "state": st["state"],
            "sched": st["daemon"]["rt"]["sched_fifo"],
            "loop_rss_mb": _rss_mb(d.proc.pid),
            # of which the shared hand-off rings to the companion (mapped by both)
            "loop_shared_mb": _rss_mb(d.proc.pid, "RssShmem"),
            "loop_pss_mb": _rss_mb(d.proc.pid, "Pss", "smaps_rollup"),
            "companion_rss_mb": _rss_mb(companion),
            "recording_state": (st["daemon"].get("recording") or {}).get("state"),
            # frames the loop handed off that the companion read too late (ring overwritten)
            "lost_frames": (st["daemon"].get("companion") or {}).get("lost_frames"),
            # what a late `wake-up` of a FIFO loop can be on a VM: the host ran another guest
            "host_steal_ms": (
                None
                if steal_before is None or steal_after is None
                else round(steal_after - steal_before, 1)
            ),
            **counts,
        }
        if sub is not None:
            got = {k: fleet_after.get(k, 0) - fleet_before.get(k, 0) for k in fleet_after}
            out["zenoh"] = (st["daemon"].get("companion") or {}).get("zenoh")
            out["fleet_samples_received"] = sum(got.values())
            out["fleet_readings_received"] = got.get("reading", 0)
            out["fleet_states_received"] = got.get("state", 0)
        if fleet and load:
            done = _wait_recording_done(d)
            per_topic = _mcap_counts(Path(recording["path"]))
            out["mcap_state"] = done.get("state")
            out["mcap_messages"] = sum(per_topic.values())
            out["mcap_images"] = sum(n for t, n in per_topic.items() if t.endswith("/image"))
            out["mcap_readings"] = sum(n for t, n in per_topic.items() if t.endswith("/reading"))
            out["mcap_frames_recorded"] = sum((done.get("frames") or {}).values())
        return out, d
    except BaseException:
        keep = False
        raise
    finally:
        stop.set()
        _end(hogs)
        for t in threads:
            t.join(timeout=5)
        if sub is not None:
            sub.close()
        if not keep:
            d.stop()


LOAD_KEYS = (
    "missed_cycles",
    "lateness_us_p99",
    "lateness_us_max",
    "late_causes",
    "fault",
    "state",
    "sched",
    "recording_state",
    "lost_frames",
    "host_steal_ms",
    "status",
    "status_errors",
    "watch_objects",
)
FLEET_KEYS = (
    "fleet_samples_received",
    "fleet_readings_received",
    "fleet_states_received",
    "mcap_state",
    "mcap_messages",
    "mcap_images",
    "mcap_readings",
    "mcap_frames_recorded",
)


def fleet_twin(root: Path, rt: bool, duration_s: float, *, cpu_hogs: bool = True) -> dict[str, Any]:
    """The RT load run's twin with the Zenoh bridge publishing and the recording as MCAP:
    ``load_fleet_*`` (the loop's figures, as ``load_*``), ``fleet_*`` and ``mcap_*``."""
    try:
        import zenoh  # noqa: F401
    except ImportError:
        return {"load_fleet_skipped": "eclipse-zenoh not installed (extra: tactiled[zenoh])"}
    sub = root / "load_fleet"
    sub.mkdir()
    r, _ = _run(sub, rt, True, duration_s, fleet=True, cpu_hogs=cpu_hogs)
    out = {f"load_fleet_{key}": r[key] for key in (*LOAD_KEYS, "zenoh")}
    out.update({key: r[key] for key in FLEET_KEYS})
    return out


def _ms_p50(cmds: list[list[str]], n: int) -> list[float]:
    """Median wall time of each command over n runs, taken in turns: all see the same host
    (a noisy neighbour that comes and goes shifts every figure, not one)."""
    times: list[list[float]] = [[] for _ in cmds]
    for _ in range(n):
        for cmd, t in zip(cmds, times, strict=True):
            t0 = time.perf_counter()
            r = subprocess.run(cmd, capture_output=True, timeout=60)
            t.append((time.perf_counter() - t0) * 1e3)
            if r.returncode not in (0, 1):
                raise TactiledError(
                    f"bench load: {cmd[-3:]} exited {r.returncode}: {r.stderr[-200:]}"
                )
    return [round(float(np.median(t)), 1) for t in times]


def run(quick: bool) -> dict[str, Any]:
    duration_s = 3.0 if quick else 20.0
    fifo = _fifo_permitted()
    out: dict[str, Any] = {"load_duration_s": duration_s}
    with tempfile.TemporaryDirectory(prefix="tactiled-bench-load-") as tmp:
        root = Path(tmp)
        (root / "idle").mkdir()
        idle, daemon = _run(root / "idle", fifo, False, duration_s, keep=True)
        try:
            sock = str(daemon.sock)
            # As installed: pip compiles the bytecode; a checkout run with
            # PYTHONDONTWRITEBYTECODE would compile every module at every start instead.
            compileall.compile_dir(str(Path(tactiled.__file__).parent), quiet=1)
            n = 5 if quick else 15
            # and the interpreter's own start (site, .pth files: an editable install's
            # import finder is ~30 ms of it on this host), which both clients pay
            (
                out["cli_status_ms_p50"],
                out["bare_client_ms_p50"],
                out["python_start_ms_p50"],
            ) = _ms_p50(
                [
                    [*_exe(), "status", "--socket", sock],
                    [sys.executable, "-c", BARE_CLIENT, sock],
                    [sys.executable, "-c", "pass"],
                ],
                n,
            )
        finally:
            daemon.stop()
        for key in ("missed_cycles", "lateness_us_p99", "lateness_us_max"):
            out[f"idle_{key}"] = idle[key]
        for rt, suffix in ((fifo, ""), (False, "_other")):
            sub = root / f"load{suffix or '_rt'}"
            sub.mkdir()
            r, _ = _run(sub, rt, True, duration_s)
            for key in LOAD_KEYS:
                out[f"load_{key}{suffix}"] = r[key]
            if not suffix:
                out["slip_to_bus_us_p99"] = r["decision_to_bus_us_p99"]
                for key in ("loop_rss_mb", "loop_shared_mb", "loop_pss_mb"):
                    out[key] = r[key]
                out["companion_rss_mb"] = r["companion_rss_mb"]
                # the twin right after: the same options and load, plus publishing and MCAP
                out.update(fleet_twin(root, rt, duration_s))
    return out
