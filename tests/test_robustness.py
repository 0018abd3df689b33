"""Bad input: resources, lights that light nothing, cameras inside things, broken kernels, broken
meshes, extreme radii and seeds. Each case must end in a clear error or a finite image -- never a
crash, a hang, a traceback or a NaN. ``docs/robustness.md`` lists the messages (generated from
these cases).
"""
from __future__ import annotations

import importlib
import subprocess
import sys
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ppm_cl import smoothing
from ppm_cl.device import Device, DeviceError
from ppm_cl.limits import ResourceError, check_resources, max_photons_per_pass, resources
from conftest import small_render as render, write_obj, write_scene
from ppm_cl.render import Renderer
from ppm_cl.scene.format import SceneError, SceneWarning, load_scene

ROOT = Path(__file__).resolve().parents[1]
RENDER = importlib.import_module("ppm_cl.render")     # the module (ppm_cl.render is also the function)
# layers that must be finite once the bound exists: all of them (noise_bias_ratio's 0/0 is written as 0)
FINITE_LAYERS = ("rgb", "error", "error_Y", "bias", "noise", "bias_Y", "noise_Y", "noise_bias_ratio", "laplacian",
                 "radius", "laplacian_radius", "photons", "flagged")


def assert_finite(layers, recs=()):
    for name in FINITE_LAYERS:
        assert np.all(np.isfinite(layers[name])), (name, int((~np.isfinite(layers[name])).sum()))
    for rec in recs[1:]:                      # the bound exists from pass 2
        for what in ("error", "bias", "noise"):
            assert all(np.isfinite(v) for v in rec[what].values() if isinstance(v, float)), (rec["pass"], what)


MATERIALS = """
[materials.white]
type = "diffuse"
albedo = 0.8
[materials.black]
type = "diffuse"
albedo = 0.0
[materials.glass]
type = "glass"
ior = 1.5
[materials.mirror]
type = "mirror"
"""

# --- resources -------------------------------------------------------------------------------

FAKE = SimpleNamespace(name="fake-gpu", global_mem_size=8 << 30, max_mem_alloc_size=2 << 30)


def test_resource_error_names_the_numbers():
    with pytest.raises(ResourceError) as e:
        check_resources(FAKE, 1920, 1080, 50_000_000, 6, host_memory=None)
    msg = str(e.value)
    assert isinstance(e.value, ValueError)
    for part in ("photons_per_pass = 50000000 needs a 8.94 GiB photon buffer (200000128 entries x 48 B)",
                 "device 'fake-gpu' allows at most 2 GiB per allocation (max_mem_alloc_size)",
                 "total ", "> global memory 8 GiB", "photons per pass fit at 1920x1080"):
        assert part in msg, (part, msg)
    fit = int(msg.split("at most ")[-1].split()[0])
    assert fit == max_photons_per_pass(FAKE, 1920, 1080, 6, host_memory=None)
    check_resources(FAKE, 1920, 1080, fit, 6, host_memory=None)          # the hint is exact
    with pytest.raises(ResourceError):
        check_resources(FAKE, 1920, 1080, fit + 1, 6, host_memory=None)


def test_resource_error_pixels_and_host():
    with pytest.raises(ResourceError, match=r"16384x16384 pixels need a 4 GiB per-pixel buffer.*lower --resolution"):
        check_resources(FAKE, 16384, 16384, 1000, 6, host_memory=None)
    with pytest.raises(ResourceError, match=r"the host needs about .* > host memory 1 GiB"):
        check_resources(FAKE, 2048, 2048, 1000, 6, host_memory=1 << 30)
    with pytest.raises(ResourceError, match="must be >= 1"):
        check_resources(FAKE, 64, 64, 0, 6)


def test_resource_error_real_device(device):
    with pytest.raises(ResourceError, match=r"400000000 x 6 = 2400000000 photon slots: the kernels index slots with 32-bit ints"):
        check_resources(device, 64, 64, 400_000_000, 6)
    r = check_resources(device, 64, 64, 20_000, 6)
    assert 0 < r.total < 64 << 20


