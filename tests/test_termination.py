"""Tests of ppm_cl.termination: the per-pixel expected absolute error, the image's estimated actual
mean error and its upper limit (known answer), and the stop predictor.

Synthetic data go through the real code path, as in tests/test_estimate.py (whose ``Synthetic``
we reuse): per-pass radiance ``L_j = L + 1/2 k2 R_j^2 DeltaL + sigma_j eps_j`` and Laplacian
``DL_j = DeltaL + sigma_D eta_j`` fed through ``Progressive.update``, then ``estimate``. Here the
per-pass noise follows the framework's scaling, ``sigma_j = sigma_1 R_1 / R_j`` (a kernel
estimate's variance ~ 1/R_j^2), so the samples are heteroscedastic as in a render. The known answer
per pixel after i passes: bias ``beta = 1/2 k2 DeltaL mean_j R_j^2`` and standard error
``sigma_u = sqrt(sum_j sigma_j^2) / i``, so the expected absolute error is the folded-normal mean
``m(beta, sigma_u)``, and the actual error of each pixel is ``|L_i - L|``.

Tolerances (all seeded, so deterministic; each is stated where used with its reason):
Monte Carlo checks allow 5 standard errors (false-failure 6e-7 each); coverage of ``upper`` over
T = 400 independent images is binomial, 4 sqrt(p (1 - p) / T) (0.06 at 90 %); image means over
P = 200 000 pixels have a relative standard error of about 0.1 %, and we allow 1 % (3 % at i = 2,
where the measured offset is +1.8 %).

That the tests can fail: every check is accompanied by the same check on a broken variant (the
normal plug-in that ignores nu, the Student-t plug-in, no bias, no deconvolution of the bias
estimate's noise, se = 0, a log-log line), which must fail it.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

import pytest
from scipy import integrate, stats

from conftest import PHOTON_DIRECT
from test_estimate import H, K2, R1_SQ, Synthetic, binom_tol

from ppm_cl.estimate import estimate
from ppm_cl.progressive import LUMA, schedule_factor
from ppm_cl.termination import (TARGETS, MeanError, StopPredictor, c4, expected_abs_error, mean_error_estimate,
                                schedule_sums, sigma_from_estimate, t_abs_mean, unbiased_abs_error)

LUMA2 = float((LUMA ** 2).sum())


# ---------------------------------------------------------------------------------------------
# per pixel
# ---------------------------------------------------------------------------------------------
B_GRID = (0.0, 1e-12, 0.1, 0.5, 1.0, 2.0, 5.0, -1.5, 1e12)
S_GRID = (0.0, 1e-12, 0.3, 1.0, 1e6)


def test_expected_abs_error_normal_monte_carlo():
    """E|b + sigma Z| against a Monte Carlo mean of |b + sigma Z| (n = 400 000, common draws),
    within 5 standard errors of the MC mean; exact where sigma = 0; no NaN at any ratio."""
    z = np.random.default_rng(1).normal(size=400_000)
    for b in B_GRID:
        for s in S_GRID:
            m = float(expected_abs_error(b, s))
            assert np.isfinite(m)
            x = np.abs(b + s * z)
            if s == 0:
                assert m == abs(b)
                continue
            tol = 5 * x.std() / math.sqrt(len(z)) + 1e-12 * (abs(b) + s)
            assert abs(m - x.mean()) <= tol, (b, s, m, x.mean())
    # closed-form corners, arrays, symmetry in b
    assert expected_abs_error(0.0, 2.0) == pytest.approx(2.0 * math.sqrt(2 / math.pi), rel=1e-14)
    out = expected_abs_error(np.array([[-1.0], [1.0]]), np.array([0.0, 0.5, 3.0]))
    assert out.shape == (2, 3) and np.all(out[0] == out[1])
    assert np.isnan(expected_abs_error(np.nan, 1.0)) and np.isnan(expected_abs_error(1.0, np.nan))
    with pytest.raises(ValueError, match="sigma"):
        expected_abs_error(1.0, -1.0)


@pytest.mark.parametrize("nu", [2.0, 3.0, 4.0, 10.0, 30.0])
def test_expected_abs_error_student_t(nu):
    """E|b + sigma T_nu| against quadrature of |b + sigma t| f_nu(t) (relative 1e-7), at b = 0 against
    the textbook E|T_nu| = 2 sqrt(nu) Gamma((nu+1)/2) / (sqrt(pi) (nu-1) Gamma(nu/2)) (math.gamma),
    against a Monte Carlo of b + sigma T (5 standard errors; nu >= 4, where Var|T| is finite and
    its estimate stable), and tending to the normal version as nu grows."""
    g = 2 * math.sqrt(nu) * math.gamma((nu + 1) / 2) / (math.sqrt(math.pi) * (nu - 1) * math.gamma(nu / 2))
    assert float(t_abs_mean(nu)) == pytest.approx(g, rel=1e-12)
    assert float(expected_abs_error(0.0, 1.7, nu)) == pytest.approx(1.7 * g, rel=1e-12)
    t = np.random.default_rng(2).standard_t(nu, size=400_000)
    for b in (0.0, 0.5, 1.0, 3.0, -10.0, 1e9):
        for s in (0.0, 1e-9, 0.4, 1.0):
            m = float(expected_abs_error(b, s, nu))
            if s == 0:
                assert m == abs(b)
                continue
            if abs(b) / s < 1e6:
                q = integrate.quad(lambda x: abs(b + s * x) * stats.t.pdf(x, nu), -np.inf, -b / s)[0] + \
                    integrate.quad(lambda x: abs(b + s * x) * stats.t.pdf(x, nu), -b / s, np.inf)[0]
                assert m == pytest.approx(q, rel=1e-7), (nu, b, s)
            else:
                assert m == pytest.approx(abs(b), rel=1e-12)
            if nu >= 4:
                x = np.abs(b + s * t)
                assert abs(m - x.mean()) <= 5 * x.std() / math.sqrt(len(t)) + 1e-12 * abs(b), (nu, b, s)
    assert float(expected_abs_error(1.0, 1.0, 1e7)) == pytest.approx(float(expected_abs_error(1.0, 1.0)), rel=1e-6)
    with pytest.raises(ValueError, match="nu"):
        expected_abs_error(1.0, 1.0, 1.0)


@pytest.mark.parametrize("nu", [1, 2, 3, 5, 15, 63])
def test_unbiased_abs_error(nu):
    """The estimator from s with s^2 ~ sigma^2 chi^2_nu / nu is unbiased for E|b + sigma Z|: its Monte
    Carlo mean over n = 400 000 draws of s is within 5 standard errors, at b / sigma from 0 to 5.
    Power: at b = 0 and nu <= 15 the normal plug-in m(b, s) (low by 1 - c4) and the Student-t
    plug-in (high by c4 E|T_nu| / sqrt(2/pi) - 1) are both more than 10 standard errors off."""
    rng = np.random.default_rng(100 + nu)
    sigma = 0.7
    s = sigma * np.sqrt(rng.chisquare(nu, size=400_000) / nu)
    for r in (0.0, 0.3, 1.0, 2.0, 5.0):
        b = r * sigma
        want = float(expected_abs_error(b, sigma))
        est = unbiased_abs_error(b, s, nu)
        se = est.std() / math.sqrt(len(s))
        assert abs(est.mean() - want) <= 5 * se + 1e-12, (nu, r, est.mean(), want)
        if r == 0 and nu <= 15:
            assert abs(expected_abs_error(b, s).mean() - want) > 10 * se
            if nu > 1:
                assert abs(expected_abs_error(b, s, nu).mean() - want) > 10 * se
    if nu == 1:
        np.testing.assert_array_equal(unbiased_abs_error(0.5, s[:100], 1), np.maximum(0.5, s[:100]))
    # exact corners
    assert float(unbiased_abs_error(2.0, 0.0, nu)) == 2.0 and float(unbiased_abs_error(0.0, 0.0, nu)) == 0.0
    assert float(unbiased_abs_error(-3.0, 0.1, nu)) == float(unbiased_abs_error(3.0, 0.1, nu))
    assert np.all(np.isfinite(unbiased_abs_error(np.array([0.0, 1e-300, 1e300]), np.array([1e-300, 1.0, 1.0]), nu)))


def test_unbiased_abs_error_limits():
    """nu -> oo: the folded-normal mean; nu = 1 + eps: max(|b|, s) (continuous in nu)."""
    b, s = np.array([0.0, 0.5, 1.0, 3.0]), np.full(4, 1.0)
    np.testing.assert_allclose(unbiased_abs_error(b, s, 1e7), expected_abs_error(b, s), rtol=1e-6)
    np.testing.assert_allclose(unbiased_abs_error(b, s, 1 + 1e-9), np.maximum(np.abs(b), s), rtol=1e-6)
    assert float(c4(3)) == pytest.approx(math.sqrt(2 / 3) * math.gamma(2) / math.gamma(1.5), rel=1e-12)
    with pytest.raises(ValueError, match="nu"):
        unbiased_abs_error(1.0, 1.0, 0.5)


def test_sigma_from_estimate():
    """s = noise / t equals sd(X_j) / sqrt(i) of the stored bias-corrected samples, tau = bias_spread / t,
    nu = i - 1; NaN before two passes."""
    sy = Synthetic(5, P=300)
    est0 = estimate(sy.prog, K2, 0.9)
    assert np.all(np.isnan(sigma_from_estimate(est0)[0]))
    Ls, DLs, R2s = [], [], []
    for _ in range(7):
        R2s.append(sy.prog.radii()[0].copy())
        Lj, DLj = sy.step()
        Ls.append(Lj), DLs.append(DLj)
    X = np.array(Ls) - H * np.array(R2s)[:, :, None] * np.array(DLs)
    est = estimate(sy.prog, K2, 0.8)
    s, tau, nu = sigma_from_estimate(est)
    assert nu == 6
    np.testing.assert_allclose(s[:, :3], X.std(axis=0, ddof=1) / math.sqrt(7), rtol=1e-6)
    np.testing.assert_allclose(tau, est.bias_spread / est.t_quantile, rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# the image: known answer
# ---------------------------------------------------------------------------------------------
T_IMAGES, P_IMAGE = 400, 500
CHECK = (2, 4, 16)


class Images:
    """T independent images of P pixels (one Synthetic of T * P pixels: pixels are independent),
    with a spread of |bias| / noise (0 to 8, median 0.43 at i = 16; 10 % of the pixels without bias)
    and of Laplacian noise (the bias estimate's per-pass sd 0.03-1.4 times the radiance's, 5-95 %),
    sigma_j ~ 1/R_j."""

    def __init__(self, seed=7):
        P = T_IMAGES * P_IMAGE
        rng = np.random.default_rng(seed)
        self.base = rng.uniform(0.05, 0.6, (P, 1))
        self.sy = Synthetic(seed + 4, P=P, sigma_l=self.base, sigma_d=rng.uniform(0.0, 300.0, P),
                            lap_range=(0.0, 300.0))
        self.sy.D[rng.uniform(size=P) < 0.1] = 0.0
        self.r2, self.var_u = [], np.zeros(P)

    def step(self):
        r2 = float(self.sy.prog.radii()[0][0])
        self.r2.append(r2)
        self.sy.sigma_l = self.base * math.sqrt(R1_SQ / r2)
        self.var_u += self.base[:, 0] ** 2 * (R1_SQ / r2) * LUMA2
        self.sy.step()

    def truth(self):
        """Per-pixel expected absolute error of the luminance after the passes so far."""
        i = len(self.r2)
        beta = H * (self.sy.D @ LUMA) * np.mean(self.r2)
        return expected_abs_error(beta, np.sqrt(self.var_u) / i)

    def image(self, t):
        return np.arange(t * P_IMAGE, (t + 1) * P_IMAGE)


@pytest.fixture(scope="module")
def images():
    im = Images()
    out = {}
    for j in range(1, max(CHECK) + 1):
        im.step()
        if j in CHECK:
            est = estimate(im.sy.prog, K2, 0.9)
            actual = np.abs(est.radiance[:, 3] - im.sy.L_true[:, 3])
            per_image = []
            for t in range(T_IMAGES):
                e = estimate(im.sy.prog.view(im.image(t)), K2, 0.9)
                per_image.append((mean_error_estimate(e, confidence=0.9),
                                  mean_error_estimate(e, relative=True, confidence=0.9) if j == 16 else None))
            out[j] = dict(est=est, actual=actual, truth=im.truth(), per_image=per_image)
    return im, out


def _variants(est):
    """The broken estimators the tests must reject (per pixel, luminance)."""
    s, tau, nu = sigma_from_estimate(est)
    b, s, tau = est.bias[:, 3], s[:, 3], tau[:, 3]
    sp = np.sqrt(np.maximum(s * s - 2 * tau * tau, 0.0))
    v = {"nu = oo (normal plug-in)": expected_abs_error(b, sp),
         "no bias": unbiased_abs_error(0 * b, sp, nu),
         "bias noise not deconvolved": unbiased_abs_error(b, s, nu)}
    if nu > 1:
        v["Student-t plug-in"] = expected_abs_error(b, sp, nu)
    return v


@pytest.mark.parametrize("i", CHECK)
def test_mean_error_value_known_answer(images, i):
    """Over all T * P = 200 000 pixels, ``value`` is within 1 % (3 % at i = 2) of the known expected
    mean error, and so is the actual mean error (a check of the fixture; its relative standard
    error is ~0.1 %). Measured: +1.8 / +0.2 / +0.1 % at i = 2 / 4 / 16. At i = 4 every broken
    variant misses by more than 3 %: measured nu = oo -4.3 %, Student-t +24 %, no bias -17 %,
    bias noise not deconvolved +5.1 %."""
    _, out = images
    d = out[i]
    truth = d["truth"].mean()
    me = mean_error_estimate(d["est"], confidence=0.9)
    tol = 0.03 if i == 2 else 0.01
    assert abs(d["actual"].mean() / truth - 1) < 0.01
    assert abs(me.value / truth - 1) < tol, (i, me.value, truth)
    assert me.pixels == T_IMAGES * P_IMAGE and me.passes == i and me.upper > me.value
    if i == 4:
        for name, v in _variants(d["est"]).items():
            assert abs(v.mean() / truth - 1) > 0.03, name


@pytest.mark.parametrize("i", CHECK)
def test_mean_error_upper_coverage(images, i):
    """Per image (500 pixels): upper >= actual mean error in 90 % of the T = 400 images, within the
    binomial 4 sigma (0.06); at i >= 4 also not above it (calibrated, not just conservative), and the
    z-scores (actual - value) / se have a standard deviation within 15 % of 1 (4 sigma of the sd of
    400 normal deviates is 14 %). Measured coverage 0.96 / 0.93 / 0.92. With se = 0 (no interval)
    the coverage is ~0.5, and with the nu = oo plug-in at i = 4 it falls far below 0.84: both fail."""
    im, out = images
    d = out[i]
    act = np.array([d["actual"][im.image(t)].mean() for t in range(T_IMAGES)])
    me = [p[0] for p in d["per_image"]]
    up, val, se = (np.array([getattr(m, k) for m in me]) for k in ("upper", "value", "se"))
    cov = (up >= act).mean()
    tol = binom_tol(0.9, T_IMAGES)
    assert cov >= 0.9 - tol, cov
    z = (act - val) / se
    if i >= 4:
        assert cov <= 0.9 + tol, cov
        assert abs(z.std() - 1) < 0.15, z.std()
    assert (val >= act).mean() < 0.9 - tol               # se = 0: the interval is needed
    if i == 4:
        plug = _variants(d["est"])["nu = oo (normal plug-in)"]
        up_plug = np.array([plug[im.image(t)].mean() for t in range(T_IMAGES)]) + stats.norm.ppf(0.9) * se
        assert (up_plug >= act).mean() < 0.9 - tol


def test_mean_error_relative(images):
    """Relative: each pixel's expected error over its (floored) radiance. The image mean is within 1 %
    of the known expected mean relative error (true radiance >= 1, so the floor is inactive) and
    upper covers the per-image actual mean relative error at 90 % (binomial 4 sigma)."""
    im, out = images
    d = out[16]
    L = im.sy.L_true[:, 3]
    truth = (d["truth"] / L).mean()
    me = mean_error_estimate(d["est"], relative=True, confidence=0.9)
    assert abs(me.value / truth - 1) < 0.01, (me.value, truth)
    act = np.array([(d["actual"] / L)[im.image(t)].mean() for t in range(T_IMAGES)])
    up = np.array([p[1].upper for p in d["per_image"]])
    assert abs((up >= act).mean() - 0.9) <= binom_tol(0.9, T_IMAGES)


def test_mean_error_sensor_and_arrays(images):
    """``pixels=`` (a sensor) gives what the estimate of just those pixels gives (absolute error),
    a mask and indices agree, the mapping input reproduces the ErrorEstimate input, and the
    result serialises."""
    im, out = images
    d = out[16]
    idx = im.image(3)
    a = mean_error_estimate(d["est"], pixels=idx)
    b = d["per_image"][3][0]
    assert a.value == pytest.approx(b.value, rel=1e-12) and a.upper == pytest.approx(b.upper, rel=1e-12)
    mask = np.zeros(len(d["actual"]), bool)
    mask[idx] = True
    assert mean_error_estimate(d["est"], pixels=mask).value == a.value
    e = estimate(im.sy.prog.view(idx), K2, 0.9)
    s, tau, _ = sigma_from_estimate(e)
    arr = {"passes": e.passes, "confidence": 0.9, "bias": e.bias[:, 3], "sigma": s[:, 3],
           "bias_sigma": tau[:, 3], "radiance": e.radiance[:, 3]}
    c = mean_error_estimate(arr)
    assert c.value == pytest.approx(b.value, rel=1e-9) and c.upper == pytest.approx(b.upper, rel=1e-9)
    c2 = mean_error_estimate({"passes": e.passes, "bias": e.bias, "noise": e.noise, "t_quantile": e.t_quantile,
                              "bias_spread": e.bias_spread, "radiance": e.radiance, "confidence": 0.9})
    assert c2.value == pytest.approx(b.value, rel=1e-9)
    assert set(json.loads(json.dumps(a.as_dict()))) >= {"value", "upper", "se", "confidence", "pixels"}
    # the largest channel is at least the luminance's on these pixels
    assert mean_error_estimate(e, channel="rgb").value > 0


def test_mean_error_edge_cases():
    sy = Synthetic(8, P=200)
    assert np.isnan(mean_error_estimate(estimate(sy.prog, K2)).value)
    sy.step()
    assert np.isnan(mean_error_estimate(estimate(sy.prog, K2)).upper)       # one pass: no variance
    sy.step()
    e = estimate(sy.prog, K2, 0.9)
    me = mean_error_estimate(e)
    assert isinstance(me, MeanError) and np.isfinite(me.value) and me.confidence == 0.9
    assert mean_error_estimate(e, confidence=0.99).upper > mean_error_estimate(e, confidence=0.6).upper
    e.covered[:] = False
    assert np.isnan(mean_error_estimate(e).value) and mean_error_estimate(e).pixels == 0
    for bad in (0.0, 1.0):
        with pytest.raises(ValueError, match="confidence"):
            mean_error_estimate(e, confidence=bad)
    with pytest.raises(ValueError, match="samples"):
        mean_error_estimate(e, samples="both")


def test_mean_error_blind_pixels():
    """Pixels no photon reached (estimate exactly 0): they add 0 to ``value`` and ``se`` whatever
    their (Laplacian) bias estimate and Poisson noise bound say, and ``upper`` gets their joint
    Poisson limit ``footprint max U / n`` (relative: each term at most 1, so at most n_blind / n).
    Fails if blind pixels' bias or Poisson bound leak into ``value`` (the former behaviour: the
    check against the estimate without them), or if the upper drops their limit."""
    rng = np.random.default_rng(5)
    P, nb = 1000, 250
    bias = rng.normal(0, 0.02, P)
    sigma = rng.uniform(0.05, 0.1, P)
    L = rng.uniform(0.5, 1.5, P)
    blind = np.zeros(P, bool)
    blind[:nb] = True
    L[blind] = 0.0                           # the estimate there is 0; noise = the Poisson bound U
    U = np.where(blind, rng.uniform(0.01, 0.02, P), 0.0)
    t = float(stats.t.ppf(0.95, 15))
    noise = np.where(blind, U, sigma * t)
    bias[blind] = 0.3                        # a Laplacian that reaches lit neighbours: no estimate here
    arr = {"passes": 16, "bias": bias, "noise": noise, "t_quantile": t, "radiance": L, "confidence": 0.9}
    old = mean_error_estimate(arr)
    me = mean_error_estimate(arr, blind=blind)
    lit = mean_error_estimate(arr, pixels=np.flatnonzero(~blind))
    assert me.blind == nb and me.pixels == P
    assert me.value == pytest.approx(lit.value * (P - nb) / P, rel=1e-12)
    assert me.se == pytest.approx(lit.se * (P - nb) / P, rel=1e-12)
    z = float(stats.norm.ppf(0.9))
    assert me.blind_upper == pytest.approx(U.max() / P, rel=1e-12)
    assert me.upper == pytest.approx(me.value + z * me.se + U.max() / P, rel=1e-12)
    assert old.value > me.value + 0.2 * nb / P                      # the bias 0.3 was counted before
    fp = mean_error_estimate(arr, blind=blind, footprint=9.0)
    assert fp.blind_upper == pytest.approx(9.0 * U.max() / P, rel=1e-12)
    # relative: blind pixels divide by the floor (1e-3 of the mean), each term capped at 1
    rel = mean_error_estimate(arr, relative=True, blind=blind, footprint=1e6)
    assert rel.blind_upper == pytest.approx(nb / P, rel=1e-12)
    assert mean_error_estimate(arr, relative=True).value > 5 * rel.value     # U / floor ~ 15 each before
    assert json.loads(json.dumps(me.as_dict()))["blind"] == nb


def test_mean_error_flagged_pixels_count_at_their_bound():
    """Flagged pixels (bias model not trusted) keep their estimate in ``value`` but count at their
    bound |B| + E in ``upper`` (where larger): ``flagged_upper = sum (bound - m_hat)+ / n``, relative
    alike; no flag, no change. Fails if the allowance is dropped or leaks into ``value``."""
    rng = np.random.default_rng(7)
    P = 2000
    t = float(stats.t.ppf(0.95, 15))
    arr = {"passes": 16, "bias": rng.normal(0, 0.02, P), "noise": rng.uniform(0.05, 0.1, P) * t, "t_quantile": t,
           "radiance": rng.uniform(0.5, 1.5, P), "confidence": 0.9}
    fl = np.zeros(P, bool)
    fl[::20] = True
    base = mean_error_estimate(arr, keep_per_pixel=True)
    me = mean_error_estimate(arr, flagged=fl)
    assert me.value == base.value and me.se == base.se and me.flagged == fl.sum()
    bound = np.abs(arr["bias"]) + arr["noise"]
    gap = np.maximum(bound[fl] - base.per_pixel[fl], 0).sum() / P
    assert gap > 0 and me.flagged_upper == pytest.approx(gap, rel=1e-12)
    assert me.upper == pytest.approx(base.upper + gap, rel=1e-12)
    rel = mean_error_estimate(arr, relative=True, flagged=fl)
    assert rel.upper > mean_error_estimate(arr, relative=True).upper
    assert mean_error_estimate(arr, flagged=np.zeros(P, bool)).upper == base.upper


@pytest.mark.parametrize("pixel_sampling, adaptive", [("independent", False), ("sobol", False), ("sobol", True)])
def test_mean_error_flagged_on_the_cornell_box(device, pixel_sampling, adaptive):
    """cornell-diffuse at 64x48, 48 passes of 50k photons, seed 6, against the shipped Mitsuba
    reference. Without the adaptive radius: with independent pixel samples its 4 % flagged pixels
    (edges, light leaks) carry an error the bias model misses, and the actual mean relative error is
    above ``upper`` without the flagged allowance (measured actual / upper 1.038) and below it with
    (0.971). With the Sobol pixel samples the edges' pixel-sampling error is much smaller and the
    actual error is below ``upper`` already without the allowance (measured 0.937; with it 0.881).
    With the adaptive radius (the default, ``auto``) the actual error is lower (0.0504 against
    0.0562) and the bound more conservative, by design: the rule raises |B|/E, and |B| + E covers
    more as it grows (docs/validation.md section 10): measured upper / actual 1.18 with the
    allowance, so its "not useless" limit is 1.25 instead of 1.15."""
    from ppm_cl.outputs import blind_pixels
    from ppm_cl.render import Renderer
    from ppm_cl.validation import references

    res = (64, 48)
    scene = Path(__file__).resolve().parents[1] / "scenes" / "cornell-diffuse.toml"
    L, _, _ = references.load_reference(references.shipped_reference(scene, res), scene, res)
    r = Renderer("scenes/cornell-diffuse.toml", device=device, passes=48, photons_per_pass=50_000, resolution=res,
                 seed=6, photon_slots=16, pixel_sampling=pixel_sampling, adaptive_radius=adaptive, **PHOTON_DIRECT)
    for _ in range(48):
        rec = r.step()
    est = r.estimate(luminance_only=True)
    cov = est.covered
    d, Lc = np.abs(est.radiance[:, -1] - L)[cov], np.abs(L[cov])
    actual = float((d / np.maximum(Lc, 1e-3 * Lc.mean())).mean())
    without = mean_error_estimate(est, relative=True, blind=blind_pixels(r))
    with_ = mean_error_estimate(est, relative=True, blind=blind_pixels(r), flagged=est.flagged())
    if pixel_sampling == "independent":
        assert actual > without.upper and actual < with_.upper, (actual, without.upper, with_.upper)
    else:
        assert actual < without.upper < with_.upper, (actual, without.upper, with_.upper)
    assert with_.upper < (1.25 if adaptive else 1.15) * actual    # conservative, not useless
    assert rec["mean_error"]["flagged"] > 0                   # the log record uses them too


def test_mean_error_blind_pixels_on_a_render(device):
    """fail-tiny-light, 64 passes of 50k photons at 64x48 (seed 1): 19 % of the covered pixels are in
    true shadow (no photon ever). The estimated mean relative error, with the blind pixels as such,
    is the actual one against the closed form within 5 % (measured 0.0457 vs 0.0458); treated as
    ordinary pixels their Poisson bound over the 1e-3 floor made it 3x too large (measured 0.138)."""
    from ppm_cl.outputs import blind_pixels
    from ppm_cl.render import Renderer
    from ppm_cl.scene.format import load_scene
    from ppm_cl.validation import closed_form

    res = (64, 48)
    L = closed_form.reference_luminance(load_scene("scenes/fail-tiny-light.toml", resolution=res), *res, "sppm")
    r = Renderer("scenes/fail-tiny-light.toml", device=device, passes=64, photons_per_pass=50_000,
                 resolution=res, seed=1, **PHOTON_DIRECT)
    for _ in range(64):
        rec = r.step()
    est = r.estimate(luminance_only=True)
    cov, bl = est.covered, blind_pixels(r)
    assert 0.1 < bl[cov].mean() < 0.3
    d, Lc = np.abs(est.radiance[:, -1] - L)[cov], np.abs(L[cov])
    actual = float((d / np.maximum(Lc, 1e-3 * Lc.mean())).mean())
    me = mean_error_estimate(est, relative=True, blind=bl)
    assert me.value == pytest.approx(actual, rel=0.05)
    assert mean_error_estimate(est, relative=True).value > 2 * actual
    assert rec["mean_error"]["blind"] == int(bl.sum())         # the log record uses them too


def test_mean_error_dark_pixels_with_shadow_rays(device):
    """point-plane with ``direct_light = "rays"`` stores no photon at all (every photon's first hit
    comes straight from the light and nothing else is hit), so every pixel is dark: its per-pixel
    noise bound is the Poisson limit on the photon light it has not seen, tens of times the actual
    error. The mean-error target counts the dark pixels by the spread of their direct light plus
    the photon parts' joint Poisson limit (``ErrorEstimate.dark_noise``, ``poisson``): at 16 passes
    of 20k photons (64x64, seed 1) measured actual 0.00004, value 0.0025, upper 0.0026 (relative);
    without the dark rows (the per-pixel Poisson bounds) 0.05. Fails if dark pixels count at their
    per-pixel bound again, or if their direct light's spread is dropped (value 0), or if the joint
    limit leaves ``upper``."""
    from ppm_cl.outputs import blind_pixels
    from ppm_cl.render import Renderer
    from ppm_cl.scene.format import load_scene
    from ppm_cl.validation import closed_form

    res = (64, 64)
    L = closed_form.reference_luminance(load_scene("scenes/point-plane.toml", resolution=res), *res, "sppm")
    r = Renderer("scenes/point-plane.toml", device=device, passes=16, photons_per_pass=20_000, resolution=res,
                 seed=1, direct_light="rays")
    for _ in range(16):
        rec = r.step()
    est = r.estimate(luminance_only=True)
    cov, bl = est.covered, blind_pixels(r)
    assert bl[cov].all() and np.array_equal(est.dark, bl)
    d, Lc = np.abs(est.radiance[:, -1] - L)[cov], np.abs(L[cov])
    actual = float((d / np.maximum(Lc, 1e-3 * Lc.mean())).mean())
    me = mean_error_estimate(est, relative=True, blind=bl)
    per_pixel = mean_error_estimate(est, relative=True)
    assert actual < me.value < me.upper < 0.01, (actual, me.value, me.upper)
    assert per_pixel.value > 10 * me.upper
    assert me.blind_upper > 0 and me.upper >= me.value + me.blind_upper
    # the per-pixel bound stays true: the sample noise plus the Poisson limit
    assert np.allclose(est.noise[bl, 0], est.dark_noise[:, 0] + est.poisson)
    assert np.all(np.abs(est.radiance[cov, -1] - L[cov]) <= est.bound[cov, -1])
    assert rec["mean_error"]["blind"] == int(bl.sum())


# ---------------------------------------------------------------------------------------------
# the schedule and the stop predictor
# ---------------------------------------------------------------------------------------------
def test_schedule_sums():
    """The closed forms equal the direct sums of progressive.schedule_factor (relative 1e-10)."""
    for alpha in (2 / 3, 0.5, 0.9):
        f = np.array([schedule_factor(j, alpha) for j in range(1, 401)])
        i = np.arange(1, 401)
        F, G = schedule_sums(i, alpha)
        np.testing.assert_allclose(F, np.cumsum(f) / i, rtol=1e-10)
        np.testing.assert_allclose(G, np.cumsum(1 / f) / i ** 2, rtol=1e-10)
    F, G = schedule_sums(np.array([1e3, 1e6]), 2 / 3)
    assert np.all(np.isfinite(F)) and np.all(np.isfinite(G))
    # i^(-1/3) and i^(-2/3) asymptotically
    assert F[1] / F[0] == pytest.approx(1e-1, rel=1e-2) and G[1] / G[0] == pytest.approx(1e-2, rel=1e-2)


N_RUN, P_RUN = 400, 4000


@pytest.fixture(scope="module")
def run_records():
    """A 400-pass 'render' of 4000 pixels (luminance statistics, sigma_j ~ 1/R_j), logged as the run
    loop logs it: pass, photons, time (0.5 s a pass with jitter), error / bias / noise summaries and
    mean_error; plus the known amplitudes A = mean |1/2 k2 R_1^2 DeltaL|, C = mean sigma_1."""
    rng = np.random.default_rng(3)
    base = rng.uniform(0.05, 0.6, (P_RUN, 1))
    sy = Synthetic(12, P=P_RUN, sigma_l=base, lap_range=(0.0, 300.0))
    recs = []
    for j in range(1, N_RUN + 1):
        sy.sigma_l = base * math.sqrt(R1_SQ / float(sy.prog.radii()[0][0]))
        sy.step()
        est = estimate(sy.prog.view(luminance_only=True), K2, 0.9)
        recs.append({"pass": j, "photons": 100_000 * j, "time": 0.5 * j + 0.01 * rng.normal(),
                     "error": est.summary("bound"), "bias": est.summary("bias"), "noise": est.summary("noise"),
                     "mean_error": mean_error_estimate(est).as_dict()})
    A = float(np.abs(H * R1_SQ * (sy.D @ LUMA)).mean())
    C = float((base[:, 0] * math.sqrt(LUMA2)).mean())
    return recs, A, C


def _series(target, metric):
    return (lambda r: r["error"][metric]) if target == "bound" else (lambda r: r["mean_error"]["upper"])


def _loglog(recs, thr, ser):
    """What render.py did: a line through log(error) against log(photons) over the later half."""
    pts = recs[len(recs) // 2:]
    x, y = np.log([r["photons"] for r in pts]), np.log([ser(r) for r in pts])
    slope, icept = np.polyfit(x, y, 1)
    return math.exp((math.log(thr) - icept) / slope) / 100_000


CASES = [("bound", "mean"), ("bound", "p95"), ("mean-error", "mean")]


@pytest.mark.parametrize("target,metric", CASES)
@pytest.mark.parametrize("at", [200, 360])
def test_predictor_on_a_run(run_records, target, metric, at):
    """The threshold is the logged target at pass ``at``; the truth is the first pass the logged
    series reaches it. After 20 % of that (and after 10 %) the prediction is within +-10 % (measured
    after 20 %: mean bound +0.5 / 0.0 %, p95 bound -5 / -4.4 %, mean error -1.5 / -1.4 %), the interval
    is ordered and contains the prediction, and the fitted amplitudes are the known A, C within 2 %.
    Power: for the mean bound after 10 % a log-log line is off by more than 10 % (measured -20 / -14 %)."""
    recs, A, C = run_records
    ser = _series(target, metric)
    thr = ser(recs[at - 1])
    truth = next(r["pass"] for r in recs if ser(r) <= thr)
    for frac in (0.1, 0.2):
        k = int(frac * truth)
        p = StopPredictor(thr, target, metric, confidence=0.9).predict(recs[:k])
        assert p.ok and p.reason == "ok" and p.now_pass == k
        assert abs(p.passes / truth - 1) <= 0.10, (frac, p.passes, truth)
        assert p.passes_low <= p.passes <= p.passes_high
        if metric == "mean":
            assert p.amplitudes["A"] == pytest.approx(A, rel=0.02) and p.amplitudes["C"] == pytest.approx(C, rel=0.02)
        if target == "bound" and metric == "mean" and frac == 0.1:
            assert abs(_loglog(recs[:k], thr, ser) / truth - 1) > 0.10
        # time and photons at the measured rate (0.5 s a pass with a 0.01 s jitter: the rate over the
        # later half of >= 10 passes has a relative sd <= 0.3 %; we allow 2 %), 100 000 photons a pass
        assert p.remaining_seconds == pytest.approx(0.5 * (p.passes - k), rel=0.02)
        assert p.seconds == pytest.approx(p.now_seconds + p.remaining_seconds)
        assert p.now_seconds == recs[k - 1]["time"] and p.photons == 100_000 * p.passes


def _model_records(n, A, C, alpha=2 / 3, confidence=0.9, noise=0.0, seed=0, time_per_pass=2.0):
    """Records from the predictor's own model (mean bound): bias A F_i, noise C t c4 sqrt(G_i)."""
    rng = np.random.default_rng(seed)
    i = np.arange(2, n + 1, dtype=float)
    F, G = schedule_sums(i, alpha)
    tq = stats.t.ppf(1 - (1 - confidence) / 2, i - 1)
    b = A * F * (1 + noise * rng.normal(size=i.size))
    nz = C * np.sqrt(G) * tq * c4(i - 1) * (1 + noise * rng.normal(size=i.size))
    return [{"pass": int(j), "photons": 1000 * int(j), "time": time_per_pass * j,
             "error": {"mean": float(x + y)}, "bias": {"mean": float(x)}, "noise": {"mean": float(y)}}
            for j, x, y in zip(i, b, nz)]


