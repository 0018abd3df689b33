"""Tests of ppm_cl.estimate: coverage of the error bound on synthetic data with a known truth, the
Student-t quantile, the NaN rules, the image aggregates and the flag.

The synthetic data go through the real code path: a ProgressiveState driven by Progressive.update
with weight/flux/lap arrays chosen so that the per-pass estimates come out as wanted,

    L_j  = W flux / R_j^2 + direct = L + 1/2 k2 R_j^2 DeltaL + sigma_L eps_j      (eps_j ~ N(0, 1))
    DL_j = W lap / R_lap,j^4      = DeltaL + sigma_D eta_j                       (eta_j ~ N(0, 1))

(the photons' flux carries 1/N_e already, progressive.py), i.e. exactly the model the bound
assumes: per-pass bias 1/2 k2 R_j^2 DeltaL (Silverman) with the pppm radii, independent Gaussian
noise. Each of P = 20000 pixels is an independent trial, with its own L and DeltaL.

Coverage tolerance: the fraction of the n = 20000 trials whose true L lies in
[L_i - B_i - E_i, L_i - B_i + E_i] is binomial; we allow 4 standard deviations,
4 sqrt(p (1 - p) / n) (0.0085 at p = 0.9), a false-failure probability of 6e-5 per check and
< 4e-3 over the 48 checks of test_coverage (all seeded, so deterministic). With sigma_D small
(hR_1^2 sigma_D = 0.1 sigma_L) the samples are i.i.d. Gaussian to within 1 % of their variance, so
the t interval's coverage is exact to well inside that tolerance.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from ppm_cl.constants import LUMINANCE_WEIGHTS
from ppm_cl.estimate import CHANNELS, METRICS, SAMPLES, estimate
from ppm_cl.progressive import Progressive, ProgressiveState, schedule_factor, with_luminance
from ppm_cl.smoothing import KERNELS

K2 = KERNELS["biweight"].k2
H = 0.5 * K2
P = 20000
CONFIDENCES = (0.5, 0.9, 0.95, 0.99)
CHECK_AT = (4, 16, 64)
R1_SQ, RL1_SQ = 0.01, 0.04


def binom_tol(p, n, sigmas=4.0):
    return sigmas * np.sqrt(p * (1 - p) / n)


class Synthetic:
    """Pixels with a known L (RGB) and DeltaL, fed pass by pass through Progressive.update."""

    def __init__(self, seed, P=P, sigma_l=0.3, sigma_d=48.0, lap_range=(200.0, 600.0), schedule="pppm"):
        self.rng = np.random.default_rng(seed)
        rng = self.rng
        self.P, self.sigma_l = P, sigma_l
        self.sigma_d = np.broadcast_to(np.asarray(sigma_d, float), (P,)).copy()
        self.L = rng.uniform(1.0, 3.0, (P, 3))
        self.D = rng.uniform(*lap_range, (P, 3)) * rng.choice([-1.0, 1.0], (P, 3))
        self.W = rng.uniform(0.5, 1.0, (P, 3))           # the eye weight, constant per pixel
        self.direct = rng.uniform(0.0, 0.2, (P, 3)) * (rng.uniform(size=(P, 1)) < 0.5)
        self.state = ProgressiveState.new(np.full(P, R1_SQ), np.full(P, RL1_SQ))
        self.prog = Progressive(self.state, schedule, 2 / 3, 0.8)

    @property
    def L_true(self):
        return with_luminance(self.L)

    def step(self):
        rng, P = self.rng, self.P
        r2, rl2 = self.prog.radii()
        Lj = self.L + H * r2[:, None] * self.D + self.sigma_l * rng.normal(size=(P, 3))
        DLj = self.D + self.sigma_d[:, None] * rng.normal(size=(P, 3))
        flux = (Lj - self.direct) * r2[:, None] / self.W
        lap = DLj * (rl2 * rl2)[:, None] / self.W
        self.prog.update(self.W, np.ones(P, bool), self.direct, flux, np.full(P, 50.0), lap, 100000)
        return Lj, DLj


@pytest.fixture(scope="module")
def coverage_runs():
    """For both sample formulations, the estimates at passes 4, 16, 64 (same data for both)."""
    sy = Synthetic(2024)
    out = {}
    for j in range(1, max(CHECK_AT) + 1):
        sy.step()
        if j in CHECK_AT:
            for samples in SAMPLES:
                for c in CONFIDENCES:
                    out[(samples, j, c)] = estimate(sy.prog, K2, c, samples)
    return sy, out


@pytest.mark.parametrize("samples", SAMPLES)
def test_coverage(coverage_runs, samples):
    sy, out = coverage_runs
    L = sy.L_true
    for i in CHECK_AT:
        for c in CONFIDENCES:
            e = out[(samples, i, c)]
            assert e.passes == i
            inside = np.abs(e.radiance - e.bias - L) <= e.noise
            for ch in (3, 0):   # luminance and red
                cov = inside[:, ch].mean()
                assert abs(cov - c) <= binom_tol(c, P), f"{samples} i={i} conf={c} ch={ch}: coverage {cov:.4f}"
            # the bound |B| + E covers |L_i - L| at least as often (it is wider than the centred interval)
            assert (np.abs(e.radiance - L)[:, 3] <= e.bound[:, 3]).mean() >= c - binom_tol(c, P)


def test_coverage_needs_the_bias(coverage_runs):
    """The test has power: the bias is large against the noise, so the uncorrected interval
    L_i +- E_i misses far more often, and so would a bias of the wrong sign or size."""
    sy, out = coverage_runs
    L = sy.L_true
    for i in (16, 64):
        e = out[("paired", i, 0.9)]
        assert (np.abs(e.radiance - L)[:, 3] <= e.noise[:, 3]).mean() < 0.9 - 0.2
        assert (np.abs(e.radiance + e.bias - L)[:, 3] <= e.noise[:, 3]).mean() < 0.9 - 0.2
        assert (np.abs(e.radiance - 0.5 * e.bias - L)[:, 3] <= e.noise[:, 3]).mean() < 0.9 - 0.05


def test_bias_and_laplacian_values(coverage_runs):
    """DL_i is the mean of the DL_j: z = (DL_i - DeltaL) / (sigma_D / sqrt(i)) is standard normal, and
    we require max |z| < 6 over the 3 x 20000 x 4 deviates (false-failure probability 5e-4).
    B_i = 1/2 k2 DL_i mean(R_j^2) (pooled) on the pppm radii R_1^2 prod (k + alpha)/(k + 1)."""
    sy, out = coverage_runs
    D = with_luminance(sy.D)
    sd_lum = sy.sigma_d[0] * np.sqrt((np.array(LUMINANCE_WEIGHTS) ** 2).sum())
    for i in CHECK_AT:
        e = out[("pooled", i, 0.9)]
        z = (e.laplacian - D) / (np.array([1.0, 1.0, 1.0, sd_lum / sy.sigma_d[0]]) * sy.sigma_d[0] / np.sqrt(i))
        assert np.abs(z).max() < 6.0
        if i == max(CHECK_AT):
            rbar = sy.state.s_r2 / i
            want = R1_SQ * np.mean([schedule_factor(j, 2 / 3) for j in range(1, i + 1)])
            np.testing.assert_allclose(rbar, want, rtol=1e-12)
            np.testing.assert_allclose(e.bias, H * e.laplacian * rbar[:, None], rtol=1e-12)


def test_t_quantile_uses_i_minus_1(coverage_runs):
    """nu = i - 1. At i = 4 the seed's nu = i would give t(4) = 2.132 instead of t(3) = 2.353 at 90 %,
    a coverage of 0.877 that test_coverage's 4-sigma band (+-0.0085) rejects."""
    _, out = coverage_runs
    for (samples, i, c), e in out.items():
        assert e.t_quantile == pytest.approx(stats.t.ppf(1 - (1 - c) / 2, i - 1), rel=1e-12)
    assert stats.t.cdf(stats.t.ppf(0.95, 4), 3) * 2 - 1 < 0.9 - binom_tol(0.9, P)


