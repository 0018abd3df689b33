"""The TOML scene format: shipped scenes, every refusal of bad input, geometry, and a fuzz test.

``python tests/test_scene_format.py`` prints the "bad input -> message" table of
docs/scene-format.md by running the loader on :data:`BAD_INPUTS`.
"""
from __future__ import annotations

import json
import math
import shutil
import tempfile
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

from ppm_cl.scene import geometry
from ppm_cl.scene.format import SceneError, SceneWarning, load_scene
from ppm_cl.scene.types import AreaLight, PointLight, SpotLight

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"
SHIPPED = sorted(SCENES.glob("*.toml"))


def normals(tris):
    t = np.asarray(tris, float)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# --- shipped scenes ----------------------------------------------------------------------------

def test_the_expected_scenes_are_shipped():
    names = {p.stem for p in SHIPPED}
    assert {"point-plane", "cornell-caustics", "smallppm", "ring"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scene_loads_and_is_consistent(path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")              # a shipped scene needs no repair
        s = load_scene(path)
    assert s.name == path.stem and s.path == str(path)
    assert s.tri_verts.dtype == np.float32 and s.tri_verts.shape == (s.n_tris, 3, 3)
    assert s.tri_mat.dtype == np.int32 and s.tri_mat.shape == (s.n_tris,)
    assert s.spheres.dtype == np.float32 and s.spheres.shape[1:] == (4,)
    assert s.sphere_mat.dtype == np.int32 and s.sphere_mat.shape == (len(s.spheres),)
    assert np.all((s.prim_material() >= 0) & (s.prim_material() < len(s.materials)))
    assert np.all(geometry.triangle_areas(s.tri_verts) > 0) and np.all(s.spheres[:, 3] > 0)
    for m in s.materials:
        assert np.all((m.color >= 0) & (m.color <= 1))
    table, cdf, power = s.emitters()
    assert len(s.lights) >= 1 and np.all(power > 0) and cdf[-1] == 1.0
    f, r, u = s.camera.frame()
    assert abs(f @ r) < 1e-12 and abs(f @ u) < 1e-12


def test_point_plane():
    s = load_scene(SCENES / "point-plane.toml")
    assert (s.n_tris, len(s.spheres), len(s.materials)) == (2, 0, 1)
    assert (s.camera.width, s.camera.height, s.camera.fov_y) == (128, 128, 50.0)
    assert np.allclose(s.materials[0].color, 0.5)
    lo, hi = s.bounds()
    assert np.allclose(lo, [-2, 0, -2]) and np.allclose(hi, [2, 0, 2])
    assert np.allclose(normals(s.tri_verts), [0, 1, 0])       # facing the light
    (light,) = s.lights
    assert isinstance(light, PointLight) and np.allclose(light.position, [0, 1, 0])
    assert np.allclose(light.power(), 4 * np.pi * 10)


def test_smallppm_geometry_is_exact():
    s = load_scene(SCENES / "smallppm.toml")
    cam = s.camera
    assert np.array_equal(cam.position, [50, 48, 295.6]) and np.array_equal(cam.look_at, [50, 47.957388, 294.6])
    assert np.array_equal(cam.up, [0, 1, 0]) and cam.fov_y == 28.8 and (cam.width, cam.height) == (1024, 768)
    assert math.isclose(2 * math.degrees(math.atan(0.5135 / 2)), 28.8, abs_tol=0.01)
    by_name = {m.name: m for m in s.materials}
    walls = {}                                   # material + plane -> the wall's triangles
    for i in range(0, s.n_tris, 2):
        pair = s.tri_verts[i:i + 2].astype(float)
        axis = int(np.argmax(np.abs(normals(pair)[0])))
        walls[(s.materials[s.tri_mat[i]].name, axis, float(pair[0, 0, axis]))] = pair
    assert set(walls) == {("red", 0, 1.0), ("blue", 0, 99.0), ("grey", 2, 0.0), ("grey", 1, 0.0),
                          ("grey", 1, np.float32(81.6))}
    lo, hi = s.bounds()
    assert np.allclose(lo, [1, 0, 0]) and np.allclose(hi, [99, 81.6, 170])
    centre = np.array([50, 40.8, 85])
    for pair in walls.values():                  # every wall faces into the box
        assert np.all(normals(pair) @ (centre - pair[:, 0].mean(axis=0)) > 0)
    assert np.allclose(by_name["red"].color, [.75, .25, .25]) and np.allclose(by_name["blue"].color, [.25, .25, .75])
    assert np.allclose(by_name["grey"].color, .75)
    spheres = {s.materials[m].name: tuple(map(float, sp)) for sp, m in zip(s.spheres, s.sphere_mat)}
    assert np.allclose(spheres["mirror"], [27, 16.5, 47, 16.5]) and np.allclose(spheres["glass"], [73, 16.5, 88, 16.5])
    assert np.allclose(spheres["white"], [50, 8.5, 60, 8.5])
    assert by_name["mirror"].kind == "mirror" and np.allclose(by_name["mirror"].color, .999)
    assert by_name["glass"].kind == "glass" and by_name["glass"].ior == 1.5 and np.allclose(by_name["glass"].color, 1)
    assert by_name["white"].kind == "diffuse" and np.allclose(by_name["white"].color, .999)
    (light,) = s.lights
    assert np.array_equal(light.position, [50, 60, 85]) and np.array_equal(light.intensity, [2500] * 3)
    assert np.allclose(s.total_power(), 4 * np.pi * 2500)
    # the red wall (x = 1) is on the image's left: image +x is the camera's right
    f, right, up = cam.frame()
    assert right @ ([1, 40.8, 85] - cam.position) < 0 < right @ ([99, 40.8, 85] - cam.position)
    assert up[1] > 0


def test_cornell_caustics_area_light():
    s = load_scene(SCENES / "cornell-caustics.toml")
    (light,) = s.lights
    assert isinstance(light, AreaLight) and len(light.triangles) == 2
    assert np.isclose(light.areas().sum(), 0.16, rtol=1e-6) and np.allclose(light.radiance, 50)
    assert np.allclose(light.power(), np.pi * 0.16 * 50, rtol=1e-6)
    assert np.allclose(s.total_power(), np.pi * 0.16 * 50, rtol=1e-6)
    assert np.allclose(normals(light.triangles), [0, -1, 0])     # shines down
    lm = s.materials[-1]
    assert lm.name == "__light_0" and lm.kind == "diffuse" and np.allclose(lm.emission, 50)
    assert np.allclose(lm.color, 0.75)                             # from its material = "white"
    emissive = s.tri_mat == len(s.materials) - 1
    assert np.array_equal(s.tri_verts[emissive], light.triangles)
    assert [m.name for m in s.materials[:-1]] == ["white", "red", "green", "glass", "mirror"]
    kinds = {s.materials[m].kind: sp for sp, m in zip(s.spheres, s.sphere_mat)}
    glass = kinds["glass"]
    assert np.isclose(glass[1], glass[3])                          # resting on the floor, under the light


def test_ring_mesh():
    s = load_scene(SCENES / "ring.toml")
    ring = s.tri_verts[s.tri_mat == [m.name for m in s.materials].index("chrome")].astype(float)
    assert len(ring) == 256
    r = np.hypot(ring[..., 0], ring[..., 2])
    assert np.allclose(r, 1, atol=1e-6) and np.allclose(sorted(set(ring[..., 1].ravel())), [0, 0.3])
    centroid = ring.mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", normals(ring), centroid * [1, 0, 1]) > 0)   # wound outward
    assert isinstance(s.lights[0], PointLight)


def test_ring_mesh_script_reproduces_the_shipped_mesh():
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_ring_mesh", ROOT / "scripts/make_ring_mesh.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.ring_obj(128) == (SCENES / "meshes/ring.obj").read_text()


def test_resolution_argument_overrides_the_camera():
    s = load_scene(SCENES / "point-plane.toml", resolution=(32, 16))
    assert (s.camera.width, s.camera.height) == (32, 16)
    with pytest.raises(SceneError, match="resolution argument"):
        load_scene(SCENES / "point-plane.toml", resolution=(0, 16))


# --- a scene that uses every feature, and its bad variants ----------------------------------

BASE = """\
name = "bad"
[camera]
position = [0.0, 1.0, 5.0]
look_at = [0.0, 1.0, 0.0]
up = [0.0, 1.0, 0.0]
fov = 40.0
resolution = [64, 48]

[materials.white]
type = "diffuse"
albedo = 0.5

[materials.chrome]
type = "mirror"
reflectance = 0.9

[materials.glass]
type = "glass"
ior = 1.5
tint = [1.0, 1.0, 1.0]

[[shapes]]
type = "quad"
material = "white"
corner = [-2.0, 0.0, -2.0]
u = [0.0, 0.0, 4.0]
v = [4.0, 0.0, 0.0]

[[shapes]]
type = "box"
material = "chrome"
min = [-0.5, 0.0, -0.5]
max = [0.5, 0.4, 0.5]

[[shapes]]
type = "sphere"
material = "glass"
center = [0.0, 1.0, 0.0]
radius = 0.5

[[shapes]]
type = "mesh"
material = "white"
file = "tri.obj"
translate = [0.0, 2.0, 0.0]
scale = 0.5
rotate = [0.0, 1.0, 0.0, 30.0]

[[lights]]
type = "point"
position = [0.0, 3.0, 0.0]
intensity = [10.0, 10.0, 10.0]

[[lights]]
type = "spot"
position = [1.0, 3.0, 0.0]
look_at = [0.0, 0.0, 0.0]
intensity = 20.0
cone_angle = 30.0
falloff = 2.0

[[lights]]
type = "area"
shape = "quad"
corner = [-0.25, 2.9, -0.25]
u = [0.5, 0.0, 0.0]
v = [0.0, 0.0, 0.5]
radiance = 5.0
material = "white"
"""

#: mesh files next to the scene
MESHES = {
    "tri.obj": "v 0 0 0\nv 1 0 0\nv 0 0 1\nf 1 3 2\n",
    "flat.obj": "v 0 0 0\nv 1 0 0\nv 2 0 0\nv nan 0 0\nf 1 2 3\nf 1 1 2\nf 4 2 3\n",
    "broken.ply": "ply\nformat ascii 1.0\nelement vertex 3\nend_header\n0 0\n",
    "notes.txt": "not a mesh\n",
    "far.obj": "v 0 0 0\nv 0 0 1\nv 1e30 0 0\nf 1 2 3\n",
    "garbage.stl": bytes(np.random.default_rng(0).integers(0, 256, 2000, dtype=np.uint8)),
}


_IES_HEAD = "IESNA:LM-63-2002\n[TEST] scene-format tests\nTILT=NONE\n"
#: luminaire files next to the scene (photometry: a 7-angle axial table)
LUMINAIRE_FILES = {
    "lamp.ies": _IES_HEAD + "1 1000.0 1.0 7 1 1 2 0.1 0.1 0.05\n1.0 1.0 20\n"
                "0.0 30.0 60.0 90.0 120.0 150.0 180.0\n0.0\n100.0 90.0 70.0 40.0 20.0 10.0 5.0\n",
    "broken.ies": _IES_HEAD + "1 1000.0 1.0 7 1 1 2 0.1 0.1 0.05\n1.0 1.0 20\n"
                  "0.0 30.0 60.0 90.0 120.0 150.0 180.0\n0.0\n100.0 90.0 seventy 40.0 20.0 10.0 5.0\n",
    "dark.ies": _IES_HEAD + "1 1000.0 1.0 2 1 1 2 0.1 0.1 0.05\n1.0 1.0 20\n0.0 90.0\n0.0\n0.0 0.0\n",
}
#: a luminaire light appended to BASE (it is then [lights[3]])
LUMINAIRE = '\n[[lights]]\ntype = "luminaire"\nfile = "lamp.ies"\nposition = [0.0, 2.5, 0.0]\n'


def with_luminaire(*edits):
    """BASE plus :data:`LUMINAIRE`, then ``edits`` (old, new) inside the luminaire's block only."""
    def apply(text):
        block = LUMINAIRE
        for old, new in edits:
            assert old in block, old
            block = block.replace(old, new, 1)
        return text + block
    return apply


def write_scene(folder: Path, text: str, name: str = "scene.toml") -> Path:
    for lum, content in LUMINAIRE_FILES.items():
        (folder / lum).write_text(content)
    for mesh, content in MESHES.items():
        if isinstance(content, bytes):
            (folder / mesh).write_bytes(content)
        else:
            (folder / mesh).write_text(content)
    path = folder / name
    path.write_text(text)
    return path


def edit(old: str, new: str, count: int = 1):
    def apply(text):
        assert text.count(old) >= count, old
        return text.replace(old, new, count)
    return apply


def section(n: int, old: str, new: str):
    """Replace ``old`` inside the n-th TOML table header block (0-based) of BASE only."""
    def apply(text):
        parts = text.split("\n\n")
        assert old in parts[n], (n, old)
        parts[n] = parts[n].replace(old, new, 1)
        return "\n\n".join(parts)
    return apply


def drop_lights(text):
    return text[: text.index("[[lights]]")]


# blocks of BASE (split on blank lines): 0 camera, 1 white, 2 chrome, 3 glass, 4 quad, 5 box,
# 6 sphere, 7 mesh, 8 point, 9 spot, 10 area
BAD_INPUTS = [
    # (id, edit, table, field, value as printed, part of the reason)
    ("toml-syntax", edit("fov = 40.0", "fov = = 40.0"), None, None, None, "line 6"),
    ("unknown-top-level-table", lambda t: t + "\n[lihgts]\ntype = 'point'\n", "lihgts", None, None, "'lights'"),
    ("unknown-top-level-key", edit('name = "bad"', 'nmae = "bad"'), None, "nmae", '"bad"', "'name'"),
    ("name-not-string", edit('name = "bad"', "name = 3"), None, "name", "3", "string"),
    ("shapes-as-table", lambda t: t.split("[[shapes]]")[0] + "[shapes]" + t.split("[[shapes]]")[1]
     + t[t.index("[[lights]]"):], None, "shapes", None, "[[shapes]]"),
    ("shape-not-table", lambda t: "shapes = [1]\n" + t.split("[[shapes]]")[0] + t[t.index("[[lights]]"):],
     "shapes[0]", None, "1", "table"),
    ("camera-table-typo", edit("[camera]", "[camera_]"), "camera_", None, None, "'camera'"),
    ("no-camera", lambda t: t.replace(t[t.index("[camera]"):t.index("[materials.white]")], ""), "camera", None,
     None, "no [camera] table"),
    ("unknown-field-typo", edit("ior = 1.5", "iro = 1.5"), "materials.glass", "iro", "1.5", "'ior'"),
    ("field-of-another-type", edit("reflectance = 0.9", "albedo = 0.9"), "materials.chrome", "albedo", "0.9",
     "is a field of diffuse materials"),
    ("missing-field", edit("fov = 40.0\n", ""), "camera", "fov", None, "missing"),
    ("missing-type", section(1, 'type = "diffuse"\n', ""), "materials.white", "type", None, "missing"),
    ("wrong-type-number", edit("fov = 40.0", 'fov = "wide"'), "camera", "fov", '"wide"', "a string"),
    ("wrong-type-bool", edit("radius = 0.5", "radius = true"), "shapes[2]", "radius", "true", "a boolean"),
    ("wrong-type-vector", edit("center = [0.0, 1.0, 0.0]", 'center = "origin"'), "shapes[2]", "center",
     '"origin"', "3-vector"),
    ("vector-too-short", edit("position = [0.0, 1.0, 5.0]", "position = [0.0, 1.0]"), "camera", "position",
     "[0.0, 1.0]", "2 components"),
    ("vector-too-long", edit("max = [0.5, 0.4, 0.5]", "max = [0.5, 0.4, 0.5, 1.0]"), "shapes[1]", "max",
     "[0.5, 0.4, 0.5, 1.0]", "4 components"),
    ("vector-nan", edit("corner = [-2.0, 0.0, -2.0]", "corner = [-2.0, nan, -2.0]"), "shapes[0]", "corner",
     "[-2.0, nan, -2.0]", "component 1 is nan"),
    ("vector-inf", edit("position = [0.0, 3.0, 0.0]", "position = [0.0, inf, 0.0]"), "lights[0]", "position",
     "[0.0, inf, 0.0]", "component 1 is inf"),
    ("vector-string-component", edit("look_at = [0.0, 1.0, 0.0]", 'look_at = [0.0, "1", 0.0]'), "camera",
     "look_at", '[0.0, "1", 0.0]', "component 1 is a string"),
    ("number-too-large", edit("radius = 0.5", "radius = 1e30"), "shapes[2]", "radius", "1e+30", "too large"),
    ("coordinate-too-large", edit("position = [0.0, 1.0, 5.0]", "position = [0.0, 1.0, 5e12]"), "camera",
     "position", "[0.0, 1.0, 5000000000000.0]", "|x| > 1e+12"),
    ("toml-nested-too-deep", lambda t: "deep = " + "[" * 3000 + "]" * 3000 + "\n" + t, None, None, None,
     "nested too deeply"),
    ("sphere-too-small", edit("radius = 0.5", "radius = 1e-9"), "shapes[2]", "radius", "1e-09",
     "below 1e-6 of the scene's extent"),
    ("quad-too-small", section(4, "u = [0.0, 0.0, 4.0]\nv = [4.0, 0.0, 0.0]", "u = [0.0, 0.0, 4e-6]\nv = [4e-6, 0.0, 0.0]"),
     "shapes[0]", "u", "[0.0, 0.0, 4e-06]", "below 1e-6 of the scene's extent"),
    ("mesh-too-small", edit("scale = 0.5", "scale = 1e-7"), "shapes[3]", "file", '"tri.obj"',
     "below 1e-6 of the scene's extent"),
    ("albedo-negative", edit("albedo = 0.5", "albedo = [0.5, -0.1, 0.5]"), "materials.white", "albedo",
     "[0.5, -0.1, 0.5]", "negative"),
    ("albedo-above-one", edit("albedo = 0.5", "albedo = 1.2"), "materials.white", "albedo", "1.2", "energy"),
    ("reflectance-above-one", edit("reflectance = 0.9", "reflectance = [1.0, 1.5, 1.0]"), "materials.chrome",
     "reflectance", "[1.0, 1.5, 1.0]", "energy"),
    ("tint-above-one", edit("tint = [1.0, 1.0, 1.0]", "tint = [1.0, 1.0, 1.01]"), "materials.glass", "tint",
     "[1.0, 1.0, 1.01]", "energy"),
    ("colour-wrong-length", edit("albedo = 0.5", "albedo = [0.5, 0.5]"), "materials.white", "albedo",
     "[0.5, 0.5]", "2 components"),
    ("ior-negative", edit("ior = 1.5", "ior = -1.0"), "materials.glass", "ior", "-1.0",
     "must be a finite number >= 0.01 and <= 100"),
    ("ior-nan", edit("ior = 1.5", "ior = nan"), "materials.glass", "ior", "nan", "it is nan"),
    ("ior-too-large", edit("ior = 1.5", "ior = 1000.0"), "materials.glass", "ior", "1000.0", "<= 100"),
    ("reserved-material-name", edit("[materials.white]", "[materials.__light_0]"), "materials.__light_0", None,
     None, "reserved"),
    ("unknown-material-type", edit('type = "mirror"', 'type = "mirorr"'), "materials.chrome", "type",
     '"mirorr"', "'mirror'"),
    ("unknown-material-reference", edit('material = "chrome"', 'material = "crome"'), "shapes[1]", "material",
     '"crome"', "'chrome'"),
    ("unknown-shape-type", edit('type = "sphere"', 'type = "sphree"'), "shapes[2]", "type", '"sphree"',
     "'sphere'"),
    ("unknown-light-type", edit('type = "spot"', 'type = "spotlight"'), "lights[1]", "type", '"spotlight"',
     "'spot'"),
    ("quad-zero-area", section(4, "u = [0.0, 0.0, 4.0]", "u = [8.0, 0.0, 0.0]"), "shapes[0]", "v",
     "[4.0, 0.0, 0.0]", "zero area"),
    ("box-inside-out", edit("max = [0.5, 0.4, 0.5]", "max = [0.5, -0.4, 0.5]"), "shapes[1]", "max",
     "[0.5, -0.4, 0.5]", "greater than min"),
    ("sphere-radius-zero", edit("radius = 0.5", "radius = 0"), "shapes[2]", "radius", "0", "> 0"),
    ("sphere-radius-negative", edit("radius = 0.5", "radius = -1.0"), "shapes[2]", "radius", "-1.0", "> 0"),
    ("mesh-file-missing", edit('file = "tri.obj"', 'file = "nope.obj"'), "shapes[3]", "file", '"nope.obj"',
     "not found"),
    ("mesh-fails-to-load", edit('file = "tri.obj"', 'file = "broken.ply"'), "shapes[3]", "file",
     '"broken.ply"', "could not load"),
    ("mesh-unknown-format", edit('file = "tri.obj"', 'file = "notes.txt"'), "shapes[3]", "file",
     '"notes.txt"', "could not load"),
    ("mesh-all-degenerate", edit('file = "tri.obj"', 'file = "flat.obj"'), "shapes[3]", "file", '"flat.obj"',
     "all 3 are degenerate"),
    ("mesh-binary-garbage", edit('file = "tri.obj"', 'file = "garbage.stl"'), "shapes[3]", "file",
     '"garbage.stl"', "not a text STL file"),
    ("mesh-vertex-too-large", edit('file = "tri.obj"', 'file = "far.obj"'), "shapes[3]", "file", '"far.obj"',
     "vertex 2 (0-based) = [1e+30, 0.0, 0.0]"),
    ("mesh-vertex-too-large-after-transform", edit("scale = 0.5", "scale = 1e13"), "shapes[3]", "file",
     '"tri.obj"', "after the transform"),
    ("mesh-scale-zero", edit("scale = 0.5", "scale = [1.0, 0.0, 1.0]"), "shapes[3]", "scale",
     "[1.0, 0.0, 1.0]", "non-zero"),
    ("mesh-rotate-zero-axis", edit("rotate = [0.0, 1.0, 0.0, 30.0]", "rotate = [0.0, 0.0, 0.0, 30.0]"),
     "shapes[3]", "rotate", "[0.0, 0.0, 0.0, 30.0]", "axis"),
    ("mesh-rotate-short", edit("rotate = [0.0, 1.0, 0.0, 30.0]", "rotate = [0.0, 1.0, 30.0]"), "shapes[3]",
     "rotate", "[0.0, 1.0, 30.0]", "3 components"),
    ("mesh-matrix-and-scale", edit("rotate = [0.0, 1.0, 0.0, 30.0]", "matrix = [[1, 0, 0, 0], [0, 1, 0, 0], "
                                   "[0, 0, 1, 0], [0, 0, 0, 1]]"), "shapes[3]", "matrix", "[[1, 0, 0, 0]",
     "cannot be combined with translate, scale"),
    ("mesh-matrix-singular", edit("translate = [0.0, 2.0, 0.0]\nscale = 0.5\nrotate = [0.0, 1.0, 0.0, 30.0]",
                                  "matrix = [[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]"),
     "shapes[3]", "matrix", "[[1, 0, 0, 0], [0, 0, 0, 0]", "singular"),
    ("mesh-matrix-projective", edit("translate = [0.0, 2.0, 0.0]\nscale = 0.5\nrotate = [0.0, 1.0, 0.0, 30.0]",
                                    "matrix = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]"),
     "shapes[3]", "matrix", "[[1, 0, 0, 0], [0, 1, 0, 0]", "last row"),
    ("camera-fov-zero", edit("fov = 40.0", "fov = 0.0"), "camera", "fov", "0.0", "> 0 and < 180"),
    ("camera-fov-180", edit("fov = 40.0", "fov = 180"), "camera", "fov", "180", "> 0 and < 180"),
    ("camera-looks-at-itself", edit("look_at = [0.0, 1.0, 0.0]", "look_at = [0.0, 1.0, 5.0]"), "camera",
     "look_at", "[0.0, 1.0, 5.0]", "equals the camera position"),
    ("camera-up-parallel", edit("up = [0.0, 1.0, 0.0]", "up = [0.0, 0.0, -2.0]"), "camera", "up",
     "[0.0, 0.0, -2.0]", "parallel to the view direction"),
    ("camera-up-zero", edit("up = [0.0, 1.0, 0.0]", "up = [0.0, 0.0, 0.0]"), "camera", "up", "[0.0, 0.0, 0.0]",
     "zero vector"),
    ("resolution-zero", edit("resolution = [64, 48]", "resolution = [0, 48]"), "camera", "resolution",
     "[0, 48]", "[1, 16384]"),
    ("resolution-absurd", edit("resolution = [64, 48]", "resolution = [100000, 48]"), "camera", "resolution",
     "[100000, 48]", "[1, 16384]"),
    ("resolution-float", edit("resolution = [64, 48]", "resolution = [64.5, 48]"), "camera", "resolution",
     "[64.5, 48]", "integers"),
    ("resolution-one-number", edit("resolution = [64, 48]", "resolution = 64"), "camera", "resolution", "64",
     "[width, height]"),
    ("no-light", drop_lights, "lights", None, None, "no light"),
    ("point-zero-intensity", edit("intensity = [10.0, 10.0, 10.0]", "intensity = [0.0, 0.0, 0.0]"), "lights[0]",
     "intensity", "[0.0, 0.0, 0.0]", "emits nothing"),
    ("point-negative-intensity", edit("intensity = [10.0, 10.0, 10.0]", "intensity = [10.0, -1.0, 10.0]"),
     "lights[0]", "intensity", "[10.0, -1.0, 10.0]", "negative"),
    ("point-power-too-small", edit("intensity = [10.0, 10.0, 10.0]", "intensity = 1e-25"), "lights[0]",
     "intensity", "1e-25", "between 1e-20 and 1e+20 W"),
    ("point-power-too-large", edit("intensity = [10.0, 10.0, 10.0]", "intensity = 1e19"), "lights[0]",
     "intensity", "1e+19", "between 1e-20 and 1e+20 W"),
    ("spot-cone-zero", edit("cone_angle = 30.0", "cone_angle = 0.0"), "lights[1]", "cone_angle", "0.0",
     ">= 0.1 and <= 90"),
    ("spot-cone-wide", edit("cone_angle = 30.0", "cone_angle = 95.0"), "lights[1]", "cone_angle", "95.0",
     ">= 0.1 and <= 90"),
    ("spot-falloff-negative", edit("falloff = 2.0", "falloff = -1.0"), "lights[1]", "falloff", "-1.0", ">= 0"),
    ("spot-cone-tiny", edit("cone_angle = 30.0", "cone_angle = 1e-7"), "lights[1]", "cone_angle", "1e-07",
     ">= 0.1 and <= 90"),
    ("spot-falloff-huge", edit("falloff = 2.0", "falloff = 1e7"), "lights[1]", "falloff", "10000000.0",
     "<= 100000"),
    ("spot-direction-and-look-at", section(9, "look_at = [0.0, 0.0, 0.0]",
                                           "look_at = [0.0, 0.0, 0.0]\ndirection = [0.0, -1.0, 0.0]"),
     "lights[1]", "direction", "[0.0, -1.0, 0.0]", "exactly one"),
    ("spot-no-direction", section(9, "look_at = [0.0, 0.0, 0.0]\n", ""), "lights[1]", "direction", None,
     "exactly one"),
    ("spot-looks-at-itself", section(9, "look_at = [0.0, 0.0, 0.0]", "look_at = [1.0, 3.0, 0.0]"), "lights[1]",
     "look_at", "[1.0, 3.0, 0.0]", "equals the light's position"),
    ("area-zero-area", section(10, "u = [0.5, 0.0, 0.0]", "u = [0.0, 0.0, 0.25]"), "lights[2]", "v",
     "[0.0, 0.0, 0.5]", "zero area"),
    ("area-zero-radiance", edit("radiance = 5.0", "radiance = 0.0"), "lights[2]", "radiance", "0.0",
     "emits nothing"),
    ("area-unknown-shape", edit('shape = "quad"', 'shape = "disc"'), "lights[2]", "shape", '"disc"', "quad"),
    ("area-mirror-material", section(10, 'material = "white"', 'material = "chrome"'), "lights[2]", "material",
     '"chrome"', "diffuse"),
    ("area-quad-field-on-mesh", edit('shape = "quad"', 'shape = "mesh"'), "lights[2]", "corner",
     "[-0.25, 2.9, -0.25]", "mesh area light"),
    # photometric emission (cd, lm, cd/m^2) and its colour
    ("point-intensity-and-candela", section(8, "intensity = [10.0, 10.0, 10.0]",
                                            "intensity = [10.0, 10.0, 10.0]\ncandela = 100.0"),
     "lights[0]", "candela", "100.0", "exactly one of 'intensity' (W/sr, RGB), 'candela' (cd) and 'flux'"),
    ("point-no-emission", section(8, "\nintensity = [10.0, 10.0, 10.0]", ""), "lights[0]", "intensity", None,
     "the light has no emission"),
    ("point-candela-rgb", section(8, "intensity = [10.0, 10.0, 10.0]", "candela = [100.0, 90.0, 80.0]"),
     "lights[0]", "candela", "[100.0, 90.0, 80.0]", "one number (cd)"),
    ("point-candela-zero", section(8, "intensity = [10.0, 10.0, 10.0]", "candela = 0.0"), "lights[0]", "candela",
     "0.0", "must be a finite number > 0"),
    ("point-colour-with-intensity", section(8, "intensity = [10.0, 10.0, 10.0]",
                                            "intensity = [10.0, 10.0, 10.0]\ncolour = [1.0, 0.5, 0.2]"),
     "lights[0]", "colour", "[1.0, 0.5, 0.2]", "goes only with a photometric emission"),
    ("point-colour-black", section(8, "intensity = [10.0, 10.0, 10.0]", "candela = 100.0\ncolour = 0.0"),
     "lights[0]", "colour", "0.0", "is black"),
    ("point-flux-too-small", section(8, "intensity = [10.0, 10.0, 10.0]", "flux = 1e-18"), "lights[0]", "flux",
     "1e-18", "the light emits 5.59e-21 W"),
    ("spot-flux-and-intensity", section(9, "intensity = 20.0", "intensity = 20.0\nflux = 500.0"), "lights[1]",
     "flux", "500.0", "exactly one of 'intensity'"),
    ("area-luminance-negative", edit("radiance = 5.0", "luminance = -5.0"), "lights[2]", "luminance", "-5.0",
     "must be a finite number > 0"),
    ("area-radiance-and-luminance", edit("radiance = 5.0", "radiance = 5.0\nluminance = 800.0"), "lights[2]",
     "luminance", "800.0", "exactly one of 'radiance' (W/(m^2 sr), RGB), 'luminance' (cd/m^2) and 'flux'"),
    # measured luminaires
    ("luminaire-type-typo", with_luminaire(('"luminaire"', '"luminare"')), "lights[3]", "type", '"luminare"',
     "did you mean 'luminaire'?"),
    ("luminaire-no-file", with_luminaire(('file = "lamp.ies"\n', "")), "lights[3]", "file", None, "missing"),
    ("luminaire-file-missing", with_luminaire(("lamp.ies", "nope.ies")), "lights[3]", "file", '"nope.ies"',
     "luminaire file not found"),
    ("luminaire-file-extension", with_luminaire(("lamp.ies", "tri.obj")), "lights[3]", "file", '"tri.obj"',
     "must be an IES LM-63 ('.ies') or EULUMDAT ('.ldt') file"),
    ("luminaire-file-broken", with_luminaire(("lamp.ies", "broken.ies")), "lights[3]", "file", '"broken.ies"',
     "broken.ies:8: field 'candela value 3 of 7' = 'seventy': is not a number"),
    ("luminaire-file-dark", with_luminaire(("lamp.ies", "dark.ies")), "lights[3]", "file", '"dark.ies"',
     "emits nothing"),
    ("luminaire-intensity-field", with_luminaire(("position", "intensity = 10.0\nposition")), "lights[3]",
     "intensity", "10.0", "unknown field for a luminaire light"),
    ("luminaire-aim-and-look-at", with_luminaire(("position = [0.0, 2.5, 0.0]",
                                                   "position = [0.0, 2.5, 0.0]\naim = [0.0, -1.0, 0.0]\n"
                                                   "look_at = [1.0, 0.0, 0.0]")),
     "lights[3]", "aim", "[0.0, -1.0, 0.0]", "at most one of 'aim'"),
    ("luminaire-aim-zero", with_luminaire(("position = [0.0, 2.5, 0.0]",
                                           "position = [0.0, 2.5, 0.0]\naim = [0.0, 0.0, 0.0]")),
     "lights[3]", "aim", "[0.0, 0.0, 0.0]", "must not be the zero vector"),
    ("luminaire-looks-at-itself", with_luminaire(("position = [0.0, 2.5, 0.0]",
                                                   "position = [0.0, 2.5, 0.0]\nlook_at = [0.0, 2.5, 0.0]")),
     "lights[3]", "look_at", "[0.0, 2.5, 0.0]", "equals the luminaire's position"),
    ("luminaire-roll-nan", with_luminaire(("position = [0.0, 2.5, 0.0]",
                                           "position = [0.0, 2.5, 0.0]\nroll = nan")),
     "lights[3]", "roll", "nan", "must be a finite number"),
    ("luminaire-multiplier-zero", with_luminaire(("position = [0.0, 2.5, 0.0]",
                                                  "position = [0.0, 2.5, 0.0]\nmultiplier = 0.0")),
     "lights[3]", "multiplier", "0.0", "must be a finite number > 0"),
    ("luminaire-maintenance-above-one", with_luminaire(("position = [0.0, 2.5, 0.0]",
                                                        "position = [0.0, 2.5, 0.0]\nmaintenance_factor = 1.2")),
     "lights[3]", "maintenance_factor", "1.2", "it only lowers the output"),
    ("luminaire-flux-negative", with_luminaire(("position = [0.0, 2.5, 0.0]",
                                                "position = [0.0, 2.5, 0.0]\nflux = -100.0")),
     "lights[3]", "flux", "-100.0", "must be a finite number > 0"),
    ("luminaire-colour-negative", with_luminaire(("position = [0.0, 2.5, 0.0]",
                                                  "position = [0.0, 2.5, 0.0]\ncolour = [1.0, -0.5, 1.0]")),
     "lights[3]", "colour", "[1.0, -0.5, 1.0]", "component 1 is negative"),
    ("luminaire-power-too-large", with_luminaire(("position = [0.0, 2.5, 0.0]",
                                                  "position = [0.0, 2.5, 0.0]\nflux = 1e20\nmultiplier = 1e3")),
     "lights[3]", "flux", "1e+20", "the light emits 5.59e+20 W"),
    ("mesh-normals-unknown", edit('file = "tri.obj"', 'file = "tri.obj"\nnormals = "smoth"'), "shapes[3]",
     "normals", '"smoth"', "did you mean 'smooth'?"),
    ("mesh-normals-on-diffuse", edit('file = "tri.obj"', 'file = "tri.obj"\nnormals = "smooth"'), "shapes[3]",
     "normals", '"smooth"', "mirror and glass materials only"),
    ("mesh-normals-file-without-normals", lambda t: section(7, 'material = "white"', 'material = "chrome"')(
        edit('file = "tri.obj"', 'file = "tri.obj"\nnormals = "file"')(t)), "shapes[3]", "normals", '"file"',
     "has no vertex normals"),
    ("mesh-crease-without-smooth", edit('file = "tri.obj"', 'file = "tri.obj"\ncrease_angle = 30.0'),
     "shapes[3]", "crease_angle", "30.0", 'is used only with normals = "smooth"'),
    ("mesh-crease-out-of-range", lambda t: section(7, 'material = "white"', 'material = "chrome"')(
        edit('file = "tri.obj"', 'file = "tri.obj"\nnormals = "smooth"\ncrease_angle = 200')(t)), "shapes[3]",
     "crease_angle", "200", ">= 0 and <= 180"),
    ("area-mesh-normals", lambda t: edit('shape = "quad"', 'shape = "mesh"\nfile = "tri.obj"\nnormals = "smooth"')(
        t[:t.index("corner = [-0.25, 2.9")] + t[t.index("radiance = 5.0"):]), "lights[2]", "normals", '"smooth"',
     "unknown field for a mesh area light"),
]


def test_base_scene_loads(tmp_path):
    s = load_scene(write_scene(tmp_path, BASE))
    assert [type(x) for x in s.lights] == [PointLight, SpotLight, AreaLight]
    assert s.n_tris == 2 + 12 + 1 + 2 and len(s.spheres) == 1
    assert [m.name for m in s.materials] == ["white", "chrome", "glass", "__light_2"]
    spot = s.lights[1]
    assert np.allclose(spot.direction, -np.array([1, 3, 0]) / np.sqrt(10)) and spot.falloff == 2.0
    assert np.allclose(s.materials[-1].color, 0.5)


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_refused_with_a_precise_message(tmp_path, case):
    name, change, table, field, value, reason = case
    path = write_scene(tmp_path, change(BASE), f"{name}.toml")
    with pytest.raises(SceneError) as info:
        load_scene(path)
    e, msg = info.value, str(info.value)
    assert msg.startswith(f"{path}:") and e.file == str(path)
    assert e.table == table and e.field == field
    if table is not None:
        assert f"[{table}]" in msg
    if field is not None:
        assert f"field '{field}'" in msg
    if value is not None:
        assert f"= {value}" in msg
    assert reason in msg
    assert isinstance(e, ValueError)


def test_bad_input_ids_are_unique():
    ids = [c[0] for c in BAD_INPUTS]
    assert len(ids) == len(set(ids))


def test_unreadable_and_non_utf8_files(tmp_path):
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(tmp_path / "missing.toml")
    p = tmp_path / "latin1.toml"
    p.write_bytes(b'name = "caf\xe9"\n')
    with pytest.raises(SceneError, match="UTF-8"):
        load_scene(p)


def test_documented_example_loads(tmp_path):
    doc = (ROOT / "docs/scene-format.md").read_text()
    example = doc.split("## A complete example", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "meshes").mkdir()
    shutil.copy(SCENES / "meshes/ring.obj", tmp_path / "meshes/ring.obj")
    (tmp_path / "example.toml").write_text(example)
    s = load_scene(tmp_path / "example.toml")
    assert [type(x) for x in s.lights] == [AreaLight, SpotLight, PointLight] and s.n_tris == 2 + 12 + 256 + 2


def test_documented_error_table_is_current():
    assert _doc_table() in (ROOT / "docs/scene-format.md").read_text()


# --- geometry ----------------------------------------------------------------------------------

def test_quad_area_and_winding():
    t = geometry.quad([1, 2, 3], [2, 0, 0], [0, 0, -3])
    assert t.shape == (2, 3, 3)
    assert np.isclose(geometry.triangle_areas(t).sum(), 6.0)
    assert np.allclose(normals(t), np.cross([2, 0, 0], [0, 0, -3]) / 6)
    assert np.allclose(t.reshape(-1, 3).min(axis=0), [1, 2, 0]) and np.allclose(t.reshape(-1, 3).max(axis=0), [3, 2, 3])


def test_box_area_and_outward_normals():
    lo, hi = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 5.0])
    t = geometry.box(lo, hi)
    assert t.shape == (12, 3, 3)
    a, b, c = hi - lo
    assert np.isclose(geometry.triangle_areas(t).sum(), 2 * (a * b + b * c + c * a))
    outward = t.mean(axis=1) - (lo + hi) / 2
    assert np.all(np.einsum("ij,ij->i", normals(t), outward) > 0)
    assert np.allclose(t.reshape(-1, 3).min(axis=0), lo) and np.allclose(t.reshape(-1, 3).max(axis=0), hi)


