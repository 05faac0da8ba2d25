"""Data that crosses module boundaries (docs/design.md §3).

Everything here is plain data: no I/O, no clocks. Times are integer nanoseconds from
``time.monotonic_ns()`` or the runtime's virtual clock. Element arrays are indexed by
element id in layout order.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # numpy is imported where arrays are made: the CLI clients start without it
    import numpy as np

NS_PER_S = 1_000_000_000
NS_PER_MS = 1_000_000


@dataclass(frozen=True, slots=True)
class Frame:
    """One camera frame: 8-bit gray image of the waveguide dome."""

    seq: int
    t_ns: int
    gray: np.ndarray  # uint8, shape (H, W)


@dataclass(slots=True)
class ElementSpots:
    """Per-element spot measurements of one frame (arrays of length K)."""

    g: np.ndarray  # integrated background-subtracted gray value above threshold, DN·px
    cx_px: np.ndarray  # spot centroid (weights E²/(E + knee)), image x, sub-pixel (NaN: no spot)
    cy_px: np.ndarray  # spot centroid, image y, sub-pixel (NaN where no spot)
    area_px: np.ndarray  # pixels above threshold
    saturated_px: np.ndarray  # pixels at the saturation level


@dataclass(frozen=True, slots=True)
class Health:
    """Health of one reading. A rejected frame never carries forces."""

    rejected: str | None = None  # reason the frame was rejected, e.g. "wrong size 320x240"
    saturated: tuple[int, ...] = ()  # element ids with saturated pixels
    dead: tuple[int, ...] = ()  # element ids with no response where neighbours respond
    light_drift_pct: float = 0.0  # background level change against the no-load reference

    @property
    def ok(self) -> bool:
        return self.rejected is None


@dataclass(slots=True)
class TactileReading:
    """Fingertip forces from one frame."""

    t_ns: int
    seq: int
    fn_n: np.ndarray  # (K,) normal force per element, 0 where below contact_n
    ft_n: np.ndarray  # (K, 2) shear force per element (x, y in the fingertip frame)
    fmax_n: float  # largest element normal force
    ftotal_n: float  # sum of element normal forces
    x_g_mm: float  # fingertip centroid x (docs/design.md R3; shear or normal, per config)
    y_g_mm: float
    health: Health = field(default_factory=Health)

    @classmethod
    def rejected(cls, t_ns: int, seq: int, n_elements: int, reason: str) -> TactileReading:
        """A reading for a frame that could not be used: no forces, only the reason."""
        return cls(
            t_ns=t_ns,
            seq=seq,
            fn_n=_zeros(n_elements),
            ft_n=_zeros((n_elements, 2)),
            fmax_n=0.0,
            ftotal_n=0.0,
            x_g_mm=0.0,
            y_g_mm=0.0,
            health=Health(rejected=reason),
        )


class CommandKind(enum.Enum):
    DISABLED = "disabled"  # drive power stage off (S3: the state after start)
    VELOCITY = "velocity"  # move along the grasp axis, + toward the object
    HOLD = "hold"  # zero velocity, drive enabled, holding position
    QUICK_STOP = "quick_stop"  # CiA 402 quick stop: decelerate on the quick-stop ramp and lock


@dataclass(frozen=True, slots=True)
class FingerCommand:
    kind: CommandKind
    velocity_mm_s: float = 0.0  # only for VELOCITY; + closes the finger onto the object

    @staticmethod
    def velocity(v_mm_s: float) -> FingerCommand:
        return FingerCommand(CommandKind.VELOCITY, float(v_mm_s))

    @staticmethod
    def hold() -> FingerCommand:
        return FingerCommand(CommandKind.HOLD)

    @staticmethod
    def quick_stop() -> FingerCommand:
        return FingerCommand(CommandKind.QUICK_STOP)

    @staticmethod
    def disabled() -> FingerCommand:
        return FingerCommand(CommandKind.DISABLED)


class DriveState(enum.Enum):
    """CiA 402 power state machine states (ODrive states map onto these)."""

    NOT_READY = "not_ready_to_switch_on"
    SWITCH_ON_DISABLED = "switch_on_disabled"
    READY_TO_SWITCH_ON = "ready_to_switch_on"
    SWITCHED_ON = "switched_on"
    OPERATION_ENABLED = "operation_enabled"
    QUICK_STOP_ACTIVE = "quick_stop_active"
    FAULT_REACTION_ACTIVE = "fault_reaction_active"
    FAULT = "fault"
    UNKNOWN = "unknown"


@dataclass(frozen=True, slots=True)
class ServoFeedback:
    """What one axis reported, converted to grasp-axis millimetres."""

    t_ns: int  # when the feedback arrived
    position_mm: float  # + toward the object
    velocity_mm_s: float
    state: DriveState
    fault: str | None = None  # drive-reported fault (EMCY text, fault bit), None when healthy


@dataclass(frozen=True, slots=True)
class Event:
    """A structured event for streaming and recording (events.jsonl)."""

    type: str  # contact, slip, classified, repush_start, repush_stop, estop, release, reset, fault, ...
    t_ns: int
    finger: str | None = None  # "left" | "right" | None for whole-gripper events
    values: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"class": "event", "type": self.type, "t_ns": self.t_ns}
        if self.finger is not None:
            d["finger"] = self.finger
        d.update(self.values)
        return d


FINGERS = ("left", "right")


def _zeros(shape: Any) -> np.ndarray:
    import numpy as np

    return np.zeros(shape)
