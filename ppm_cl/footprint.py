"""Edge rays: more eye rays per pass where the pixel's footprint is the error (issue 16, part 3).

In ``sppm`` each pass's sample of a pixel is one eye ray: ``L_j = W_j sum K Phi / R_j^2 + E_j``,
where ``E_j`` is the emission that ray sees directly or through mirror and glass. Where an
emitter's outline (or its image in a mirror or through glass) crosses the pixel, ``E_j`` is 0 or the
lamp's radiance depending on where in the pixel the ray starts, and its pass-to-pass variance can
dwarf the photons' (the Cornell boxes: most of the squared error sits in well under 1 % of the
pixels, at the lamp's edges and its specular images). The extra rays target exactly that term:

* in a marked pixel the eye pass traces ``edge_rays`` more rays from other points of the pixel
  (their own scrambled Sobol sequence, ``cl/eye.cl``) and ``E_j`` becomes the mean of the
  ``1 + edge_rays`` rays' emission. Each ray starts uniformly in the pixel, so the mean is still an
  unbiased sample of the pixel's emission, its variance is at most 1/(1 + edge_rays) of one ray's
  (less: the points are stratified), and the photon part keeps the first ray's hitpoint, so the
  gather, the Laplacian and the bias estimate do not change: the per-pass sample stays one number
  per pass, and the statistics stay per pass.
* a pixel is marked where the emission's per-pass variance ``V_E`` (from the running sums of
  ``E_j`` and ``E_j^2``, luminance) is at least ``EDGE_SHARE`` of the per-pass variance ``V_L`` of the
  pixel's whole sample, after each block of ``block_passes`` passes (the project's block notion),
  and the marks are frozen within the next block. They are kept in the progressive state, so a
  resumed render continues bit for bit.

**The bound.** The marks depend on past passes, so the per-pass samples are no longer identically
distributed: once a pixel is marked its samples' variance falls. Each sample stays unbiased given
the marks (any number of rays gives an unbiased ``E_j``), so the mean stays unbiased, and the
pooled sample variance over all passes includes the earlier, noisier passes: it over-states the
variance of the later ones, which makes the noise bound conservative there, not optimistic.

The cost is ``edge_rays`` eye rays (no gather, no hitpoint) per marked pixel and pass.
"""
from __future__ import annotations

import numpy as np

#: A pixel gets edge rays where the emission's per-pass variance is at least this share of the
#: variance of its whole per-pass sample (emission and photons).
EDGE_SHARE = 0.25


def edge_pixels(state) -> np.ndarray:
    """(P,) bool: the pixels whose emission term dominates their per-pass variance (needs 2 passes)."""
    n = state.passes
    if n < 2:
        return np.zeros(len(state.s_e), bool)
    ve = np.maximum(state.s_ee - state.s_e * state.s_e / n, 0.0)
    vl = np.maximum(state.s_ll[:, -1] - state.s_l[:, -1] * state.s_l[:, -1] / n, 0.0)
    return (ve > 0.0) & (ve >= EDGE_SHARE * vl)


__all__ = ["EDGE_SHARE", "edge_pixels"]