def test_noise_from_running_sums_matches_direct_samples():
    """E_i from the running sums equals t * sd(X_j)/sqrt(i) computed from the stored per-pass samples."""
    sy = Synthetic(5, P=300)
    Ls, DLs, R2s = [], [], []
    for j in range(1, 11):
        r2 = sy.prog.radii()[0].copy()
        Lj, DLj = sy.step()
        Ls.append(with_luminance(Lj)), DLs.append(with_luminance(DLj)), R2s.append(r2)
    Ls, DLs, R2s = np.array(Ls), np.array(DLs), np.array(R2s)[:, :, None]
    i = len(Ls)
    tq = stats.t.ppf(0.95, i - 1)
    e = estimate(sy.prog, K2, 0.9, "paired")
    X = Ls - H * R2s * DLs
    np.testing.assert_allclose(e.noise, tq * X.std(axis=0, ddof=1) / np.sqrt(i), rtol=1e-6)
    np.testing.assert_allclose(e.radiance - e.bias, X.mean(axis=0), rtol=1e-9, atol=1e-12)
    e = estimate(sy.prog, K2, 0.9, "pooled")
    X = Ls - H * R2s * DLs.mean(axis=0)
    np.testing.assert_allclose(e.noise, tq * X.std(axis=0, ddof=1) / np.sqrt(i), rtol=1e-6)
    np.testing.assert_allclose(e.radiance - e.bias, X.mean(axis=0), rtol=1e-9, atol=1e-12)
    sd = DLs.std(axis=0, ddof=1)
    np.testing.assert_allclose(e.bias_spread, H * R2s.mean(axis=0) * tq * sd / np.sqrt(i), rtol=1e-6)


