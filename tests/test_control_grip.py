"""Grip adaptation (`control.grip_adaptation`, tactiled.control.grip) against GraspController.

A soft or medium object is held at a fingertip total force Σ fn that starts low and follows
the load once it is lifted: raised when the friction-cone margin of a fingertip falls or it
slips, lowered one step at a time when the load went away, bounded by the squeeze limits
(Σ fn, the finger's travel into the wall, the class ceiling on Fmax); the lift is paced by
the grip (load phase). Every change is a `grip` event with its reason. Off, the controller
is the paper's (docs/state-machine.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tactiled.config import ConfigError, ControlConfig, parse_config
from tactiled.control import GraspController
from tactiled.control import grip as gr
from tactiled.control import probe as pr
from tactiled.types import CommandKind, DriveState, ServoFeedback
from tests.helpers import MS, X_MM, Rig, feed, held_and_lifted, touch_and_classify, vel


def test_off_is_the_papers_controller_event_for_event():
    """grip_adaptation false: a lifted soft object whose load rises and slips is held at F1
    (R8) and re-pushed only by R10, exactly as without the option — no grip events."""
    rig, t = held_and_lifted(grip_adaptation=False)
    feed(rig, t + 100, 0.5, 0.45)
    feed(rig, t + 200, 0.5, 0.45, x_mm=X_MM + 0.02)  # a slip at F1: R8 bounds it
    kinds = {e["type"] for e in rig.events}
    assert not kinds & {"grip", "grip_ceiling", "repush_speed", "eased"}
    assert rig.c.phase("left") == "hold" and "grip" not in rig.c.status()
    slips = rig.of("slip")
    assert slips and all(e["repush"] is False for e in slips)


def test_falling_margin_raises_the_stop_force_to_the_grip_the_load_needs_and_re_pushes():
    """Shear 0.45 N on 0.5 N normal: ratio 0.9, above the prior μ 0.7 — the contact carries
    it, so μ ≥ 0.9, and the margin 1 − 0.9/0.9 = 0 is below grip_margin: the stop force
    (Σ fn) rises to the grip with HELD_RAISE × that margin at this load, 0.45 / (0.9 · 0.625), and
    both fingers re-push at the soft velocity toward it."""
    rig, t = held_and_lifted(grip_ceiling_soft_n=1.7)  # one element: Fmax = Σ fn
    cfg = rig.c.cfg
    feed(rig, t + 100, 0.5, 0.45)
    (ev,) = rig.of("grip")
    assert ev["reason"] == "margin" and ev["previous_n"] == cfg.grip_hold_start_n
    expect = 0.45 / (0.9 * (1 - gr.HELD_RAISE * cfg.grip_margin))
    assert ev["stop_n"] == pytest.approx(expect, abs=1e-6)
    assert ev["friction"] == pytest.approx(0.9)
    assert rig.c.phase("left") == rig.c.phase("right") == "repush"
    cmds = rig.cycle(t + 110)
    assert vel(cmds["left"]) == pytest.approx(cfg.vp_mm_s * cfg.velocity_ratio.soft)
    # the raised stop force is R8's stop now
    feed(rig, t + 150, ev["stop_n"], 0.45)
    stops = [e for e in rig.of("repush_stop") if e["t_ns"] > ev["t_ns"]]
    assert {e["finger"] for e in stops} == {"left", "right"}
    assert all(e["reason"] == "grip" and e["limit_n"] == ev["stop_n"] for e in stops)


def test_no_finger_passes_the_class_ceiling_and_the_shortfall_is_reported():
    """However high the load, a soft fingertip's Fmax stops at grip_ceiling_soft_n (< F2,
    the R9 force of soft objects; `repush_stop` reason `ceiling`), the stop force (Σ fn)
    never passes grip_squeeze_max_n, and `grip_ceiling` is reported once, naming the limit."""
    rig, t = held_and_lifted()
    cfg = rig.c.cfg
    fn = 0.5
    for k in range(1, 20):
        feed(rig, t + 100 * k, fn, 0.9 * fn + 0.2)
        fn = min(fn + 0.05, cfg.grip_ceiling_soft_n)
    raises = rig.of("grip")
    assert raises and all(e["stop_n"] > e["previous_n"] for e in raises)
    assert max(e["stop_n"] for e in raises) <= cfg.grip_squeeze_max_n
    assert {e["reason"] for e in rig.of("repush_stop")} >= {"ceiling"}
    (ceiling,) = rig.of("grip_ceiling")
    assert ceiling["limit"] == "ceiling"
    assert cfg.grip_ceiling_soft_n < cfg.f2_n and not rig.of("estop")


def test_a_slip_at_a_ratio_that_stopped_growing_teaches_mu_and_raises():
    """Held up (the lift done): a centroid change (R10) of a finger that held still for a
    whole sample while its shear/normal ratio did not grow — the contact slipped at that
    ratio, so μ is that ratio."""
    rig, t = held_and_lifted()
    feed(rig, t + 100, 0.5, 0.15)  # ratio 0.3: margin 1 − 0.3/0.7 above grip_margin
    rig.cycle(t + 2100)  # 8 mm at 4 mm/s (by time: no lift feedback): done
    assert rig.of("lift_done")[-1]["completed"] is True
    feed(rig, t + 2200, 0.5, 0.15)
    assert not rig.of("grip")
    feed(rig, t + 2300, 0.5, 0.15, x_mm=X_MM + 0.02)  # slip at the same ratio
    ev = rig.of("grip")[0]
    assert ev["reason"] == "slip" and ev["friction"] == pytest.approx(0.3)


def test_no_adaptation_before_the_lift_the_table_carries_the_load():
    """On the table a squeezed tilted wall shears the elements (a wedge): not a load the
    grip must carry, so the stop force stays where it is until a lift starts."""
    rig = Rig()
    t = touch_and_classify(rig, {"left": 0.02, "right": 0.02})
    feed(rig, t + 10, 0.5, 0.0)
    for k in range(1, 5):
        feed(rig, t + 100 * k, 0.5, 0.45)
    assert not rig.of("grip") and rig.c.phase("left") == "hold"


def test_load_gone_lowers_the_stop_force_slowly_and_the_finger_eases_to_it():
    """After a raise, a load that stays below grip_relax_load_ratio of its peak for
    grip_relax_s lowers the stop force one step (`load_gone`); the fingers above it open at
    the class velocity (`ease`) until Σ fn is down to it (`eased`), never below
    grip_hold_start_n."""
    rig, t = held_and_lifted(grip_ceiling_soft_n=1.7)  # one element: Fmax = Σ fn
    cfg = rig.c.cfg
    feed(rig, t + 100, 0.5, 0.45)
    stop = rig.of("grip")[0]["stop_n"]
    feed(rig, t + 150, stop, 0.45)  # both at the raised stop force
    feed(rig, t + 200, stop, 0.45)  # landed: what the new grip's crosstalk adds is tared
    rig.cycle(t + 2100)  # the lift is done (by time): the object is set down
    k = 22
    while not [e for e in rig.of("grip") if e["reason"] == "load_gone"]:
        feed(rig, t + 100 * k, stop, 0.05)
        k += 1
        assert k < 100
    low = [e for e in rig.of("grip") if e["reason"] == "load_gone"][0]
    assert low["stop_n"] == pytest.approx(stop - cfg.grip_step_n)
    calm_from = t + 2200
    assert low["t_ns"] >= round((calm_from + cfg.grip_relax_s * 1000) * MS)
    assert rig.c.phase("left") == "ease"
    cmds = rig.cycle(t + 100 * k + 5)
    assert vel(cmds["left"]) == pytest.approx(-cfg.vp_mm_s * cfg.velocity_ratio.soft)
    feed(rig, t + 100 * k + 10, low["stop_n"] - 0.001, 0.05)
    assert [e["finger"] for e in rig.of("eased")] == ["left", "right"]
    assert rig.c.phase("left") == "hold" and rig.cycle(t + 100 * k + 20)["left"].kind is (
        CommandKind.HOLD
    )


def test_hard_objects_keep_F2_whatever_the_load():
    """Hard: the ceiling is F2 (R8), so the stop force never changes."""
    rig = Rig()
    t = touch_and_classify(rig, {"left": 0.3, "right": 0.3})
    assert rig.c.object_class == "hard"
    feed(rig, t + 10, 1.8, 0.0)
    assert rig.op("lift", t + 20, 8.0, 4.0)
    for k in range(1, 6):
        feed(rig, t + 100 * k, 1.8, 1.7, x_mm=X_MM + 0.01 * k)
    assert not rig.of("grip") and not rig.of("grip_ceiling")


def test_faster_soft_hold_doubles_the_re_push_while_delta_f_stays_near_zero():
    """A soft re-push whose ΔF over the progress time stays below repush_speedup_below_n
    doubles its velocity each sample up to repush_speedup_max × the soft velocity, and
    halves it again once ΔF reaches twice that."""
    rig = Rig()
    cfg = rig.c.cfg
    t = touch_and_classify(rig, {"left": 0.02, "right": 0.02})
    soft_v = cfg.vp_mm_s * cfg.velocity_ratio.soft
    f = 0.1  # below grip_hold_start_n: the re-push goes on
    for k in range(1, 5):  # ΔF 0.005 N per 100 ms: near zero
        f += 0.005
        feed(rig, t + 100 * k, f, 0.0)
    factors = [e["factor"] for e in rig.of("repush_speed", "left")]
    assert factors == [2.0, 4.0, 8.0] and cfg.repush_speedup_max == 8.0  # capped there
    assert vel(rig.cycle(t + 450)["left"]) == pytest.approx(soft_v * cfg.repush_speedup_max)
    feed(rig, t + 500, f + 0.1, 0.0)  # ΔF 0.1 N: the wall stiffens
    assert rig.of("repush_speed", "left")[-1]["factor"] == 4.0


def test_cone_load_is_the_vector_sum_so_radial_crosstalk_cancels():
    """Symmetric radial shear (dome crosstalk) sums to nothing; the weight's does not."""
    fn = np.array([0.2, 0.2, 0.2, 0.2])
    radial = np.array([[0.05, 0.0], [-0.05, 0.0], [0.0, 0.05], [0.0, -0.05]])
    assert gr.cone_load(fn, radial) == pytest.approx((0.0, 0.8))
    weight = radial + np.array([0.0, -0.1])
    assert gr.cone_load(fn, weight) == pytest.approx((0.4, 0.8))


