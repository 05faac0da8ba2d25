"""The reverse probe through the whole twin (imaging, control, CAN; docs/state-machine.md
item 14): a load-phase plateau at the wall-travel limit, where no raise can tell a carried
weight from a slide, is told by lowering the lift. Two objects of the 200-object sweep
(docs/sweep-results.md), at the sweep's 320×240 / 30 fps.
"""

from __future__ import annotations

from tactiled.sim.sweep import random_objects, run_one


def sweep_object(seed: int):
    objs = {s: o for o, s in random_objects(200, 7)}
    return run_one((objs[seed], seed, True, True))


def test_a_very_soft_wall_carried_at_its_travel_limit_is_lifted_not_crushed():
    """Seed 70193: a 7 g box of 0.050 N/mm, pushed to the wall-travel limit before the lift.
    Its plateau's load stays when the lift comes down: carried — lifted, neither dropped
    nor crushed (left on the table, reported `wall_travel`, before the probe)."""
    r = sweep_object(70193)
    assert r["grip_probe"] == ["carried:wall_travel"]
    assert r["outcome"] == "lifted" and r["grip_limit"] is None
    assert r["max_grip_n"] < r["object"]["crush_force_n"]


def test_a_very_soft_wall_that_slides_at_its_travel_limit_is_left_and_reported():
    """Seed 70169: a 51 g box of 0.031 N/mm, whose weight at μ_s needs 8 mm of wall
    deflection — more than the travel limit allows. Its plateau's load unwinds when the lift
    comes down: a slide — the lift is abandoned and reported, the wall not crushed."""
    r = sweep_object(70169)
    assert r["grip_probe"] == ["sliding:wall_travel"]
    assert r["outcome"] == "not lifted" and r["grip_limit"] == "wall_travel"
    assert r["max_grip_n"] < r["object"]["crush_force_n"]