def test_heavy_laplacian_noise():
    """When the Laplacian samples are very noisy, the pooled samples (one DL_i for all passes) ignore
    the bias estimate's own noise and under-cover badly; the paired samples (each pass corrected by
    its own DL_j) carry it and stay near nominal. Only 'near': the per-pass variances now differ
    with R_j^4, so the t interval is approximate; we allow 0.015 at 90 % (measured +0.003..+0.006)."""
    sy = Synthetic(99, P=10000, sigma_d=2000.0)
    for j in range(1, 17):
        sy.step()
    L = sy.L_true
    cov = {s: (np.abs((e := estimate(sy.prog, K2, 0.9, s)).radiance - e.bias - L)[:, 3] <= e.noise[:, 3]).mean()
           for s in SAMPLES}
    assert abs(cov["paired"] - 0.9) < 0.015
    assert cov["pooled"] < 0.9 - 0.2


def test_nan_before_two_passes():
    sy = Synthetic(1, P=100)
    e0 = estimate(sy.prog, K2)
    assert e0.passes == 0 and np.isnan(e0.t_quantile)
    for a in (e0.laplacian, e0.bias, e0.noise, e0.bound, e0.bias_spread):
        assert np.all(np.isnan(a))
    assert not e0.covered.any()
    assert all(np.isnan(v) for v in e0.summary().values())
    sy.step()
    for samples in SAMPLES:
        e1 = estimate(sy.prog, K2, 0.9, samples)
        assert e1.passes == 1 and np.isnan(e1.t_quantile)
        assert np.all(np.isfinite(e1.laplacian)) and np.all(np.isfinite(e1.bias))
        for a in (e1.noise, e1.bound, e1.bias_spread):
            assert np.all(np.isnan(a))
        assert e1.covered.all()
        assert all(np.isnan(v) for v in e1.summary().values())
    sy.step()
    e2 = estimate(sy.prog, K2)
    assert np.all(np.isfinite(e2.bound)) and np.isfinite(e2.t_quantile)
    assert all(np.isfinite(v) for v in e2.summary().values())


def test_validation():
    sy = Synthetic(1, P=10)
    sy.step()
    for c in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="confidence"):
            estimate(sy.prog, K2, c)
    with pytest.raises(ValueError, match="samples"):
        estimate(sy.prog, K2, 0.9, "both")