def test_predictor_exact_model():
    """On noise-free records of its own model the predictor recovers A and C to 1e-6 and the
    crossing pass exactly (brute force over the model); the interval is then the residual floor's
    (1 %, z = 1.645: about +-5 % in passes) and contains it."""
    A, C = 0.05, 0.2
    recs = _model_records(60, A, C)
    thr = 0.4 * recs[-1]["error"]["mean"]
    p = StopPredictor(thr, "bound", "mean", 0.9).predict(recs)
    assert p.amplitudes["A"] == pytest.approx(A, rel=1e-6) and p.amplitudes["C"] == pytest.approx(C, rel=1e-6)
    full = _model_records(20_000, A, C)
    truth = next(r["pass"] for r in full if r["error"]["mean"] <= thr)
    assert p.passes == truth
    assert p.passes_low < truth < p.passes_high and p.passes_high / p.passes_low < 1.15
    assert p.seconds == pytest.approx(2.0 * truth) and p.seconds_per_pass == pytest.approx(2.0)
    assert "stop ~ pass" in p.describe() and json.dumps(p.as_dict())


def test_predictor_pixel_sampling_noise():
    """Records whose noise has a pixel-sampling part (the jittered eye ray over an emitter edge or a
    sub-pixel texture: a per-pass variance that does not grow as R_j shrinks, so its mean's sd falls
    as 1/sqrt(i); measured on cornell-diffuse and fail-stripes, where the logged noise falls as
    i^-0.42..-0.47 instead of sqrt(G_i)'s i^-0.34): noise ``(C sqrt(G_i) + D / sqrt(i)) t c4``. After
    50 % of the passes the predictor with the D term is within 3 % and recovers D to 2 %; without it
    (``pixel_noise=False``, the former model) it is more than 10 % late. On records without such noise
    (``_model_records``) the D term stays 0 (test_predictor_exact_model)."""
    A, C, D = 0.01, 0.05, 0.4
    i = np.arange(2, 4001, dtype=float)
    F, G = schedule_sums(i)
    tc = stats.t.ppf(0.95, i - 1) * c4(i - 1)
    b, nz = A * F, (C * np.sqrt(G) + D / np.sqrt(i)) * tc
    recs = [{"pass": int(j), "photons": int(j), "time": float(j), "error": {"mean": float(x + y)},
             "bias": {"mean": float(x)}, "noise": {"mean": float(y)}} for j, x, y in zip(i, b, nz)]
    thr = recs[400 - 2]["error"]["mean"]
    truth = next(r["pass"] for r in recs if r["error"]["mean"] <= thr)
    k = truth // 2
    p = StopPredictor(thr, "bound", "mean").predict(recs[:k - 1])
    assert p.ok and abs(p.passes / truth - 1) <= 0.03, (p.passes, truth)
    assert p.amplitudes["D"] == pytest.approx(D, rel=0.02)
    old = StopPredictor(thr, "bound", "mean", pixel_noise=False).predict(recs[:k - 1])
    assert old.passes / truth - 1 > 0.10, (old.passes, truth)
    assert StopPredictor(thr, "bound", "mean").predict(_model_records(60, A, C)).amplitudes["D"] < 1e-6


