"""Spot extraction: per element, per frame, G, sub-pixel centroid, area and saturation.

All ROIs have one size s_w × s_h, so the K ROIs of a frame are gathered as one (K·s_h, s_w)
block of ROI rows through a strided window view of the frame: one fancy-index copy of ROI
pixels only, never the whole frame, in which each ROI row is one s_w-byte item (one memcpy
per row). The per-pixel quantity is

    E = max(f − light·(μ + thr), 0)

the intensity above the per-pixel threshold level (μ the no-load mean, thr = max(k·σ,
threshold_min_dn) with σ the noise of the pixel's neighbourhood (tactiled.imaging.reference),
light the LED level against the reference), in float32. It is the
integrand of the integrated gray value G: continuous at the threshold, so a pixel flickering
across it adds almost nothing, which keeps G and the centroid quiet at rest (no false
slips, R3). Per element G = ΣE, the sub-pixel centroid (Σx·W, Σy·W) / ΣW with the weight

    W = E² / (E + knee),  knee = CENTROID_KNEE_DN

(NaN where G = 0), the area (pixels with E > 0) and the saturated pixels (f ≥ saturation_dn).
E itself has a kink at the threshold; sampled on the pixel grid, the centroid of E moves
with the spot's sub-pixel phase (pixel-locking, ±0.008 px at 1 N on the default spot). W
leaves the threshold with zero slope and grows like E − knee on the spot, which cuts that
error to an eighth without adding noise (docs/imaging.md, "Spot centroid").

The block is reduced by one compiled kernel (`tactiled.imaging.kernels.spots`, numba; one
call per frame, sums in float64).
Most ROI rows hold no pixel above the level, so the kernel first tests each row in
integers: a uint8 pixel f can exceed the real level light·level only if f > ⌊light_lo·level⌋
for any light_lo ≤ light (level ≥ 0). That uint8 table is cached for a band of light levels
around the current one (the LED drifts slowly) and capped one below the saturation level, so
saturated pixels always pass the test. E is evaluated only on rows that pass (about a tenth
of the ROI rows with a grasp); the result equals a dense evaluation of every pixel.

The LED light level is tracked from background pixels outside all ROIs (their mean against
the reference mean); the threshold level is scaled and G divided by it, so a slow LED drift
does not read as force.
"""

from __future__ import annotations

import math

import numpy as np

from tactiled.errors import DataError
from tactiled.imaging import kernels
from tactiled.imaging.layout import SensorMap
from tactiled.imaging.reference import NoLoadReference
from tactiled.types import ElementSpots

BACKGROUND_SAMPLES = 4096  # pixels outside the ROIs used to measure the light level
ROI_MARGIN_PX = 3  # background samples keep this far from any ROI
# The candidate table serves light levels within ± this share of the one it was built for
# (rebuilt about once a minute at the LED's 0.5 %/min; a wider band admits more rows).
CANDIDATE_BAND = 0.005
# Centroid weights W = E²/(E + knee): smooth at the threshold (pixel-locking of a kinked
# weight), about E − knee on the spot; twice the default threshold (docs/imaging.md).
CENTROID_KNEE_DN = 16.0