def _aggregate_case():
    sy = Synthetic(3, P=400)
    for _ in range(6):
        sy.step()
    # some pixels never had a diffuse hitpoint (not covered), some are black
    st = sy.state
    st.n_valid[:40] = 0
    for name in ("s_l", "s_ll", "s_rl"):
        getattr(st, name)[40:60] = 0.0
    return sy, estimate(sy.prog, K2, 0.9)


@pytest.mark.parametrize("which", ["bound", "noise", "bias"])
def test_aggregates(which):
    sy, e = _aggregate_case()
    a = np.abs(getattr(e, which))
    cov = e.covered
    assert cov.sum() == 360
    lum = a[:, 3]
    k = np.argmax(a[:, :3], axis=1)
    rgb = a[np.arange(len(a)), k]
    Lrgb = np.abs(e.radiance[np.arange(len(a)), k])
    floor = 1e-3 * np.abs(e.radiance[cov, 3]).mean()
    assert np.abs(e.radiance[40:60]).max() == 0 and floor > 0
    want = {
        ("luminance", False): lum,
        ("rgb", False): rgb,
        ("luminance", True): lum / np.maximum(np.abs(e.radiance[:, 3]), floor),
        ("rgb", True): rgb / np.maximum(Lrgb, floor),
    }
    np.testing.assert_allclose(rgb, a[:, :3].max(axis=1))
    for (ch, rel), v in want.items():
        np.testing.assert_allclose(e.per_pixel(which, ch, rel), v, rtol=1e-12)
        s = e.summary(which, ch, rel)
        assert set(s) == set(METRICS)
        vc = v[cov]
        assert s["mean"] == pytest.approx(vc.mean(), rel=1e-12)
        assert s["median"] == pytest.approx(np.median(vc), rel=1e-12)
        assert s["p95"] == pytest.approx(np.percentile(vc, 95), rel=1e-12)
        assert s["max"] == pytest.approx(vc.max(), rel=1e-12)
    # black covered pixels divide by the floor, not by zero
    rel = e.per_pixel(which, "luminance", True)
    np.testing.assert_allclose(rel[40:60], lum[40:60] / floor)
    # an explicit floor
    np.testing.assert_allclose(e.per_pixel(which, "luminance", True, floor=10.0),
                               lum / np.maximum(np.abs(e.radiance[:, 3]), 10.0))
    with pytest.raises(ValueError, match="channel"):
        e.per_pixel(which, "max")
    assert set(CHANNELS) == {"luminance", "rgb"}


def test_summary_ignores_uncovered_nan():
    sy, e = _aggregate_case()
    e.bound[:40] = np.nan          # uncovered pixels may hold anything
    assert all(np.isfinite(v) for v in e.summary().values())
    e.bound[50, 3] = np.nan        # a covered NaN poisons the summary
    assert all(np.isnan(v) for v in e.summary().values())


def test_percentiles_are_numpy_percentile():
    """estimate.percentiles (the summaries' median and p95, without np.percentile's numpy.ma
    import) gives np.percentile's doubles bit for bit: sizes 1 to 40 and larger, odd and even,
    ties, signed zeros, a huge dynamic range, quantiles at 0, 100 and where the interpolation
    weight is above and below 1/2 (numpy's two lerp forms)."""
    from ppm_cl.estimate import percentiles
    rng = np.random.default_rng(11)
    for n in [*range(1, 41), 999, 1000, 4097]:
        for v in (rng.normal(size=n), rng.integers(0, 4, n).astype(np.float64),
                  np.exp(30 * rng.normal(size=n)), np.where(rng.random(n) < 0.5, -0.0, 0.0)):
            for qs in ((50, 95), (0, 100), (12.5, 37.5, 62.5, 99.9)):
                got = np.array(percentiles(v, qs))
                want = np.percentile(v, qs)
                assert np.array_equal(got, want) and np.array_equal(np.signbit(got), np.signbit(want)), (n, qs)
    with pytest.raises(ValueError, match="empty"):
        percentiles(np.zeros(0))


