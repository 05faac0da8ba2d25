"""Controller samples combine every frame (tactiled.imaging.sampling): noise, slips, latency.

Rendered 60 fps frames, a sample every 100 ms (six frames), a calibration fitted through the
real fitting functions; the sample is either the newest frame alone (sample_frames 1) or the
window of the interval's frames combined per element. ``python -m tests.test_imaging_sampling``
prints the figures of docs/imaging.md ("Controller samples").
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from tactiled.calibration.fit import fit_normal_curve, fit_shear_coefficients

from tactiled.config import Config
from tactiled.imaging.calibration import Calibration
from tactiled.imaging.extract import Extractor
from tactiled.imaging.layout import SensorMap
from tactiled.imaging.pipeline import Pipeline, dr_mm
from tactiled.imaging.sampling import SampleWindow, combine, combine_steps, frames_per_sample
from tactiled.sim.renderer import Renderer, RendererParams
from tactiled.types import Frame, TactileReading
from tests.helpers import false_slips, rest_loads

CFG = Config()
K = 41
FRAME_NS = 16_666_667
PER_SAMPLE = 6  # frames per 100 ms sample at 60 fps
N_COMBINED = frames_per_sample(None, CFG.control.sensor_interval_ms, 60.0)  # the default
Z2 = np.zeros((K, 2))
CAL_FRAMES = 16  # frames averaged per calibration level (the fit's own noise stays small)
NO_ZEROING = dataclasses.replace(CFG.control, contact_n=0.0)


def todays_estimator(p: Pipeline, ref) -> None:
    """The single-frame estimator before controller samples and the centroid rework, the
    baseline of the accuracy figures: the spot threshold from each pixel's own σ and the
    plain intensity-weighted centroid (W = E)."""
    im = CFG.imaging
    thr = np.maximum(im.threshold_k_sigma * ref.sigma_dn, im.threshold_min_dn)
    ref = dataclasses.replace(ref, threshold_dn=thr.astype(np.float32))
    p.extractor = Extractor(p.map, ref, im.saturation_dn, centroid_knee_dn=0.0)
    p._no_sat_ref = p.extractor.no_saturation


class Rig:
    def __init__(self, seed: int, shear_n_per_mm: float = 2.0, today: bool = False):
        self.today = today  # today's single-frame estimator (todays_estimator)
        self.map = SensorMap.default()
        self.params = RendererParams(shear_n_per_mm=shear_n_per_mm)
        self.renderer = Renderer(self.map, self.params, seed=seed)
        self.seq = 0
        ref = [self.frame(np.zeros(K), Z2) for _ in range(CFG.imaging.reference_frames)]
        self.reference = ref

    def frame(self, fn, ft) -> Frame:
        self.seq += 1
        t = self.seq * FRAME_NS
        return Frame(self.seq, t, self.renderer.render(t, fn, ft))

    def pipeline(self, cal: Calibration | None, control=NO_ZEROING) -> Pipeline:
        p = Pipeline(self.map, cal, CFG.imaging, control)
        ref = p.set_reference(self.reference)
        if self.today:
            todays_estimator(p, ref)
        return p

    def calibrate(self) -> Calibration:
        """Normal levels 0.04–2.4 N, shear ±(0.25 · stiffness) mm per axis at 1 N (CAL_FRAMES
        averaged per level)."""
        p = self.pipeline(None)
        levels = np.concatenate([np.linspace(0.04, 0.3, 6), np.linspace(0.35, 2.4, 10)])
        g = []
        for load in levels:
            gs = []
            for _ in range(CAL_FRAMES):
                p.process(self.frame(np.full(K, load), Z2))
                gs.append(p.last_spots.g.copy())
            g.append(np.mean(gs, 0))
        g = np.array(g)
        curves = [fit_normal_curve(np.r_[0.0, g[:, i]], np.r_[0.0, levels]) for i in range(K)]
        disp: list[list] = [[] for _ in range(K)]
        force: list[list] = [[] for _ in range(K)]
        m = self.map
        ft_max = 0.25 * self.params.shear_n_per_mm * 0.5  # a quarter of the shift range
        for ax in (0, 1):
            for f in np.linspace(-ft_max, ft_max, 7):
                ft = np.zeros((K, 2))
                ft[:, ax] = f
                c = []
                for _ in range(CAL_FRAMES):
                    p.process(self.frame(np.full(K, 1.0), ft))
                    c.append(p.extractor.centroid_px.copy())
                c = np.mean(c, 0)
                for i in range(K):
                    disp[i].append(
                        ((c[i, 0] - m.cx_px[i]) * m.mm_per_px, (c[i, 1] - m.cy_px[i]) * m.mm_per_px)
                    )
                    force[i].append(ft[i])
        shear = fit_shear_coefficients([np.array(d) for d in disp], [np.array(f) for f in force])
        return Calibration.from_fit("sampling", m, curves, shear)


def measure(
    shear_n_per_mm: float, n_frames: int, samples: int = 60, seed: int = 31, today: bool = False
):
    """(shear RMSE, worst element shear RMSE, normal RMSE, worst normal) in N at the samples:
    held-out random loads 0.1–2 N, shear up to ±(0.25 · stiffness · 0.5) N, held for one
    sensor interval each; calibrated and measured with today's estimator if `today`."""
    rig = Rig(seed, shear_n_per_mm, today)
    p = rig.pipeline(rig.calibrate())
    window = SampleWindow.of(p, n_frames)
    rng = np.random.default_rng(7)
    ft_max = 0.25 * shear_n_per_mm * 0.5
    en, es = [], []
    for _ in range(samples):
        fn = rng.uniform(0.1, 2.0, K)
        ft = rng.uniform(-ft_max, ft_max, (K, 2))
        if window is not None:
            window.clear()
        for _ in range(PER_SAMPLE):
            r = p.process(rig.frame(fn, ft))
            s = r if window is None else window.push(r)
        en.append(s.fn_n - fn)
        es.append(s.ft_n - ft)
    rmse_n = np.sqrt(np.mean(np.square(en), axis=0))
    rmse_s = np.sqrt(np.mean(np.square(es), axis=(0, 2)))
    return (
        float(np.sqrt(np.mean(np.square(es)))),
        float(rmse_s.max()),
        float(np.sqrt(np.mean(np.square(en)))),
        float(rmse_n.max()),
    )


