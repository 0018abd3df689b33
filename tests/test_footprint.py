"""Edge rays (ppm_cl/footprint.py, issue 16 part 3): extra emission-only eye rays in the pixels an
emitter's outline crosses.

The scene is a lamp and nothing else: a 1 x 0.6 square of radiance 1 seen head-on, its edges
crossing pixels at odd fractions, so a pixel's value is exactly its covered fraction
(``closed_form.emitter_coverage``) and its per-pass sample is pure emission (no hitpoint, no
photon noise)."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import small_render, write_scene
from ppm_cl.validation import closed_form as A

LAMP = """
name = "lamp-edges"
[camera]
position = [0.0, 0.0, 3.0]
look_at = [0.0, 0.0, 0.0]
fov = 30.0
resolution = [24, 16]
[materials.black]
type = "diffuse"
albedo = 0.0
[[lights]]
type = "area"
shape = "quad"
corner = [-0.437, -0.263, 0.0]
u = [0.9, 0.0, 0.0]
v = [0.0, 0.571, 0.0]
radiance = 1.0
material = "black"
"""


@pytest.fixture(scope="module")
def lamp(tmp_path_factory):
    path = write_scene(tmp_path_factory.mktemp("lamp"), "lamp-edges", LAMP)
    from ppm_cl.scene.format import load_scene
    return path, A.emitter_coverage(load_scene(path), 24, 16)[..., 0].ravel()


def per_pass_emission(path, passes, **kw):
    """(passes, P) the per-pass emission term (luminance) of each pixel."""
    from ppm_cl.render import Renderer
    # device_sums pinned: 'auto' keeps renders under 16 passes on the host's sums, whose last bits
    # (and so the marks at a borderline pixel) differ from the device's of the longer renders
    r = Renderer(path, passes=passes, photons_per_pass=1000,
                 seed=5, block_passes=4, **{"device_sums": True, **kw})
    out, prev = [], 0.0
    for _ in range(passes):
        r.step()
        out.append(r.state.s_e - prev)
        prev = r.state.s_e.copy()
    return r, np.array(out)


def test_edge_rays_mark_the_outline_and_stay_unbiased(lamp):
    """After the first block (4 passes) exactly the outline's pixels are marked: every pixel the
    edge cuts by more than 10 % either way, and none inside, outside, or cut by under 2 %. Over 64
    passes each pixel's mean emission is its covered fraction: |mean - c| within 4.5 standard
    errors of the per-pass spread plus 1e-6 (sobol points: the per-pass spread over-states the
    mean's error, so this is loose but can fail); and on the marked pixels the per-pass variance is
    at most 1/3 of the one-ray render's (5 rays: 1/5 or less expected; measured 0.13). Without a
    value edge_rays is 'auto': 4 here (sppm with an image)."""
    path, cov = lamp
    r0, e0 = per_pass_emission(path, 64, edge_rays=0)
    r4, e4 = per_pass_emission(path, 64, edge_rays=4)
    marked = r4.state.edge > 0
    assert not r0.state.edge.any()
    ra, ea = per_pass_emission(path, 8)                          # 'auto': the 4-ray render's passes
    assert ra.options.edge_rays == 4 and np.array_equal(ea, e4[:8])
    assert marked[(cov > 0.1) & (cov < 0.9)].all()
    assert not marked[(cov < 0.02) | (cov > 0.98)].any()
    for e in (e0, e4):
        m, se = e.mean(axis=0), e.std(axis=0, ddof=1) / np.sqrt(len(e))
        assert np.all(np.abs(m - cov) <= 4.5 * se + 1e-6), np.abs(m - cov).max()
    v0, v4 = e0[4:, marked].var(axis=0).mean(), e4[4:, marked].var(axis=0).mean()
    assert v4 < v0 / 3, (v4, v0)


def test_edge_rays_resume_bit_for_bit(lamp, tmp_path):
    """The marks live in the progressive state: 6 passes, a checkpoint, 6 more equal 12 straight
    (block_passes = 4, so the checkpoint falls inside a block with marks set)."""
    from ppm_cl.progressive import ProgressiveState
    from ppm_cl.render import Renderer
    path, _ = lamp
    kw = dict(photons_per_pass=1000, seed=5, block_passes=4, edge_rays=4)
    a = Renderer(path, passes=12, **kw)
    for _ in range(12):
        a.step()
    b = Renderer(path, passes=6, **kw)
    for _ in range(6):
        b.step()
    assert b.state.edge.any()
    # what a checkpoint holds: the float64 sums and the device's partial sums not yet added
    c = Renderer(path, passes=12, state=ProgressiveState.from_arrays(b.progressive.committed.arrays()),
                 pending_sums=b.progressive.pending_arrays(), **kw)
    for _ in range(6):
        c.step()
    np.testing.assert_array_equal(a.state.s_l, c.state.s_l)
    np.testing.assert_array_equal(a.state.edge, c.state.edge)


def test_edge_rays_off_where_no_emitter_is_seen():
    """point-plane sees no emitter: no pixel is marked and the image is bit-identical with and
    without edge rays."""
    a, la, _ = small_render("scenes/point-plane.toml", passes=9, block_passes=4, resolution=(32, 24))
    b, lb, _ = small_render("scenes/point-plane.toml", passes=9, block_passes=4, resolution=(32, 24), edge_rays=4)
    assert not b.state.edge.any()
    np.testing.assert_array_equal(a.state.s_l, b.state.s_l)


def test_edge_rays_option_checks():
    from ppm_cl.cluster import refuse_unsplittable
    from ppm_cl.options import OptionError, RenderOptions
    with pytest.raises(OptionError, match="edge_rays"):
        RenderOptions(edge_rays=-1)
    with pytest.raises(OptionError, match="edge_rays"):
        refuse_unsplittable(RenderOptions(edge_rays=4))