def test_transform_scales_then_rotates_then_translates():
    m = geometry.transform_matrix(translate=[10, 0, 0], scale=2.0, rotate=[0, 0, 1, 90])
    p = m @ [1, 0, 0, 1]
    assert np.allclose(p, [10, 2, 0, 1])                       # x -> 2x -> 2y -> +10 x
    m = geometry.transform_matrix(scale=[1, 2, 3])
    assert np.allclose(np.diag(m), [1, 2, 3, 1])
    r = geometry.rotation_matrix([1, 1, 1], 120)              # cycles the axes
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0])


def test_mirroring_transform_keeps_normals_outward():
    t = geometry.box([0, 0, 0], [1, 1, 1])
    m = geometry.transform_matrix(scale=[-1, 1, 1])
    out = geometry.apply_transform(t, m)
    assert np.all(np.einsum("ij,ij->i", normals(out), out.mean(axis=1) - [-0.5, 0.5, 0.5]) > 0)


def test_clean_triangles_counts_what_it_drops():
    good = geometry.quad([0, 0, 0], [1, 0, 0], [0, 1, 0])
    bad = np.array([
        [[0, 0, 0], [0, 0, 0], [1, 0, 0]],                # repeated vertex
        [[0, 0, 0], [1, 0, 0], [2, 0, 0]],                # collinear
        [[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]],           # NaN
        [[0, 0, 0], [np.inf, 0, 0], [0, 1, 0]],           # Inf
        [[0, 0, 0], [1, 0, 0], [0.5, 1e-12, 0]],          # a needle, flat in float32
    ])
    kept, dropped = geometry.clean_triangles(np.concatenate([good, bad, good]))
    assert dropped == 5 and kept.dtype == np.float32 and len(kept) == 4


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb"])
def test_mesh_formats_load(tmp_path, ext):
    import trimesh
    path = tmp_path / f"cube.{ext}"
    trimesh.creation.box(extents=[1, 2, 3]).export(path)
    t = geometry.load_mesh(path)
    assert t.shape == (12, 3, 3) and np.isclose(geometry.triangle_areas(t).sum(), 2 * (2 + 6 + 3))