def samples_at_rest(n_samples: int, n_frames: int, shear_n_per_mm: float = 2.0, seed: int = 5):
    """(false slips, worst dr mm) over n_samples samples of rendered frames at rest."""
    rig = Rig(seed, shear_n_per_mm)
    p = rig.pipeline(None, CFG.control)
    window = SampleWindow.of(p, n_frames)
    fn, ft = rest_loads(K)

    def samples():
        for _ in range(n_samples):
            for _ in range(PER_SAMPLE):
                r = p.process(rig.frame(fn, ft))
                assert r.health.ok
                s = r if window is None else window.push(r)
            yield s

    return false_slips(samples(), CFG.control.dr_mm)


def slip_dr(slip_mm: float, n_frames: int, at_frame: int, seed: int = 9) -> list[float]:
    """dr at the samples after a step slip of slip_mm that happens before frame `at_frame`
    (0: the first frame after a sample) of a sensor interval; 20 directions."""
    rig = Rig(seed)
    p = rig.pipeline(None, CFG.control)
    window = SampleWindow.of(p, n_frames)
    fn, ft = rest_loads(K)
    k_n_mm = rig.params.shear_n_per_mm

    def sample(loads_per_frame) -> TactileReading:
        for f_t in loads_per_frame:
            r = p.process(rig.frame(fn, f_t))
            s = r if window is None else window.push(r)
        return s

    out = []
    prev = sample([ft] * PER_SAMPLE)
    for n in range(20):
        d = np.array([math.cos(n * 0.9), math.sin(n * 0.9)])
        slipped = ft.copy()
        slipped[:9] += slip_mm * k_n_mm * d
        cur = sample([ft] * at_frame + [slipped] * (PER_SAMPLE - at_frame))
        nxt = sample([slipped] * PER_SAMPLE)
        out.append((dr_mm(prev, cur), dr_mm(cur, nxt)))
        prev = sample([ft] * PER_SAMPLE)  # back at rest (a slip back)
        prev = sample([ft] * PER_SAMPLE)
    return out


# ---------------------------------------------------------------------------- unit
def test_combination_is_the_median_and_ignores_an_outlier():
    v = np.array([[1.0], [1.2], [0.8], [50.0], [1.0]])
    assert combine(v)[0] == pytest.approx(1.0)


def test_shear_combination_averages_noise_and_keeps_a_step_whole():
    step = 0.002
    noise = np.array([[0.0101], [0.0099], [0.0103], [0.0097], [0.0100]])
    assert combine_steps(noise, step)[0] == pytest.approx(noise.mean())  # all within: the mean
    slip = np.array([[0.010], [0.010], [0.015], [0.015], [0.015]])  # a 0.005 step, 3 frames new
    assert combine_steps(slip, step)[0] == pytest.approx(0.015)  # whole, not 3/5 of it
    outlier = np.array([[0.010], [0.010], [0.010], [0.010], [0.5]])
    assert combine_steps(outlier, step)[0] == pytest.approx(0.010)
    even = np.array([[0.0], [0.0], [0.01], [0.01]])  # none within the step of the median
    assert combine_steps(even, step)[0] == pytest.approx(0.005)  # the median then


def test_frames_per_sample_is_odd_within_the_interval():
    assert frames_per_sample(None, 100.0, 60.0) == 5
    assert frames_per_sample(None, 100.0, 30.0) == 3
    assert frames_per_sample(None, 100.0, 40.0) == 3
    assert frames_per_sample(None, 10.0, 30.0) == 1
    assert frames_per_sample(4, 100.0, 60.0) == 4