@pytest.mark.parametrize(
    "text, key",
    [
        ("control: {grip_ceiling_soft_n: 1.8}", "control.grip_ceiling_soft_n"),
        ("control: {grip_ceiling_medium_n: 0.4}", "control.grip_ceiling_medium_n"),
    ],
)
def test_a_ceiling_outside_f1_to_f2_is_refused_naming_the_key(text, key):
    with pytest.raises(ConfigError, match=key) as e:
        parse_config(text, "x.yaml")
    assert "\n" not in str(e.value)


def test_off_status_has_no_grip_and_on_reports_it():
    on = GraspController(ControlConfig())
    off = GraspController(dataclasses.replace(ControlConfig(), grip_adaptation=False))
    assert on.status()["grip"]["friction"] == ControlConfig().grip_friction_initial
    assert "grip" not in off.status()


# ----------------------------------------------------------- least grip, squeeze limits, load phase
def fb(**positions_mm) -> dict[str, ServoFeedback]:
    return {
        a: ServoFeedback(0, p, 0.0, DriveState.OPERATION_ENABLED) for a, p in positions_mm.items()
    }


@pytest.mark.parametrize("adapt", [True, False])
def test_a_soft_object_is_held_at_the_least_total_force_not_at_F1(adapt):
    """On: a soft object's re-push stops when the fingertip's Σ fn reaches grip_hold_start_n,
    with Fmax far below F1 (a very soft wall under a wide contact). Off: the paper's R8
    stop on Fmax = F1 only, so the same reading keeps the re-push going."""
    rig = Rig(grip_adaptation=adapt)
    t = touch_and_classify(rig, {"left": 0.02, "right": 0.02})
    total = rig.c.cfg.grip_hold_start_n
    for f in ("left", "right"):
        rig.feed(f, t + 10, 0.2, x_mm=X_MM, ftotal_n=total)
    if adapt:
        stops = rig.of("repush_stop")
        assert {e["finger"] for e in stops} == {"left", "right"}
        assert all(e["reason"] == "grip" and e["limit_n"] == total for e in stops)
        assert rig.c.phase("left") == "hold" and rig.c.status()["grip"]["stop_n"] == total
    else:
        assert not rig.of("repush_stop") and rig.c.phase("left") == "repush"


