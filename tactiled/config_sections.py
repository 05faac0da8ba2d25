"""The configuration's sections: one dataclass per section, every key with its default,
bounds and meaning (``opt``). Parsing and validation of config files: ``tactiled.config``,
which re-exports every name here.
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

SYSTEM_CONFIG = Path("/etc/tactiled/tactiled.yaml")
_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_PREFIX_RE = re.compile(r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$")  # no wildcards, no '$'
_ZID_RE = re.compile(r"^[0-9a-fA-F]{1,32}$")

# Upper bounds shared by many keys. Every numeric key is bounded so that every integer it
# implies (ns periods, counts, buffer sizes) is representable and every allocation bounded.
# Frames: ≤ 4096 × 4096 px. A gray frame is then ≤ 16 MiB, and imaging keeps about a dozen
# frame-sized float buffers (reference mean and noise, threshold, working copies) — ≤ 1 GiB
# in the worst case, where 100000 px wide would ask for well over 100 GiB. 4096 is also
# above any camera that can image a 20 mm fingertip dome at the paper's 60 fps.
MAX_FRAME_PX = 4096
MAX_MS = 60_000.0  # a minute: any longer period or timeout is no longer a safety check
MAX_N = 1000.0  # forces: a fingertip sensor is a few newtons full scale
MAX_MM_S = 1000.0  # velocities
MAX_TRAVEL_MM = 1000.0  # travel: a gripper's axes are well under a metre
MAX_LIST = 1024  # list-valued keys (cpu_affinity, reconnect_backoff_s)


def opt(
    default: Any,
    doc: str,
    *,
    gt: float | None = None,
    ge: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: tuple[str, ...] | None = None,
    paper: str | None = None,
) -> Any:
    """A documented config field with optional bounds. `paper` cites the paper's table."""
    meta = {"doc": doc, "gt": gt, "ge": ge, "le": le, "lt": lt, "choices": choices, "paper": paper}
    if isinstance(default, list | dict):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


def section(cls: type, doc: str) -> Any:
    return field(default_factory=cls, metadata={"doc": doc})


# --------------------------------------------------------------------------- camera
@dataclass
class SensorConfig:
    """One fingertip sensor: its camera and its calibration."""

    source: str = opt(
        "sim",
        "Frame source: `sim` (digital twin renderer), a V4L2 device (`/dev/video0`, "
        "`/dev/v4l/by-id/...`, or an index like `0`), a recording directory, or a video file.",
    )
    width_px: int = opt(
        640, "Frame width requested from the device and expected by imaging.", gt=0, le=MAX_FRAME_PX
    )
    height_px: int = opt(
        480,
        "Frame height requested from the device and expected by imaging.",
        gt=0,
        le=MAX_FRAME_PX,
    )
    fps: float = opt(
        60.0, "Frame rate requested from the device (sim: rendered rate).", gt=0, le=1000
    )
    exposure: float | None = opt(
        None,
        "Manual exposure in the device's units (V4L2 exposure_time_absolute, 100 µs steps). "
        "Auto exposure is always switched off: brightness is force. null keeps the device value.",
        ge=0,
        le=1e6,
    )
    gain: float | None = opt(
        None, "Manual analogue gain in device units; null keeps the device value.", ge=0, le=1e6
    )
    calibration_file: str | None = opt(
        None,
        "Calibration YAML written by `tactiled calibrate` for this sensor. null: the built-in "
        "default sensor map and force model (README, Calibration).",
    )
    geometry_file: str | None = opt(
        None,
        "Sensor geometry YAML: a dome (dome_radius_mm, rings of count/polar_deg/phase_steps) or "
        "an element table (elements of id/x_mm/y_mm), optionally the lens scale mm_per_px "
        "(docs/imaging.md, Sensor geometry). null: the paper's 41-element, 10 mm dome. The "
        "calibration wizard fits the layout against it; a calibration file carries its own.",
    )


def _sensor() -> Any:
    return field(default_factory=SensorConfig, metadata={"doc": "One fingertip sensor."})


