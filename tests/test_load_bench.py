"""The load benchmark's fleet twin (bench/load.py): the daemon with the Zenoh bridge
publishing to a subscriber in the bench process (loopback, scouting off) and its recording
written as MCAP; and the keys `tactiled bench --only load` reports beside the old ones."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace

import pytest

from tactiled.bench import load

pytest.importorskip("zenoh")

OLD_KEYS = {
    "load_duration_s",
    "cli_status_ms_p50",
    "bare_client_ms_p50",
    "python_start_ms_p50",
    "idle_missed_cycles",
    "idle_lateness_us_p99",
    "idle_lateness_us_max",
    "slip_to_bus_us_p99",
    "loop_rss_mb",
    "loop_shared_mb",
    "loop_pss_mb",
    "companion_rss_mb",
    *(f"load_{k}{s}" for k in load.LOAD_KEYS for s in ("", "_other")),
}
NEW_KEYS = {
    *(f"load_fleet_{k}" for k in load.LOAD_KEYS),
    "load_fleet_zenoh",
    *load.FLEET_KEYS,
}


def test_fleet_twin_publishes_and_its_mcap_reads_back(tmp_path):
    """A short twin without the CPU hogs: the same code path, seconds instead of 20."""
    from mcap.reader import make_reader

    out = load.fleet_twin(tmp_path, rt=False, duration_s=1.5, cpu_hogs=False)

    assert set(out) == NEW_KEYS
    assert out["load_fleet_zenoh"] == "publishing"
    assert out["fleet_samples_received"] > 0
    assert out["fleet_readings_received"] > 0
    assert out["fleet_states_received"] > 0  # on change and at least every second
    assert out["load_fleet_recording_state"] == "recording"  # at the figures' snapshot
    assert out["mcap_state"] == "complete"
    assert out["mcap_images"] == out["mcap_frames_recorded"] > 0
    assert out["mcap_readings"] > 0

    # the file the daemon wrote, opened again here with the mcap library
    with open(tmp_path / "load_fleet" / "rec" / "bench.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert all(ch.schema_id in summary.schemas for ch in summary.channels.values())
        assert sum(1 for _ in reader.iter_messages()) == out["mcap_messages"]


def test_run_reports_the_twin_beside_the_old_keys(monkeypatch):
    """run() with the daemon runs replaced: the old keys unchanged, the twin's beside
    them, and the twin runs with the RT run's options, load and duration."""
    calls = []

    def fake_run(tmp, rt, load_on, duration_s, keep=False, *, fleet=False, cpu_hogs=True):
        calls.append({"rt": rt, "load": load_on, "duration_s": duration_s, "fleet": fleet})
        r = {k: 0 for k in (*load.LOAD_KEYS, "decision_to_bus_us_p99")}
        r |= {"loop_rss_mb": 1.0, "companion_rss_mb": 1.0, "loop_shared_mb": 1.0}
        r |= {"loop_pss_mb": 1.0}
        if fleet:
            r |= {k: 1 for k in (*load.FLEET_KEYS, "zenoh")}
        return r, SimpleNamespace(sock=Path(tmp) / "c.sock", stop=lambda: None)

    monkeypatch.setattr(load, "_run", fake_run)
    monkeypatch.setattr(load, "_ms_p50", lambda cmds, n: [1.0] * len(cmds))
    monkeypatch.setattr(load.compileall, "compile_dir", lambda *a, **kw: True)

    out = load.run(quick=True)

    assert set(out) == OLD_KEYS | NEW_KEYS
    rt_run = calls[1]
    assert {"rt": rt_run["rt"], "load": True, "duration_s": 3.0, "fleet": True} in calls
    assert [c["fleet"] for c in calls] == [False, False, True, False]


def test_client_timings_are_taken_in_turns(tmp_path):
    """cli and bare client alternate, so a neighbour that comes and goes shifts both."""
    log = tmp_path / "order"
    cmds = [["sh", "-c", f"echo {tag} >> {log}"] for tag in ("cli", "bare")]
    p50s = load._ms_p50(cmds, 3)
    assert log.read_text().split() == ["cli", "bare"] * 3
    assert len(p50s) == 2 and all(t > 0 for t in p50s)


def test_host_steal_is_read_from_the_steal_column(tmp_path):
    stat = tmp_path / "stat"
    stat.write_text("cpu  3080637 1614707 416714 2418703 26460 0 17043 250 0 0\ncpu0 1 2\n")
    assert load._host_steal_ms(str(stat)) == 250 * 1000.0 / os.sysconf("SC_CLK_TCK")
    stat.write_text("cpu  1 2 3\n")  # a kernel without the column
    assert load._host_steal_ms(str(stat)) is None
