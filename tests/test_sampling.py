"""Tests of cl/rng.h, cl/sampling.h and the Fresnel/refraction helpers of cl/bsdf.h, through the
test kernels of tests/cl/sampling_test.cl.

Goodness of fit: every sampling routine is binned on a (cos theta, phi) grid (barycentrics for the
triangle) and compared with the exact bin probabilities, integrated analytically from the stated
pdf, by scipy.stats.chisquare. All draws are seeded, so the tests are deterministic; the threshold
says how unlikely a failure of a correct sampler would be for a random seed. There are
N_CHI2 = 13 chi-square tests in this file (rng 1, sphere 1, cosine 1, cone 2, triangle 1,
to_world 6, glass 1); each must have p > ALPHA / N_CHI2 with a family-wise ALPHA = 1e-3
(Bonferroni). Every bin's expected count is >= 200, so the chi-square approximation holds.
"""
from __future__ import annotations

from math import pi
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

N_CHI2 = 13
ALPHA = 1e-3
P_MIN = ALPHA / N_CHI2
N = 400_000           # samples per goodness-of-fit test
SEED = 20240607
F = Path(__file__).resolve().parent / "cl" / "sampling_test.cl"   # test kernels (not in the package)


def chi2_ok(counts, probs, min_expected=200):
    counts = np.asarray(counts, float).ravel()
    probs = np.asarray(probs, float).ravel()
    assert probs.min() >= 0 and probs.sum() == pytest.approx(1.0, abs=1e-12)
    exp = probs * counts.sum()
    assert exp.min() >= min_expected, "too few samples per bin for the chi-square approximation"
    res = stats.chisquare(counts, exp)
    assert res.pvalue > P_MIN, f"chi-square {res.statistic:.1f} on {len(counts) - 1} dof, p = {res.pvalue:.3g}"
    return res


def directions(device, which, n=N, seed=SEED, pass_=0, cos_max=0.0, expo=0.0):
    k = device.kernel(F, "t_directions")
    buf = device.empty(16 * n)
    device.launch(k, n, np.uint32(seed), np.uint32(pass_), np.int32(which), np.float32(cos_max),
                  np.float32(expo), buf)
    return device.read(buf, (n, 4), np.float32)[:, :3].astype(np.float64)


def rng_numbers(device, n, k, seed=SEED, pass_=0):
    kern = device.kernel(F, "t_rng")
    buf = device.empty(4 * n * k)
    device.launch(kern, n, np.uint32(seed), np.uint32(pass_), np.int32(k), buf)
    return device.read(buf, (n, k), np.float32)


def binned(cos, phi, c_edges, n_phi):
    h, _, _ = np.histogram2d(cos, np.mod(phi, 2 * pi), bins=[c_edges, np.linspace(0, 2 * pi, n_phi + 1)])
    return h


def phi_probs(n_phi):
    return np.full(n_phi, 1.0 / n_phi)


# --- rng ----------------------------------------------------------------------------------------
def test_rng_uniform(device):
    u = rng_numbers(device, 65536, 8).ravel()
    assert u.min() >= 0.0 and u.max() < 1.0
    # 24 random bits: every number is a multiple of 2^-24
    assert np.all(np.floor(u.astype(np.float64) * 2**24) == u.astype(np.float64) * 2**24)
    counts = np.bincount(np.floor(u * 64).astype(int), minlength=64)
    chi2_ok(counts, np.full(64, 1 / 64))
    # consecutive draws of one stream and the same draw of neighbouring streams are uncorrelated:
    # |r| < 4 / sqrt(n) (4 sigma of the null distribution of a correlation coefficient)
    v = rng_numbers(device, 65536, 8)
    n = v.shape[0]
    assert abs(np.corrcoef(v[:, 0], v[:, 1])[0, 1]) < 4 / np.sqrt(n)
    assert abs(np.corrcoef(v[:, 3], v[:, 4])[0, 1]) < 4 / np.sqrt(n)   # across the 4-word boundary
    assert abs(np.corrcoef(v[:-1, 0], v[1:, 0])[0, 1]) < 4 / np.sqrt(n)


