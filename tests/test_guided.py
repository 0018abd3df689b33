"""Guided emission (ppm_cl/guided.py): the learnt light selection keeps every pass unbiased.

* The selection probabilities respect the floor and sum to 1; the row tables give each row of a
  light its power share within the light and the weight P_g / Q_g.
* Unbiased: two point lights over the point-plane square, the selection deliberately skewed
  against power (Q = 0.1 / 0.9 for power shares 5/7 / 2/7); the mean over 24 passes of an 8 x 8
  region nearer the first light agrees with an unguided render's (same radii, so the same
  density-estimation bias: their difference is noise only) within 4 standard errors of the
  difference (both from the spread of the per-pass region means; passes are independent: 4, not
  2 or 3, so that the seeded test is not a coin flip against rounding changes), and with the
  closed form within 3 % + 4 standard errors (3 %: the density estimation's bias at R = 0.1; it
  measured -0.8 %). Seen to fail: without the 1/pdf weight (in the tables or in the kernel) the
  region's mean is 0.14 x light 1's + 3.15 x light 2's, 0.73 against 1.52: z = -70. (A region
  symmetric about the two lights would not see it: there the lights' parts are in proportion to
  their powers, and any Q gives the same mean.)
* Deterministic: the same seed gives bit-identical images and Q, and a resumed checkpoint
  continues bit-identically (the learnt state is saved).
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import GREY_FLOOR, write_scene
from ppm_cl import checkpoint
from ppm_cl.guided import GuidedEmission
from ppm_cl.options import OptionError
from ppm_cl.render import Renderer
from ppm_cl.scene.format import load_scene
from ppm_cl.validation.closed_form import point_plane_radiance

TWO_LIGHTS = """
name = "two-point-plane"
[camera]
position = [0.0, 3.0, 0.0]
look_at = [0.0, 0.0, 0.0]
up = [0.0, 0.0, -1.0]
fov = 50.0
resolution = [32, 32]
""" + GREY_FLOOR + """
[[lights]]
type = "point"
position = [-0.5, 1.0, 0.0]
intensity = [10.0, 10.0, 10.0]
[[lights]]
type = "point"
position = [0.5, 1.0, 0.0]
intensity = [4.0, 4.0, 4.0]
"""

AREA_AND_POINT = TWO_LIGHTS.replace("""[[lights]]
type = "point"
position = [0.5, 1.0, 0.0]""", """[[lights]]
type = "area"
corner = [0.25, 1.0, -0.25]
u = [0.5, 0.0, 0.0]
v = [0.0, 0.0, 0.5]
radiance = [6.0, 6.0, 6.0]
[[lights]]
type = "point"
position = [0.5, 1.0, 0.0]""")


@pytest.fixture(scope="module")
def two_lights(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("guided"), "two-point-plane", TWO_LIGHTS)


def test_probabilities_keep_the_floor_and_sum_to_one(tmp_path):
    scene = load_scene(write_scene(tmp_path, "area-and-point", AREA_AND_POINT))
    g = GuidedEmission(scene, floor=0.25, block_passes=4)
    assert g.n_groups == 3 and list(g.row_group) == [0, 1, 1, 2]          # the quad light is two rows
    assert np.isclose(g.share.sum(), 1.0)
    for m in ([0.0, 0.0, 1.0], [1e12, 0.0, 1e-12], [1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [np.inf, 1.0, 1.0]):
        q = g.probabilities(np.array(m))
        assert np.isclose(q.sum(), 1.0, rtol=0, atol=1e-12), m
        assert (q >= 0.25 * g.share - 1e-15).all(), (m, q, g.share)
        cdf, w = g.tables(q)
        rows = np.diff(np.concatenate([[0.0], cdf.astype(np.float64)]))
        # each row: its light's probability times its power share within the light; weight P_g / Q_g
        expect = q[g.row_group] * g.row_share / g.share[g.row_group]
        assert np.allclose(rows, expect, rtol=1e-5, atol=1e-7) and cdf[-1] == 1.0
        assert np.allclose(w, g.share[g.row_group] / q[g.row_group], rtol=1e-6)
        assert w.max() <= 1.0 / 0.25 * (1 + 1e-6) and np.allclose((rows * w).sum(), 1.0, rtol=1e-5)
    # nothing learnt: by power; one light learnt useless: it keeps exactly the floor of its share
    assert np.allclose(g.probabilities(np.zeros(3)), g.share)
    q = g.probabilities(np.array([1.0, 1.0, 0.0]))
    assert np.isclose(q[2], 0.25 * g.share[2])


def _region_means(scene, passes: int, skew=None, **kw):
    """Per-pass mean luminance over 8 x 8 pixels nearer one light, the render and its hit positions."""
    r = Renderer(scene, photons_per_pass=40000, seed=11, radius=0.1, passes=passes, **kw)
    if skew is not None:
        r.guided.q = np.asarray(skew, float)
        r.group.set_emission(*r.guided.tables())
    sel = np.zeros((32, 32), bool)
    sel[12:20, 4:12] = True              # off-centre: the lights contribute unlike their powers
    sel = sel.ravel()
    out, prev = [], np.zeros(sel.sum())
    for _ in range(passes):
        r.run_pass()
        s = r.state.s_l[sel, 3].copy()
        out.append((s - prev).mean())
        prev = s
    return np.array(out), r, sel


def test_skewed_selection_keeps_every_pass_unbiased(two_lights):
    passes = 24
    # block_passes > passes: the skewed Q is never relearnt
    g, rg, sel = _region_means(two_lights, passes, skew=[0.1, 0.9], guided_emission=True, block_passes=1000)
    assert np.allclose(rg.guided.q, [0.1, 0.9])
    u, _, _ = _region_means(two_lights, passes)
    se = np.sqrt(g.var(ddof=1) / passes + u.var(ddof=1) / passes)
    z = (g.mean() - u.mean()) / se
    assert abs(z) < 4.0, (g.mean(), u.mean(), se)
    # against the closed form at the pixel-centre hitpoints (both lights, albedo 0.5, h = 1)
    from ppm_cl.validation.closed_form import camera_rays, trace_camera
    o, d = camera_rays(rg.scene, 32, 32, centre=True)
    x = trace_camera(rg.scene, o.reshape(-1, 3), d.reshape(-1, 3)).pos[sel]
    ref = sum(point_plane_radiance(np.hypot(x[:, 0] - px, x[:, 2]), intensity=i)
              for px, i in ((-0.5, 10.0), (0.5, 4.0))).mean()
    assert abs(g.mean() - ref) < 0.03 * ref + 4.0 * g.std(ddof=1) / np.sqrt(passes), (g.mean(), ref)
    assert np.isfinite(rg.image()).all()


def test_same_seed_bit_identical_and_resume(tmp_path):
    kw = dict(resolution=(32, 24), photons_per_pass=8000, seed=4, guided_emission=True, block_passes=2)
    runs = []
    for _ in range(2):
        r = Renderer("scenes/doorway.toml", passes=6, **kw)
        for _ in range(6):
            r.step()
        runs.append(r)
    a, b = runs
    assert np.array_equal(a.image(), b.image()) and np.array_equal(a.guided.q, b.guided.q)
    g = a.guided
    assert g.n_learn == 3 and g.q[0] > g.share[0]          # learnt: the seen room's light gains
    assert (g.q >= g.floor * g.share - 1e-12).all() and np.isclose(g.q.sum(), 1.0)
    # a checkpoint after pass 3 (mid-block) continues bit-identically, the learnt state with it
    r = Renderer("scenes/doorway.toml", passes=6, **kw)
    for _ in range(3):
        r.step()
    path = checkpoint.save(r, tmp_path / "g.ckpt.npz")
    r2 = checkpoint.load(path)
    for _ in range(3):
        r2.step()
    assert np.array_equal(r2.image(), a.image()) and np.array_equal(r2.guided.q, a.guided.q)


def test_refused_where_it_cannot_learn():
    with pytest.raises(OptionError, match="guided_emission"):
        Renderer("scenes/sensor-point.toml", guided_emission=True, image=False)
    from ppm_cl.cluster import refuse_unsplittable
    from ppm_cl.options import RenderOptions
    with pytest.raises(OptionError, match="guided_emission"):
        refuse_unsplittable(RenderOptions(guided_emission=True))