def test_resources_match_passkernels_allocations(device, monkeypatch):
    """limits.resources() must list exactly the buffers PassKernels allocates (sizes mirror passes.py)."""
    from ppm_cl.passes import PassKernels
    scene = load_scene(ROOT / "scenes/cornell-caustics.toml", resolution=(20, 10))
    empty, upload = [], []
    real_empty, real_up = Device.empty, Device.to_device
    monkeypatch.setattr(Device, "empty", lambda self, n: (empty.append(max(int(n), 4)), real_empty(self, n))[1])
    monkeypatch.setattr(Device, "to_device", lambda self, a: (upload.append(max(np.asarray(a).nbytes, 4)), real_up(self, a))[1])
    k = smoothing.get_kernel("biweight")
    pk = PassKernels(device=device, scene=scene, width=20, height=10, photons_per_pass=3001, radiance_kernel=k,
                     laplacian_kernel=smoothing.get_kernel("biweight", for_laplacian=True), photon_slots=5,
                     eye_depth=16, photon_depth=12, laplacian_every=7, laplacian=True)
    est = resources(20, 10, 3001, 5, 7, device_sums=False)
    assert sorted(empty) == sorted(b for _, _, b in est.buffers.values())
    from ppm_cl.device_sums import DeviceSums                 # the image's sums on the device, as Renderer adds them
    DeviceSums(pk, 1.0, 8)
    assert sorted(empty) == sorted(b for _, _, b in resources(20, 10, 3001, 5, 7).buffers.values())
    with_scene = resources(20, 10, 3001, 5, 7, scene)
    assert sum(upload) <= with_scene.total - est.total          # BVH nodes are bounded by 2n - 1


def test_renderer_checks_before_allocating(device, monkeypatch):
    def no_alloc(*a, **kw):
        raise AssertionError("PassKernels was built (buffers allocated) before the resource check")
    monkeypatch.setattr(RENDER, "PassKernels", no_alloc)
    with pytest.raises(ResourceError, match="photon slots"):
        Renderer(ROOT / "scenes/point-plane.toml", device=device, resolution=(64, 64), photons_per_pass=400_000_000)


def test_cli_resource_error_exit_2(tmp_path):
    p = subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", "scenes/point-plane.toml", "-o",
                        str(tmp_path / "x.exr"), "--photons-per-pass", "400000000", "--resolution", "64x64", "-q"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.startswith("ppm-cl: photons_per_pass x photon_slots"), p.stderr
    assert "Traceback" not in p.stderr


# --- lights that light nothing, cameras inside things ---------------------------------------

CAM_OUT = """
[camera]
position = [0, 0.5, 4]
look_at = [0, 0, 0]
fov = 60
resolution = [16, 16]
"""
CAM_IN = """
[camera]
position = [0, 0.5, 0.5]
look_at = [0, 0.3, -1]
fov = 60
resolution = [16, 16]
"""
BOX = """
[[shapes]]
type = "box"
material = "{m}"
min = [-1, -0.5, -1]
max = [1, 1.5, 1]
"""
FLOOR = """
[[shapes]]
type = "quad"
material = "white"
corner = [-4, -1.5, -4]
u = [0, 0, 8]
v = [8, 0, 0]
"""
LIGHTS = {
    "point": '[[lights]]\ntype = "point"\nposition = [0, 0.5, 0]\nintensity = 10\n',
    "area": '[[lights]]\ntype = "area"\nradiance = 5\ncorner = [-0.2, 1.4, -0.2]\nu = [0.4, 0, 0]\nv = [0, 0, 0.4]\n',
    "spot_into_void": '[[lights]]\ntype = "spot"\nposition = [0, 3, 0]\ndirection = [0, 1, 0]\ncone_angle = 10\nintensity = 10\n',
    "area_facing_away": '[[lights]]\ntype = "area"\nradiance = 5\ncorner = [-0.2, -1.5, -0.2]\nu = [0.4, 0, 0]\nv = [0, 0, 0.4]\n',
}


@pytest.mark.parametrize("light", list(LIGHTS))
def test_light_that_lights_nothing(tmp_path, light):
    """A light in a closed box black inside (no photon gets out; the camera sees the box and a white
    floor), a spot aimed at the sky, an area light on the floor facing down through it: the image
    is exactly zero and nothing crashes. The bound is NOT zero: no photon in i passes only bounds
    the radiance by the Poisson zero-count limit (estimate.py, photon_bound), so a render of a
    black image cannot claim to have met any error target; that limit falls as passes grow."""
    box = BOX.format(m="black") if light in ("point", "area") else ""
    p = write_scene(tmp_path, light, CAM_OUT + MATERIALS + box + FLOOR + LIGHTS[light])
    r, layers, recs = render(p, photons_per_pass=20_000)
    assert_finite(layers, recs)
    assert np.all(layers["rgb"] == 0) and np.all(layers["bias"] == 0)
    assert r.state.n_valid.any()                                    # the floor is seen
    seen = r.state.s_wy.reshape(layers["error_Y"].shape) > 0         # a reflecting surface seen
    assert seen.any() and np.all(layers["error_Y"][seen] > 0)
    assert recs[-1]["error"]["mean"] < recs[1]["error"]["mean"]