def test_window_aggregates_match_the_pipeline_for_identical_frames():
    """The combination of one reading repeated is that reading (forces and aggregates)."""
    rig = Rig(3)
    fn, ft = rest_loads(K)
    for shear_mode in ("normal", "shear"):
        ctl = dataclasses.replace(CFG.control, centroid=shear_mode)
        p = rig.pipeline(None, ctl)
        r = p.process(rig.frame(fn, ft))
        w = SampleWindow.of(p, 6)
        for _ in range(6):
            s = w.push(r)
        np.testing.assert_allclose(s.fn_n, r.fn_n)
        np.testing.assert_allclose(s.ft_n, r.ft_n, atol=1e-12)
        for key in ("fmax_n", "ftotal_n", "x_g_mm", "y_g_mm"):
            assert getattr(s, key) == pytest.approx(getattr(r, key), abs=1e-9), key


def test_window_skips_rejected_readings():
    rig = Rig(3)
    p = rig.pipeline(None, CFG.control)
    w = SampleWindow.of(p, 6)
    fn, ft = rest_loads(K)
    good = w.push(p.process(rig.frame(fn, ft)))
    bad = TactileReading.rejected(0, 99, K, "lost light")
    assert w.push(bad) is bad
    assert w.push(p.process(rig.frame(fn, ft))).fmax_n == pytest.approx(good.fmax_n, rel=0.05)


def test_single_frame_setting_gives_no_window():
    p = Rig(3).pipeline(None)
    assert SampleWindow.of(p, 1) is None


# ---------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("stiffness", [2.0, 8.0])
def test_shear_rmse_at_samples_halves_and_normal_does_not_worsen(stiffness):
    """Shear RMSE at the 100 ms samples at most half of the single-frame figure of the
    estimator as it was before (a frame alone, per-pixel σ threshold, plain centroid: the
    baseline stays that figure), on the default feelers and on feelers 4× stiffer; normal
    RMSE not worse than that baseline's, nor than a single frame of the estimator now."""
    today = measure(stiffness, 1, today=True)
    one = measure(stiffness, 1)
    many = measure(stiffness, N_COMBINED)
    assert many[0] <= 0.5 * today[0], f"shear {many[0]:.5f} N vs single frame {today[0]:.5f} N"
    assert many[2] <= today[2], f"normal {many[2]:.5f} N vs single frame {today[2]:.5f} N"
    assert many[2] <= one[2], f"normal {many[2]:.5f} N vs one frame now {one[2]:.5f} N"


def test_no_false_slips_at_rest_600_samples():
    slips, worst = samples_at_rest(600, N_COMBINED)
    assert slips == 0, f"{slips} false slips, worst dr {worst:.5f} mm"


@pytest.mark.sweep
def test_no_false_slips_at_rest_6000_samples():
    slips, worst = samples_at_rest(6000, N_COMBINED)
    assert slips == 0, f"{slips} false slips, worst dr {worst:.5f} mm"


def test_slip_just_over_0p004_mm_is_caught_at_the_next_sample():
    """A 0.0045 mm slip (dr_mm + 12 %) early in an interval is caught at the next sample."""
    for before, _ in slip_dr(0.0045, N_COMBINED, at_frame=0):
        assert before > CFG.control.dr_mm, f"dr {before:.5f} mm"


def test_a_slip_anywhere_in_the_interval_shows_whole_in_one_sample():
    """The latency trade-off: a step slip of twice dr_mm is caught at the next sample or the
    one after, wherever it falls in the interval (a mean of the frames would split it)."""
    for at in range(PER_SAMPLE):
        for before, after in slip_dr(2 * CFG.control.dr_mm, N_COMBINED, at_frame=at):
            assert max(before, after) > CFG.control.dr_mm, f"frame {at}: {before}, {after}"


if __name__ == "__main__":
    for k_sh in (2.0, 8.0):
        for n, today in ((1, True), (1, False), (3, False), (N_COMBINED, False)):
            s, sw, f, fw = measure(k_sh, n, today=today)
            print(
                f"{k_sh:g} N/mm, {n} frame(s){' (estimator before)' if today else ''}: shear RMSE"
                f" {s:.5f} N (worst element {sw:.5f}), normal RMSE {f:.5f} N (worst {fw:.5f})"
            )
    for n in (1, N_COMBINED):
        for n_rest in (600, 6000):
            print(f"rest {n_rest} samples, {n} frame(s): false slips, worst dr =",
                  samples_at_rest(n_rest, n))  # fmt: skip
    for at in range(PER_SAMPLE):
        d = np.array(slip_dr(0.0045, N_COMBINED, at_frame=at))
        print(
            f"0.0045 mm slip before frame {at} of {PER_SAMPLE}: caught at the next sample "
            f"{int((d[:, 0] > CFG.control.dr_mm).sum())}/20, at the one after "
            f"{int((d[:, 1] > CFG.control.dr_mm).sum())}/20; mean dr {d[:, 0].mean():.5f},"
            f" {d[:, 1].mean():.5f} mm"
        )