def test_mesh_transform_in_a_scene(tmp_path):
    s = load_scene(write_scene(tmp_path, BASE))
    mesh = s.tri_verts[14]                                    # after 2 quad + 12 box triangles
    expected = geometry.apply_transform(np.array([[[0, 0, 0], [0, 0, 1], [1, 0, 0]]], float),
                                        geometry.transform_matrix([0, 2, 0], 0.5, [0, 1, 0, 30]))[0]
    assert np.allclose(mesh, expected, atol=1e-6)
    c, s30 = np.cos(np.radians(30)), np.sin(np.radians(30))
    assert np.allclose(mesh[2], [0.5 * c, 2, -0.5 * s30], atol=1e-6)   # (1,0,0) turned 30 deg about +y


def test_mesh_matrix_in_a_scene(tmp_path):
    text = edit("translate = [0.0, 2.0, 0.0]\nscale = 0.5\nrotate = [0.0, 1.0, 0.0, 30.0]",
                "matrix = [[2, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]]")(BASE)
    s = load_scene(write_scene(tmp_path, text))
    assert np.allclose(s.tri_verts[14], [[1, 2, 3], [1, 2, 4], [3, 2, 3]])


def test_degenerate_mesh_triangles_are_dropped_with_a_count(tmp_path):
    (tmp_path / "mixed.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 0 0 1\nv 2 0 0\nv nan 0 0\nf 1 3 2\nf 1 2 4\nf 1 1 3\nf 5 1 2\nf 2 1 3\n")
    text = edit('file = "tri.obj"', 'file = "mixed.obj"')(BASE)
    with pytest.warns(SceneWarning, match=r"dropped 3 of 5 triangles") as record:
        s = load_scene(write_scene(tmp_path, text))
    assert "mixed.obj" in str(record[0].message) and "[shapes[3]]" in str(record[0].message)
    assert s.n_tris == 2 + 12 + 2 + 2


