"""``tactiled run``: build the daemon from the config, run its loop, shut it down cleanly.

Two ways to build the parts the loop drives:
- a rig: one camera per fingertip (``open_camera``), the imaging pipelines with each sensor's
  calibration, the servo backend on the configured CAN bus;
- ``--sim``: the digital twin in-process, in real time — its renderers are the cameras and its
  simulated drives answer on a virtual CAN bus — with the same pipelines, controller, core and
  servo driver code as a rig.

Signals: SIGTERM/SIGINT stop (drives quick-stopped, recording flushed, exit 0); SIGHUP reloads
the config file and applies what is safe to change while running (logged).
"""

from __future__ import annotations

import dataclasses
import gc
import importlib.util
import logging
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from tactiled import __version__
from tactiled.config import Config, config_source, load_config
from tactiled.core import GripperCore, Parts, pipelines_for, warm_imaging
from tactiled.errors import ConfigError, Exit, InputMissing, TactiledError
from tactiled.logsetup import setup_logging
from tactiled.runtime.companion_link import CompanionLink, open_companion
from tactiled.runtime.loop import Runtime
from tactiled.runtime.notify import Notifier
from tactiled.runtime.paths import resolve_socket_path
from tactiled.runtime.rt import apply_rt_options, freeze_gc, release_compiler_pages, trim_heap
from tactiled.runtime.sources import CameraSource
from tactiled.types import FINGERS, Frame

log = logging.getLogger("tactiled.daemon")

# Keys SIGHUP may change in a running daemon; everything else needs a restart, because it
# shapes hardware set-up (cameras, bus, drives), imaging references or the control law.
RELOADABLE = (
    "runtime.log_level",
    "runtime.watch_queue_max",
    "runtime.overrun_fault_count",
    "recording.directory",
    "recording.write_readings",
    "recording.write_can_log",
)


class ReferenceWarmup:
    """Collects ``imaging.reference_frames`` no-load frames per sensor at start-up (the drives
    are disabled, S3, so nothing touches the domes) and sets each pipeline's reference."""

    def __init__(self, pipelines: dict[str, Any], n_frames: int):
        self.pipelines = pipelines
        self.n = n_frames
        self.frames: dict[str, list[Frame]] = {f: [] for f in pipelines}
        self.done: set[str] = set()

    def add(self, finger: str, frame: Frame) -> None:
        if finger in self.frames and finger not in self.done and len(self.frames[finger]) < self.n:
            self.frames[finger].append(frame)

    def complete(self) -> bool:
        for finger, frames in self.frames.items():
            if finger in self.done or len(frames) < self.n:
                continue
            try:
                pipe = self.pipelines[finger]
                pipe.set_reference(frames)
                warm_imaging(pipe, frames)
                self.done.add(finger)
                log.info("%s: no-load reference from %d frames", finger, len(frames))
            except TactiledError as e:
                log.error("%s: no-load reference refused, taking it again: %s", finger, e)
            frames.clear()
        return self.done == set(self.frames)

    def describe(self) -> str:
        parts = [
            f"{f} {'done' if f in self.done else f'{len(fr)}/{self.n}'}"
            for f, fr in self.frames.items()
        ]
        return "taking the no-load reference: " + ", ".join(parts)


