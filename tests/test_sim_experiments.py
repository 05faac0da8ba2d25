"""The paper's experiments on the twin, full length (long: `sweep` marker; docs/twin.md).

- calib-aluminium → hard (at lift-off under the default rules; on the table with the
  option `control.distinguish_at_stop`), and why it is not classified before the lift;
- exp1-paper-box → soft, not crushed, not dropped, through lift and twist;
- exp2-paper-cup → soft, not crushed, not dropped, a slip after each pour, re-pushed by a
  finger below F1 (R10) and not by one at F1 (R8).
"""

from __future__ import annotations

import pytest

from tactiled.config import Config
from tactiled.sim.run import run_scenario
from tactiled.sim.scenario import load_scenario

pytestmark = pytest.mark.sweep


@pytest.fixture(autouse=True)
def _only_with_sweep(request):
    if "sweep" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("long run: use -m sweep")


def _run(name: str, extension: bool = False):
    cfg = Config()
    cfg.control.distinguish_at_stop = extension
    return run_scenario(load_scenario(name), cfg)


def test_aluminium_is_hard_at_lift_off_under_the_default_rules_R3_R4():
    """Unclassified on the table, it is lifted; the weight's slip moves the centroid and the
    finger's latest pressing ΔF classifies it hard (the paper's Fig. 3)."""
    out = _run("calib-aluminium")
    r = out.result
    assert r["object_class"] == "hard" and r["finger_classes"] == ["hard", "hard"]
    assert r["classified_at_s"] >= 8.0  # at the lift, not on the table
    assert not r["estop"] and not r["dropped"] and r["object_lifted_mm"] > 9.0
    assert r["max_element_true_n"] < 1.8 + 0.3


def test_aluminium_is_hard_and_lifted_with_distinguish_at_stop_R4():
    out = _run("calib-aluminium", extension=True)
    r = out.result
    assert r["object_class"] == "hard" and r["finger_classes"] == ["hard", "hard"]
    assert not r["estop"] and not r["dropped"] and r["object_lifted_mm"] > 9.0
    stops = [e for e in out.events if e.type == "repush_stop"]
    reasons = {e.finger: e.values.get("reason") for e in stops}
    # R8: hard stops at F2; with the stops coupled (hard object) the first finger at F2
    # stops the other too
    assert set(reasons) == {"left", "right"} and "F2" in reasons.values()
    assert set(reasons.values()) <= {"F2", "coupled"}
    assert r["max_element_true_n"] < 1.8 + 0.3  # never at the R9 emergency force
    assert any(t >= 8.0 for t in r["slip_at_s"])  # the weight makes it slip at lift-off


def test_aluminium_under_the_papers_rules_as_written_is_rarely_classified_R3():
    """The finding: before any lift a rigid wall barely moves the shear centroid, so R3's
    distinction seldom fires on both fingers (seed by seed, it is luck)."""
    import dataclasses

    s = dataclasses.replace(load_scenario("calib-aluminium"), duration_s=3.5)
    unclassified = 0
    for seed in range(6):
        out = run_scenario(s, Config(), seed=seed)
        unclassified += out.result["object_class"] is None
        for e in out.events:
            if e.type == "classified":
                assert e.values["dr_mm"] < 2 * Config().control.dr_mm  # only just above dr
    assert unclassified >= 5


def test_exp1_paper_box_soft_through_lift_and_twist():
    r = _run("exp1-paper-box").result
    assert r["object_class"] == "soft"
    assert not r["crushed"] and not r["dropped"] and not r["estop"]
    assert r["object_lifted_mm"] > 12.0
    assert r["max_element_true_n"] < 1.8


def test_exp2_paper_cup_holds_through_three_pours_slipping_after_each_R8_R10():
    # The paper's rules (grip adaptation off): each pour makes the cup slip; a finger below
    # F1 at the slip re-pushes (R10), one at F1 does not (R8 bounds it). Whether a finger
    # is just below or at F1 at a pour's slips varies by a few mN (the 55 s pour's slips
    # find both at F1). With adaptation on, a raised grip may hold a pour without slipping.
    cfg = Config()
    cfg.control.grip_adaptation = False
    out = run_scenario(load_scenario("exp2-paper-cup"), cfg)
    r = out.result
    assert r["object_class"] == "soft"
    assert not r["crushed"] and not r["dropped"] and not r["estop"]
    assert r["object_lifted_mm"] > 18.0
    f1_n = cfg.control.f1_n
    repushed = {(e.finger, e.t_ns) for e in out.events if e.type == "repush_start"}
    pushes_after = 0
    for pour_s in (40.0, 55.0, 70.0):
        slips = [
            e for e in out.events if e.type == "slip" and pour_s <= e.t_ns / 1e9 < pour_s + 3.0
        ]
        assert slips, f"no slip detected after the pour at {pour_s} s"
        for e in slips:
            if e.values["repush"]:  # R10: below F1, a re-push at that sample
                assert e.values["fn_n"] < f1_n and (e.finger, e.t_ns) in repushed, e
                pushes_after += 1
            else:  # R8: at F1 already
                assert e.values["fn_n"] >= f1_n, e
    assert pushes_after >= 1  # R10 is exercised
    assert r["max_element_true_n"] < 1.8


def test_exp2_paper_cup_grip_adaptation_raises_the_grip_after_pours_without_crushing():
    """Grip adaptation (docs/state-machine.md item 14): the cup (crush force 2.0 N side
    force) is neither crushed nor dropped, with no more slips than under the paper's rules;
    the stop force (Σ fn) rises after the pours, only ever within grip_squeeze_max_n, and
    each change is a `grip` event with its reason."""
    cfg = Config()
    out = run_scenario(load_scenario("exp2-paper-cup"), cfg)
    r = out.result
    assert not r["crushed"] and not r["dropped"] and not r["estop"]
    assert r["max_grip_n"] < 2.0 and r["object_lifted_mm"] > 18.0
    # No more slips than the 30 of the paper's rules before this option existed (the issue's
    # figure); the paper's rules give 23 with today's controller samples and centroid.
    assert r["slip_events"] <= 30
    grips = [e for e in out.events if e.type == "grip"]
    reasons = ("load", "margin", "slip", "load_gone")
    assert grips and all(e.values["reason"] in reasons for e in grips)
    raised_after = {
        pour for pour in (40.0, 55.0, 70.0) for e in grips if pour <= e.t_ns / 1e9 < pour + 3.0
    }
    assert len(raised_after) >= 2
    assert max(e.values["stop_n"] for e in grips) <= cfg.control.grip_squeeze_max_n