def test_area_light_mesh(tmp_path):
    text = BASE.replace('shape = "quad"\ncorner = [-0.25, 2.9, -0.25]\nu = [0.5, 0.0, 0.0]\nv = [0.0, 0.0, 0.5]',
                        'shape = "mesh"\nfile = "tri.obj"\nscale = [2.0, 1.0, 2.0]\ntranslate = [0.0, 2.9, 0.0]')
    s = load_scene(write_scene(tmp_path, text))
    light = s.lights[2]
    assert np.isclose(light.areas().sum(), 2.0) and np.allclose(light.power(), np.pi * 2.0 * 5.0)


def test_area_light_without_material_is_black(tmp_path):
    s = load_scene(write_scene(tmp_path, BASE.replace('radiance = 5.0\nmaterial = "white"\n', "radiance = 5.0\n")))
    light_material = s.materials[-1]
    assert light_material.name == "__light_2" and np.array_equal(light_material.color, [0, 0, 0])
    assert np.array_equal(light_material.emission, [5, 5, 5])


def test_scalar_colours_broadcast(tmp_path):
    s = load_scene(write_scene(tmp_path, BASE))
    assert np.array_equal(s.materials[0].color, [0.5, 0.5, 0.5])
    assert np.array_equal(s.lights[1].intensity, [20.0, 20.0, 20.0])