def build_rig(cfg: Config, clock) -> Parts:
    """Cameras, calibrated pipelines and the servo backend on the configured CAN bus."""
    from tactiled.drivers.camera.base import CameraFault
    from tactiled.drivers.camera.factory import open_camera
    from tactiled.drivers.servo import ServoFault, make_servo_backend

    pipelines = pipelines_for(cfg)  # references from the live cameras (ReferenceWarmup)
    cameras = {}
    try:
        for f in FINGERS:
            cam = open_camera(getattr(cfg.camera, f), cfg.camera, clock)
            cam.open()
            cameras[f] = cam
    except CameraFault as e:
        for cam in cameras.values():
            cam.close()
        raise InputMissing(f"camera: {e}") from None
    try:
        servo = make_servo_backend(cfg.servos)
    except (ServoFault, OSError, ValueError) as e:
        for cam in cameras.values():
            cam.close()
        c = cfg.servos.can
        raise InputMissing(f"servos.can ({c.interface} {c.channel}): {e}") from None
    core = GripperCore(cfg, pipelines, servo)
    desc = {f: f"camera:{getattr(cfg.camera, f).source}" for f in FINGERS}
    source = CameraSource(cameras, clock, cfg.camera.reconnect_backoff_s, desc)
    warmup = ReferenceWarmup(pipelines, cfg.imaging.reference_frames)
    return Parts(core, source, servo, {"scenario": None}, warmup)


def config_diff(old: Config, new: Config) -> list[str]:
    """Dotted keys whose values differ."""
    out: list[str] = []

    def walk(a: Any, b: Any, prefix: str) -> None:
        if dataclasses.is_dataclass(a):
            for f in dataclasses.fields(a):
                walk(getattr(a, f.name), getattr(b, f.name), f"{prefix}{f.name}.")
        elif a != b:
            out.append(prefix.rstrip("."))

    walk(old, new, "")
    return out


def apply_reload(rt: Runtime, path: str | None) -> list[str]:
    """SIGHUP: reload the config file; apply RELOADABLE keys, report the rest. Log lines out."""
    if path is None:
        return ["no config file in use (built-in defaults): nothing to reload"]
    new = load_config(path)  # ConfigError: the running config stays
    changed = config_diff(rt.cfg, new)
    if not changed:
        return [f"{path}: no changes"]
    applied = [k for k in changed if k in RELOADABLE]
    skipped = [k for k in changed if k not in RELOADABLE]
    settings = {}
    for key in applied:
        section, name = key.split(".")
        value = getattr(getattr(new, section), name)
        setattr(getattr(rt.cfg, section), name, value)
        settings[key] = value
    if "runtime.log_level" in applied:
        setup_logging(level=rt.cfg.runtime.log_level)
    if settings and rt.link is not None:
        rt.link.publish_config(settings)  # recording.*, the watch queue: the companion's
    lines = []
    if applied:
        lines.append(f"{path}: applied {', '.join(applied)}")
    if skipped:
        lines.append(f"{path}: NOT applied (restart the daemon to change): {', '.join(skipped)}")
    return lines


# Builds the parts on the twin (``tactiled.sim.live.build_sim``): given the config and the
# loop's clock, which starts at 0 when the loop does (the twin's time).
SimBuilder = Callable[[Config, Callable[[], int]], Parts]


def run_daemon(
    config_path: str | None,
    *,
    sim: SimBuilder | None = None,
    socket_path: str | None = None,
    debug_methods: bool = False,
    log_from_config: bool = True,
) -> int:
    cfg = load_config(config_path)
    if log_from_config:
        setup_logging(level=cfg.runtime.log_level)
    if not logging.getLogger().isEnabledFor(logging.DEBUG):
        # canopen logs every SDO and PDO set-up step at INFO: keep those for -vv.
        logging.getLogger("canopen").setLevel(logging.WARNING)
    src = config_source(cfg)
    if cfg.zenoh.enabled and importlib.util.find_spec("zenoh") is None:
        raise ConfigError(
            "zenoh.enabled: eclipse-zenoh is not installed (pip install 'tactiled[zenoh]')"
        )
    path, origin = resolve_socket_path(socket_path, cfg.runtime.socket)
    log.info(
        "tactiled %s starting (%s; config %s; socket %s from %s)",
        __version__,
        "sim" if sim else "rig",
        src or "built-in defaults",
        path,
        origin,
    )
    t0 = [0]
    if sim is not None:

        def clock() -> int:
            return time.monotonic_ns() - t0[0]  # the twin's time: 0 when its loop starts

        parts = sim(cfg, clock)
        t0[0] = time.monotonic_ns()
    else:
        clock = time.monotonic_ns
        parts = build_rig(cfg, clock)

    calibrations = {
        f: p.cal for f, p in parts.core.pipelines.items() if getattr(p, "cal", None) is not None
    }
    try:
        link = open_companion(
            cfg,
            path,
            sources=parts.source.describe(),
            calibrations=calibrations,
            can_io=getattr(parts.servo, "io", None),
            debug_methods=debug_methods,
        )
    except TactiledError:
        parts.source.close()
        raise
    try:
        # The companion imports while the loop gets ready; clients that connect meanwhile
        # wait in the listen backlog.
        link.start(clock())
        return _run_loop(cfg, parts, link, clock, path, src, debug_methods, sim is not None, t0)
    finally:
        link.shutdown()