def test_predictor_refuses_and_explains():
    """None (with a reason), never a wrong number: too few records, records without estimates or
    with NaN, zero amplitudes, a threshold out of reach; and 'met' once the target is reached."""
    recs = _model_records(40, 0.05, 0.2)
    sp = StopPredictor(0.01, "bound", "mean")
    p = sp.predict(recs[:2])
    assert not p.ok and p.passes is None and "too few" in p.reason
    junk = [{"pass": 1, "photons": 1, "time": 0.1}] + \
           [{**r, "error": {"mean": float("nan")}} for r in recs[:10]] + [{"pass": 3}]
    assert "too few" in sp.predict(junk).reason
    zeros = [{**r, "bias": {"mean": 0.0}, "noise": {"mean": 0.0}} for r in recs]
    p = sp.predict(zeros)
    assert not p.ok and "degenerate" in p.reason
    nobias = _model_records(40, 0.0, 0.2)            # no bias at all: the noise alone predicts
    p = StopPredictor(0.5 * nobias[-1]["error"]["mean"], "bound", "mean").predict(nobias)
    assert p.ok and p.amplitudes["A"] == 0.0 and p.amplitudes["C"] == pytest.approx(0.2, rel=1e-6)
    p = StopPredictor(1e-9, "bound", "mean", max_passes=10_000).predict(recs)
    assert not p.ok and "not within" in p.reason
    p = StopPredictor(recs[-5]["error"]["mean"], "bound", "mean").predict(recs)
    assert p.ok and p.passes == recs[-1]["pass"] and p.reason.startswith("met")
    # the incremental interface agrees with the batch one
    sp2 = StopPredictor(0.01, "bound", "mean")
    for r in recs:
        last = sp2.update(r)
    assert last.passes == sp2.predict(recs).passes
    for kw in ({"target": "rmse"}, {"threshold": 0.0}, {"confidence": 1.0}, {"alpha": 1.0},
               {"target": "mean-error", "metric": "p95"}):
        args = {"threshold": 0.1, **kw}
        with pytest.raises(ValueError):
            StopPredictor(**args)
    assert TARGETS == ("bound", "mean-error")