# --- robustness: numbers float32 cannot carry, odd files, progress -------------------------------

def test_utf8_bom_is_accepted(tmp_path):
    path = write_scene(tmp_path, BASE)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    s = load_scene(path)
    assert s.name == "bad" and len(s.lights) == 3


def test_deep_nesting_is_a_scene_error_naming_the_file(tmp_path):
    path = write_scene(tmp_path, "x = " + "{a = " * 2000 + "1" + "}" * 2000 + "\n" + BASE)
    with pytest.raises(SceneError, match="nested too deeply") as e:
        load_scene(path)
    assert str(e.value).startswith(f"{path}:")


@pytest.mark.parametrize("ext", ["stl", "off", "obj"])
def test_binary_garbage_mesh_is_a_scene_error(tmp_path, ext):
    (tmp_path / f"junk.{ext}").write_bytes(MESHES["garbage.stl"])
    path = write_scene(tmp_path, edit('file = "tri.obj"', f'file = "junk.{ext}"')(BASE))
    with pytest.raises(SceneError) as e:
        load_scene(path)
    msg = str(e.value)
    assert e.value.table == "shapes[3]" and e.value.field == "file" and f'"junk.{ext}"' in msg
    assert f"could not load the mesh {tmp_path.resolve() / f'junk.{ext}'}" in msg
    assert "ModuleNotFoundError" not in msg and "charset" not in msg
    assert f"not a text {ext.upper()} file" in msg