def test_light_leaks_only_at_edges_of_closed_white_box(tmp_path):
    """A point light inside a closed *white* box seen from outside: the outside is dark except within
    one gather radius of an edge, where the disc reaches photons on the inside of the perpendicular
    face that bounced toward the edge (PPM's known leak through thin geometry). Finite everywhere.
    ppm mode keeps the hitpoints fixed, so each lit pixel's distance to the nearest edge is known."""
    p = write_scene(tmp_path, "white_box", CAM_OUT + MATERIALS + BOX.format(m="white") + LIGHTS["point"])
    r, layers, recs = render(p, photons_per_pass=20_000, resolution=(32, 32), mode="ppm")
    assert_finite(layers, recs)
    P = r.width * r.height
    pos = r.device.read(r.pass_kernels.hp_pos, (P, 4), np.float32)[:, :3].astype(np.float64)
    lo, hi = np.array([-1, -0.5, -1]), np.array([1, 1.5, 1])
    d = np.sort(np.minimum(np.abs(pos - lo), np.abs(pos - hi)), axis=1)
    edge = d[:, 1]                                   # on a face d[:, 0] = 0; d[:, 1] is the distance to an edge
    on_box = r.state.n_valid.astype(bool) & (d[:, 0] < 1e-3)
    lit = layers["rgb"].reshape(P, 3).max(axis=1) > 0
    r1 = np.sqrt(r.state.r1_sq)
    assert not (lit & on_box & (edge > r1 * 1.001)).any()          # light only within R of an edge
    assert (on_box & (edge > r1 * 1.001)).sum() > P // 4            # ... of a box that fills the view


@pytest.mark.parametrize("case", ["lit", "light_outside", "inside_glass"])
def test_camera_inside_closed_geometry(tmp_path, case):
    light = {"lit": LIGHTS["point"], "inside_glass": LIGHTS["point"],
             "light_outside": '[[lights]]\ntype = "point"\nposition = [0, 0.5, 3]\nintensity = 10\n'}[case]
    extra = ('[[shapes]]\ntype = "sphere"\nmaterial = "glass"\ncenter = [0, 0.5, 0.5]\nradius = 0.2\n'
             if case == "inside_glass" else "")
    p = write_scene(tmp_path, case, CAM_IN + MATERIALS + BOX.format(m="white") + extra + light)
    r, layers, recs = render(p)
    assert_finite(layers, recs)
    assert r.state.n_valid.all()                                    # every ray hits the inside
    if case == "light_outside":
        assert np.all(layers["rgb"] == 0)
    else:
        assert layers["rgb"].mean() > 0


@pytest.mark.parametrize("case", ["light_on_surface", "light_on_edge", "area_coplanar_with_floor"])
def test_light_touching_geometry(tmp_path, case):
    light = {"light_on_surface": '[[lights]]\ntype = "point"\nposition = [0, -0.5, -0.5]\nintensity = 5\n',
             "light_on_edge": '[[lights]]\ntype = "point"\nposition = [1, -0.5, -1]\nintensity = 5\n',
             "area_coplanar_with_floor": '[[lights]]\ntype = "area"\nradiance = 5\ncorner = [-0.2, -0.5, -0.2]\n'
                                         'u = [0, 0, 0.4]\nv = [0.4, 0, 0]\n'}[case]
    p = write_scene(tmp_path, case, CAM_IN + MATERIALS + BOX.format(m="white") + light)
    _, layers, recs = render(p)
    assert_finite(layers, recs)
    assert layers["rgb"].mean() > 0


# --- kernel build failures --------------------------------------------------------------------

