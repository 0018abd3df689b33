"""Shared fixtures."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def device():
    """The default OpenCL device (PoCL CPU unless PPM_CL_DEVICE says otherwise), opened once."""
    from ppm_cl.device import open_device

    return open_device()


# --- helpers the test modules share (import them: ``from conftest import write_scene``) ----------

def write_scene(folder, name: str, body: str):
    """``folder/name.toml`` holding ``body`` (dedented); returns its path."""
    import textwrap
    from pathlib import Path
    p = Path(folder) / f"{name}.toml"
    p.write_text(textwrap.dedent(body))
    return p


def write_obj(path, tris):
    """A Wavefront OBJ of the (T, 3, 3) triangles, one vertex per corner, exact reprs."""
    from pathlib import Path

    import numpy as np
    tris = np.asarray(tris, float).reshape(-1, 3, 3)
    lines = ["v %r %r %r" % tuple(float(x) for x in v) for t in tris for v in t]
    lines += [f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}" for i in range(len(tris))]
    Path(path).write_text("\n".join(lines) + "\n")


def small_render(scene, passes: int = 4, **kw):
    """A few passes of a small render: (renderer, layers, log records). Defaults 5000 photons a
    pass and seed 3; any render option as a keyword."""
    from ppm_cl.outputs import layers
    from ppm_cl.render import Renderer
    kw.setdefault("photons_per_pass", 5000)
    kw.setdefault("seed", 3)
    r = Renderer(scene, passes=passes, **kw)
    recs = [r.step() for _ in range(passes)]
    return r, layers(r), recs


#: Render options of the tests whose subject is the photons' density estimate of *direct* light
#: (radiometry and energy through photons, the bias and its Laplacian, the shadow-edge flags, the
#: photon-density radius rule, photon emission from luminaires and headlamps): the default
#: ``direct_light = "rays"`` computes direct light by shadow rays and leaves the photons only
#: what bounced, which on these scenes is little or nothing.
PHOTON_DIRECT = {"direct_light": "photons"}

#: A grey (albedo 0.5) diffuse 4 x 4 floor at y = 0 facing +y, as TOML: the point-plane scenes' surface.
GREY_FLOOR = """
[materials.grey]
type = "diffuse"
albedo = 0.5

[[shapes]]
type = "quad"
material = "grey"
corner = [-2.0, 0.0, -2.0]
u = [0.0, 0.0, 4.0]
v = [4.0, 0.0, 0.0]
"""

#: A camera 3 above the origin looking straight down (32x32, 50 degrees) at GREY_FLOOR, as TOML: the
#: point-plane scenes without their light (tests add theirs).
TOP_VIEW_FLOOR = """
[camera]
position = [0.0, 3.0, 0.0]
look_at = [0.0, 0.0, 0.0]
up = [0.0, 0.0, -1.0]
fov = 50.0
resolution = [32, 32]
""" + GREY_FLOOR


def closed_box_walls(material: str) -> str:
    """The six inward quads of the closed box [-1, 1]^3 in ``material``, as ``[[shapes]]`` TOML."""
    walls = []
    for corner, u, v in [([-1, -1, -1], [0, 0, 2], [2, 0, 0]), ([-1, 1, -1], [2, 0, 0], [0, 0, 2]),
                         ([-1, -1, -1], [2, 0, 0], [0, 2, 0]), ([-1, -1, 1], [0, 2, 0], [2, 0, 0]),
                         ([-1, -1, -1], [0, 2, 0], [0, 0, 2]), ([1, -1, -1], [0, 0, 2], [0, 2, 0])]:
        walls.append(f'[[shapes]]\ntype = "quad"\nmaterial = "{material}"\ncorner = {corner}\nu = {u}\nv = {v}\n')
    return "".join(walls)
