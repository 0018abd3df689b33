"""Tests of ppm_cl.smoothing and cl/smoothing.h: normalisation, moments, smoothness, derivatives
and Laplacians against independent numerical oracles (scipy quadrature in Cartesian coordinates,
finite differences of K(|x|)), Monte-Carlo kernel estimates of known fields, and the device's
evaluation of the same polynomials."""
from __future__ import annotations

from math import pi
from pathlib import Path

import numpy as np
import pytest
from scipy import integrate

from ppm_cl import smoothing
from ppm_cl.smoothing import KERNELS, get_kernel

NAMES = sorted(KERNELS)
TEST_CL = Path(__file__).resolve().parent / "cl" / "sampling_test.cl"   # test kernels (not in the package)
SMOOTH = ["biweight", "smoothstep", "triweight"]
K2_TABLE = {"box": 1 / 4, "epanechnikov": 1 / 6, "biweight": 1 / 8, "triweight": 1 / 10, "smoothstep": 5 / 48}
# Laplacians in t from docs/error-framework.md, table of section 3 (derived by hand, independently of
# the n^2 a_n t^(n-2) rule the code uses).
LAP_TABLE = {
    "biweight": lambda t: 24 / pi * (2 * t**2 - 1),
    "triweight": lambda t: -48 / pi * (t**2 - 1) * (3 * t**2 - 1),
    "smoothstep": lambda t: 105 / pi * t * (1 - t) * (5 * t - 3),
}


def disc_integral(g, eps=1e-10):
    """int over the unit disc of g(x, y) dx dy, in Cartesian coordinates (scipy dblquad)."""
    val, err = integrate.dblquad(lambda y, x: g(x, y), -1.0, 1.0,
                                 lambda x: -np.sqrt(max(0.0, 1 - x * x)), lambda x: np.sqrt(max(0.0, 1 - x * x)),
                                 epsabs=eps, epsrel=eps)
    return val


def polar_disc_integral(g):
    """int over the unit disc of g(t, phi) t dt dphi (for integrands that are smooth in t but not in x)."""
    val, _ = integrate.dblquad(lambda ph, t: g(t, ph) * t, 0.0, 1.0, 0.0, 2 * pi, epsabs=1e-11, epsrel=1e-11)
    return val


def r(x, y):
    return np.hypot(x, y)


# --- normalisation and moments ----------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_integral_is_one(name):
    k = KERNELS[name]
    # dblquad to 1e-10: the kernels are polynomials in r, smooth inside the disc.
    assert disc_integral(lambda x, y: float(k.value(r(x, y)))) == pytest.approx(1.0, abs=1e-8)


@pytest.mark.parametrize("name", NAMES)
def test_second_moment(name):
    k = KERNELS[name]
    num = disc_integral(lambda x, y: x * x * float(k.value(r(x, y))))
    assert num == pytest.approx(K2_TABLE[name], abs=1e-8)
    assert k.k2 == pytest.approx(K2_TABLE[name], rel=1e-12)
    # isotropy: the y moment is the same and the mixed one vanishes
    assert disc_integral(lambda x, y: y * y * float(k.value(r(x, y)))) == pytest.approx(K2_TABLE[name], abs=1e-8)
    assert disc_integral(lambda x, y: x * y * float(k.value(r(x, y)))) == pytest.approx(0.0, abs=1e-8)


@pytest.mark.parametrize("name", NAMES)
def test_smooth_flag(name):
    k = KERNELS[name]
    assert k.smooth == (name in SMOOTH)
    # the definition: K(1) = K'(1) = 0, checked from value/derivative just inside the rim
    at_rim = abs(float(k.value(1.0))) < 1e-12 and abs(float(k.derivative(1.0))) < 1e-12
    assert at_rim == (name in SMOOTH)


def test_get_kernel():
    for name in ("box", "epanechnikov"):
        with pytest.raises(ValueError, match="C\\^1"):
            get_kernel(name, for_laplacian=True)
        assert get_kernel(name) is KERNELS[name]
    for name in SMOOTH:
        assert get_kernel(name, for_laplacian=True) is KERNELS[name]
    with pytest.raises(ValueError, match="unknown"):
        get_kernel("gaussian")


@pytest.mark.parametrize("name", NAMES)
def test_support(name):
    k = KERNELS[name]
    t = np.array([1.0 + 1e-9, 1.5, 7.0])
    assert np.all(k.value(t) == 0) and np.all(k.derivative(t) == 0)
    if name != "box":  # box's laplacian is 0 everywhere anyway
        assert np.all(k.laplacian(t) == 0)
    assert np.all(k.value(np.linspace(0, 1, 101)[:-1]) > 0)  # positive inside the disc


# --- derivatives --------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_derivative_vs_finite_differences(name):
    k = KERNELS[name]
    t = np.linspace(0.02, 0.98, 49)
    h = 1e-5
    fd = (k.value(t + h) - k.value(t - h)) / (2 * h)
    # central difference error h^2/6 |K'''| <= 1e-10 * O(100) plus rounding 1e-16/1e-5: 1e-7 is ample
    np.testing.assert_allclose(k.derivative(t), fd, atol=1e-7 * max(1.0, np.abs(fd).max()))