def test_rng_determinism(device):
    a = rng_numbers(device, 1000, 6, seed=7, pass_=3)
    b = rng_numbers(device, 1000, 6, seed=7, pass_=3)
    np.testing.assert_array_equal(a, b)
    # independent of the launch size: the stream is keyed by the index only
    c = rng_numbers(device, 37, 6, seed=7, pass_=3)
    np.testing.assert_array_equal(a[:37], c)
    # another pass, another seed, another index: different numbers (coincidences at 2^-24 each)
    for other in (rng_numbers(device, 1000, 6, seed=7, pass_=4), rng_numbers(device, 1000, 6, seed=8, pass_=3)):
        assert np.mean(a == other) < 1e-3
    assert np.mean(a[1:] == a[:-1]) < 1e-3
    # the first 6 numbers are 6 distinct draws, not a repeated word
    assert np.mean(a[:, :5] == a[:, 1:]) < 1e-3


# --- pixel samples across passes (pixel_sampling = "sobol") ------------------------------------------
def pixel_sobol(device, n, k, seed=SEED):
    kern = device.kernel(F, "t_pixel_sobol")
    buf = device.empty(8 * n * k)
    device.launch(kern, n, np.uint32(seed), np.int32(k), buf)
    return device.read(buf, (n, k, 2), np.float32).astype(np.float64)


def test_pixel_sobol_nets(device):
    """Every pixel's first 2^m passes form a (0,m,2)-net for m = 1..6: for each split
    m = a + b, every elementary box [i/2^a, (i+1)/2^a) x [j/2^b, (j+1)/2^b) holds exactly one point
    (the property the stratification rests on; an unscrambled or wrongly scrambled second
    dimension breaks it at some shape)."""
    u = pixel_sobol(device, 256, 64)
    for m in range(1, 7):
        pts = u[:, : 2 ** m]
        for a in range(m + 1):
            b = m - a
            cell = np.floor(pts[..., 0] * 2 ** a).astype(int) * 2 ** b + np.floor(pts[..., 1] * 2 ** b).astype(int)
            cell.sort(axis=1)
            assert np.array_equal(cell, np.broadcast_to(np.arange(2 ** m), cell.shape)), (m, a, b)


def test_pixel_sobol_uniform_and_independent(device):
    """Each pass's point is uniform over the pixel across pixels (chi-square on 16 x 16 cells, at
    passes 1, 2, 7 and 64), the scrambles of neighbouring pixels are uncorrelated (|r| < 4/sqrt(n)),
    the seed changes them, and a launch of another size gives the same numbers."""
    n = 65536
    u = pixel_sobol(device, n, 64)
    assert u.min() >= 0.0 and u.max() < 1.0
    for j in (0, 1, 6, 63):
        cells = np.floor(u[:, j, 0] * 16).astype(int) * 16 + np.floor(u[:, j, 1] * 16).astype(int)
        chi2_ok(np.bincount(cells, minlength=256), np.full(256, 1 / 256))
    assert abs(np.corrcoef(u[:-1, 0, 0], u[1:, 0, 0])[0, 1]) < 4 / np.sqrt(n)
    assert abs(np.corrcoef(u[:, 0, 0], u[:, 0, 1])[0, 1]) < 4 / np.sqrt(n)
    np.testing.assert_array_equal(pixel_sobol(device, 37, 64), u[:37])
    assert np.mean(pixel_sobol(device, 1000, 4, seed=SEED + 1) == u[:1000, :4]) < 1e-3