@dataclass
class CameraConfig:
    left: SensorConfig = _sensor()
    right: SensorConfig = _sensor()
    buffer_size: int = opt(
        1, "Driver buffer depth; 1 so the daemon always gets the newest frame.", ge=1, le=32
    )
    stall_periods: int = opt(
        3, "A stall is declared after this many frame periods without a frame (S1).", ge=1, le=1000
    )
    stall_min_ms: float = opt(200.0, "...but never sooner than this (S1).", ge=0, le=MAX_MS)
    reconnect_backoff_s: list[float] = opt(
        [0.5, 1.0, 2.0, 5.0],
        "Delays between reconnect attempts of a lost device; the last repeats (each > 0, ≤ 3600 s; "
        "at most 100).",
    )
    realtime: bool = opt(
        True,
        "Recording / video sources: play at the recorded timestamps (false: as fast as possible).",
    )


# --------------------------------------------------------------------------- imaging
@dataclass
class ImagingConfig:
    reference_frames: int = opt(
        30, "No-load frames averaged for the background reference.", ge=1, le=1000
    )
    threshold_k_sigma: float = opt(
        4.0,
        "Spot threshold: this many per-pixel noise sigmas above the no-load background.",
        gt=0,
        le=100,
    )
    threshold_min_dn: float = opt(
        3.0, "Lower bound of the spot threshold in gray levels (DN).", ge=0, le=255
    )
    saturation_dn: int = opt(255, "Gray level counted as saturated.", ge=1, le=255)
    light_drift_pct: float = opt(
        10.0,
        "Health flag when the background level drifts this many percent from the reference.",
        gt=0,
        le=1000,
    )
    lost_light_dn: float = opt(
        2.0,
        "A frame whose mean gray level is below this is rejected as lost light / blank.",
        ge=0,
        le=255,
    )
    sample_frames: int | None = opt(
        None,
        "Frames combined per element (Fn: median; shear: mean of the frames near the median) "
        "into each controller sample; null: the largest odd count within one sensor interval "
        "(5 at 100 ms and 60 fps); 1: the newest frame only. Urgent checks still use every "
        "single frame (docs/imaging.md, Controller samples).",
        ge=1,
        le=1000,
    )


# --------------------------------------------------------------------------- control
@dataclass
class VelocityRatio:
    soft: float = opt(
        0.25, "Re-push velocity ratio for soft objects.", gt=0, le=100, paper="Table 2/3"
    )
    medium: float = opt(
        1.00, "Re-push velocity ratio for medium objects.", gt=0, le=100, paper="Table 2/3"
    )
    hard: float = opt(
        1.25, "Re-push velocity ratio for hard objects.", gt=0, le=100, paper="Table 2/3"
    )


