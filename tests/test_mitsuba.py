"""ppm-cl against Mitsuba 3 path tracing on the diffuse Cornell box (scenes/cornell-diffuse.toml).

Both renderers see the scene through one description (``ppm_cl.scene.to_mitsuba``): the same
camera, box pixel filter, geometry, Lambertian materials and area light. ppm-cl renders ``--mode
sppm`` (pixel averages, as Mitsuba's box filter) with photon_slots = 16 (given explicitly: with
6, the former default, a photon is stored at most 6 times and the image lacks the light of
longer paths, about 2 % here, docs/validation.md, a truncation the error bound does not know).

What is compared, per covered pixel i (luminance):

    z_i = (Y_i - B_i - M_i) / sqrt(s_i^2 + se_i^2)

with Y_i, B_i the ppm-cl radiance and bias estimate, s_i = E_i / t the ppm-cl standard error
(its noise half-width over the Student-t quantile), M_i the Mitsuba mean of 8 independent seeds
and se_i its standard error over the seeds. Under agreement z_i is about N(0, 1) (t with 63 and
7 degrees of freedom mixed: slightly heavier tails).

Multiple testing: 2,600 pixels are tested at once, and they are not independent (ppm-cl's
pixels share photons), so instead of a per-pixel Bonferroni threshold (|z| > 4.9 at a family
error of 1e-3, which would miss any bias smaller than 5 sigma in every pixel) we test the
distribution of the z_i: the fraction with |z| > 3 (0.27 % under the null; we allow 2 %, room for
the handful of pixels at the light's edge where a 1 %-of-a-pixel sliver of the emitter is a
rare event for jittered eye rays, and for the box's corners), the median |z| (0.674 under the
null; allowed 0.55..0.85: a noise estimate off by 25 % fails) and the image mean, whose error
is tested against its own standard error (independent passes, independent Mitsuba pixels) at
4.5 sigma plus 0.5 % for the gather's light leak at corners (a geometric bias ppm-cl has and the
path tracer does not). Seeded and deterministic; about 25 s on 2 cores.
"""
from __future__ import annotations

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba", reason="the reference extra is not installed: pip install .[reference]")

from ppm_cl.validation import closed_form as analytic  # noqa: E402
from ppm_cl.render import Renderer  # noqa: E402
from ppm_cl.scene.format import load_scene  # noqa: E402
from ppm_cl.validation.mitsuba import render_reference, to_mitsuba  # noqa: E402

SCENE = "scenes/cornell-diffuse.toml"
RES = (64, 48)
PASSES = 64


@pytest.fixture(scope="module")
def renders():
    scene = load_scene(SCENE, resolution=RES)
    ref = render_reference(scene, spp=1024, seeds=8, variant="scalar_rgb")
    r = Renderer(SCENE, passes=PASSES, photons_per_pass=50_000, resolution=RES, seed=3, photon_slots=16)
    means, prev = [], 0.0
    for _ in range(PASSES):
        r.step()
        s = r.state.s_l[:, 3].copy()
        means.append((s - prev).mean())       # each (independent) pass's image mean
        prev = s
    return ref, r, r.estimate(), np.array(means)


def test_scene_dict_maps_everything():
    mi.set_variant("scalar_rgb")
    d = to_mitsuba(load_scene(SCENE))
    assert d["sensor"]["fov_axis"] == "y" and d["sensor"]["film"]["rfilter"]["type"] == "box"
    assert (d["sensor"]["film"]["width"], d["sensor"]["film"]["height"]) == RES
    emitters = [k for k, v in d.items() if hasattr(v, "emitter") and v.emitter() is not None]
    assert len(emitters) == 1                 # the lamp's mesh carries the area emitter
    sc = mi.load_dict(d)
    assert len(sc.shapes()) == 4              # white, red, green, lamp


def test_orientation_red_left_green_right(renders):
    """Mitsuba's look_at and ours put the image's +x the same way: the red wall (x = -1) is on
    the left of both images."""
    ref, r, est, _ = renders
    ppm = est.radiance[:, :3].reshape(RES[1], RES[0], 3)
    for img in (ref["rgb"], ppm):
        left, right = img[:, : RES[0] // 4].reshape(-1, 3).mean(0), img[:, -RES[0] // 4:].reshape(-1, 3).mean(0)
        assert left[0] > 1.5 * left[1] and right[1] > 1.5 * right[0]


def test_image_mean_agrees(renders):
    ref, r, est, means = renders
    Y = est.radiance[:, 3]
    M = analytic.luminance(ref["rgb"]).ravel()
    se_ppm = means.std(ddof=1) / np.sqrt(len(means))
    se_ref = np.sqrt(np.sum(ref["stderr_Y"] ** 2)) / M.size
    tol = 4.5 * np.hypot(se_ppm, se_ref) + 0.005 * M.mean()
    assert abs(Y.mean() - M.mean()) <= tol, (Y.mean(), M.mean(), tol)


def test_per_pixel_agreement_within_combined_noise(renders):
    ref, r, est, _ = renders
    cov = est.covered
    Y, B = est.radiance[cov, 3], est.bias[cov, 3]
    s = est.noise[cov, 3] / est.t_quantile
    M = analytic.luminance(ref["rgb"]).ravel()[cov]
    se = ref["stderr_Y"].ravel()[cov]
    sd = np.hypot(s, se)
    ok = sd > 0
    assert ok.mean() > 0.99
    z = (Y - B - M)[ok] / sd[ok]
    assert np.mean(np.abs(z) > 3) < 0.02, np.mean(np.abs(z) > 3)
    assert 0.55 < np.median(np.abs(z)) < 0.85, np.median(np.abs(z))
    assert abs(np.mean(z)) < 0.2                # no global offset (a few % scale error shows here)
