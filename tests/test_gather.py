"""Tests of cl/gather.cl (permute_photons, gather) and the hash grids of cl/grid.h against a
brute-force oracle (scipy.spatial.cKDTree).

The grids are built by the renderer's own ppm_cl.passes.PhotonGrid (place, build), so no grid code
is duplicated here; only the keys, which the photon pass writes, come from a test kernel
(t_grid_key of tests/cl/sampling_test.cl) calling the same grid_cell/grid_hash of grid.h. As in
PassKernels, the radiance grid holds every stored photon and the Laplacian grid a subset (the
photons of every m-th path) whose sum the gather scales by lap_scale; both share the table mask.

Tolerances: the device sums in float32. Radiance sums (positive terms) must agree to 1e-4
relative; Laplacian sums (terms of both signs) to 1e-4 of sum |dK Phi|. Photons whose distance is
within 1e-5 of a radius, or whose direction is within 1e-5 of the tangent plane, may go either
way in float32: the oracle allows their contributions (and counts) on top of the certain ones.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ppm_cl.constants import LUMINANCE_WEIGHTS
from ppm_cl import smoothing
from ppm_cl.constants import EMPTY_KEY, in_laplacian_subset, next_pow2
from ppm_cl.passes import PhotonGrid
from ppm_cl.smoothing import KERNELS

TEST_CL = Path(__file__).resolve().parent / "cl" / "sampling_test.cl"   # test kernels (not in the package)
AMBIG = 1e-5


def f4(a, w=0.0):
    a = np.asarray(a, np.float64)
    out = np.empty((len(a), 4), np.float32)
    out[:, :3] = a
    out[:, 3] = w
    return out


def device_keys(device, pos_b, n, params, mask):
    kb, cb = device.empty(4 * n), device.empty(16 * n)
    device.launch(device.kernel(TEST_CL, "t_grid_key"), n, pos_b, params, mask, kb, cb)
    return device.read(kb, n, np.uint32), device.read(cb, (n, 4), np.int32)


def make_grid(device, src, n, members, origin, cell, table_size):
    """A PhotonGrid over the photons ``members`` of the slot buffers ``src`` = (pos, pow, dir), cells of
    size ``cell`` (PhotonGrid.place makes cells twice the radius it is given) from ``origin`` - cell."""
    g = PhotonGrid(device, n, table_size)
    g.place(np.asarray(origin, np.float64), cell / 2.0)
    keys, cells = device_keys(device, src[0], n, g.params, g.mask)
    keys[~members] = EMPTY_KEY        # empty slots / photons of other paths, as the photon pass writes
    g.stored = g.build(keys, src)
    g.keys, g.cells = keys, cells
    return g


def default_cells(r2, rl2, valid):
    """PassKernels.set_grid: each grid's cell twice the mean radius of the valid hitpoints."""
    sel = valid if valid.any() else slice(None)
    return 2.0 * float(np.sqrt(r2[sel]).mean()), 2.0 * float(np.sqrt(rl2[sel]).mean())


def run_gather(device, grid, lgrid, lap_scale, hp_pos, hp_nrm, r2, rl2, kernel, lap_kernel):
    P = len(hp_pos)
    k = device.kernel("gather.cl", "gather", smoothing.defines(kernel, lap_kernel))
    fb, lb = device.empty(16 * P), device.empty(16 * P)
    assert grid.mask == lgrid.mask
    device.launch(k, P, device.to_device(hp_pos), device.to_device(hp_nrm),
                  device.to_device(np.asarray(r2, np.float32)), device.to_device(np.asarray(rl2, np.float32)),
                  *grid.args, *lgrid.args, np.float32(lap_scale), grid.mask, fb, lb)
    return (device.read(fb, (P, 4), np.float32).astype(np.float64),
            device.read(lb, (P, 4), np.float32).astype(np.float64))