@pytest.mark.parametrize("name", NAMES)
def test_laplacian_vs_2d_stencil(name):
    """Kernel.laplacian against a 5-point stencil of K(|x|) in the plane, at points in several
    directions (the stencil knows nothing of the radial formula)."""
    k = KERNELS[name]
    rng = np.random.default_rng(1)
    t = rng.uniform(0.05, 0.95, 200)
    a = rng.uniform(0, 2 * pi, 200)
    x, y = t * np.cos(a), t * np.sin(a)
    h = 1e-3
    K = lambda x, y: k.value(np.hypot(x, y))  # noqa: E731
    sten = (K(x + h, y) + K(x - h, y) + K(x, y + h) + K(x, y - h) - 4 * K(x, y)) / h**2
    # Truncation error h^2/12 (K_xxxx + K_yyyy) with |4th derivatives| < ~2000 for these
    # polynomials (triweight's largest): < 2e-4; rounding 4e-16 / 1e-6 is negligible.
    np.testing.assert_allclose(k.laplacian(t), sten, atol=5e-4)


@pytest.mark.parametrize("name", SMOOTH)
def test_laplacian_table(name):
    t = np.linspace(0, 1, 41)
    np.testing.assert_allclose(KERNELS[name].laplacian(t), LAP_TABLE[name](t), rtol=1e-12, atol=1e-12)


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
@pytest.mark.parametrize("name", SMOOTH)
def test_laplacian_moments(name):
    """int dK = 0 and int t_1^2 dK = 2: what makes the Laplacian estimate unbiased for a quadratic field."""
    k = KERNELS[name]
    lap = lambda x, y: float(k.laplacian(r(x, y)))  # noqa: E731
    # quadrature to 1e-8 (smoothstep's |x|^3 term is not smooth at 0, so ask for no more); the
    # values are O(10), so 1e-6 leaves room and still tells 0 and 2 from anything else
    q = lambda g: disc_integral(g, eps=1e-8)  # noqa: E731
    assert q(lap) == pytest.approx(0.0, abs=1e-6)
    assert q(lambda x, y: x * x * lap(x, y)) == pytest.approx(2.0, abs=1e-6)
    assert q(lambda x, y: x * y * lap(x, y)) == pytest.approx(0.0, abs=1e-6)
    assert q(lambda x, y: x * lap(x, y)) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("name", ["epanechnikov"])
def test_pointwise_laplacian_of_rough_kernel_is_wrong(name):
    """Why the flag matters: for a kernel that is not C^1 at the rim, the pointwise Laplacian misses
    the delta ring, so its moments are not 0 and 2."""
    k = KERNELS[name]
    lap = lambda x, y: float(k.laplacian(r(x, y)))  # noqa: E731
    assert abs(disc_integral(lap)) > 0.5
    assert abs(disc_integral(lambda x, y: x * x * lap(x, y)) - 2.0) > 0.5


def test_laplacian_rejects_linear_term():
    k = smoothing.Kernel("cone", (1.0, -1.0))
    assert k.integral == pytest.approx(pi / 3)
    with pytest.raises(ValueError, match="linear"):
        k.laplacian(0.5)


