"""Synthetic CCD frames of the Ohka-type optical three-axis tactile sensor.

Physics (docs/imaging.md, "Renderer"): light injected at the rim of the acrylic dome stays in
the waveguide by total internal reflection until a rubber element's conical feeler touches
it; the contact area scatters light toward the camera, so each loaded element shows a bright
disc whose area grows linearly with normal force (a cone pressed flat), and whose centre
moves with the feeler's elastic tangential deflection (shift = Ft / shear stiffness). The
camera sees the disc through optics of Gaussian blur σ plus pixel integration, on top of the
waveguide's own scattered light (brighter at the rim: vignetting from edge illumination),
with per-element gain spread, Gaussian read noise, a slow thermal LED drift (applied to the
background and the spots alike) and clipping at 255.

Speed: the background is precomputed (and re-scaled only when the LED drift moves it by
1/20 DN); read noise is a window of a seeded noise bank chosen by hashing (seed, t_ns),
added to the background in one saturating pass; spots are drawn only inside the loaded
elements' ROIs from a precomputed radial profile table, the per-pixel work in compiled
loops (``tactiled.sim.kernels``, bit-identical to the numpy expressions). A frame is therefore a function of (seed, t_ns, forces) alone,
independent of call history, so recordings are reproducible bit for bit.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from tactiled import yamlnodes
from tactiled.errors import ConfigError
from tactiled.imaging import nominal
from tactiled.imaging.layout import DOME_RADIUS_MM, SensorMap
from tactiled.sim import kernels

MS_PER_MIN = 60_000.0
NS_PER_MIN = 60_000_000_000.0


def _p(default: Any, doc: str) -> Any:
    return field(default=default, metadata={"doc": doc})


# Upper bounds of the renderer parameters: gray levels, and spot sizes that keep each
# rendered spot patch (area_mm2_per_n × fn_max_n, blurred) a small part of a ≤ 4096² frame.
RENDERER_MAX = {
    "spot_dn": 10_000.0,  # above 255 on purpose: saturated spots (fixtures/saturated)
    "area_mm2_per_n": 10.0,
    "fn_max_n": 100.0,
    "shear_n_per_mm": 1000.0,
    "shift_max_mm": 5.0,
    "blur_sigma_px": 20.0,
    "background_dn": 255.0,
    "outside_dn": 255.0,
    "read_noise_dn": 255.0,
    "led_drift_pct_per_min": 100.0,
    "led_drift_tau_min": 10_000.0,
    "dome_radius_mm": 50.0,
}


@dataclass(frozen=True)
class RendererParams:
    """Every renderer parameter, with its default (the nominal sensor, docs/imaging.md)."""

    spot_dn: float = _p(
        nominal.SPOT_DN, "Brightness of a contact spot above background at unit gain, DN."
    )
    area_mm2_per_n: float = _p(
        nominal.AREA_MM2_PER_N,
        "Contact area of a feeler per newton of normal force (linear: conical feeler), mm².",
    )
    fn_max_n: float = _p(4.0, "Normal force above which the contact area stops growing, N.")
    shear_n_per_mm: float = _p(
        nominal.SHEAR_N_PER_MM, "Tangential stiffness of a feeler: shear force per mm of shift."
    )
    shift_max_mm: float = _p(0.3, "Largest spot shift (feeler deflection limit), mm.")
    blur_sigma_px: float = _p(1.0, "Optical blur, Gaussian σ in px (pixel integration is added).")
    background_dn: float = _p(16.0, "Waveguide background at the dome rim, DN.")
    vignetting_centre: float = _p(
        nominal.VIGNETTING_CENTRE,
        "Edge illumination at the dome centre relative to the rim (background and spots).",
    )
    outside_dn: float = _p(5.0, "Background outside the dome, DN.")
    gain_spread: float = _p(0.10, "Per-element gain drawn uniformly from 1 ± this.")
    read_noise_dn: float = _p(2.0, "Gaussian read noise σ, DN.")
    led_drift_pct_per_min: float = _p(
        0.5, "Initial LED brightness drift rate (thermal), percent per minute."
    )
    led_drift_tau_min: float = _p(
        15.0, "Time constant of the LED drift: it levels off at rate × tau percent."
    )
    dome_radius_mm: float = _p(DOME_RADIUS_MM, "Dome radius (for vignetting), mm.")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"renderer.{f.name}: expected a finite number, got {v!r}")
        positive = ("spot_dn", "area_mm2_per_n", "fn_max_n", "shear_n_per_mm", "dome_radius_mm")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"renderer.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("shift_max_mm", "blur_sigma_px", "background_dn", "outside_dn"):
            if getattr(self, name) < 0:
                raise ConfigError(f"renderer.{name}: must be ≥ 0, got {getattr(self, name)!r}")
        if not 0 <= self.gain_spread < 1:
            raise ConfigError(f"renderer.gain_spread: must be in [0, 1), got {self.gain_spread!r}")
        if not 0 < self.vignetting_centre <= 1:
            raise ConfigError(
                f"renderer.vignetting_centre: must be in (0, 1], got {self.vignetting_centre!r}"
            )
        if self.read_noise_dn < 0 or self.led_drift_tau_min <= 0:
            raise ConfigError("renderer: read_noise_dn must be ≥ 0 and led_drift_tau_min > 0")
        for name, hi in RENDERER_MAX.items():  # so every spot size and gray level is bounded
            v = getattr(self, name)
            if abs(v) > hi:
                raise ConfigError(f"renderer.{name}: must be ≤ {hi:g} in size, got {v!r}")

    @classmethod
    def from_dict(cls, d: Any, source: str = "renderer") -> RendererParams:
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ConfigError(f"{source}: expected a mapping of renderer parameters")
        names = {f.name for f in dataclasses.fields(cls)}
        for key in d:
            if key not in names:
                raise ConfigError(f"{source}: renderer.{key}: unknown key")
        try:
            return cls(**d)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None

    @classmethod
    def load(cls, path: str | Path) -> RendererParams:
        """Load a renderer YAML file (sim.renderer_file); ConfigError names the key."""
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise ConfigError(f"{path}: cannot read renderer parameters: {e}") from None
        try:
            d = yaml.safe_load(text)
        except yamlnodes.PARSE_ERRORS as e:  # one line, as for every YAML file
            raise ConfigError(str(yamlnodes.not_valid(str(path), e))) from None
        return cls.from_dict(d, str(path))

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def markdown_table(cls) -> str:
        """The parameter reference of docs/imaging.md (a test keeps the page current)."""
        rows = ["| key | default | meaning |", "|---|---|---|"]
        for f in dataclasses.fields(cls):
            rows.append(f"| `{f.name}` | `{f.default:g}` | {f.metadata['doc']} |")
        return "\n".join(rows)


@dataclass(frozen=True, slots=True)
class RenderTruth:
    """The forces a frame was rendered from (truth.csv rows; ElementTruth-compatible)."""

    t_ns: int
    fn_n: np.ndarray  # (K,)
    ft_n: np.ndarray  # (K, 2)


def _i0e(x: np.ndarray) -> np.ndarray:
    """Exponentially scaled modified Bessel function I0(x)·e^-x without overflow."""
    out = np.empty_like(x)
    small = x < 30.0
    out[small] = np.i0(x[small]) * np.exp(-x[small])
    xl = x[~small]
    out[~small] = (1 + 1 / (8 * xl) + 9 / (128 * xl**2)) / np.sqrt(2 * np.pi * xl)
    return out


@functools.lru_cache(maxsize=8)
def blurred_disc_table(
    r_max_px: float, rho_max_px: float, sigma_px: float, step_px: float = 0.05
) -> np.ndarray:
    """T[i, j]: intensity at distance j·step of a unit disc of radius i·step blurred by σ.

    T = P(|X| ≤ r) for X ~ N(ρ, σ²I) (1 − Marcum Q1), from the radial integral
    ∫₀ʳ t/σ² · exp(−(ρ² + t²)/2σ²) · I0(ρt/σ²) dt. The integral of T over the plane is πr².
    """
    n_r = int(math.ceil(r_max_px / step_px)) + 2
    n_rho = int(math.ceil(rho_max_px / step_px)) + 2
    rho = np.arange(n_rho) * step_px
    t_fine = np.linspace(0.0, (n_r - 1) * step_px, (n_r - 1) * 8 + 1)
    s2 = sigma_px * sigma_px
    x = rho[:, None] * t_fine[None, :] / s2
    integrand = (
        (t_fine / s2) * np.exp(-((rho[:, None] - t_fine[None, :]) ** 2) / (2 * s2)) * _i0e(x)
    )
    dt = t_fine[1] - t_fine[0]
    cum = np.concatenate(
        [np.zeros((n_rho, 1)), np.cumsum((integrand[:, 1:] + integrand[:, :-1]) * 0.5 * dt, 1)], 1
    )
    table = np.ascontiguousarray(cum[:, ::8].T)  # (n_r, n_rho)
    table.flags.writeable = False  # shared between renderers (cached)
    return table


def _mix64(a: int, b: int) -> int:
    """splitmix64 of two integers: a well-spread hash for noise-bank offsets."""
    z = (a * 0x9E3779B97F4A7C15 + b + 0x632BE59BD9B4E019) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return z ^ (z >> 31)


class Renderer:
    """Renders frames of one sensor: ``render(t_ns, fn_n, ft_n) -> uint8 (H, W)``."""

    BG_STEP_DN = 0.05  # the cached background is re-scaled when drift moves it this much
    # False: background + noise by the two saturating passes on every frame, the reference
    # the one-pass subtraction is checked against (it gives the same frames where it is used).
    one_pass = True

    def __init__(self, sensor_map: SensorMap, params: RendererParams | None = None, seed: int = 0):
        self.map = sensor_map
        self.params = p = params or RendererParams()
        self.seed = int(seed)
        h, w = sensor_map.height_px, sensor_map.width_px
        k = sensor_map.n_elements
        rng = np.random.default_rng(self.seed)
        self.gain = 1.0 + p.gain_spread * (2.0 * rng.random(k) - 1.0)  # (K,)

        # Illumination (vignetting) over the image, 1 at the dome rim, lower toward the centre.
        ox, oy = (w - 1) / 2.0, (h - 1) / 2.0
        yy, xx = np.mgrid[0:h, 0:w]
        rho_mm = np.hypot(xx - ox, yy - oy) * sensor_map.mm_per_px
        u = np.clip(rho_mm / p.dome_radius_mm, 0.0, 1.0)
        illum = p.vignetting_centre + (1.0 - p.vignetting_centre) * u * u
        self._bg = np.where(rho_mm <= p.dome_radius_mm, p.background_dn * illum, p.outside_dn)
        el_u = np.clip(np.hypot(sensor_map.x_mm, sensor_map.y_mm) / p.dome_radius_mm, 0, 1)
        self.illum = p.vignetting_centre + (1.0 - p.vignetting_centre) * el_u * el_u  # (K,)
        self._bg_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        # Per cached background: 128 − bg as uint8 when one saturating subtraction of it
        # from the noise window gives exactly clip(bg + noise, 0, 255), else None.
        self._nb_cache: dict[int, np.ndarray | None] = {}
        # The level the 1/20 DN cache step refers to: the rim background, or for a dark
        # waveguide (background_dn 0) the area outside the dome; 0 when all is black.
        self._bg_step_ref_dn = p.background_dn if p.background_dn > 0 else p.outside_dn

        # Noise bank: one buffer of read noise + 128 as uint8 (saturating uint8 arithmetic is
        # the fastest full-frame path); each frame reads an H·W window at a hashed offset.
        self._hw = h * w
        noise = np.rint(rng.normal(0.0, p.read_noise_dn, 2 * self._hw))
        self._noise_u8 = np.clip(noise + 128.0, 0, 255).astype(np.uint8)
        self._noise_max = int(self._noise_u8.max())

        # ROI geometry and the blurred-disc profile table.
        rw, rh = sensor_map.roi_size_px
        self._roi_w, self._roi_h = rw, rh
        self._x0 = sensor_map.roi[:, 0].astype(np.int64)
        self._y0 = sensor_map.roi[:, 1].astype(np.int64)
        self._lcx = sensor_map.cx_px - self._x0  # element centre in ROI coordinates
        self._lcy = sensor_map.cy_px - self._y0
        px2 = sensor_map.mm_per_px**2
        self._r_max_px = math.sqrt(p.area_mm2_per_n * p.fn_max_n / px2 / math.pi)
        self._sigma_eff = math.sqrt(p.blur_sigma_px**2 + 1.0 / 12.0)  # + pixel integration
        self._step = 0.05
        rho_max = math.hypot(rw, rh) + 1.0
        self._table = blurred_disc_table(self._r_max_px, rho_max, self._sigma_eff, self._step)
        self._table32 = self._table.astype(np.float32)
        self.truth: RenderTruth | None = None
        kernels.warm()  # compiled now, not at the first frame
        self._k_spot_setup = kernels.get("spot_setup")
        self._k_spot_profiles = kernels.get("spot_profiles")
        self._k_compose = kernels.get("compose_spots")
        self._k_subtract = kernels.get("saturating_subtract")
        self._geo = (
            float(p.shear_n_per_mm),
            float(p.shift_max_mm),
            float(sensor_map.mm_per_px),
            float(p.area_mm2_per_n),
            float(p.fn_max_n),
            1.0 / self._step,
        )

    # ------------------------------------------------------------------ physics
    def led_factor(self, t_ns: int) -> float:
        """LED brightness relative to t = 0: 1 + rate·τ·(1 − e^(−t/τ)) (thermal drift)."""
        p = self.params
        t_min = t_ns / NS_PER_MIN
        return 1.0 + p.led_drift_pct_per_min / 100.0 * p.led_drift_tau_min * (
            1.0 - math.exp(-t_min / p.led_drift_tau_min)
        )

    def spot_radius_px(self, fn_n: np.ndarray) -> np.ndarray:
        """Contact disc radius: area = area_mm2_per_n · Fn (capped at fn_max_n)."""
        p = self.params
        fn = np.clip(fn_n, 0.0, p.fn_max_n)
        return np.sqrt(p.area_mm2_per_n * fn / math.pi) / self.map.mm_per_px

    def spot_shift_px(self, ft_n: np.ndarray) -> np.ndarray:
        """Spot centre shift from the feeler's elastic deflection, px (clipped at shift_max)."""
        p = self.params
        shift_mm = np.clip(ft_n / p.shear_n_per_mm, -p.shift_max_mm, p.shift_max_mm)
        return shift_mm / self.map.mm_per_px

    def background(self, t_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """The noise-free background at t_ns as (int16, uint8), cached per 1/20 DN of drift."""
        return self._background(t_ns)[0]

    def one_pass_at(self, t_ns: int) -> bool:
        """Whether the frame at t_ns gets background + noise in one saturating subtraction
        (exact unless a bright waveguide lets bg + noise pass 255)."""
        return self.one_pass and self._background(t_ns)[1] is not None

    def _background(self, t_ns: int) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray | None]:
        d = self.led_factor(t_ns)
        ref_dn = self._bg_step_ref_dn
        q = int(round((d - 1.0) * ref_dn / self.BG_STEP_DN)) if ref_dn > 0 else 0
        bg = self._bg_cache.get(q)
        if bg is None:
            scale = 1.0 + q * self.BG_STEP_DN / ref_dn if q else 1.0
            bg_i16 = np.empty(self._bg.shape, np.int16)
            for r in range(0, bg_i16.shape[0], 64):  # no frame-sized float64 temporary
                bg_i16[r : r + 64] = np.rint(self._bg[r : r + 64] * scale)
            bg = (bg_i16, np.clip(bg_i16, 0, 255).astype(np.uint8))
            if len(self._bg_cache) >= 4:
                self._bg_cache.clear()
                self._nb_cache.clear()
            self._bg_cache[q] = bg
            # sat(noise − (128 − bg)) = clip(bg + noise − 128, 0, 255) = what the two
            # saturating passes give, as long as bg ≤ 128 and bg + noise never passes 255.
            bg_max = int(bg[1].max())
            exact = bg_max <= 128 and bg_max + self._noise_max <= 255
            self._nb_cache[q] = (128 - bg[1]).astype(np.uint8) if exact else None
        return bg, self._nb_cache[q]

    # ------------------------------------------------------------------ rendering
    def render(self, t_ns: int, fn_n: np.ndarray, ft_n: np.ndarray) -> np.ndarray:
        """One uint8 (H, W) frame for per-element normal (K,) and shear (K, 2) forces, N."""
        k = self.map.n_elements
        fn = np.asarray(fn_n, dtype=float)
        ft = np.asarray(ft_n, dtype=float)
        if fn.shape != (k,) or ft.shape != (k, 2):
            raise ValueError(
                f"render: expected fn_n ({k},) and ft_n ({k}, 2), got {fn.shape} and {ft.shape}"
            )
        if not math.isfinite(float(fn.sum() + ft.sum())):  # any NaN or inf makes the sum so
            raise ValueError("render: forces must be finite")
        t_ns = int(t_ns)
        self.truth = RenderTruth(t_ns, fn.copy(), ft.copy())
        h, w = self.map.height_px, self.map.width_px
        (bg_i16, bg_u8), nb_u8 = self._background(t_ns)
        off = _mix64(self.seed, t_ns) % self._hw
        noise = self._noise_u8[off : off + self._hw].reshape(h, w)
        # Background pixels stay far below 127 DN, so sat(bg + (noise + 128)) − 128 is exactly
        # clip(bg + noise, 0, 255) there; one saturating subtraction when that is exact.
        if nb_u8 is not None and self.one_pass:
            out = np.empty((h, w), np.uint8)
            self._k_subtract(noise, nb_u8, out)  # one thread: no pool wake-ups per frame
        else:
            out = cv2.add(bg_u8, noise)
            cv2.subtract(out, 128, dst=out)

        loaded = np.flatnonzero(fn > 0.0)
        if loaded.size:
            val, amp = self._spot_profiles(loaded, fn, ft, self.led_factor(t_ns))
            # Each ROI: clip(spot + background + noise, 0, 255), in element order.
            self._k_compose(
                out, val, amp, bg_i16, self._noise_u8, off, self._y0[loaded], self._x0[loaded]
            )
        return out

    def _spot_profiles(
        self, idx: np.ndarray, fn: np.ndarray, ft: np.ndarray, led: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Spot profiles (n·roi_h, roi_w) float32 of the loaded elements idx (of all the
        elements' forces fn, ft), and their amplitudes (n,) float32: a spot's intensity is
        rint(profile · amplitude).

        Each spot's centre is shifted by ``spot_shift_px``, its radius is ``spot_radius_px``.
        The blurred-disc table is sampled bilinearly in (radius, distance) by cv2.remap: the
        map's x is each pixel's distance from its spot centre, its y the spot's radius.
        """
        n = idx.size
        rh, rw = self._roi_h, self._roi_w
        ccx, ccy = np.empty(n, np.float32), np.empty(n, np.float32)
        r_idx, amp = np.empty(n, np.float32), np.empty(n, np.float32)
        self._k_spot_setup(
            idx, fn, ft, self._lcx, self._lcy, self.gain, self.illum,
            self._geo + (self.params.spot_dn * led,), ccx, ccy, r_idx, amp,
        )  # fmt: skip
        val = np.empty((n * rh, rw), np.float32)
        self._k_spot_profiles(ccx, ccy, r_idx, np.float32(1.0 / self._step), self._table32, val)
        return val, amp