def test_a_finger_never_pushes_a_soft_wall_past_the_travel_limit():
    """The finger's travel since contact (its feedback position) bounds the wall's deflection:
    at grip_wall_travel_max_mm the re-push stops (`wall_travel`), whatever Σ fn reads."""
    rig = Rig()
    limit_mm = rig.c.cfg.grip_wall_travel_max_mm
    rig.cycle(-60, fb(left=2.0, right=2.0, lift=0.0))  # positions at contact
    t = touch_and_classify(rig, {"left": 0.02, "right": 0.02})
    rig.cycle(t + 5, fb(left=2.0 + limit_mm - 0.01, right=2.0 + limit_mm - 0.01, lift=0.0))
    rig.both(t + 10, 0.12)  # Σ fn barely rose since contact: the travel is the deflection
    assert rig.c.phase("left") == "repush"
    rig.cycle(t + 15, fb(left=2.0 + limit_mm, right=2.0 + limit_mm, lift=0.0))
    rig.both(t + 20, 0.12)
    stops = rig.of("repush_stop")
    assert [e["reason"] for e in stops] == ["wall_travel", "wall_travel"]
    assert rig.c.phase("left") == rig.c.phase("right") == "hold"


def test_a_very_soft_wall_counts_what_it_was_pushed_in_before_the_contact_read():
    """Σ fn 0.1 N at contact and 0.2 N after 3 mm: the wall's line through zero force says it
    is pushed in 6 mm, not 3 — the re-push stops when that estimate reaches the limit."""
    rig = Rig()
    limit_mm = rig.c.cfg.grip_wall_travel_max_mm
    rig.cycle(-60, fb(left=2.0, right=2.0, lift=0.0))
    t = touch_and_classify(rig, {"left": 0.0, "right": 0.0})
    rig.cycle(t + 5, fb(left=5.0, right=5.0, lift=0.0))
    rig.both(t + 10, 0.2)  # 3 mm · 0.2 / 0.1 = 6 mm: below the limit
    assert rig.c.phase("left") == "repush" and not rig.of("repush_stop")
    travel = limit_mm / 2 + 0.01
    rig.cycle(t + 15, fb(left=2.0 + travel, right=2.0 + travel, lift=0.0))
    rig.both(t + 20, 0.2)
    assert [e["reason"] for e in rig.of("repush_stop")] == ["wall_travel", "wall_travel"]