@dataclass
class ControlConfig:
    sensor_interval_ms: float = opt(
        100.0,
        "Sensor sampling interval for stiffness distinction and slip (R12).",
        ge=1,
        le=10_000,
        paper="Table 2",
    )
    finger_cycle_ms: float = opt(
        25.0, "Finger command cycle (R12).", ge=1, le=1000, paper="Table 2"
    )
    contact_n: float = opt(
        0.1,
        "Contact when Fmax ≥ this; lower element forces read as zero (R1).",
        ge=0,
        le=MAX_N,
        paper="§2",
    )
    f1_n: float = opt(
        0.5,
        "Re-push stop force for soft and medium objects, F1 (R8).",
        gt=0,
        le=MAX_N,
        paper="Table 2",
    )
    f2_n: float = opt(
        1.8,
        "Re-push stop force for hard objects and emergency threshold, F2 (R8, R9).",
        gt=0,
        le=MAX_N,
        paper="Table 2",
    )
    dr_mm: float = opt(
        0.004, "Centroid-change threshold dr (R3, R10).", gt=0, le=100, paper="Table 2"
    )
    vp_mm_s: float = opt(2.0, "Re-push velocity v_p (R7).", gt=0, le=MAX_MM_S, paper="Table 2/3")
    velocity_ratio: VelocityRatio = section(VelocityRatio, "Re-push velocity ratios (R7, Table 3).")
    hard_above_n: float = opt(
        0.08,
        "ΔF ≥ this classifies hard (R4).",
        ge=0,
        le=MAX_N,
        paper="Table 2 (soft < 0.08 N < hard)",
    )
    soft_below_n: float = opt(
        0.08,
        "ΔF < this classifies soft (R4); between the two is medium, so medium exists only "
        "when this is below hard_above_n.",
        ge=0,
        le=MAX_N,
        paper="Table 2",
    )
    progress_time_s: float = opt(
        0.1, "Progress time Δt: Fref is Fmax this long earlier (R2).", gt=0, le=60, paper="Table 2"
    )
    emergency_margin_n: float = opt(
        0.3, "[I] A hard object triggers the emergency stop at F2 + this (R9).", ge=0, le=MAX_N
    )
    approach_ratio: float = opt(
        1.0,
        "[I] Approach (soft touch) velocity = v_p × this until the first classification (R11).",
        gt=0,
        le=100,
    )
    centroid: str = opt(
        "shear",
        "[I] Centroid whose change is dr: `shear` (normal-force weighted mean of element "
        "spot displacements) or `normal` (centre of pressure) (R3).",
        choices=("shear", "normal"),
    )
    force_measure: str = opt(
        "max",
        "[I] Fn for the stop and emergency thresholds: `max` (Fmax) or `total` (R8).",
        choices=("max", "total"),
    )
    paper_timing: bool = opt(
        False,
        "Check force limits only at the 100 ms sensor samples, as the paper did, instead of "
        "on every processed frame (docs/design.md §3).",
    )
    distinguish_at_stop: bool = opt(
        False,
        "[I] Also distinguish stiffness (R2, R4) when an unclassified finger reaches its stop "
        "force without any centroid change dr > dr_mm (R3): squeezing an aligned object gives "
        "no tangential load, so R3 alone may never fire (docs/twin.md).",
    )
    couple_stops: bool = opt(
        True,
        "[I] Once the object is classified hard, one finger's Fn at F2 (R8) stops every "
        "finger's re-push: a rigid object carries the same normal force to both fingers, so "
        "pushing on would raise the stopped finger's force to the R9 emergency. Soft and "
        "medium objects keep per-finger stops (their compliance decouples the fingers). "
        "false: each finger stops on its own reading, as the paper wrote it.",
    )
    grip_adaptation: bool = opt(
        True,
        "Beyond the paper: once a soft or medium object is held, raise its stop force in "
        "steps when the friction-cone margin falls or a slip is seen, lower it slowly when "
        "the load goes away, within the class ceiling; and speed up a soft re-push whose ΔF "
        "stays near zero (docs/state-machine.md, grip adaptation). false: the paper's rules.",
    )
    grip_margin: float = opt(
        0.25,
        "Friction-cone margin kept: the stop force rises when 1 − ‖Σ ft‖ / (μ Σ fn) of a "
        "fingertip falls below this.",
        gt=0,
        lt=1,
    )
    grip_relax_load_ratio: float = opt(
        0.5,
        "The stop force is lowered one step when every fingertip's tangential load stayed "
        "below this share of its peak since the last raise for grip_relax_s.",
        gt=0,
        lt=1,
    )
    grip_relax_s: float = opt(
        2.0,
        "How long the load must stay away before each lowering step.",
        gt=0,
        le=MAX_MS / 1000,
    )
    grip_step_n: float = opt(
        0.04, "Step of the stop force (a raise takes one or two).", gt=0, le=MAX_N
    )
    grip_friction_initial: float = opt(
        0.7,
        "Friction coefficient assumed until the contact shows more (it carries a larger "
        "shear/normal ratio) or less (it slips at a smaller one).",
        gt=0,
        le=10,
    )
    grip_ceiling_soft_n: float = opt(
        0.7,
        "Largest stop force of a soft object (≥ f1_n, < f2_n); `tactiled calibrate` "
        "proposes it from the soft calibration grasp.",
        gt=0,
        le=MAX_N,
    )
    grip_ceiling_medium_n: float = opt(
        1.2,
        "Largest stop force of a medium object (≥ f1_n, < f2_n); proposed by the wizard.",
        gt=0,
        le=MAX_N,
    )
    grip_hold_start_n: float = opt(
        0.45,
        "Stop force a soft or medium object is first held at, as a fingertip's total normal "
        "force Σ fn (grip adaptation: it rises with the load the lift puts on the grip). "
        "Experiment II's cup slips 18 times at 0.2 N, 24 at 0.3 N, 25 at 0.45 N "
        "(docs/twin.md).",
        gt=0,
        le=MAX_N,
    )
    grip_squeeze_max_n: float = opt(
        1.4,
        "Most total normal force Σ fn one fingertip puts on a soft or medium object (a thin "
        "wall folds under a side force: a paper cup's at about 2 N); a load the grip cannot "
        "carry within it is reported (`grip_limit`).",
        gt=0,
        le=MAX_N,
    )
    grip_wall_travel_max_mm: float = opt(
        7.0,
        "Farthest a finger pushes into a soft or medium object past its contact (it bounds "
        "the wall's deflection: a thin wall folds when pushed in by about a quarter of its "
        "width, so this is a quarter of the narrowest object less a margin).",
        gt=0,
        le=MAX_TRAVEL_MM,
    )
    grip_load_speed_mm_s: float = opt(
        2.0,
        "Lift speed of a soft or medium object in its load phase, until the grip is seen to "
        "carry the weight (docs/state-machine.md, grip adaptation); the lift also holds "
        "still while the grip rises.",
        gt=0,
        le=MAX_MM_S,
    )
    repush_speedup_max: float = opt(
        8.0,
        "Faster soft hold: a re-push whose ΔF stays below repush_speedup_below_n doubles its "
        "speed each sensor sample up to this × the class velocity.",
        ge=1,
        le=100,
    )
    repush_speedup_below_n: float = opt(
        0.02,
        "ΔF over the progress time counted as near zero for the re-push speed-up.",
        gt=0,
        le=MAX_N,
    )
    release_velocity_mm_s: float = opt(2.0, "Opening velocity on release.", gt=0, le=MAX_MM_S)
    release_distance_mm: float = opt(
        10.0, "How far each finger opens on release.", gt=0, le=MAX_TRAVEL_MM
    )


