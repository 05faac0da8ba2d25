"""The fast imaging path equals a straightforward dense evaluation (R1, R3, S4).

The extractor evaluates E = max(f − light·(μ + thr), 0) only on ROI rows that pass an
integer pre-test against a cached uint8 table, in one compiled kernel; the force model and
the fingertip aggregates are compiled loops too. These tests compare every output with a
plain per-element numpy computation of the documented definitions, over frames and light
levels that exercise the shortcuts: LED drift across the table's light band, saturated
pixels, elements without a spot, other resolutions and layouts, multi-segment curves.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from tactiled.config import Config
from tactiled.errors import DataError
from tactiled.imaging import extract as extract_mod
from tactiled.imaging.calibration import Calibration, ForceModel, NormalCurve
from tactiled.imaging.extract import CENTROID_KNEE_DN, Extractor
from tactiled.imaging.layout import SensorMap
from tactiled.imaging.pipeline import Pipeline
from tactiled.imaging.reference import NoLoadReference
from tactiled.sim.renderer import Renderer
from tactiled.types import Frame

CFG = Config()
PERIOD_NS = 16_666_667


def _setup(sensor_map: SensorMap, seed: int = 3):
    r = Renderer(sensor_map, seed=seed)
    k = sensor_map.n_elements
    ref_frames = [r.render(i * PERIOD_NS, np.zeros(k), np.zeros((k, 2))) for i in range(30)]
    return r, NoLoadReference.from_frames(ref_frames, CFG.imaging), ref_frames


def _dense_spots(gray, ref: NoLoadReference, m: SensorMap, light: float, sat_dn: int = 255):
    """Per element, the definitions written out: E over the whole ROI, the centroid weight
    W = E²/(E + knee) in float32 like E, float64 sums."""
    level = (ref.mean_dn + ref.threshold_dn).astype(np.float32)
    k = m.n_elements
    g, cx, cy = np.zeros(k), np.full(k, np.nan), np.full(k, np.nan)
    area, sat = np.zeros(k, int), np.zeros(k, int)
    for i, (x0, y0, x1, y1) in enumerate(m.roi.tolist()):
        f = gray[y0:y1, x0:x1]
        e = np.maximum(f.astype(np.float32) - np.float32(light) * level[y0:y1, x0:x1], 0)
        w = (e * e / (e + np.float32(CENTROID_KNEE_DN))).astype(np.float64)
        e = e.astype(np.float64)
        s = e.sum()
        ys, xs = np.mgrid[y0:y1, x0:x1]
        if s > 0:
            cx[i], cy[i] = (xs * w).sum() / w.sum(), (ys * w).sum() / w.sum()
        g[i] = s / light
        area[i] = np.count_nonzero(e)
        sat[i] = np.count_nonzero(f >= sat_dn)
    return g, cx, cy, area, sat


def _assert_spots_equal(sp, dense, what: str) -> None:
    g, cx, cy, area, sat = dense
    np.testing.assert_allclose(sp.g, g, rtol=2e-6, atol=1e-3, err_msg=f"{what}: G")
    np.testing.assert_array_equal(np.isnan(sp.cx_px), np.isnan(cx), err_msg=f"{what}: no spot")
    np.testing.assert_allclose(sp.cx_px, cx, atol=2e-5, err_msg=f"{what}: cx")
    np.testing.assert_allclose(sp.cy_px, cy, atol=2e-5, err_msg=f"{what}: cy")
    np.testing.assert_array_equal(sp.area_px, area, err_msg=f"{what}: area")
    np.testing.assert_array_equal(sp.saturated_px, sat, err_msg=f"{what}: saturated")


def _loads(rng, k, n_loaded):
    fn, ft = np.zeros(k), np.zeros((k, 2))
    idx = rng.choice(k, size=n_loaded, replace=False)
    fn[idx] = rng.uniform(0.05, 2.5, idx.size)
    ft[idx] = rng.uniform(-0.5, 0.5, (idx.size, 2))
    return fn, ft


@pytest.mark.parametrize(
    "sensor_map",
    [SensorMap.default(), SensorMap.default(320, 240), SensorMap.grid(100)],
    ids=["41el-640x480", "41el-320x240", "100el-grid"],
)
def test_extractor_equals_dense_evaluation_over_light_drift(sensor_map):
    """G, centroid (R3), area and saturation equal the dense definition for light levels
    inside, at the edges of and far outside the cached candidate table's band, in an order
    that rebuilds the table both ways; with saturated pixels and unloaded elements."""
    r, ref, _ = _setup(sensor_map)
    ex = Extractor(sensor_map, ref)
    rng = np.random.default_rng(7)
    k = sensor_map.n_elements
    band = extract_mod.CANDIDATE_BAND
    lights = [1.0, 1.0 + 0.9 * band, 1.0 - 0.4 * band, 1.02, 0.97, 1.3, 0.6, 1.0 + 2 * band]
    for n, light in enumerate(lights):
        fn, ft = _loads(rng, k, max(1, k // 4))
        gray = r.render((200 + n) * PERIOD_NS, fn, ft)
        # brighter or darker LED: scale the frame itself, as a drift would
        gray = np.clip(np.rint(gray * light), 0, 255).astype(np.uint8)
        if n % 3 == 0:  # a few saturated pixels in one element's ROI
            x0, y0 = sensor_map.roi[n % k, :2]
            gray[y0 + 4 : y0 + 7, x0 + 4 : x0 + 6] = 255
        sp = ex.extract(gray, light)
        _assert_spots_equal(sp, _dense_spots(gray, ref, sensor_map, light), f"light {light}")
        assert ex._cand_lo <= light <= ex._cand_hi


def test_pixels_at_the_level_boundary_are_classified_exactly():
    """The integer pre-test never drops a pixel above the level: frames whose pixels sit
    exactly at ⌊light·level⌋ and one above it, at many light levels (R3: no lost light)."""
    m = SensorMap.default()
    _, ref, _ = _setup(m)
    ex = Extractor(m, ref)
    level = (ref.mean_dn + ref.threshold_dn).astype(np.float32)
    rng = np.random.default_rng(2)
    for light in np.linspace(0.95, 1.05, 23):
        base = np.floor(level * light)
        gray = np.clip(base + rng.integers(0, 2, base.shape), 0, 255).astype(np.uint8)
        sp = ex.extract(gray, float(light))
        _assert_spots_equal(sp, _dense_spots(gray, ref, m, float(light)), f"light {light}")
        assert sp.area_px.sum() > 0


def test_frame_without_any_spot_reads_no_spot():
    m = SensorMap.default()
    _, ref, ref_frames = _setup(m)
    ex = Extractor(m, ref)
    sp = ex.extract(np.zeros((m.height_px, m.width_px), np.uint8))
    assert not sp.g.any() and np.isnan(sp.cx_px).all() and not sp.area_px.any()
    _assert_spots_equal(ex.extract(ref_frames[0]), _dense_spots(ref_frames[0], ref, m, 1.0), "ref")


def test_outputs_are_fresh_arrays_per_frame():
    """Callers keep spots and readings across frames: nothing may alias a reused buffer."""
    m = SensorMap.default()
    r, ref, ref_frames = _setup(m)
    p = Pipeline(m, None, CFG.imaging, CFG.control)
    p.set_reference(ref_frames)
    fn = np.zeros(41)
    fn[[0, 9, 20]] = 1.0
    a = p.process(Frame(0, 100 * PERIOD_NS, r.render(100 * PERIOD_NS, fn, np.zeros((41, 2)))))
    sa = p.last_spots
    kept = (a.fn_n.copy(), a.ft_n.copy(), sa.g.copy(), sa.cx_px.copy(), sa.area_px.copy())
    fn[[0, 9, 20]] = [2.0, 0.0, 0.5]
    p.process(Frame(1, 101 * PERIOD_NS, r.render(101 * PERIOD_NS, fn, np.zeros((41, 2)))))
    for before, now in zip(kept, (a.fn_n, a.ft_n, sa.g, sa.cx_px, sa.area_px), strict=True):
        np.testing.assert_array_equal(before, now)


def test_extract_refuses_a_bad_light_level():
    """S4: a light level that is not a finite number > 0 is a clear DataError."""
    m = SensorMap.default()
    _, ref, ref_frames = _setup(m)
    ex = Extractor(m, ref)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(DataError, match="light level"):
            ex.extract(ref_frames[0], bad)


def test_force_model_equals_each_curve_with_contact_zeroing():
    """R1: the compiled curve loop equals each element's NormalCurve (multi-segment curves
    of different lengths, padded; extrapolated ends), zero below contact_n and, for a curve
    reading ≥ contact_n at G = 0, zero where there is no spot."""
    m = SensorMap.default()
    rng = np.random.default_rng(4)
    curves = []
    for i in range(m.n_elements):
        n = 2 + i % 7
        g = np.cumsum(rng.uniform(200.0, 3000.0, n)) - (300.0 if i == 5 else 0.0)
        f = np.cumsum(rng.uniform(0.0, 0.5, n))
        f[-1] += 0.1
        if i == 5:
            f += 0.3  # reads 0.3 N at G = 0
        curves.append(NormalCurve(g, f))
    model = ForceModel(Calibration.from_fit("x", m, curves), contact_n=0.1)
    for g in (rng.uniform(0.0, 25_000.0, m.n_elements), np.zeros(m.n_elements)):
        g[::4] = 0.0
        want = np.array([float(c(gi)) for c, gi in zip(curves, g, strict=True)])
        want[want < 0.1] = 0.0
        want[g <= 0.0] = 0.0
        np.testing.assert_allclose(model.normal(g), want, rtol=1e-12, atol=1e-12)


def test_reading_equals_the_force_model_and_definitions():
    """Shear, Fmax, Ftotal, the shear centroid (R3) and the centre of pressure equal the
    force model's numpy methods and the definitions; dead elements match the rule."""
    m = SensorMap.default()
    r, _, ref_frames = _setup(m, seed=5)
    rng = np.random.default_rng(9)
    for centroid in ("shear", "normal"):
        control = CFG.control.__class__(**{**vars(CFG.control), "centroid": centroid})
        p = Pipeline(m, None, CFG.imaging, control)
        p.set_reference(ref_frames)
        neighbours = m.neighbours()
        for n in range(6):
            fn, ft = _loads(rng, 41, 12)
            if n == 0:  # element 0 silent among its loaded neighbours: dead
                fn[:] = 0.0
                fn[neighbours[0]] = 1.0
            rd = p.process(Frame(n, (300 + n) * PERIOD_NS, r.render((300 + n) * PERIOD_NS, fn, ft)))
            sp = p.last_spots
            want_fn = p.model.normal(sp.g)
            np.testing.assert_array_equal(rd.fn_n, want_fn)
            d = p.model.displacement_xy_mm(np.stack([sp.cx_px, sp.cy_px], 1))
            want_ft = p.model.shear(want_fn, d)
            np.testing.assert_allclose(rd.ft_n, want_ft, rtol=1e-12, atol=1e-15)
            assert rd.fmax_n == want_fn.max()
            assert rd.ftotal_n == pytest.approx(want_fn.sum(), rel=1e-12)
            xy = want_fn @ (d if centroid == "shear" else np.stack([m.x_mm, m.y_mm], 1))
            assert rd.x_g_mm == pytest.approx(xy[0] / want_fn.sum(), rel=1e-9, abs=1e-12)
            assert rd.y_g_mm == pytest.approx(xy[1] / want_fn.sum(), rel=1e-9, abs=1e-12)
            contact = want_fn > 0
            dead = [
                int(m.ids[i])
                for i, nb in enumerate(neighbours)
                if sp.g[i] <= 0 and len(nb) >= 3 and contact[nb].all()
            ]
            assert list(rd.health.dead) == dead
            if n == 0:
                assert rd.health.dead == (0,)


