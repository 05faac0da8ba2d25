"""Imaging benchmark: frame → TactileReading through the real Pipeline.process.

Figures (µs are per frame; OpenCV and BLAS on one thread while measuring):

* ``extract_us_p50`` / ``extract_us_p99``: 41 elements, 640×480, whole frame → reading.
* ``blob_baseline_us_p50``: the same frames through a cv2.SimpleBlobDetector extraction
  (the marker/blob method of vision-tactile stacks such as TacTip), measured in the same run;
  ``extract_speedup`` = baseline / ours.
* ``extract_cpu_us_p50``, ``blob_baseline_cpu_us_p50``: the same as thread CPU time, which
  excludes time the scheduler gave to other processes on a shared machine.
* ``extract_us_p50_320x240``, ``extract_us_p50_1280x960``: the default layout at other
  resolutions (ROI pixels grow with the square of the resolution).
* ``extract_us_p50_100el``, ``extract_us_p50_400el``: grid layouts at 640×480.
* ``render_us_p50`` (a grasp: 9 loaded elements) and ``render_us_p50_41el`` (all loaded).
* ``imaging_peak_mem_kb``: tracemalloc peak while processing frames (after set-up).
"""

from __future__ import annotations

import contextlib
import ctypes
import glob
import os
import time
import tracemalloc
from collections.abc import Iterator

import cv2
import numpy as np

from tactiled.config import Config
from tactiled.imaging.calibration import ForceModel
from tactiled.imaging.layout import SensorMap
from tactiled.imaging.pipeline import Pipeline
from tactiled.imaging.reference import NoLoadReference
from tactiled.sim.renderer import Renderer
from tactiled.types import Frame, Health, TactileReading

FRAME_NS = 16_666_667


def _openblas() -> tuple[ctypes.CDLL, str, str] | None:
    """numpy's bundled OpenBLAS and its thread-count setter/getter, when present."""
    libs = glob.glob(
        os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "*openblas*")
    )
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for setter, getter in (
            ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
            ("openblas_set_num_threads", "openblas_get_num_threads"),
        ):
            if hasattr(lib, setter) and hasattr(lib, getter):
                return lib, setter, getter
    return None


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """OpenCV and numpy's BLAS on one thread while measuring: single-core figures.

    The process is not pinned to a CPU: on a shared machine pinning only adds waiting.
    """
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    blas = _openblas()
    blas_threads = None
    if blas:
        lib, setter, getter = blas
        blas_threads = getattr(lib, getter)()
        getattr(lib, setter)(1)
    try:
        yield
    finally:
        cv2.setNumThreads(threads)
        if blas and blas_threads:
            getattr(blas[0], blas[1])(blas_threads)


def _grasp_loads(rng: np.random.Generator, k: int, n_loaded: int) -> tuple[np.ndarray, np.ndarray]:
    """A contact patch: n_loaded elements with 0.2–2 N and up to ±0.3 N shear."""
    fn = np.zeros(k)
    ft = np.zeros((k, 2))
    idx = rng.choice(k, size=min(n_loaded, k), replace=False)
    fn[idx] = rng.uniform(0.2, 2.0, idx.size)
    ft[idx] = rng.uniform(-0.3, 0.3, (idx.size, 2))
    return fn, ft


class Setup:
    """A rendered sensor with its pipeline and a set of grasp frames."""

    def __init__(self, sensor_map: SensorMap, n_frames: int, n_loaded: int, seed: int = 1):
        cfg = Config()
        self.map = sensor_map
        self.renderer = Renderer(sensor_map, seed=seed)
        k = sensor_map.n_elements
        z1, z2 = np.zeros(k), np.zeros((k, 2))
        ref = [
            self.renderer.render(i * FRAME_NS, z1, z2) for i in range(cfg.imaging.reference_frames)
        ]
        self.pipeline = Pipeline(sensor_map, None, cfg.imaging, cfg.control)
        self.reference = self.pipeline.set_reference(ref)
        rng = np.random.default_rng(seed)
        self.loads = [_grasp_loads(rng, k, n_loaded) for _ in range(n_frames)]
        self.frames = [
            Frame(i, (100 + i) * FRAME_NS, self.renderer.render((100 + i) * FRAME_NS, fn, ft))
            for i, (fn, ft) in enumerate(self.loads)
        ]


def _times_us(fn, items: list, reps: int, clock=time.perf_counter_ns) -> np.ndarray:
    for it in items[:5]:  # warm caches
        fn(it)
    out = np.empty(reps)
    n = len(items)
    for i in range(reps):
        it = items[i % n]
        t0 = clock()
        fn(it)
        out[i] = clock() - t0
    return out / 1000.0