def test_latin1_obj_with_a_non_utf8_comment_loads(tmp_path):
    (tmp_path / "cafe.obj").write_bytes("# caf\xe9\n".encode("latin-1") + MESHES["tri.obj"].encode())
    s = load_scene(write_scene(tmp_path, edit('file = "tri.obj"', 'file = "cafe.obj"')(BASE)))
    assert s.n_tris == 2 + 12 + 1 + 2


def test_any_trimesh_exception_is_a_scene_error(tmp_path, monkeypatch):
    import trimesh

    class Odd(BaseException):          # not even an Exception
        pass

    def boom(*args, **kwargs):
        raise Odd("inside trimesh")
    monkeypatch.setattr(trimesh, "load", boom)
    monkeypatch.setattr(trimesh, "load_scene", boom)      # what geometry.read_mesh calls
    with pytest.raises(SceneError, match=r"could not load the mesh .*tri\.obj: Odd: inside trimesh") as e:
        load_scene(write_scene(tmp_path, BASE))
    assert e.value.field == "file"


def test_non_finite_mesh_vertex_is_named_in_the_warning(tmp_path):
    (tmp_path / "nanv.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 0 1\nv nan 0 0\nf 1 3 2\nf 1 4 2\n")
    with pytest.warns(SceneWarning, match=r"dropped 1 of 2 triangles .*first non-finite vertex: 3 \(0-based\) = \[nan, 0.0, 0.0\]"):
        load_scene(write_scene(tmp_path, edit('file = "tri.obj"', 'file = "nanv.obj"')(BASE)))


