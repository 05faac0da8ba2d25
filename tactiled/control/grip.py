"""Grip adaptation (`control.grip_adaptation`): hold at the least grip the load needs.

Beyond the paper, which holds soft and medium objects at F1 (0.5 N on the most loaded
element) whatever they weigh. A very soft wall is pressed with more than its own crush
force at F1 (a fingertip's whole contact carries 0.5–0.9 N then), and a heavy slippery
object needs more than F1 gives. So, once an object is classified soft or medium, its
stop force is the fingertip's **total** normal force Σ fn (what friction carries and what
folds a wall), starting low (`grip_hold_start_n`), and three limits bound every push into
it, all from what the gripper measures:

- Σ fn ≤ `grip_squeeze_max_n`: the most side force a soft or medium object is given;
- the wall's deflection ≤ `grip_wall_travel_max_mm`, estimated from the finger's travel
  since contact stretched back along the measured line of Σ fn over travel to zero force
  (a very soft wall is pushed in by millimetres before its contact reads); a thin wall
  folds when pushed in by about a quarter of its width;
- Fmax ≤ the class ceiling (`grip_ceiling_soft_n`, `grip_ceiling_medium_n`, below F2, the
  R9 force of those classes).

The lift is the load phase (`_load_phase`): it runs at `grip_load_speed_mm_s`, and at each
plateau of the tangential load (tared: the squeeze's own shear before the lift, again after
each raise has landed) the stop force rises by PROBE_RAISE while the lift holds still; the
weight is carried once the load stays flat after a raise — a sliding contact's load follows
the grip, a carried weight's does not (Johansson and Westling's load phase: grip first,
then load). A plateau at which a limit blocks the raise is told apart the other way round,
by the reverse probe: the lift comes back down REVERSE_MM — a carried object comes down with
the fingers and its load stays; a sliding contact's object rests on the table, and its
elements unwind their shear. Carried: the load phase ends at the grip the limit allows and
the lift goes on. Sliding: the object cannot be held within the limits — the lift is
abandoned and `grip_limit` reports it with its reason (the object rests on the table, held
below the limits; the operator releases it).

Held up after the lift (`_held_up`), every sensor sample of a finger in contact estimates
how close that fingertip is to slipping — the friction-cone margin
``1 − load / (μ · Σ fn)`` — and the stop force is raised to the grip with HELD_RAISE × the
margin at the load now (at least one `grip_step_n`) when the margin falls below
`grip_margin` or the contact slips (a centroid change of 2 × dr_mm after a still sample, the
controller decides) — unless every finger is at a limit, where a raise would change nothing
and the controller reports it once (`grip_ceiling`); it is lowered one step at a time when
every fingertip's load stayed below `grip_relax_load_ratio` of its peak since the last raise
for `grip_relax_s` (the load went away), never below `grip_hold_start_n`. μ starts where the load phase left the grip,
rises to the largest ratio the contact carried without slipping and falls to the ratio of a
slip.

The load is the vector sum over the elements: the weight drags every element the same way,
while the dome's radial crosstalk (docs/twin.md) largely cancels in the sum.

The same module holds the faster soft hold: a re-push that sees ΔF stay near zero over the
progress time (a very soft wall) doubles its speed at each sample up to
`repush_speedup_max` × the class velocity, and halves it again once ΔF reaches twice
`repush_speedup_below_n`. The speed-up is chosen over lifting early: before the lift the weight is unknown
(the table carries it), so no estimate could say the grip supports the object; a faster
push into a wall whose force barely rises cannot overshoot the stop by more than the ΔF
it measured.

Pure: no clock, no I/O; the controller calls it at a few points and emits the events.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tactiled.config import ControlConfig
from tactiled.control import stiffness as st
from tactiled.control.probe import Reverse

MU_MIN = 0.2
"""No rubber fingertip grips with less: a ratio seen at a slip below it is the slip's
dynamics (a pour's jet, a jerk), not the cone."""
MU_MAX = 3.0
LOAD_RISE = 1.15
LOAD_RISE_N = 0.02
"""Load phase: a tangential load (summed over the fingertips) that grew by LOAD_RISE × and
LOAD_RISE_N since its reference is still rising (the stuck elements take up more of the
weight); less is the noise of a few elements' shear."""
PROBE_RAISE = 1.5
"""Load phase: the stop force rises by this factor at a plateau — enough that a sliding
contact's load visibly follows it (the measured Σ fn grows faster than the true one as
more elements cross contact_n, so a raise of only the margin, ÷ 0.75, can hide in the
noise), and what is left over is the margin the weight is then carried with."""
HELD_RAISE = 1.5
"""Held up: a short margin raises the grip to a margin this × grip_margin."""
PROBE_OK = 1.3
"""Load phase: a raise that landed below this × the grip it started from (a limit cut it
short) proves nothing: the plateau after it is probed again, up to the limit."""
PROBE_MM = 0.25
"""Load phase: a load that stayed below LOAD_RISE × its reference over this much lift is at
a plateau (the elements' shear takes up the weight within a fraction of a millimetre).
The shear centroid is no slip cue while the weight comes on: it follows the stuck
elements' deflection."""
WALL_FIT_MM = 0.5
WALL_FIT_N = 0.03
RAISE_S = 0.3
"""A raise's re-push aims to reach the new stop force in about this long at the wall
stiffness measured since contact (within the class velocity × 1 … repush_speedup_max)."""

ADAPTED = (st.SOFT, st.MEDIUM)
"""Classes whose stop force adapts; hard objects keep F2 (their ceiling)."""


def ceiling_n(cls: str | None, cfg: ControlConfig) -> float:
    """The largest stop force of the class: configured for soft and medium, F2 for hard."""
    if cls == st.SOFT:
        return cfg.grip_ceiling_soft_n
    if cls == st.MEDIUM:
        return cfg.grip_ceiling_medium_n
    return st.stop_force(cls, cfg)[0]


def cone_shear(fn_n: np.ndarray, ft_n: np.ndarray) -> tuple[float, float, float]:
    """(Σ ft x, Σ ft y, Σ fn) over one fingertip's elements in contact, in N."""
    fn = np.asarray(fn_n, dtype=float)
    ft = np.asarray(ft_n, dtype=float)
    grip = float(fn.sum())
    if grip <= 0.0 or not math.isfinite(grip):
        return 0.0, 0.0, 0.0
    sx, sy = ft[fn > 0].sum(axis=0) if ft.ndim == 2 and len(ft) else (0.0, 0.0)
    if not (math.isfinite(sx) and math.isfinite(sy)):
        return 0.0, 0.0, 0.0
    return float(sx), float(sy), grip


def cone_load(
    fn_n: np.ndarray, ft_n: np.ndarray, tare: tuple[float, float] = (0.0, 0.0)
) -> tuple[float, float]:
    """(|Σ ft − tare|, Σ fn) over one fingertip's elements in N: its tangential load and
    grip. `tare`: the shear the squeeze alone gives (a tilted wall's wedge, the dome's
    crosstalk where only a few elements touch: GripAdapter keeps it)."""
    sx, sy, grip = cone_shear(fn_n, ft_n)
    if grip <= 0.0:
        return 0.0, 0.0
    return math.hypot(sx - tare[0], sy - tare[1]), grip


@dataclass
class Change:
    """A change of the object's stop force (Σ fn of a fingertip), for the `grip` event."""

    stop_n: float
    previous_n: float
    reason: str  # "margin" | "slip" | "load_gone"
    finger: str
    margin: float
    friction: float


class GripAdapter:
    """The adapted stop force of one grasp, its limits, the lift's load phase and the
    friction learned from the contact's slips."""

    def __init__(self, cfg: ControlConfig):
        self.cfg = cfg
        self._interval_ns = round(cfg.sensor_interval_ms * 1e6)
        self._relax_ns = round(cfg.grip_relax_s * 1e9)
        self.friction = cfg.grip_friction_initial
        self.stop_n: float | None = None  # Σ fn; None: grip_hold_start_n (not yet raised)
        self.held = False
        self.lifting = False
        self.ceiling_reported = False
        self.limit_reported = False
        self._last_change_ns: int | None = None
        self._calm_since_ns: dict[str, int | None] = {}
        self._peak_load_n: dict[str, float] = {}  # per finger, since the last raise
        self._ratio: dict[str, float] = {}  # per finger, at its previous sample
        self._short: dict[str, bool] = {}  # per finger: margin short or slipped, last sample
        self._slipped: dict[str, bool] = {}  # per finger: slipped at its last sample
        self._ftotal_n: dict[str, float] = {}  # per finger, latest healthy reading's Σ fn
        self._contact_mm: dict[str, float | None] = {}  # finger position at contact
        self._contact_total_n: dict[str, float] = {}  # Σ fn at contact
        self.loaded = False  # the load phase is over: the grip carries the weight
        self._raises = 0  # raises in the load phase
        self._rose = False  # the load rose since the last raise landed
        self._grip_before = 0.0  # Σ grip over the fingertips when the last raise was made
        self._ref: tuple[float, float] | None = None  # (Σ load, lift mm) where it last rose
        self._loads: dict[str, tuple[float, float]] = {}  # per finger: (load, grip) last sample
        # per finger: the shear that is not load (set before the lift; reset after a change
        # of the stop force, when the new grip's crosstalk would read as load)
        self._tare: dict[str, tuple[float, float]] = {}
        self._load_vec: dict[str, tuple[float, float]] = {}  # per finger, last sample
        self._retare: dict[str, tuple[float, float]] = {}  # per finger: load at the change
        self.margins: dict[str, float] = {}
        self.raising: set[str] = set()  # fingers re-pushing to a raised stop (controller's)
        self.reverse: Reverse | None = None  # the load phase's reverse probe (one a lift)
        self.judged: Reverse | None = None  # a reverse probe judged, for the controller

    @property
    def enabled(self) -> bool:
        return bool(self.cfg.grip_adaptation)

    def adapted(self, cls: str | None) -> bool:
        """The object's stop is the total force Σ fn, under the squeeze limits."""
        return self.enabled and cls in ADAPTED

    @property
    def hold_n(self) -> float:
        """The stop force of a soft or medium object now: Σ fn of a fingertip."""
        return self.cfg.grip_hold_start_n if self.stop_n is None else self.stop_n

    def new_grasp(self) -> None:
        """A grasp starts from the lowest stop force; the learned μ is kept for the same
        object until a reset (a re-grasp of what was just held)."""
        self.stop_n = None
        self.held = False
        self.lifting = False
        self.ceiling_reported = False
        self.limit_reported = False
        self._last_change_ns = None
        self._calm_since_ns = {}
        self._peak_load_n = {}
        self._ratio = {}
        self._short = {}
        self._slipped = {}
        self._contact_mm = {}
        self._contact_total_n = {}
        self.loaded = False
        self._raises = 0
        self._rose = False
        self._grip_before = 0.0
        self._ref = None
        self._loads = {}
        self._tare = {}
        self._load_vec = {}
        self._retare = {}
        self.margins = {}
        self.reverse = None
        self.judged = None

    def reset(self) -> None:
        self.new_grasp()
        self.friction = self.cfg.grip_friction_initial

    def stop_force(self, cls: str | None) -> tuple[float, str] | None:
        """The per-element stop (N, name) of a soft or medium object — its class ceiling on
        Fmax; the total-force stop and the travel limit are `squeeze_stop`'s. None: the
        paper's."""
        if not self.adapted(cls):
            return None
        return ceiling_n(cls, self.cfg), "ceiling"

    # ---------------------------------------------------------------- the squeeze limits
    def on_force(self, finger: str, ftotal_n: float) -> None:
        self._ftotal_n[finger] = ftotal_n if math.isfinite(ftotal_n) else 0.0

    def on_contact(self, finger: str, position_mm: float | None) -> None:
        self._contact_mm[finger] = position_mm
        self._contact_total_n[finger] = self._ftotal_n.get(finger, 0.0)

    def raise_factor(
        self, finger: str, positions_mm: dict[str, float | None], velocity_mm_s: float
    ) -> float:
        """The speed factor (× the class velocity) of a re-push to a raised stop force: the
        gap to it over the wall stiffness measured since contact (ΔΣfn / travel), in
        RAISE_S; 1 when the stiffness is unknown."""
        at = self._contact_mm.get(finger)
        pos = positions_mm.get(finger)
        if at is None or pos is None or pos - at < 0.05 or velocity_mm_s <= 0:
            return 1.0
        total = self._ftotal_n.get(finger, 0.0)
        k_n_mm = (total - self._contact_total_n.get(finger, 0.0)) / (pos - at)
        gap_n = self.hold_n - total
        if k_n_mm <= 0 or gap_n <= 0:
            return 1.0
        factor = gap_n / (k_n_mm * RAISE_S * velocity_mm_s)
        return max(1.0, min(self.cfg.repush_speedup_max, factor))

    def travel_mm(self, finger: str, positions_mm: dict[str, float | None]) -> float | None:
        """How far the wall on `finger`'s side may have been pushed in: its own travel
        since contact, or the fingers' mean travel when larger (an object free to slide
        between the fingers is pushed in by the mean on both sides), plus what it was
        pushed in before the contact read (`wall_mm`). None: unknown."""
        travels = {}
        for name, at in self._contact_mm.items():
            pos = positions_mm.get(name)
            if at is not None and pos is not None:
                travels[name] = pos - at
        if finger not in travels:
            return None
        return self.wall_mm(finger, max(travels[finger], sum(travels.values()) / len(travels)))

    def wall_mm(self, finger: str, travel_mm: float) -> float:
        """A very soft wall is already pushed in when its contact reads (Fmax reaches
        contact_n): the line of Σ fn over the travel since contact, back to zero force,
        says by how much — deflection = travel · Σfn / (Σfn − Σfn at contact), once that
        line is measured (WALL_FIT_MM of travel, WALL_FIT_N of force)."""
        total = self._ftotal_n.get(finger, 0.0)
        rise = total - self._contact_total_n.get(finger, 0.0)
        if travel_mm < WALL_FIT_MM or rise < WALL_FIT_N:
            return travel_mm
        return travel_mm * total / rise

    def squeeze_stop(
        self,
        finger: str,
        cls: str | None,
        positions_mm: dict[str, float | None],
        slack_n: float = 0.0,
    ) -> str | None:
        """Why a finger pushing a soft or medium object stops now: "wall_travel",
        "squeeze", "grip" (Σ fn reached the stop force, less `slack_n`), or None."""
        if not self.adapted(cls):
            return None
        travel = self.travel_mm(finger, positions_mm)
        if travel is not None and travel >= self.cfg.grip_wall_travel_max_mm:
            return "wall_travel"
        total = self._ftotal_n.get(finger, 0.0)
        if total >= self.cfg.grip_squeeze_max_n:
            return "squeeze"
        if total >= self.hold_n - slack_n:
            return "grip"
        return None

    def limit(
        self, finger: str, cls: str | None, positions_mm: dict[str, float | None], fn_n: float
    ) -> str | None:
        """The limit that keeps the finger from pressing harder, or None (`fn_n`: R8's Fn)."""
        why = self.squeeze_stop(finger, cls, positions_mm)
        if why in ("wall_travel", "squeeze"):
            return why
        if self.adapted(cls) and fn_n >= ceiling_n(cls, self.cfg) - 1e-9:
            return "ceiling"
        return None

    def above_stop(self, finger: str) -> bool:
        """Σ fn well above the stop force (it was lowered): the finger eases."""
        return self._ftotal_n.get(finger, 0.0) > self.hold_n + self.cfg.grip_step_n / 2

    def eased(self, finger: str, cls: str | None) -> bool:
        return not self.adapted(cls) or self._ftotal_n.get(finger, 0.0) <= self.hold_n

    # ---------------------------------------------------------------- the load phase
    def on_lift(self) -> None:
        """A lift started: from now on the fingers carry the object's weight (each lift
        may run its own reverse probe)."""
        self.lifting = True
        self.reverse = None

    def lift_speed_mm_s(
        self, cls: str | None, speed_mm_s: float, moved_mm: float, repushing: bool
    ) -> float:
        """The lift's speed now (0: hold still) for a lift requested at `speed_mm_s` that
        has moved `moved_mm`: slow through the load phase, still while the grip catches up,
        down and still again for a reverse probe (its bottom is taken from `moved_mm`, at
        the finger cycle, so it does not overshoot by a sensor interval's travel)."""
        if not (self.adapted(cls) and self.lifting):
            return speed_mm_s
        if self.reverse is not None and self.reverse.kept is None:
            return self.reverse.lift_speed_mm_s(moved_mm)
        if repushing or any(self._short.values()):
            return 0.0
        if not self.loaded:
            return min(speed_mm_s, self.cfg.grip_load_speed_mm_s)
        return speed_mm_s

    def release_short(self) -> None:
        """At a limit with no slip: the lift goes on at the margin it has (reported)."""
        self._short = {}

    def start_reverse(self, limit: str, lift_mm: float | None) -> bool:
        """A load-phase plateau at a limit (`limit` blocked the raise that would probe it):
        lower the lift by REVERSE_MM and judge the load there (`_reversing`, probe.py). False when
        the probe cannot run (no lift position, the load phase is over, or this lift's
        probe already ran: a second plateau at the limit is not probed again)."""
        if lift_mm is None or self.loaded or not self.lifting or self.reverse is not None:
            return False
        grip_n = sum(v[1] for v in self._loads.values())
        self.reverse = Reverse(limit, lift_mm, dict(self._load_vec), grip_n=grip_n)
        return True

    def on_slip(self, finger: str) -> None:
        """A slip event (R10): a reverse probe under way counts it (a carried object does not
        slip)."""
        if self.reverse is not None:
            self.reverse.on_slip(finger)

    def short(self, finger: str) -> tuple[bool, bool]:
        """(margin short or slipped, slipped) at the finger's last sample."""
        return self._short.get(finger, False), self._slipped.get(finger, False)

    def on_held(self, cls: str | None) -> None:
        """Lifting, with the whole grip at its stop force: adaptation starts for soft and
        medium. Not before the lift: on the table the shear is the squeeze's own (a tilted
        wall's wedge), and what the grip must carry is still unknown."""
        if self.adapted(cls) and self.lifting and not self.held:
            self.held = True
            self.stop_n = self.hold_n

    def on_sample(
        self,
        finger: str,
        t_ns: int,
        cls: str | None,
        fn_n: np.ndarray,
        ft_n: np.ndarray,
        slipped: bool,
        fingers: int,
        settled: bool = True,
        gross: bool | None = None,
        lift_mm: float | None = None,
        blocked: bool = False,
    ) -> Change | None:
        """One sensor sample of a finger in contact. A raise (load phase, margin fell, or
        slip) or a lowering (every finger calm for grip_relax_s) of the stop force, or None.
        `settled`: no finger is re-pushing; a raise waits for it (the grip of the last raise
        is judged once its re-push has landed). `gross`: the slip was large enough (twice
        dr_mm) to measure μ; one just above dr_mm is as much the stuck elements taking up
        load, and only raises (default: `slipped`). `lift_mm`: how far a lift moving up has
        gone (None: no lift under way). `blocked`: every finger is at a squeeze limit — held
        up, a short margin then raises nothing (no finger could push to it)."""
        if not self.adapted(cls):
            return None
        sx, sy, grip_n = cone_shear(fn_n, ft_n)
        if not self.lifting:
            self._tare[finger] = (sx, sy)  # the squeeze's own shear: no load yet
        if not (self.held and self.stop_n is not None) or grip_n <= 0.0:
            return None
        if settled and finger in self._retare:
            # the raised (or lowered) grip has landed: what its crosstalk changed is not
            # load — the load is taken to be what it was at the change (the lift waited)
            lx, ly = self._retare.pop(finger)
            self._tare[finger] = (sx - lx, sy - ly)
        tx, ty = self._tare.get(finger, (0.0, 0.0))
        self._load_vec[finger] = (sx - tx, sy - ty)
        load_n = math.hypot(sx - tx, sy - ty)
        if lift_mm is not None:
            if self.loaded:
                return None  # the load phase set the grip for this lift; kept to its end
            return self._load_phase(finger, t_ns, load_n, grip_n, lift_mm, settled)
        return self._held_up(
            finger, t_ns, load_n, grip_n, slipped, fingers, settled, gross, blocked
        )

    def _load_phase(
        self, finger: str, t_ns: int, load_n: float, grip_n: float, lift_mm: float, settled: bool
    ) -> Change | None:
        """The weight coming on. The load rises with the lift while the elements are stuck
        and the table still carries the rest; it stops rising when the fingers carry the
        whole weight — or when the contact slides at μ·Σfn. Which of the two, a raise tells:
        a sliding contact's load follows the grip up to the same ratio, a carried weight's
        does not. So at a plateau (no rise over PROBE_MM of lift) the stop force rises by
        PROBE_RAISE unless the load stayed flat since the last raise landed (at PROBE_OK of
        its grip at least): then the weight is carried, with that margin, and the load phase
        ends. A raise a limit blocks ends the lift at that limit (the controller's
        `grip_limit`). The load judged is the sum over the
        fingertips (the object's, and steadier than one fingertip's)."""
        cfg = self.cfg
        self._loads[finger] = (load_n, grip_n)
        total_load = sum(v[0] for v in self._loads.values())
        total_grip = sum(v[1] for v in self._loads.values())
        ratio = total_load / total_grip
        self.margins[finger] = 1.0 - ratio / self.friction
        if self.reverse is not None:
            self._reversing(t_ns, ratio)
            return None
        self._slipped[finger] = False
        ref = self._ref
        if ref is None or total_load >= LOAD_RISE * ref[0] + LOAD_RISE_N:
            self._ref = (total_load, lift_mm)  # still rising
            self._rose = True
            self._short = {}
            return None
        if not settled:
            return None
        if self._short:
            # the raise has landed: the lift goes on, and the probe starts from here
            self._short = {}
            self._ref = ref = (total_load, lift_mm)
            self._rose = False
        if lift_mm - ref[1] < PROBE_MM:
            return None
        # a raise a limit cut short cannot tell a slide from a carried weight
        probe_ok = total_grip >= PROBE_OK * self._grip_before
        if self._raises and not self._rose and probe_ok:
            # flat since the raise landed: the weight is carried; μ is taken where the grip
            # holds it now with the margin, less the band in which the load phase could not
            # tell a rise (a later load, a pour, is judged against that)
            self.loaded = True
            mu = LOAD_RISE * ratio / (1.0 - cfg.grip_margin)
            self.friction = min(MU_MAX, max(MU_MIN, mu))
            self._peak_load_n = {f: v[0] for f, v in self._loads.items()}
            return None
        grip_now = max(v[1] for v in self._loads.values())
        new_n = min(cfg.grip_squeeze_max_n, max(self.stop_n, grip_now) * PROBE_RAISE)
        self._short[finger] = True  # the lift waits for the raise
        self._slipped[finger] = True  # a plateau that may be a slide
        if new_n <= self.stop_n + 1e-9:
            return None  # at the squeeze limit already (the controller reports it)
        self._raises += 1
        self._grip_before = total_grip
        return self._change(new_n, "load", finger, t_ns, self.margins[finger])

    def _reversing(self, t_ns: int, ratio: float) -> None:
        """The reverse probe: once the lift has held still at its bottom for
        REVERSE_SETTLE_S, the share of the plateau's load kept along its own direction,
        over the fingertips. Carried: the load phase ends there, at the grip the limit
        allows (μ taken as at a carried plateau); the lift goes on. Not: the controller
        abandons the lift (`grip_limit`)."""
        rv = self.reverse
        assert rv is not None
        if not rv.judge(t_ns, self._load_vec):
            return
        self.judged = rv
        if rv.carried:
            self.loaded = True
            self._short = {}
            mu = LOAD_RISE * ratio / (1.0 - self.cfg.grip_margin)
            self.friction = min(MU_MAX, max(MU_MIN, mu))
            self._peak_load_n = {f: v[0] for f, v in self._loads.items()}

    def _held_up(
        self,
        finger: str,
        t_ns: int,
        load_n: float,
        grip_n: float,
        slipped: bool,
        fingers: int,
        settled: bool,
        gross: bool | None,
        blocked: bool,
    ) -> Change | None:
        """The object held (up, or set down): the margin is kept and a slip raises (unless
        every finger is at a limit: the controller reports it instead)."""
        cfg = self.cfg
        ratio = load_n / grip_n
        prev_ratio = self._ratio.get(finger)
        self._ratio[finger] = ratio
        # A centroid change (R10) while the ratio still grows is the elements' shear taking
        # up more load (they are stuck); one at a ratio that stopped growing is the
        # contact giving way at the edge of its cone: that one measures μ.
        slipped = slipped and prev_ratio is not None and ratio <= prev_ratio * 1.02
        if slipped and (slipped if gross is None else gross):
            # the cone is no wider than the ratio the contact just slipped at
            self.friction = max(MU_MIN, min(self.friction, ratio))
        elif ratio > self.friction:
            self.friction = min(MU_MAX, ratio)  # ... at least as wide as a ratio it carried
        margin = 1.0 - ratio / self.friction
        self.margins[finger] = margin
        short = slipped or margin < cfg.grip_margin
        self._short[finger] = short
        self._slipped[finger] = slipped
        since = self._last_change_ns
        peak_n = max(load_n, self._peak_load_n.get(finger, 0.0))
        self._peak_load_n[finger] = peak_n
        if short:
            self._calm_since_ns = {}
            if since is not None and t_ns - since < self._interval_ns:
                return None  # at most one step per sensor interval
            if (not slipped and not settled) or blocked:
                return None
            # the grip that restores the margin at this load and half as much again (a
            # rising load, a pour, would otherwise ask for a step at every sample)
            need_n = load_n / (self.friction * (1.0 - HELD_RAISE * cfg.grip_margin))
            new_n = min(cfg.grip_squeeze_max_n, max(self.stop_n + cfg.grip_step_n, need_n))
            if new_n <= self.stop_n + 1e-9:
                return None  # at the squeeze limit already (the controller reports it)
            self._peak_load_n = {finger: load_n}
            return self._change(new_n, "slip" if slipped else "margin", finger, t_ns, margin)
        if load_n < cfg.grip_relax_load_ratio * peak_n:
            self._calm_since_ns.setdefault(finger, t_ns)
        else:
            self._calm_since_ns.pop(finger, None)
        calm = [v for v in self._calm_since_ns.values() if v is not None]
        base_n = cfg.grip_hold_start_n
        if (
            self.stop_n > base_n
            and len(calm) >= fingers
            and t_ns - max(calm) >= self._relax_ns
            and (since is None or t_ns - since >= self._relax_ns)
        ):
            new_n = max(base_n, self.stop_n - cfg.grip_step_n)
            return self._change(new_n, "load_gone", finger, t_ns, margin)
        return None

    def at_squeeze_max(self) -> bool:
        return self.stop_n is not None and self.stop_n >= self.cfg.grip_squeeze_max_n - 1e-9

    def _change(self, new_n: float, reason: str, finger: str, t_ns: int, margin: float) -> Change:
        self._retare = dict(self._load_vec)
        prev = float(self.hold_n)
        self.stop_n = round(new_n, 6)
        self._last_change_ns = t_ns
        if reason == "load_gone":
            self._calm_since_ns = {}
        return Change(self.stop_n, prev, reason, finger, margin, self.friction)


def speedup(factor: float, delta_f_n: float | None, cfg: ControlConfig) -> float:
    """The faster soft hold: the next re-push speed factor (× the class velocity) after a
    sample whose ΔF over the progress time was `delta_f_n`."""
    if not cfg.grip_adaptation or delta_f_n is None:
        return factor
    if delta_f_n < cfg.repush_speedup_below_n:
        return min(cfg.repush_speedup_max, factor * 2.0)
    if delta_f_n >= 2.0 * cfg.repush_speedup_below_n:  # a band between: no hunting
        return max(1.0, factor / 2.0)
    return factor