def test_pixel_sobol_integrates_an_edge_faster(device):
    """The point of it: the mean over 64 passes of a pixel cut by an edge (the indicator of
    x + 0.3 y < 0.6) has a much smaller spread across pixels than 64 independent uniform points
    (whose standard deviation is sqrt(p (1 - p) / 64) = 0.062 here). Measured 0.0153 (4x less);
    asserted below 0.03, and the mean unbiased within 4 standard errors."""
    u = pixel_sobol(device, 20000, 64)
    f = (u[..., 0] + 0.3 * u[..., 1] < 0.6).astype(float).mean(axis=1)
    exact = 0.6 - 0.15                       # area under x < 0.6 - 0.3 y over the unit square
    sd = f.std()
    assert sd < 0.03
    assert abs(f.mean() - exact) < 4 * sd / np.sqrt(len(f))


# --- directions ------------------------------------------------------------------------------------
def test_sample_sphere(device):
    d = directions(device, 0)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    ce = np.linspace(-1, 1, 21)
    h = binned(d[:, 2], np.arctan2(d[:, 1], d[:, 0]), ce, 12)
    # uniform on the sphere: P(cos in [a, b], phi-bin) = (b - a)/2 / n_phi
    chi2_ok(h, np.outer(np.diff(ce) / 2, phi_probs(12)))


def test_sample_cosine_local(device):
    d = directions(device, 1)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    assert d[:, 2].min() >= 0
    ce = np.linspace(0, 1, 11)
    h = binned(d[:, 2], np.arctan2(d[:, 1], d[:, 0]), ce, 8)
    # pdf cos/pi per steradian: P(cos in [a, b]) = int_a^b 2 mu dmu = b^2 - a^2
    chi2_ok(h, np.outer(np.diff(ce**2), phi_probs(8)))


@pytest.mark.parametrize("expo", [0.0, 4.0])
def test_sample_cone_pow_local(device, expo):
    cos_max = np.cos(np.radians(30.0))
    d = directions(device, 2, cos_max=np.float32(cos_max), expo=expo)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    cm32 = float(np.float32(cos_max))
    assert d[:, 2].min() >= cm32 - 1e-6
    ce = np.linspace(cm32, 1, 21)
    ce[0] = min(ce[0], d[:, 2].min())  # float32 rounding at the rim stays in the first bin
    h = binned(d[:, 2], np.arctan2(d[:, 1], d[:, 0]), ce, 12)
    # density prop. to mu^n on [cos_max, 1]: P(mu in [a, b]) = (b^(n+1) - a^(n+1)) / (1 - cos_max^(n+1))
    e = np.linspace(cm32, 1, 21)
    p = np.diff(e ** (expo + 1)) / (1 - cm32 ** (expo + 1))
    chi2_ok(h, np.outer(p, phi_probs(12)))


def test_sample_triangle(device):
    k = device.kernel(F, "t_triangle")
    buf = device.empty(8 * N)
    device.launch(k, N, np.uint32(SEED), np.uint32(1), buf)
    b = device.read(buf, (N, 2), np.float32).astype(np.float64)
    assert b.min() >= 0 and (b.sum(axis=1) <= 1 + 1e-6).all()
    # uniform density 2 on {b1, b2 >= 0, b1 + b2 <= 1}: on an m x m grid of cells of side 1/m,
    # cells with i + j < m - 1 lie inside (probability 2/m^2), the diagonal cells i + j = m - 1
    # are cut in half by b1 + b2 = 1 (1/m^2), the others are empty.
    m = 16
    i = np.minimum((b[:, 0] * m).astype(int), m - 1)
    j = np.minimum((b[:, 1] * m).astype(int), m - 1)
    counts = np.bincount(i * m + j, minlength=m * m).reshape(m, m)
    ii, jj = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    p = np.where(ii + jj < m - 1, 2.0, np.where(ii + jj == m - 1, 1.0, 0.0)) / m**2
    assert counts[p == 0].sum() == 0
    chi2_ok(counts[p > 0], p[p > 0])
    # and a real triangle: the mean of p = v0 + b1 e1 + b2 e2 is the centroid (4 standard errors)
    v0, e1, e2 = np.array([1.0, 2, 3]), np.array([2.0, 0, 1]), np.array([-1.0, 3, 0])
    pts = v0 + b[:, :1] * e1 + b[:, 1:] * e2
    se = pts.std(axis=0) / np.sqrt(N)
    assert np.all(np.abs(pts.mean(axis=0) - (v0 + (e1 + e2) / 3)) < 4 * se)