def test_kernel_build_failure_shows_file_and_line(tmp_path, monkeypatch, device):
    (tmp_path / "types.h").write_text("/* cl_dir() looks for this file */\n")
    (tmp_path / "bad.h").write_text("inline float f(float x) {\n    return x +;\n}\n")
    (tmp_path / "broken.cl").write_text("// broken on purpose\n__kernel void k(__global float* x) {\n"
                                        "    x[0] = 1.0f\n    x[1] = undefined_thing;\n}\n")
    (tmp_path / "broken_include.cl").write_text('#include "bad.h"\n__kernel void k(__global float* x) { x[0] = f(1.0f); }\n')
    monkeypatch.setattr("ppm_cl.device.cl_dir", lambda: tmp_path)
    d = Device(device.platform, device.device)                     # a fresh program cache
    with pytest.raises(DeviceError) as e:
        d.program("broken.cl")
    msg = str(e.value)
    assert f"OpenCL build of {tmp_path / 'broken.cl'} failed on {device.device.name.strip()}" in msg
    assert "broken.cl:3:" in msg and "expected ';'" in msg, msg
    assert "broken.cl:4:" in msg and "undefined_thing" in msg, msg
    with pytest.raises(DeviceError) as e:
        d.program("broken_include.cl", {"X": 1})
    assert "bad.h:2:" in str(e.value), str(e.value)
    with pytest.raises(FileNotFoundError):
        d.program("no_such_file.cl")


def test_builds_get_the_shared_constants_and_layouts(device):
    """Every build gets ppm_cl.constants.defines() (which a program's defines may not change) and
    the Material declaration generated from ppm_cl.layouts.MATERIAL, checked on the device."""
    from ppm_cl import constants, layouts
    assert "float4 color;" in device.layout_header and "} Material;" in device.layout_header
    with pytest.raises(ValueError, match="PPM_COUNT_SHIFT"):
        device.program("gather.cl", {"PPM_COUNT_SHIFT": 8})
    with pytest.raises(TypeError, match="no 3-vectors"):
        layouts._cl_dtype("Bad", np.dtype([("p", np.float32, (3,))]))
    assert constants.next_pow2(1) == 1024 and constants.next_pow2(1025) == 2048 and constants.next_pow2(2048) == 2048


# --- meshes -----------------------------------------------------------------------------------

MESH_SCENE = CAM_OUT.replace("[0, 0.5, 4]", "[0, 1.2, 3]") + MATERIALS + """
[[shapes]]
type = "quad"
material = "white"
corner = [-3, 0, -3]
u = [0, 0, 6]
v = [6, 0, 0]

[[shapes]]
type = "mesh"
material = "{m}"
file = "{f}"

[[lights]]
type = "point"
position = [0.5, 2.5, 1]
intensity = 20
"""

BAD_OBJ = {
    # two good triangles, one with a NaN vertex, one collinear, one with a repeated vertex
    "nan": ("v 0 0 0\nv 1 0 0\nv 1 0 1\nv 0 0 1\nv nan 0 0\nv 2 0 0\nv 3 0 0\n"
            "f 1 2 3\nf 1 3 4\nf 1 2 5\nf 1 6 7\nf 1 1 2\n", "dropped 3 of 5 triangles"),
    "inf": ("v 0 0 0\nv 1 0 0\nv 1 0 1\nv inf 0 1\nf 1 2 3\nf 1 3 4\n", "dropped 1 of 2 triangles"),
}
BROKEN_OBJ = {
    "all_degenerate": ("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 1\n", "no usable triangle: all 2 are degenerate"),
    "missing_vertex": ("v 0 0 0\nv 1 0 0\nv 1 0 1\nf 1 2 9\n", "could not load the mesh"),
    "no_faces": ("# nothing here\nv 0 0 0\n", "could not load the mesh"),
    "binary_garbage": ("\x00\x01\x02junk\xff\xfe\n", "could not load the mesh"),
}


def mesh_scene(tmp_path, case: str, text: str):
    """A scene whose one mesh is the OBJ ``text``, written as ``case.obj``."""
    (tmp_path / f"{case}.obj").write_text(text, encoding="latin-1")
    return write_scene(tmp_path, case, MESH_SCENE.format(m="white", f=f"{case}.obj"))