# --------------------------------------------------------------------------- servos
@dataclass
class CanConfig:
    interface: str = opt(
        "virtual", "python-can interface: `socketcan` on a rig, `virtual` for tests and the twin."
    )
    channel: str = opt("tactiled0", "python-can channel, e.g. `can0`.")
    bitrate: int = opt(
        1_000_000,
        "Bus bitrate in bit/s (set on the link for socketcan; README); CAN 2.0 tops at 1 Mbit/s.",
        ge=10_000,
        le=1_000_000,
    )
    log_file: str | None = opt(None, "Write all CAN traffic to this candump `-L` .log file.")


@dataclass
class AxisConfig:
    node_id: int = opt(1, "CANopen node id (ODrive: axis node id).", ge=1, le=127)
    eds: str | None = opt(
        None, "The drive's EDS file. null: the simulated finger drive's EDS shipped with tactiled."
    )
    counts_per_mm: float | None = opt(
        None,
        "Position units per mm along the grasp axis (CiA 402: counts; ODrive: turns). "
        "null: the backend's default (CiA 402: 1000; ODrive: 0.5, a 2 mm/turn lead).",
        gt=0,
        le=1e7,
    )
    velocity_units_per_mm_s: float | None = opt(
        None,
        "Drive velocity units per mm/s (CiA 402: 0x60FF units; ODrive: turn/s). "
        "null: the backend's default (CiA 402: 1000; ODrive: 0.5), the same mm/s on both.",
        gt=0,
        le=1e7,
    )
    direction: int = opt(1, "+1 or -1: sign that makes + close the finger onto the object.")
    max_velocity_mm_s: float = opt(10.0, "Setpoints are clamped to ± this.", gt=0, le=MAX_MM_S)
    enabled: bool = opt(True, "false: the axis is absent (e.g. no lift axis on the rig).")
    min_mm: float = opt(
        -40.0,
        "Travel limit (drive position, + closes / up): setpoints that would pass it are held "
        "there, feedback beyond it is a fault (S1). Lift default -10: the twin's table.",
        ge=-MAX_TRAVEL_MM,
        le=MAX_TRAVEL_MM,
    )
    max_mm: float = opt(
        40.0,
        "Travel limit: fingers 40 (the twin's domes start 3 mm off the object and meet at "
        "the centre of its widest, 70 mm object after 38 mm), lift 200; a lift request ending "
        "beyond it is refused naming this key.",
        ge=-MAX_TRAVEL_MM,
        le=MAX_TRAVEL_MM,
    )