def _run_loop(
    cfg: Config,
    parts: Parts,
    link: CompanionLink,
    clock: Callable[[], int],
    path: Path,
    src: str | None,
    debug_methods: bool,
    sim: bool,
    t0: list[int],
) -> int:
    notifier = Notifier()
    info = {
        "layout": {  # element positions, for the clients' per-element force maps
            f: {
                "x_mm": [round(float(v), 3) for v in p.map.x_mm],
                "y_mm": [round(float(v), 3) for v in p.map.y_mm],
            }
            for f, p in parts.core.pipelines.items()
        },
        "version": __version__,
        "config": src,
        "socket": str(path),
        "debug_methods": debug_methods,
        **parts.info,
    }
    rt = Runtime(
        cfg,
        parts.core,
        parts.source,
        drives_ready=parts.servo.ready,
        latch_fault=_fault_latcher(parts.core),
        link=link,
        notifier=notifier,
        clock=clock,
        info=info,
        warmup=parts.warmup,
        reload=lambda: apply_reload(rt, src),
    )

    def on_signal(signum: int, _frame: Any) -> None:
        rt.request_stop(signal.Signals(signum).name)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    old[signal.SIGHUP] = signal.signal(signal.SIGHUP, lambda *_: rt.request_reload())
    old[signal.SIGUSR1] = signal.signal(signal.SIGUSR1, lambda *_: rt.request_estop())
    # The safe order (S2): every real-time option, the frozen heap and the warm kernels are
    # in place before core.start arms the drives' heartbeat consumers, so nothing slow lies
    # between that and the loop's first heartbeat.
    gc.collect()
    trim_heap()
    rt.info["rt"] = apply_rt_options(cfg.runtime)
    rt.info["rt"]["gc_freeze"] = freeze_gc(cfg.runtime.gc_freeze)
    # Every kernel was compiled when the pipelines (and the twin) were built.
    rt.info["rt"]["compiler_pages"] = release_compiler_pages()
    if sim:
        t0[0] = time.monotonic_ns()  # the twin's time starts with the loop
    try:
        rc = rt.run()
    except TactiledError:
        raise
    except Exception as e:
        from tactiled.drivers.servo import ServoFault

        if isinstance(e, ServoFault):
            c = cfg.servos.can
            hint = (
                f"; servos.can is the virtual bus {c.channel!r}, where no drives exist: "
                "`tactiled run --sim` runs on the digital twin"
                if c.interface == "virtual" and not sim
                else f"; check the drives' power and the {c.interface} link {c.channel}"
            )
            raise InputMissing(f"servos: {e}{hint}") from None
        raise
    finally:
        link.shutdown()
        notifier.close()
        for s, h in old.items():
            signal.signal(s, h)
    log.info("stopped (%s)", rt.stop_reason or "loop ended")
    return rc if rc is not None else Exit.OK


def _fault_latcher(core: Any):
    """How the loop latches an overrun FAULT (S1) in the core: quick stop + latch + reason."""
    return lambda reason, t_ns: core.latch_fault(t_ns, reason)
