"""Flags on a purpose-built failure case: scenes/fail-shadow.toml (a point light, a black fin, a
hard shadow edge), rendered with the defaults (sppm, pppm, biweight), seeded, against its closed
form (ppm_cl.validation.closed_form, with its own quadrature error added to the bound).

Regions, from the reference image (``diagnostics.edge_band``): the *edge band* is every pixel
within 2 pixels of a place where the reference changes by more than 30 % of its local maximum
across a 3 x 3 neighbourhood (21 % of the image); *smooth* is every covered pixel at least 8
pixels away from the band (44 %; beyond the Laplacian's support, ~3 pixels at this radius).
Tolerances: the rates measured with seeds 1-6 (the range is quoted at each assert), with
margins of about 1.5-2x toward failure; the test runs seed 4, the worst of the six for recall.
About 15 s on 2 cores.
"""
from __future__ import annotations

import pytest
from scipy import ndimage

from conftest import PHOTON_DIRECT

from ppm_cl.validation import closed_form as analytic
from ppm_cl.validation import diagnostics as D
from ppm_cl.estimate import estimate
from ppm_cl.render import Renderer

SCENE = "scenes/fail-shadow.toml"
RES = (64, 64)
PASSES = 64


@pytest.fixture(scope="module")
def shadow():
    r = Renderer(SCENE, passes=PASSES, photons_per_pass=50_000, resolution=RES, seed=4, **PHOTON_DIRECT)
    for _ in range(PASSES):
        r.step()
    L, Lerr = analytic.reference_luminance(r.scene, *RES, "sppm", ss=16, return_error=True)
    shape = (RES[1], RES[0])
    band = D.edge_band(L, shape)
    far = ~ndimage.binary_dilation(band.reshape(shape), iterations=8).ravel()
    return r, L, Lerr, band, far


def test_the_bound_fails_at_the_edge_and_holds_away_from_it(shadow):
    """The premise: outside the 99 % bound are many edge pixels and about 1 % of smooth ones."""
    r, L, Lerr, band, far = shadow
    e = estimate(r.progressive, r.radiance_kernel.k2, 0.99, photon_bound=r.photon_bound)
    miss = D.misses(e, L, Lerr)
    cov = e.covered
    assert miss[band & cov].mean() > 0.06          # measured 0.10-0.11 (nominal 0.01)
    assert miss[far & cov].mean() < 0.025          # measured 0.007-0.013


def test_suspect_concentrates_at_the_shadow_edge(shadow):
    """diagnostics.suspect(): flags most of the edge band, few smooth pixels, and most of the
    pixels whose error is outside the 99 % bound; outside the mask the 99 % bound holds."""
    r, L, Lerr, band, far = shadow
    e = estimate(r.progressive, r.radiance_kernel.k2, 0.99, photon_bound=r.photon_bound)
    sus = D.suspect(r.progressive, e, r.radiance_kernel.k2, (RES[1], RES[0]))
    cov = e.covered
    in_band, smooth = sus[band & cov].mean(), sus[far & cov].mean()
    assert in_band > 0.5, in_band                  # measured 0.75-0.79
    assert smooth < 0.06, smooth                   # measured 0.009-0.027
    assert in_band > 10 * smooth                   # measured >= 28
    s = D.score(sus, D.misses(e, L, Lerr), cov)
    assert s["recall"] > 0.55, s                   # measured 0.71-0.84
    assert s["miss_unflagged"] < 0.02, s           # nominal 0.01; measured 0.005-0.011


def test_suspect_is_quiet_on_a_smooth_scene():
    """The control: point-plane (smooth everywhere) after 64 passes: few flags."""
    r = Renderer("scenes/point-plane.toml", passes=PASSES, photons_per_pass=50_000, resolution=RES, seed=4)
    for _ in range(PASSES):
        r.step()
    e = r.estimate()
    assert D.suspect(r.progressive, e, r.radiance_kernel.k2, (RES[1], RES[0])).mean() < 0.05   # seeds 1-6: 0.002-0.017


def test_flagged_concentrates_at_the_shadow_edge(shadow):
    r, L, Lerr, band, far = shadow
    e = r.estimate()
    f = r.flagged(e)
    assert f[band & e.covered].mean() > 0.2
    assert f[band & e.covered].mean() > 5 * f[far & e.covered].mean()


def test_flag_filters_are_scipy_ndimage():
    """estimate.box3_count / dilate_cross (numpy, so a render need not import scipy.ndimage) give
    exactly the neighbour count and the dilation the flag was calibrated with; an off-by-one in
    the box, a border that wraps (np.roll) or an 8-neighbour dilation fails here."""
    import numpy as np
    from ppm_cl.estimate import box3_count, dilate_cross
    rng = np.random.default_rng(5)
    for shape, p in (((37, 53), 0.05), ((8, 8), 0.3), ((1, 9), 0.5), ((64, 48), 0.01)):
        img = rng.random(shape) < p
        want = ndimage.uniform_filter(img.astype(float), size=3, mode="constant") * 9.0
        assert np.array_equal(box3_count(img), np.rint(want).astype(int))
        for m in (1, 2):
            assert np.array_equal(box3_count(img) >= m + 1, want >= m + 1 - 1e-6)
        for it in (1, 2, 3):
            assert np.array_equal(dilate_cross(img, it), ndimage.binary_dilation(img, iterations=it))
