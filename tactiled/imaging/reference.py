"""The no-load reference: background and per-pixel noise from frames with nothing touching.

The spot threshold comes from the noise σ of the pixel's neighbourhood, not of the pixel
alone: a σ estimated from N = 30 frames is off by ±13 % per pixel (±1 DN of a 4σ = 8 DN
threshold), and that fixed pattern, subtracted under every spot, moved the spot centroid by a
sub-pixel error that no averaging of frames removes (docs/imaging.md, "Spot centroid"). The
variance averaged over a SIGMA_WINDOW_PX square follows any smooth change of the noise (shot
noise under vignetting) with an error of about 1 %. A pixel much noisier than its
neighbourhood (a hot pixel) keeps its own σ, so it cannot flicker above the threshold:
"much" is HOT_SIGMA_Z standard errors of a σ estimated from N frames (1/√(2(N − 1))),
so a pixel whose estimate is merely unlucky is not singled out (with 8 frames a fixed
1.5× would pick 3 % of the pixels, all with too high a threshold).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from tactiled.config import ImagingConfig
from tactiled.errors import DataError
from tactiled.imaging.layout import SensorMap
from tactiled.types import Frame

SIGMA_WINDOW_PX = 15  # the neighbourhood whose mean variance sets a pixel's threshold
HOT_SIGMA_Z = 5.0  # a pixel this many standard errors noisier keeps its own σ (hot pixel)


def hot_sigma_ratio(n_frames: int) -> float:
    """σ_pixel / σ_neighbourhood above which a pixel is hot, for σ from n_frames frames:
    1 + HOT_SIGMA_Z / √(2(n − 1)) (1.66 at 30 frames, 2.34 at 8)."""
    return 1.0 + HOT_SIGMA_Z / math.sqrt(2.0 * max(n_frames - 1, 1))


def threshold_sigma(sigma_dn: np.ndarray, n_frames: int) -> np.ndarray:
    """The σ the spot threshold uses: √ of the variance averaged over the pixel's
    SIGMA_WINDOW_PX square (edges mirrored), or the pixel's own σ (from n_frames frames)
    where that is more than hot_sigma_ratio(n_frames) times larger (hot pixels)."""
    var = np.square(sigma_dn, dtype=np.float64)
    local = np.sqrt(
        cv2.blur(var, (SIGMA_WINDOW_PX, SIGMA_WINDOW_PX), borderType=cv2.BORDER_REFLECT)
    )
    return np.where(sigma_dn > hot_sigma_ratio(n_frames) * local, sigma_dn, local)


@dataclass(frozen=True)
class NoLoadReference:
    """Per-pixel mean and σ of N no-load frames, and the spot threshold above the mean."""

    mean_dn: np.ndarray  # (H, W) float32 background
    sigma_dn: np.ndarray  # (H, W) float32 per-pixel noise
    threshold_dn: np.ndarray  # (H, W) float32 = max(k·threshold_sigma(σ, N), threshold_min_dn)
    n_frames: int

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.mean_dn.shape[0]), int(self.mean_dn.shape[1]))

    @classmethod
    def from_frames(
        cls, frames: Sequence[Frame | np.ndarray], imaging_cfg: ImagingConfig
    ) -> NoLoadReference:
        """Average frames (Frame or uint8 (H, W) arrays). DataError names a bad frame."""
        grays = [f.gray if isinstance(f, Frame) else f for f in frames]
        if len(grays) < 2:
            raise DataError(f"no-load reference: need at least 2 frames, got {len(grays)}")
        first = grays[0]
        for i, g in enumerate(grays):
            if not isinstance(g, np.ndarray) or g.dtype != np.uint8 or g.ndim != 2:
                raise DataError(
                    f"no-load reference: frame {i}: expected a 2-D uint8 gray image, got "
                    f"{getattr(g, 'dtype', type(g).__name__)} {getattr(g, 'shape', '')}"
                )
            if g.shape != first.shape:
                raise DataError(
                    f"no-load reference: frame {i}: size {g.shape[1]}x{g.shape[0]} differs "
                    f"from frame 0 ({first.shape[1]}x{first.shape[0]})"
                )
        acc = np.zeros(first.shape, np.float64)
        acc2 = np.zeros(first.shape, np.float64)
        for g in grays:
            gf = g.astype(np.float64)
            acc += gf
            acc2 += gf * gf
        n = len(grays)
        mean = acc / n
        var = np.maximum(acc2 / n - mean * mean, 0.0) * (n / (n - 1))
        sigma = np.sqrt(var)
        thr = np.maximum(
            imaging_cfg.threshold_k_sigma * threshold_sigma(sigma, n), imaging_cfg.threshold_min_dn
        )
        return cls(
            mean_dn=mean.astype(np.float32),
            sigma_dn=sigma.astype(np.float32),
            threshold_dn=thr.astype(np.float32),
            n_frames=n,
        )


def subtract_background(gray: np.ndarray, mean_dn: np.ndarray) -> np.ndarray:
    """gray − background as float32: negative where darker, never a uint8 wrap-around."""
    return np.subtract(gray, mean_dn, dtype=np.float32)


def loaded_elements(ref: NoLoadReference, sensor_map: SensorMap) -> list[int]:
    """Element ids whose ROI in the reference shows a contact spot: the brightest pixel of
    the ROI's inner half above the ROI rim's median by more than the spot threshold there.

    A reference taken while something touches the sensor makes that load read as zero and a
    later release as nothing at all; a smooth no-load background (vignetting, LED level)
    differs between an ROI's centre and its rim by far less than the threshold.
    """
    out = []
    mean = ref.mean_dn
    for i in range(sensor_map.n_elements):
        x0, y0, x1, y1 = (int(v) for v in sensor_map.roi[i])
        roi = mean[y0:y1, x0:x1]
        h, w = roi.shape
        rim = np.concatenate([roi[0], roi[-1], roi[1:-1, 0], roi[1:-1, -1]])
        inner = roi[h // 4 : h - h // 4, w // 4 : w - w // 4]
        thr = float(ref.threshold_dn[(y0 + y1) // 2, (x0 + x1) // 2])
        if float(inner.max()) - float(np.median(rim)) > thr:
            out.append(int(sensor_map.ids[i]))
    return out
