"""Controller samples from every frame: the recent readings of one sensor combined per element.

The camera delivers several frames per sensor sample (60 fps against 100 ms: six). The
urgent checks (R1 contact, R8/R9 force limits) run on each frame; the sample logic (R2–R4,
R6, R10) reads one sample per interval. ``SampleWindow`` gives it the last ``n`` healthy
readings combined robustly per element (docs/imaging.md, "Controller samples"):

- Fn: the median. Fn is a monotone function of G, so it is the force of the median G.
- shear, per axis: the mean of the frames whose spot displacement lies within
  ``step_mm`` (half the slip threshold dr_mm) of the median displacement. Frame noise
  averages as in a plain mean (the median alone keeps more of it), while a step of
  more than step_mm (a slip) leaves the minority frames out: with an odd n the step shows
  whole at the sample whose window holds most of the new frames, never split over two
  samples below the dr threshold as a mean would split it; an outlier frame is left out.

The fingertip aggregates (Fmax, Ftotal, the centroid x_G, y_G of R3) are recomputed from the
combined element forces exactly as the pipeline computes them.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from tactiled.types import TactileReading


def frames_per_sample(sample_frames: int | None, sensor_interval_ms: float, fps: float) -> int:
    """Readings combined into one sample: `sample_frames`, or (None) the largest odd count of
    frames within one sensor interval at `fps` (5 at 100 ms and 60 fps; at least 1). Odd, so
    the median is one frame's value: a step (a slip) shows whole in one sample, never split."""
    if sample_frames is not None:
        return max(1, int(sample_frames))
    n = max(1, int(sensor_interval_ms * fps / 1000.0 + 1e-9))
    return n if n % 2 else n - 1


def combine(values: np.ndarray) -> np.ndarray:
    """The per-element combination over axis 0 (frames): the median."""
    return np.median(values, axis=0)


def combine_steps(values: np.ndarray, step: float) -> np.ndarray:
    """Per element over axis 0 (frames): the mean of the values within `step` of their
    median (the median where none is, which an even count can give)."""
    med = np.median(values, axis=0)
    near = np.abs(values - med) <= step
    n = near.sum(axis=0)
    total = np.where(near, values, 0.0).sum(axis=0)
    return np.where(n > 0, total / np.maximum(n, 1), med)


class SampleWindow:
    """The last `n_frames` healthy readings of one sensor and their combination."""

    def __init__(
        self,
        n_frames: int,
        pos_mm: np.ndarray,
        k_n_mm: np.ndarray,
        shear_centroid: bool,
        step_mm: float,
    ):
        if n_frames < 1:
            raise ValueError(f"n_frames must be ≥ 1, got {n_frames}")
        if not step_mm > 0:
            raise ValueError(f"step_mm must be > 0, got {step_mm}")
        self.n_frames = int(n_frames)
        self.step_mm = float(step_mm)  # shear: displacement steps larger than this stay whole
        self._pos_mm = np.asarray(pos_mm, dtype=float)  # (K, 2) element positions
        self._k_n_mm = np.asarray(k_n_mm, dtype=float)  # (K, 2) shear stiffness
        self._shear_centroid = bool(shear_centroid)
        self._fn: deque[np.ndarray] = deque(maxlen=self.n_frames)
        self._ft: deque[np.ndarray] = deque(maxlen=self.n_frames)

    @classmethod
    def of(cls, pipeline: Any, n_frames: int) -> SampleWindow | None:
        """A window for an imaging Pipeline, or None when there is nothing to combine
        (one frame per sample, or a pipeline without element positions, e.g. a test fake)."""
        pipeline = getattr(pipeline, "pipeline", pipeline)  # a wrapper (replay's shared stream)
        if n_frames <= 1 or not hasattr(pipeline, "model") or not hasattr(pipeline, "map"):
            return None
        m = pipeline.map
        pos = np.stack([m.x_mm, m.y_mm], 1)
        step_mm = 0.5 * pipeline.control.dr_mm
        return cls(n_frames, pos, pipeline.model.k_n_mm, pipeline.centroid_shear, step_mm)

    def clear(self) -> None:
        self._fn.clear()
        self._ft.clear()

    def push(self, reading: TactileReading) -> TactileReading:
        """Add a healthy reading; the combined reading of the window (time, seq and health
        of the newest one). A rejected reading is returned as it is and not added."""
        if reading.health.rejected is not None:
            return reading
        self._fn.append(reading.fn_n)
        self._ft.append(reading.ft_n)
        if len(self._fn) == 1:
            return reading
        fn = combine(np.stack(self._fn))
        # shear as spot displacement (mm) so the step is the same on any feeler
        disp_mm = combine_steps(np.stack(self._ft) / self._k_n_mm, self.step_mm)
        ft = disp_mm * self._k_n_mm
        ft[fn <= 0.0] = 0.0  # as the pipeline: no shear without contact
        return self._reading(reading, fn, ft)

    def _reading(self, newest: TactileReading, fn: np.ndarray, ft: np.ndarray) -> TactileReading:
        ftotal = float(fn.sum())
        fmax = float(fn.max()) if fn.size else 0.0
        x_g = y_g = 0.0
        if ftotal > 0.0:
            xy = ft / self._k_n_mm if self._shear_centroid else self._pos_mm
            x_g = float(fn @ xy[:, 0]) / ftotal
            y_g = float(fn @ xy[:, 1]) / ftotal
        return TactileReading(
            newest.t_ns, newest.seq, fn, ft, fmax, ftotal, x_g, y_g, newest.health
        )