def test_geometry_too_small_for_float32(tmp_path):
    tiny = BASE
    for old, new in [("position = [0.0, 1.0, 5.0]", "position = [0.0, 1e-7, 5e-6]"),
                     ("look_at = [0.0, 1.0, 0.0]", "look_at = [0.0, 1e-7, 0.0]")]:
        tiny = tiny.replace(old, new)
    text = tiny[: tiny.index("[[shapes]]")] + ("[[shapes]]\ntype = \"sphere\"\nmaterial = \"white\"\n"
                                               "center = [0.0, 0.0, 0.0]\nradius = 1e-7\n\n") + LIGHTS_POINT
    with pytest.raises(SceneError, match=r"the geometry spans 3.46e-07 .* < 1e-06") as e:
        load_scene(write_scene(tmp_path, text))
    assert e.value.table is None


LIGHTS_POINT = "[[lights]]\ntype = \"point\"\nposition = [0.0, 3e-7, 0.0]\nintensity = 1.0\n"


def kernel_flux(table, total_scalar, n=1 << 20):
    """Photon flux per emitter row as cl/photons.cl emit() computes it, in float32."""
    with np.errstate(all="ignore"):
        t = np.asarray(table, np.float32)
        return t[:, 3, :3] * (np.float32(total_scalar) / t[:, 3, 3:4]) * np.float32(1.0 / n)


