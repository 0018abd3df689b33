"""Bounding volume hierarchy over triangles and spheres, built on the host in numpy.

The builder is a binned SAH builder (Wald 2007, "On fast construction of SAH-based bounding
volume hierarchies") that works one tree *level* at a time: every node of a level is binned
in the same vectorized numpy pass, so the cost is a few dozen array operations per level
rather than per node, and nothing recurses. The primitives of a node always occupy one
contiguous range of the ordering array; splitting a node partitions that range in place
(stable, by a prefix sum), so the final ordering is the leaf primitive list.

Flattened layout (what ``cl/intersect.h`` reads), depth-first, root at index 0:

``nodes`` float32 (N, 2, 4)
    ``[bmin.x, bmin.y, bmin.z, I0]``, ``[bmax.x, bmax.y, bmax.z, I1]`` where ``I0``/``I1`` are
    int32 stored bit for bit (``nodes.view(np.int32)``). ``I1`` is the leaf's primitive count,
    0 for an interior node. An interior node's left child is the next node (``i + 1``) and
    ``I0`` is its right child; a leaf's ``I0`` is its first index into ``prims``.
``prims`` int32 (P,)
    Global primitive ids in leaf order: triangles ``[0, T)``, then spheres ``[T, T + S)``.

An empty scene is one node with an inverted (empty) box, which every ray misses.

Interior nodes are split until a node holds at most ``max_leaf`` primitives. A node whose
centroids all coincide is split in the middle of its range. Below ``median_depth`` levels,
nodes are split at the object median along their widest centroid axis, which bounds the depth
(and so the traversal stack) at ``median_depth + log2(P)``.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

#: Traversal stack size in ``cl/intersect.h``; the builder keeps the tree shallower than this.
STACK_SIZE = 64


@dataclass
class BVH:
    """A flattened BVH: see the module docstring for the layout."""

    nodes: np.ndarray        # (N, 2, 4) float32
    prims: np.ndarray        # (P,) int32
    n_tris: int
    n_spheres: int
    build_time: float = 0.0  # seconds
    depth: int = 0           # levels below the root of the deepest leaf

    # --- views of the packed fields -----------------------------------------------
    @property
    def n_nodes(self) -> int:
        return int(len(self.nodes))

    @property
    def bmin(self) -> np.ndarray:
        return self.nodes[:, 0, :3]

    @property
    def bmax(self) -> np.ndarray:
        return self.nodes[:, 1, :3]

    @property
    def index(self) -> np.ndarray:
        """Right child (interior) or first prim (leaf), int32."""
        return self.nodes.view(np.int32)[:, 0, 3]

    @property
    def count(self) -> np.ndarray:
        """Primitive count, 0 for interior nodes, int32."""
        return self.nodes.view(np.int32)[:, 1, 3]

    @property
    def is_leaf(self) -> np.ndarray:
        return self.count > 0

    @property
    def empty(self) -> bool:
        return len(self.prims) == 0

    # --- quality and checks ---------------------------------------------------------
    def sah_cost(self, c_trav: float = 1.0, c_isect: float = 1.0) -> float:
        """Expected cost of a random ray that hits the root box (surface area heuristic)."""
        if self.empty:
            return 0.0
        ext = np.maximum(self.bmax.astype(np.float64) - self.bmin, 0.0)
        area = ext[:, 0] * ext[:, 1] + ext[:, 1] * ext[:, 2] + ext[:, 2] * ext[:, 0]
        root = max(area[0], 1e-300)
        leaf = self.is_leaf
        return float((c_trav * area[~leaf].sum() + c_isect * (area[leaf] * self.count[leaf]).sum()) / root)

    def leaves(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(node index, first, count) of every leaf."""
        li = np.nonzero(self.is_leaf)[0]
        return li, self.index[li], self.count[li]

    def validate(self, tri_verts=None, spheres=None) -> None:
        """Raise ``AssertionError`` unless the tree is well formed.

        Checks: the depth-first layout (left child ``i + 1``, every node reached once), every
        primitive in exactly one leaf, leaf ranges tiling ``prims``, and, given the geometry,
        that each node box contains its primitives and lies inside its parent's box.
        """
        n = self.n_nodes
        assert self.nodes.dtype == np.float32 and self.nodes.shape == (n, 2, 4)
        assert self.prims.dtype == np.int32
        P = self.n_tris + self.n_spheres
        assert len(self.prims) == P
        if P == 0:
            assert n == 1 and np.all(self.bmin[0] > self.bmax[0])
            return
        assert np.array_equal(np.sort(self.prims), np.arange(P)), "each prim in exactly one leaf"
        idx, cnt = self.index, self.count
        assert np.all(cnt >= 0)
        # walk the tree: parents, subtree ranges
        parent = np.full(n, -2, np.int64)
        parent[0] = -1
        stack, visited, depth = [(0, 0)], 0, np.zeros(n, np.int64)
        covered = np.zeros(P, np.int64)
        while stack:
            i, d = stack.pop()
            visited += 1
            depth[i] = d
            if cnt[i] > 0:
                covered[idx[i]: idx[i] + cnt[i]] += 1
                continue
            left, right = i + 1, int(idx[i])
            assert left < n and left < right < n, f"node {i}: children {left}, {right}"
            for c in (left, right):
                assert parent[c] == -2, f"node {c} reached twice"
                parent[c] = i
                stack.append((c, d + 1))
        assert visited == n, "unreachable nodes"
        assert np.all(covered == 1), "leaf ranges must tile prims"
        assert depth.max() < STACK_SIZE, "tree deeper than the traversal stack"
        inner = parent >= 0
        assert np.all(self.bmin[inner] >= self.bmin[parent[inner]]), "child box outside parent"
        assert np.all(self.bmax[inner] <= self.bmax[parent[inner]]), "child box outside parent"
        if tri_verts is not None or spheres is not None:
            lo, hi = prim_bounds(tri_verts, spheres)
            li, first, count = self.leaves()
            leaf_of = np.repeat(li, count)
            order = np.concatenate([np.arange(f, f + c) for f, c in zip(first, count)])
            p = self.prims[order]
            assert np.all(lo[p] >= self.bmin[leaf_of]) and np.all(hi[p] <= self.bmax[leaf_of]), \
                "leaf box must contain its prims"


