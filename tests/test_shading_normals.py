"""Shading normals of mirror and glass meshes (normals = "file" | "smooth" | "flat").

The beam tests shoot rays from the focus of the shipped headlamp reflector (scenes/headlamp.toml:
the paraboloid mesh of scripts/make_paraboloid_mesh.py, 8064 triangles, f = 0.1 after its 2x
scale) through the device's own specular bounce (tests/cl/shading_test.cl calls specular_bounce as
the eye and photon passes do), and through a real photon pass. The bound each reflected direction
is held to is derived in scripts/make_paraboloid_mesh.py (per triangle: asin(rho^2 / 4f^2) +
2 asin(G rho^2 / 2f), second order in the facet size; 0.00455 rad at most for this mesh); the only
slack is SLACK for float32 (see there). Directions are drawn with a fixed numpy seed and the glass
test's Fresnel choices come from the kernels' counter-based RNG with a fixed seed, so every test
is deterministic.
"""
from __future__ import annotations

import importlib.util
import math
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import PHOTON_DIRECT

from ppm_cl.constants import MATERIAL_KINDS
from ppm_cl.intersect import geometry_scene, intersect
from ppm_cl.scene import geometry
from ppm_cl.scene.buffers import DeviceScene
from ppm_cl.scene.format import SceneError, SceneWarning, load_scene
from ppm_cl.scene.types import Material

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"
KERNELS = Path(__file__).resolve().parent / "cl" / "shading_test.cl"
MIRROR, GLASS = MATERIAL_KINDS["mirror"], MATERIAL_KINDS["glass"]

# scenes/headlamp.toml: the mesh scaled by 2 and moved by (0, 0.6, 0); its axis stays +z
LAMP_ORIGIN = np.array([0.0, 0.6, 0.0])
FOCAL = 0.1
FOCUS = LAMP_ORIGIN + [0.0, 0.0, FOCAL]
AXIS = np.array([0.0, 0.0, 1.0])
#: float32 slack on a direction's angle, radians. The bounce's float32 errors: the hit point
#: (~6e-8 of |p| ~ 0.7), the barycentrics from the watertight edge functions (relative ~1e-7 x
#: |vertex - origin| / facet size ~ 3e-6, times the normal's change across a facet ~0.06 rad: 2e-7
#: rad), the corner normals (rounded to 6e-8) and the reflection (a few ulp): ~1e-6 rad in all.
#: 1e-5 leaves ten times that; the bound itself is 0.0005 to 0.0045 rad per triangle.
SLACK = 1e-5


def paraboloid_module():
    spec = importlib.util.spec_from_file_location("make_paraboloid_mesh", ROOT / "scripts/make_paraboloid_mesh.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def headlamp(tmp_path: Path, normals: str = "file", extra: str = ""):
    """scenes/headlamp.toml with the reflector's normals mode replaced (the mesh by absolute path)."""
    text = (SCENES / "headlamp.toml").read_text()
    mesh = SCENES / "meshes" / "paraboloid.obj"
    old = '\nnormals = "file"'
    assert text.count(old) == 1 and text.count('\nfile = "meshes/paraboloid.obj"') == 1
    text = text.replace(old, f'\nnormals = "{normals}"{extra}').replace('\nfile = "meshes/paraboloid.obj"',
                                                                         f'\nfile = "{mesh}"')
    path = tmp_path / f"headlamp-{normals}.toml"
    path.write_text(text)
    return load_scene(path)


def bounce(device, scene, origins, directions, seed: int = 1, scale_radiance: int = 1, eps: float = 1e-4):
    """One device specular bounce per ray (tests/cl/shading_test.cl)."""
    ds = DeviceScene(device, scene)
    o = np.zeros((len(directions), 4), np.float32)
    d = np.zeros_like(o)
    o[:, :3] = origins
    d[:, :3] = directions
    n = len(d)
    bufs = [device.empty(16 * n) for _ in range(4)]
    k = device.kernel(KERNELS, "t_bounce")
    device.launch(k, n, *ds.scene_args, ds.materials, ds.prim_mat, device.to_device(o), device.to_device(d),
                  np.uint32(seed), np.int32(scale_radiance), np.float32(eps), *bufs)
    od, oo, on, os_ = (device.read(b, (n, 4), np.float32).astype(np.float64) for b in bufs)
    return SimpleNamespace(d=od[:, :3], ratio=od[:, 3], o=oo[:, :3], prim=oo[:, 3].astype(int), ng=on[:, :3],
                           smooth=on[:, 3] > 0, ns=os_[:, :3], kind=os_[:, 3].astype(int))


def sphere_directions(n: int, seed: int) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def angle(a, b) -> np.ndarray:
    """Angle between rows of a and b (or one vector b), robust for small angles."""
    a = np.asarray(a, float)
    b = np.broadcast_to(np.asarray(b, float), a.shape)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), (a * b).sum(axis=1))


