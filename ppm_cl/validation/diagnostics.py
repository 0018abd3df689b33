"""Where the error bound cannot be trusted: a detector for illumination discontinuities, and the
bookkeeping to score any per-pixel flag against a reference.

The bound ``|B| + E`` rests on ``B = 1/2 k2 R^2 DL``: radiance locally quadratic over the kernel's
support. At a hard shadow or caustic edge the kernel estimate's bias is first order in R (a
fraction of the contrast, whatever R is), while the Laplacian, measured at its own larger radius
R_lap, sees a smoothed step and predicts a bias orders of magnitude too small: the pixels within
about R of the edge fall outside their bound (docs/validation.md measures it on the ``fail-*``
scenes). ``ErrorEstimate.bias_uncertain()`` (the bias estimate's own spread exceeds the bound)
does not catch them: with ``samples='paired'`` the noise term already contains that spread, so
it almost never fires (0 flagged pixels on every fail scene).

The curvature ratio -- computed by :func:`ppm_cl.estimate.estimate` as
``ErrorEstimate.curvature`` and thresholded by ``ErrorEstimate.flagged()``, the renderer's flag;
:func:`curvature_ratio` and :func:`suspect` here give it at another confidence -- asks instead
whether the quadratic model is plausible at the Laplacian's scale:

    kappa = 1/2 k2 R_lap^2 |DL|_lo / max(|L|, 0.05 mean L)

with ``|DL|_lo = max(|DL| - t se(DL), 0)`` the lower confidence limit of the Laplacian's
magnitude (its spread over the passes, so noise alone does not raise kappa). kappa is the
relative bias the measured curvature implies *at the Laplacian's own radius*; when it exceeds a
few per cent, the radiance changes by that much across the Laplacian's support and the
second-order model behind B is not to be relied on. It is albedo-free (L and DL both carry the
hitpoint's albedo), so texture made of geometry does not raise it. At the discontinuity itself
the Laplacian of a smoothed step crosses zero, so :func:`suspect` dilates the mask by ``dilate``
pixels (1 at 64-pixel images, where R_lap is ~2 pixels; scale it with R_lap in pixels), after
dropping isolated pixels (an edge is a line; Laplacian noise makes single pixels).
tests/test_flagging.py checks :func:`suspect` on the fail-* scenes; :func:`misses`, :func:`score`
and :func:`edge_band` score any flag against a reference (scripts/calibrate.py).

Everything here works on the host from what :class:`~ppm_cl.progressive.ProgressiveState` already
holds; nothing in the kernels changes.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..estimate import ErrorEstimate, estimate
from ..progressive import Progressive

CHANNEL_Y = 3


def curvature_ratio(prog: Progressive, est: ErrorEstimate, k2: float, confidence: float = 0.9,
                    channel: int = CHANNEL_Y) -> np.ndarray:
    """(P,) kappa (see the module text): ``estimate()`` computes it as ``ErrorEstimate.curvature``;
    this recomputes it at another ``confidence`` when asked."""
    if est.confidence != confidence or est.curvature is None:
        est = estimate(prog, k2, confidence, photon_bound=None)
    return est.curvature[:, channel] if est.curvature is not None else np.full(len(est.covered), np.nan)


def suspect(prog: Progressive, est: ErrorEstimate, k2: float, shape: tuple[int, int], threshold: float = 0.03,
            dilate: int = 1, min_neighbours: int = 1, confidence: float = 0.9) -> np.ndarray:
    """(P,) bool: ``ErrorEstimate.flagged`` at ``confidence`` (the renderer's flag; kept here for
    the scripts that score it). Defaults chosen on the fail-* scenes at 64 x 64
    (docs/validation.md): threshold 3 %, one neighbour, one pixel of dilation."""
    if est.confidence != confidence or est.curvature is None:
        est = estimate(prog, k2, confidence, photon_bound=None)
    return est.flagged(shape, threshold, min_neighbours, dilate)


def misses(est: ErrorEstimate, L: np.ndarray, ref_error: np.ndarray | None = None, channel: int = CHANNEL_Y):
    """(P,) bool: covered pixels whose actual error exceeds the bound (plus the reference's own
    error ``ref_error``, if given)."""
    err = np.abs(est.radiance[:, channel] - L)
    b = est.bound[:, channel] + (0.0 if ref_error is None else ref_error)
    with np.errstate(invalid="ignore"):
        return est.covered & ~(err <= b)


def score(flag: np.ndarray, miss: np.ndarray, covered: np.ndarray) -> dict:
    """How well a flag finds the pixels outside their bound: the fraction flagged, recall (share
    of the misses that are flagged), the miss rate among flagged and among unflagged pixels (the
    latter should be the nominal 1 - confidence if the flag catches the bound's failures)."""
    f, m = flag & covered, miss & covered
    n, nf = covered.sum(), f.sum()
    return {"flagged": float(nf / max(n, 1)), "recall": float((f & m).sum() / max(m.sum(), 1)),
            "miss_flagged": float((f & m).sum() / max(nf, 1)) if nf else float("nan"),
            "miss_unflagged": float((m & ~f).sum() / max(n - nf, 1)), "miss": float(m.sum() / max(n, 1)),
            "n_miss": int(m.sum())}


def edge_band(L: np.ndarray, shape: tuple[int, int], contrast: float = 0.3, width: int = 2) -> np.ndarray:
    """(P,) bool: pixels within ``width`` pixels of a discontinuity of the reference image ``L``:
    where L changes by more than ``contrast`` of its local maximum across a 3 x 3 neighbourhood
    (a smooth falloff changes by far less per pixel at these resolutions; a hard edge by 100 %)."""
    img = np.asarray(L, float).reshape(shape)
    hi = ndimage.maximum_filter(img, size=3)
    rng = hi - ndimage.minimum_filter(img, size=3)
    e = rng > contrast * np.maximum(hi, 1e-3 * np.percentile(img, 99))
    if width > 0:
        e = ndimage.binary_dilation(e, iterations=width)
    return e.ravel()


__all__ = ["curvature_ratio", "suspect", "misses", "score", "edge_band"]
