"""Termination targets and stop prediction: the image's *actual* mean error, next to the bound.

Two kinds of target (the run loop and the CLI name them; sensors, i.e. any pixel subset, get the
same two through ``pixels=``):

* **bound**: an aggregate (mean / median / p95 / max) of the per-pixel bounds ``|B_i| + E_i``
  (``ErrorEstimate.summary``). Each pixel is within its bound at the confidence; the mean of the
  90 % bounds is therefore about twice the mean actual error (Gaussian noise: the 90 % half-width
  is 1.645 sigma, the mean absolute error 0.798 sigma), which is what the issue measured (mean
  bound 0.0995, mean actual error 0.046-0.047).
* **mean-error**: an estimate of the image's actual mean absolute (or relative) error,
  ``M_act = mean_p |L_i,p - L_p|`` over the covered pixels, with an upper confidence limit.
  "Stop at 10 %" stops once ``upper <= 0.1``: the actual mean error is then at most 10 % with the
  chosen confidence, and close to it (``upper - value`` is a sampling term of order 1/sqrt(P)).

Derivation of ``mean_error_estimate`` (per pixel p; i passes, nu = i - 1)
----------------------------------------------------------------------------
The displayed radiance is ``L_i = L + beta + u`` with ``beta`` the true bias and
``u ~ N(0, sigma_u^2)``; its expected absolute error is the folded-normal mean
``m(beta, sigma_u) = E|beta + sigma_u Z|`` (:func:`expected_abs_error`). The framework observes
``B = beta + w`` (the bias estimate, ``w ~ N(0, tau^2)``, ``tau = bias_spread / t``) and
``s^2 = V_i / i = (noise / t)^2``, a sample variance with nu degrees of freedom of the
bias-corrected samples, so ``E s^2 = sigma_u^2 + tau^2`` with paired samples (each pass corrected
by its own Laplacian, independent of its radiance noise; ``sigma_u^2`` with pooled samples).

1. Bias noise, exactly: ``E_w m(B, sigma') = m(beta, sqrt(sigma'^2 + tau^2))`` (a sum of
   independent normals), so ``sigma'^2 = s^2 - 2 tau^2`` (paired; ``s^2 - tau^2`` pooled) removes
   the inflation of ``|B|`` by the Laplacian's noise (clipped at 0: then ``|B|``, conservative).
2. Noise-estimate uncertainty, exactly: ``s' = sigma' chi_nu / sqrt(nu)``, and a standard normal is
   ``Z = (chi_nu / sqrt(nu)) Y`` with ``Y = +-sqrt(nu U)``, ``U ~ Beta(1/2, (nu - 1)/2)``
   independent of ``chi_nu`` (a coordinate of a uniform point on the sphere). Hence
   ``E_Y |B + s' Y|`` is an unbiased (Rao-Blackwell, UMVU) estimate of ``m``; it has a closed form
   (:func:`unbiased_abs_error`), equals ``max(|B|, s')`` at nu = 1 and tends to ``m(B, s')`` as
   nu -> oo.
3. Image: ``value = mean_p m_hat_p`` (relative: each divided by ``max(|L_p|, floor)``, the floor of
   ``ErrorEstimate.per_pixel``). Given the estimates the pixels are independent, so
   ``Var(M_act - value) = sum_p [Var|e_p| + Var m_hat_p] / P^2``. ``Var|e_p| = beta^2 + sigma_u^2
   - m^2`` is estimated by ``B^2 + s^2 - 2 tau^2 - m_hat^2 + Var m_hat`` (``E m_hat^2 = m^2 +
   Var m_hat``; without that term the z-scores' sd was 1.06-1.08), and by the delta method
   ``Var m_hat = (2 phi(r))^2 s'^2 (1/c4^2 - 1) + (2 Phi(r) - 1)^2 tau^2``, ``r = |B| / s'``
   (``c4 = E chi_nu / sqrt(nu)``). ``upper = value + z_conf SE``, one-sided (``footprint`` > 1
   multiplies the variance where neighbouring pixels share photons).

Why not plug in: the chi^2 spread of each pixel's ``s`` averages out over the image, but the *bias*
of a plug-in does not, and it is the dominant term (the random part falls as 1/sqrt(P)). At B = 0
the normal plug-in ``m(B, s)`` is low by ``1 - c4``: 7.9 % at i = 4, 2.7 % at i = 10, 0.8 % at
i = 32; the Student-t predictive ``E|B + s T_nu|`` (:func:`expected_abs_error` with ``nu``, the
mean of the scaled t variable) is high by ``c4 E|T_nu| / sqrt(2/pi) - 1``: +27 % at i = 4, +3.6 %
at i = 16. It is a Bayesian predictive, not an estimate of the frequentist error; the estimator
above is exact for every nu.

Measured (tests/test_termination.py: 400 images of 500 pixels, through ``Progressive.update``,
per-pass noise ~ 1/R_j, |bias| / noise from 0 to 8 (median 0.43, 10 % without bias), the bias
estimate's per-pass noise 0.03-1.4 times the radiance's (5-95 %)): over all 200 000 pixels ``value`` is +1.8 / +0.2 / +0.1 % off the known expected mean
error at i = 2 / 4 / 16 (normal plug-in -9.8 / -4.3 / -0.8 %, t plug-in - / +24 / +3.3 %, no bias
-16 / -17 / -17 %, bias noise not deconvolved +7.8 / +5.1 / +1.8 %); per image ``upper >= actual``
in 96 / 92.5 / 92 % at 90 % (the normal plug-in: 59 % at i = 4; ``upper = value``: 53-65 %);
``se`` is ~4 % of ``value`` per 500-pixel image and ~0.1 % over 200 000 pixels.
Assumptions: Gaussian per-pass samples, independent pixels, the bias model (it fails on the
``flagged`` pixels, where the bound fails too), and radiance noise independent of the Laplacian's.

4. Pixels no photon has reached (``blind=``): their photon part is exactly 0, so its error is
   the photon light itself, whose unbiased estimate from a count of 0 is 0; it adds 0 to
   ``value`` and ``se`` (the rest of such a pixel -- emission, the shadow rays' direct light --
   counts by its own spread) and the photon parts' joint Poisson limit to ``upper`` (see
   :func:`mean_error_estimate`). Without this, the Laplacian's bias estimate (from a 3x larger
   disc reaching lit neighbours) and the Poisson *bound* in their noise made the relative mean
   error of shadowed scenes 3-7x too large.
5. Flagged pixels (``flagged=``, ``ErrorEstimate.flagged()``: the bias model is not trusted there)
   count at their bound ``|B| + E`` in ``upper`` (``value`` keeps m_hat): on the Cornell boxes their
   error, 15-30 % of the image's, is underestimated by 14-50 %, and without this the actual error
   was above ``upper`` at 54-91 % of the passes after 16.

Measured on renders against independent references (``scripts/speed_accuracy.py --termination``,
docs/validation.md): actual / value 0.99-1.00 on point-plane and sphere-point at every pass,
1.00 on the Cornell boxes up to 64 passes and 1.02-1.07 after (edge leaks the bias model does not
see, which item 5 covers in ``upper``); the actual error is above ``upper`` at 0-21 % of the passes
on the smooth scenes against a
nominal 10 %, because neighbouring pixels share photons (z-scores' sd 1.1-1.4 over 8 seeds on
point-plane: a footprint of 1.3-2; ``se`` is 1-2 % of the value there, so it moves a stop by < 1 %).

Stop prediction (:class:`StopPredictor`)
----------------------------------------
With the global schedule ``R_j^2 = R_1^2 f_j``, ``f_j = prod_{k<j} (k + alpha)/(k + 1)``
(``progressive.schedule_factor``), the bias after i passes is ``1/2 k2 DL mean_j R_j^2 = A F_i``
with ``F_i = (1/i) sum_j f_j``; a pass's kernel-estimate variance is proportional to ``1/R_j^2``,
so the mean's standard error is ``C sqrt(G_i)``, ``G_i = (1/i^2) sum_j 1/f_j`` (both sums in
closed form, :func:`schedule_sums`), and the logged noise aggregate (mean of ``t s``) is
``C t_nu c4_nu sqrt(G_i)``. ``A`` and ``C`` are fitted by non-negative least squares (relative
residuals) on the logged bias and noise aggregates; for a quantile metric (median, p95, max) the
noise aggregate also carries the chi_nu spread of ``s``, fitted as two more non-negative terms
``(C2 / sqrt(nu) + C3 / nu) t c4 sqrt(G_i)`` that vanish as i grows. The target is modelled as
``kappa Psi_i``, ``Psi`` being what the target is made of (``A F + C t c4 sqrt G`` for the bound,
``m(A F, C sqrt G)`` for the mean error) and ``kappa`` (1 for the mean bound; ~1.09 for the mean
error's upper in the tests) how the pixels' spread enters the aggregate, fitted on log residuals
weighted by nu. The predicted pass is the first where ``kappa Psi <= threshold``; its interval
scales the level by ``exp(+-z rho)`` (``rho`` the weighted RMS log residual, at least
``residual_floor`` = 1 %, i.e. about +-5 % in passes at 90 %) joined with the prediction of a fit to
the later half of the records (a heuristic: the residuals of running means are correlated). With
alpha = 2/3 both parts fall as i^(-1/3) asymptotically, so the total alone cannot separate them;
fitting them separately follows the small-i terms (t, c4, the discrete sums) that bend a log-log
line. The noise also gets a pixel-sampling term ``D t c4 / sqrt(i)`` (``pixel_noise``): the jittered
eye ray's own spread over an emitter's edge or a sub-pixel texture has a per-pass variance that
does not grow as R_j shrinks; on the Cornell boxes and fail-stripes the logged noise falls as
i^-0.42..-0.47 against sqrt(G_i)'s i^-0.34, and with the term (and the blind pixels above) the
predictions after 50 % of the passes within +-25 % went from 27 / 54 to 36 / 45 runs (after 10 % the two shapes cannot be told
apart yet). Measured on a 4000-pixel synthetic run (tests): after 10 % / 20 % of the passes to a crossing
at pass 200 or 360, the mean bound is predicted to +0.5 / +0.5 %, the p95 bound to -4 / -5 %, the
mean error's upper to -2.5 / -1.5 %; a log-log line through the later half of the same records is
off by -20 / -9 % (mean bound). The per-pixel schedule (classic PPM) has the same exponents
asymptotically and uses the same model.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import lazy
from .estimate import ErrorEstimate

# imported at first use: scipy.stats and scipy.optimize cost about 1 s of start-up (ppm_cl/lazy.py)
optimize, special, stats = (lazy.module(f"scipy.{m}") for m in ("optimize", "special", "stats"))

TARGETS = ("bound", "mean-error")
SQRT_2_PI = math.sqrt(2.0 / math.pi)


# ---------------------------------------------------------------------------------------------
# per pixel
# ---------------------------------------------------------------------------------------------
def expected_abs_error(bias, sigma, nu: float | None = None) -> np.ndarray:
    """``E|b + sigma Z|``, Z standard normal (``nu`` None or inf): the folded-normal mean
    ``sigma sqrt(2/pi) exp(-b^2 / 2 sigma^2) + |b| erf(|b| / (sigma sqrt 2))``; or, with ``nu > 1``,
    ``E|b + sigma T_nu|`` for a Student-t ``T_nu``:
    ``|b| (2 F_nu(a) - 1) + 2 sigma (nu + a^2) f_nu(a) / (nu - 1)``, ``a = |b| / sigma``
    (at b = 0: ``sigma E|T_nu| = 2 sigma sqrt(nu) Gamma((nu+1)/2) / (sqrt(pi) (nu-1) Gamma(nu/2))``).
    Exact at sigma = 0 (``|b|``) and b = 0, finite for any ratio; NaN only where an input is NaN."""
    b = np.abs(np.asarray(bias, np.float64))
    s = np.asarray(sigma, np.float64)
    if np.any(s < 0):
        raise ValueError("sigma must be >= 0")
    b, s = np.broadcast_arrays(b, s)
    pos = s > 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a = np.where(pos, b / np.where(pos, s, 1.0), np.inf)
        if nu is None or np.isinf(nu):
            out = b * special.erf(a / math.sqrt(2.0)) + s * SQRT_2_PI * np.exp(-0.5 * a * a)
        else:
            if not nu > 1:
                raise ValueError(f"nu = {nu}: E|T_nu| is finite only for nu > 1")
            at = np.where(pos, a, 0.0)
            tail = np.exp(stats.t.logpdf(at, nu) + np.logaddexp(math.log(nu), 2.0 * np.log(np.maximum(at, 1e-300))))
            out = b * (2.0 * stats.t.cdf(at, nu) - 1.0) + np.where(pos, 2.0 * s * tail / (nu - 1.0), 0.0)
            out = np.where(pos, out, b)
    out = np.where(np.isnan(b) | np.isnan(s), np.nan, out)
    return out


def c4(nu) -> np.ndarray:
    """``E sqrt(chi^2_nu / nu)``: the mean of a sample standard deviation over sigma (nu = i - 1)."""
    nu = np.asarray(nu, np.float64)
    return np.exp(0.5 * np.log(2.0 / nu) + special.gammaln((nu + 1.0) / 2.0) - special.gammaln(nu / 2.0))


def t_abs_mean(nu) -> np.ndarray:
    """``E|T_nu|`` = 2 sqrt(nu) Gamma((nu+1)/2) / (sqrt(pi) (nu-1) Gamma(nu/2)), nu > 1."""
    nu = np.asarray(nu, np.float64)
    g = np.exp(special.gammaln((nu + 1) / 2) - special.gammaln(nu / 2))
    return 2.0 * np.sqrt(nu) * g / (math.sqrt(math.pi) * (nu - 1))


def unbiased_abs_error(bias, s, nu: float) -> np.ndarray:
    """Unbiased estimate of ``E|b + sigma Z|`` from ``s`` with ``s^2 ~ sigma^2 chi^2_nu / nu``
    (independent of b): ``E_Y |b + s Y|``, ``Y = +-sqrt(nu U)``, ``U ~ Beta(1/2, (nu - 1)/2)``,

        |b| I_c(1/2, (nu-1)/2) + 2 s sqrt(nu) (1 - c)^((nu-1)/2) / ((nu - 1) B(1/2, (nu-1)/2)),

    ``c = min(b^2 / (nu s^2), 1)``; ``max(|b|, s)`` at nu = 1. Because ``s Y`` has exactly the law
    of ``sigma Z``, the expectation over s is the folded-normal mean for every (b, sigma, nu)."""
    if not nu >= 1:
        raise ValueError(f"nu = {nu}: needs nu >= 1 (two passes)")
    b = np.abs(np.asarray(bias, np.float64))
    s = np.asarray(s, np.float64)
    if np.any(s < 0):
        raise ValueError("s must be >= 0")
    b, s = np.broadcast_arrays(b, s)
    if nu == 1:
        return np.maximum(b, s)
    pos = s > 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a = b / np.where(pos, s, 1.0)          # the ratio first: s^2 may underflow
        c = np.where(pos, np.minimum(a * a / nu, 1.0), 1.0)
    k = (nu - 1.0) / 2.0
    logB = special.gammaln(0.5) + special.gammaln(k) - special.gammaln(k + 0.5)
    coef = 2.0 * math.sqrt(nu) * math.exp(-logB) / (nu - 1.0)
    out = b * special.betainc(0.5, k, c) + coef * s * (1.0 - c) ** k
    return np.where(np.isnan(b) | np.isnan(s), np.nan, out)


def sigma_from_estimate(est: ErrorEstimate) -> tuple[np.ndarray, np.ndarray, int]:
    """``(s, tau, nu)`` from an :class:`ErrorEstimate`: ``s = noise / t = sqrt(V_i / i)`` (the
    standard error of the bias-corrected mean), ``tau = bias_spread / t`` (the standard error of the
    bias estimate) and ``nu = passes - 1``. Pixels whose noise is the no-photon Poisson bound get
    that bound over t, a conservative s."""
    t = est.t_quantile
    if not np.isfinite(t) or est.passes < 2:
        nan = np.full_like(np.asarray(est.radiance, float), np.nan)
        return nan, nan, max(est.passes - 1, 0)
    return est.noise / t, est.bias_spread / t, est.passes - 1


# ---------------------------------------------------------------------------------------------
# the image
# ---------------------------------------------------------------------------------------------
@dataclass
class MeanError:
    """The estimated actual mean error over the selected covered pixels and its upper limit."""

    value: float            # mean over pixels of the unbiased per-pixel expected |error|
    upper: float            # value + z_conf * se: the actual mean error is <= upper at `confidence`
    se: float               # standard error of (actual mean error - value)
    confidence: float
    passes: int
    pixels: int             # covered pixels in the mean
    relative: bool
    channel: str
    per_pixel: np.ndarray | None = field(default=None, repr=False)   # (P,) m_hat (relative if asked)
    blind: int = 0          # pixels in the mean that no photon (and no emission) has reached
    blind_upper: float = 0.0   # their share of ``upper``: the joint Poisson limit of their radiance
    flagged: int = 0        # flagged pixels in the mean (the bias model is not trusted there)
    flagged_upper: float = 0.0  # their share of ``upper``: their bound |B| + E in place of m_hat

    def as_dict(self) -> dict:
        """For the JSON-lines log: ``rec["mean_error"] = me.as_dict()``."""
        return {"value": self.value, "upper": self.upper, "se": self.se, "confidence": self.confidence,
                "pixels": self.pixels, "relative": self.relative, "channel": self.channel,
                "blind": self.blind, "blind_upper": self.blind_upper, "flagged": self.flagged,
                "flagged_upper": self.flagged_upper}


def _as_estimate(x) -> ErrorEstimate:
    if isinstance(x, ErrorEstimate):
        return x
    if not isinstance(x, Mapping):
        raise TypeError("mean_error_estimate takes an ErrorEstimate or a mapping of arrays")
    d = dict(x)
    bias = np.asarray(d["bias"], np.float64)
    if bias.ndim == 1:
        bias = bias[:, None]
    passes = int(d["passes"])
    conf = float(d.get("confidence", 0.9))
    t = lazy.t_quantile(1.0 - (1.0 - conf) / 2.0, passes - 1) if passes >= 2 else float("nan")
    col = lambda a: (lambda v: v[:, None] if v.ndim == 1 else v)(np.asarray(a, np.float64))  # noqa: E731
    if "sigma" in d:
        noise = col(d["sigma"]) * t
    else:
        noise = col(d["noise"])
        t = float(d.get("t_quantile", t))
    spread = col(d["bias_sigma"]) * t if "bias_sigma" in d else col(d.get("bias_spread", np.zeros_like(bias)))
    radiance = col(d.get("radiance", np.ones_like(bias)))
    covered = np.asarray(d.get("covered", np.ones(len(bias), bool)), bool)
    nan = np.full_like(bias, np.nan)
    return ErrorEstimate(passes, conf, t, radiance, nan, bias, noise, np.abs(bias) + noise, spread, covered)


def mean_error_estimate(estimate_or_arrays, channel: str = "luminance", relative: bool = False,
                        confidence: float | None = None, pixels=None, samples: str = "paired",
                        footprint: float = 1.0, keep_per_pixel: bool = False, blind=None,
                        flagged=None) -> MeanError:
    """The image's actual mean absolute (``relative``: relative) error, estimated, with its
    one-sided upper confidence limit (module docstring: derivation and measured numbers).

    ``estimate_or_arrays``: an :class:`ErrorEstimate`, or a mapping with ``passes``, ``bias`` and
    either ``sigma`` (= sqrt(V/i)) or ``noise`` (+ ``t_quantile``), optionally ``bias_sigma`` (or
    ``bias_spread``), ``radiance``, ``covered``, ``confidence`` (arrays (P,) or (P, C)).
    ``channel`` and ``relative`` as in ``ErrorEstimate.per_pixel`` (rgb: the channel with the
    largest expected error; relative: the same floor). ``confidence`` of ``upper`` (default the
    estimate's). ``pixels``: a (P,) mask or indices restricting the mean (a sensor). ``samples``:
    how the estimate's noise was formed (``paired``: s^2 carries the bias noise twice over).
    ``footprint``: pixels per independent error (1: independent pixels).

    ``blind``: a (P,) mask of the covered pixels that no photon has reached in any pass
    (``outputs.blind_pixels``: ``s_count == 0``). Their photon part is exactly 0 at every pass, so
    its actual error is the photon light L_p >= 0 itself, and the count 0 is its unbiased estimate:
    the photon part adds 0 to ``value`` and to ``se`` (the Laplacian's bias estimate, gathered over
    a 3x larger disc that reaches lit neighbours, and the Poisson *bound* that ``estimate`` puts in
    their noise are no estimate of it); what else they hold -- emission seen, and with
    ``direct_light = "rays"`` the shadow rays' direct light -- counts by its own sample spread
    (``est.dark_noise``; 0 where they hold nothing else, and without it). ``upper`` gets the photon
    parts' joint Poisson limit instead: no photon landed in the union of their discs, so with
    confidence 1 - beta the expected count there is below -ln(beta), and summed over pixels, each
    photon counted in at most ``footprint`` discs, ``sum_p L_p <= footprint max_p U_p`` (U_p the
    per-pixel Poisson bound, ``est.poisson``; for a mapping, ``noise`` there); relative, each term
    is also at most 1 (``L_p / max(L, floor)``, L_p part of L), divided by the pixel's estimate
    (floored) as the rest. Measured (docs/validation.md): on ``fail-tiny-light`` (19 % of the pixels in true
    shadow) the relative ``value`` was 3.0x the actual mean error without this, 1.00x with it; on
    ``fail-caustic`` (27 %) 6.6x. ``None``: no pixel is treated so (the former behaviour).

    ``flagged``: a (P,) mask of the pixels where the bias model is not trusted
    (``ErrorEstimate.flagged()``: the curvature implies more than a 3 % change across the
    Laplacian's disc, as at shadow edges and light leaks, where the true bias is first order in R
    and the Laplacian at 3R underestimates it). ``value`` keeps its best estimate there, but
    ``upper`` counts each at its bound ``|B| + E`` where that is larger (``flagged_upper``): on the
    Cornell boxes, whose 2-5 % flagged pixels held 15-30 % of the actual mean error and were
    underestimated by 14-50 % there, the actual relative error exceeded ``upper`` at 54-91 % of the
    passes after 16; with it actual / upper is 0.93-0.97 (docs/validation.md)."""
    est = _as_estimate(estimate_or_arrays)
    conf = est.confidence if confidence is None else float(confidence)
    floor = est.relative_floor() if relative else None          # the same for every per_pixel below
    if not 0.0 < conf < 1.0:
        raise ValueError(f"confidence = {conf}: must be in (0, 1)")
    if samples not in ("paired", "pooled"):
        raise ValueError(f"samples = {samples!r}: choose paired or pooled")
    sel = est.covered.copy()
    if pixels is not None:
        p = np.asarray(pixels)
        m = np.zeros_like(sel)
        m[p] = True
        sel &= m
    n = int(sel.sum())
    s, tau, nu = sigma_from_estimate(est)
    nan = MeanError(float("nan"), float("nan"), float("nan"), conf, est.passes, n, relative, channel)
    if est.passes < 2 or n == 0:
        return nan
    b = est.bias
    tau = np.nan_to_num(tau, nan=0.0)
    bl = np.zeros_like(sel) if blind is None else (np.asarray(blind, bool).reshape(-1) & sel)
    fl = np.zeros_like(sel) if flagged is None else (np.asarray(flagged, bool).reshape(-1) & sel & ~bl)
    pois = None
    if bl.any():
        # no photon part at any pass: bias 0 and the spread of the rest (est.dark_noise, 0 without it)
        b, s, tau = b.copy(), s.copy(), tau.copy()
        b[bl] = 0.0
        tau[bl] = 0.0
        s[bl] = 0.0
        if est.dark is not None:
            pos = np.cumsum(est.dark) - 1                     # row of each dark pixel in dark_noise
            dk = bl & est.dark
            s[dk] = est.dark_noise[pos[dk]] / est.t_quantile
            if not (bl & ~est.dark).any():                   # every blind pixel has its Poisson bound
                pois = est.poisson[pos[bl]]
    k = 2.0 if samples == "paired" else 1.0
    sp2 = np.maximum(s * s - k * tau * tau, 0.0)
    sp = np.sqrt(sp2)
    mhat = unbiased_abs_error(b, sp, nu)
    # variance of (|e| - m_hat) per pixel and channel
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(sp > 0, np.abs(b) / np.where(sp > 0, sp, 1.0), np.inf)
    cc = float(c4(nu))
    var_m = (2.0 * lazy.norm_pdf(r)) ** 2 * sp2 * (1.0 / cc ** 2 - 1.0) \
        + (2.0 * lazy.norm_cdf(r) - 1.0) ** 2 * tau * tau
    # E[B^2 + s^2 - k tau^2] = beta^2 + sigma_u^2 = E e^2, and E[m_hat^2] = m^2 + Var m_hat
    var_e = np.maximum(b * b + s * s - k * tau * tau - mhat * mhat + var_m, 0.0)
    var = var_e + var_m
    e2 = dataclasses.replace(est, bound=mhat)
    v = e2.per_pixel("bound", channel, relative, floor)
    if channel == "rgb":
        kk = np.argmax(np.abs(mhat[:, :3]), axis=1)
        var_sel = var[np.arange(len(var)), kk]
    else:
        var_sel = var[:, -1]
    if relative:
        a = e2.per_pixel("bound", channel, False)
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(a > 0, v / np.where(a > 0, a, 1.0), 0.0)
        var_sel = var_sel * scale * scale
    vs = v[sel]
    if not np.all(np.isfinite(vs)):
        return nan
    value = float(vs.mean())
    se = float(math.sqrt(max(footprint, 1.0) * np.nansum(var_sel[sel])) / n)
    extra = 0.0
    if bl.any():
        if pois is None:                 # no separate Poisson bounds (a mapping): noise is that bound
            u = est.per_pixel("noise", channel, relative, floor)[bl]
        else:                            # the photon part's Poisson bound, relative to the pixel's estimate
            u = pois.copy()
            if relative:
                Lb = np.abs(est.radiance[bl, -1] if channel == "luminance" else est.radiance[bl, :3].min(axis=1))
                u /= np.maximum(Lb, floor)
        u = u[np.isfinite(u)]
        if u.size:
            total = max(footprint, 1.0) * float(u.max())
            extra = (min(total, float(u.size)) if relative else total) / n
    flag_extra = 0.0
    if fl.any():
        bnd = est.per_pixel("bound", channel, relative, floor)[fl]
        gap = np.where(np.isfinite(bnd), bnd - v[fl], 0.0)
        flag_extra = float(np.maximum(gap, 0.0).sum()) / n
    upper = value + lazy.norm_ppf(conf) * se + extra + flag_extra
    return MeanError(value, upper, se, conf, est.passes, n, relative, channel, v if keep_per_pixel else None,
                     int(bl.sum()), extra, int(fl.sum()), flag_extra)


# ---------------------------------------------------------------------------------------------
# the schedule
# ---------------------------------------------------------------------------------------------
def schedule_sums(i, alpha: float = 2 / 3) -> tuple[np.ndarray, np.ndarray]:
    """``(F_i, G_i)`` for the global schedule ``f_j = R_j^2 / R_1^2 = Gamma(j + alpha) /
    (Gamma(1 + alpha) Gamma(j + 1))``: ``F_i = (1/i) sum_{j<=i} f_j`` (the bias radius over R_1^2) and
    ``G_i = (1/i^2) sum_{j<=i} 1/f_j`` (the variance of the mean over one pass's at R_1), in closed
    form (sums of gamma ratios telescope): ``sum_{j=1}^i f_j = (Gamma(i + 1 + alpha) / (alpha Gamma(i + 1))
    - Gamma(alpha)) / Gamma(1 + alpha)`` and ``sum_{j=1}^i 1/f_j = Gamma(1 + alpha) ((Gamma(i + 2) /
    Gamma(i + alpha) - 1/Gamma(alpha - 1)) / (2 - alpha) - 1/Gamma(alpha))``."""
    i = np.asarray(i, np.float64)
    a = float(alpha)
    sf = (np.exp(special.gammaln(i + a + 1.0) - special.gammaln(i + 1.0)) / a - special.gamma(a)) \
        / special.gamma(1.0 + a)
    sg = special.gamma(1.0 + a) * ((np.exp(special.gammaln(i + 2.0) - special.gammaln(i + a)) - special.rgamma(a - 1.0))
                                   / (2.0 - a) - special.rgamma(a))
    return sf / i, sg / (i * i)


# ---------------------------------------------------------------------------------------------
# when the records are computed
# ---------------------------------------------------------------------------------------------
#: ``record_spacing`` when the option is not given: with an error target the stop comes less than
#: 5 % of the passes late; without one nothing stops on the records (they are the log's curve).
RECORD_SPACING_TARGET, RECORD_SPACING_NO_TARGET = 0.05, 0.25


class RecordSchedule:
    """The passes whose log record (error estimate, image aggregates, stop check) is computed.

    With spacing ``f``: pass 1, and after a recorded pass ``p`` the next is ``p + max(1, floor(f p))``
    (``f = 0``: every pass). So every pass is recorded while ``f p < 2`` (up to pass ``2/f``: 40 at
    f = 0.05, 8 at 0.25), and then the gaps grow in proportion, about ``(1 + ln(n f / 2)) / f``
    records up to pass n (f = 0.05: 51 of 64, 110 of 1000; f = 0.25: 18 of 64, 30 of 1000).

    **Overshoot.** The stop rule is exact at recorded passes. If pass ``i`` is not recorded, the
    first recorded pass after it is ``q = p + floor(f p)`` with ``p < i`` the recorded pass
    before it, so ``q - i <= floor(f p) - 1 < f i``: a target met at pass ``i`` (and still met at
    ``q``) stops the render less than ``f i`` passes later, i.e. within ``(1 + f) i`` passes
    (tests/test_termination.py checks it for every pass up to 20 000). The schedule depends on the
    pass number alone, so a seed still gives the same stop and the same image, and a resume the
    same records."""

    def __init__(self, spacing: float):
        if not 0.0 <= spacing <= 1.0:
            raise ValueError(f"record spacing {spacing}: must be in [0, 1]")
        self.spacing = float(spacing)
        self._p = 1            # a recorded pass, the largest reached so far

    def next_after(self, p: int) -> int:
        """The recorded pass after the recorded pass ``p``."""
        return int(p) + max(1, math.floor(self.spacing * p))

    def due(self, j: int) -> bool:
        """Whether pass ``j`` (1, 2, ...) is recorded."""
        j = int(j)
        if self.spacing == 0.0 or j <= 1:
            return True
        if self._p > j:                               # asked about an earlier pass: start again
            self._p = 1
        while self._p < j:
            self._p = self.next_after(self._p)
        return self._p == j

    def first_at_or_after(self, j: int) -> int:
        """The first recorded pass ``>= j``."""
        while not self.due(j):
            j += 1
        return j


# ---------------------------------------------------------------------------------------------
# stop prediction
# ---------------------------------------------------------------------------------------------
@dataclass
class Prediction:
    """When the target will be met. ``passes`` is None when there is no prediction (``reason``)."""

    passes: int | None
    passes_low: int | None = None
    passes_high: int | None = None
    seconds: float | None = None          # predicted elapsed time (the records' "time") at the stop
    seconds_low: float | None = None
    seconds_high: float | None = None
    photons: int | None = None            # predicted photons emitted at the stop
    now_pass: int | None = None
    now_seconds: float | None = None
    seconds_per_pass: float | None = None
    target: str = "bound"
    threshold: float = float("nan")
    amplitudes: dict = field(default_factory=dict)   # A, C, kappa, residual (relative RMS)
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.passes is not None

    @property
    def remaining_seconds(self) -> float | None:
        if self.seconds is None or self.now_seconds is None:
            return None
        return max(0.0, self.seconds - self.now_seconds)

    def describe(self) -> str:
        """One short line for a progress bar or a log: ``stop ~ pass 412 [380-450], 3m20s left [2m50s-3m55s]``."""
        if not self.ok:
            return f"stop: no prediction ({self.reason})"
        s = f"stop ~ pass {self.passes} [{self.passes_low}-{self.passes_high}]"
        if self.seconds is not None and self.now_seconds is not None:
            left = lambda x: _fmt_s(max(0.0, x - self.now_seconds))  # noqa: E731
            s += f", {left(self.seconds)} left [{left(self.seconds_low)}-{left(self.seconds_high)}]"
        return s

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["remaining_seconds"] = self.remaining_seconds
        return d


def _fmt_s(x: float) -> str:
    if x < 60:
        return f"{x:.0f}s"
    if x < 3600:
        return f"{int(x // 60)}m{int(x % 60):02d}s"
    return f"{int(x // 3600)}h{int(x % 3600 // 60):02d}m"


def _get(rec: Mapping, path: Sequence[str]):
    v = rec
    for k in path:
        if not isinstance(v, Mapping) or k not in v:
            return None
        v = v[k]
    return v


class StopPredictor:
    """Predicts the pass (and the time) at which a target will be met, from the log records.

    Each record (one per pass, as ``Renderer.step`` logs them) must hold ``"pass"`` (i),
    ``"photons"`` (emitted so far), ``"time"`` (elapsed seconds), the aggregates
    ``rec["bias"][metric]`` and ``rec["noise"][metric]`` (``ErrorEstimate.summary`` of ``bias``
    and ``noise``, same channel/relative as the target), and the target quantity: ``target="bound"``
    reads ``rec["error"][metric]``, ``target="mean-error"`` reads ``rec["mean_error"]["upper"]``
    (``MeanError.as_dict()``; metric is then ``mean``). ``target_field`` overrides that path.
    Records without these (no estimate yet, NaN before 2 passes) are skipped.

    ``confidence``: the bound's (its t quantile is in the noise aggregate). ``alpha``: the radius
    exponent. ``interval``: the confidence of the predicted interval, from the relative RMS of the
    target fit's residuals and the spread between fits to all and to the later half of the records
    (a heuristic: the residuals of running means are correlated)."""

    def __init__(self, threshold: float, target: str = "bound", metric: str = "mean", confidence: float = 0.9,
                 alpha: float = 2 / 3, min_records: int = 4, min_pass: int = 2, interval: float = 0.9,
                 max_passes: int = 10 ** 8, target_field: Sequence[str] | None = None,
                 residual_floor: float = 0.01, pixel_noise: bool = True):
        if target not in TARGETS:
            raise ValueError(f"target {target!r}: choose one of {TARGETS}")
        if not threshold > 0:
            raise ValueError(f"threshold = {threshold}: must be > 0")
        if not 0.0 < confidence < 1.0 or not 0.0 < interval < 1.0:
            raise ValueError("confidence and interval must be in (0, 1)")
        if not 0.0 < alpha < 1.0:
            raise ValueError(f"alpha = {alpha}: must be in (0, 1)")
        if target == "mean-error" and metric != "mean":
            raise ValueError("the mean-error target is a mean: metric must be 'mean'")
        self.threshold, self.target, self.metric = float(threshold), target, metric
        self.confidence, self.alpha, self.interval = confidence, alpha, interval
        self.min_records, self.min_pass = max(int(min_records), 3), max(int(min_pass), 2)
        self.max_passes = int(max_passes)
        self.target_field = tuple(target_field) if target_field else (
            ("error", metric) if target == "bound" else ("mean_error", "upper"))
        self.residual_floor = float(residual_floor)
        self.pixel_noise = bool(pixel_noise)
        self.records: list[dict] = []

    # model pieces ----------------------------------------------------------------------------
    def basis(self, i) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(F_i, sqrt(G_i), t_nu c4_nu) at passes i."""
        i = np.asarray(i, np.float64)
        F, G = schedule_sums(i, self.alpha)
        tq = lazy.t_quantile(1.0 - (1.0 - self.confidence) / 2.0, i - 1.0)
        return F, np.sqrt(G), tq * c4(i - 1.0)

    def _psi(self, i, A, C, C2=0.0, C3=0.0, D=0.0):
        F, g, tc = self.basis(i)
        i = np.asarray(i, float)
        if self.target == "bound":
            nu = i - 1.0
            return A * F + ((C + C2 / np.sqrt(nu) + C3 / nu) * g + D / np.sqrt(i)) * tc
        return expected_abs_error(A * F, C * g + D / np.sqrt(i))

    # the fit -----------------------------------------------------------------------------------
    def _rows(self, records):
        rows = []
        for r in records:
            i = r.get("pass")
            vals = (_get(r, ("bias", self.metric)), _get(r, ("noise", self.metric)), _get(r, self.target_field),
                    r.get("time"), r.get("photons"))
            if i is None or i < self.min_pass or any(v is None for v in vals[:3]):
                continue
            b, nz, y = (float(v) for v in vals[:3])
            if not (np.isfinite(b) and np.isfinite(nz) and np.isfinite(y)) or y <= 0 or b < 0 or nz < 0:
                continue
            rows.append((int(i), b, nz, y, vals[3], vals[4]))
        return rows

    def fit(self, rows) -> dict | str:
        """A, C (NNLS on the bias and noise aggregates, relative residuals), kappa and the residual
        RMS of the target; or a string saying why not."""
        i = np.array([r[0] for r in rows], float)
        b, nz, y = (np.array([r[k] for r in rows]) for k in (1, 2, 3))
        F, g, tc = self.basis(i)
        N = g * tc
        def rel(v):   # relative residuals; an exact 0 (no bias at all) carries no weight
            if not np.any(v > 0):
                return np.ones_like(v)
            return np.where(v > 0, 1.0 / np.where(v > 0, v, 1.0), 0.0)
        wb, wn = rel(b), rel(nz)
        n = len(i)
        quantile = self.metric != "mean"
        M = np.zeros((2 * n, 5))
        M[:n, 0], M[n:, 1] = F * wb, N * wn
        if quantile:
            # a quantile of t s_p over the pixels also carries the chi_nu spread of s (~ 1/sqrt(nu))
            M[n:, 2] = N * wn / np.sqrt(i - 1.0)
            M[n:, 3] = N * wn / (i - 1.0)
        if self.pixel_noise:
            # pixel sampling: the jittered eye ray's own spread (texture, edges, emitters seen) has a
            # per-pass variance that does not grow as R_j shrinks, so its mean's sd falls as 1/sqrt(i)
            M[n:, 4] = tc * wn / np.sqrt(i)
        rhs = np.concatenate([b * wb, nz * wn])
        used = np.flatnonzero(M.any(axis=0))
        coef = np.zeros(5)
        coef[used], _ = optimize.nnls(M[:, used], rhs)
        A, C, C2, C3, D = (float(x) for x in coef)
        if not (np.isfinite(A) and np.isfinite(C) and np.isfinite(D)) or (A <= 0 and C <= 0 and D <= 0):
            return "degenerate fit: the bias and noise amplitudes are both 0"
        psi = self._psi(i, A, C, C2, C3, D)
        if not np.all(psi > 0):
            return "degenerate fit: the model is 0 at a logged pass"
        # kappa: the later passes weigh more (nu), as the aggregate's shape settles with the chi_nu spread
        lr = np.log(y / psi)
        w = (i - 1.0) / (i - 1.0).sum()
        lk = float((w * lr).sum())
        kappa = math.exp(lk)
        res = float(np.sqrt((w * (lr - lk) ** 2).sum()))
        if not (np.isfinite(kappa) and kappa > 0):
            return "degenerate fit: no scale fits the target"
        return {"A": A, "C": C, "C2": C2, "C3": C3, "D": D, "kappa": kappa, "residual": res}

    def _cross(self, p: dict, scale: float, start: int) -> int | None:
        """The first pass >= start where kappa * scale * Psi <= threshold (Psi decreases in i)."""
        def f(j):
            psi = float(self._psi(np.array([float(j)]), p["A"], p["C"], p["C2"], p["C3"], p.get("D", 0.0))[0])
            return p["kappa"] * scale * psi <= self.threshold
        if f(start):
            return start
        if not f(self.max_passes):
            return None
        lo, hi = start, self.max_passes      # f(lo) False, f(hi) True
        while hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (lo, mid) if f(mid) else (mid, hi)
        return hi

    # public -------------------------------------------------------------------------------------
    def update(self, record: Mapping) -> Prediction:
        """Append one record and predict from all so far."""
        self.records.append(dict(record))
        return self.predict()

    def predict(self, records: Sequence[Mapping] | None = None) -> Prediction:
        records = self.records if records is None else records
        base = dict(target=self.target, threshold=self.threshold)
        rows = self._rows(records)
        if len(rows) < self.min_records:
            return Prediction(None, reason=f"too few passes: {len(rows)} usable records (pass >= {self.min_pass}, "
                                           f"finite bias/noise/target), need {self.min_records}", **base)
        rows.sort(key=lambda r: r[0])
        now = rows[-1]
        i_now = now[0]
        fitted = self.fit(rows)
        if isinstance(fitted, str):
            return Prediction(None, reason=fitted, now_pass=i_now, **base)
        res = fitted["residual"]
        # rate: from the later half of the records (the first passes carry start-up costs)
        timed = [(r[0], r[4], r[5]) for r in rows[len(rows) // 2:] if r[4] is not None]
        spp = ppp = None
        if len(timed) >= 2 and timed[-1][0] > timed[0][0]:
            dp = timed[-1][0] - timed[0][0]
            spp = (timed[-1][1] - timed[0][1]) / dp
            if timed[-1][2] is not None and timed[0][2] is not None:
                ppp = (timed[-1][2] - timed[0][2]) / dp
            if not spp > 0:
                spp = None
        if now[3] <= self.threshold:
            i_star = lo = hi = i_now
            reason = f"met: the target {now[3]:.4g} <= {self.threshold:.4g} at pass {i_now}"
        else:
            i_star = self._cross(fitted, 1.0, i_now + 1)
            if i_star is None:
                return Prediction(None, now_pass=i_now, amplitudes=fitted, reason=(
                    f"not within {self.max_passes} passes at the fitted rate"), **base)
            z = lazy.norm_ppf(0.5 + self.interval / 2.0)
            width = math.exp(z * max(res, self.residual_floor))
            lo = self._cross(fitted, 1.0 / width, i_now + 1) or i_star
            hi = self._cross(fitted, width, i_now + 1) or self.max_passes
            later = rows[len(rows) // 2:]
            if len(later) >= self.min_records:
                f2 = self.fit(later)
                if isinstance(f2, dict):
                    j2 = self._cross(f2, 1.0, i_now + 1)
                    if j2 is not None:
                        lo, hi = min(lo, j2), max(hi, j2)
                        fitted["passes_later_half"] = j2
            reason = "ok"
        t_now = now[4]
        sec = (lambda j: None if spp is None or t_now is None else float(t_now + (j - i_now) * spp))  # noqa: E731
        photons = None
        if ppp is not None and now[5] is not None:
            photons = int(round(now[5] + (i_star - i_now) * ppp))
        return Prediction(int(i_star), int(lo), int(hi), sec(i_star), sec(lo), sec(hi), photons, i_now,
                          None if t_now is None else float(t_now), spp, amplitudes=fitted, reason=reason, **base)


__all__ = ["TARGETS", "RecordSchedule", "expected_abs_error", "unbiased_abs_error", "c4", "t_abs_mean", "sigma_from_estimate",
           "MeanError", "mean_error_estimate", "schedule_sums", "Prediction", "StopPredictor"]