NORMALS = np.array([
    [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0],
    [0.3, -0.5, 0.81], [-0.7, 0.1, -0.2], [0.01, 0.99, -0.05],
])


@pytest.mark.parametrize("ni", range(len(NORMALS)))
def test_to_world_cosine_lobe(device, ni):
    """A cosine lobe carried to a normal by to_world is the cosine lobe around that normal: binned in
    a frame built here (not by onb) the cosine must follow b^2 - a^2 and phi be uniform."""
    nrm = NORMALS[ni] / np.linalg.norm(NORMALS[ni])
    n = N // 2
    k = device.kernel(F, "t_to_world")
    nb = device.to_device(np.tile(np.array([*nrm, 0.0], np.float32), (n, 1)))
    buf = device.empty(16 * n)
    device.launch(k, n, np.uint32(SEED + ni), np.uint32(2), nb, buf)
    d = device.read(buf, (n, 4), np.float32)[:, :3].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
    # an independent frame: Gram-Schmidt from the coordinate axis least aligned with n
    a = np.eye(3)[np.argmin(np.abs(nrm))]
    t = a - (a @ nrm) * nrm
    t /= np.linalg.norm(t)
    b = np.cross(nrm, t)
    c = d @ nrm
    assert c.min() > -1e-6
    ce = np.linspace(0, 1, 11)
    ce[0] = min(0.0, c.min())
    h = binned(c, np.arctan2(d @ b, d @ t), ce, 8)
    chi2_ok(h, np.outer(np.diff(np.linspace(0, 1, 11) ** 2), phi_probs(8)))


def test_onb_orthonormal(device):
    rng = np.random.default_rng(5)
    v = rng.normal(size=(5000, 3))
    v = np.vstack([v, NORMALS, [[0, 0, 1 - 1e-7], [1e-8, 0, -1]], -NORMALS])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    n = len(v)
    k = device.kernel(F, "t_onb")
    tb, bb = device.empty(16 * n), device.empty(16 * n)
    device.launch(k, n, device.to_device(np.hstack([v, np.zeros((n, 1))]).astype(np.float32)), tb, bb)
    t = device.read(tb, (n, 4), np.float32)[:, :3].astype(np.float64)
    b = device.read(bb, (n, 4), np.float32)[:, :3].astype(np.float64)
    # float32: orthonormal to 1e-5; right-handed (t x b = n), which keeps phi's orientation
    for x in (t, b):
        np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.einsum("ij,ij->i", t, b), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.einsum("ij,ij->i", t, v), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.einsum("ij,ij->i", b, v), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.cross(t, b), v, atol=1e-5)


# --- Fresnel, Snell, mirror ----------------------------------------------------------------------
def fresnel_oracle(theta_i, eta):
    """Unpolarised Fresnel reflectance from the angle forms of the Fresnel equations
    (r_s = -sin(ti - tt)/sin(ti + tt), r_p = tan(ti - tt)/tan(ti + tt)); 1 beyond the critical angle."""
    theta_i = np.asarray(theta_i, float)
    s = np.sin(theta_i) / eta
    out = np.ones_like(theta_i)
    ok = s < 1
    ti = theta_i[ok]
    tt = np.arcsin(s[ok])
    e = eta[ok] if np.ndim(eta) else eta
    normal = ti < 1e-4
    with np.errstate(invalid="ignore", divide="ignore"):
        rs = -np.sin(ti - tt) / np.sin(ti + tt)
        rp = np.tan(ti - tt) / np.tan(ti + tt)
        R = 0.5 * (rs * rs + rp * rp)
    R = np.where(normal, ((e - 1) / (e + 1)) ** 2, R)  # the 0/0 limit at normal incidence
    out[ok] = R
    return out