@pytest.mark.parametrize("spacing", [0.0, 0.01, 0.05, 0.1, 0.25, 1.0])
def test_record_schedule_bounds_the_overshoot(spacing):
    """RecordSchedule: every pass up to 2/f is recorded, and from any pass i the first recorded
    pass at or after it is less than f i passes later (for every i up to 20 000), so a target met
    at pass i stops the render by pass (1 + f) i. The schedule is a function of the pass alone
    (asked in any order, it answers the same), and the counts are those the docs give."""
    from ppm_cl.termination import RecordSchedule
    n = 20_000
    seq = RecordSchedule(spacing)
    due = np.array([seq.due(j) for j in range(1, n + 1)])
    assert due[0]
    if spacing == 0:
        assert due.all()
        return
    assert due[:math.ceil(2 / spacing) - 1].all()                 # every pass below 2/f (gap 1)
    rec = np.flatnonzero(due) + 1
    i = np.arange(1, rec[-1] + 1)
    nxt = rec[np.searchsorted(rec, i)]                            # the first recorded pass >= i
    late = nxt - i
    assert np.all((late == 0) | (late < spacing * i)), int(i[np.argmax(late - spacing * i)])
    other = RecordSchedule(spacing)
    for j in np.random.default_rng(1).integers(1, n, 300):
        assert other.due(int(j)) == bool(due[j - 1])
    assert other.first_at_or_after(int(rec[5]) + 1) == int(rec[6])
    counts = {0.05: (51, 110), 0.25: (18, 30)}
    if spacing in counts:
        assert (int(due[:64].sum()), int(due[:1000].sum())) == counts[spacing]


def test_record_schedule_refuses_a_bad_spacing():
    from ppm_cl.termination import RecordSchedule
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError):
            RecordSchedule(bad)