def prim_bounds(tri_verts, spheres) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) float32 (P, 3) boxes of every primitive in global id order.

    Sphere boxes are rounded outward by a few ulps so that float32 sphere hits near the
    silhouette still lie inside them.
    """
    tv = np.zeros((0, 3, 3), np.float32) if tri_verts is None else np.asarray(tri_verts, np.float32).reshape(-1, 3, 3)
    sp = np.zeros((0, 4), np.float32) if spheres is None else np.asarray(spheres, np.float32).reshape(-1, 4)
    lo = [tv.min(axis=1)]
    hi = [tv.max(axis=1)]
    if len(sp):
        c, r = sp[:, :3].astype(np.float64), np.abs(sp[:, 3:4]).astype(np.float64)
        pad = 4e-7 * (np.abs(c) + r) + 1e-30
        lo.append((c - r - pad).astype(np.float32))
        hi.append((c + r + pad).astype(np.float32))
    return np.concatenate(lo), np.concatenate(hi)


def _ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + c)`` for every (s, c), vectorized."""
    total = int(counts.sum())
    offs = np.cumsum(counts) - counts
    return np.arange(total, dtype=np.int64) + np.repeat(starts - offs, counts)


def _area(ex, ey, ez):
    """Half surface area from box extents (negative extents, empty boxes, count as 0)."""
    ex, ey, ez = (np.maximum(e, np.float32(0)) for e in (ex, ey, ez))
    return ex * (ey + ez) + ey * ez


def _sweeps(a, op):
    """Prefix and suffix ``op``-scans of (3, bins, S) tables along bins: the (3, bins - 1, S)
    union of bins [0, k] and of bins [k + 1, bins) (one vectorized step per bin; numpy's
    ``accumulate`` along a middle axis is much slower)."""
    nb = a.shape[1]
    pre = np.empty((3, nb - 1) + a.shape[2:], a.dtype)
    suf = np.empty_like(pre)
    pre[:, 0] = a[:, 0]
    for k in range(1, nb - 1):
        op(pre[:, k - 1], a[:, k], out=pre[:, k])
    suf[:, nb - 2] = a[:, nb - 1]
    for k in range(nb - 3, -1, -1):
        op(suf[:, k + 1], a[:, k + 1], out=suf[:, k])
    return pre, suf


