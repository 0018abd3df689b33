"""The error bound: Laplacian, bias, variance of bias-corrected samples, Student-t interval, and
the image aggregates that decide termination.

Per pixel after i passes (``docs/error-framework.md`` derives each step):

* Laplacian ``DL_i`` = mean of the per-pass Laplacian estimates (own radius schedule);
* bias ``B_i = 1/2 k2 DL_i Rbar^2`` with ``Rbar^2`` the mean of the per-pass R_j^2, which is the
  radius that matches the estimator for both schedules (see ``Progressive.bias_radius_sq``); with
  paired samples the bias is the mean of the per-pass biases ``1/2 k2 R_j^2 DL_j``;
* samples ``X_j = L_j - c R_j^2`` with ``c = 1/2 k2 DL_i``; their sample variance ``V_i`` from
  the running sums (``sum X = S_L - c S_R2``, ``sum X^2 = S_LL - 2c S_RL + c^2 S_R4``);
* noise bound ``E_i = t(nu, 1 - beta/2) sqrt(V_i / i)`` with **nu = i - 1** degrees of freedom
  (the textbook choice for a sample variance; the seed writes nu = i, which is less conservative);
* error bound ``|B_i| + E_i`` at confidence 1 - beta.

Everything is computed for RGB and for Rec. 709 luminance (the last channel, index 3; a
luminance-only view of the statistics gives (P, 1) arrays holding just that channel). The bound is not
reported (NaN) before 2 passes: a sample variance needs two samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from . import lazy
from .progressive import LUMA, Progressive

METRICS = ("mean", "median", "p95", "max")
CHANNELS = ("luminance", "rgb")


def percentiles(v, qs=(50, 95)) -> list[float]:
    """``np.percentile(v, qs)`` (method "linear") of a 1-d array of finite values, the same doubles,
    without its cost at start-up: ``np.percentile`` picks its order statistics' indices with
    ``np.unique``, whose first call imports ``numpy.ma`` (20-25 ms, once per process: a tenth of
    ppm-cl's own imports). The steps are numpy's (``_quantile``, numpy 1.22-2.x): virtual index
    ``(n - 1) q`` with ``q = qs / 100``, its floor ``i`` and ``i + 1`` (both the last element from
    ``n - 1`` on), the order statistics by ``np.partition``, and ``_lerp``: ``a + (b - a) g``, or
    ``b - (b - a) (1 - g)`` where ``g = index - i >= 1/2``
    (``tests/test_estimate.py::test_percentiles_are_numpy_percentile``)."""
    v = np.asarray(v).reshape(-1)
    n = v.size
    if n == 0:
        raise ValueError("percentiles of an empty array")
    q = np.true_divide(np.asarray(qs, np.float64), 100)
    virtual = (n - 1) * q
    lo = [n - 1 if x >= n - 1 else int(np.floor(x)) for x in virtual]
    hi = [n - 1 if x >= n - 1 else i + 1 for x, i in zip(virtual, lo)]
    part = np.partition(v, sorted({0, n - 1, *lo, *hi}))
    out = []
    for x, i, j in zip(virtual, lo, hi):
        a, b = part[i], part[j]
        g = x - i if x < n - 1 else x + 1.0         # numpy's gamma there (index -1); a == b: any g gives a
        d = b - a
        out.append(float(b - d * (1 - g) if g >= 0.5 else a + d * g))
    return out


#: The two-radius check (:meth:`ErrorEstimate.structure`): flag where |mean d| is above
#: ``STRUCTURE_FRACTION`` of the bound at ``STRUCTURE_Z`` standard errors (about 1 in 10^4 by
#: noise alone on one point).
STRUCTURE_Z = 3.9
STRUCTURE_FRACTION = 1.0


@dataclass
class ErrorEstimate:
    passes: int
    confidence: float
    t_quantile: float
    radiance: np.ndarray     # (P, 4)
    laplacian: np.ndarray    # (P, 4)
    bias: np.ndarray         # (P, 4), signed
    noise: np.ndarray        # (P, 4)
    bound: np.ndarray        # (P, 4) = |bias| + noise
    bias_spread: np.ndarray  # (P, 4): the confidence half-width of the bias estimate itself
    covered: np.ndarray      # (P,) bool: pixels with a diffuse hitpoint in some pass
    curvature: np.ndarray | None = None   # (P, 4): relative bias the curvature implies at R_lap
    #: the two-radius check (:meth:`structure`): (P,) mean of d_j = (L_j - M_j) - 1/2 k2 (R_j^2 -
    #: R_lap,j^2) DL_j (luminance, photon part) and (P,) its standard error
    two_radius: np.ndarray | None = None
    two_radius_se: np.ndarray | None = None
    #: with ``photon_bound`` (:func:`estimate`): (P,) the covered pixels no photon has reached in any
    #: pass ("dark": their photon part is exactly 0 at every pass), and for those rows, in order,
    #: (k, C) their sample noise (the spread of what else they hold: emission seen, the shadow rays'
    #: direct light) and (k,) the Poisson bound on the photon part they have not seen; ``noise`` is
    #: their sum there
    dark: np.ndarray | None = None
    dark_noise: np.ndarray | None = None
    poisson: np.ndarray | None = None

    def per_pixel(self, which: str = "bound", channel: str = "luminance", relative: bool = False,
                  floor: float | None = None) -> np.ndarray:
        """One number per pixel: luminance, or the largest RGB channel; optionally relative to
        the pixel's radiance, with ``floor`` (default 1e-3 of the mean covered luminance) keeping
        black pixels from dividing by zero."""
        if channel == "luminance":
            v, L = np.abs(getattr(self, which)[:, -1]), np.abs(self.radiance[:, -1])
        elif channel == "rgb":
            a = np.abs(getattr(self, which))
            k = np.argmax(a[:, :3], axis=1)
            v = a[np.arange(len(a)), k]
            L = np.abs(self.radiance[np.arange(len(a)), k])
        else:
            raise ValueError(f"channel {channel!r}: choose one of {CHANNELS}")
        if relative:
            if floor is None:
                floor = self.relative_floor()
            v = v / np.maximum(L, floor)
        return v

    def relative_floor(self) -> float:
        """The floor of the relative error's denominator: 1e-3 of the mean covered luminance."""
        m = np.abs(self.radiance[self.covered, -1]).mean() if self.covered.any() else 1.0
        return 1e-3 * m

    def summary(self, which: str = "bound", channel: str = "luminance", relative: bool = False,
                floor: float | None = None) -> dict:
        """mean, median, p95 and max over covered pixels (NaN before the bound exists)."""
        v = self.per_pixel(which, channel, relative, floor)[self.covered]
        if v.size == 0 or not np.all(np.isfinite(v)):
            return {m: float("nan") for m in METRICS}
        med, p95 = percentiles(v, (50, 95))
        return {"mean": float(v.mean()), "median": float(med), "p95": float(p95), "max": float(v.max())}

    def summaries(self, which=("bound", "bias", "noise"), channel: str = "luminance",
                  relative: bool = False) -> dict:
        """:meth:`summary` of each of ``which``, the relative floor computed once."""
        floor = self.relative_floor() if relative else None
        return {w: self.summary(w, channel, relative, floor) for w in which}

    def flagged(self, shape: tuple[int, int] | None = None, threshold: float = 0.03,
                min_neighbours: int = 1, dilate: int = 1) -> np.ndarray:
        """(P,) pixels where the bound's own assumption -- radiance locally quadratic over the
        kernels' support -- is not to be trusted (docs/validation.md, section 4).

        The test is the curvature ratio ``kappa = 1/2 k2 R_lap^2 |DL|_lo / max(|L|, 0.05 mean L)``
        (``|DL|_lo`` the lower confidence limit of the Laplacian's magnitude, so noise alone does
        not raise it): the relative change the measured curvature implies across the Laplacian's
        own disc. Above ``threshold`` (3 %) the second-order bias model fails, as it does along
        shadow and caustic edges, where the true bias is first order in R. With the image
        ``shape`` (H, W), pixels with fewer than ``min_neighbours`` flagged neighbours are
        dropped (an edge is a line; Laplacian noise makes isolated pixels) and the mask grows by
        ``dilate`` pixels (the Laplacian of a smoothed step crosses zero on the edge itself).
        On the fail-* scenes this flags 74-80 % of the pixels outside their 99 % bound, and
        outside the mask the 99 % bound holds at its nominal rate; it does not see rare events
        (a sliver of a tiny lamp) or few-pass non-normal samples."""
        if self.curvature is None:
            return np.zeros_like(self.covered)
        with np.errstate(invalid="ignore"):
            raw = self.covered & (np.nan_to_num(self.curvature[:, -1], nan=0.0) > threshold)
        if shape is not None:
            img = raw.reshape(shape)
            if min_neighbours > 0:
                img = img & (box3_count(img) >= min_neighbours + 1)
            if dilate > 0:
                img = dilate_cross(img, dilate)
            raw = self.covered & img.ravel()
        return raw

    def structure(self, z: float = STRUCTURE_Z, fraction: float = STRUCTURE_FRACTION) -> np.ndarray:
        """(P,) points whose radiance is **not** locally quadratic between the two radii, though
        the Laplacian cannot see it: structure finer than the Laplacian's disc (docs/validation.md
        section 6, the headlamp's rings).

        Where radiance is quadratic over the Laplacian's disc, the radiance kernel's estimate at
        R and at R_lap differ by their biases only: E[L_j - M_j] = 1/2 k2 (R_j^2 - R_lap,j^2) DL.
        So the per-pass d_j = (L_j - M_j) - 1/2 k2 (R_j^2 - R_lap,j^2) DL_j have mean 0, and are
        independent between passes (one set of photons each, both radii). A point is flagged when
        the lower ``z``-sigma limit of |mean d| exceeds ``fraction`` of its bound: the radius
        dependence that nothing in the bias model explains is then as large as the error bound
        claims to be, so the bound does not know."""
        if self.two_radius is None or self.two_radius_se is None or self.passes < 3:
            return np.zeros_like(self.covered)
        with np.errstate(invalid="ignore"):
            lo = np.abs(self.two_radius) - z * self.two_radius_se
            return self.covered & (lo > fraction * self.bound[:, -1])       # NaN compares False

    def bias_uncertain(self) -> np.ndarray:
        """(P,) pixels whose bias estimate's own confidence half-width exceeds the whole bound
        (fires with ``samples='pooled'``; with paired samples that spread is inside the noise)."""
        with np.errstate(invalid="ignore"):
            return self.covered & ~(self.bias_spread[:, -1] <= self.bound[:, -1])


SAMPLES = ("paired", "pooled")


def box3_count(img: np.ndarray) -> np.ndarray:
    """(H, W) int: the True pixels of the 3x3 box around each pixel of the bool image (itself
    included, outside the image False): ``9 * ndimage.uniform_filter(img, 3, mode="constant")``
    in integers, without scipy.ndimage's 0.35 s import (tests/test_flagging.py compares them)."""
    h, w = img.shape
    p = np.pad(img.astype(np.int16), 1)
    return sum(p[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3))


def dilate_cross(img: np.ndarray, iterations: int) -> np.ndarray:
    """``ndimage.binary_dilation(img, iterations=iterations)`` (the 4-neighbour cross, outside the
    image False), ``iterations >= 1``."""
    for _ in range(int(iterations)):
        p = np.pad(img, 1)
        img = p[1:-1, 1:-1] | p[:-2, 1:-1] | p[2:, 1:-1] | p[1:-1, :-2] | p[1:-1, 2:]
    return img


def photon_part(L: np.ndarray, direct_sum: np.ndarray, passes: int) -> np.ndarray:
    """(P, C): the mean estimate ``L`` ((P, 4) RGB and luminance, or (P, 1) luminance) less the mean
    of the direct term (``direct_sum / passes``, (P, 3) RGB): what went through the radius."""
    d = direct_sum / passes
    out = L.copy()
    out[:, -1] -= d @ LUMA
    if L.shape[1] == 4:
        out[:, :3] -= d
    return out


def estimate(prog: Progressive, k2: float, confidence: float = 0.9, samples: str = "paired",
             photon_bound: float | None = None, curvature_of: str = "radiance") -> ErrorEstimate:
    """The per-pixel error estimate after ``prog.state.passes`` passes.

    ``samples`` chooses the bias-corrected samples whose spread gives the noise bound:

    * ``paired`` (default): ``X_j = L_j - 1/2 k2 R_j^2 DL_j``, each pass corrected with its own
      Laplacian estimate. The passes are independent, so the X_j are i.i.d. and their sample
      variance also carries the noise of the bias estimate itself.
    * ``pooled`` (the design note's first formulation): ``X_j = L_j - 1/2 k2 R_j^2 DL_i`` with the
      current mean Laplacian for every pass. It ignores the bias estimate's own noise, which on
      ``point-plane`` makes the centred interval cover less than its nominal rate (see
      docs/error-framework.md).

    ``photon_bound`` = K(0) times the largest flux one photon carries: in pixels that saw a
    hitpoint but not a single photon in i passes (``dark``) the photon part is 0 at every pass, and
    its zero sample variance says nothing about it. There, with confidence 1 - beta the expected
    photon count over all passes is at most -ln(beta) (Poisson), so the photon part is at most
    U = W K(0) Phi (-ln beta) / sum_j R_j^2 (W the mean eye weight), and their noise bound is U plus
    the sample noise of the rest of their estimate (emission seen; with ``direct_light = "rays"``
    the shadow rays' direct light, which varies with the hitpoint across the pixel): the two errors
    add. Without it such pixels would report a bound of exactly 0 (or only the direct light's
    noise). The mean-error target counts the dark pixels' photon parts jointly instead
    (``termination.mean_error_estimate(blind=)``), which is much tighter where many are dark.
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence = {confidence}: must be in (0, 1)")
    if samples not in SAMPLES:
        raise ValueError(f"samples = {samples!r}: choose one of {SAMPLES}")
    if curvature_of not in ("radiance", "photons"):
        raise ValueError(f"curvature_of = {curvature_of!r}: choose 'radiance' or 'photons'")
    # in place where it can be (a handful of (P, 4) float64 arrays at the peak, not a dozen), each
    # operation the one the formula above writes, in its order: the same bits
    s = prog.state
    i = s.passes
    L = prog.radiance()
    covered = s.n_valid > 0
    if i < 1:
        nan = np.full_like(L, np.nan)
        return ErrorEstimate(i, confidence, float("nan"), L, nan, nan, nan, nan, nan, covered)
    h = 0.5 * k2
    DL = s.s_d / i
    if samples == "paired":
        bias = np.multiply(s.s_q, h)                          # h s_q / i
        bias /= i
    else:
        bias = np.multiply(DL, h)                             # h DL Rbar^2
        bias *= prog.bias_radius_sq()[:, None]
    if i < 2:
        nan = np.full_like(L, np.nan)
        return ErrorEstimate(i, confidence, float("nan"), L, DL, bias, nan, nan, nan, covered)
    t = np.empty_like(L)                                      # scratch
    if samples == "paired":
        sx = np.multiply(s.s_q, h)                            # sx = s_l - h s_q
        np.subtract(s.s_l, sx, out=sx)
        sxx = np.multiply(s.s_lq, 2.0 * h)                    # sxx = s_ll - 2 h s_lq + h^2 s_qq
        np.subtract(s.s_ll, sxx, out=sxx)
        sxx += np.multiply(s.s_qq, h * h, out=t)
    else:
        c = np.multiply(DL, h)
        sx = np.multiply(c, s.s_r2[:, None])                  # sx = s_l - c s_r2
        np.subtract(s.s_l, sx, out=sx)
        sxx = np.multiply(c, 2.0, out=t)                      # sxx = s_ll - 2 c s_rl + c^2 s_r4
        sxx *= s.s_rl
        sxx = np.subtract(s.s_ll, sxx)
        np.multiply(c, c, out=c)
        c *= s.s_r4[:, None]
        sxx += c
        del c
    var = np.multiply(sx, sx, out=sx)                         # var = max(sxx - sx^2 / i, 0) / (i - 1)
    var /= i
    np.subtract(sxx, var, out=var)
    del sxx
    np.maximum(var, 0.0, out=var)
    var /= i - 1
    tq = lazy.t_quantile(1.0 - (1.0 - confidence) / 2.0, i - 1)
    var /= i                                                  # noise = tq sqrt(var / i)
    noise = np.sqrt(var, out=var)
    noise *= tq
    dark = dark_noise = up = None
    if photon_bound is not None:
        dark = covered & (s.s_count == 0)
        w = s.s_wy[dark] / np.maximum(s.n_valid[dark], 1)
        up = w * photon_bound * -np.log(1.0 - confidence) / np.maximum(s.s_r2[dark], 1e-300)
        dark_noise = noise[dark]
        noise[dark] = dark_noise + up[:, None]
    se_d = np.multiply(s.s_d, s.s_d)                          # var_d = max(s_dd - s_d^2 / i, 0) / (i - 1)
    se_d /= i
    np.subtract(s.s_dd, se_d, out=se_d)
    np.maximum(se_d, 0.0, out=se_d)
    se_d /= i - 1
    se_d /= i                                                 # se_d = sqrt(var_d / i)
    np.sqrt(se_d, out=se_d)
    spread = h * prog.bias_radius_sq()[:, None] * tq * se_d
    lap_lo = np.abs(DL)                                       # max(|DL| - tq se_d, 0)
    lap_lo -= np.multiply(se_d, tq, out=t)
    del se_d
    np.maximum(lap_lo, 0.0, out=lap_lo)
    ref = L if curvature_of == "radiance" else photon_part(L, s.direct_sum, i)
    Lc = np.abs(ref[covered, -1]).mean() if covered.any() else 1.0
    curvature = np.multiply(h * prog.radii()[1][:, None], lap_lo, out=lap_lo)
    curvature /= np.maximum(np.abs(ref, out=t), 0.05 * Lc + 1e-300, out=t)
    del t
    if any(a.any() for a in (s.s_a, s.s_b, s.s_aa, s.s_bb, s.s_ab)):
        d_mean = (s.s_a - h * s.s_b) / i
        d_ss = s.s_aa - 2.0 * h * s.s_ab + h * h * s.s_bb - i * d_mean * d_mean
        d_se = np.sqrt(np.maximum(d_ss, 0.0) / (i - 1) / i)
    else:       # no two-radius sums (the image's: no lap_k): exactly what the lines above give, unevaluated
        d_mean, d_se = np.zeros_like(s.s_a), np.zeros_like(s.s_a)
    bound = np.abs(bias)
    bound += noise
    return ErrorEstimate(i, confidence, tq, L, DL, bias, noise, bound, spread, covered, curvature, d_mean, d_se,
                         dark, dark_noise, up)