def reflector_bounce(device, tmp_path, normals: str, n: int = 200_000):
    s = headlamp(tmp_path, normals)
    b = bounce(device, s, FOCUS, sphere_directions(n, seed=11))
    on = b.kind == MIRROR
    local = s.tri_verts.astype(float) - LAMP_ORIGIN             # the paraboloid's own frame (axis +z)
    return s, b, on, local


# --- the beam ----------------------------------------------------------------------------------

def test_headlamp_beam_stays_within_the_tessellation_bound(device, tmp_path):
    """Interpolated exact vertex normals: every reflected ray within its triangle's bound."""
    mod = paraboloid_module()
    s, b, on, local = reflector_bounce(device, tmp_path, "file")
    assert on.mean() == pytest.approx(0.8, abs=0.01)            # 80 % of the sphere sees the reflector
    assert b.smooth[on].all()
    bound = mod.beam_bound(local[b.prim[on]], FOCAL)
    dev = angle(b.d[on], AXIS)
    worst = np.argmax(dev - bound)
    print(f"\nnormals = file: {on.sum()} rays, deviation from the axis max {dev.max():.3g} rad, "
          f"median {np.median(dev):.3g}, p99 {np.quantile(dev, 0.99):.3g}; bound max {bound.max():.3g}, "
          f"tightest margin {bound[worst] - dev[worst]:.3g} rad (dev/bound up to {(dev / bound).max():.2f})")
    assert np.all(dev <= bound + SLACK), (dev[worst], bound[worst])
    assert bound.max() < 0.0046                                   # the figure stated for this mesh


def test_flat_facets_spread_the_beam_by_first_order(device, tmp_path):
    """Flat facets: the same rays leave up to ~14x wider than the smooth bound, O(h)."""
    mod = paraboloid_module()
    s, b, on, local = reflector_bounce(device, tmp_path, "flat")
    assert not b.smooth.any()
    smooth_bound = mod.beam_bound(local[s.tri_mat == s.tri_mat[b.prim[on][0]]], FOCAL).max()
    dev = angle(b.d[on], AXIS)
    flat_est = mod.flat_estimate(local[b.prim[on]], FOCAL)
    print(f"\nnormals = flat: deviation max {dev.max():.3g} rad, median {np.median(dev):.3g}, p99 "
          f"{np.quantile(dev, 0.99):.3g} (first-order estimate max {flat_est.max():.3g}); smooth bound {smooth_bound:.3g}")
    assert np.median(dev) > 3 * smooth_bound                       # most rays leave the smooth beam
    assert dev.max() > 10 * smooth_bound
    assert np.all(dev <= flat_est + SLACK)                          # and the first-order figure holds


def test_computed_smooth_normals_beam(device, tmp_path):
    """normals = "smooth" (angle-weighted vertex normals of the mesh, not the exact ones): inside the
    rim the beam stays second order; the rim ring's normals see only their inner neighbours and
    tilt outward by about half a facet angle (first order), which throws a faint halo."""
    mod = paraboloid_module()
    s, b, on, local = reflector_bounce(device, tmp_path, "smooth")
    assert b.smooth[on].all()
    r = np.linalg.norm(local[b.prim[on]][:, :, :2], axis=2).max(axis=1)
    rim = r > 0.4 * (1 - 1.5 / 32)                                  # triangles touching the outer ring
    dev = angle(b.d[on], AXIS)
    bound = mod.beam_bound(local[b.prim[on]], FOCAL)
    print(f"\nnormals = smooth: inside the rim band deviation max {dev[~rim].max():.3g} rad (file-normal bound "
          f"there {bound[~rim].max():.3g}); rim band max {dev[rim].max():.3g}")
    assert dev[~rim].max() < 2 * bound.max()
    assert dev[rim].max() > 2 * bound.max()


