"""The host BVH builder: layout, coverage, bounds, quality and degenerate inputs."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from ppm_cl.scene.bvh import STACK_SIZE, BVH, build_bvh, prim_bounds


def soup(n_tris, n_sph, seed=0, clustered=False):
    """Random triangles and spheres; ``clustered`` puts most of them in a few dense blobs."""
    rng = np.random.default_rng(seed)
    if clustered:
        centres = rng.uniform(0, 10, (6, 3))
        k = rng.integers(0, 6, n_tris)
        c = centres[k] + rng.normal(size=(n_tris, 3)) * rng.choice([0.05, 0.3, 3.0], n_tris, p=[0.6, 0.3, 0.1])[:, None]
    else:
        c = rng.uniform(0, 10, (n_tris, 3))
    tv = (c[:, None] + rng.normal(size=(n_tris, 3, 3)) * 0.05).astype(np.float32)
    sp = np.concatenate([rng.uniform(0, 10, (n_sph, 3)), rng.uniform(0.01, 0.3, (n_sph, 1))], 1).astype(np.float32)
    return tv, sp


def leaf_prims(bvh: BVH):
    li, first, count = bvh.leaves()
    return li, [bvh.prims[f:f + c] for f, c in zip(first, count)]


def test_layout_coverage_and_bounds():
    tv, sp = soup(5000, 300, seed=1)
    bvh = build_bvh(tv, sp)
    bvh.validate(tv, sp)                       # the full structural check
    assert bvh.nodes.dtype == np.float32 and bvh.nodes.shape[1:] == (2, 4)
    assert bvh.prims.dtype == np.int32
    # every primitive in exactly one leaf, leaves of at most 4
    li, prims = leaf_prims(bvh)
    allp = np.concatenate(prims)
    assert len(allp) == len(tv) + len(sp) and len(np.unique(allp)) == len(allp)
    assert max(len(p) for p in prims) <= 4
    # node boxes contain every prim below them (checked independently of validate())
    lo, hi = prim_bounds(tv, sp)
    count, index = bvh.count, bvh.index

    def below(i):
        if count[i] > 0:
            return bvh.prims[index[i]: index[i] + count[i]]
        return np.concatenate([below(i + 1), below(index[i])])

    for i in range(0, bvh.n_nodes, 37):
        p = below(i)
        assert np.all(lo[p] >= bvh.bmin[i]) and np.all(hi[p] <= bvh.bmax[i])
        # and the box is tight: it is exactly the union of their boxes
        assert np.array_equal(lo[p].min(0), bvh.bmin[i]) and np.array_equal(hi[p].max(0), bvh.bmax[i])
        if count[i] == 0:
            for c in (i + 1, index[i]):
                assert np.all(bvh.bmin[c] >= bvh.bmin[i]) and np.all(bvh.bmax[c] <= bvh.bmax[i])


def test_validate_catches_broken_trees():
    tv, sp = soup(500, 20, seed=2)
    bvh = build_bvh(tv, sp)
    bad = BVH(bvh.nodes.copy(), bvh.prims.copy(), bvh.n_tris, bvh.n_spheres)
    bad.prims[0] = bad.prims[5]                    # a prim twice, another never
    with pytest.raises(AssertionError):
        bad.validate()
    shrunk = BVH(bvh.nodes.copy(), bvh.prims, bvh.n_tris, bvh.n_spheres)
    leaf = np.nonzero(shrunk.is_leaf)[0][3]
    shrunk.nodes[leaf, 1, :3] = shrunk.nodes[leaf, 0, :3]   # leaf box no longer holds its prims
    with pytest.raises(AssertionError):
        shrunk.validate(tv, sp)


def median_split_cost(tv, sp, max_leaf=4):
    """SAH cost of an object-median-split tree over the same boxes (a simple reference)."""
    lo, hi = prim_bounds(tv, sp)
    cen = 0.5 * (lo + hi)

    def area(a, b):
        e = np.maximum(b.astype(np.float64) - a, 0)
        return e[0] * e[1] + e[1] * e[2] + e[2] * e[0]

    root = area(lo.min(0), hi.max(0))
    cost = 0.0
    stack = [np.arange(len(lo))]
    while stack:
        idx = stack.pop()
        a = area(lo[idx].min(0), hi[idx].max(0))
        if len(idx) <= max_leaf:
            cost += a * len(idx)
            continue
        cost += a
        c = cen[idx]
        axis = np.argmax(c.max(0) - c.min(0))
        o = idx[np.argsort(c[:, axis], kind="stable")]
        stack += [o[: len(o) // 2], o[len(o) // 2:]]
    return cost / root


@pytest.mark.parametrize("clustered", [False, True])
def test_sah_beats_median_split(clustered):
    tv, sp = soup(20000, 500, seed=3, clustered=clustered)
    bvh = build_bvh(tv, sp)
    ours, median = bvh.sah_cost(), median_split_cost(tv, sp)
    assert ours < median, (ours, median)
    if clustered:
        assert ours < 0.9 * median, (ours, median)


def test_mesh_quality_and_more_bins():
    tv = trimesh.creation.icosphere(5).triangles.astype(np.float32)
    b16 = build_bvh(tv, None)
    b4 = build_bvh(tv, None, bins=4)
    b16.validate(tv)
    b4.validate(tv)
    assert b16.sah_cost() <= b4.sah_cost() * 1.02
    assert b16.sah_cost() < median_split_cost(tv, None)


def test_empty_scene():
    for bvh in (build_bvh(None, None), build_bvh(np.zeros((0, 3, 3)), np.zeros((0, 4)))):
        bvh.validate()
        assert bvh.n_nodes == 1 and len(bvh.prims) == 0 and bvh.count[0] == 0
        assert np.all(bvh.bmin[0] > bvh.bmax[0])          # an inverted box: every ray misses it


def test_single_primitive():
    tv = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], np.float32)
    bvh = build_bvh(tv, None)
    bvh.validate(tv)
    assert bvh.n_nodes == 1 and bvh.count[0] == 1 and bvh.index[0] == 0 and list(bvh.prims) == [0]
    assert np.array_equal(bvh.bmin[0], [0, 0, 0]) and np.array_equal(bvh.bmax[0], [1, 1, 0])
    sp = np.array([[1, 2, 3, 0.5]], np.float32)
    bvh = build_bvh(None, sp)
    bvh.validate(None, sp)
    assert bvh.n_tris == 0 and bvh.n_spheres == 1 and list(bvh.prims) == [0]
    assert np.all(bvh.bmin[0] <= [0.5, 1.5, 2.5]) and np.all(bvh.bmax[0] >= [1.5, 2.5, 3.5])


def test_only_spheres_and_global_ids():
    _, sp = soup(0, 3000, seed=4)
    bvh = build_bvh(None, sp)
    bvh.validate(None, sp)
    assert sorted(bvh.prims) == list(range(3000))
    tv, sp = soup(100, 50, seed=5)
    bvh = build_bvh(tv, sp)
    lo, _ = prim_bounds(tv, sp)
    assert np.allclose(lo[100:], sp[:, :3] - sp[:, 3:], atol=1e-5)   # spheres after triangles
    assert sorted(bvh.prims) == list(range(150))


def test_degenerate_inputs_stay_shallow():
    # all primitives identical: centroids coincide, SAH cannot split, ranges are halved
    tv = np.tile(np.float32([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]]), (5000, 1, 1))
    bvh = build_bvh(tv, None)
    bvh.validate(tv)
    assert bvh.depth <= 12
    # exponentially spaced primitives: SAH would peel one at a time; the depth stays bounded
    x = np.float32(1.5) ** np.arange(200, dtype=np.float32) * 1e-20
    tv = np.stack([np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)] * 3, 1)
    tv[:, 1, 1] = x
    tv[:, 2, 2] = x
    bvh = build_bvh(tv.astype(np.float32), None, max_leaf=1)
    bvh.validate(tv)
    assert bvh.depth < STACK_SIZE
    # below median_depth levels the object median takes over: depth <= median_depth + log2(n)
    shallow = build_bvh(tv.astype(np.float32), None, max_leaf=1, median_depth=3)
    shallow.validate(tv)
    assert bvh.depth > 11 and shallow.depth <= 3 + int(np.ceil(np.log2(len(tv))))
    # zero-area triangles and zero-radius spheres are fine too
    tv = np.repeat(np.random.default_rng(0).uniform(0, 1, (300, 1, 3)), 3, axis=1).astype(np.float32)
    sp = np.float32([[0.5, 0.5, 0.5, 0.0]] * 10)
    build_bvh(tv, sp).validate(tv, sp)
    # non-finite input is refused, naming the primitive
    tv[7, 1, 2] = np.nan
    with pytest.raises(ValueError, match=r"\[7\]"):
        build_bvh(tv, sp)


def test_build_100k_quickly():
    tv, _ = soup(100_000, 0, seed=6)
    bvh = build_bvh(tv, None)
    assert bvh.build_time < 15.0
    assert bvh.depth < STACK_SIZE
    assert (bvh.count[bvh.is_leaf] <= 4).all()


def test_progress_callback_and_log(caplog, capsys):
    import logging
    tv, sp = soup(3000, 5, seed=8)
    messages = []
    bvh = build_bvh(tv, sp, progress=messages.append)
    assert messages[0] == "building BVH over 3,005 primitives (3,000 triangles, 5 spheres)"
    assert messages[-1].startswith(f"built BVH: {bvh.n_nodes:,} nodes, depth {bvh.depth}, in ")
    assert messages[-1].endswith(" s")
    with caplog.at_level(logging.INFO, logger="ppm_cl.scene"):
        build_bvh(tv, sp)
    assert "building BVH over 3,005 primitives" in caplog.text
    build_bvh(tv, sp)                                  # default: silent
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
