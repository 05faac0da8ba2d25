"""ODrive CAN Simple backend (firmware 0.5.x): closed-loop velocity control over cantools.

Frames are encoded and decoded with our DBC (``tactiled/data/dbc/odrive_cansimple.dbc``, node-0
frame ids); on the bus the identifier is ``node_id << 5 | cmd_id``. ``start`` puts each axis
in IDLE with velocity control (S3); ``enable`` requests CLOSED_LOOP_CONTROL. Every cycle
sends ``Set_Input_Vel`` to every axis, which also feeds the ODrive's axis watchdog: a dead
daemon lets the watchdog expire and the ODrive drops to IDLE by itself (the ODrive's S2).
Feedback is the ODrive's own periodic ``Heartbeat`` and ``Get_Encoder_Estimates``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import can
from tactiled.drivers.servo.base import AXES, ServoFault
from tactiled.drivers.servo.canbase import ENABLE_TIMEOUT_MS, AxisState, CanServoBackend
from tactiled.drivers.servo.cia402_fsm import Goal

from tactiled import data as shipped
from tactiled.config import AxisConfig, ServosConfig
from tactiled.types import DriveState, FingerCommand, ServoFeedback

if TYPE_CHECKING:
    import cantools

log = logging.getLogger(__name__)

DBC_PATH = shipped.path("dbc", "odrive_cansimple.dbc")

AXIS_STATE_IDLE = 1
AXIS_STATE_CLOSED_LOOP = 8
CONTROL_MODE_VELOCITY = 2
INPUT_MODE_PASSTHROUGH = 1
INPUT_MODE_VEL_RAMP = 2

AXIS_ERRORS = {
    0x1: "INVALID_STATE",
    0x40: "MOTOR_FAILED",
    0x80: "SENSORLESS_ESTIMATOR_FAILED",
    0x100: "ENCODER_FAILED",
    0x200: "CONTROLLER_FAILED",
    0x800: "WATCHDOG_TIMER_EXPIRED",
    0x1000: "MIN_ENDSTOP_PRESSED",
    0x2000: "MAX_ENDSTOP_PRESSED",
    0x4000: "ESTOP_REQUESTED",
    0x20000: "HOMING_WITHOUT_ENDSTOP",
    0x40000: "OVER_TEMP",
    0x80000: "UNKNOWN_POSITION",
}


def axis_error_text(code: int) -> str:
    names = [n for bit, n in AXIS_ERRORS.items() if code & bit]
    rest = code & ~sum(b for b in AXIS_ERRORS if code & b)
    if rest:
        names.append(f"0x{rest:X}")
    return "|".join(names) or "NONE"


def load_dbc() -> cantools.database.can.Database:
    # imported here: a CiA 402 rig (and the loop of every twin) need not hold cantools' 60
    # modules, 3 MB of the loop's memory
    import cantools

    return cantools.database.load_file(str(DBC_PATH))


def frame_id(node_id: int, cmd_id: int) -> int:
    return (node_id << 5) | cmd_id


@dataclass(kw_only=True)
class _Axis(AxisState):
    axis_state: int | None = None
    axis_error: int = 0
    pos_turns: float = 0.0
    vel_turns_s: float = 0.0
    got_estimate: bool = False
    quick_stop_mode_sent: bool = False  # PASSTHROUGH in effect (restored on enable)


class OdriveBackend(CanServoBackend):
    """All ODrive axes of the gripper on one CAN bus."""

    BACKEND = "odrive"
    _axes: dict[str, _Axis]  # type: ignore[assignment]

    def __init__(
        self, cfg: ServosConfig, bus: can.BusABC, *, idle: Callable[[], None] | None = None
    ):
        del idle  # ODrive set-up never waits for an answer
        for name in AXES:
            a: AxisConfig = getattr(cfg, name)
            if a.enabled and a.node_id > 0x3F:
                raise ServoFault(
                    f"servos.{name}.node_id: ODrive node ids are 0..63, got {a.node_id}"
                )
        self.db = load_dbc()
        self._msgs = {m.name: m for m in self.db.messages}
        super().__init__(cfg, bus)
        self._by_node: dict[int, _Axis] = {}
        for name in AXES:
            a = getattr(cfg, name)
            if a.enabled:
                self._add_axis(_Axis(name=name, cfg=a))
                self._by_node[a.node_id] = self._axes[name]

    # ------------------------------------------------------------------ frames
    def _send(self, axis: _Axis, name: str, t_ns: int, **signals: float) -> None:
        msg = self._msgs[name]
        data = msg.encode(signals) if msg.signals else b""
        self.io.send(frame_id(axis.cfg.node_id, msg.frame_id), data, t_ns)

    def _send_mode(self, axis: _Axis, input_mode: int, t_ns: int) -> None:
        self._send(
            axis,
            "Set_Controller_Mode",
            t_ns,
            Control_Mode=CONTROL_MODE_VELOCITY,
            Input_Mode=input_mode,
        )

    def _on_frame(self, msg: can.Message) -> None:
        if msg.is_extended_id:
            return
        axis = self._by_node.get(msg.arbitration_id >> 5)
        if axis is None:
            return
        cmd, t_ns = msg.arbitration_id & 0x1F, self.io.now_ns
        if cmd == self._msgs["Heartbeat"].frame_id:
            sig = self._msgs["Heartbeat"].decode(msg.data, decode_choices=False)
            axis.axis_error = int(sig["Axis_Error"])
            axis.axis_state = int(sig["Axis_State"])
            axis.heartbeat_t_ns = t_ns
        elif cmd == self._msgs["Get_Encoder_Estimates"].frame_id:
            sig = self._msgs["Get_Encoder_Estimates"].decode(msg.data)
            axis.pos_turns = float(sig["Pos_Estimate"])
            axis.vel_turns_s = float(sig["Vel_Estimate"])
            axis.feedback_t_ns = t_ns
            axis.got_estimate = True

    # ------------------------------------------------------------------ health (S1)
    def _axis_health(self, axis: _Axis, t_ns: int) -> None:
        if axis.got_estimate:
            axis.missed_cycles = 0
        elif t_ns > self._start_t_ns:
            axis.missed_cycles += 1
            if axis.missed_cycles >= self.cfg.feedback_lost_cycles:
                self._latch(
                    t_ns,
                    f"{axis.where}: feedback lost ({axis.missed_cycles} cycles without "
                    "encoder estimates)",
                )
        axis.got_estimate = False
        if axis.axis_error:
            self._latch(t_ns, f"{axis.where}: axis error {axis_error_text(axis.axis_error)}")

    def _axis_enabled(self, axis: _Axis) -> bool:
        return axis.axis_state == AXIS_STATE_CLOSED_LOOP

    def _not_enabled_text(self, axis: _Axis) -> str:
        return f"axis not in closed loop control {ENABLE_TIMEOUT_MS} ms after enable"

    # ------------------------------------------------------------------ setpoints
    def _send_setpoint(self, axis: _Axis, t_ns: int) -> None:
        turns_s = axis.velocity_mm_s() * axis.velocity_units_per_mm_s
        self._send(axis, "Set_Input_Vel", t_ns, Input_Vel=turns_s, Input_Torque_FF=0.0)

    def _send_quick_stop(self, axis: _Axis, t_ns: int) -> None:
        """Zero velocity at once, passthrough input (no ramp): the ODrive brakes at its
        current limit and holds in closed loop."""
        if not axis.quick_stop_mode_sent:
            self._send_mode(axis, INPUT_MODE_PASSTHROUGH, t_ns)
            axis.quick_stop_mode_sent = True
        self._send(axis, "Set_Input_Vel", t_ns, Input_Vel=0.0, Input_Torque_FF=0.0)

    def _enable_axis(self, axis: _Axis, t_ns: int) -> None:
        if axis.quick_stop_mode_sent:  # back to the ramped input of normal control
            self._guarded(t_ns, lambda: self._send_mode(axis, INPUT_MODE_VEL_RAMP, t_ns))
            axis.quick_stop_mode_sent = False
        self._guarded(
            t_ns,
            lambda: self._send(
                axis, "Set_Axis_State", t_ns, Axis_Requested_State=AXIS_STATE_CLOSED_LOOP
            ),
        )

    def _disable_axis(self, axis: _Axis, t_ns: int) -> None:
        self._send(axis, "Set_Axis_State", t_ns, Axis_Requested_State=AXIS_STATE_IDLE)

    # ------------------------------------------------------------------ ServoBackend
    def start(self, t_ns: int) -> None:
        self.io.now_ns = t_ns
        self._start_t_ns = t_ns
        try:
            for axis in self._axes.values():
                self._send(axis, "Set_Axis_State", t_ns, Axis_Requested_State=AXIS_STATE_IDLE)
                self._send_mode(axis, INPUT_MODE_VEL_RAMP, t_ns)
                axis.heartbeat_t_ns = axis.feedback_t_ns = t_ns
                axis.goal = Goal.DISABLED  # S3
        except can.CanError as e:
            raise ServoFault(f"ODrive set-up: CAN send failed: {e}") from None
        self._started = True

    def feedback(self, axis: str) -> ServoFeedback | None:
        ax = self._axes.get(axis)
        if ax is None or ax.axis_state is None:
            return None
        if ax.axis_error:
            state = DriveState.FAULT
        elif ax.axis_state == AXIS_STATE_CLOSED_LOOP:
            quick = ax.goal is Goal.QUICK_STOP
            state = DriveState.QUICK_STOP_ACTIVE if quick else DriveState.OPERATION_ENABLED
        elif ax.axis_state == AXIS_STATE_IDLE:
            state = DriveState.SWITCH_ON_DISABLED
        else:
            state = DriveState.NOT_READY
        d = ax.cfg.direction
        return ServoFeedback(
            t_ns=ax.feedback_t_ns,
            position_mm=ax.pos_turns * d / ax.counts_per_mm,
            velocity_mm_s=ax.vel_turns_s * d / ax.velocity_units_per_mm_s,
            state=state,
            fault=axis_error_text(ax.axis_error) if ax.axis_error else None,
        )

    def reset(self, t_ns: int) -> None:
        self.io.now_ns = t_ns
        self._fault = self._fault_t_ns = None
        for axis in self._axes.values():
            axis.goal = Goal.DISABLED
            axis.command = FingerCommand.disabled()
            axis.missed_cycles = 0
            axis.not_enabled_since_ns = None
            axis.axis_error = 0
            axis.heartbeat_t_ns = max(axis.heartbeat_t_ns, t_ns)
            self._guarded(t_ns, lambda ax=axis: self._send(ax, "Clear_Errors", t_ns))
            self._guarded(t_ns, lambda ax=axis: self._disable_axis(ax, t_ns))

    def ready(self) -> bool:
        return self._started and all(
            ax.axis_state is not None and ax.feedback_t_ns > self._start_t_ns
            for ax in self._axes.values()
        )

    def close(self) -> None:
        if self._closed:
            return
        if self._started:
            t_ns = self.io.now_ns
            for axis in self._axes.values():
                try:
                    self._send(axis, "Set_Input_Vel", t_ns, Input_Vel=0.0, Input_Torque_FF=0.0)
                    self._disable_axis(axis, t_ns)
                except can.CanError as e:
                    log.warning("close: stop of %s not sent: %s", axis.name, e)
        self._closed = True
        self.io.close()