def test_headlamp_photons_form_a_collimated_beam(device, tmp_path):
    """A real photon pass (ppm_cl.render.Renderer, the photon kernel): the first stored photon of
    each path that reached the wall after the reflector travels within the bound of the axis and
    lands within the rim radius plus the spread that angle gives over the 2.6 m to the wall."""
    from ppm_cl.render import Renderer

    mod = paraboloid_module()
    spread = {}
    for normals in ("file", "flat"):
        s = headlamp(tmp_path, normals)
        s.lights = s.lights[:1]                                    # the focus only (no fill light)
        r = Renderer(s, device=device, resolution=(8, 6), photons_per_pass=100_000, seed=5, passes=1, **PHOTON_DIRECT)
        r.step()
        k = r.pass_kernels
        ph = k.read_photons()
        first = ph["k"] == 0                                       # each path's first stored photon
        p, came_from = ph["pos"][first].astype(float), ph["dir"][first].astype(float)
        wall = np.abs(p[:, 2] - 3.0) < 1e-3
        # the direct photons' lines pass through the focus; the reflected ones' at ~their radius
        miss = np.linalg.norm(np.cross(p[wall] - FOCUS, came_from[wall]), axis=1)
        refl = miss > 1e-3
        dev = angle(-came_from[wall][refl], AXIS)
        radius = np.linalg.norm(p[wall][refl][:, :2] - LAMP_ORIGIN[:2], axis=1)
        spread[normals] = (dev, radius)
        assert refl.sum() > 50_000
    bound = mod.beam_bound(s.tri_verts[s.tri_mat == s.tri_mat[-1]].astype(float) - LAMP_ORIGIN, FOCAL).max()
    dev, radius = spread["file"]
    fdev, fradius = spread["flat"]
    reach = 0.4 + (3.0 - 0.4) * math.tan(bound)
    print(f"\nphotons on the wall: file normals deviation max {dev.max():.3g} rad, radius max {radius.max():.4f} "
          f"(bound {bound:.3g} rad, {reach:.4f}); flat deviation max {fdev.max():.3g}, radius max {fradius.max():.4f}")
    assert dev.max() <= bound + SLACK and radius.max() <= reach + 1e-4
    assert fdev.max() > 10 * bound and fradius.max() > reach


# --- the below-the-surface rules ---------------------------------------------------------------

TILT = math.radians(60.0)
NS = np.array([math.sin(TILT), 0.0, math.cos(TILT)])              # the shading normal of every corner


def tilted_triangle(kind: str, ior: float = 1.5):
    """One big triangle in z = 0 (winding +z) whose three corner normals are NS, tilted 60 degrees."""
    tri = np.float32([[[-10, -10, 0], [10, -10, 0], [0, 10, 0]]])
    s = geometry_scene(tri)
    s.materials = [Material("m", kind, np.ones(3), ior=ior)]
    s.tri_normals = np.broadcast_to(NS, (1, 3, 3)).astype(np.float32)
    return s


def rays_at_the_origin(n: int, seed: int):
    d = sphere_directions(n, seed)
    d = d[np.abs(d[:, 2]) > 0.02]                                  # not parallel to the plane
    target = np.zeros_like(d)
    target[:, :2] = np.random.default_rng(seed + 1).uniform(-1, 1, (len(d), 2))
    return target - 2.0 * d, d


def reflect(d, n):
    return d - 2 * (d * n).sum(axis=1, keepdims=True) * n


def to_side(v, n):
    c = (v * n).sum(axis=1, keepdims=True)
    return np.where(c < 0, v - 2 * c * n, v)


