"""``ppm_cl.intersect`` against independent oracles.

* a brute-force float64 Möller–Trumbore over every triangle (1k-triangle meshes, mixed scenes);
* Embree through trimesh (``RayMeshIntersector``) on ~100k triangles, with Embree's triangle
  turned into a distance in float64;
* closed-form float64 ray/sphere roots;
* watertightness: rays aimed exactly at shared vertices and edges (axis-aligned and not, from
  outside and from inside closed meshes) must never slip through;
* occlusion (any hit) against closest hit.
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from ppm_cl.intersect import (Intersections, device_scene, geometry_scene, get_device, intersect,
                              occluded)
from ppm_cl.scene.types import Material

AGREE = 0.9999     # hit/miss agreement required
RTOL = 1e-4        # relative distance tolerance where both hit


@pytest.fixture(scope="module")
def dev():
    return get_device()


# --- meshes and rays ------------------------------------------------------------------
def displaced_icosphere(subdivisions, seed=0, amount=0.08):
    m = trimesh.creation.icosphere(subdivisions)
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(6, 3)) * 3.0
    ph = rng.uniform(0, 2 * np.pi, 6)
    bump = np.sin(m.vertices @ k.T + ph).sum(axis=1) / 6.0
    return trimesh.Trimesh(m.vertices * (1.0 + amount * bump)[:, None], m.faces, process=False)


def rays_outside(n, rng, radius=3.0, target=1.2):
    """Origins on a sphere of ``radius``, aimed at random points in a ball of ``target``."""
    o = rng.normal(size=(n, 3))
    o *= radius / np.linalg.norm(o, axis=1, keepdims=True)
    p = rng.uniform(-target, target, (n, 3))
    d = p - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return o.astype(np.float32), d.astype(np.float32)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


# --- oracles -----------------------------------------------------------------------------
def brute_triangles(tri_verts, o, d, chunk=128):
    """(t, prim) of the closest triangle, float64 Möller–Trumbore; inf / -1 on a miss."""
    tv = np.asarray(tri_verts, np.float64)
    v0, e1, e2 = tv[:, 0], tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0]
    t_out = np.full(len(o), np.inf)
    p_out = np.full(len(o), -1)
    for a in range(0, len(o), chunk):
        oo = np.asarray(o[a:a + chunk], np.float64)[:, None]
        dd = np.asarray(d[a:a + chunk], np.float64)[:, None]
        p = np.cross(dd, e2)
        det = np.einsum("rtk,tk->rt", p, e1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            s = oo - v0
            u = np.einsum("rtk,rtk->rt", s, p) * inv
            q = np.cross(s, e1)
            v = np.einsum("rtk,rtk->rt", np.broadcast_to(dd, q.shape), q) * inv
            t = np.einsum("rtk,tk->rt", q, e2) * inv
            ok = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & np.isfinite(t)
        t = np.where(ok, t, np.inf)
        k = t.argmin(axis=1)
        tk = t[np.arange(len(k)), k]
        t_out[a:a + chunk] = tk
        p_out[a:a + chunk] = np.where(np.isfinite(tk), k, -1)
    return t_out, p_out


def brute_spheres(spheres, o, d):
    """(t, sphere index) of the closest sphere root > 0, float64."""
    s = np.asarray(spheres, np.float64)
    oo = np.asarray(o, np.float64)[:, None]
    dd = np.asarray(d, np.float64)[:, None]
    f = oo - s[:, :3]
    a = (dd * dd).sum(-1)
    b = (f * dd).sum(-1)
    c = (f * f).sum(-1) - s[:, 3] ** 2
    disc = b * b - a * c
    sq = np.sqrt(np.maximum(disc, 0))
    t0, t1 = (-b - sq) / a, (-b + sq) / a
    t = np.where(t0 > 0, t0, np.where(t1 > 0, t1, np.inf))
    t = np.where(disc >= 0, t, np.inf)
    k = t.argmin(axis=1)
    tk = t[np.arange(len(k)), k]
    return tk, np.where(np.isfinite(tk), k, -1)


def plane_t(tri_verts, prim, o, d):
    """Distance along each ray to the plane of triangle ``prim`` (float64)."""
    tv = np.asarray(tri_verts, np.float64)[prim]
    n = np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0])
    return ((tv[:, 0] - o) * n).sum(1) / (np.asarray(d, np.float64) * n).sum(1)


def tri_normals(tri_verts, prim):
    tv = np.asarray(tri_verts, np.float64)[prim]
    return unit(np.cross(tv[:, 1] - tv[:, 0], tv[:, 2] - tv[:, 0]))


def compare(res: Intersections, t_ref, p_ref, tri_verts=None, o=None, d=None, rtol=RTOL):
    """Hit/miss agreement >= AGREE; distances within rtol; where prims differ, a tie."""
    hit, hit_ref = res.hit, p_ref >= 0
    agree = np.mean(hit == hit_ref)
    assert agree >= AGREE, f"hit/miss agree on {100 * agree:.4f} % of rays ({np.sum(hit != hit_ref)} differ)"
    both = hit & hit_ref
    assert both.sum() > 0.1 * len(hit)
    err = np.abs(res.t[both] - t_ref[both]) / np.maximum(t_ref[both], 1e-30)
    assert np.all(err <= rtol), f"max relative distance error {err.max():.3g}"
    diff = both & (res.prim != p_ref)
    assert diff.mean() < 1e-3, f"{diff.sum()} rays hit another primitive"
    if tri_verts is not None and diff.any():   # a different triangle only at a tie in distance
        tr = plane_t(tri_verts, res.prim[diff], o[diff], d[diff])
        assert np.allclose(tr, t_ref[diff], rtol=rtol)
    assert np.all(res.t[~hit] == np.inf) and np.all(res.prim[~hit] == -1)
    assert np.all(res.material[~hit] == -1) and np.all(res.material[hit] >= 0)
    return both


# --- closest hit against oracles --------------------------------------------------------------
@pytest.mark.parametrize("mesh_kind", ["icosphere", "displaced"])
def test_1k_mesh_vs_bruteforce(dev, mesh_kind):
    mesh = trimesh.creation.icosphere(3) if mesh_kind == "icosphere" else displaced_icosphere(3, seed=3)
    tv = mesh.triangles.astype(np.float32)
    assert 1000 < len(tv) < 2000
    rng = np.random.default_rng(1)
    o, d = rays_outside(20000, rng)
    res = intersect(tv, o, d, device=dev)
    t_ref, p_ref = brute_triangles(tv, o, d)
    both = compare(res, t_ref, p_ref, tv, o, d)
    # geometric normals of the hit triangle, winding order, not flipped toward the ray
    n_ref = tri_normals(tv, res.prim[both])
    assert np.allclose(res.normal[both], n_ref, atol=1e-5)
    assert np.allclose(np.linalg.norm(res.normal[both], axis=1), 1, atol=1e-5)
    assert np.all(np.einsum("ij,ij->i", res.normal[both], d[both]) < 0)  # outside of a closed mesh


def test_axis_aligned_rays_vs_bruteforce(dev):
    """Directions with zero components: the slab test must not produce 0 * inf NaNs."""
    mesh = trimesh.creation.box((1.0, 1.5, 0.7))
    mesh = mesh.subdivide().subdivide().subdivide()          # 768 small axis-aligned triangles
    tv = mesh.triangles.astype(np.float32)
    rng = np.random.default_rng(2)
    n = 6000
    axes = np.eye(3)[rng.integers(0, 3, n)] * rng.choice([-1.0, 1.0], (n, 1))
    d = axes.astype(np.float32)
    d[: n // 3, :] += (rng.normal(size=(n // 3, 3)) * (np.abs(axes[: n // 3]) < 0.5)).astype(np.float32)  # one or two zero components
    d = unit(d).astype(np.float32)
    o = (rng.uniform(-1, 1, (n, 3)) - 2.5 * d).astype(np.float32)
    res = intersect(tv, o, d, device=dev)
    t_ref, p_ref = brute_triangles(tv, o, d)
    both = compare(res, t_ref, p_ref, tv, o, d)
    assert np.isfinite(res.t[both]).all() and not np.isnan(res.t).any()


def test_100k_mesh_vs_embree(dev):
    from trimesh.ray.ray_pyembree import RayMeshIntersector
    mesh = displaced_icosphere(6, seed=5)
    tv = mesh.triangles.astype(np.float32)
    assert len(tv) > 80000
    rng = np.random.default_rng(3)
    o, d = rays_outside(100000, rng)
    # plus rays from random points inside the bounding box (inside and outside the mesh)
    oi = rng.uniform(-1.0, 1.0, (20000, 3)).astype(np.float32)
    di = unit(rng.normal(size=(20000, 3))).astype(np.float32)
    o, d = np.concatenate([o, oi]), np.concatenate([d, di])
    res = intersect(tv, o, d, device=dev)
    p_ref = RayMeshIntersector(mesh).intersects_first(o.astype(np.float64), d.astype(np.float64))
    t_ref = np.full(len(o), np.inf)
    h = p_ref >= 0
    t_ref[h] = plane_t(tv, p_ref[h], o[h].astype(np.float64), d[h])
    # rays starting very close to the surface get a looser relative bound
    both = res.hit & h
    near = both & (t_ref < 1e-2)
    keep = ~near
    compare(Intersections(res.t[keep], res.prim[keep], res.normal[keep], res.material[keep]),
            t_ref[keep], p_ref[keep], tv, o[keep], d[keep])
    assert np.all(np.abs(res.t[near] - t_ref[near]) < 1e-6)


def test_spheres_vs_closed_form(dev):
    rng = np.random.default_rng(4)
    S = 300
    sph = np.concatenate([rng.uniform(-1, 1, (S, 3)), rng.uniform(0.01, 0.15, (S, 1))], 1).astype(np.float32)
    o, d = rays_outside(20000, rng)
    res = intersect(geometry_scene(None, sph), o, d, device=dev)
    t_ref, p_ref = brute_spheres(sph, o, d)
    both = compare(res, t_ref, p_ref)
    c = sph[res.prim[both], :3].astype(np.float64)
    p = o[both] + res.t[both, None] * d[both].astype(np.float64)
    n_ref = (p - c) / sph[res.prim[both], 3:4]
    assert np.allclose(res.normal[both], n_ref, atol=1e-4)
    assert np.allclose(np.linalg.norm(res.normal[both], axis=1), 1, atol=1e-4)


def test_rays_from_inside_spheres(dev):
    """From inside, the far root; large and far-away spheres keep their precision."""
    sph = np.array([[0, 0, 0, 1.0], [100, -50, 20, 30.0], [1e3, 1e3, 1e3, 0.5]], np.float32)
    rng = np.random.default_rng(5)
    n = 3000
    k = rng.integers(0, 3, n)
    r = sph[k, 3:4].astype(np.float64)
    o = (sph[k, :3] + unit(rng.normal(size=(n, 3))) * r * rng.uniform(0, 0.95, (n, 1))).astype(np.float32)
    d = unit(rng.normal(size=(n, 3))).astype(np.float32)
    res = intersect(geometry_scene(None, sph), o, d, device=dev)
    assert res.hit.all()
    assert np.array_equal(res.prim, k)
    t_ref, _ = brute_spheres(sph, o, d)
    assert np.allclose(res.t, t_ref, rtol=1e-4, atol=1e-5 * r[:, 0])


def test_mixed_scene_ids_and_materials(dev):
    rng = np.random.default_rng(6)
    tv = displaced_icosphere(2, seed=1).triangles.astype(np.float32) * 0.5
    sph = np.concatenate([rng.uniform(-1, 1, (60, 3)), rng.uniform(0.05, 0.2, (60, 1))], 1).astype(np.float32)
    scene = geometry_scene(tv, sph)
    scene.materials.append(Material("red", "mirror", np.array([1.0, 0, 0])))
    scene.sphere_mat[:] = 1
    o, d = rays_outside(10000, rng)
    res = intersect(scene, o, d, device=dev)
    tt, pt = brute_triangles(tv, o, d)
    ts, ps = brute_spheres(sph, o, d)
    t_ref = np.minimum(tt, ts)
    p_ref = np.where(tt <= ts, pt, np.where(ps >= 0, ps + len(tv), -1))
    compare(res, t_ref, p_ref)
    assert np.array_equal(res.material[res.hit], (res.prim[res.hit] >= len(tv)).astype(np.int32))


# --- robustness ----------------------------------------------------------------------------------
def test_rays_from_inside_closed_mesh_all_hit(dev):
    mesh = displaced_icosphere(4, seed=7)
    tv = mesh.triangles.astype(np.float32)
    rng = np.random.default_rng(7)
    n = 50000
    o = (unit(rng.normal(size=(n, 3))) * rng.uniform(0, 0.8, (n, 1))).astype(np.float32)
    d = unit(rng.normal(size=(n, 3))).astype(np.float32)
    d[:3000] = np.eye(3, dtype=np.float32)[rng.integers(0, 3, 3000)]  # axis-aligned too
    res = intersect(tv, o, d, device=dev)
    assert res.hit.all(), f"{(~res.hit).sum()} rays escaped a closed mesh"
    # and they leave through the outside: the normal faces along the ray
    assert np.all(np.einsum("ij,ij->i", res.normal, d) > 0)


def _edge_and_vertex_targets(tv, rng, per_edge=3):
    """Points exactly at vertices, and (to float precision) on the edges, of a mesh."""
    v = tv.reshape(-1, 3).astype(np.float64)
    e0 = tv.astype(np.float64)
    a = np.concatenate([e0[:, 0], e0[:, 1], e0[:, 2]])
    b = np.concatenate([e0[:, 1], e0[:, 2], e0[:, 0]])
    s = rng.uniform(0, 1, (len(a), per_edge, 1))
    s[:, 0] = 0.5
    edge_pts = (a[:, None] + s * (b - a)[:, None]).reshape(-1, 3)
    return np.concatenate([v, edge_pts])


def test_watertight_closed_mesh_vertices_and_edges(dev):
    """From inside a closed mesh, rays through every vertex and edge must hit, at that distance."""
    mesh = displaced_icosphere(3, seed=8)
    tv = mesh.triangles.astype(np.float32)
    rng = np.random.default_rng(8)
    targets = _edge_and_vertex_targets(tv, rng)
    for origin in (np.zeros(3), np.array([0.1, -0.2, 0.05])):
        d = (targets - origin).astype(np.float32)          # not normalised: t = 1 at the target
        o = np.broadcast_to(origin, d.shape).astype(np.float32)
        res = intersect(tv, o, d, device=dev)
        assert res.hit.all(), f"{(~res.hit).sum()} of {len(d)} rays slipped through edges or vertices"
        assert np.allclose(res.t, 1.0, atol=1e-5)


def test_watertight_axis_aligned_grid(dev):
    """A grid of triangles with exactly representable coordinates, hit exactly on its edges.

    Vertical rays through vertices, edge midpoints and points on the diagonals give edge
    functions that are exactly zero; oblique rays aimed at the same points from random origins
    pass within rounding of them. None may miss.
    """
    N, h = 24, 0.125
    i, j = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")
    p00 = np.stack([i * h, j * h, np.zeros_like(i, float)], -1).reshape(-1, 3)
    dx, dy = np.array([h, 0, 0]), np.array([0, h, 0])
    tris = np.concatenate([np.stack([p00, p00 + dx, p00 + dx + dy], 1),
                           np.stack([p00, p00 + dx + dy, p00 + dy], 1)]).astype(np.float32)
    rng = np.random.default_rng(9)
    tris = tris[rng.permutation(len(tris))]
    # targets strictly inside the grid: vertices, edge midpoints, quarter points on diagonals
    g = np.arange(1, 4 * (N - 1) + 1) * (h / 4)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    on_x = (np.abs(gx / h - np.round(gx / h)) < 1e-9)
    on_y = (np.abs(gy / h - np.round(gy / h)) < 1e-9)
    diag = np.abs((gx - gy) / h - np.round((gx - gy) / h)) < 1e-9
    sel = on_x | on_y | diag
    targets = np.stack([gx[sel], gy[sel], np.zeros(sel.sum())], -1)
    assert len(targets) > 5000
    n = len(targets)
    o_v = (targets + [0, 0, 1.0]).astype(np.float32)
    d_v = np.tile(np.float32([0, 0, -1]), (n, 1))
    for o, d in ((o_v, d_v), (o_v, -d_v)):
        res = intersect(tris, o, d, device=dev)
        if d[0, 2] < 0:
            assert res.hit.all(), f"{(~res.hit).sum()} of {n} vertical rays slipped through"
            assert np.all(res.t == 1.0)
            assert np.allclose(res.normal, [0, 0, 1])
        else:
            assert not res.hit.any()
    o_r = (targets + unit(rng.normal(size=(n, 3))) * rng.uniform(0.2, 3, (n, 1))).astype(np.float32)
    d_r = (targets - o_r).astype(np.float32)
    res = intersect(tris, o_r, d_r, device=dev)
    assert res.hit.all(), f"{(~res.hit).sum()} of {n} oblique rays slipped through"
    assert np.allclose(res.t, 1.0, atol=1e-5)


def test_watertight_fan_around_vertex(dev):
    """Rays through the shared vertex of a fan of thin triangles in a tilted plane."""
    rng = np.random.default_rng(10)
    k = 97
    ang = np.sort(rng.uniform(0, 2 * np.pi, k))
    c = np.array([0.3, -0.2, 0.7])
    u, v = unit(np.array([1.0, 0.3, 0.2])), unit(np.cross([1.0, 0.3, 0.2], [0.1, 1.0, 0.4]))
    ring = c + 0.5 * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)
    tris = np.stack([np.broadcast_to(c, ring.shape), ring, np.roll(ring, -1, 0)], 1).astype(np.float32)
    n = 20000
    o = (c + unit(rng.normal(size=(n, 3))) * rng.uniform(0.1, 5, (n, 1))).astype(np.float32)
    d = (tris[0, 0] - o).astype(np.float32)
    res = intersect(tris, o, d, device=dev)
    assert res.hit.all(), f"{(~res.hit).sum()} of {n} rays through the fan's vertex slipped through"


# --- occlusion ------------------------------------------------------------------------------
def test_occluded_agrees_with_closest_hit(dev):
    mesh = displaced_icosphere(3, seed=11)
    tv = mesh.triangles.astype(np.float32)
    rng = np.random.default_rng(11)
    sph = np.concatenate([rng.uniform(-1.5, 1.5, (40, 3)), rng.uniform(0.05, 0.3, (40, 1))], 1).astype(np.float32)
    scene = geometry_scene(tv, sph)
    o, d = rays_outside(20000, rng)
    oi = rng.uniform(-1, 1, (5000, 3)).astype(np.float32)
    o, d = np.concatenate([o, oi]), np.concatenate([d, unit(rng.normal(size=(5000, 3))).astype(np.float32)])
    res = intersect(scene, o, d, device=dev)
    assert np.array_equal(occluded(scene, o, d, device=dev), res.hit)
    h = res.hit
    assert not occluded(scene, o[h], d[h], device=dev, tmax=res.t[h] * 0.999).any()
    assert occluded(scene, o[h], d[h], device=dev, tmax=res.t[h] * 1.001).all()
    # tmin past the first hit: both queries see the next surface or nothing, and agree
    t2 = intersect(scene, o[h], d[h], device=dev, tmin=res.t[h] * 1.001)
    assert np.all(t2.t[t2.hit] > res.t[h][t2.hit])
    assert np.array_equal(occluded(scene, o[h], d[h], device=dev, tmin=res.t[h] * 1.001), t2.hit)


# --- edge cases and the API -----------------------------------------------------------------------
def test_empty_and_single_primitive_scenes(dev):
    rng = np.random.default_rng(12)
    o, d = rays_outside(1000, rng, target=0.3)
    res = intersect(geometry_scene(), o, d, device=dev)
    assert not res.hit.any() and np.all(res.t == np.inf) and np.all(res.material == -1)
    assert not occluded(geometry_scene(), o, d, device=dev).any()
    one_tri = np.array([[[-1, -1, 0], [1, -1, 0], [0, 1, 0]]], np.float32)
    res = intersect(one_tri, np.float32([[0, 0, 2], [0, 0, -2], [5, 5, 2]]), np.float32([[0, 0, -1], [0, 0, 1], [0, 0, -1]]), device=dev)
    assert list(res.prim) == [0, 0, -1] and np.allclose(res.t[:2], 2.0)
    assert np.allclose(res.normal[:2], [0, 0, 1])
    one_sph = np.float32([[0, 0, 0, 1]])
    res = intersect(geometry_scene(None, one_sph), np.float32([[0, 0, 3], [0, 0, 0], [0, 2, 3]]),
                    np.float32([[0, 0, -1], [1, 0, 0], [0, 0, -1]]), device=dev)
    assert list(res.prim) == [0, 0, -1] and np.allclose(res.t[:2], [2.0, 1.0])
    assert np.allclose(res.normal[:2], [[0, 0, 1], [1, 0, 0]])
    empty = intersect(one_tri, np.zeros((0, 3)), np.zeros((0, 3)), device=dev)
    assert len(empty) == 0


def test_device_scene_is_cached(dev):
    scene = geometry_scene(trimesh.creation.icosphere(2).triangles)
    ds = device_scene(scene, dev)
    assert device_scene(scene, dev) is ds
    assert device_scene(scene) is device_scene(scene, None)
    o, d = np.float32([[0, 0, 3]]), np.float32([[0, 0, -1]])
    intersect(scene, o, d, device=dev)
    assert device_scene(scene, dev) is ds
    assert ds.scene_args[0] == scene.n_tris and len(ds.scene_args) == 6   # SCENE_PARAMS of cl/intersect.h
    assert ds.n_emitters == 0 and ds.build_time >= 0
    assert device_scene(geometry_scene(scene.tri_verts), dev) is not ds


def test_ray_arrays_are_checked_not_reshaped(dev):
    """(3, N) arrays used to be reshaped silently into N garbage rays; now they are refused."""
    one_tri = np.array([[[-1, -1, 0], [1, -1, 0], [0, 1, 0]]], np.float32)
    o = np.zeros((5, 3), np.float32) + [0, 0, 2]
    d = np.zeros((5, 3), np.float32) + [0, 0, -1]
    for f in (intersect, occluded):
        with pytest.raises(ValueError, match=r"origins has shape \(3, 5\).*\(N, 3\).*\.T"):
            f(one_tri, o.T, d, device=dev)
        with pytest.raises(ValueError, match=r"directions has shape \(3, 5\)"):
            f(one_tri, o, d.T, device=dev)
        with pytest.raises(ValueError, match=r"directions has shape \(5, 3, 1\)"):
            f(one_tri, o, d[..., None], device=dev)
        with pytest.raises(ValueError, match=r"origins \(4 rays\) and directions \(5 rays\)"):
            f(one_tri, o[:4], d, device=dev)
        with pytest.raises(ValueError, match=r"tmax has shape \(2,\); it must be a number or one per ray \(5\)"):
            f(one_tri, o, d, device=dev, tmax=np.ones(2))


def test_one_origin_is_broadcast_to_many_directions(dev):
    one_tri = np.array([[[-1, -1, 0], [1, -1, 0], [0, 1, 0]]], np.float32)
    d = np.float32([[0, 0, -1], [0.1, 0, -1], [5, 0, -1]])
    res = intersect(one_tri, [0.0, 0.0, 2.0], d, device=dev)
    full = intersect(one_tri, np.tile([0.0, 0.0, 2.0], (3, 1)), d, device=dev)
    assert np.array_equal(res.t, full.t) and list(res.prim) == [0, 0, -1]
    assert np.array_equal(occluded(one_tri, np.float32([[0, 0, 2]]), d, device=dev), [True, True, False])
    single = intersect(one_tri, [0, 0, 2], [0, 0, -1], device=dev)   # one ray as two 3-vectors
    assert len(single) == 1 and single.t[0] == 2.0


def test_wrong_argument_types_name_the_argument(dev):
    one_tri = np.array([[[-1, -1, 0], [1, -1, 0], [0, 1, 0]]], np.float32)
    o, d = np.float32([[0, 0, 2]]), np.float32([[0, 0, -1]])
    for f in (intersect, occluded):
        with pytest.raises(TypeError, match="origins must be"):
            f(one_tri, "0 0 2", d, device=dev)
        with pytest.raises(TypeError, match="directions must be"):
            f(one_tri, o, None, device=dev)
        with pytest.raises(TypeError, match="directions must be .*not complex"):
            f(one_tri, o, d.astype(complex), device=dev)
        with pytest.raises(TypeError, match="origins must be .*not bool"):
            f(one_tri, o.astype(bool), d, device=dev)
        with pytest.raises(TypeError, match="tmin must be"):
            f(one_tri, o, d, device=dev, tmin="0")


def test_triangle_and_sphere_tests_survive_the_scene_coordinate_bound(dev):
    """The scene format bounds coordinates by MAX_COORD because the watertight triangle test forms
    T ~ 333 X^3 (ppm_cl/scene/format.py): at X = MAX_COORD a triangle spanning the whole range,
    seen from the far corner, is still hit at the right distance; at 4 X its float32 T overflows
    and the ray misses (the reason for the bound)."""
    from ppm_cl.scene.format import MAX_COORD

    def shoot(X):
        tri = np.array([[[-X, -X, -X], [X, -X, -X], [-X, X, -X]]], np.float32)
        o = np.float32([[0.99 * X] * 3])
        target = np.array([-0.5 * X, -0.5 * X, -X])
        d = unit(target - o[0]).astype(np.float32)[None]
        return intersect(tri, o, d, device=dev), float(np.linalg.norm(target - o[0]))
    res, t = shoot(MAX_COORD)
    assert res.hit[0] and np.isclose(res.t[0], t, rtol=1e-5)
    res, t = shoot(4 * MAX_COORD)
    assert not res.hit[0]
    X = MAX_COORD
    sph = geometry_scene(None, np.float32([[-X, -X, -X, X]]))
    res = intersect(sph, np.float32([[X, X, X]]), unit(np.float32([[-1, -1, -1]])), device=dev)
    assert res.hit[0] and np.isclose(res.t[0], np.sqrt(3) * 2 * X - X, rtol=1e-5)
