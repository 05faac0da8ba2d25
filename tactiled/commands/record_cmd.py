"""`tactiled record --source SRC --out DIR [--frames N | --seconds S]`: record any camera
source (sim, V4L2 device, recording, video file) to a recording directory (docs/design.md §7).

Every finished frame stays readable if the command is interrupted: Ctrl-C / SIGTERM close
the recording cleanly (exit 130), and even SIGKILL leaves it readable (S5, RecordingWriter).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tactiled.config import load_config
from tactiled.errors import DataError, Exit, InputMissing, TactiledError
from tactiled.types import FINGERS, NS_PER_S

if TYPE_CHECKING:
    from tactiled.drivers.camera import Camera
    from tactiled.recording import RecordingMeta
    from tactiled.types import Frame

log = logging.getLogger("tactiled.record")

INTERRUPTED = 130


def register(sub: argparse._SubParsersAction, only: str | None = None) -> None:
    # one command: `only` (the client path's argument, tactiled/cli.py) changes nothing
    p = sub.add_parser(
        "record",
        help="record frames from a camera source to a recording directory",
        description="Record frames from any camera source (sim, /dev/videoN, a recording, a "
        "video file) to a recording directory. Interrupting keeps every finished frame.",
    )
    p.add_argument(
        "--source",
        help="sim, a V4L2 device (/dev/video0, /dev/v4l/by-id/..., 0), a recording directory "
        "or a video file (default: camera.<sensor>.source from the config)",
    )
    p.add_argument("--out", required=True, help="new recording directory (or .mcap file) to write")
    p.add_argument(
        "--format",
        choices=("dir", "mcap"),
        default=None,
        help="dir: a recording directory (default); mcap: one MCAP file (docs/recording.md; "
        "the default when --out ends in .mcap)",
    )
    stop = p.add_mutually_exclusive_group()
    stop.add_argument("--frames", type=_positive_int, help="stop after N frames")
    stop.add_argument("--seconds", type=_positive_float, help="stop after S seconds of frames")
    p.add_argument("--sensor", choices=FINGERS, default="left", help="which sensor's config to use")
    p.add_argument(
        "--config", help="config file (default: $TACTILED_CONFIG, /etc/tactiled/tactiled.yaml)"
    )
    p.add_argument(
        "--fast",
        action="store_true",
        help="recording/video/sim: as fast as possible, not in real time",
    )
    p.add_argument("--loop", action="store_true", help="recording/video: start again at the end")
    p.add_argument("--seed", type=int, default=0, help="sim: renderer seed (default 0)")
    p.add_argument("--notes", default="", help="free text for meta.yaml")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument(
        "--from-daemon",
        action="store_true",
        help="let the running daemon record both sensors; --out is then a name in its "
        "recording.directory",
    )
    p.add_argument("--socket", metavar="PATH", help="with --from-daemon: the control socket")
    p.set_defaults(func=_run)


def _positive_int(s: str) -> int:
    v = int(s)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {s}")
    return v


def _positive_float(s: str) -> float:
    v = float(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {s}")
    return v


class _Stop:
    """SIGINT/SIGTERM set a flag; the loop finishes the frame in hand and closes cleanly."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _Stop:
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum: int, _frame: Any) -> None:
        self.signal = signum

    def __exit__(self, *exc: object) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