@pytest.mark.parametrize("case", list(BAD_OBJ))
def test_mesh_bad_triangles_dropped_with_warning(tmp_path, case):
    text, expect = BAD_OBJ[case]
    p = mesh_scene(tmp_path, case, text)
    with pytest.warns(SceneWarning, match=expect) as w:
        load_scene(p)
    assert str(p) in str(w[0].message) and f"{case}.obj" in str(w[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        _, layers, recs = render(p)
    assert_finite(layers, recs)


@pytest.mark.parametrize("case", list(BROKEN_OBJ))
def test_mesh_unusable_is_scene_error(tmp_path, case):
    text, expect = BROKEN_OBJ[case]
    p = mesh_scene(tmp_path, case, text)
    with pytest.raises(SceneError, match=expect) as e:
        load_scene(p)
    assert str(p) in str(e.value) and f'"{case}.obj"' in str(e.value)


def _meshes(tmp_path):
    import trimesh
    box = trimesh.creation.box(extents=(1, 1, 1))
    bt = box.vertices[box.faces] + [0, 0.5, 0]
    ico = trimesh.creation.icosphere(2, 0.4)
    it = ico.vertices[ico.faces] + [0, 0.4, 0]
    write_obj(tmp_path / "box.obj", bt)
    write_obj(tmp_path / "box_inside_out.obj", bt[:, [0, 2, 1]])
    write_obj(tmp_path / "ico_inside_out.obj", it[:, [0, 2, 1]])
    fins = []                                  # three fins on one edge (non-manifold), a duplicate face,
    for ang in (0, 120, 240):                  # a flipped duplicate, a T-junction
        e = np.array([np.cos(np.radians(ang)), 0, np.sin(np.radians(ang))]) * 0.8
        p0, p1 = np.zeros(3), np.array([0, 1.0, 0])
        fins += [[p0, p0 + e, p1 + e], [p0, p1 + e, p1]]
    fins += [fins[0], [fins[1][0], fins[1][2], fins[1][1]]]
    fins += [[[-1, 0, 1], [0, 0, 1], [-0.5, 0.6, 1]], [[-1, 0, 1], [-0.5, 0, 1], [-0.75, -0.3, 1]]]
    write_obj(tmp_path / "nonmanifold.obj", fins)


@pytest.mark.parametrize("mesh, material", [("nonmanifold", "white"), ("nonmanifold", "glass"),
                                            ("nonmanifold", "mirror"), ("ico_inside_out", "glass"),
                                            ("box_inside_out", "mirror")])
def test_nonmanifold_and_inside_out_meshes_render_finite(tmp_path, mesh, material):
    _meshes(tmp_path)
    p = write_scene(tmp_path, f"{mesh}-{material}", MESH_SCENE.format(m=material, f=f"{mesh}.obj"))
    _, layers, recs = render(p, resolution=(24, 24))
    assert_finite(layers, recs)
    assert layers["rgb"].mean() > 0


def test_inside_out_diffuse_mesh_renders_like_outward(tmp_path):
    """Diffuse surfaces are two-sided, so reversed winding changes only float rounding."""
    _meshes(tmp_path)
    out = []
    for mesh in ("box", "box_inside_out"):
        p = write_scene(tmp_path, mesh, MESH_SCENE.format(m="white", f=f"{mesh}.obj"))
        _, layers, recs = render(p, resolution=(24, 24))
        assert_finite(layers, recs)
        out.append(layers["rgb"].astype(np.float64))
    assert abs(out[0].mean() / out[1].mean() - 1) < 0.01


# --- extreme numbers that the option validation lets through ----------------------------------

@pytest.mark.parametrize("radius", [1e-30, 1e-12, 1e19, 1e30])
def test_absurd_radius_is_refused(radius):
    """Radii that float32 positions cannot resolve, or that overflow R^4, are refused with the
    sane range in the message."""
    with pytest.raises(ValueError, match="radius = .*: must be between"):
        Renderer(ROOT / "scenes/point-plane.toml", passes=3, photons_per_pass=2000, resolution=(16, 16),
                 radius=radius)


@pytest.mark.parametrize("radius", [1e-5, 50.0])
def test_extreme_radius_is_finite(radius):
    """No photon within 1e-5 of anything (a huge, finite no-photon bound), or every photon in every
    disc: no crash, no hang, finite layers."""
    _, layers, recs = render(ROOT / "scenes/point-plane.toml", passes=3, photons_per_pass=2000,
                             resolution=(16, 16), radius=radius)
    assert_finite(layers, recs)


@pytest.mark.parametrize("seed", [-1, 2**32])
def test_seed_out_of_range_is_a_clear_error(seed):
    with pytest.raises(ValueError, match="seed"):
        Renderer(ROOT / "scenes/point-plane.toml", resolution=(8, 8), photons_per_pass=100, seed=seed).step()