def _sah_split(pc, plo, phi, seg, offs, counts, bins):
    """Best binned-SAH split of every segment.

    ``pc``/``plo``/``phi``: centroids and boxes of the segments' prims, segment after segment;
    ``seg``: segment of each prim; ``offs``/``counts``: where each segment starts and its size.
    Returns ``(left, ok)``: the side of each prim, and per segment whether a split was found
    (False where all centroids coincide).
    """
    S = len(counts)
    cmin = np.minimum.reduceat(pc, offs, axis=0)
    cmax = np.maximum.reduceat(pc, offs, axis=0)
    ext = cmax - cmin
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(ext > 0, np.float32(bins) / ext, np.float32(0)).astype(np.float32)
    b = ((pc - cmin[seg]) * scale[seg]).astype(np.int32)
    np.clip(b, 0, bins - 1, out=b)

    best_cost = np.full(S, np.inf, np.float32)
    best_axis = np.zeros(S, np.int64)
    best_bin = np.zeros(S, np.int64)
    nk = S * bins
    fcounts = counts.astype(np.float32)
    for a in range(3):
        key = b[:, a].astype(np.int64) * S + seg        # bin-major: (bins, S) tables
        cnt = np.bincount(key, minlength=nk).reshape(bins, S)
        lo = np.full((3, nk), np.inf, np.float32)
        hi = np.full((3, nk), -np.inf, np.float32)
        for c in range(3):
            np.minimum.at(lo[c], key, plo[:, c])
            np.maximum.at(hi[c], key, phi[:, c])
        lo = lo.reshape(3, bins, S)
        hi = hi.reshape(3, bins, S)
        # left side of split k: bins [0, k]; right side: bins [k + 1, bins)
        l_lo, r_lo = _sweeps(lo, np.minimum)
        l_hi, r_hi = _sweeps(hi, np.maximum)
        l_n = np.cumsum(cnt, axis=0)[:-1].astype(np.float32)
        r_n = fcounts - l_n
        le, re = l_hi - l_lo, r_hi - r_lo
        with np.errstate(invalid="ignore"):
            cost = l_n * _area(*le) + r_n * _area(*re)
        cost[(l_n == 0) | (r_n == 0)] = np.inf
        cost[:, ext[:, a] <= 0] = np.inf
        k = np.argmin(cost, axis=0)
        c = cost[k, np.arange(S)]
        better = c < best_cost
        best_cost[better] = c[better]
        best_axis[better] = a
        best_bin[better] = k[better]
    ok = np.isfinite(best_cost)
    left = b[np.arange(len(seg)), best_axis[seg]] <= best_bin[seg]
    return left, ok