class _Progress:
    """A one-line stderr bar: frames, seconds of frames, measured fps."""

    def __init__(self, total: int | None, seconds: float | None, enabled: bool):
        self.total, self.seconds = total, seconds
        self.enabled = enabled
        self._last_draw = 0.0

    def update(self, n: int, span_s: float, fps: float, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last_draw < 0.1:
            return
        self._last_draw = now
        frac = None
        if self.total:
            frac = n / self.total
        elif self.seconds:
            frac = span_s / self.seconds
        bar = ""
        if frac is not None:
            fill = int(30 * min(frac, 1.0))
            bar = f"[{'#' * fill}{'.' * (30 - fill)}] {100 * min(frac, 1.0):3.0f}% "
        sys.stderr.write(f"\r{bar}{n} frames  {span_s:6.2f} s  {fps:5.1f} fps ")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _meta_for(
    args: argparse.Namespace, kind: str, cam: Camera, first: Frame, fps: float
) -> RecordingMeta:
    from tactiled.drivers.camera import RecordingCamera
    from tactiled.recording import SOURCE_RENDERED, RecordingMeta
    from tactiled.sim.camera import SimCamera

    h, w = first.gray.shape
    notes = args.notes
    renderer = None
    extra: dict[str, Any] = {}
    if kind == "sim":
        assert isinstance(cam, SimCamera)
        source = SOURCE_RENDERED
        renderer = {"seed": cam.renderer.seed, "params": cam.renderer.params.to_dict()}
        extra["script"] = "tactiled record --source sim (no load)"
    elif kind == "device":
        source = f"camera:{args.source_resolved}"
    elif kind == "recording":
        assert isinstance(cam, RecordingCamera) and cam.recording is not None
        src_meta = cam.recording.meta
        source = src_meta.source  # the frames are what they were: rendered or real
        renderer = src_meta.renderer
        extra = dict(src_meta.extra)
        notes = "; ".join(
            x for x in (f"copied from recording {cam.path}", src_meta.notes, notes) if x
        )
    else:
        source = f"video:{Path(args.source_resolved).resolve()}"
    return RecordingMeta(
        sensor_id=args.sensor,
        width_px=w,
        height_px=h,
        fps=fps,
        source=source,
        layout="default",
        renderer=renderer,
        notes=notes,
        extra=extra,
    )


def _run(args: argparse.Namespace) -> int:
    if args.from_daemon:
        from tactiled.commands.client_cmds import record_from_daemon

        return record_from_daemon(args)
    # Imported here: `record --from-daemon` is a client and starts without OpenCV.
    from tactiled.drivers.camera import (
        CameraFault,
        CorruptFrame,
        EndOfStream,
        RecordingCamera,
        open_camera,
        source_kind,
    )
    from tactiled.recording import Recording, RecordingWriter
    from tactiled.recording.mcap_io import SINGLE, McapWriter
    from tactiled.recording.mcap_read import McapFile
    from tactiled.sim.camera import SimCamera

    cfg = load_config(args.config)
    sensor = getattr(cfg.camera, args.sensor)
    source = args.source or sensor.source
    args.source_resolved = source
    try:
        kind = source_kind(source)
    except CameraFault as e:
        raise InputMissing(str(e)) from None
    sensor = dataclasses.replace(sensor, source=source)
    camera_cfg = dataclasses.replace(cfg.camera, realtime=cfg.camera.realtime and not args.fast)
    out = Path(args.out)
    fmt = args.format or ("mcap" if out.suffix == ".mcap" else "dir")
    if fmt == "mcap" and out.exists():
        raise TactiledError(f"{out}: already exists; choose a new file name", Exit.IO)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise TactiledError(
            f"{out}: already exists and is not empty; choose a new recording directory", Exit.IO
        )
    cam = open_camera(
        sensor,
        camera_cfg,
        loop=args.loop,
        sim_seed=args.seed,
        renderer_file=cfg.sim.renderer_file,
    )
    try:
        cam.open()
    except CameraFault as e:
        # a file that is there but is no video (or recording) is bad input, not a missing one
        if kind in ("video", "recording") and Path(source).exists():
            raise DataError(str(e)) from None
        raise InputMissing(str(e)) from None
    src_truth: dict[int, Any] = {}
    if isinstance(cam, RecordingCamera) and cam.recording is not None and not args.loop:
        src_truth = cam.recording.truth()  # by seq; a looped copy has new seqs and no truth
    fps = float(getattr(cam, "fps", sensor.fps))  # what the source runs at, not what was asked
    progress = _Progress(
        args.frames, args.seconds, enabled=not args.no_progress and sys.stderr.isatty()
    )
    writer: RecordingWriter | McapWriter | None = None
    n = corrupt = 0
    t_first: int | None = None
    span_s = 0.0
    ended = ""
    faulted = False
    try:
        with _Stop() as stop:
            while stop.signal is None:
                try:
                    frame = cam.read(timeout_s=0.25)
                except EndOfStream:
                    ended = "end of source"
                    break
                except CorruptFrame as e:
                    corrupt += 1
                    log.warning("%s (skipped)", e)
                    continue
                except CameraFault as e:
                    # the device backend reconnects on later reads and logs its attempts
                    log.log(logging.DEBUG if faulted else logging.WARNING, "%s", e)
                    faulted = True
                    continue
                if frame is None:
                    continue
                faulted = False
                if writer is None:
                    meta = _meta_for(args, kind, cam, frame, fps)
                    writer = McapWriter(out, meta) if fmt == "mcap" else RecordingWriter(out, meta)
                    t_first = frame.t_ns
                truth = cam.last_truth if isinstance(cam, SimCamera) else src_truth.get(frame.seq)
                writer.write_frame(frame, truth=truth)
                n += 1
                assert t_first is not None
                span_s = (frame.t_ns - t_first) / NS_PER_S
                progress.update(n, span_s, cam.health().fps_measured)
                if args.frames and n >= args.frames:
                    break
                if args.seconds and span_s >= args.seconds:
                    break
    finally:
        progress.update(n, span_s, cam.health().fps_measured, force=True)
        progress.done()
        cam.close()
        if writer is not None:
            writer.close()
    if writer is None:
        raise InputMissing(f"{source}: no frames recorded ({ended or 'interrupted'})")
    # read it back: what we say we wrote is there
    if fmt == "mcap":
        with McapFile(out) as mf:
            n_read = len(mf.sensors[SINGLE])
    else:
        n_read = len(Recording(out))
    extra = f", {corrupt} corrupt frames skipped" if corrupt else ""
    print(f"{out}: {n_read} frames, {span_s:.2f} s{extra}", file=sys.stderr)
    if stop.signal is not None:
        print(
            f"tactiled: interrupted; recording {out} is complete up to frame {n - 1}",
            file=sys.stderr,
        )
        return INTERRUPTED
    return Exit.OK
