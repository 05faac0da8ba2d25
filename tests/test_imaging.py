"""Tactile imaging: sensor map, reference, extraction, calibration file, pipeline (R1, R3, S4)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from tactiled.config import Config
from tactiled.errors import DataError, Exit, InputMissing
from tactiled.imaging.calibration import Calibration, ForceModel, NormalCurve
from tactiled.imaging.extract import CENTROID_KNEE_DN, Extractor
from tactiled.imaging.layout import RING_COUNTS, SensorMap
from tactiled.imaging.pipeline import Pipeline, dr_mm, light_drift_flagged
from tactiled.imaging.reference import NoLoadReference, subtract_background
from tactiled.sim.renderer import Renderer, RendererParams
from tactiled.types import Frame

CFG = Config()
K = 41
PERIOD_NS = 16_666_667
Z1 = np.zeros(K)
Z2 = np.zeros((K, 2))


@pytest.fixture(scope="module")
def sensor_map() -> SensorMap:
    return SensorMap.default()


@pytest.fixture(scope="module")
def renderer(sensor_map) -> Renderer:
    return Renderer(sensor_map, seed=11)


@pytest.fixture(scope="module")
def ref_frames(renderer) -> list[np.ndarray]:
    return [renderer.render(i * PERIOD_NS, Z1, Z2) for i in range(30)]


@pytest.fixture
def pipe(sensor_map, ref_frames) -> Pipeline:
    p = Pipeline(sensor_map, None, CFG.imaging, CFG.control)
    p.set_reference(ref_frames)
    return p


def _frame(renderer, seq, fn, ft=None) -> Frame:
    t = (100 + seq) * PERIOD_NS
    return Frame(seq, t, renderer.render(t, fn, Z2 if ft is None else ft))


# ---------------------------------------------------------------------- sensor map
def test_default_layout_is_41_elements_in_rings_inside_image(sensor_map):
    assert sensor_map.n_elements == sum(RING_COUNTS) == 41
    assert (sensor_map.width_px, sensor_map.height_px) == (640, 480)
    r = np.hypot(sensor_map.x_mm, sensor_map.y_mm)
    rings = np.unique(np.round(r, 3))
    assert rings.size == 4 and rings[0] == 0.0
    counts = [int(np.sum(np.isclose(r, v, atol=1e-3))) for v in rings]
    assert counts == list(RING_COUNTS)
    assert sensor_map.roi[:, 0].min() >= 0 and sensor_map.roi[:, 2].max() <= 640
    assert sensor_map.roi[:, 1].min() >= 0 and sensor_map.roi[:, 3].max() <= 480


@pytest.mark.parametrize("w,h", [(320, 240), (1280, 960)])
def test_default_layout_scales_with_resolution(w, h):
    m = SensorMap.default(w, h)
    assert m.n_elements == 41
    assert m.mm_per_px == pytest.approx(0.045 * 480 / h)
    # Same physical positions at any resolution.
    np.testing.assert_allclose(m.x_mm, SensorMap.default().x_mm, atol=m.mm_per_px)


@pytest.mark.parametrize("n", [100, 400])
def test_grid_layouts_validate(n):
    m = SensorMap.grid(n)
    assert m.n_elements == n
    m.validate()


def _broken(m: SensorMap, **changes) -> None:
    dataclasses.replace(m, **changes)


def test_roi_outside_image_names_element(sensor_map):
    roi = sensor_map.roi.copy()
    roi[5] += [400, 0, 400, 0]
    with pytest.raises(DataError, match=r"element 5: ROI .* leaves the 640x480 image"):
        _broken(sensor_map, roi=roi)


def test_overlapping_rois_name_both_elements(sensor_map):
    roi = sensor_map.roi.copy()
    roi[3] = roi[2] + [5, 5, 5, 5]
    cx = sensor_map.cx_px.copy()
    cy = sensor_map.cy_px.copy()
    cx[3], cy[3] = cx[2] + 5, cy[2] + 5
    with pytest.raises(DataError, match=r"element 2: ROI overlaps the ROI of element 3"):
        _broken(sensor_map, roi=roi, cx_px=cx, cy_px=cy)


def test_nan_and_duplicate_ids_name_element(sensor_map):
    cx = sensor_map.cx_px.copy()
    cx[7] = np.nan
    with pytest.raises(DataError, match=r"element 7: cx_px is not a finite number"):
        _broken(sensor_map, cx_px=cx)
    ids = sensor_map.ids.copy()
    ids[9] = 4
    with pytest.raises(DataError, match=r"element 4: duplicate id"):
        _broken(sensor_map, ids=ids)


def test_layout_round_trips_through_dict(sensor_map):
    m2 = SensorMap.from_dict(yaml.safe_load(yaml.safe_dump(sensor_map.to_dict())))
    np.testing.assert_array_equal(m2.roi, sensor_map.roi)
    np.testing.assert_allclose(m2.cx_px, sensor_map.cx_px, atol=1e-4)
    assert m2.mm_per_px == sensor_map.mm_per_px


# ---------------------------------------------------------------------- reference
def test_reference_mean_sigma_and_threshold(ref_frames):
    ref = NoLoadReference.from_frames(ref_frames, CFG.imaging)
    stack = np.stack(ref_frames).astype(float)
    np.testing.assert_allclose(ref.mean_dn, stack.mean(0), atol=1e-4)
    np.testing.assert_allclose(ref.sigma_dn, stack.std(0, ddof=1), atol=1e-3)
    # the threshold's σ: the variance's mean over the 15×15 neighbourhood (edges mirrored),
    # the pixel's own where that is 5 standard errors (of a σ from N frames) larger
    sd = stack.std(0, ddof=1)
    pad = np.pad(sd**2, 7, mode="symmetric")
    win = np.lib.stride_tricks.sliding_window_view(pad, (15, 15))
    local = np.sqrt(win.mean((2, 3)))
    hot = sd > (1 + 5 / np.sqrt(2 * (len(ref_frames) - 1))) * local
    expect = np.maximum(CFG.imaging.threshold_k_sigma * np.where(hot, sd, local), 3.0)
    np.testing.assert_allclose(ref.threshold_dn, expect, atol=1e-3)
    # Read noise σ ≈ 2 DN inside the dome: the measured per-pixel σ says so.
    assert 1.7 < float(np.median(ref.sigma_dn[200:280, 280:360])) < 2.3


def test_a_hot_pixel_keeps_its_own_threshold(ref_frames):
    """A pixel far noisier than its neighbourhood (a hot pixel) keeps a threshold from its
    own σ, so it cannot flicker above it; its neighbours keep theirs."""
    frames = [f.copy() for f in ref_frames]
    for i, f in enumerate(frames):
        f[100, 200] = 40 if i % 2 else 10  # σ ≈ 15 DN against ≈ 2 DN around it
    ref = NoLoadReference.from_frames(frames, CFG.imaging)
    sd = np.stack(frames).astype(float).std(0, ddof=1)
    assert ref.threshold_dn[100, 200] == pytest.approx(
        CFG.imaging.threshold_k_sigma * sd[100, 200], rel=1e-4
    )
    assert ref.threshold_dn[100, 203] < 10.0


def test_background_subtraction_does_not_wrap(ref_frames):
    ref = NoLoadReference.from_frames(ref_frames, CFG.imaging)
    dark = np.zeros_like(ref_frames[0])
    d = subtract_background(dark, ref.mean_dn)
    assert d.dtype == np.float32
    assert d.max() <= 0.0 and d.min() < -5.0  # negative, not 250-something


def test_reference_rejects_mixed_sizes(ref_frames):
    with pytest.raises(DataError, match=r"frame 1: size 320x240 differs"):
        NoLoadReference.from_frames([ref_frames[0], np.zeros((240, 320), np.uint8)], CFG.imaging)
    with pytest.raises(DataError, match=r"frame 0: expected a 2-D uint8"):
        NoLoadReference.from_frames([np.zeros((480, 640, 3), np.uint8)] * 2, CFG.imaging)


# ---------------------------------------------------------------------- extraction
def test_extractor_matches_direct_computation(sensor_map, renderer, ref_frames):
    """G, centroid, area and saturation of one element against a straightforward loop."""
    ref = NoLoadReference.from_frames(ref_frames, CFG.imaging)
    ex = Extractor(sensor_map, ref)
    fn = Z1.copy()
    fn[[0, 12, 30]] = [1.5, 0.4, 2.0]
    ft = Z2.copy()
    ft[12] = [0.2, -0.3]
    gray = renderer.render(10 * PERIOD_NS, fn, ft)
    gray[sensor_map.roi[30, 1] + 3, sensor_map.roi[30, 0] + 3] = 255  # one saturated pixel
    sp = ex.extract(gray)
    for i in (0, 12, 30, 5):
        x0, y0, x1, y1 = sensor_map.roi[i]
        e = gray[y0:y1, x0:x1].astype(float) - (ref.mean_dn + ref.threshold_dn)[y0:y1, x0:x1]
        e = np.maximum(e, 0.0)
        g = e.sum()
        assert sp.g[i] == pytest.approx(g, rel=1e-5, abs=1e-3)
        assert sp.area_px[i] == np.count_nonzero(e)
        if g > 0:
            w = e * e / (e + CENTROID_KNEE_DN)  # the centroid's weight
            ys, xs = np.mgrid[y0:y1, x0:x1]
            assert sp.cx_px[i] == pytest.approx((xs * w).sum() / w.sum(), abs=1e-4)
            assert sp.cy_px[i] == pytest.approx((ys * w).sum() / w.sum(), abs=1e-4)
        else:
            assert np.isnan(sp.cx_px[i]) and np.isnan(sp.cy_px[i])
    assert sp.saturated_px[30] == 1 and sp.saturated_px[0] == 0


# ---------------------------------------------------------------------- calibration file
def test_calibration_round_trip(tmp_path, sensor_map):
    cal = Calibration.default(sensor_map, sensor_id="left")
    cal.stiffness = {"hard_above_n": 0.1, "soft_below_n": 0.06}
    p = tmp_path / "cal.yaml"
    cal.save(p)
    back = Calibration.load(p)
    assert back.sensor_id == "left" and back.stiffness == cal.stiffness
    np.testing.assert_allclose(back.shear_n_per_mm, cal.shear_n_per_mm)
    np.testing.assert_allclose(back.curves[3].g_dn_px, cal.curves[3].g_dn_px, rtol=1e-6)
    np.testing.assert_array_equal(back.layout.roi, sensor_map.roi)
    assert not list(tmp_path.glob("*.tmp"))


def _edited(tmp_path, sensor_map, edit) -> str:
    d = Calibration.default(sensor_map).to_dict()
    edit(d)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(d, sort_keys=False))
    return str(p)


@pytest.mark.parametrize(
    "edit,match",
    [
        (lambda d: d["elements"][4]["fn_n"].__setitem__(1, float("nan")), r"element 4: fn_n\[1\]"),
        (
            lambda d: (
                d["elements"][6].__setitem__("g_dn_px", [0.0, 5.0, 4.0])
                or d["elements"][6].__setitem__("fn_n", [0.0, 1.0, 2.0])
            ),
            r"element 6: g_dn_px not strictly increasing",
        ),
        (
            lambda d: d["elements"][2].__setitem__("fn_n", [1.0, 0.5]),
            r"element 2: fn_n decreases",
        ),
        (
            lambda d: d["elements"][8].__setitem__("shear_n_per_mm", [2.0, float("inf")]),
            r"element 8: shear_n_per_mm\[1\]",
        ),
        (lambda d: d["layout"]["elements"][3].__setitem__("cx_px", float("nan")), r"element 3"),
        (lambda d: d.__setitem__("bogus", 1), r"bogus: unknown key"),
        (lambda d: d["elements"].pop(), r"40 entries for 41"),
    ],
)
def test_bad_calibration_names_element_and_key(tmp_path, sensor_map, edit, match):
    """S4: NaN/inf, non-monotone curves and bad keys → DataError naming file, element, key."""
    path = _edited(tmp_path, sensor_map, edit)
    with pytest.raises(DataError, match=match) as e:
        Calibration.load(path)
    assert path in str(e.value) and e.value.exit_code == Exit.DATA


def test_missing_calibration_file(tmp_path):
    with pytest.raises(InputMissing):
        Calibration.load(tmp_path / "none.yaml")


def test_curve_extrapolates_beyond_last_knot():
    """R9 needs forces above the calibrated range to read above it, never clamp."""
    c = NormalCurve(np.array([0.0, 100.0, 200.0]), np.array([0.0, 1.0, 1.5]))
    np.testing.assert_allclose(c(np.array([50.0, 150.0, 400.0])), [0.5, 1.25, 2.5])


def test_force_model_zeroes_below_contact(sensor_map):
    """R1: element forces below contact_n read as zero; no spot never reads as force."""
    cal = Calibration.default(sensor_map)
    model = ForceModel(cal, contact_n=0.1)
    g_per_n = np.array([c.g_dn_px[1] / 2.0 for c in cal.curves])
    g = np.zeros(K)
    g[0], g[1], g[2] = 0.05 * g_per_n[0], 0.5 * g_per_n[1], 0.0
    fn = model.normal(g)
    assert fn[0] == 0.0 and fn[1] == pytest.approx(0.5) and fn[2] == 0.0


# ---------------------------------------------------------------------- pipeline
def test_bad_frames_are_rejected_without_forces(pipe, renderer):
    """S4/S1: wrong size, dtype, channels, blank and all-white frames give no forces."""
    fn = np.full(K, 1.0)
    good = renderer.render(PERIOD_NS, fn, Z2)
    cases = {
        "wrong size 320x240": good[:240, :320].copy(),
        "dtype uint16": good.astype(np.uint16),
        "3 channels": np.dstack([good] * 3),
        "lost light": np.zeros_like(good),
        "all white": np.full_like(good, 255),
        "not an image": [[1, 2]],
    }
    for reason, gray in cases.items():
        r = pipe.process(Frame(1, 2, gray))
        assert r.health.rejected is not None and reason in r.health.rejected, reason
        assert r.fmax_n == 0.0 and not r.fn_n.any() and not r.ft_n.any()
    # The same pipeline still reads a good frame afterwards.
    assert pipe.process(Frame(2, 3, good)).fmax_n > 0.5


def test_no_reference_means_rejected(sensor_map, renderer):
    p = Pipeline(sensor_map, None, CFG.imaging, CFG.control)
    r = p.process(Frame(0, 0, renderer.render(0, np.full(K, 1.0), Z2)))
    assert r.health.rejected == "no no-load reference yet" and r.fmax_n == 0.0


def test_no_load_reads_zero(pipe, renderer):
    """R1: with nothing touching, every element reads exactly zero."""
    for s in range(20):
        r = pipe.process(_frame(renderer, s, Z1))
        assert r.health.ok and r.fmax_n == 0.0 and r.ftotal_n == 0.0
        assert r.x_g_mm == 0.0 and r.y_g_mm == 0.0


def test_aggregates_fmax_total_and_centroids(sensor_map, ref_frames, renderer):
    """R2/R3 inputs: Fmax, total, shear centroid (force-weighted displacement) and centre
    of pressure (control.centroid normal)."""
    fn = Z1.copy()
    fn[[1, 2, 3]] = [0.5, 1.0, 1.5]
    ft = Z2.copy()
    ft[[1, 2, 3]] = [[0.2, 0.0], [0.2, -0.1], [0.2, 0.1]]
    fr = _frame(renderer, 3, fn, ft)
    shear = Pipeline(sensor_map, None, CFG.imaging, CFG.control)
    shear.set_reference(ref_frames)
    r = shear.process(fr)
    assert r.fmax_n == pytest.approx(r.fn_n.max()) and r.ftotal_n == pytest.approx(r.fn_n.sum())
    on = r.fn_n > 0
    assert list(np.flatnonzero(on)) == [1, 2, 3]
    d = shear.model.displacement_mm(shear.last_spots.cx_px, shear.last_spots.cy_px)
    assert r.x_g_mm == pytest.approx((r.fn_n[on] @ d[on, 0]) / r.ftotal_n)
    assert r.x_g_mm == pytest.approx(0.1, abs=0.003)  # 0.2 N / 2 N/mm
    cfg_n = dataclasses.replace(CFG.control, centroid="normal")
    normal = Pipeline(sensor_map, None, CFG.imaging, cfg_n)
    normal.set_reference(ref_frames)
    r2 = normal.process(fr)
    assert r2.x_g_mm == pytest.approx((r2.fn_n @ sensor_map.x_mm) / r2.ftotal_n)
    assert r2.y_g_mm == pytest.approx((r2.fn_n @ sensor_map.y_mm) / r2.ftotal_n)
    assert dr_mm(r, r2) == pytest.approx(np.hypot(r.x_g_mm - r2.x_g_mm, r.y_g_mm - r2.y_g_mm))


def test_dead_element_and_saturation_flags(pipe, renderer, sensor_map):
    """Health: an element silent among pressed neighbours is dead; 255 px flag saturation."""
    fn = np.full(K, 1.0)
    fn[0] = 0.0  # the centre element does not respond although all 8 neighbours do
    gray = renderer.render(5 * PERIOD_NS, fn, Z2)
    x0, y0, x1, y1 = sensor_map.roi[20]
    gray[y0 + 10 : y0 + 14, x0 + 10 : x0 + 14] = 255
    r = pipe.process(Frame(5, 5 * PERIOD_NS, gray))
    assert r.health.dead == (0,)
    assert r.health.saturated == (20,)
    fn2 = Z1.copy()
    fn2[[1, 2]] = 1.0  # the centre has only two pressed neighbours: not dead, just unloaded
    assert pipe.process(_frame(renderer, 6, fn2)).health.dead == ()


def test_light_drift_is_measured_and_compensated(sensor_map, ref_frames):
    """The LED drifts (+3.6 % after 10 min); G is divided by the measured light level."""
    r = Renderer(sensor_map, seed=11)
    p = Pipeline(sensor_map, None, CFG.imaging, CFG.control)
    p.set_reference(ref_frames)
    fn = np.full(K, 1.0)
    t0 = PERIOD_NS * 40
    first = p.process(Frame(0, t0, r.render(t0, fn, Z2)))
    t = 600 * 10**9
    for s in range(60):  # the light estimate settles over a few frames
        last = p.process(Frame(s + 1, t + s * PERIOD_NS, r.render(t + s * PERIOD_NS, fn, Z2)))
    drift = (r.led_factor(t) - 1) * 100
    assert drift > 3.0
    assert last.health.light_drift_pct == pytest.approx(drift, abs=0.3)
    assert not light_drift_flagged(last, CFG.imaging)
    # Without compensation the forces would have risen by ~drift %; they stay within 1 %.
    assert abs(last.ftotal_n / first.ftotal_n - 1) < 0.01


def test_calibration_layout_must_match(sensor_map):
    cal = Calibration.default(SensorMap.grid(100))
    with pytest.raises(DataError, match="100 elements, the sensor map 41"):
        Pipeline(sensor_map, cal, CFG.imaging, CFG.control)


def test_fit_residuals_round_trip_and_bad_residual_is_named(tmp_path, sensor_map):
    cal = Calibration.default(sensor_map)
    cal.normal_rmse_n = np.full(K, 0.004)
    cal.normal_rmse_n[3] = np.nan  # element 3 was not fitted: no entry in the file
    p = tmp_path / "cal.yaml"
    cal.save(p)
    back = Calibration.load(p)
    assert back.normal_rmse_n[0] == pytest.approx(0.004) and np.isnan(back.normal_rmse_n[3])
    assert back.shear_rmse_n is None
    d = yaml.safe_load(p.read_text())
    d["elements"][5]["shear_rmse_n"] = "small"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(DataError, match=r"element 5: shear_rmse_n\[0\]: expected a number"):
        Calibration.load(p)


def test_vectorised_force_model_equals_each_curve():
    """ForceModel evaluates all elements' curves at once; it must agree with each element's
    own NormalCurve, including extrapolation far beyond the last knot (R9) and R1 zeroing."""
    m = SensorMap.default()
    rng = np.random.default_rng(0)
    curves = []
    for i in range(K):
        n = int(rng.integers(2, 9))
        g = np.sort(rng.uniform(0, 10_000, n))
        f = np.sort(rng.uniform(0, 2, n))
        f[-1] += 0.1
        if i % 2:
            g[0], f[0] = 0.0, 0.0
        curves.append(NormalCurve(g, f))
    model = ForceModel(Calibration.from_fit("x", m, curves), contact_n=0.1)
    for trial in range(100):
        g = rng.uniform(0, 1e6 if trial % 3 == 0 else 15_000, K)
        g[rng.random(K) < 0.2] = 0.0
        expect = np.array([curves[i](g[i]) for i in range(K)])
        expect[(expect < 0.1) | (g <= 0)] = 0.0
        np.testing.assert_allclose(model.normal(g), expect, rtol=1e-9, atol=1e-12)


def test_views_and_read_only_frames_read_like_copies(sensor_map, ref_frames, renderer):
    """A camera may hand over a view into a larger buffer or a read-only array."""

    def fresh() -> Pipeline:  # the light estimate has state: one pipeline per frame
        p = Pipeline(sensor_map, None, CFG.imaging, CFG.control)
        p.set_reference(ref_frames)
        return p

    fn = Z1.copy()
    fn[[4, 17]] = [0.7, 1.3]
    gray = renderer.render(77 * PERIOD_NS, fn, Z2)
    wide = np.zeros((480, 700), np.uint8)
    wide[:, 30:670] = gray
    view = wide[:, 30:670]  # not C-contiguous
    ro = gray.copy()
    ro.flags.writeable = False
    ref = fresh().process(Frame(1, 77 * PERIOD_NS, gray))
    assert ref.fmax_n > 1.0
    for g in (view, ro):
        r = fresh().process(Frame(1, 77 * PERIOD_NS, g))
        np.testing.assert_array_equal(r.fn_n, ref.fn_n)
        np.testing.assert_array_equal(r.ft_n, ref.ft_n)


def test_extractor_refuses_a_bad_frame(sensor_map, ref_frames):
    """S4: called directly (the calibration wizard does), a wrong frame is a DataError."""
    ex = Extractor(sensor_map, NoLoadReference.from_frames(ref_frames, CFG.imaging))
    with pytest.raises(DataError, match="expected a 640x480 uint8"):
        ex.extract(np.zeros((240, 320), np.uint8))
    with pytest.raises(DataError, match="expected a 640x480 uint8"):
        ex.extract(np.zeros((480, 640), np.float32))


# ---------------------------------------------------------------------- sub-pixel centroid
def _phase_error_px(extractor, renderer, sensor_map, fn_n: float) -> float:
    """RMS centroid error of noise-free spots stepped across a pixel in 1/20 px (x, and y
    at 0.37 of it), each element's mean error removed (a calibration takes it out)."""
    k = sensor_map.n_elements
    errs = []
    for phase in np.arange(0.0, 1.0, 0.05):
        ft = np.zeros((k, 2))
        ft[:, 0] = phase * sensor_map.mm_per_px * renderer.params.shear_n_per_mm
        ft[:, 1] = 0.37 * ft[:, 0]
        sp = extractor.extract(renderer.render(0, np.full(k, fn_n), ft))
        shift = renderer.spot_shift_px(ft)
        errs.append(
            np.stack([sp.cx_px - sensor_map.cx_px - shift[:, 0],
                      sp.cy_px - sensor_map.cy_px - shift[:, 1]], 1)
        )  # fmt: skip
    e = np.array(errs)
    return float(np.sqrt(np.mean(np.square(e - e.mean(0)))))


