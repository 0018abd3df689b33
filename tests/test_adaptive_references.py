"""The references of scripts/speed_accuracy.py --adaptive's further scenes (ADAPT_MORE_SCENES): the
box downsampling of smallppm's pbrt-v4 render, its orientation against a ppm-cl render, and that the
adaptive radius leaves the office's sensors as they are (it acts on the image's pixels only)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))


def test_box_downsample_is_the_block_mean():
    from speed_accuracy import box_downsample
    img = np.arange(4 * 6 * 3, dtype=float).reshape(4, 6, 3)      # H 4, W 6
    out = box_downsample(img, (3, 2))
    assert out.shape == (2, 3, 3)
    for y in range(2):
        for x in range(3):
            assert np.allclose(out[y, x], img[2 * y:2 * y + 2, 2 * x:2 * x + 2].mean(axis=(0, 1)))
    with pytest.raises(ValueError):
        box_downsample(img, (4, 2))


def test_smallppm_pbrt_reference_matches_a_ppm_cl_render():
    """A seeded 8-pass render of smallppm at 32x24 against pbrt's 512x384 render averaged 16x16:
    within 15 % relative RMSE (measured 10.5 %: the 8 passes' noise), and far closer than against the
    reference upside down (86 %) or mirrored left to right (40 %)."""
    import speed_accuracy as sa
    if not sa.PBRT_REFERENCES["smallppm"].exists():
        pytest.skip("the shared bench folder's pbrt-v4 reference is not beside this checkout")
    pytest.importorskip("OpenImageIO")
    from ppm_cl.render import Renderer
    res = (32, 24)
    L, note = sa.pbrt_reference("smallppm", res)
    assert "16x16" in note and L.shape == (32 * 24,)
    r = Renderer(ROOT / "scenes" / "smallppm.toml", passes=8, photons_per_pass=50_000, resolution=res, seed=5)
    for _ in range(8):
        r.step()
    Y = r.progressive.radiance()[:, 3]
    rel = lambda ref: float(np.sqrt(np.mean((Y - ref) ** 2)) / ref.mean())  # noqa: E731
    flipped = L.reshape(24, 32)[::-1].reshape(-1)
    mirrored = L.reshape(24, 32)[:, ::-1].reshape(-1)
    assert rel(L) < 0.15, rel(L)
    assert rel(flipped) > 2.5 * rel(L) and rel(mirrored) > 2.5 * rel(L), (rel(L), rel(flipped), rel(mirrored))


def test_adaptive_radius_leaves_the_sensors_unchanged():
    """The sensors' progressive state has the global schedule and no adaptation (ppm_cl/sensors.py):
    the same seed gives bit-identical sensor values with adaptive_radius on and off (past a block
    end, where the image's scales change), while the image differs."""
    from ppm_cl.render import Renderer
    out = {}
    for on in (False, True):
        r = Renderer(ROOT / "scenes" / "office.toml", passes=12, photons_per_pass=20_000, resolution=(32, 24),
                     seed=3, adaptive_radius=on)
        assert r.options.block_passes < 12
        for _ in range(12):
            r.step()
        out[on] = (r.sensors.progressive.radiance().copy(), r.progressive.radiance()[:, 3].copy())
    assert np.array_equal(out[False][0], out[True][0])
    assert not np.array_equal(out[False][1], out[True][1])


def test_adaptive_scene_tables_are_consistent():
    """Every --adaptive scene (ADAPT_SCENES, ADAPT_MORE_SCENES): a "closed" reference exactly where
    ppm_cl.validation.closed_form has one, the same kind as the other tables that name the scene
    (DIRECT_SCENES, GUIDED_SCENES), and a resolution of the scene's own camera aspect."""
    import speed_accuracy as sa
    from ppm_cl.scene.format import load_scene
    from ppm_cl.validation.closed_form import has_reference
    table = {**sa.ADAPT_SCENES, **sa.ADAPT_MORE_SCENES}
    assert not set(sa.ADAPT_SCENES) & set(sa.ADAPT_MORE_SCENES)
    for name, (res, extra, kind) in table.items():
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        assert kind in ("closed", "mitsuba", "long", "pbrt"), (name, kind)
        assert (kind == "closed") == has_reference(scene), (name, kind)
        assert res[0] * scene.camera.height == res[1] * scene.camera.width, (name, res)
        for other in (sa.DIRECT_SCENES, sa.GUIDED_SCENES):
            if name in other:
                assert other[name][2] == kind and other[name][0] == res, (name, other[name])
