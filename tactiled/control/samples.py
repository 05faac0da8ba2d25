"""What a finger does at contact (R1) and at each sensor sample after it: contact loss, the
stiffness distinction (R2–R4) and its fusion (R6), the slip re-push (R10), the grip
adaptation. The measurement itself (ΔF, dr) is `tactiled.control.finger.SampleClock`;
these are functions of the grasp state (tactiled.control.state).
"""

from __future__ import annotations

from typing import Any

from tactiled.control import adapt
from tactiled.control import stiffness as st
from tactiled.control import transitions as tr
from tactiled.control.finger import Finger
from tactiled.control.state import GraspState, Urgent
from tactiled.control.stops import classified, coupled, finger_at_stop, limit_class
from tactiled.types import TactileReading


def on_contact(s: GraspState, f: Finger, t_ns: int, instant: int, reading: TactileReading) -> None:
    """R1: touch softly until classified, else re-push at the object's class velocity; the
    contact reading is sample 0 of the finger's sample clock."""
    s._emit("contact", t_ns, f.name, {"fmax_n": f.fmax_n})
    s._grip.on_contact(f.name, s._position_mm[f.name])
    if s._object_class is None:
        s._go(f, "contact", tr.TOUCH, t_ns)
    else:
        s._go(f, "contact", tr.REPUSH, t_ns)
        s._emit_repush_start(f, t_ns, "contact")
    s._clock.start(f, instant, reading)


def on_sample(
    s: GraspState, f: Finger, t_ns: int, instant: int, reading: TactileReading, urgent: Urgent
) -> None:
    """Sensor-sample logic of an in-contact finger: contact loss, R2–R4, R6, R10."""
    if f.phase == tr.APPROACH:
        return  # paper timing: nothing to sample before contact
    cfg = s.cfg
    fused = s._object_class is not None
    if f.fmax_n < cfg.contact_n:
        if not fused and f.phase in (tr.TOUCH, tr.HOLD):
            s._go(f, "contact_lost", tr.APPROACH, t_ns)
            s._clock.stop(f)
            if cfg.paper_timing:
                f.next_sample_ns = instant + s._clock.interval_ns
        elif f.phase == tr.REPUSH:
            s._go(f, "contact_lost", tr.HOLD, t_ns)
            s._emit("repush_stop", t_ns, f.name, {"reason": "contact_lost", "fn_n": f.fn_n})
            s._update(f, urgent)
            f.prev_xy_mm = None
        else:
            f.prev_xy_mm = None  # classified hold: wait for contact, never chase
        return
    m = s._clock.measure(f, instant, reading)
    # R5: a soft finger is never re-checked. R3: distinction only when dr > dr_mm, on
    # the finger's latest stiffness measurement (a stationary finger's ΔF is ~0).
    if not fused and f.cls != st.SOFT and m.moved and f.measured is not None:
        delta_f_n, fmax_n, fref_n, at_ns = f.measured
        f.cls = st.classify(delta_f_n, cfg)  # R4
        classified(
            s, f, t_ns, urgent, delta_f_n, fmax_n, fref_n, measured_t_ns=at_ns, dr_mm=f.dr_mm
        )
    if m.moved and f.phase == tr.HOLD:
        stop_n, _ = s._stop_force(limit_class(s, f))
        # R10 per finger, bounded by R8: its own Fn, or with coupled stops any finger's.
        by = finger_at_stop(s, stop_n, first=f) if coupled(s) else None
        repush = s._below_stop(f, limit_class(s, f), stop_n, s.cfg.grip_step_n / 2) and by is None
        values: dict[str, Any] = {"dr_mm": f.dr_mm, "fn_n": f.fn_n, "repush": repush}
        if by is not None and by is not f:
            values["bound_by"] = by.name
        s._emit("slip", t_ns, f.name, values)
        s._grip.on_slip(f.name)
        if repush and s._object_class is not None:
            s._go(f, "slip", tr.REPUSH, t_ns)
            s._emit_repush_start(f, t_ns, "slip")
            s._update(f, urgent)
        elif repush:  # not classified yet: resume the soft touch (R11)
            s._go(f, "slip", tr.TOUCH, t_ns)
            s._update(f, urgent)
    if s._grip.enabled:
        adapt.at_sample(s, f, t_ns, reading, m.slipped, urgent)
