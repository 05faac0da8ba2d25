"""Randomized sweep over ≥ 200 objects through the whole twin (R4, R8, R9; docs/twin.md).

Long: behind the `sweep` marker (.ci/run runs it as its own step). The results table is
docs/sweep-results.md, written by `python -m tactiled.sim.sweep --n 200 --out ...`.
"""

from __future__ import annotations

import pytest

from tactiled.config import Config
from tactiled.sim.sweep import expected_class, markdown, run_sweep

pytestmark = pytest.mark.sweep

HOLDABLE_LEFT = 11
"""Holdable thin-wall objects not lifted with grip adaptation in the 200-object sweep
(docs/sweep-results.md); 22 before the reverse probe."""


@pytest.fixture(scope="module")
def rows(request):
    if "sweep" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("long sweep: run with -m sweep")
    return run_sweep(200, seed=7, processes=2)


def test_no_soft_object_ever_sees_an_element_force_above_f2_R8_R9(rows):
    f2 = Config().control.f2_n
    soft = [r for r in rows if r["delta_f_ref_n"] < 0.08 or r["object_class"] == "soft"]
    assert len(soft) >= 40  # enough soft objects for the bound to mean something
    worst = max(soft, key=lambda r: r["max_element_true_n"])
    assert worst["max_element_true_n"] < f2, worst


def test_objects_clearly_away_from_the_threshold_get_the_right_class_R4(rows):
    judged = [(r, expected_class(r["delta_f_ref_n"])) for r in rows]
    judged = [(r, c) for r, c in judged if c is not None]
    assert len(judged) > 150
    wrong = [
        (r["seed"], r["delta_f_ref_n"], r["object_class"], c)
        for r, c in judged
        if r["object_class"] != c
    ]
    assert not wrong, wrong


def test_hard_objects_are_all_lifted_without_an_emergency_R8_R9(rows):
    """Grip adaptation leaves hard objects at F2: every one lifted, none dropped, no R9."""
    hard = [r for r in rows if r["object"]["crush_force_n"] is None]
    assert len(hard) > 100
    bad = [(r["seed"], r["outcome"], r["estop"]) for r in hard if r["outcome"] != "lifted"]
    assert not bad and not any(r["estop"] for r in hard)


def test_results_table_is_written(rows, tmp_path):
    md = markdown(rows)
    assert "Drops by mass and friction" in md and f"objects: {len(rows)}" in md
    (tmp_path / "sweep-results.md").write_text(md)


def test_no_wall_is_crushed_no_holdable_object_dropped_and_what_is_left_is_reported(rows):
    """Grip adaptation (docs/state-machine.md item 14): no thin wall is crushed, holdable or
    not; no object that can be held (the twin's truth: m·g / (2 μ_s) below its crush force)
    is dropped; every thin-wall object left on the table was reported (`grip_limit`, the
    limit named) — none is left for lack of time."""
    thin = [r for r in rows if r["object"]["crush_force_n"] is not None]
    assert len(thin) > 30
    crushed = [r["seed"] for r in thin if r["outcome"] == "crushed"]
    dropped = [r["seed"] for r in thin if r["holdable"] and r["outcome"] == "dropped"]
    silent = [r["seed"] for r in thin if r["outcome"] == "not lifted" and not r["grip_limit"]]
    assert not crushed and not dropped and not silent, (crushed, dropped, silent)


def test_a_plateau_at_a_limit_is_probed_and_what_it_calls_carried_is_lifted_not_dropped(rows):
    """The reverse probe (docs/state-machine.md item 14): every object it found carried was
    lifted, none dropped; at most HOLDABLE_LEFT holdable thin-wall objects are left on the
    table (docs/sweep-results.md: 11 of 40 — 10 very soft walls that need more deflection
    than the wall-travel limit allows, 1 that needs more than the squeeze limit), each one
    judged sliding by its probe, not given up untried."""
    carried = [r for r in rows if any(v.startswith("carried") for v in r["grip_probe"])]
    assert len(carried) >= 10
    assert all(r["outcome"] == "lifted" for r in carried), [r["seed"] for r in carried]
    left = [r for r in rows if r["holdable"] and r["object"]["crush_force_n"] is not None]
    left = [r for r in left if r["outcome"] != "lifted"]
    assert len(left) <= HOLDABLE_LEFT, [r["seed"] for r in left]
    untried = [r["seed"] for r in left if not any("sliding" in v for v in r["grip_probe"])]
    assert not untried
