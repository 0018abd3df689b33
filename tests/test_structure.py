"""The two-radius check (ErrorEstimate.structure): structure finer than the Laplacian's disc.

The headlamp's beam is rings about 1.2 cm apart and +-30 % in illuminance: the images of the
reflector's rings of facets (scenes/headlamp-line.toml, docs/validation.md section 6). The
Laplacian, measured on a 3-5 cm disc, averages them away, so the bias estimate and the curvature
flag see nothing, while the estimates at the radiance radius resolve part of them. The check
compares the radiance kernel's estimate at R with its estimate at R_lap. Where radiance is
quadratic over the Laplacian's disc the two differ only by 1/2 k2 (R^2 - R_lap^2) DL, and it
flags points where the unexplained difference is as large as the bound.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ppm_cl.estimate import ErrorEstimate
from ppm_cl.render import Renderer

ROOT = Path(__file__).resolve().parents[1]


def sensor_render(scene: str, passes: int, **kw):
    r = Renderer(ROOT / scene, image=False, passes=passes, seed=1, **kw)
    for _ in range(passes):
        r.step()
    return r.sensors.points()


def test_the_headlamp_rings_are_flagged_and_the_curvature_flag_alone_misses_them():
    """100 passes of 200k photons, radius_photons 32 (the defaults when this was measured; about 10 s
    on 2 cores). Measured: 32 of the 100 points are flagged by the check, none by curvature. The
    test asks for at least 15: the points on the rings' flanks, where the two radii disagree most,
    are about half of a ring's period. (At 100k photons and k = 20, half the photons in 100 passes,
    the curvature flag sees the rings too: 51 points.)"""
    pt = sensor_render("scenes/headlamp-line.toml", 100, photons_per_pass=200_000, radius_photons=32)
    assert pt.structure.sum() >= 15, pt.structure.sum()
    assert pt.curvature.sum() <= 3, pt.curvature.sum()
    assert np.array_equal(pt.flagged, pt.curvature | pt.cut | pt.structure)


def test_smooth_indirect_light_is_not_flagged():
    """The closed diffuse sphere (uniform indirect irradiance, all photons): the check stays quiet
    at 200 passes. With z = 3.9 per point, noise alone flags about 1 in 10^4."""
    pt = sensor_render("scenes/sensor-sphere.toml", 200, photons_per_pass=20000)
    assert pt.structure.sum() == 0, np.flatnonzero(pt.structure)


def _estimate(d_mean, d_se, bound, passes=50):
    P = len(d_mean)
    z4 = np.zeros((P, 4))
    b = z4.copy()
    b[:, -1] = bound
    return ErrorEstimate(passes, 0.9, 1.7, z4 + 1.0, z4, z4, b, b, z4, np.ones(P, bool), z4,
                         np.asarray(d_mean, float), np.asarray(d_se, float))


def test_the_rule():
    # |d| far above its noise and above the bound: flagged; above the bound but not significant,
    # or significant but below the bound: not; either sign
    est = _estimate([0.5, -0.5, 0.5, 0.05, 0.0], [0.01, 0.01, 0.2, 0.001, 0.0], [0.1, 0.1, 0.1, 0.1, 0.1])
    assert est.structure().tolist() == [True, True, False, False, False]
    assert not est.structure(fraction=10.0).any()
    assert not _estimate([0.5], [0.01], [0.1], passes=2).structure().any()     # no spread yet