def refract(d, n, eta):
    """Refraction of d through n facing against d (relative index eta); NaN rows on TIR."""
    cos_i = -(d * n).sum(axis=1, keepdims=True)
    sin2 = (1 - cos_i ** 2) / eta ** 2
    with np.errstate(invalid="ignore"):
        cos_t = np.sqrt(1 - sin2)
    t = d / eta + (cos_i / eta - cos_t) * n
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def test_mirror_rules_below_the_surface(device):
    """Shading normal 60 degrees off the geometric one: in front of ns the reflection is about ns,
    mirrored about the geometric plane where that sends it below; from behind ns it is about ng."""
    o, d = rays_at_the_origin(40_000, seed=3)
    b = bounce(device, tilted_triangle("mirror"), o, d)
    assert (b.prim == 0).all() and b.smooth.all()
    nf = np.where(d[:, 2:3] < 0, 1.0, -1.0) * np.array([0.0, 0.0, 1.0])
    s = np.where((NS * nf).sum(axis=1, keepdims=True) < 0, -NS, NS)
    behind = (d * s).sum(axis=1) >= 0
    r = reflect(d, s)
    below = ~behind & ((r * nf).sum(axis=1) < 0)
    expect = np.where(behind[:, None], reflect(d, nf), to_side(r, nf))
    print(f"\nmirror: {len(d)} rays, {behind.sum()} from behind ns (flat bounce), {below.sum()} mirrored back "
          f"above the surface, {(~behind & ~below).sum()} plain")
    assert behind.sum() > 1000 and below.sum() > 1000 and (~behind & ~below).sum() > 1000
    assert np.abs(b.d - expect).max() < 1e-5
    assert ((b.d * nf).sum(axis=1) >= -1e-6).all()                 # never below the real surface
    assert np.abs(np.linalg.norm(b.d, axis=1) - 1).max() < 1e-5   # unit: the rule loses no energy
    assert np.allclose(b.ratio, 1.0)
    assert np.abs(b.o - (o + 2.0 * d + 1e-4 * nf)).max() < 1e-5      # offset along the geometric normal


def test_glass_rules_below_the_surface(device):
    """Glass with the tilted shading normal: reflections stay on the incoming side, refractions go
    through; both follow ns (mirrored about the geometric plane where ns would send them the wrong
    way), Fresnel uses ns; rays from behind ns scatter about ng."""
    ior = 1.5
    o, d = rays_at_the_origin(40_000, seed=4)
    b = bounce(device, tilted_triangle("glass", ior), o, d, seed=9, scale_radiance=1)
    ng = np.array([0.0, 0.0, 1.0])
    entering = d[:, 2] < 0
    n = np.where(entering[:, None], ng, -ng)
    eta = np.where(entering, ior, 1 / ior)[:, None]
    s = np.where((NS * n).sum(axis=1, keepdims=True) < 0, -NS, NS)
    behind = (d * s).sum(axis=1) >= 0
    normal = np.where(behind[:, None], n, s)                       # what the bounce scatters about
    refl = np.where(behind[:, None], reflect(d, n), to_side(reflect(d, s), n))
    refr = refract(d, normal, eta)
    refr = np.where(behind[:, None], refr, to_side(refr, -n))
    refracted = b.ratio != 1.0                                     # (eta_i / eta_t)^2 scaling
    assert np.allclose(b.ratio[refracted], 1 / eta[refracted, 0] ** 2, rtol=1e-6)
    assert not np.isnan(refr[refracted]).any()                     # no refraction where ns gives TIR
    err_refl = np.abs(b.d[~refracted] - refl[~refracted]).max()
    err_refr = np.abs(b.d[refracted] - refr[refracted]).max()
    assert err_refl < 1e-5 and err_refr < 1e-5
    side = (b.d * n).sum(axis=1)
    assert (side[~refracted] >= -1e-6).all() and (side[refracted] <= 1e-6).all()
    flipped_refr = refracted & ~behind & ((refract(d, s, eta) * n).sum(axis=1) > 0)
    flipped_refl = ~refracted & ~behind & ((reflect(d, s) * n).sum(axis=1) < 0)
    print(f"\nglass: {refracted.sum()} refracted ({flipped_refr.sum()} mirrored back through), "
          f"{(~refracted).sum()} reflected ({flipped_refl.sum()} mirrored back above), {behind.sum()} from behind ns")
    assert flipped_refr.sum() > 100 and flipped_refl.sum() > 100 and behind.sum() > 1000
    # Fresnel with the shading normal: one direction, many draws
    a = math.radians(80.0)                                         # 80 degrees from -ng, 20 from -ns
    d1 = np.tile([-math.sin(a), 0.0, -math.cos(a)], (20_000, 1))
    b1 = bounce(device, tilted_triangle("glass", ior), -2.0 * d1, d1, seed=10)
    cos_s = -(d1[0] * NS).sum()
    cos_g = -d1[0, 2]

    def fresnel(c):
        ct = math.sqrt(1 - (1 - c * c) / ior ** 2)
        rs, rp = (c - ior * ct) / (c + ior * ct), (ior * c - ct) / (ior * c + ct)
        return 0.5 * (rs * rs + rp * rp)
    frac = float(np.mean(b1.ratio == 1.0))
    sigma = math.sqrt(fresnel(cos_s) * (1 - fresnel(cos_s)) / len(d1))
    print(f"reflected fraction {frac:.4f}: F(shading) = {fresnel(cos_s):.4f}, F(geometric) = {fresnel(cos_g):.4f}")
    assert abs(frac - fresnel(cos_s)) < 4 * sigma                  # 4 sigma: p ~ 6e-5 for a correct sampler
    assert abs(frac - fresnel(cos_g)) > 20 * sigma