def test_centroid_weights_cut_the_pixel_locking():
    """W = E²/(E + knee) against the plain intensity-weighted centroid (W = E, knee 0) on
    the same noise-free frames, threshold 8 DN (the default's 4σ): the kinked weight's
    sub-pixel phase error is more than halved on small spots (measured 0.0053 → 0.0024 px
    at 0.2 N) and smaller on large ones (0.0019 → 0.0016 px at 1 N); what remains is
    mostly the renderer's rounding of each spot to whole DN."""
    m = SensorMap.default()
    params = RendererParams(read_noise_dn=0.0, led_drift_pct_per_min=0.0)
    r = Renderer(m, params, seed=4)
    k = m.n_elements
    blank = [r.render(0, np.zeros(k), np.zeros((k, 2))) for _ in range(2)]
    ref = NoLoadReference.from_frames(blank, dataclasses.replace(CFG.imaging, threshold_min_dn=8.0))
    knee = Extractor(m, ref)
    plain = Extractor(m, ref, centroid_knee_dn=0.0)
    for fn_n, ratio in ((0.2, 0.6), (1.0, 0.95)):
        e_knee = _phase_error_px(knee, r, m, fn_n)
        e_plain = _phase_error_px(plain, r, m, fn_n)
        assert e_knee <= ratio * e_plain, f"{fn_n} N: {e_knee:.5f} px vs plain {e_plain:.5f} px"
