"""Frame → TactileReading: validation, extraction, force model, fingertip aggregates, health.

A frame that cannot be trusted (wrong type, size or channel count, lost light, all white,
no reference yet) is rejected with a reason and never yields forces (S1, S4).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from tactiled.config import ControlConfig, ImagingConfig
from tactiled.errors import DataError
from tactiled.imaging import kernels
from tactiled.imaging.calibration import Calibration, ForceModel
from tactiled.imaging.extract import Extractor
from tactiled.imaging.layout import SensorMap
from tactiled.imaging.reference import NoLoadReference
from tactiled.types import ElementSpots, Frame, Health, TactileReading

LIGHT_SMOOTHING = 1.0 / 16.0  # light level: exponential smoothing per frame (the LED drifts slowly)
WHITE_FRACTION = 0.5  # a frame with this share of background samples saturated is all white
DEAD_MIN_NEIGHBOURS = 3  # an element needs this many neighbours to be called dead
_UINT8 = np.dtype(np.uint8)


class Pipeline:
    """One sensor's imaging: ``set_reference(frames)`` once, then ``process(frame)``."""

    def __init__(
        self,
        sensor_map: SensorMap,
        calibration: Calibration | None,
        imaging_cfg: ImagingConfig,
        control_cfg: ControlConfig,
    ):
        self.map = sensor_map
        self.cal = calibration or Calibration.default(sensor_map)
        if self.cal.layout.n_elements != sensor_map.n_elements:
            raise DataError(
                f"calibration {self.cal.sensor_id!r}: its layout has "
                f"{self.cal.layout.n_elements} elements, the sensor map {sensor_map.n_elements}"
            )
        if not np.array_equal(self.cal.layout.ids, sensor_map.ids):
            raise DataError(
                f"calibration {self.cal.sensor_id!r}: element ids differ from the sensor map's"
            )
        self.imaging = imaging_cfg
        self.control = control_cfg
        self.model = ForceModel(self.cal, control_cfg.contact_n)
        self.centroid_shear = control_cfg.centroid == "shear"
        self.extractor: Extractor | None = None
        self._light = 1.0
        self._shape = (sensor_map.height_px, sensor_map.width_px)
        k = sensor_map.n_elements
        self._k = k
        self._no_sat_ref: np.ndarray | None = None  # the extractor's shared "no saturation"
        self._dead = np.zeros(k, bool)
        # Neighbours as index lists (CSR) for the dead-element check.
        neighbours = sensor_map.neighbours()
        self._nb_ptr = np.cumsum([0] + [nb.size for nb in neighbours]).astype(np.intp)
        self._nb_idx = np.concatenate(neighbours + [np.zeros(0, np.intp)]).astype(np.intp)
        n_neigh = np.diff(self._nb_ptr).astype(float)
        self._dead_needs = np.where(n_neigh >= DEAD_MIN_NEIGHBOURS, n_neigh, np.inf)
        self._pos_mm = np.stack([sensor_map.x_mm, sensor_map.y_mm], 1)
        kernels.warm()  # compiled now, not at the first frame's deadline
        self._tip = kernels.get("tip")
        self.last_spots: ElementSpots | None = None

    # ------------------------------------------------------------------ reference
    def set_reference(self, frames: Sequence[Frame | np.ndarray]) -> NoLoadReference:
        """Take the no-load reference from frames with nothing touching (DataError if bad).

        The extractor keeps what imaging needs of it (the threshold level at the elements'
        windows); the full-frame arrays (three of 1.2 MB at 640 × 480) are returned, not
        kept: the real-time loop holds no copy it never reads."""
        ref = NoLoadReference.from_frames(frames, self.imaging)
        if ref.shape != self._shape:
            h, w = ref.shape
            raise DataError(
                f"no-load reference: frames are {w}x{h}, the sensor map expects "
                f"{self._shape[1]}x{self._shape[0]}"
            )
        self.extractor = Extractor(self.map, ref, self.imaging.saturation_dn)
        self._no_sat_ref = self.extractor.no_saturation
        self._light = 1.0
        return ref

    # ------------------------------------------------------------------ processing
    def check_frame(self, gray: object) -> str | None:
        """Why a frame's image is unusable, or None. Only cheap metadata checks."""
        if not isinstance(gray, np.ndarray):
            return f"not an image ({type(gray).__name__})"
        if gray.ndim == 3:
            return f"{gray.shape[2]} channels, expected 1 (gray)"
        if gray.ndim != 2:
            return f"{gray.ndim}-D array, expected a 2-D gray image"
        if gray.dtype != np.uint8:
            return f"dtype {gray.dtype}, expected uint8"
        if gray.shape != self._shape:
            return (
                f"wrong size {gray.shape[1]}x{gray.shape[0]}, expected "
                f"{self._shape[1]}x{self._shape[0]}"
            )
        return None

    def process(self, frame: Frame) -> TactileReading:
        """Forces of one frame, or a rejected reading with the reason (never forces)."""
        gray = frame.gray
        ex = self.extractor
        # Fast path for the usual frame; anything else gets the full check and its reason.
        if type(gray) is not np.ndarray or gray.dtype is not _UINT8 or gray.shape != self._shape:
            reason = self.check_frame(gray)
            if reason is not None:
                return TactileReading.rejected(frame.t_ns, frame.seq, self._k, reason)
        if ex is None:
            return TactileReading.rejected(
                frame.t_ns, frame.seq, self._k, "no no-load reference yet"
            )
        if not gray.flags.c_contiguous:
            gray = np.ascontiguousarray(gray)
        imaging = self.imaging
        level = ex.background_level(gray)
        if level < imaging.lost_light_dn:
            return TactileReading.rejected(
                frame.t_ns,
                frame.seq,
                self._k,
                f"lost light: background {level:.1f} DN below {imaging.lost_light_dn:g} DN",
            )
        if level >= 0.5 * imaging.saturation_dn and ex.saturated_fraction() >= WHITE_FRACTION:
            return TactileReading.rejected(frame.t_ns, frame.seq, self._k, "all white (saturated)")
        ref_dn = ex.bg_ref_mean_dn
        light_now = level / ref_dn if ref_dn > 0 else 1.0
        self._light += LIGHT_SMOOTHING * (light_now - self._light)
        light = self._light
        spots = ex.extract_checked(gray, light)
        self.last_spots = spots
        return self._reading(frame, spots, ex.centroid_px, light)

    def _reading(
        self, frame: Frame, spots: ElementSpots, centroid_px: np.ndarray, light: float
    ) -> TactileReading:
        model = self.model
        fn = model.normal(spots.g)
        ft = np.empty((self._k, 2))
        dead = self._dead
        # Shear Ft = k·(centroid − reference)·mm_per_px where in contact (the same as
        # model.shear(fn, model.displacement_xy_mm(centroid_px))), the aggregates and the
        # dead elements: no spot while every one of its (≥ 3) neighbours is in contact.
        ftotal, fmax, sx, sy, n_dead = self._tip(
            fn, spots.g, centroid_px, model.ref_px, model.k_n_mm, model.mm_per_px,
            self._pos_mm, self.centroid_shear, self._nb_ptr, self._nb_idx, self._dead_needs,
            ft, dead,
        )  # fmt: skip
        sat: tuple[int, ...] = ()
        if spots.saturated_px is not self._no_sat_ref and spots.saturated_px.any():
            sat = tuple(int(i) for i in self.map.ids[spots.saturated_px > 0])
        ids = tuple(int(i) for i in self.map.ids[dead]) if n_dead else ()
        health = Health(saturated=sat, dead=ids, light_drift_pct=(light - 1.0) * 100.0)
        if ftotal > 0.0:
            x_g = sx / ftotal
            y_g = sy / ftotal
        else:
            x_g = y_g = 0.0
        return TactileReading(frame.t_ns, frame.seq, fn, ft, fmax, ftotal, x_g, y_g, health)


def dr_mm(prev: TactileReading, cur: TactileReading) -> float:
    """Change of the fingertip centroid between two sensor samples, |(dx_G, dy_G)| (R3)."""
    return math.hypot(cur.x_g_mm - prev.x_g_mm, cur.y_g_mm - prev.y_g_mm)


def light_drift_flagged(reading: TactileReading, imaging_cfg: ImagingConfig) -> bool:
    """True when the reading's light level drifted beyond imaging.light_drift_pct."""
    return abs(reading.health.light_drift_pct) >= imaging_cfg.light_drift_pct