def lift_speed(rig: Rig, t_ms: float, lift_mm: float, fingers_mm: float = 2.5) -> float:
    cmds = rig.cycle(t_ms, fb(left=fingers_mm, right=fingers_mm, lift=lift_mm))
    return vel(cmds["lift"]) or 0.0


def lifted_soft(adapt: bool = True, fingers_mm: float = 2.5, **overrides) -> tuple[Rig, float]:
    """A soft object held at its stop force, fingers and lift with feedback positions, the
    lift (8 mm at 4 mm/s) started: (rig, time ms)."""
    rig = Rig(grip_adaptation=adapt, **overrides)
    rig.cycle(-60, fb(left=2.0, right=2.0, lift=0.0))  # the fingers' positions at contact
    t = touch_and_classify(rig, {"left": 0.02, "right": 0.02})
    rig.cycle(t + 5, fb(left=fingers_mm, right=fingers_mm, lift=0.0))
    feed(rig, t + 10, 0.5, 0.0)
    assert rig.op("lift", t + 20, 8.0, 4.0)
    return rig, t


def sample(
    rig: Rig, t_ms: float, lift_mm: float, fn: float, shear: float, fingers_mm: float = 2.5
) -> float:
    """The lift's position, then a sensor sample of both fingers: the lift speed after it."""
    lift_speed(rig, t_ms - 5, lift_mm, fingers_mm)
    feed(rig, t_ms, fn, shear)
    return lift_speed(rig, t_ms + 5, lift_mm, fingers_mm)


