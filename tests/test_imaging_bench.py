"""The imaging benchmark measures the real code path and a working baseline (no timing
asserted: speed is reported by `tactiled bench`, never tested)."""

from __future__ import annotations

import math

import numpy as np

from tactiled.bench import imaging as bench
from tactiled.imaging.layout import SensorMap


def test_blob_baseline_finds_the_loaded_elements():
    """The baseline is a fair competitor: it detects the same contacts as the pipeline."""
    s = bench.Setup(SensorMap.default(), n_frames=4, n_loaded=9)
    blob = bench.BlobBaseline(s.pipeline, s.reference)
    for frame, (fn, _) in zip(s.frames, s.loads, strict=True):
        ours = s.pipeline.process(frame)
        theirs = blob.process(frame)
        loaded = set(np.flatnonzero(fn >= 0.3))
        assert loaded <= set(np.flatnonzero(ours.fn_n > 0))
        assert loaded <= set(np.flatnonzero(theirs.fn_n > 0))


def test_bench_reports_every_figure():
    out = bench.run(quick=True)
    keys = {
        "extract_us_p50",
        "extract_us_p99",
        "blob_baseline_us_p50",
        "extract_speedup",
        "extract_us_p50_320x240",
        "extract_us_p50_1280x960",
        "extract_us_p50_100el",
        "extract_us_p50_400el",
        "render_us_p50",
        "imaging_peak_mem_kb",
    }
    assert keys <= set(out)
    for k in keys:
        assert math.isfinite(out[k]) and out[k] > 0, k
    assert out["extract_speedup"] == round(out["blob_baseline_us_p50"] / out["extract_us_p50"], 2)
    # ROI pixels, the work the extractor does, grow with the layout and resolution.
    assert out["extract_roi_px_1280x960"] > out["extract_roi_px"] > out["extract_roi_px_320x240"]