def oracle(pos, pw, dirs, used, in_lap, lap_scale, hp_pos, hp_nrm, r2, rl2, kernel, lap_kernel):
    """Brute force in float64 on the float32 inputs: certain sums/counts, the slack that the
    ambiguous photons allow, the sum of |terms| and the kernel-evaluation floor."""
    P = len(hp_pos)
    p = pos[:, :3].astype(np.float64)
    phi = pw[:, :3].astype(np.float64)
    dd = dirs[:, :3].astype(np.float64)
    tree = cKDTree(p)
    x = hp_pos[:, :3].astype(np.float64)
    nrm = hp_nrm[:, :3].astype(np.float64)
    r2 = np.asarray(r2, np.float32).astype(np.float64)
    rl2 = np.asarray(rl2, np.float32).astype(np.float64)
    res = {k + s: np.zeros((P, 4)) for k in ("flux", "lap") for s in ("", "_slack", "_abs", "_floor")}
    res.update({"lapk" + s: np.zeros(P) for s in ("", "_slack", "_abs", "_floor")})
    lum = phi @ np.array(LUMINANCE_WEIGHTS)
    tt = np.linspace(0, 1, 2001)
    kmax = {"flux": np.abs(kernel.value(tt)).max(), "lap": np.abs(lap_kernel.laplacian(tt)).max()}
    lists = tree.query_ball_point(x, np.sqrt(np.maximum(r2, rl2)) + 2 * AMBIG)
    for h in range(P):
        if hp_nrm[h, 3] <= 0:
            continue
        idx = np.array(lists[h], dtype=int)
        idx = idx[used[idx]]
        if idx.size == 0:
            continue
        d = np.linalg.norm(p[idx] - x[h], axis=1)
        cosd = dd[idx] @ nrm[h]
        front = cosd > AMBIG
        amb_dir = np.abs(cosd) <= AMBIG
        for name, R2, K, member, scale in (("flux", r2[h], kernel.value, np.ones(idx.size, bool), 1.0),
                                           ("lap", rl2[h], lap_kernel.laplacian, in_lap[idx], lap_scale)):
            R = np.sqrt(R2)
            inside = d < R - AMBIG
            amb = ((np.abs(d - R) <= AMBIG) | (amb_dir & (d < R + AMBIG))) & member
            sure = inside & front & ~amb & member
            w = scale * K(np.minimum(d / R, 1.0))[:, None] * phi[idx]
            res[name][h, :3] = w[sure].sum(axis=0)
            res[name][h, 3] = sure.sum()
            res[name + "_slack"][h, :3] = np.abs(w[amb]).sum(axis=0)
            res[name + "_slack"][h, 3] = amb.sum()
            res[name + "_abs"][h, :3] = np.abs(w[sure]).sum(axis=0)
            res[name + "_floor"][h, :3] = 1e-5 * scale * kmax[name] * phi[idx][sure | amb].sum(axis=0)
            if name == "lap":       # lap.w: the radiance kernel at the Laplacian radius, luminance
                wk = scale * kernel.value(np.minimum(d / R, 1.0)) * lum[idx]
                res["lapk"][h] = wk[sure].sum()
                res["lapk_slack"][h] = np.abs(wk[amb]).sum()
                res["lapk_abs"][h] = np.abs(wk[sure]).sum()
                res["lapk_floor"][h] = 1e-5 * scale * kmax["flux"] * lum[idx][sure | amb].sum()
    return res


def check(dev_flux, dev_lap, ref, min_found=100):
    # counts: exact for the certain photons, plus at most the ambiguous ones
    c, s = ref["flux"][:, 3], ref["flux_slack"][:, 3]
    bad = (dev_flux[:, 3] < c) | (dev_flux[:, 3] > c + s)
    assert not bad.any(), f"counts differ at {np.flatnonzero(bad)[:10]}: {dev_flux[bad, 3][:10]} vs {c[bad][:10]}"
    # the Laplacian gather's w: sum of the radiance kernel at R_lap times the flux's luminance
    tol = 1e-4 * ref["lapk_abs"] + ref["lapk_slack"] + ref["lapk_floor"] + 1e-30
    bad = np.abs(dev_lap[:, 3] - ref["lapk"]) >= tol
    assert not bad.any(), f"lap.w differs at {np.flatnonzero(bad)[:10]}: {dev_lap[bad, 3][:5]} vs {ref['lapk'][bad][:5]}"
    assert ref["flux"][:, 3].sum() >= min_found and ref["lap"][:, 3].sum() >= min_found  # the test has data
    # sums: 1e-4 of the sum of |terms| (float32 accumulation), plus the ambiguous photons, plus a
    # floor of 1e-5 max|K| per unit flux for the float32 evaluation of the polynomial itself (see
    # test_smoothing.test_device_kernel_eval), which matters where K or dK crosses zero
    for name, got in (("flux", dev_flux), ("lap", dev_lap)):
        want = ref[name][:, :3]
        tol = 1e-4 * ref[name + "_abs"][:, :3] + ref[name + "_slack"][:, :3] + ref[name + "_floor"][:, :3] + 1e-30
        err = np.abs(got[:, :3] - want)
        bad = err >= tol
        assert not bad.any(), (f"{name} sums differ at {np.flatnonzero(bad.any(axis=1))[:10]}: "
                               f"{got[:, :3][bad][:5]} vs {want[bad][:5]} (tol {tol[bad][:5]})")