@pytest.mark.parametrize("name", NAMES)
def test_defines_round_trip(name):
    k = KERNELS[name]
    d = smoothing.defines(k, KERNELS["biweight"])
    assert sorted(d) == sorted([f"KA{n}" for n in range(7)] + [f"LA{n}" for n in range(7)])
    ka = np.array([float(d[f"KA{n}"].rstrip("f")) for n in range(7)])
    la = np.array([float(d[f"LA{n}"].rstrip("f")) for n in range(7)])
    np.testing.assert_allclose(ka, k.coeffs, rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(la, KERNELS["biweight"].coeffs, rtol=1e-9)


# --- Monte-Carlo kernel estimates of known fields ---------------------------------------------------
def sample_field(f, fmax, half, n, rng):
    """n points with density proportional to f on the square [-half, half]^2 (rejection sampling),
    and the field's mass Z over the square, so that each point carries the 'flux' Z / n."""
    pts = np.empty((0, 2))
    tries = 0
    while len(pts) < n:
        u = rng.uniform(-half, half, (2 * n, 2))
        tries += len(u)
        keep = rng.uniform(0, fmax, len(u)) < f(u[:, 0], u[:, 1])
        pts = np.vstack([pts, u[keep]])
    pts = pts[:n]
    Z, _ = integrate.dblquad(lambda y, x: f(x, y), -half, half, -half, half, epsabs=1e-12, epsrel=1e-12)
    return pts, Z


def kernel_estimates(k, pts, Z, R):
    """Photon-style estimates at the origin: (1/R^2) sum K Phi and (1/R^4) sum dK Phi with Phi = Z/n,
    and their standard errors from the per-point contributions."""
    n = len(pts)
    t = np.hypot(pts[:, 0], pts[:, 1]) / R
    a = k.value(t) * Z / R**2
    b = k.laplacian(t) * Z / R**4
    return a.mean(), a.std() / np.sqrt(n), b.mean(), b.std() / np.sqrt(n)


@pytest.mark.parametrize("name", SMOOTH)
def test_mc_quadratic_field(name):
    """For a quadratic field the kernel estimate has expectation exactly f(0) + 1/2 R^2 k2 Lap f and
    the Laplacian estimate exactly Lap f (no higher-order terms). Tolerance: 4 standard errors of
    the Monte-Carlo mean (estimated from the sample; normal approximation, n = 300000), a
    false-failure probability of 6e-5 per check; the bias term is > 10 standard errors, so
    dropping it would fail."""
    k = KERNELS[name]
    a, b, c, d, e = 3.0, 2.0, 0.7, 0.4, -0.3
    f = lambda x, y: 1.0 + d * x + e * y + a * x * x + b * y * y + c * x * y  # noqa: E731
    R = 0.5
    rng = np.random.default_rng(12345)
    pts, Z = sample_field(f, 1.0 + 0.5 * (abs(d) + abs(e)) + 0.25 * (a + b + abs(c)), R, 300_000, rng)
    est, se, lest, lse = kernel_estimates(k, pts, Z, R)
    lap_f = 2 * (a + b)
    bias = 0.5 * R**2 * k.k2 * lap_f
    assert abs(bias) > 10 * se
    assert est == pytest.approx(1.0 + bias, abs=4 * se)
    assert lest == pytest.approx(lap_f, abs=4 * lse)
    assert lse < 0.1 * lap_f  # the Laplacian check has power


@pytest.mark.parametrize("name", SMOOTH)
def test_mc_gaussian_field(name):
    """A smooth non-polynomial field: f = 1 + A exp(-|x - m|^2 / (2 s^2)). The Monte-Carlo estimates
    match the exact expectations (scipy quadrature of K f and dK f) within 4 standard errors, and
    the exact expectation matches the two-term expansion f(0) + 1/2 R^2 k2 Lap f to within 10 % of
    the bias term (the remainder is O(R^4): R^4 Lap^2 f int K t^4 / 64 is ~4 % of it here).
    n = 10^6 points so that the bias term is > 10 standard errors."""
    k = KERNELS[name]
    A, s, m = 2.0, 0.6, np.array([0.25, -0.15])
    f = lambda x, y: 1.0 + A * np.exp(-((x - m[0]) ** 2 + (y - m[1]) ** 2) / (2 * s * s))  # noqa: E731
    q0 = np.exp(-(m @ m) / (2 * s * s))
    f0 = 1.0 + A * q0
    lap_f = A * q0 * ((m @ m) / s**4 - 2 / s**2)
    R = 0.3
    fp = lambda t, ph: f(R * t * np.cos(ph), R * t * np.sin(ph))  # noqa: E731
    exact = polar_disc_integral(lambda t, ph: float(k.value(t)) * fp(t, ph))
    exact_lap = polar_disc_integral(lambda t, ph: float(k.laplacian(t)) * fp(t, ph)) / R**2
    bias = 0.5 * R**2 * k.k2 * lap_f
    assert exact == pytest.approx(f0 + bias, abs=0.1 * abs(bias))
    assert exact_lap == pytest.approx(lap_f, rel=0.1)
    rng = np.random.default_rng(777)
    pts, Z = sample_field(f, 1.0 + A, R, 1_000_000, rng)
    est, se, lest, lse = kernel_estimates(k, pts, Z, R)
    assert abs(bias) > 10 * se
    assert est == pytest.approx(exact, abs=4 * se)
    assert lest == pytest.approx(exact_lap, abs=4 * lse)


# --- the device's polynomials -----------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_device_kernel_eval(device, name):
    """cl/smoothing.h with the defines of smoothing.defines() evaluates the same K and dK as the host.
    Tolerance: 1e-5 of the kernel's largest |value| (float32 Horner over O(1) coefficients loses
    ~1e-6 relative; relative-to-value would be meaningless near the zeros at the rim)."""
    k = KERNELS[name]
    lk = k if k.smooth else KERNELS["biweight"]
    kern = device.kernel(TEST_CL, "t_kernel_eval", smoothing.defines(k, lk))
    t = np.concatenate([np.linspace(0, 1, 1001), np.random.default_rng(3).uniform(0, 1, 3000)]).astype(np.float32)
    n = len(t)
    vb, lb = device.empty(4 * n), device.empty(4 * n)
    device.launch(kern, n, device.to_device(t), vb, lb)
    v = device.read(vb, n, np.float32)
    lap = device.read(lb, n, np.float32)
    tt = t.astype(np.float64)
    hv = k.value(tt)
    hl = lk.laplacian(tt)
    np.testing.assert_allclose(v, hv, rtol=0, atol=1e-5 * np.abs(hv).max())
    np.testing.assert_allclose(lap, hl, rtol=0, atol=1e-5 * np.abs(hl).max())