@pytest.mark.parametrize("eta", [1.5, 1.33, 2.4, 1 / 1.5, 1 / 2.4])
def test_fresnel_dielectric(device, eta):
    theta = np.concatenate([[0.0], np.linspace(1e-3, pi / 2 - 1e-3, 500)])
    n = len(theta)
    ci = np.cos(theta).astype(np.float32)
    k = device.kernel(F, "t_fresnel")
    out = device.empty(8 * n)
    device.launch(k, n, device.to_device(ci), device.to_device(np.full(n, eta, np.float32)), out)
    res = device.read(out, (n, 2), np.float32).astype(np.float64)
    th = np.arccos(ci.astype(np.float64))  # the angle the device actually saw
    ref = fresnel_oracle(th, eta)
    tir = np.sin(th) >= eta
    if eta > 1:
        assert not tir.any()
    else:
        assert tir.sum() > 50
    # float32 arithmetic: 2e-5 absolute on a reflectance in [0, 1] (away from the critical angle,
    # where dF/dtheta is infinite, the float32 error of cos_i alone gives ~1e-6)
    crit = np.abs(np.sin(th) - eta) < 1e-3
    np.testing.assert_allclose(res[~crit, 0], ref[~crit], atol=2e-5)
    assert np.all(res[tir, 0] == 1.0) and np.all(res[tir, 1] == 0.0)
    ct = np.sqrt(np.maximum(0, 1 - np.sin(th) ** 2 / eta**2))
    np.testing.assert_allclose(res[~tir & ~crit, 1], ct[~tir & ~crit], atol=1e-5)
    # energy: R + T = 1 with T = eta cos_t/cos_i (t_s^2 + t_p^2)/2 from the transmission amplitudes
    ok = ~tir & ~crit
    ti, tt = th[ok], np.arccos(ct[ok])
    ts = 2 * np.cos(ti) / (np.cos(ti) + eta * np.cos(tt))
    tp = 2 * np.cos(ti) / (eta * np.cos(ti) + np.cos(tt))
    T = eta * np.cos(tt) / np.cos(ti) * 0.5 * (ts**2 + tp**2)
    np.testing.assert_allclose(res[ok, 0] + T, 1.0, atol=3e-5)


