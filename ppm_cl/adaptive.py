"""The adaptive radius: a per-pixel scale of the global radius schedule from the bias/variance balance.

With ``adaptive_radius`` each pixel p gathers pass j at ``R_p,j = s_p R_j`` (``R_j^2 = R_1^2 f(j)``
the global schedule, so the rate stays Knaus and Zwicker's), and ``s_p`` is chosen -- after each
block of ``block_passes`` passes, frozen over the next block -- to minimise the pixel's estimated
mean squared error, as Kaplanyan and Dachsbacher's adaptive PPM (2013) does, from this project's
own estimates (docs/error-framework.md, "Adaptive radius", derives every step):

* bias per pass ``b_j = 1/2 k2 r^2 DL`` (the Laplacian of the error framework, at its own, global,
  radius: it is not scaled, so its estimates are comparable across blocks and a larger radius
  cannot feed back into a smaller measured curvature);
* variance per pass ``c / r^2`` (density estimation: the photons in a disc grow as r^2), with ``c``
  from the sample variance of the paired bias-corrected samples and the radii actually used:
  ``c = V_X i / sum_j 1/r_j^2``;
* if every pass 1..n ran at scale s: ``MSE(s) = (1/2 k2 DL s^2 A)^2 + c H / (s^2 n)`` with
  ``A = mean R_j^2``, ``H = mean 1/R_j^2``, minimal at ``s^6 = c H / (2 n (1/2 k2 DL A)^2)``. With
  alpha = 2/3, ``H / (n A^2)`` tends to a constant: the optimal s does not drift with n.

The Laplacian is noisy where it is small, so ``s`` leaves 1 only when both ends of its confidence
interval ``|DL| +- t se`` agree: it grows (to the s of the upper end) when even the largest
curvature the data allow asks for a larger disc, and shrinks (to the s of the lower end) when even
the smallest one asks for a smaller one; otherwise it stays 1. The sixth root makes the rule
insensitive to the estimates' noise (a factor 2 in ``c`` or ``DL^2`` moves s by 12 %). Bounds:
``[ADAPTIVE_SCALE_MIN, ADAPTIVE_SCALE_MAX]`` and never fewer than ``ADAPTIVE_MIN_PHOTONS`` photons
of one pass per disc on average (``ppm_cl.constants`` says why).

Where the second-order model fails (the curvature flag, its ratio taken against the photon part
alone: ``estimate(..., curvature_of="photons")``, because a caustic edge on top of direct light is as
sharp as one on a dark floor; on fail-caustic the ratio against the whole sample, halved there by
the direct light, left most of its caustic's sides unflagged) the scale is the fixed ``ADAPTIVE_EDGE_SCALE``
(the first-order balance bias^2 = variance, ``s = (V / B^2)^(1/4)``, at the edges' measured B^2 / V;
per-pixel estimates of the first-order bias were measured and lost: docs/validation.md), and no grown disc may
reach a flagged pixel: ``s <= max(1, d w / R)``, d the pixels to the nearest flagged one, w the
pixel's world length at its centre hitpoint (:func:`pixel_footprint`), R the next block's first
global radius.

Every statistic downstream (the per-pass R_j^2 sums, the paired samples ``X_j = L_j - 1/2 k2
R_p,j^2 DL_j``, the bias and the bound) is accumulated at the radius actually used, by
``Progressive.update``. Within a block the passes are independent given the block's start (the
scale is a function of the earlier passes only), so the per-pass errors form a martingale
difference sequence and the t bound's mean and spread stay right; see the docs for the measured
coverage.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import (ADAPTIVE_EDGE_SCALE, ADAPTIVE_LAPLACIAN_T, ADAPTIVE_MIN_PHOTONS, ADAPTIVE_SCALE_MAX, ADAPTIVE_SCALE_MIN)
from .estimate import estimate
from .progressive import block_last_pass, schedule_factor


def schedule_means(n: int, alpha: float) -> tuple[float, float]:
    """``(mean f(j), mean 1/f(j))`` over passes j = 1..n of the global schedule ``f(j) = R_j^2 / R_1^2``."""
    k = np.arange(1, max(int(n), 1), dtype=np.float64)
    logf = np.concatenate([[0.0], np.cumsum(np.log((k + alpha) / (k + 1.0)))])
    return float(np.exp(logf).mean()), float(np.exp(-logf).mean())


def balance_scale(bias_coef, var_coef, A, H, n) -> np.ndarray:
    """The s minimising ``(bias_coef s^2 A)^2 + var_coef H / (s^2 n)``:
    ``(var_coef H / (2 n bias_coef^2 A^2))^(1/6)`` (inf where ``bias_coef`` is 0)."""
    b2 = np.asarray(bias_coef, np.float64) ** 2
    num = np.asarray(var_coef, np.float64) * H
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(b2 > 0, (num / np.maximum(2.0 * n * b2 * A * A, 1e-300)) ** (1.0 / 6.0), np.inf)


def flag_distance(flagged, shape, limit: float | None = None) -> np.ndarray:
    """(P,) each pixel's distance in pixels (centre to centre, Euclidean) to the nearest flagged
    pixel (0 on one; inf where none is flagged), exactly where it is at most ``limit`` and inf
    beyond (default: no limit). numpy only (scipy.ndimage's transform would cost its ~0.3 s
    import): the vertical distance g to the nearest flag of each column by two scans, then d^2 =
    min over |dx| <= limit of dx^2 + g(x + dx)^2 along the rows. Exact: every candidate is a flagged
    pixel's squared distance, and the nearest one within ``limit`` has |dx| <= limit. The same
    float64 values as ``scipy.ndimage.distance_transform_edt(~flagged)`` (both the square root of
    the integer squared distance; tests/test_adaptive.py)."""
    img = np.asarray(flagged, bool).reshape(shape)
    if not img.any():
        return np.full(img.size, np.inf)
    H, W = img.shape
    g = np.where(img, 0.0, np.inf)
    for y in range(1, H):                                   # the nearest flag above ...
        np.minimum(g[y], g[y - 1] + 1.0, out=g[y])
    for y in range(H - 2, -1, -1):                          # ... or below, in the same column
        np.minimum(g[y], g[y + 1] + 1.0, out=g[y])
    g2 = g * g
    d2 = g2.copy()
    K = W - 1 if limit is None or not np.isfinite(limit) else min(int(np.ceil(limit)), W - 1)
    for dx in range(1, K + 1):
        c = dx * dx + g2
        np.minimum(d2[:, dx:], c[:, :-dx], out=d2[:, dx:])
        np.minimum(d2[:, :-dx], c[:, dx:], out=d2[:, :-dx])
    if limit is not None:
        d2[d2 > float(K) * K] = np.inf
    return np.sqrt(d2).ravel()


def pixel_footprint(position, valid, shape) -> np.ndarray:
    """(P,) the world length of each pixel at its hitpoint: the smallest distance from its
    ``position`` to a 4-neighbour's with a hitpoint too (the smallest: across a depth step one
    neighbour is still on the same surface); inf where no neighbour has one."""
    H, W = shape
    pos = np.asarray(position, np.float64).reshape(H, W, 3)
    ok = np.asarray(valid, bool).reshape(H, W)
    out = np.full((H, W), np.inf)
    for axis in (0, 1):
        d = np.linalg.norm(np.diff(pos, axis=axis), axis=2)
        both = ok & np.roll(ok, -1, axis=axis)
        both = both[:-1] if axis == 0 else both[:, :-1]
        d = np.where(both, d, np.inf)
        if axis == 0:
            out[:-1] = np.minimum(out[:-1], d)
            out[1:] = np.minimum(out[1:], d)
        else:
            out[:, :-1] = np.minimum(out[:, :-1], d)
            out[:, 1:] = np.minimum(out[:, 1:], d)
    return np.where(ok, out, np.inf).ravel()


def choose_scale(s_grow, s_shrink, lower, upper) -> np.ndarray:
    """The dead-zone rule: ``s_grow`` (the balance at the upper curvature limit) where it exceeds 1,
    else ``s_shrink`` (at the lower limit) where it is below 1, else 1; then clipped to
    ``[lower, upper]``."""
    s = np.where(s_grow > 1.0, s_grow, np.where(s_shrink < 1.0, s_shrink, 1.0))
    return np.clip(s, lower, upper)


@dataclass(frozen=True)
class RadiusAdaptation:
    """The rule's settings; :meth:`scales` reads a :class:`ppm_cl.progressive.Progressive`."""

    k2: float                       # the radiance kernel's second moment (bias = 1/2 k2 R^2 DL)
    block_passes: int               # the scale is recomputed after passes b, 2b, ... and frozen between
    alpha: float                    # the global schedule's exponent
    t: float = ADAPTIVE_LAPLACIAN_T
    s_min: float = ADAPTIVE_SCALE_MIN
    s_max: float = ADAPTIVE_SCALE_MAX
    min_photons: float = ADAPTIVE_MIN_PHOTONS
    edge_scale: float = ADAPTIVE_EDGE_SCALE
    shape: tuple[int, int] | None = None   # the image (H, W): the flag's neighbour filter and dilation
    dilate: int = 1                        # as Renderer.flagged
    #: (P,) world length of a pixel at its centre hitpoint (:func:`pixel_footprint`; inf where none):
    #: with the image ``shape``, a grown disc stays clear of the flagged pixels; None: no such limit
    footprint: np.ndarray | None = None

    def block_end(self, passes: int) -> bool:
        return passes >= 1 and block_last_pass(passes, self.block_passes) == passes

    def scales(self, prog) -> np.ndarray:
        """(P,) the radius scale for the next block from the statistics of the passes so far
        (luminance channel), float64; 1 where a pixel has no usable estimate yet."""
        st = prog.state
        i = st.passes
        P = len(st.r1_sq)
        if i < 2:
            return np.ones(P)
        h = 0.5 * self.k2
        lum = slice(-1, None)
        sd, sdd = st.s_d[:, lum][:, 0], st.s_dd[:, lum][:, 0]
        D = np.abs(sd / i)
        se = np.sqrt(np.maximum(sdd - sd * sd / i, 0.0) / (i - 1) / i)
        sx = (st.s_l - h * st.s_q)[:, -1]
        sxx = (st.s_ll - 2.0 * h * st.s_lq + h * h * st.s_qq)[:, -1]
        vx = np.maximum(sxx - sx * sx / i, 0.0) / (i - 1)
        c = vx * i / np.maximum(st.s_ir2, 1e-300)                 # per-pass variance = c / r^2
        n = i + self.block_passes                                 # the next block's last pass
        fa, fh = schedule_means(n, self.alpha)
        A, H = st.r1_sq * fa, fh / st.r1_sq
        s_grow = balance_scale(h * (D + self.t * se), c, A, H, n)
        s_shrink = balance_scale(h * np.maximum(D - self.t * se, 0.0), c, A, H, n)
        # the photon floor: a scaled disc at the first pass's radius holds >= min_photons of one pass
        # (from the pixel's photon density; the global schedule then shrinks every disc alike)
        n1 = st.s_count / np.maximum(st.s_r2, 1e-300) * st.r1_sq
        with np.errstate(divide="ignore"):
            floor = np.sqrt(self.min_photons / n1)
        lower = np.minimum(np.maximum(self.s_min, floor), 1.0)
        s = choose_scale(s_grow, s_shrink, lower, self.s_max)
        # Where the second-order model fails (edges, caustic outlines: ErrorEstimate.flagged) the bias
        # is first order in R and the Laplacian, smoothed over its larger disc, underestimates it
        # (docs/validation.md): there the radius shrinks by a fixed ADAPTIVE_EDGE_SCALE (never
        # below the photon floor): with b ~ s and variance ~ 1/s^2 the MSE is least where bias^2 =
        # variance, s = (V / B^2)^(1/4), 0.55-0.64 at the measured edges (ppm_cl.constants).
        flagged = estimate(prog.view(luminance_only=True), self.k2, curvature_of="photons").flagged(
            self.shape, dilate=self.dilate)
        s = np.where(flagged, np.maximum(lower, self.edge_scale), s)
        # A grown disc must not reach the flagged pixels either: its bias there is the edge's, first
        # order in its radius, not the h (sR)^2 DL the balance assumed (measured on fail-caustic and
        # ring: the loss sat 1-5 pixels outside the flag). s grows at most to the distance of the
        # nearest flagged pixel over the next block's first (largest) global radius, and never
        # below 1 there: the limit only takes growth back.
        if self.footprint is not None and self.shape is not None and flagged.any():
            r_next = np.sqrt(st.r1_sq * schedule_factor(i + 1, self.alpha))
            # only distances below s R / w can bind (room >= s beyond): the transform stops there
            grow = (s > 1.0) & np.isfinite(self.footprint) & (self.footprint > 0)
            if grow.any():
                need = float(np.max(s[grow] * r_next[grow] / self.footprint[grow]))
                d = flag_distance(flagged, self.shape, limit=need)
                room = np.zeros_like(d)                            # 0 on a flag (where w may be inf)
                far = d > 0
                room[far] = d[far] * self.footprint[far] / r_next[far]
                s = np.where(s > 1.0, np.minimum(s, np.maximum(room, 1.0)), s)
        known = (st.n_valid > 0) & (st.s_count > 0) & (vx > 0) & (se > 0) & np.isfinite(s)
        return np.where(known, s, 1.0)