def test_the_load_phase_raises_until_the_load_no_longer_follows_the_grip():
    """The lift starts at grip_load_speed_mm_s. The load rises with it, then stays flat for
    PROBE_MM: a plateau — carried or sliding? The stop force rises by PROBE_RAISE (reason
    `load`) while the lift holds still. The load then rises again (it was sliding): at the
    next plateau another raise. Flat over PROBE_MM after a raise has landed: the weight is
    carried, and the lift goes on at the requested speed."""
    rig, t = lifted_soft(grip_ceiling_soft_n=1.7)  # one element: Fmax = Σ fn here
    cfg = rig.c.cfg
    slow = cfg.grip_load_speed_mm_s
    assert lift_speed(rig, t + 30, 0.0) == slow < 4.0
    assert sample(rig, t + 100, 0.2, 0.5, 0.1) == slow  # rising
    assert sample(rig, t + 200, 0.4, 0.5, 0.2) == slow
    assert sample(rig, t + 300, 0.6, 0.5, 0.2) == slow  # flat, not yet over PROBE_MM
    assert not rig.of("grip")
    assert sample(rig, t + 400, 0.8, 0.5, 0.2) == 0.0  # plateau: raise, the lift waits
    (ev,) = rig.of("grip")
    stop = ev["stop_n"]
    assert ev["reason"] == "load" and stop == pytest.approx(0.5 * gr.PROBE_RAISE, abs=1e-6)
    assert rig.c.phase("left") == rig.c.phase("right") == "repush"
    feed(rig, t + 450, stop, 0.2)  # the re-pushes land
    assert rig.c.phase("left") == "hold"
    assert sample(rig, t + 500, 0.8, stop, 0.2) == slow  # settled: the lift goes on
    assert sample(rig, t + 600, 1.0, stop, 0.3) == slow  # the load follows: it slid
    sample(rig, t + 700, 1.2, stop, 0.3)
    assert sample(rig, t + 800, 1.4, stop, 0.3) == 0.0  # plateau again: raise again
    assert [e["reason"] for e in rig.of("grip")] == ["load", "load"]
    stop2 = rig.of("grip")[-1]["stop_n"]
    assert stop2 == pytest.approx(stop * gr.PROBE_RAISE, abs=1e-6)
    feed(rig, t + 850, stop2, 0.3)
    assert sample(rig, t + 900, 1.4, stop2, 0.3) == slow
    sample(rig, t + 1000, 1.6, stop2, 0.3)
    assert sample(rig, t + 1100, 1.8, stop2, 0.3) == 4.0  # flat after a raise: carried
    assert len(rig.of("grip")) == 2 and not rig.of("grip_limit")


def test_off_the_lift_runs_at_the_requested_speed_throughout():
    rig, t = lifted_soft(adapt=False)
    assert lift_speed(rig, t + 30, 0.0) == 4.0
    assert sample(rig, t + 100, 0.4, 0.5, 0.2) == 4.0
    assert sample(rig, t + 400, 1.6, 0.5, 0.2) == 4.0 and not rig.of("grip")


def at_the_travel_limit_with_a_plateau() -> tuple[Rig, float, float]:
    """A soft object held at the wall-travel limit, lifted until its load stays flat: the
    plateau that no raise can probe. (rig, time ms of the last sample, lift mm there)."""
    limit_mm = ControlConfig().grip_wall_travel_max_mm
    rig, t = lifted_soft(fingers_mm=2.0 + limit_mm)
    assert [e["reason"] for e in rig.of("repush_stop")] == ["wall_travel"] * 2
    for k, load in enumerate((0.1, 0.2, 0.2, 0.2, 0.2), start=1):
        sample(rig, t + 100 * k, 0.2 * k, 0.2, load, 2.0 + limit_mm)
    return rig, t + 500, 1.0


def test_a_plateau_at_a_limit_is_probed_by_lowering_the_lift():
    """At the wall-travel limit the grip cannot rise to tell a slide from a carried weight:
    the lift comes down REVERSE_MM at REVERSE_SPEED_MM_S (`grip_probe` stage `lower`, naming
    the limit), and holds still at the bottom — judged from the highest point it reached."""
    rig, t, top = at_the_travel_limit_with_a_plateau()
    fingers = 2.0 + ControlConfig().grip_wall_travel_max_mm
    (probe,) = rig.of("grip_probe")
    assert probe["stage"] == "lower" and probe["limit"] == "wall_travel"
    assert probe["load_n"] == pytest.approx(0.4)
    assert not rig.of("grip_limit") and not rig.of("lift_done")
    top += 0.05  # the lift ran on for a cycle: the probe goes down from there
    assert lift_speed(rig, t + 10, top, fingers) == -pr.REVERSE_SPEED_MM_S
    assert lift_speed(rig, t + 20, top - pr.REVERSE_MM + 0.01, fingers) < 0
    assert lift_speed(rig, t + 30, top - pr.REVERSE_MM, fingers) == 0.0  # at the bottom
    assert lift_speed(rig, t + 40, top - pr.REVERSE_MM - 0.02, fingers) == 0.0  # stays


def probe_to_the_verdict(rig: Rig, t: float, top: float, load_n: float) -> None:
    fingers = 2.0 + ControlConfig().grip_wall_travel_max_mm
    bottom = top - pr.REVERSE_MM
    lift_speed(rig, t + 30, bottom, fingers)
    sample(rig, t + 100, bottom, 0.2, load_n, fingers)  # the first sample at the bottom
    assert len(rig.of("grip_probe")) == 1  # not yet judged: it settles first
    sample(rig, t + 100 + pr.REVERSE_SETTLE_S * 1000, bottom, 0.2, load_n, fingers)


