"""The shipped Mitsuba references (scenes/ref/) and their checks (ppm_cl.validation.references).

The validation scripts' --quick runs read these instead of asking for a Mitsuba render; a reference
that no longer belongs to its scene file (edited since) or to the render's size is refused, naming
the command that remakes it. Fails if a shipped file is missing, unreadable, of the wrong size, or
if its scene file has been edited without remaking it.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from ppm_cl.film import read_exr, write_exr
from ppm_cl.validation import references as R

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = [("cornell-diffuse", (64, 48)), ("cornell-caustics", (64, 48))]


@pytest.mark.parametrize("name,res", SHIPPED)
def test_shipped_reference_loads_and_matches_its_scene(name, res):
    path = R.shipped_reference(ROOT / "scenes" / f"{name}.toml", res)
    L, se, meta = R.load_reference(path, ROOT / "scenes" / f"{name}.toml", res)
    assert L.shape == se.shape == (res[0] * res[1],)
    assert np.all(np.isfinite(L)) and np.all(L >= 0) and np.all(se >= 0)
    assert meta["scene_sha256"] == R.scene_sha256(ROOT / "scenes" / f"{name}.toml")
    assert meta["spp"] >= 16384 and meta["seeds"] >= 8
    # the reference's own noise is small next to the errors it is used to measure (>= 6 % at the stop)
    assert np.median(se[L > 0] / L[L > 0]) < 0.01


def test_reference_refused_when_stale_or_wrong_size(tmp_path):
    name, res = SHIPPED[0]
    src = R.shipped_reference(ROOT / "scenes" / f"{name}.toml", res)
    scene = tmp_path / f"{name}.toml"
    shutil.copy(ROOT / "scenes" / f"{name}.toml", scene)
    R.load_reference(src, scene, res)                          # same bytes: accepted
    with pytest.raises(ValueError, match="is 64x48, the render 32x24"):
        R.load_reference(src, scene, (32, 24))
    scene.write_text(scene.read_text() + "\n# edited\n")
    with pytest.raises(ValueError, match="another version"):
        R.load_reference(src, scene, res)
    with pytest.raises(FileNotFoundError, match="scripts/reference.py"):
        R.load_reference(tmp_path / "none.exr", scene, res)
    # a reference without a recorded hash (made before it was recorded) is accepted
    layers, meta = read_exr(src)
    meta.pop("scene_sha256")
    meta.pop("channels", None)
    old = write_exr(tmp_path / "old.exr", {k: layers[k] for k in ("rgb", "stderr", "stderr_Y")}, meta)
    R.load_reference(old, scene, res)