def random_unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def cube_case(rng, n_ph=20000, n_hp=1500, rmin=0.04, rmax=0.12):
    pos = f4(rng.uniform(0, 1, (n_ph, 3)))
    pw = f4(rng.uniform(0.1, 2.0, (n_ph, 3)))
    dirs = f4(random_unit(rng, n_ph))          # about half arrive from behind any given normal
    used = rng.uniform(size=n_ph) > 0.1         # 10 % empty slots, in among the others
    hp = f4(rng.uniform(-0.05, 1.05, (n_hp, 3)))  # some search spheres stick out of the photon box
    nrm = f4(random_unit(rng, n_hp), 1.0)
    r2 = rng.uniform(rmin, rmax, n_hp) ** 2
    rl2 = rng.uniform(rmin, 1.5 * rmax, n_hp) ** 2
    return pos, pw, dirs, used, hp, nrm, r2.astype(np.float32), rl2.astype(np.float32)


def plane_case(rng, n_ph=20000, n_hp=1500):
    """Photons on the plane z = 0.5 arriving mostly from above (+z), 20 % from below; hitpoints on
    the plane, most facing +z, some -z (they see the 20 %)."""
    xy = rng.uniform(0, 1, (n_ph, 2))
    pos = f4(np.column_stack([xy, np.full(n_ph, 0.5)]))
    pw = f4(rng.uniform(0.1, 2.0, (n_ph, 3)))
    d = random_unit(rng, n_ph)
    d[:, 2] = np.abs(d[:, 2]) + 0.05
    d[rng.uniform(size=n_ph) < 0.2, 2] *= -1
    dirs = f4(d / np.linalg.norm(d, axis=1, keepdims=True))
    used = np.ones(n_ph, bool)
    hxy = rng.uniform(0, 1, (n_hp, 2))
    hp = f4(np.column_stack([hxy, np.full(n_hp, 0.5)]))
    nz = np.where(rng.uniform(size=n_hp) < 0.8, 1.0, -1.0)
    nrm = f4(np.column_stack([np.zeros((n_hp, 2)), nz]), 1.0)
    r2 = (rng.uniform(0.02, 0.06, n_hp) ** 2).astype(np.float32)
    rl2 = (rng.uniform(0.03, 0.09, n_hp) ** 2).astype(np.float32)
    return pos, pw, dirs, used, hp, nrm, r2, rl2


PAIRS = [("biweight", "biweight"), ("box", "smoothstep"), ("epanechnikov", "triweight")]


def lap_members(used, slots, every):
    """The photons of every ``every``-th path, a path owning ``slots`` consecutive slots (photons.cl)."""
    path = np.arange(len(used)) // slots
    return used & in_laplacian_subset(path, every)