def test_a_plateau_whose_load_unwinds_when_lowered_was_a_slide_and_the_lift_is_abandoned():
    """Lowered, the load falls from 0.2 to 0.05 N a fingertip: the elements unwound — the
    object rests on the table and the contact slid. No raise can stop that at the limit: the
    lift is abandoned (`lift_done` not completed) and `grip_limit` names the limit; the
    fingers keep holding below every limit and the lift holds still."""
    rig, t, top = at_the_travel_limit_with_a_plateau()
    probe_to_the_verdict(rig, t, top, 0.05)
    verdict = rig.of("grip_probe")[-1]
    assert verdict["stage"] == "sliding" and verdict["limit"] == "wall_travel"
    assert verdict["unwound"] == pytest.approx((0.4 - 0.1) / 0.4, abs=1e-3)
    (limit,) = rig.of("grip_limit")
    assert limit["limit"] == "wall_travel" and limit["slip"] is True
    (done,) = rig.of("lift_done")
    assert done["completed"] is False and "wall_travel" in done["reason"]
    assert rig.c.phase("left") == rig.c.phase("right") == "hold"
    assert rig.cycle(t + 400)["lift"].kind is CommandKind.HOLD
    assert not rig.of("estop")


def test_a_plateau_whose_load_stays_when_lowered_is_carried_and_the_lift_goes_on():
    """Lowered, the load stays at 0.2 N a fingertip: the object came down with the fingers —
    carried, at the grip the limit allows. The load phase ends there and the lift goes on at
    the requested speed; the stop force never rose past what the fingers could push to."""
    rig, t, top = at_the_travel_limit_with_a_plateau()
    probe_to_the_verdict(rig, t, top, 0.2)
    verdict = rig.of("grip_probe")[-1]
    assert verdict["stage"] == "carried" and verdict["unwound"] == pytest.approx(0.0, abs=1e-6)
    assert not rig.of("grip_limit") and not rig.of("lift_done")
    fingers = 2.0 + ControlConfig().grip_wall_travel_max_mm
    assert lift_speed(rig, t + 300, top - pr.REVERSE_MM, fingers) == 4.0
    assert rig.c.phase("left") == rig.c.phase("right") == "hold"


def test_held_up_at_a_limit_a_short_margin_is_reported_once_and_raises_nothing():
    """Carried at the wall-travel limit and lifted: a load that leaves the margin short asks
    for more grip than any finger can push to. It is reported once (`grip_ceiling`, naming
    the limit) and the stop force stays — no `grip` events without effect."""
    rig, t, top = at_the_travel_limit_with_a_plateau()
    probe_to_the_verdict(rig, t, top, 0.2)
    fingers = 2.0 + ControlConfig().grip_wall_travel_max_mm
    lift_speed(rig, t + 300, 8.0, fingers)  # the lift has gone its 8 mm
    assert rig.of("lift_done")[-1]["completed"] is True
    stop = rig.c.status()["grip"]["stop_n"]
    before = len(rig.of("grip"))  # the load phase's blocked raise at the plateau
    for k in range(1, 8):
        sample(rig, t + 300 + 100 * k, 8.0, 0.2, 0.2 + 0.02 * k, fingers)
    (ceiling,) = rig.of("grip_ceiling")
    assert ceiling["limit"] == "wall_travel" and ceiling["slip"] is False
    assert len(rig.of("grip")) == before and rig.c.status()["grip"]["stop_n"] == stop


def test_a_lift_asked_again_after_a_slide_is_probed_again():
    """After the abandoned lift the operator asks again: the new lift's plateau at the limit
    is probed anew (one probe per lift), not left waiting on the last one's verdict."""
    rig, t, top = at_the_travel_limit_with_a_plateau()
    probe_to_the_verdict(rig, t, top, 0.05)
    assert rig.of("grip_limit")
    fingers = 2.0 + ControlConfig().grip_wall_travel_max_mm
    assert rig.op("lift", t + 300, 8.0, 4.0)
    start = top - pr.REVERSE_MM
    for k, load in enumerate((0.1, 0.2, 0.2, 0.2, 0.2), start=1):
        sample(rig, t + 300 + 100 * k, start + 0.2 * k, 0.2, load, fingers)
    stages = [e["stage"] for e in rig.of("grip_probe")]
    assert stages == ["lower", "sliding", "lower"]