def test_no_per_frame_allocation_proportional_to_the_frame():
    """Processing a frame allocates at most the ROI block and K-sized results (tracemalloc
    peak), far below one frame's bytes."""
    m = SensorMap.default()
    r, _, ref_frames = _setup(m)
    p = Pipeline(m, None, CFG.imaging, CFG.control)
    p.set_reference(ref_frames)
    fn = np.zeros(41)
    fn[:9] = 1.0
    frames = [
        Frame(i, (400 + i) * PERIOD_NS, r.render((400 + i) * PERIOD_NS, fn, np.zeros((41, 2))))
        for i in range(4)
    ]
    p.process(frames[0])
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        for f in frames:
            p.process(f)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert peak < p.extractor.roi_pixels + 16_384
    assert peak < m.width_px * m.height_px / 4


_COMPILE_CHECK = """
import json, numpy as np
from tactiled.config import Config
from tactiled.imaging import kernels
from tactiled.imaging.layout import SensorMap
from tactiled.imaging.pipeline import Pipeline
from tactiled.sim.renderer import Renderer
from tactiled.types import Frame
names = ("spots", "background", "normal", "tip")
count = lambda: {n: len(kernels.get(n).signatures) for n in names}
fresh = count()
cfg, m = Config(), SensorMap.default()
r = Renderer(m, seed=1)
ref = [r.render(i * 10**7, np.zeros(41), np.zeros((41, 2))) for i in range(30)]
p = Pipeline(m, None, cfg.imaging, cfg.control)
built = count()
p.set_reference(ref)
fn = np.zeros(41)
fn[:5] = 1.0
p.process(Frame(0, 10**9, r.render(10**9, fn, np.zeros((41, 2)))))
p.model.normal(np.zeros(41))
print(json.dumps([fresh, built, count()]))
"""


def test_no_kernel_is_compiled_at_a_frame():
    """Building the pipeline compiles (or loads) every kernel for the types the frame path
    passes: processing a frame adds no specialisation, so no frame waits seconds for the
    compiler (S1: the loop's deadlines). In a fresh process, so no other test warmed it."""
    import json
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", _COMPILE_CHECK], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    fresh, built, after = json.loads(out.stdout.strip().splitlines()[-1])
    assert not any(fresh.values())
    assert all(built.values()) and after == built
