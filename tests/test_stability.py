"""Numerical stability: many passes, shrinking radii, float32 sums, the Student-t bound's start.

* 2000 passes x 2000 photons at 16x16 on point-plane (~5 s on 2 cores): image, bias, noise,
  bound and radii stay finite every pass, and the radius follows the pppm schedule exactly.
* Radii after 10^6 passes: the pppm factor is finite, positive and matches the closed form
  Gamma(j + a) / (Gamma(1 + a) Gamma(j + 1)) (long-double product) to 1e-9; a render continued at
  pass 10^6 (radius x 0.105) stays finite; the ppm schedule with 10^15 accumulated photons and
  10^9 per pass stays finite and positive. No radius floor is needed for the schedules (see
  docs/robustness.md for where one would be).
* float32 flux sums in the gather kernel against float64 host sums on the same 10^5 photons in
  one hitpoint's disc: relative error <= 1e-4 for the flux (positive terms; measured ~2e-5, the
  naive float32 sum grows ~ N eps: ~4e-4 at 10^6), <= 1e-6 of sum |terms| for the Laplacian
  (measured ~5e-8), and the count exact (float32 counts are exact to 2^24 photons per disc).
* The Student-t bound is NaN (not reported) after 1 pass and finite from 2.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

import pytest
from scipy import stats

from conftest import PHOTON_DIRECT

from ppm_cl import smoothing
from ppm_cl.passes import PhotonGrid
from ppm_cl.progressive import Progressive, ProgressiveState, schedule_factor
from ppm_cl.outputs import layers
from ppm_cl.render import Renderer

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes/point-plane.toml"
LAYERS = ("rgb", "error", "error_Y", "bias", "noise", "laplacian", "radius", "laplacian_radius", "photons")


def finite_layers(r):
    L = layers(r)
    for name in LAYERS:
        assert np.all(np.isfinite(L[name])), (r.state.passes, name)
    return L


def test_two_thousand_small_passes_stay_finite():
    n = 2000
    r = Renderer(SCENE, resolution=(16, 16), photons_per_pass=2000, passes=n, seed=5)
    first = None
    for j in range(1, n + 1):
        rec = r.step(record=True)        # every pass's estimate (record_spacing would skip most)
        if j == 1:
            first = rec
            assert math.isnan(rec["error"]["mean"])
            continue
        for what in ("error", "bias", "noise"):
            for m in ("mean", "median", "p95", "max"):
                assert np.isfinite(rec[what][m]), (j, what, m)
        assert np.isfinite(rec["mean_radius"]) and rec["mean_radius"] > 0, j
        assert np.isfinite(rec["laplacian_radius"]) and rec["laplacian_radius"] > 0, j
        if j % 250 == 0:
            finite_layers(r)
    s = r.state
    for k, v in s.arrays().items():
        assert np.all(np.isfinite(v)), k
    assert rec["mean_radius"] == pytest.approx(first["mean_radius"] * math.sqrt(schedule_factor(n, 2 / 3)), rel=1e-6)
    assert rec["laplacian_radius"] == pytest.approx(first["laplacian_radius"] * math.sqrt(schedule_factor(n, 0.8)),
                                                    rel=1e-6)
    est = r.estimate()
    assert np.all(est.bound[est.covered] >= 0)
    # the centre of point-plane has the closed form 0.5/pi * 10; after 4 M photons we are close
    W = r.width
    centre = est.radiance[(W // 2) * W + W // 2, 3]
    assert abs(centre - 5 / math.pi) < 0.1 * 5 / math.pi


def _product_ld(j: int, a: float) -> float:
    k = np.arange(1, j, dtype=np.longdouble)
    return float(np.prod((k + np.longdouble(a)) / (k + 1)))


@pytest.mark.parametrize("alpha", [2 / 3, 0.8, 0.05, 0.95])
def test_pppm_factor_after_a_million_passes(alpha):
    j = 10**6
    f = schedule_factor(j, alpha)
    assert np.isfinite(f) and 0 < f < 1
    assert f == pytest.approx(_product_ld(j, alpha), rel=1e-9)
    closed = math.exp(math.lgamma(j + alpha) - math.lgamma(1 + alpha) - math.lgamma(j + 1))
    assert f == pytest.approx(closed, rel=1e-8)
    assert schedule_factor(j + 1, alpha) < f                         # still strictly decreasing
    assert f * j ** (1 - alpha) == pytest.approx(1 / math.gamma(1 + alpha), rel=1e-5)   # ~ j^(alpha-1)


def test_render_continued_at_pass_one_million_stays_finite():
    """Passes 10^6 + 1.. with the radii the schedules give there (R x 0.105, R_lap x 0.26)."""
    r = Renderer(SCENE, resolution=(16, 16), photons_per_pass=20_000, seed=6, **PHOTON_DIRECT)
    r.state.passes = 10**6                   # the sums are those of 0 passes; only the radii matter here
    r2, rl2 = r.progressive.radii()
    assert np.allclose(r2, r.state.r1_sq * schedule_factor(10**6 + 1, 2 / 3))
    for _ in range(3):
        rec = r.step()
    finite_layers(r)
    assert rec["pass"] == 10**6 + 3 and np.isfinite(rec["error"]["mean"])
    assert rec["stored_photons"] > 0


def test_ppm_schedule_with_huge_counts_stays_finite():
    P = 64
    rng = np.random.default_rng(2)
    r1 = np.full(P, 1e-2)
    st = ProgressiveState.new(r1, 9 * r1)
    st.n_acc[:] = 1e15
    st.tau[:] = 1e3
    st.passes = 10**5
    prog = Progressive(st, "ppm", 2 / 3, 0.8)
    for _ in range(20):
        M = rng.poisson(1e9, P).astype(np.float64)
        M[:8] = 0                                     # pixels that never see a photon keep their radius
        flux = np.repeat(M[:, None], 3, 1) * 1e-9
        prog.update(np.full((P, 3), 0.5 / np.pi), np.ones(P, bool), np.zeros((P, 3)), flux, M,
                    np.zeros((P, 3)), 10**9)
    for k, v in st.arrays().items():
        assert np.all(np.isfinite(v)), k
    assert np.all(st.r_sq > 0) and np.all(st.r_sq <= r1)
    assert np.all(st.r_sq[:8] == r1[:8])
    assert np.all(np.isfinite(prog.radiance()))
    # the per-pass shrink factor (N + a M) / (N + M) stays representable: 1 - (1 - a) M / N ~ 1 - 3e-7
    assert np.all(st.r_sq[8:] < r1[8:])


def test_ppm_schedule_long_run_never_underflows(monkeypatch):
    """2 x 10^4 passes of Progressive's ppm recursion with Poisson photon counts that follow R^2
    (a constant photon density, 32 photons per initial disc): R^2 falls steadily, never to 0, and
    every sum stays finite. (schedule_factor is O(j) per call, so the Laplacian radius uses the
    closed form here to keep the test fast; the radiance radius does not depend on it.)"""
    import ppm_cl.progressive as prog_mod
    monkeypatch.setattr(prog_mod, "schedule_factor", lambda j, a: math.exp(
        math.lgamma(j + a) - math.lgamma(1 + a) - math.lgamma(j + 1)))
    P, n = 16, 20_000
    rng = np.random.default_rng(3)
    r1 = np.full(P, 1e-2)
    prog = Progressive(ProgressiveState.new(r1, 9 * r1), "ppm", 2 / 3, 0.8)
    st, w, ones, z3 = prog.state, np.full((P, 3), 0.5 / np.pi), np.ones(P, bool), np.zeros((P, 3))
    last = r1.copy()
    for _ in range(n):
        M = rng.poisson(32.0 * st.r_sq / r1).astype(np.float64)
        prog.update(w, ones, z3, np.repeat(M[:, None], 3, 1) * 1e-3, M, z3, 1000)
        assert np.all(st.r_sq <= last)
        last = st.r_sq.copy()
    for k, v in st.arrays().items():
        assert np.all(np.isfinite(v)), k
    assert np.all(st.r_sq > 0) and np.all(st.r_sq < 0.05 * r1)
    assert np.all(np.isfinite(prog.radiance())) and np.all(prog.radiance() > 0)


def _gather_one_disc(device, n, R=0.05, seed=1):
    K = smoothing.get_kernel("biweight")
    LK = smoothing.get_kernel("biweight", for_laplacian=True)
    defs = smoothing.defines(K, LK)
    rng = np.random.default_rng(seed)
    centre = np.array([0.3, 0.2, -0.1])
    rr = R * 0.999 * np.sqrt(rng.random(n))               # keep clear of the rim (no in/out ambiguity)
    th = 2 * np.pi * rng.random(n)

    def f4(a):
        out = np.zeros((len(a), 4), np.float32)
        out[:, :3] = a
        return out

    pos = f4(np.stack([rr * np.cos(th), np.zeros(n), rr * np.sin(th)], 1) + centre)
    pw = f4(rng.uniform(0.5, 1.5, (n, 3)) * 1e-5)
    dr = f4(np.tile([0.0, 1.0, 0.0], (n, 1)))
    src = tuple(device.to_device(a) for a in (pos, pw, dr))
    g = PhotonGrid(device, n, 1024)
    g.params = np.array([-10, -10, -10, 100.0], np.float32)   # one cell, (0, 0, 0), holds everything: hash 0
    g.build(np.zeros(n, np.uint32), src)
    x = f4(centre[None])
    nrm = np.array([[0, 1, 0, 1]], np.float32)
    r2 = np.array([R * R], np.float32)
    fb, lb = device.empty(16), device.empty(16)
    device.launch(device.kernel("gather.cl", "gather", defs), 1, device.to_device(x), device.to_device(nrm),
                  device.to_device(r2), device.to_device(r2), *g.args, *g.args, np.float32(1.0), g.mask, fb, lb)
    flux = device.read(fb, (1, 4), np.float32)[0].astype(np.float64)
    lap = device.read(lb, (1, 4), np.float32)[0].astype(np.float64)
    d = pos[:, :3].astype(np.float64) - x[0, :3].astype(np.float64)
    t = np.sqrt((d * d).sum(1)) / np.sqrt(np.float64(r2[0]))
    phi = pw[:, :3].astype(np.float64)
    terms = LK.laplacian(t)[:, None] * phi
    return flux, lap, (K.value(t)[:, None] * phi).sum(0), terms.sum(0), np.abs(terms).sum(0)


def test_float32_gather_sums_against_float64(device):
    n = 10**5
    flux, lap, ref, lref, labs = _gather_one_disc(device, n)
    assert flux[3] == n                                       # the count is exact (float32 is exact to 2^24)
    rel = np.abs(flux[:3] - ref) / ref
    assert np.all(rel <= 1e-4), rel
    # lap.w: the radiance kernel at the Laplacian radius (here the same radius) times luminance
    y = ref @ np.array([0.2126, 0.7152, 0.0722])
    assert abs(lap[3] - y) <= 1e-4 * y, (lap[3], y)
    assert np.all(np.abs(lap[:3] - lref) <= 1e-6 * labs), (lap[:3], lref, labs)


def test_student_t_bound_starts_at_two_passes():
    r = Renderer(SCENE, resolution=(16, 16), photons_per_pass=2000, seed=7, confidence=0.9)
    rec = r.step()
    est = r.estimate()
    assert np.isnan(est.t_quantile) and np.all(np.isnan(est.bound)) and np.all(np.isnan(est.noise))
    assert all(math.isnan(v) for v in rec["error"].values() if isinstance(v, float))
    assert np.all(np.isfinite(est.bias[est.covered]))         # the bias exists from 1 pass
    L1 = layers(r, est)
    assert np.all(np.isnan(L1["error"])) and np.all(np.isfinite(L1["rgb"]))
    r.step()
    est = r.estimate()
    assert est.t_quantile == pytest.approx(stats.t.ppf(0.95, 1))  # nu = i - 1 = 1: 6.314
    assert np.all(np.isfinite(est.bound[est.covered])) and np.all(est.bound[est.covered] >= 0)
    assert np.isfinite(r.current_error(est))
