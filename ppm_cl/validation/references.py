"""Reference images on disk: the Mitsuba renders that ship with the repository, and their checks.

``scripts/reference.py`` renders a Mitsuba 3 path-traced reference of a scene (minutes; it needs
the ``reference`` extra). So that the validation scripts' ``--quick`` runs need neither Mitsuba
nor those minutes, the references they use are shipped under ``scenes/ref/``, named
``SCENE-WxH.exr`` (with their JSON sidecar: spp, seeds, variant, Mitsuba version, the scene
file's SHA-256). :func:`load_reference` refuses a reference whose size differs from the render's
or whose recorded scene hash no longer matches the scene file (the scene was edited after the
reference was made: rerun the command it prints).

Shipped (``python scripts/reference.py SCENE -o scenes/ref/NAME-WxH.exr --resolution WxH --spp N
--seeds 16``):

* ``cornell-diffuse-64x48.exr``: 16384 spp as 16 seeds, ``scalar_rgb``, 56 s on 2 cores; per-pixel
  standard error median 0.32 % of the mean.
* ``cornell-caustics-64x48.exr``: 65536 spp as 16 seeds (its caustic is a path tracer's hard
  case; see the sidecar for the measured standard error).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from ..constants import LUMINANCE_WEIGHTS

def scene_sha256(scene_path) -> str:
    """The SHA-256 of the scene file's bytes (recorded by ``scripts/reference.py``)."""
    return hashlib.sha256(Path(scene_path).read_bytes()).hexdigest()


def shipped_reference(scene_path, resolution) -> Path:
    """Where the shipped reference of the scene file ``scene_path`` at ``resolution`` (W, H) lies
    (it may not exist): ``ref/NAME-WxH.exr`` beside the scene file, so it is found from a source
    tree and from any working directory, with no path inside the installed package."""
    W, H = resolution
    scene_path = Path(scene_path)
    return scene_path.parent / "ref" / f"{scene_path.stem}-{W}x{H}.exr"


def make_command(scene_path, out: Path, resolution, spp: int = 16384, seeds: int = 16) -> str:
    W, H = resolution
    return (f"python scripts/reference.py {scene_path} -o {out} --resolution {W}x{H} --spp {spp} --seeds {seeds}"
            f"   (needs pip install '.[reference]')")


def load_reference(path, scene_path, resolution):
    """``(L, se, meta)``: the reference's luminance and its standard error per pixel (H*W,), in the
    renderer's pixel order, and its metadata. Raises ``FileNotFoundError`` (with the command that
    makes it) if absent, ``ValueError`` if its size or its scene's hash does not match."""
    from ..film import read_exr
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no reference; make it with {make_command(scene_path, path, resolution)}")
    layers, meta = read_exr(path, required=("rgb", "stderr_Y"))
    H, W = layers["rgb"].shape[:2]
    if (W, H) != tuple(resolution):
        raise ValueError(f"{path}: is {W}x{H}, the render {resolution[0]}x{resolution[1]}; "
                         f"make one with {make_command(scene_path, path, resolution)}")
    want = meta.get("scene_sha256")
    if want and want != scene_sha256(scene_path):
        raise ValueError(f"{path}: was rendered from another version of {scene_path} (its SHA-256 differs); "
                         f"remake it with {make_command(scene_path, path, resolution)}")
    L = layers["rgb"].astype(np.float64).reshape(-1, 3) @ np.asarray(LUMINANCE_WEIGHTS)
    return L, layers["stderr_Y"].astype(np.float64).ravel(), meta


__all__ = ["scene_sha256", "shipped_reference", "make_command", "load_reference"]