# --- loading normals ---------------------------------------------------------------------------

SCENE = """\
[camera]
position = [0.0, 0.0, 5.0]
look_at = [0.0, 0.0, 0.0]
fov = 40.0
resolution = [16, 12]

[materials.chrome]
type = "mirror"

[[shapes]]
type = "mesh"
material = "chrome"
file = "{file}"
{fields}

[[lights]]
type = "point"
position = [0.0, 3.0, 3.0]
intensity = 1.0
"""


def load(tmp_path, mesh_text: str, fields: str, name: str = "m.obj"):
    (tmp_path / name).write_text(mesh_text)
    p = tmp_path / "scene.toml"
    p.write_text(SCENE.format(file=name, fields=fields))
    return load_scene(p)


def vec(p) -> str:
    return " ".join(repr(float(x)) for x in p)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_obj_vertex_normals_are_used_in_corner_order(device, tmp_path):
    # vn indices differ from the v indices; vertex 2 has normal 1 in one face and 4 in the other
    # (trimesh splits it); normal 4 points against the winding and is turned to its side; normals
    # need not be unit in the file
    obj = ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0.2\n"
           "vn 0 0 2\nvn 0.3 0 1\nvn 0 -0.3 1\nvn 0.2 0.1 -1\n"
           "f 1//2 2//1 3//3\nf 2//4 4//1 3//3\n")
    s = load(tmp_path, obj, 'normals = "file"')
    assert s.tri_normals.shape == (2, 3, 3) and s.tri_normals.dtype == np.float32 and s.n_smooth == 2
    expect = unit([[[0.3, 0, 1], [0, 0, 2], [0, -0.3, 1]], [[-0.2, -0.1, 1], [0, 0, 2], [0, -0.3, 1]]])
    assert np.abs(s.tri_normals - expect).max() < 1e-7
    # the device interpolates them with the hit's barycentrics
    rng = np.random.default_rng(2)
    b = rng.dirichlet([1, 1, 1], size=500)
    tri = s.tri_verts.astype(float)[0]
    pts = b @ tri
    hits = intersect(s, pts + [0, 0, 1], [0, 0, -1], device=device, shading=True)
    assert (hits.prim == 0).all() and hits.smooth.all()
    assert np.abs(hits.shading_normal - unit(b @ expect[0])).max() < 2e-6
    assert np.allclose(hits.normal, [0, 0, 1], atol=1e-6)        # the geometric normal is unchanged
    flat = load(tmp_path, obj, "")                                 # the default: flat, normals ignored
    assert flat.tri_normals is None and flat.n_smooth == 0
    hf = intersect(flat, pts + [0, 0, 1], [0, 0, -1], device=device, shading=True)
    assert not hf.smooth.any() and np.allclose(hf.shading_normal, hf.normal)


def icosphere_obj(subdiv: int = 2) -> tuple[str, np.ndarray]:
    import trimesh
    m = trimesh.creation.icosphere(subdiv)
    v = np.asarray(m.vertices)
    lines = [f"v {vec(p)}" for p in v] + [f"vn {vec(p)}" for p in v]
    lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in m.faces]
    return "\n".join(lines) + "\n", v


@pytest.mark.parametrize("transform", ['scale = [2.0, 0.5, 1.0]\nrotate = [1.0, 1.0, 0.0, 35.0]\ntranslate = [0.1, 0.2, 0.3]',
                                       'scale = [-1.5, 1.0, 0.4]',
                                       'matrix = [[1.0, 0.6, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.5, 0.0], [0.0, 0.0, 0.0, 1.0]]'],
                         ids=["scale-rotate", "mirroring-scale", "shear-matrix"])
