"""The reverse probe of grip adaptation's load phase (tactiled.control.grip).

At a plateau of the tangential load in the lift's load phase, a raise of the grip tells a
sliding contact (its load follows the grip) from a carried weight (its load does not). Where
a squeeze limit blocks that raise, the probe goes the other way: the lift comes back down
REVERSE_MM. A carried object comes down with the fingers and its load stays; a sliding
contact's object rests on the table, and its elements unwind their shear — the load falls,
or reverses. Pure: positions and times come in, the verdict goes out; GripAdapter acts on it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from tactiled.types import NS_PER_S

REVERSE_MM = 0.15
"""Reverse probe: at a load-phase plateau that no raise can probe (a limit blocks it) the
lift comes back down this far. A carried object comes down with the fingers and its load
stays; a sliding contact's elements (the object rests on the table) unwind their shear by
the element shear stiffness × this (the twin's 0.7 N/mm × 0.15 mm ≈ 0.1 N an element,
about the largest slide shear μ_k · fn of an element at the squeeze limit), so its load
falls or reverses. Less than grip.PROBE_MM, the lift a carried object rose over its
plateau: it stays off the table."""
REVERSE_SPEED_MM_S = 1.0
"""Reverse probe: the lift's speed down. The lift axis stops a few finger cycles after its
command (twin: ≈ 50 ms), so the bottom overshoots by about this × 0.05 s; the probe goes
down from the highest point the lift reached (it runs on for those cycles when the probe
starts)."""
REVERSE_SETTLE_S = 0.1
"""Reverse probe: the lift holds still this long at the bottom before the load is judged
(a sensor sample or two: the readings of the lowered fingers)."""
REVERSE_UNWOUND = 0.1
"""Reverse probe: carried when the load along its direction at the plateau fell by less
than this × Σ fn (over the fingertips). A slide's unwinds by about twice its kinetic shear,
2 μ_k Σ fn ≥ 0.4 Σ fn at the least μ the twin draws (or by the elements' shear stiffness
× REVERSE_MM, more still); a carried one's stays within the shear noise. Judged on the
fall, not on the share kept: a tare left by the grip's crosstalk would keep a share of any
load."""
REVERSE_CREEP_SLIPS = 4
"""Reverse probe: not carried when a finger slipped (dr > dr_mm, R10's slip event) at this
many sensor samples or more while the lift went down and held still (about five samples):
the object creeps through the grip, which a carried one, moving with the fingers, does not.
A very soft wall's contact creeps now and then even when carried: in the sweep, the probes
that found a load kept (its fall below REVERSE_UNWOUND) saw 0–3 slips on a finger where the
object was then lifted (seeds 70153, 70185 with 10–13 % more grip than their weight needs:
3), and 4 on seed 70062 (4 % more grip), which slid out of the fingers during the lift."""


@dataclass
class Reverse:
    """A reverse probe under way (the load phase at a limit) or just judged."""

    limit: str  # the limit that blocked the raise
    from_mm: float  # the lift's travel where it started (the highest since: it runs on)
    loads: dict[str, tuple[float, float]]  # per finger: the load vector at the plateau
    down: bool = False  # the lift reached from_mm − REVERSE_MM
    down_ns: int | None = None  # the first sample at the bottom
    grip_n: float = 0.0  # Σ fn over the fingertips at the plateau
    kept: float | None = None  # the judged share of the load kept (None: not yet judged)
    unwound: float | None = None  # the load's fall along its direction ÷ Σ fn
    slips: dict[str, int] = field(default_factory=dict)  # per finger: samples with a slip

    @property
    def creeping(self) -> bool:
        return max(self.slips.values(), default=0) >= REVERSE_CREEP_SLIPS

    @property
    def carried(self) -> bool:
        return self.unwound is not None and self.unwound < REVERSE_UNWOUND and not self.creeping

    def on_slip(self, finger: str) -> None:
        """A slip (R10) of `finger` at a sensor sample while the probe runs."""
        if self.kept is None:  # not yet judged
            self.slips[finger] = self.slips.get(finger, 0) + 1

    def lift_speed_mm_s(self, moved_mm: float) -> float:
        """The lift's velocity while the probe runs, at a finger cycle of a lift that has
        moved `moved_mm`: down to REVERSE_MM below the highest point it reached (taken at
        the cycle, so the bottom does not overshoot by a sensor interval's travel), then
        still."""
        if not self.down:
            self.from_mm = max(self.from_mm, moved_mm)
            if moved_mm > self.from_mm - REVERSE_MM:
                return -REVERSE_SPEED_MM_S
            self.down = True
        return 0.0

    def judge(self, t_ns: int, loads: dict[str, tuple[float, float]]) -> bool:
        """At a sensor sample with the fingertips' load vectors `loads` now: once the lift
        has held still at the bottom for REVERSE_SETTLE_S, the share of the plateau's load
        kept along its own direction and its fall ÷ Σ fn, over the fingertips. True when
        judged now."""
        if self.kept is not None or not self.down:
            return False
        if self.down_ns is None:
            self.down_ns = t_ns
        if t_ns - self.down_ns < REVERSE_SETTLE_S * NS_PER_S:
            return False
        size = sum(math.hypot(*v) for v in self.loads.values())
        along = 0.0
        for name, (x0, y0) in self.loads.items():
            n0 = math.hypot(x0, y0)
            x, y = loads.get(name, (0.0, 0.0))
            along += (x * x0 + y * y0) / n0 if n0 > 0 else 0.0
        self.kept = along / size if size > 0 else 0.0
        self.unwound = (size - along) / self.grip_n if self.grip_n > 0 else math.inf
        return True