class Extractor:
    """Preallocated spot extraction for one sensor map and no-load reference."""

    def __init__(
        self,
        sensor_map: SensorMap,
        reference: NoLoadReference,
        saturation_dn: int = 255,
        centroid_knee_dn: float = CENTROID_KNEE_DN,
    ):
        if reference.shape != (sensor_map.height_px, sensor_map.width_px):
            raise ValueError("extractor: reference and sensor map differ in image size")
        if not (math.isfinite(centroid_knee_dn) and centroid_knee_dn >= 0):
            raise ValueError(f"extractor: centroid knee {centroid_knee_dn!r} is not ≥ 0")
        self.map = sensor_map
        self.saturation_dn = int(saturation_dn)
        self.centroid_knee_dn = float(centroid_knee_dn)  # 0: W = E (the plain centroid)
        h, w = reference.shape
        k = sensor_map.n_elements
        rw, rh = sensor_map.roi_size_px
        self._k, self._rw, self._rh, self._w, self._h = k, rw, rh, w, h
        x0 = sensor_map.roi[:, 0].astype(np.intp)
        y0 = sensor_map.roi[:, 1].astype(np.intp)
        self._x0, self._y0 = x0, y0
        # Window view of a frame whose items are rw-byte ROI rows: [y0, x0] is an ROI's
        # (rh,) rows, so the fancy index copies rh items per ROI.
        self._row_type = np.dtype((np.void, rw))
        self._win_shape = (h - rh + 1, w - rw + 1, rh)
        self._win_strides = (w, 1, w)
        self._block_shape = (k * rh, rw)
        # Threshold level μ + thr at every ROI pixel, as one (K·rh, rw) float32 block.
        level = reference.mean_dn + reference.threshold_dn
        win = np.lib.stride_tricks.sliding_window_view(level, (rh, rw))
        self._level = np.ascontiguousarray(win[y0, x0], dtype=np.float32).reshape(k * rh, rw)
        self._cand_level = np.empty((k * rh, rw), np.uint8)
        self._cand_lo = self._cand_hi = math.nan  # light band of the table (none yet)
        # Moments are taken relative to the ROI centre (well conditioned sums).
        self._ox = (rw - 1) / 2.0
        self._oy = (rh - 1) / 2.0
        self._origin = np.stack([x0 + self._ox, y0 + self._oy], 1)  # (K, 2)
        self._sat = np.empty(k, np.int64)
        # saturated_px of every frame without saturated pixels (read-only, shared)
        self.no_saturation = np.zeros(k, np.int64)
        self.no_saturation.flags.writeable = False
        # Background samples: a regular grid of pixels well outside every ROI, inside the
        # region the elements span (the lit dome), for the light level.
        mask = np.zeros((h, w), bool)
        span = np.hypot(sensor_map.cx_px - (w - 1) / 2, sensor_map.cy_px - (h - 1) / 2).max()
        yy, xx = np.mgrid[0:h, 0:w]
        mask[np.hypot(xx - (w - 1) / 2, yy - (h - 1) / 2) <= span + max(rw, rh) / 2] = True
        for rx0, ry0, rx1, ry1 in sensor_map.roi.tolist():
            m = ROI_MARGIN_PX
            mask[max(0, ry0 - m) : ry1 + m, max(0, rx0 - m) : rx1 + m] = False
        cand = np.flatnonzero(mask.ravel())
        if cand.size == 0:  # ROIs tile the whole image: fall back to every pixel outside ROIs
            cand = np.arange(h * w)
        step = max(1, cand.size // BACKGROUND_SAMPLES)
        self._bg_idx = cand[::step].astype(np.intp)
        self._bg_n = int(self._bg_idx.size)
        self._bg_saturated = 0
        self.bg_ref_mean_dn = float(reference.mean_dn.ravel()[self._bg_idx].mean())
        self.centroid_px = np.full((k, 2), np.nan)  # the last frame's centroids as (x, y)
        self._spots = kernels.get("spots")
        self._background = kernels.get("background")

    @property
    def roi_pixels(self) -> int:
        return self._k * self._rw * self._rh

    def background_level(self, gray: np.ndarray) -> float:
        """Mean gray level of the background samples of a (validated, C-contiguous) frame, DN."""
        total, self._bg_saturated = self._background(
            gray.reshape(-1), self._bg_idx, self.saturation_dn
        )
        return total / self._bg_n

    def saturated_fraction(self) -> float:
        """Share of the last background samples at the saturation level."""
        return self._bg_saturated / self._bg_n

    def extract(self, gray: np.ndarray, light: float = 1.0) -> ElementSpots:
        """Spots of a uint8 (H, W) frame; G divided by `light` (DataError for a bad frame)."""
        w = self._w
        if not isinstance(gray, np.ndarray) or gray.shape != (self._h, w) or gray.dtype != np.uint8:
            raise DataError(
                f"frame: expected a {w}x{self._h} uint8 gray image, got "
                f"{getattr(gray, 'dtype', type(gray).__name__)} {getattr(gray, 'shape', '')}"
            )
        light = float(light)
        if not (math.isfinite(light) and light > 0.0):
            raise DataError(f"extractor: light level {light} is not a finite number > 0")
        if not gray.flags.c_contiguous:
            gray = np.ascontiguousarray(gray)
        return self.extract_checked(gray, light)

    def _build_candidates(self, light: float) -> None:
        """The uint8 table ⌊light_lo·level⌋ that serves light levels in [light_lo, light_hi]."""
        lo = light * (1.0 - CANDIDATE_BAND)
        table = np.floor(self._level * np.float64(lo))
        np.clip(table, 0, self.saturation_dn - 1, out=table)
        self._cand_level[...] = table
        self._cand_lo, self._cand_hi = lo, light * (1.0 + CANDIDATE_BAND)

    def extract_checked(self, gray: np.ndarray, light: float = 1.0) -> ElementSpots:
        """extract() for a C-contiguous uint8 frame of the map's size and a light level > 0."""
        if not (self._cand_lo <= light <= self._cand_hi):
            self._build_candidates(light)
        win = np.ndarray(self._win_shape, self._row_type, gray, 0, self._win_strides)
        block = win[self._y0, self._x0].view(np.uint8).reshape(self._block_shape)
        k = self._k
        g = np.empty(k)  # fresh per frame: readings and callers keep them
        centroid = np.empty((k, 2))
        area = np.empty(k, np.int64)
        n_sat = self._spots(
            block, self._cand_level, self._level, light, self.saturation_dn, self.centroid_knee_dn,
            self._ox, self._oy, self._origin, g, centroid, area, self._sat,
        )  # fmt: skip
        self.centroid_px = centroid  # (K, 2) this frame's centroids as (x, y)
        return ElementSpots(
            g=g,
            cx_px=centroid[:, 0],
            cy_px=centroid[:, 1],
            area_px=area,
            saturated_px=self._sat.copy() if n_sat else self.no_saturation,
        )