def test_normals_transform_with_the_inverse_transpose(tmp_path, transform):
    """A unit sphere with exact normals, mapped to an ellipsoid: each corner's normal must be the
    ellipsoid's, grad |L^-1 (x - t)|^2 ~ L^-T L^-1 (x - t) at the moved vertex, on the winding side
    (outward: the loader reverses a mirrored winding, and the corner order with it)."""
    obj, _ = icosphere_obj()
    s = load(tmp_path, obj, 'normals = "file"\n' + transform)
    fields = dict(line.split(" = ", 1) for line in transform.splitlines())
    if "matrix" in fields:
        M = np.array(eval(fields["matrix"]))
    else:
        sc = eval(fields.get("scale", "1.0"))
        rot = eval(fields["rotate"]) if "rotate" in fields else None
        M = geometry.transform_matrix(eval(fields.get("translate", "[0, 0, 0]")), sc, rot)
    L, t = M[:3, :3], M[:3, 3]
    x = s.tri_verts.astype(float) - t
    linv = np.linalg.inv(L)
    expect = unit(np.einsum("ij,tkj->tki", linv.T @ linv, x))
    centroid = x.mean(axis=1)
    assert np.all((geometry.face_normals(x) * centroid).sum(axis=1) > 0)   # the winding stays outward
    assert np.abs(s.tri_normals - expect).max() < 2e-5           # float32 vertices of a ~1.5 ellipsoid
    wrong = unit(np.einsum("ij,tkj->tki", L, unit(np.einsum("ij,tkj->tki", linv, x))))   # M n instead of M^-T n
    assert np.abs(s.tri_normals - wrong).max() > 0.05             # the test can tell the two apart


def test_bad_normals_in_the_file_are_repaired_with_a_warning(tmp_path):
    obj = ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 2 0 0\nv 2 1 0\n"
           "vn 0 0 1\nvn 0 0 0\nvn nan 0 1\nvn 1 0 0\n"
           "f 1//1 2//1 3//1\nf 2//2 4//1 3//1\nf 2//1 5//3 4//1\nf 5//4 6//1 4//1\n")
    with pytest.warns(SceneWarning) as rec:
        s = load(tmp_path, obj, 'normals = "file"', name="badn.obj")
    msg = str(rec[0].message)
    print("\n" + msg)
    assert str(tmp_path / "scene.toml") in msg and "'badn.obj'" in msg and "[shapes[0]]" in msg
    assert "3 of 4 triangles" in msg and "shaded flat" in msg and "first: kept triangle 1" in msg
    assert np.allclose(s.tri_normals[0], [0, 0, 1]) and not s.tri_normals[1:].any()   # zero rows: flat
    assert s.n_smooth == 1


def test_file_normals_of_several_objects(tmp_path):
    """A glTF-like multi-object file is flattened; OBJ objects with and without normals: refused."""
    obj = "o a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1\no b\nv 0 0 1\nv 1 0 1\nv 0 1 1\nf 4 5 6\n"
    with pytest.raises(SceneError, match="has no vertex normals") as e:
        load(tmp_path, obj, 'normals = "file"')
    assert e.value.field == "normals" and "m.obj" in str(e.value)


# --- computed normals --------------------------------------------------------------------------

def test_smooth_normals_follow_the_crease_angle(tmp_path):
    import trimesh
    box = geometry.box([0, 0, 0], [1, 1, 1])
    cube = "".join(f"v {vec(p)}\n" for p in box.reshape(-1, 3))        # STL-like: no sharing
    cube += "".join(f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}\n" for i in range(12))
    s = load(tmp_path, cube, 'normals = "smooth"')                  # default crease 60 < 90: the box stays flat
    assert np.abs(s.tri_normals - geometry.face_normals(box)[:, None]).max() < 1e-7
    s = load(tmp_path, cube, 'normals = "smooth"\ncrease_angle = 100.0')   # every corner: the cube diagonal
    expect = unit(np.sign(box - 0.5))
    assert np.abs(s.tri_normals - expect).max() < 1e-6
    # a 12-sided cylinder with caps: sides 30 degrees apart are smoothed (radial), caps stay flat
    cyl = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=12)
    t = cyl.vertices[cyl.faces]
    text = "".join(f"v {vec(p)}\n" for p in cyl.vertices)
    text += "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in cyl.faces)
    s = load(tmp_path, text, 'normals = "smooth"\ncrease_angle = 45', name="cyl.obj")
    fn = geometry.face_normals(t)
    side = np.abs(fn[:, 2]) < 0.5
    radial = unit(t[side] * [1, 1, 0])
    assert np.abs(s.tri_normals[side] - radial).max() < 1e-6
    assert np.abs(s.tri_normals[~side] - fn[~side][:, None]).max() < 1e-6
    s0 = load(tmp_path, text, 'normals = "smooth"\ncrease_angle = 0', name="cyl.obj")   # 0: flat
    assert np.abs(s0.tri_normals - fn[:, None]).max() < 1e-6