def _median_split(pc, seg, offs, counts, sel):
    """Object-median split along the widest centroid axis of the segments in ``sel``."""
    width = np.maximum.reduceat(pc, offs, axis=0) - np.minimum.reduceat(pc, offs, axis=0)
    axis = np.argmax(width, axis=1)
    val = pc[np.arange(len(seg)), axis[seg]]
    srt = np.lexsort((val, seg))            # by segment, then by centroid along its axis
    rank = np.empty(len(seg), np.int64)
    rank[srt] = np.arange(len(seg)) - offs[seg[srt]]
    return sel[seg] & (rank < (counts // 2)[seg])


def build_bvh(tri_verts, spheres=None, *, bins: int = 16, max_leaf: int = 4,
              median_depth: int = 32, progress=None) -> BVH:
    """Build a BVH over ``tri_verts`` (T, 3, 3) and ``spheres`` (S, 4) (either may be empty/None).

    ``bins``: SAH bins per axis (levels whose nodes average fewer than ``bins / 2`` prims use
    fewer); ``max_leaf``: the most prims in a leaf; ``median_depth``: the level below which nodes
    are split at the object median (bounds the depth). Centroids are those of the prim boxes.
    ``progress``: ``None`` or a callable taking one string, called when the build starts
    (``"building BVH over P primitives (T triangles, S spheres)"``) and ends (``"built BVH: N
    nodes, depth D, in T s"``); the same lines go to the logger ``ppm_cl.scene.bvh`` at INFO.
    """
    t0 = time.perf_counter()
    lo, hi = prim_bounds(tri_verts, spheres)
    n_tris = 0 if tri_verts is None else int(np.asarray(tri_verts).reshape(-1, 3, 3).shape[0])
    n_sph = len(lo) - n_tris
    P = len(lo)
    _report(progress, f"building BVH over {P:,} primitives ({n_tris:,} triangle{'s' * (n_tris != 1)}, "
                      f"{n_sph:,} sphere{'s' * (n_sph != 1)})")
    bvh = _build(lo, hi, n_tris, n_sph, bins, max_leaf, median_depth, t0)
    _report(progress, f"built BVH: {bvh.n_nodes:,} nodes, depth {bvh.depth}, in {bvh.build_time:.2f} s")
    return bvh


def _report(progress, message: str) -> None:
    log.info(message)
    if progress is not None:
        progress(message)


def _build(lo, hi, n_tris: int, n_sph: int, bins: int, max_leaf: int, median_depth: int, t0: float) -> BVH:
    P = len(lo)
    if P == 0:
        nodes = np.zeros((1, 2, 4), np.float32)
        nodes[0, 0, :3] = np.inf
        nodes[0, 1, :3] = -np.inf
        return BVH(nodes, np.zeros(0, np.int32), n_tris, n_sph, time.perf_counter() - t0, 0)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        bad = np.nonzero(~(np.isfinite(lo).all(1) & np.isfinite(hi).all(1)))[0]
        raise ValueError(f"non-finite geometry: {len(bad)} primitives (first global ids {bad[:5].tolist()})")
    max_leaf = max(1, int(max_leaf))
    cen = (0.5 * (lo + hi)).astype(np.float32)
    order = np.arange(P, dtype=np.int64)

    # Nodes in breadth-first creation order, one block of arrays per level.
    lv_start, lv_count, lv_lo, lv_hi, lv_left = [], [], [], [], []
    starts = np.zeros(1, np.int64)
    counts = np.full(1, P, np.int64)
    next_id = 1       # breadth-first id of the next node to be created
    depth = 0
    while len(starts):
        pos = _ranges(starts, counts)
        p = order[pos]
        plo, phi = lo[p], hi[p]
        offs = np.cumsum(counts) - counts
        lv_start.append(starts)
        lv_count.append(counts)
        lv_lo.append(np.minimum.reduceat(plo, offs, axis=0))
        lv_hi.append(np.maximum.reduceat(phi, offs, axis=0))
        left_id = np.full(len(starts), -1, np.int64)
        lv_left.append(left_id)

        split = counts > max_leaf
        if not split.any():
            break
        # the prims of the segments being split, segment after segment
        sidx = np.nonzero(split)[0]
        keep = np.repeat(split, counts)
        p, plo, phi = p[keep], plo[keep], phi[keep]
        s_starts, s_counts = starts[sidx], counts[sidx]
        s_offs = np.cumsum(s_counts) - s_counts
        S = len(sidx)
        seg = np.repeat(np.arange(S), s_counts)
        pc = cen[p]
        if depth < median_depth:
            # deep levels hold many small nodes: fewer bins there (no more than ~2 per prim)
            lv_bins = int(min(bins, max(4, 2 * -(-len(seg) // S))))
            left, ok = _sah_split(pc, plo, phi, seg, s_offs, s_counts, lv_bins)
        else:
            left, ok = np.zeros(len(seg), bool), np.zeros(S, bool)
        # segments SAH could not split: median (deep levels) or middle of the range (coincident centroids)
        bad = ~ok
        if bad.any():
            widths = np.maximum.reduceat(pc, s_offs, axis=0) - np.minimum.reduceat(pc, s_offs, axis=0)
            spread = bad & (widths.max(axis=1) > 0)
            if spread.any():
                med = _median_split(pc, seg, s_offs, s_counts, spread)
                m = spread[seg]
                left[m] = med[m]
            flat = bad & ~spread
            if flat.any():
                local = np.arange(len(seg)) - s_offs[seg]
                m = flat[seg]
                left[m] = local[m] < (s_counts[seg][m] // 2)
        # stable in-place partition of each segment: left prims first
        L = left.astype(np.int64)
        excl = np.cumsum(L) - L
        rank_l = excl - excl[s_offs][seg]
        n_left = np.add.reduceat(L, s_offs)
        local = np.arange(len(seg)) - s_offs[seg]
        new_local = np.where(left, rank_l, n_left[seg] + (local - rank_l))
        order[s_starts[seg] + new_local] = p

        # children: (left, right) pairs, consecutive breadth-first ids
        left_id[sidx] = next_id + 2 * np.arange(S)
        next_id += 2 * S
        starts = np.stack([s_starts, s_starts + n_left], axis=1).ravel()
        counts = np.stack([n_left, s_counts - n_left], axis=1).ravel()
        depth += 1

    start = np.concatenate(lv_start)
    count = np.concatenate(lv_count)
    blo = np.concatenate(lv_lo)
    bhi = np.concatenate(lv_hi)
    left = np.concatenate(lv_left)
    n = len(start)
    assert n == next_id

    # subtree sizes bottom-up, then depth-first indices top-down (left child = parent + 1)
    bounds = np.cumsum([0] + [len(s) for s in lv_start])
    size = np.ones(n, np.int64)
    for l in range(len(lv_start) - 1, -1, -1):
        ids = np.arange(bounds[l], bounds[l + 1])
        inner = ids[left[ids] >= 0]
        size[inner] = 1 + size[left[inner]] + size[left[inner] + 1]
    dfs = np.zeros(n, np.int64)
    for l in range(len(lv_start)):
        ids = np.arange(bounds[l], bounds[l + 1])
        inner = ids[left[ids] >= 0]
        dfs[left[inner]] = dfs[inner] + 1
        dfs[left[inner] + 1] = dfs[inner] + 1 + size[left[inner]]

    nodes = np.zeros((n, 2, 4), np.float32)
    ints = nodes.view(np.int32)
    nodes[dfs, 0, :3] = blo
    nodes[dfs, 1, :3] = bhi
    is_leaf = left < 0
    right = dfs[np.clip(left + 1, 0, n - 1)]
    ints[dfs, 0, 3] = np.where(is_leaf, start, right).astype(np.int32)
    ints[dfs, 1, 3] = np.where(is_leaf, count, 0).astype(np.int32)
    return BVH(nodes, order.astype(np.int32), n_tris, n_sph, time.perf_counter() - t0, len(lv_start) - 1)