def test_flagged_pooled_rate():
    """pooled samples: a pixel whose Laplacian is pure noise (DeltaL = 0, huge sigma_D) against a
    nearly noiseless radiance is flagged exactly when its mean Laplacian is not significant:
    with T = DL_i / (s_D / sqrt(i)) ~ t(i - 1), bound = h|DL_i|(Rbar^2 + t sd(R^2)/sqrt(i)) and
    spread = h Rbar^2 t s_D / sqrt(i), so P(flag) = P(|T| < t / (1 + t sd(R^2) / (sqrt(i) Rbar^2))).
    Clean pixels (sigma_D small against DeltaL) are never flagged. Binomial 4-sigma tolerance."""
    n_noisy = 10000
    sd = np.concatenate([np.full(n_noisy, 1e5), np.full(2000, 1.0)])
    sy = Synthetic(77, P=len(sd), sigma_l=1e-6, sigma_d=sd)
    sy.D[:n_noisy] = 0.0
    i = 8
    for _ in range(i):
        sy.step()
    for c in (0.5, 0.9):
        e = estimate(sy.prog, K2, c, "pooled")
        f = e.bias_uncertain()
        r2 = np.array([R1_SQ * np.prod([(k + 2 / 3) / (k + 1) for k in range(1, j)]) for j in range(1, i + 1)])
        tq = stats.t.ppf(1 - (1 - c) / 2, i - 1)
        thr = tq / (1 + tq * r2.std(ddof=1) / (np.sqrt(i) * r2.mean()))
        p = 2 * stats.t.cdf(thr, i - 1) - 1
        assert abs(f[:n_noisy].mean() - p) <= binom_tol(p, n_noisy), (f[:n_noisy].mean(), p)
        assert not f[n_noisy:].any()


def test_flagged_basics():
    sy = Synthetic(78, P=500)
    for _ in range(5):
        sy.step()
    sy.state.n_valid[:50] = 0
    for samples in SAMPLES:
        e = estimate(sy.prog, K2, 0.9, samples)
        for f in (e.flagged(), e.bias_uncertain()):
            assert f.dtype == bool and f.shape == (500,)
            assert not f[:50].any()      # uncovered pixels are not flagged
        assert not e.bias_uncertain().any()   # clean Laplacians: the bias estimate is certain


def test_ppm_schedule_estimate():
    """ppm: the image is the mean of the per-pass estimates at their own radii (the rescaling
    telescopes), so the bias uses the mean R_j^2: B = 1/2 k2 DL_i mean(R_j^2) (pooled), or the
    mean per-pass bias 1/2 k2 mean(R_j^2 DL_j) (paired); and the bound exists."""
    sy = Synthetic(4, P=200, schedule="ppm")
    for _ in range(6):
        sy.step()
    st = sy.state
    for samples in SAMPLES:
        e = estimate(sy.prog, K2, 0.9, samples)
        want = H * st.s_q / st.passes if samples == "paired" else H * e.laplacian * (st.s_r2 / st.passes)[:, None]
        np.testing.assert_allclose(e.bias, want, rtol=1e-12)
        assert np.all(np.isfinite(e.bound)) and np.all(e.bound >= np.abs(e.bias))


def test_curvature_flag_ignores_pure_noise_laplacians():
    """The curvature flag asks whether the Laplacian is *significantly* large against the
    radiance: pixels whose Laplacian samples are pure noise (DeltaL = 0, sigma_D = 1e5) have a
    lower confidence limit of |DL| at 0 with probability ~confidence, so at most ~(1 - c) of them
    may be flagged (10 % at c = 0.9, plus a 4-sigma binomial margin); a large true curvature is."""
    sy = Synthetic(77, P=4000, sigma_l=1e-6, sigma_d=1e5)
    sy.D[:] = 0.0
    for _ in range(8):
        sy.step()
    e = estimate(sy.prog, K2, 0.9)
    assert e.flagged().mean() <= 0.1 + binom_tol(0.1, 4000)
    assert estimate(sy.prog, K2, 0.9, "pooled").bias_uncertain().mean() > 0.5