def _run(device, case, kname, lname, every=3, cells=None, table_size=None, slots=4):
    pos, pw, dirs, used, hp, nrm, r2, rl2 = case
    K, LK = KERNELS[kname], KERNELS[lname]
    n = len(pos)
    valid = nrm[:, 3] > 0
    in_lap = lap_members(used, slots, every)
    cell, lcell = cells or default_cells(r2, rl2, valid)
    ts = table_size or next_pow2(2 * n // slots)   # PassKernels: twice the photons per pass
    src = (device.to_device(pos), device.to_device(pw), device.to_device(dirs))
    origin = pos[used, :3].min(axis=0) if used.any() else np.zeros(3)   # the scene's minimum
    grid = make_grid(device, src, n, used, origin, cell, ts)
    lgrid = make_grid(device, src, n, in_lap, origin, lcell, ts)
    flux, lap = run_gather(device, grid, lgrid, float(every), hp, nrm, r2, rl2, K, LK)
    ref = oracle(pos, pw, dirs, used, in_lap, float(every), hp, nrm, r2, rl2, K, LK)
    return flux, lap, ref, grid, lgrid


@pytest.mark.parametrize("kname,lname", PAIRS)
def test_gather_cube(device, kname, lname):
    rng = np.random.default_rng(100 + PAIRS.index((kname, lname)))
    flux, lap, ref, grid, lgrid = _run(device, cube_case(rng), kname, lname)
    check(flux, lap, ref)


def test_gather_plane(device):
    rng = np.random.default_rng(7)
    case = plane_case(rng)
    flux, lap, ref, grid, lgrid = _run(device, case, "biweight", "biweight", every=1)
    check(flux, lap, ref)
    # the back-face rule matters here: hitpoints facing -z see only the ~20 % of photons from below
    down = case[5][:, 2] < 0
    per_down = ref["flux"][down, 3].sum() / down.sum()
    per_up = ref["flux"][~down, 3].sum() / (~down).sum()
    assert 0 < per_down < 0.4 * per_up


def test_gather_small_cells(device):
    """Cells much smaller than the radius: each hitpoint visits ~(2R/cell)^3 ~ 1000 cells."""
    rng = np.random.default_rng(8)
    case = cube_case(rng, n_ph=10000, n_hp=400, rmin=0.08, rmax=0.12)
    flux, lap, ref, grid, lgrid = _run(device, case, "smoothstep", "biweight", cells=(0.02, 0.025))
    check(flux, lap, ref)


def test_gather_hash_collisions(device):
    """A table of 64 buckets for ~1000 occupied cells: most buckets hold several cells, and a
    hitpoint's cells alias to the same bucket; nothing may be counted twice or picked up from
    another cell."""
    rng = np.random.default_rng(9)
    case = cube_case(rng, n_ph=8000, n_hp=400)
    flux, lap, ref, grid, lgrid = _run(device, case, "biweight", "triweight", every=2, cells=(0.1, 0.1),
                                       table_size=64)
    n_cells = len(np.unique(grid.cells[case[3], :3], axis=0))
    assert n_cells > 4 * 64
    check(flux, lap, ref)
    # small cells with a tiny table: the same bucket is visited many times per hitpoint
    flux2, lap2, ref2, _, _ = _run(device, case, "biweight", "triweight", every=2, cells=(0.03, 0.04),
                                   table_size=16)
    check(flux2, lap2, ref2)


def test_gather_tiny_table_takes_the_cell_path(device):
    """A table of 2 buckets, smaller than a row of the search box: the gather's row runs would wrap
    onto themselves, so it takes its exact cell-by-cell path (grid_cell recomputed per photon)."""
    rng = np.random.default_rng(13)
    case = cube_case(rng, n_ph=3000, n_hp=200)
    flux, lap, ref, grid, lgrid = _run(device, case, "biweight", "smoothstep", every=2, cells=(0.1, 0.12),
                                       table_size=2)
    check(flux, lap, ref)


def test_tiled_gather_equals_row_order(device):
    """PassKernels builds the gather with GATHER_TILE_W/H (work-items in 8 x 8 pixel tiles): every
    hitpoint's sums must be bit for bit those of the row-order kernel, on an image whose sides are
    not multiples of 8."""
    W, H = 37, 23
    rng = np.random.default_rng(14)
    pos, pw, dirs, used, hp, nrm, r2, rl2 = cube_case(rng, n_ph=8000, n_hp=W * H)
    flux, lap, ref, grid, lgrid = _run(device, (pos, pw, dirs, used, hp, nrm, r2, rl2), "biweight", "biweight")
    check(flux, lap, ref)
    defs = {**smoothing.defines(KERNELS["biweight"], KERNELS["biweight"]), "GATHER_TILE_W": W, "GATHER_TILE_H": H}
    k = device.kernel("gather.cl", "gather", defs)
    P = W * H
    fb, lb = device.empty(16 * P), device.empty(16 * P)
    items = -(-W // 8) * -(-H // 8) * 64
    device.launch(k, items, device.to_device(hp), device.to_device(nrm), device.to_device(r2), device.to_device(rl2),
                  *grid.args, *lgrid.args, np.float32(3.0), grid.mask, fb, lb, local=64)
    np.testing.assert_array_equal(device.read(fb, (P, 4), np.float32), flux.astype(np.float32))
    np.testing.assert_array_equal(device.read(lb, (P, 4), np.float32), lap.astype(np.float32))


def test_grid_build_layout(device):
    """PhotonGrid's bucket layout: bucket h holds exactly the member photons of key h, in slot order
    (stable sort), every key is grid_hash(grid_cell(p)) of numpy's float32
    floor((p - origin) / cell) with grid.h's row-contiguous hash (the cells of a row in consecutive
    buckets), and every sorted photon carries its cell's tag (grid_cell_tag)."""
    rng = np.random.default_rng(10)
    pos, pw, dirs, used, hp, nrm, r2, rl2 = cube_case(rng, n_ph=5000, n_hp=10)
    ts = 1024
    src = (device.to_device(pos), device.to_device(pw), device.to_device(dirs))
    g = make_grid(device, src, len(pos), used, pos[used, :3].min(axis=0), 0.07, ts)
    grid = g.params
    c = np.floor((pos[:, :3] - grid[:3]) / grid[3]).astype(np.int64)
    assert c.min() >= 1  # the origin is one cell below the minimum
    np.testing.assert_array_equal(g.cells[:, :3], c)
    h = (((c[:, 1] * 73856093) ^ (c[:, 2] * 19349663)) + c[:, 0]) & (ts - 1)
    np.testing.assert_array_equal(g.keys[used], h[used].astype(np.uint32))
    assert g.stored == used.sum()
    got = g.read()
    start = got["cell_start"]
    assert start[0] == 0 and start[-1] == used.sum() and np.all(np.diff(start.astype(np.int64)) >= 0)
    tag = (c[:, 0] & 0x7FF) | ((c[:, 1] & 0x3FF) << 11) | ((c[:, 2] & 0x7FF) << 21)
    for b in range(ts):
        want = np.flatnonzero(used & (h == b))
        np.testing.assert_array_equal(got["pos"][start[b]:start[b + 1]], pos[want, :3])
        np.testing.assert_array_equal(got["pow"][start[b]:start[b + 1]], pw[want, :3])
        np.testing.assert_array_equal(got["dir"][start[b]:start[b + 1]], dirs[want, :3])
        np.testing.assert_array_equal(got["tag"][start[b]:start[b + 1]], tag[want].astype(np.uint32))
    # the float4 view of the flux (PhotonGrid.pow) has the same rows
    rows = device.read(g.pow, (len(pos), 4), np.float32)[: g.stored]
    np.testing.assert_array_equal(rows[:, :3], got["pow"])
    assert np.all(rows[:, 3] == 0)


def test_invalid_hitpoints_return_zero(device):
    rng = np.random.default_rng(11)
    pos, pw, dirs, used, hp, nrm, r2, rl2 = cube_case(rng, n_ph=5000, n_hp=300)
    nrm[::3, 3] = 0.0
    flux, lap, ref, grid, lgrid = _run(device, (pos, pw, dirs, used, hp, nrm, r2, rl2), "biweight", "biweight",
                                       every=1)
    inval = nrm[:, 3] == 0
    assert np.all(flux[inval] == 0) and np.all(lap[inval] == 0)
    check(flux, lap, ref)
    # the same hitpoints, valid, do see photons (so the zeros above are the flag's doing)
    nrm[:, 3] = 1.0
    ref_all = oracle(pos, pw, dirs, used, used, 1.0, hp, nrm, r2, rl2, KERNELS["biweight"], KERNELS["biweight"])
    assert ref_all["flux"][inval, 3].sum() > 100


def test_no_photons(device):
    """An empty photon map (every slot empty): zeros everywhere, no out-of-bounds reads."""
    rng = np.random.default_rng(12)
    case = list(cube_case(rng, n_ph=100, n_hp=50))
    case[3][:] = False
    flux, lap, ref, grid, lgrid = _run(device, tuple(case), "biweight", "biweight")
    assert grid.stored == 0 and lgrid.stored == 0
    assert np.all(flux == 0) and np.all(lap == 0)


def test_gather_adaptive_radius_scales(device):
    """The adaptive radius (ppm_cl/adaptive.py): per-hitpoint radii s R with s from 1/4 to 2
    (log-uniform) while the cells stay sized from the mean radius, as PassKernels.set_grid does: a
    hitpoint at 2 R visits more cells, one at R/4 fewer; the sums must be the oracle's exactly."""
    rng = np.random.default_rng(16)
    pos, pw, dirs, used, hp, nrm, r2, rl2 = cube_case(rng, n_ph=15000, n_hp=1000, rmin=0.06, rmax=0.06)
    s = np.exp(rng.uniform(np.log(0.25), np.log(2.0), len(r2)))
    case = (pos, pw, dirs, used, hp, nrm, (r2 * s * s).astype(np.float32), rl2)
    flux, lap, ref, grid, lgrid = _run(device, case, "biweight", "biweight")
    check(flux, lap, ref)


@pytest.mark.parametrize("devices", [1, 2])
def test_rekeyed_pilot_equals_a_traced_one(device, devices):
    """PassKernels.photons(reuse=True) re-keys the pass in the buffers (rekey_photons) instead of
    tracing it again: the keys, both grids and the pilot's radius are the same bits as a trace for
    the new placement gives, also with the pass split over two devices (offsets, Laplacian
    columns). A rekey that used another cell size, skipped the Laplacian keys or miscounted the
    stored slots fails here; so does one that re-keyed a pass that is not in the buffers."""
    from ppm_cl.render import Renderer
    scene = Path(__file__).resolve().parent.parent / "scenes" / "cornell-caustics.toml"
    r = Renderer(scene, None, [device] * devices, resolution=(32, 24), photons_per_pass=20001, seed=3)
    g, o = r.group, r.options
    eye = g.eye(o.seed, 0, jitter=False)
    for r2 in (1e-3, 4e-2):                             # two placements, neither the one traced with
        g.photons(o.seed, 0)                             # traced with the previous placement
        disc = np.full(r.width * r.height, r2)
        g.place_grids(disc, 9.0 * disc, eye.valid)       # the Laplacian grid's cells differ
        g.photons(o.seed, 0, reuse=True)
        rekeyed = [(k.read_photons()["key"], k.grid.read(), k.lgrid.read()) for k in g.kernels]
        assert all(k._traced is not None for k in g.kernels)
        for k in g.kernels:
            k._traced = None
        g.photons(o.seed, 0, reuse=True)                 # not in the buffers (forgotten): traced
        for k, (keys, grid, lgrid) in zip(g.kernels, rekeyed):
            n = k.grid.read_count()
            now = k.read_photons()["key"]                # in (path, k) order: the pool entries differ
            assert n > 0 and np.array_equal(keys, now)
            for a, b in ((grid, k.grid.read()), (lgrid, k.lgrid.read())):
                for name in a:
                    assert np.array_equal(a[name], b[name]), name
    g.photons(o.seed, 0)
    want = [k.grid.read() for k in g.kernels]
    g.photons(o.seed, 1)                                 # another pass in the buffers: reuse must trace
    g.photons(o.seed, 0, reuse=True)
    for k, w in zip(g.kernels, want):
        assert all(np.array_equal(w[name], v) for name, v in k.grid.read().items())
    radius = r.default_radius()
    real = type(g.kernels[0]).photons
    try:
        type(g.kernels[0]).photons = lambda self, seed, j, n=None, off=0, total=None, learn=None, reuse=False: \
            real(self, seed, j, n, off, total, learn, False)
        assert r.default_radius() == radius
    finally:
        type(g.kernels[0]).photons = real


def test_the_image_gather_skips_only_the_two_radius_sum(device):
    """The image's gather is built with GATHER_NO_LAP_K (only the sensors read lap.w, the radiance
    kernel at the Laplacian radius): its flux, count and Laplacian are bit for bit those of the full
    kernel, and lap.w is 0."""
    import pyopencl as cl

    from ppm_cl.render import Renderer
    r = Renderer("scenes/cornell-caustics.toml", device=device, resolution=(40, 30), photons_per_pass=20_000, seed=3)
    r.step()
    pk, o = r.pass_kernels, r.options
    j = r.state.passes + 1
    eye = r.group.eye(o.seed, j, jitter=True)
    r2, rl2 = r.progressive.radii()
    r.group.place_grids(r2, rl2, eye.valid)
    r.group.photons(o.seed, j)
    image = r.group.gather(r2, rl2)
    full = device.kernel("gather.cl", "gather", {**smoothing.defines(pk.radiance_kernel, pk.laplacian_kernel),
                                                 "GATHER_TILE_W": pk.width, "GATHER_TILE_H": pk.height})
    cl.enqueue_copy(device.queue, pk.r2_buf, np.ascontiguousarray(r2, np.float32))
    cl.enqueue_copy(device.queue, pk.rl2_buf, np.ascontiguousarray(rl2, np.float32))
    device.launch(full, pk.gather_items, pk.hp_pos, pk.hp_nrm, pk.r2_buf, pk.rl2_buf, *pk.grid.args, *pk.lgrid.args,
                  np.float32(pk.laplacian_every), pk.mask, pk.out_flux, pk.out_lap, local=64)
    flux = device.read(pk.out_flux, (pk.n_pixels, 4), np.float32)
    lap = device.read(pk.out_lap, (pk.n_pixels, 4), np.float32)
    assert image.count.sum() > 1000 and lap[:, 3].any()
    assert np.array_equal(image.flux, flux[:, :3]) and np.array_equal(image.count, flux[:, 3])
    assert np.array_equal(image.lap, lap[:, :3]) and not image.lap_k.any()
