"""scripts/pbrt_curve.py: the metrics by hand, the scene rewriting, and the shipped pbrt-v4 curves.

The one test that runs pbrt needs ``PBRT_BIN`` (the pbrt-v4 executable) and is skipped without it.
"""
from __future__ import annotations

import importlib.util
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PBRT_DIR = ROOT / "scenes" / "pbrt"
CURVES = [PBRT_DIR / "cornell-caustics-curve.json", PBRT_DIR / "smallppm-curve.json",
          PBRT_DIR / "cornell-caustics-r0.02-curve.json"]

_spec = importlib.util.spec_from_file_location("pbrt_curve", ROOT / "scripts" / "pbrt_curve.py")
pc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pc)


# --- metrics -------------------------------------------------------------------------------------

def test_metrics_match_a_hand_computation():
    img = np.array([[[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])      # 1 x 2 pixels
    ref = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
    m = pc.metrics(img, ref)
    # RGB: two squared differences of 1 among 6 values
    assert m["rmse"] == pytest.approx(math.sqrt(2 / 6), rel=1e-12)
    # luminance: Y(img) = (0.2126, 0), Y(ref) = (0, 0.0722)
    assert m["rmse_luminance"] == pytest.approx(math.sqrt((0.2126 ** 2 + 0.0722 ** 2) / 2), rel=1e-12)
    assert m["relmse"] == pytest.approx((0.2126 ** 2 / 0.01 + 0.0722 ** 2 / (0.0722 ** 2 + 0.01)) / 2,
                                        rel=1e-12)


def test_metrics_of_a_grey_offset():
    ref = np.full((3, 4, 3), 0.5)
    m = pc.metrics(ref + 0.1, ref)                             # Y shifts by 0.1 (weights sum to 1)
    assert m["rmse"] == pytest.approx(0.1) and m["rmse_luminance"] == pytest.approx(0.1)
    assert m["relmse"] == pytest.approx(0.01 / (0.25 + 0.01))
    assert pc.metrics(ref, ref) == {"rmse": 0.0, "rmse_luminance": 0.0, "relmse": 0.0}
    with pytest.raises(ValueError):
        pc.metrics(ref[:2], ref)


# --- scene rewriting -----------------------------------------------------------------------------

def test_rewrite_sets_iterations_photons_and_seed():
    text = (PBRT_DIR / "smallppm.pbrt").read_text()
    new = pc.rewrite_scene(text, iterations=8, photons=12345, seed=7)
    assert '"integer pixelsamples" [ 8 ]' in new
    assert '"integer photonsperiteration" [ 12345 ]' in new
    assert '"integer seed" [ 7 ]' in new
    assert new.count("pixelsamples") == new.count("photonsperiteration") == new.count('"integer seed"') == 1
    # nothing else changed
    strip = lambda t: [ln for ln in t.splitlines() if not any(  # noqa: E731
        k in ln for k in ("pixelsamples", "photonsperiteration", '"integer seed"'))]
    assert strip(new) == strip(text)


def test_rewrite_adds_missing_parameters_and_refuses_ambiguity():
    text = 'Sampler "zsobol"\nIntegrator "sppm" "float radius" [ 1 ]\nWorldBegin\n'
    new = pc.rewrite_scene(text, 4, 1000, 3)
    assert 'Sampler "zsobol" "integer pixelsamples" [ 4 ]' in new
    assert '"integer photonsperiteration" [ 1000 ]' in new and '"integer seed" [ 3 ]' in new
    with pytest.raises(ValueError):
        pc.rewrite_scene(new + 'Integrator "sppm" "integer seed" [ 5 ]\n', 4, 1000, 3)
    with pytest.raises(ValueError):
        pc.rewrite_scene("WorldBegin\n", 4, 1000, 3)


# --- the shipped curves --------------------------------------------------------------------------

def check_curve(runs: list[dict]) -> None:
    """More iterations take longer and give a smaller error, by every metric."""
    assert len(runs) >= 4
    for a, b in zip(runs, runs[1:]):
        assert b["iterations"] > a["iterations"]
        assert b["seconds"] > a["seconds"], (a, b)
        for k in ("rmse", "rmse_luminance", "relmse"):
            assert 0 < b[k] < a[k], (k, a, b)
    for r in runs:
        assert r["photons"] == r["iterations"] * 200_000


@pytest.mark.parametrize("path", CURVES, ids=[p.stem for p in CURVES])
def test_shipped_curve_loads_and_improves_with_time(path):
    runs = pc.load_curve(path)
    check_curve(runs)
    assert sorted(PBRT_DIR.glob("*-curve.json")) == sorted(CURVES)         # every shipped curve
    data = json.loads(path.read_text())
    assert data["metric_definitions"] == pc.METRIC_DEFINITIONS     # one definition, shared
    assert {"scene", "reference", "machine", "metric"} <= set(data)


@pytest.mark.parametrize("path", CURVES, ids=[p.stem for p in CURVES])
def test_the_curve_check_refuses_swapped_runs(path):
    runs = pc.load_curve(path)
    for i in range(len(runs) - 1):
        swapped = list(runs)
        swapped[i], swapped[i + 1] = swapped[i + 1], swapped[i]
        with pytest.raises(AssertionError):
            check_curve(swapped)
    for k in ("seconds", "rmse", "relmse"):                          # one field out of order
        bad = [dict(r) for r in runs]
        bad[1][k], bad[2][k] = bad[2][k], bad[1][k]
        with pytest.raises(AssertionError):
            check_curve(bad)


def test_the_reference_is_shipped_small_and_self_consistent():
    refs = sorted(PBRT_DIR.glob("cornell-caustics_pbrt4_sppm_*x200k.exr"))
    assert len(refs) == 1 and refs[0].stat().st_size < 1_100_000
    ref = pc.read_rgb(refs[0])
    assert ref.shape == (192, 256, 3) and np.all(np.isfinite(ref)) and ref.min() >= 0
    assert pc.metrics(ref, ref)["rmse"] == 0.0
    data = json.loads((PBRT_DIR / "cornell-caustics-curve.json").read_text())
    assert refs[0].name in data["reference"]


@pytest.mark.skipif(not os.environ.get("PBRT_BIN"), reason="PBRT_BIN (a pbrt-v4 executable) not set")
def test_run_pbrt_renders_what_it_was_asked(tmp_path):
    out = tmp_path / "cc.exr"
    seconds = pc.run_pbrt(os.environ["PBRT_BIN"], PBRT_DIR / "cornell-caustics.pbrt", iterations=2,
                          photons=20_000, seed=3, out_exr=out, nthreads=2)
    img = pc.read_rgb(out)
    ref = pc.read_rgb(next(PBRT_DIR.glob("cornell-caustics_pbrt4_sppm_*x200k.exr")))
    assert seconds > 0 and img.shape == ref.shape
    m = pc.metrics(img, ref)
    assert 0 < m["rmse_luminance"] < 1.0
    assert 0.8 < pc.luminance(img).mean() / pc.luminance(ref).mean() < 1.2