# --- scipy.stats' functions without scipy.stats (ppm_cl/lazy.py: the start-up import) ---------
def test_t_quantile_is_scipy_stats():
    """lazy.t_quantile is stats.t.ppf bit for bit over the degrees of freedom and levels a render
    uses (scalars and arrays, NaN where df <= 0); a version that computes the quantile another
    way (a series, Cornish-Fisher) differs in the last bits and fails here."""
    from ppm_cl import lazy
    dfs = np.concatenate([np.arange(1, 3000), [0.5, 2.5, 1e4, 1e6, 1e9]])
    for q in (0.5, 0.6827, 0.75, 0.9, 0.95, 0.975, 0.995, 0.9995, 1 - 1e-9):
        want = stats.t.ppf(q, dfs)
        assert np.array_equal(lazy.t_quantile(q, dfs), want)
        assert all(lazy.t_quantile(q, int(d)) == float(stats.t.ppf(q, int(d))) for d in dfs[:50])
    assert np.array_equal(lazy.t_quantile(0.95, np.array([-1.0, 0.0, 1.0])), stats.t.ppf(0.95, [-1.0, 0.0, 1.0]),
                          equal_nan=True)


def test_norm_functions_are_scipy_stats():
    from ppm_cl import lazy
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(size=20000) * 8, rng.exponential(size=2000) * 40,
                        [np.inf, -np.inf, np.nan, 0.0, -0.0, 1e-300, 38.5, 1e10]])
    for a in (x, x.reshape(-1, 4)):
        assert np.array_equal(lazy.norm_pdf(a), stats.norm.pdf(a), equal_nan=True)
        assert np.array_equal(lazy.norm_cdf(a), stats.norm.cdf(a), equal_nan=True)
    q = rng.uniform(size=20000)
    assert np.array_equal(lazy.norm_ppf(q), stats.norm.ppf(q))
    assert all(lazy.norm_ppf(float(v)) == float(stats.norm.ppf(v)) for v in q[:200])


def test_lazy_module_imports_at_first_use():
    import subprocess
    import sys
    code = ("import sys; from ppm_cl import lazy; m = lazy.module('json.tool'); a = 'json.tool' in sys.modules; "
            "m.main; print(a, 'json.tool' in sys.modules, lazy.module('json.tool') is sys.modules['json.tool'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "True", "True"]


def test_summaries_are_the_summary_of_each():
    """ErrorEstimate.summaries (one relative floor for the three) equals summary() of each, exactly."""
    sy, e = _aggregate_case()
    for ch in CHANNELS:
        for rel in (False, True):
            got = e.summaries(("bound", "bias", "noise"), ch, rel)
            assert got == {w: e.summary(w, ch, rel) for w in ("bound", "bias", "noise")}
    lum = estimate(sy.prog.view(None, True), K2, 0.9)            # the per-pass record's luminance view
    assert lum.summaries(channel="luminance", relative=True)["bound"] == e.summary("bound", "luminance", True)


def test_two_radius_terms_unevaluated_only_where_their_sums_are_zero():
    """The image accumulates no two-radius sums (no lap_k), so estimate() skips their terms and
    reports zeros: exactly what the formulas give on zero sums; where any sum is not zero the terms
    are computed."""
    sy = Synthetic(5, P=300)
    for _ in range(4):
        sy.step()
    st = sy.state
    e0 = estimate(sy.prog, K2, 0.9)
    assert np.array_equal(e0.two_radius, np.zeros(300)) and np.array_equal(e0.two_radius_se, np.zeros(300))
    assert not np.signbit(e0.two_radius).any()
    rng = np.random.default_rng(2)
    for name in ("s_a", "s_b", "s_aa", "s_bb", "s_ab"):
        for k in ("s_a", "s_b", "s_aa", "s_bb", "s_ab"):
            setattr(st, k, np.zeros(300))
        getattr(st, name)[7] = 0.5
        if name == "s_a":
            st.s_aa[7] = 1.0
        e = estimate(sy.prog, K2, 0.9)
        i, h = st.passes, H
        d_mean = (st.s_a - h * st.s_b) / i
        d_ss = st.s_aa - 2.0 * h * st.s_ab + h * h * st.s_bb - i * d_mean * d_mean
        assert np.array_equal(e.two_radius, d_mean), name
        assert np.array_equal(e.two_radius_se, np.sqrt(np.maximum(d_ss, 0.0) / (i - 1) / i)), name