def test_spot_power_is_stable_and_matches_the_device_cone():
    """The power is normalised with the cosine the device samples with (float32), without
    cancellation, so a narrow cone neither has zero power (0/0 flux in the kernel) nor a power
    that disagrees with the cone the device actually emits into."""
    from ppm_cl.scene.types import Camera, Scene
    for angle, n in [(1e-7, 0.0), (0.1, 0.0), (0.5, 3.0), (30.0, 2.0), (90.0, 1e5)]:
        spot = SpotLight(np.zeros(3), np.array([0.0, -1.0, 0.0]), np.ones(3), angle, n)
        c32 = float(np.float32(np.cos(np.radians(angle))))
        # exact for the float32 cone: 2 pi (1 - c^(n+1)) / (n + 1), with 1 - c^(n+1) by expm1
        expect = 2 * np.pi * -np.expm1((n + 1) * np.log1p(c32 - 1)) / (n + 1)
        assert np.allclose(spot.power(), expect, rtol=1e-12, atol=0), angle
        if c32 < 1:
            assert np.all(spot.power() > 0)
    cam = Camera(np.array([0.0, 0, 5]), np.zeros(3), np.array([0.0, 1, 0]), 40.0, 8, 8)
    spot = SpotLight(np.zeros(3), np.array([0.0, -1.0, 0.0]), np.ones(3), 1e-7, 0.0)
    s = Scene("", cam, [], np.zeros((0, 3, 3), np.float32), np.zeros(0, np.int32), np.zeros((0, 4), np.float32),
              np.zeros(0, np.int32), lights=[spot, PointLight(np.zeros(3), np.ones(3))])
    table, cdf, total = s.emitters()
    assert np.all(np.isfinite(kernel_flux(table, total.mean())))


def test_emitter_rows_never_give_a_non_finite_kernel_flux():
    """An area light whose triangles differ in area by 1e50: the tiny one's float32 power is 0, and
    the kernel divides by it (cl/photons.cl: pw.xyz * (total / pw.w)); the table floors it."""
    from ppm_cl.scene.types import Camera, Scene
    big = geometry.quad([0, 0, 0], [1, 0, 0], [0, 0, 1])[:1]
    tiny = np.array([[[0, 0, 0], [1e-25, 0, 0], [0, 0, 1e-25]]])
    light = AreaLight(np.concatenate([tiny, big]), np.ones(3))
    cam = Camera(np.array([0.0, 0, 5]), np.zeros(3), np.array([0.0, 1, 0]), 40.0, 8, 8)
    s = Scene("", cam, [], np.zeros((0, 3, 3), np.float32), np.zeros(0, np.int32), np.zeros((0, 4), np.float32),
              np.zeros(0, np.int32), lights=[light])
    table, cdf, total = s.emitters()
    flux = kernel_flux(table, total.mean())
    assert np.all(np.isfinite(flux)) and np.all(flux >= 0)
    assert np.allclose(flux[1], total / (1 << 20), rtol=1e-6)      # the real emitter is unchanged


def test_progress_callback_and_log_while_loading(tmp_path, caplog):
    import logging
    messages = []
    s = load_scene(write_scene(tmp_path, BASE), progress=messages.append)
    assert messages[0] == "loading mesh tri.obj"
    assert messages[1].startswith("loaded mesh tri.obj: 1 triangle in ") and messages[1].endswith(" s")
    assert messages[-1].startswith(f"loaded scene {tmp_path / 'scene.toml'}: {s.n_tris} triangles, 1 sphere, "
                                   "3 lights in ")
    with caplog.at_level(logging.INFO, logger="ppm_cl.scene"):
        load_scene(write_scene(tmp_path, BASE))
    assert "loading mesh tri.obj" in caplog.text


# --- fuzzing: any input gives a Scene or a SceneError ------------------------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_SCALARS = st.one_of(
    st.integers(-10**6, 10**6), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(), st.text(max_size=8), st.sampled_from(["diffuse", "glass", "mirror", "quad", "box", "sphere",
                                                         "mesh", "point", "spot", "area", "white", "tri.obj"]))
_VALUES = st.recursive(_SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                          st.dictionaries(st.text(max_size=6), inner, max_size=3)),
                       max_leaves=8)
_KEYS = st.one_of(st.sampled_from(["type", "material", "albedo", "ior", "radius", "position", "file", "u",
                                   "matrix", "scale", "rotate", "resolution", "lights", "shapes", "camera"]),
                  st.text(max_size=8))


def _toml(value) -> str:
    """A TOML value (inline form) for a tomllib-shaped Python value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "nan" if value != value else ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k, ensure_ascii=False)} = {_toml(v)}" for k, v in value.items()) + "}"
    return str(value)


def _document(data: dict) -> str:
    return "".join(f"{json.dumps(k, ensure_ascii=False)} = {_toml(v)}\n" for k, v in data.items())


def _paths(node, prefix=()):
    """Every (container, key) position in a parsed document."""
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for k, v in items:
        yield prefix + (k,)
        yield from _paths(v, prefix + (k,))


@st.composite
def mutated_scenes(draw):
    sources = [p.read_text() for p in SHIPPED] + [BASE]
    text = draw(st.sampled_from(sources))
    if draw(st.integers(0, 9)) == 0:                          # raw text damage: syntax errors and worse
        i = draw(st.integers(0, len(text)))
        return text[:i] + draw(st.text(max_size=6)) + text[i + draw(st.integers(0, 20)):]
    data = tomllib.loads(text)
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(list(_paths(data))))
        *parents, key = path
        node = data
        for p in parents:
            node = node[p]
        action = draw(st.sampled_from(["replace", "replace", "delete", "rename", "add"]))
        if action == "replace":
            node[key] = draw(_VALUES)
        elif action == "delete":
            del node[key]
        elif action == "rename" and isinstance(node, dict):
            node[draw(_KEYS)] = node.pop(key)
        elif action == "add" and isinstance(node, dict):
            node[draw(_KEYS)] = draw(_VALUES)
    return _document(data)


@pytest.fixture(scope="module")
def fuzz_dir():
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "meshes").mkdir()
        for mesh in ("ring.obj", "paraboloid.obj"):
            shutil.copy(SCENES / "meshes" / mesh, d / "meshes" / mesh)
        shutil.copytree(SCENES / "luminaires", d / "luminaires")     # scenes/luminaires.toml's files
        write_scene(d, "")
        yield d


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(text=st.one_of(mutated_scenes(), st.text(max_size=60)))
def test_any_input_gives_a_scene_or_a_scene_error(fuzz_dir, text):
    path = fuzz_dir / "fuzz.toml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)     # no numeric sloppiness either
        warnings.simplefilter("ignore", SceneWarning)
        try:
            load_scene(path)
        except SceneError as e:
            assert str(e).startswith(str(path))


# --- the documentation table -------------------------------------------------------------------

def _doc_table() -> str:
    rows = ["| bad input | message |", "|---|---|"]
    with tempfile.TemporaryDirectory() as d:
        for name, change, *_ in BAD_INPUTS:
            path = write_scene(Path(d), change(BASE), "scene.toml")
            try:
                load_scene(path)
                msg = "(loaded!)"
            except SceneError as e:
                msg = str(e).replace(str(path), "scene.toml").replace(str(Path(d).resolve()) + "/", "")
            cell = msg.replace("|", "\\|")
            rows.append(f"| {name} | `{cell}` |")
    return "\n".join(rows)


if __name__ == "__main__":
    print(_doc_table())