class BlobBaseline:
    """TacTip-style extraction: SimpleBlobDetector on the background-subtracted frame.

    Each detected blob is assigned to the element whose ROI holds its centre; the blob's
    position is the element's centroid and its area (π·(size/2)²) times the mean spot level
    stands in for G. Then the same force model and reading as the pipeline. The detector is
    set up the way TacTip-style marker pipelines use it: bright blobs, a threshold sweep from
    just above the background noise to the spot level at OpenCV's default step (10 DN,
    12 levels), and circularity/inertia/convexity filters on.
    """

    SPOT_LEVEL_DN = 60.0

    def __init__(self, pipeline: Pipeline, ref: NoLoadReference):
        self.p = pipeline
        self.bg_u8 = np.clip(np.rint(ref.mean_dn + ref.threshold_dn), 0, 255).astype(np.uint8)
        params = cv2.SimpleBlobDetector_Params()
        params.blobColor = 255
        params.minThreshold = 8
        params.maxThreshold = 128
        params.thresholdStep = 10
        params.minRepeatability = 2
        params.minDistBetweenBlobs = 4
        params.filterByArea = True
        params.minArea = 3
        params.maxArea = 2000
        params.filterByCircularity = True
        params.minCircularity = 0.5
        params.filterByConvexity = True
        params.minConvexity = 0.7
        params.filterByInertia = True
        params.minInertiaRatio = 0.3
        self.det = cv2.SimpleBlobDetector_create(params)
        m = pipeline.map
        self.model = ForceModel(pipeline.cal, pipeline.control.contact_n)
        self.k = m.n_elements
        self.roi = m.roi
        rw, rh = m.roi_size_px
        # Element lookup by pixel: -1 outside every ROI.
        self.owner = np.full((m.height_px, m.width_px), -1, np.int32)
        for i, (x0, y0, x1, y1) in enumerate(m.roi.tolist()):
            self.owner[y0:y1, x0:x1] = i

    def process(self, frame: Frame) -> TactileReading:
        diff = cv2.subtract(frame.gray, self.bg_u8)
        kps = self.det.detect(diff)
        k = self.k
        g = np.zeros(k)
        cx = np.full(k, np.nan)
        cy = np.full(k, np.nan)
        for kp in kps:
            x, y = kp.pt
            i = self.owner[int(round(y)), int(round(x))]
            if i < 0:
                continue
            area = np.pi * (kp.size / 2.0) ** 2
            if area * self.SPOT_LEVEL_DN > g[i]:
                g[i] = area * self.SPOT_LEVEL_DN
                cx[i], cy[i] = x, y
        fn = self.model.normal(g)
        d = self.model.displacement_mm(cx, cy)
        ft = self.model.shear(fn, d)
        total = float(fn.sum())
        xy = fn @ d / total if total > 0 else np.zeros(2)
        return TactileReading(
            frame.t_ns,
            frame.seq,
            fn,
            ft,
            float(fn.max()),
            total,
            float(xy[0]),
            float(xy[1]),
            Health(),
        )


def run(quick: bool) -> dict[str, float | int]:
    reps = 300 if quick else 3000
    n_frames = 16 if quick else 64
    out: dict[str, float | int] = {}
    main = Setup(SensorMap.default(), n_frames, n_loaded=9)
    with one_thread():
        ours = _times_us(main.pipeline.process, main.frames, reps)
        blob = BlobBaseline(main.pipeline, main.reference)
        base = _times_us(blob.process, main.frames, max(reps // 5, 50))
        out["extract_us_p50"] = round(float(np.median(ours)), 2)
        out["extract_us_p99"] = round(float(np.percentile(ours, 99)), 2)
        out["blob_baseline_us_p50"] = round(float(np.median(base)), 2)
        out["extract_speedup"] = round(out["blob_baseline_us_p50"] / out["extract_us_p50"], 2)
        # CPU time of this thread: what a frame costs when other processes share the cores
        # (wall-clock figures above include time the scheduler gave to others).
        cpu = time.thread_time_ns
        ours_cpu = _times_us(main.pipeline.process, main.frames, reps, cpu)
        base_cpu = _times_us(blob.process, main.frames, max(reps // 5, 50), cpu)
        out["extract_cpu_us_p50"] = round(float(np.median(ours_cpu)), 2)
        out["blob_baseline_cpu_us_p50"] = round(float(np.median(base_cpu)), 2)
        out["extract_roi_px"] = main.pipeline.extractor.roi_pixels
        for w, h in ((320, 240), (1280, 960)):
            s = Setup(SensorMap.default(w, h), min(n_frames, 16), n_loaded=9)
            t = _times_us(s.pipeline.process, s.frames, reps)
            out[f"extract_us_p50_{w}x{h}"] = round(float(np.median(t)), 2)
            out[f"extract_roi_px_{w}x{h}"] = s.pipeline.extractor.roi_pixels
        for n in (100, 400):
            s = Setup(SensorMap.grid(n), min(n_frames, 16), n_loaded=n // 4)
            t = _times_us(s.pipeline.process, s.frames, reps)
            out[f"extract_us_p50_{n}el"] = round(float(np.median(t)), 2)
            out[f"extract_roi_px_{n}el"] = s.pipeline.extractor.roi_pixels
        r = main.renderer
        loads = main.loads
        times = _times_us(lambda ld: r.render(123 * FRAME_NS, ld[0], ld[1]), loads, reps)
        out["render_us_p50"] = round(float(np.median(times)), 2)
        rng = np.random.default_rng(2)
        full = [_grasp_loads(rng, 41, 41) for _ in range(8)]
        times = _times_us(lambda ld: r.render(123 * FRAME_NS, ld[0], ld[1]), full, reps // 2)
        out["render_us_p50_41el"] = round(float(np.median(times)), 2)
    tracemalloc.start()
    base_mem = tracemalloc.get_traced_memory()[0]
    tracemalloc.reset_peak()
    for f in main.frames:
        main.pipeline.process(f)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    out["imaging_peak_mem_kb"] = round((peak - base_mem) / 1024.0, 1)
    return out