# Lift travel on the twin: the object stands on the table at 0 (10 mm below it is margin for
# a drive settling about its start) and the scenario format lifts at most 200 mm.
LIFT_MIN_MM = -10.0
LIFT_MAX_MM = 200.0


def _axis(node_id: int, min_mm: float = -40.0, max_mm: float = 40.0) -> Any:
    return field(
        default_factory=lambda: AxisConfig(node_id=node_id, min_mm=min_mm, max_mm=max_mm),
        metadata={"doc": "One servo axis."},
    )


@dataclass
class ServosConfig:
    backend: str = opt(
        "cia402",
        "Servo protocol: `cia402` (CANopen) or `odrive` (CAN Simple).",
        choices=("cia402", "odrive"),
    )
    can: CanConfig = section(CanConfig, "The CAN bus.")
    left: AxisConfig = _axis(1)
    right: AxisConfig = _axis(2)
    lift: AxisConfig = _axis(3, LIFT_MIN_MM, LIFT_MAX_MM)
    heartbeat_ms: float = opt(
        100.0,
        "Daemon heartbeat producer period; drives consume it (S2). Whole ms on the wire "
        "(0x1016 is 16 bits of ms).",
        ge=1,
        le=65535,
    )
    drive_heartbeat_ms: float = opt(
        100.0,
        "Heartbeat period configured on each drive (0x1017, 16 bits of ms).",
        ge=1,
        le=65535,
    )
    heartbeat_lost_periods: int = opt(
        3, "Heartbeat lost after this many periods (S1, S2).", ge=1, le=100
    )
    feedback_lost_cycles: int = opt(
        3, "TPDO feedback missing this many finger cycles is a fault (S1).", ge=1, le=1000
    )
    setpoint_timeout_ms: float = opt(
        100.0, "No fresh setpoint for this long → quick stop.", gt=0, le=MAX_MS
    )
    sdo_timeout_s: float = opt(0.5, "SDO response timeout during set-up.", gt=0, le=60)


# --------------------------------------------------------------------------- runtime
@dataclass
class RuntimeConfig:
    socket: str | None = opt(
        None,
        "Control socket path. null: /run/tactiled/control.sock as root, else "
        "$XDG_RUNTIME_DIR/tactiled/control.sock; $TACTILED_SOCKET and --socket override.",
    )
    socket_group: str | None = opt(
        None, "Group owning the socket (state-changing methods need it)."
    )
    log_level: str = opt("info", "Log level.", choices=("debug", "info", "warning", "error"))
    gc_freeze: bool = opt(True, "gc.freeze() after start-up; collect only in slack time.")
    sched_fifo_priority: int = opt(
        0, "SCHED_FIFO priority of the loop thread; 0 keeps SCHED_OTHER.", ge=0, le=99
    )
    cpu_affinity: list[int] = opt(
        [], "CPUs the daemon may run on (each 0–1023, at most 1024); empty: all."
    )
    mlockall: bool = opt(False, "Lock all memory (mlockall) so the loop never page-faults.")
    watchdog: bool = opt(True, "Send WATCHDOG=1 to systemd while the loop meets its deadlines.")
    overrun_fault_count: int = opt(
        5, "This many consecutive missed finger cycles latch a FAULT (S1).", ge=1, le=1000
    )
    watch_queue_max: int = opt(
        256, "A watch client further behind than this many objects is dropped.", ge=1, le=100_000
    )


