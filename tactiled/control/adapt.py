"""`grip_adaptation` at a sensor sample: the decisions of `tactiled.control.grip` applied to
the fingers (the faster soft hold, the stop force raised or lowered, the ceiling reported).
A function of the grasp state (tactiled.control.state); the adapter itself stays pure.
"""

from __future__ import annotations

import math
from typing import Any

from tactiled.control import grip as gr
from tactiled.control import lift as lf
from tactiled.control import probe as pr
from tactiled.control import stiffness as st
from tactiled.control import transitions as tr
from tactiled.control.finger import GRIPPING, Finger
from tactiled.control.state import GraspState, Urgent
from tactiled.control.stops import grip_at_stop
from tactiled.types import TactileReading


def at_sample(
    s: GraspState, f: Finger, t_ns: int, reading: TactileReading, slipped: bool, urgent: Urgent
) -> None:
    """At a sensor sample of `f`: the faster soft hold, then the stop force from the
    friction-cone margin or the slip."""
    cls = s._object_class
    if cls not in gr.ADAPTED:
        return
    if f.phase == tr.REPUSH and s._clock.press_window(f, f.samples[-1][0]) == "full":
        speed = gr.speedup(f.speed, f.delta_f_n, s.cfg)
        if speed != f.speed:
            f.speed = speed
            values = {"delta_f_n": f.delta_f_n, "factor": speed}
            values["velocity_mm_s"] = s._push_velocity_mm_s(f)
            s._emit("repush_speed", t_ns, f.name, values)
            s._update(f, urgent)
    grip = s._grip
    if grip.lifting and grip_at_stop(s):
        grip.on_held(cls)
    if f.phase not in GRIPPING:
        return
    change = grip.on_sample(
        f.name,
        t_ns,
        cls,
        reading.fn_n,
        reading.ft_n,
        slipped,
        len(s._f),
        settled=not s._raising(),
        lift_mm=s._lift_moved_mm(),
        blocked=grip.held and all(_limit(s, g, cls) is not None for g in s._f.values()),
    )
    if change is not None:
        s._emit(
            "grip",
            t_ns,
            f.name,
            {
                "reason": change.reason,
                "stop_n": change.stop_n,
                "previous_n": change.previous_n,
                "margin": round(change.margin, 4),
                "friction": round(change.friction, 4),
                "stiffness": cls,
            },
        )
        for g in s._f.values():
            if g.phase in (tr.HOLD, tr.EASE) and s._below_stop(g, cls, s._stop_force(cls)[0]):
                s._go(g, "grip_raise", tr.REPUSH, t_ns)
                v = st.repush_velocity_mm_s(cls, s.cfg)
                g.speed = grip.raise_factor(g.name, s._position_mm, v)
                grip.raising.add(g.name)
                s._emit_repush_start(g, t_ns, "grip")
                s._update(g, urgent)
            elif g.phase == tr.HOLD and grip.above_stop(g.name):
                s._go(g, "grip_lower", tr.EASE, t_ns)
                s._update(g, urgent)
    rv = grip.judged
    if rv is not None:
        grip.judged = None
        verdict = "carried" if rv.carried else "sliding"
        values = {"stage": verdict, "limit": rv.limit, "kept": round(rv.kept or 0.0, 4)}
        values["unwound"] = round(rv.unwound or 0.0, 4)
        values["slips"] = max(rv.slips.values(), default=0)
        s._emit("grip_probe", t_ns, f.name, {**values, "stop_n": grip.hold_n})
    short, slip = grip.short(f.name)
    if short and grip.held and not s._raising():
        _at_limit(s, f, t_ns, cls, slip)


def _at_limit(s: GraspState, f: Finger, t_ns: int, cls: str | None, slipped: bool) -> None:
    """Short of margin with no finger pushing: a limit keeps the grip where it is. A slip
    there abandons the lift (`grip_limit`: the object cannot be held within the limits);
    a short margin alone lets the lift go on at the margin it has (`grip_ceiling`)."""
    g = s._grip
    limits = {h.name: _limit(s, h, cls) for h in s._f.values()}
    why = next((w for w in limits.values() if w is not None), None)
    if why is None and g.at_squeeze_max():
        why = "squeeze"
    if why is None:
        return
    values = {"limit": why, "stop_n": g.hold_n, "stiffness": cls, "slip": slipped}
    values["margin"] = g.margins.get(f.name)
    if slipped and g.reverse is None and g.start_reverse(why, s._lift_moved_mm()):
        # a plateau no raise can probe: the reverse probe tells a carried weight from a slide
        load_n = sum(math.hypot(*v) for v in g.reverse.loads.values())
        probe = {"stage": "lower", "limit": why, "mm": pr.REVERSE_MM, "load_n": round(load_n, 4)}
        s._emit("grip_probe", t_ns, f.name, {**probe, "stop_n": g.hold_n})
        return
    if slipped and g.reverse is not None and g.reverse.kept is None:
        return  # the reverse probe is under way
    if slipped:
        if not g.limit_reported:
            g.limit_reported = True
            s._emit("grip_limit", t_ns, f.name, values)
        lf.cancel(s, t_ns, f"grip_limit: {why}")
        g.held = g.lifting = False  # no adapting at the limits: until the next lift
        return
    g.release_short()
    if not g.ceiling_reported:
        g.ceiling_reported = True
        s._emit("grip_ceiling", t_ns, f.name, values)


def _limit(s: GraspState, f: Finger, cls: str | None) -> str | None:
    """The squeeze limit that keeps `f` from pressing harder, or None."""
    return s._grip.limit(f.name, cls, s._position_mm, f.fn_n)


def status(s: GraspState) -> dict[str, Any]:
    """The adapter's part of the controller's status (empty when it is off)."""
    if not s._grip.enabled:
        return {}
    g = s._grip
    return {"grip": {"stop_n": g.hold_n, "friction": g.friction, "margins": dict(g.margins)}}