def test_smooth_normals_converge_to_the_surface_normals(tmp_path):
    """Angle-weighted normals against a sphere's exact ones, halving the facet size twice: second
    order on a regular (latitude-longitude) grid, where the fan around each vertex is symmetric,
    the max error falling ~4x per halving; first order at the icosphere's irregular vertices
    (valence 5 next to 6), ~2x per halving. (The shipped paraboloid's polar grid is regular: its
    computed normals reflect within 1.1x of the exact ones away from the rim, see above.)"""
    import trimesh
    uv, ico = [], []
    for k in range(3):
        m = trimesh.creation.uv_sphere(count=[16 << k, 16 << k])
        text = "".join(f"v {vec(p)}\n" for p in m.vertices) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in m.faces)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SceneWarning)          # the poles' zero-area triangles
            s = load(tmp_path, text, 'normals = "smooth"', name="uv.obj")
        uv.append(angle(s.tri_normals.reshape(-1, 3), unit(s.tri_verts.astype(float)).reshape(-1, 3)).max())
        s = load(tmp_path, icosphere_obj(2 + k)[0], 'normals = "smooth"', name="ico.obj")
        ico.append(angle(s.tri_normals.reshape(-1, 3), unit(s.tri_verts.astype(float)).reshape(-1, 3)).max())
    print("\nsmooth-normal max error by halving: lat-long", [f"{e:.3g}" for e in uv], "icosphere",
          [f"{e:.3g}" for e in ico])
    assert uv[1] < uv[0] / 3 and uv[2] < uv[1] / 3
    assert ico[1] < ico[0] / 1.8 and ico[2] < ico[1] / 1.8


# --- resources, buffers ------------------------------------------------------------------------

def test_shading_normal_buffers_are_counted(device, tmp_path):
    from ppm_cl.limits import resources
    from ppm_cl.scene.buffers import normal_buffer, tri_buffer
    s = headlamp(tmp_path, "file")
    r = resources(16, 12, 1000, 4, scene=s)
    assert r.buffers["scene shading normals (3 float4)"] == (8064, 48, 8064 * 48)
    ds = DeviceScene(device, s)
    assert ds.tri_nrm.size == 8064 * 48 and ds.n_smooth == 8064
    tb = tri_buffer(s.tri_verts, s.tri_normals)
    slot = tb[:, 0, 3].view(np.int32)
    smooth = s.tri_mat == s.tri_mat[-1]
    assert (slot[~smooth] == 0).all() and (slot[smooth] == np.arange(1, 8065)).all()
    assert np.array_equal(normal_buffer(s.tri_normals, s.n_tris)[:, :, :3], s.tri_normals[smooth])
    flat = headlamp(tmp_path, "flat")
    assert flat.tri_normals is None
    assert resources(16, 12, 1000, 4, scene=flat).buffers["scene shading normals (3 float4)"] == (0, 48, 4)
    assert np.array_equal(tri_buffer(flat.tri_verts)[:, :, 3], np.zeros((flat.n_tris, 3), np.float32))


def test_the_paraboloid_script_reproduces_the_shipped_mesh():
    mod = paraboloid_module()
    assert mod.paraboloid_obj() == (SCENES / "meshes/paraboloid.obj").read_text()


def test_mitsuba_export_refuses_shading_normals(tmp_path):
    from ppm_cl.validation.mitsuba import to_mitsuba
    with pytest.raises(ValueError, match="shading normals"):
        to_mitsuba(headlamp(tmp_path, "file"))