def random_incidence(rng, m):
    n = rng.normal(size=(m, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    flip = np.einsum("ij,ij->i", d, n) > 0
    d[flip] *= -1  # facing against the normal
    keep = np.einsum("ij,ij->i", d, n) < -1e-3
    return d[keep], n[keep]


def test_reflect_refract(device):
    rng = np.random.default_rng(11)
    d, nrm = random_incidence(rng, 20000)
    m = len(d)
    eta = rng.choice([1.5, 1 / 1.5, 1.33, 1 / 1.33], m)
    k = device.kernel(F, "t_reflect_refract")
    f4 = lambda a: device.to_device(np.hstack([a, np.zeros((len(a), 1))]).astype(np.float32))  # noqa: E731
    rb, tb = device.empty(16 * m), device.empty(16 * m)
    device.launch(k, m, f4(d), f4(nrm), device.to_device(eta.astype(np.float32)), rb, tb)
    refl = device.read(rb, (m, 4), np.float32).astype(np.float64)
    refr = device.read(tb, (m, 4), np.float32).astype(np.float64)
    d32 = d.astype(np.float32).astype(np.float64)
    n32 = nrm.astype(np.float32).astype(np.float64)
    dot = lambda a, b: np.einsum("ij,ij->i", a, b)  # noqa: E731
    ci = -dot(d32, n32)
    # mirror: same angle, other side, in the plane of d and n, d - r parallel to n (float32: 1e-5)
    r = refl[:, :3]
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(dot(r, n32), ci, atol=1e-5)
    np.testing.assert_allclose(np.cross(r - d32, n32), 0.0, atol=1e-5)
    # refraction: TIR exactly where sin_i > eta, else Snell, coplanar, through the surface
    sin_i = np.sqrt(np.maximum(0, 1 - ci**2))
    tir = refr[:, 3] == 1
    edge = np.abs(sin_i - eta) < 1e-4
    np.testing.assert_array_equal(tir[~edge], (sin_i > eta)[~edge])
    assert tir.sum() > 100 and (~tir).sum() > 100
    t = refr[~tir, :3]
    dd, nn, ee, si = d32[~tir], n32[~tir], eta[~tir], sin_i[~tir]
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-5)
    assert np.all(dot(t, nn) < 0)
    sin_t = np.linalg.norm(np.cross(t, nn), axis=1)
    # Snell: eta_i sin_i = eta_t sin_t, i.e. sin_t = sin_i / eta (float32 -> 1e-4 near grazing)
    np.testing.assert_allclose(sin_t * ee, si, atol=1e-4)
    np.testing.assert_allclose(dot(t, np.cross(dd, nn)), 0.0, atol=1e-5)
    # the tangential components point the same way
    tan_d = dd - dot(dd, nn)[:, None] * nn
    tan_t = t - dot(t, nn)[:, None] * nn
    big = np.linalg.norm(tan_d, axis=1) > 1e-2
    assert np.all(dot(tan_d[big], tan_t[big]) > 0)


@pytest.mark.parametrize("entering", [True, False])
def test_glass_scatter(device, entering):
    """glass_scatter reflects with probability F (binomial chi-square, one of the N_CHI2) and
    refracts otherwise, with the right oriented normal and eta ratio."""
    ior = 1.5
    ng = np.array([0.0, 0.0, 1.0])
    th = np.radians(35.0)
    d = np.array([np.sin(th), 0.0, -np.cos(th) if entering else np.cos(th)])
    n = N // 4 if entering else N // 8   # the two cases split the one test's budget
    k = device.kernel(F, "t_glass")
    ob, nb = device.empty(16 * n), device.empty(16 * n)
    device.launch(k, n, np.uint32(SEED), np.uint32(9 + entering), np.array([*d, 0], np.float32),
                  np.array([*ng, 0], np.float32), np.float32(ior), ob, nb)
    out = device.read(ob, (n, 4), np.float32).astype(np.float64)
    noff = device.read(nb, (n, 4), np.float32)[:, :3].astype(np.float64)
    eta = ior if entering else 1 / ior
    Fr = float(fresnel_oracle(np.array([th]), eta)[0])
    refl = out[:, 3] == 1.0
    side = 1 if entering else -1             # the normal facing the incoming ray
    np.testing.assert_allclose(out[refl, 2], -d[2], atol=1e-6)
    np.testing.assert_allclose(noff[refl], np.tile(side * ng, (refl.sum(), 1)), atol=0)
    if Fr < 1:
        np.testing.assert_allclose(out[~refl, 3], 1 / eta, rtol=1e-6)
        np.testing.assert_allclose(noff[~refl], np.tile(-side * ng, ((~refl).sum(), 1)), atol=0)
        assert np.all(np.sign(out[~refl, 2]) == np.sign(d[2]))
        if entering:
            chi2_ok([refl.sum(), (~refl).sum()], [Fr, 1 - Fr])
    else:
        assert refl.all()
    if not entering:
        # 35 deg inside glass with ior 1.5: sin 35 = 0.574 < 1/1.5, so it still refracts
        assert Fr < 1 and np.mean(refl) == pytest.approx(Fr, abs=4 * np.sqrt(Fr * (1 - Fr) / n))


def test_inline_atan2_is_numpy_arctan2(device):
    """``ppm_atan2`` (cl/sampling.h, the luminaires' angles in cl/trace.cl) against numpy's float64
    arctan2 over every octant, the axes, signed zeros and tiny and huge magnitudes: within 3e-7
    rad (about 2 float32 ulps of pi, what the builtin promises: 6 ulps in OpenCL 1.2), and 0 at
    (0, 0). A wrong octant or sign is off by at least 1e-3 rad."""
    rng = np.random.default_rng(11)
    ang = rng.uniform(-np.pi, np.pi, 20000)
    mag = 10.0 ** rng.uniform(-30, 30, ang.size)
    yx = np.stack([np.sin(ang) * mag, np.cos(ang) * mag], axis=1)
    special = np.array([[0, 1], [0, -1], [1, 0], [-1, 0], [1, 1], [-1, -1], [1, -1], [-1, 1], [0.0, 0.0],
                        [-0.0, 1], [1e-30, -1], [-1e-30, -1], [0.4142135, 1], [1, 0.4142135]], float)
    yx = np.concatenate([yx, special]).astype(np.float32)
    kern = device.kernel(F, "t_atan2")
    a, out = device.to_device(yx), device.empty(4 * len(yx))
    device.launch(kern, len(yx), a, out)
    got = device.read(out, len(yx), np.float32).astype(np.float64)
    y, x = yx[:, 0].astype(np.float64), yx[:, 1].astype(np.float64)
    want = np.arctan2(y, x)
    assert got[-6] == 0.0
    # (-1e-30, -1) sits at -pi, where +-pi are one angle: compare on the circle
    d = np.abs(np.angle(np.exp(1j * (got - want))))
    assert d.max() < 3e-7, (d.max(), yx[np.argmax(d)])


def test_inline_sincos_is_numpy(device):
    """``ppm_sincos`` (cl/sampling.h: every photon's emission and diffuse bounce) against numpy's
    float64 sin and cos of the same float32 angles over [-4 pi, 4 pi] (the samplers use [0, 2 pi)),
    the quadrant boundaries included: within 2.5e-7 absolute (about 2 float32 ulps of 1; OpenCL 1.2
    allows 4 ulps). A wrong quadrant, sign or swap is off by up to 2, a dropped polynomial term by
    at least 1e-6."""
    rng = np.random.default_rng(12)
    x = np.concatenate([rng.uniform(-4 * np.pi, 4 * np.pi, 40000), np.arange(-8, 9) * (np.pi / 4),
                        np.arange(-8, 9) * (np.pi / 4) + 1e-4, [0.0, -0.0, 1e-30]]).astype(np.float32)
    kern = device.kernel(F, "t_sincos")
    a, out = device.to_device(x), device.empty(8 * len(x))
    device.launch(kern, len(x), a, out)
    got = device.read(out, (len(x), 2), np.float32).astype(np.float64)
    xd = x.astype(np.float64)
    err = np.abs(got - np.stack([np.sin(xd), np.cos(xd)], axis=1))
    assert err.max() < 2.5e-7, (err.max(), x[np.argmax(err.max(axis=1))])


def test_inline_pow_is_numpy(device):
    """``ppm_pow`` (cl/sampling.h: spot emission and the spots' direct light) against numpy's
    float64 power of the same float32 arguments, x in [0, 1] (cosines) and y in (0, 200] (falloff
    exponents and their reciprocals): within 1e-5 relative wherever the power exceeds 1e-30 (its
    stated error, ~ln 2 |y log2 x| 6e-8, is below that there), exactly 0 at x = 0 and 1 at x = 1."""
    rng = np.random.default_rng(13)
    x = np.concatenate([rng.random(20000), [0.0, 1.0, 1e-6]])
    y = np.concatenate([10.0 ** rng.uniform(-2.3, 2.3, 20000), [3.0, 50.0, 2.0]])
    xy = np.stack([x, y], axis=1).astype(np.float32)
    kern = device.kernel(F, "t_pow")
    a, out = device.to_device(xy), device.empty(4 * len(xy))
    device.launch(kern, len(xy), a, out)
    got = device.read(out, len(xy), np.float32).astype(np.float64)
    want = xy[:, 0].astype(np.float64) ** xy[:, 1].astype(np.float64)
    assert got[-3] == 0.0 and got[-2] == 1.0
    big = want > 1e-30
    assert np.all(np.abs(got[big] - want[big]) <= 1e-5 * want[big]), \
        np.max(np.abs(got[big] / want[big] - 1))
