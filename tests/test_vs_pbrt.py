"""scripts/vs_pbrt.py's ratio of times at equal error: log-log interpolation on pbrt's curve."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
import vs_pbrt  # noqa: E402

# a power law e = 0.1 t^-0.5 sampled at 10, 20, 40, 80 s
CURVE = [{"seconds": t, "rmse": 0.1 * t ** -0.5, "rmse_luminance": None, "relmse": 0.0} for t in (10, 20, 40, 80)]


def test_interp_time_inside_and_beyond_the_ladder():
    """On a power law the log-log reading is exact, inside the ladder and extrapolated beyond it;
    a metric the curve lacks (None or 0) gives nan rather than a number."""
    for t in (10.0, 14.0, 33.3, 80.0):
        got, ex = vs_pbrt.interp_time(CURVE, "rmse", 0.1 * t ** -0.5)
        assert got == pytest.approx(t, rel=1e-9) and not ex
    for t in (2.0, 400.0):
        got, ex = vs_pbrt.interp_time(CURVE, "rmse", 0.1 * t ** -0.5)
        assert got == pytest.approx(t, rel=1e-9) and ex
    assert math.isnan(vs_pbrt.interp_time(CURVE, "rmse_luminance", 0.01)[0])
    assert math.isnan(vs_pbrt.interp_time(CURVE, "relmse", 0.01)[0])


def test_ratios_are_pbrt_time_over_ours_against_the_fastest_setting():
    """The ratio is pbrt's time at our error over ours; with two pbrt settings the faster one at
    that error counts (a curve twice as slow changes nothing; one twice as fast halves it)."""
    runs = [{"seconds": 2.0, "rmse": 0.1 * 20 ** -0.5, "rmse_luminance": 0.01, "relmse": 0.01}]
    slow = [{**c, "seconds": 2 * c["seconds"]} for c in CURVE]
    vs_pbrt.ratios(runs, [CURVE, slow])
    assert runs[0]["ratio_rmse"] == pytest.approx(10.0) and not runs[0]["ratio_rmse_extrapolated"]
    assert vs_pbrt.fmt_ratio(runs[0], "rmse") == "10.0x"
    assert vs_pbrt.fmt_ratio(runs[0], "relmse") == "n/a"
    fast = [{**c, "seconds": 0.5 * c["seconds"]} for c in CURVE]
    vs_pbrt.ratios(runs, [CURVE, fast])
    assert runs[0]["ratio_rmse"] == pytest.approx(5.0)