# --------------------------------------------------------------------------- recording
@dataclass
class RecordingConfig:
    directory: str = opt(
        "/var/lib/tactiled/recordings", "Where `record.start` writes recordings (StateDirectory)."
    )
    write_readings: bool = opt(True, "Also write readings.csv.")
    write_can_log: bool = opt(True, "Also write can.log (candump -L) of the bus.")


# --------------------------------------------------------------------------- zenoh
@dataclass
class ZenohConfig:
    """The fleet interface (docs/zenoh.md): publications, liveliness and queryables."""

    enabled: bool = opt(False, "Publish this gripper on Zenoh (needs the `zenoh` extra).")
    gripper_id: str = opt(
        "gripper", "This gripper's name in the fleet: letters, digits, `_` and `-`."
    )
    key_prefix: str | None = opt(
        None, "Key expression prefix of every key; null: `tactiled/<gripper_id>`."
    )
    mode: str = opt("peer", "Zenoh session mode.", choices=("peer", "client"))
    connect: list[str] = opt(
        [], "Endpoints to connect to, e.g. `tcp/<router-host>:7447` (a router, or a peer)."
    )
    listen: list[str] = opt(
        [], "Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` (or the rig's own address)."
    )
    config_file: str | None = opt(
        None,
        "A Zenoh JSON5 config file (TLS, access control, ...) applied first; `mode`, "
        "`connect` and `listen` above override it where given. Multicast scouting stays off "
        "unless this file turns it on.",
    )
    allow: list[str] = opt(
        [],
        "Zenoh ids (zid, hex) of the peers allowed to change state (grasp, release, reset, "
        "lift, estop). Empty: nobody; see docs/zenoh.md for who checks what.",
    )
    estop_open_to_all: bool = opt(
        False, "Accept `estop` from any peer (it only ever makes the gripper safer)."
    )
    state_period_s: float = opt(
        1.0,
        "The state is published on every change and at least this often.",
        gt=0,
        le=3600,
    )

    @property
    def prefix(self) -> str:
        """The key expression every key of this gripper starts with."""
        return self.key_prefix or f"tactiled/{self.gripper_id}"


# --------------------------------------------------------------------------- sim
@dataclass
class SimConfig:
    scenario: str = opt("exp2-paper-cup", "Scenario for `run --sim` without an argument.")
    physics_hz: float = opt(2000.0, "Physics step rate of the twin (≥ 1 kHz).", ge=1000, le=100_000)
    renderer_file: str | None = opt(None, "Renderer parameters YAML; null: documented defaults.")
    seed: int | None = opt(None, "Override the scenario's seed.", ge=0, le=2**32 - 1)


@dataclass
class Config:
    camera: CameraConfig = section(CameraConfig, "The two fingertip sensors' cameras.")
    imaging: ImagingConfig = section(ImagingConfig, "Frame → forces.")
    control: ControlConfig = section(ControlConfig, "The paper's stiffness control (R1–R12).")
    servos: ServosConfig = section(ServosConfig, "Finger and lift servos over CAN.")
    runtime: RuntimeConfig = section(RuntimeConfig, "The daemon.")
    recording: RecordingConfig = section(RecordingConfig, "Recordings.")
    sim: SimConfig = section(SimConfig, "The digital twin.")
    zenoh: ZenohConfig = section(ZenohConfig, "The fleet interface over Zenoh (docs/zenoh.md).")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, allow_unicode=True)


# --------------------------------------------------------------------------- loading
