"""Device copies of a scene: BVH, geometry, materials and emitters as OpenCL buffers.

:class:`DeviceScene` is what every pass binds: ``scene_args`` is the argument tuple in the order
of ``SCENE_PARAMS`` in ``cl/intersect.h`` (``n_tris, bvh_nodes, bvh_prims, tri_verts, spheres,
tri_nrm``);
the material and emitter tables ride along as attributes. Layouts:

* ``bvh_nodes``: ``BVH.nodes`` (N, 2, 4) float32, see :mod:`ppm_cl.scene.bvh`;
* ``bvh_prims``: ``BVH.prims`` int32;
* ``tri_verts``: (T, 3, 4) float32, v0 v1 v2; v0's w holds the bits of an int32 ``j + 1`` when
  triangle has shading normals in row ``j`` of ``tri_nrm``, else 0 (flat, the bits of 0.0f:
  a scene without shading normals has exactly the buffer it had before they existed); v1, v2: w = 0;
* ``tri_nrm``: (K, 3, 4) float32, the unit corner normals n0 n1 n2 (w = 0) of the K triangles with
  shading normals (``Scene.tri_normals``' non-zero rows, in triangle order);
* ``spheres``: (S, 4) float32 centre, radius;
* ``materials`` (M,) :data:`ppm_cl.layouts.MATERIAL` structs (``Scene.material_table``; the
  kernels' ``Material`` is generated from that dtype), ``prim_mat`` (P,) int32,
* ``emitters`` (E, 4, 4) float32, four float4 rows per emitter that the kernels index by hand
  (not a struct), ``emitter_cdf`` (E,) float32 (``Scene.emitters``; guided emission replaces it,
  :meth:`DeviceScene.set_emission`) and ``emitter_weight`` (E,) float32, each row's power share
  over its selection probability (1 until guided emission sets it); ``emitter_shadow`` (E,) int32,
  per row the bits ``constants.SHADOW_*`` of what shadow rays compute instead of the row's first
  photon segment (:meth:`DeviceScene.set_shadowed`; 0: nothing);
* ``luminaires``: every luminaire's sampling table in one flat float32 buffer, each emitter row of
  a luminaire holding its offset (``Scene.luminaire_table``; read by ``sample_luminaire_local`` in
  ``cl/sampling.h``).

Empty arrays become 4-byte placeholder buffers (OpenCL has no zero-size buffers).
"""
from __future__ import annotations

import numpy as np

from ..layouts import MATERIAL
from .bvh import BVH, build_bvh


def tri_buffer(tri_verts, tri_normals=None) -> np.ndarray:
    """(T, 3, 4) float32: the device layout of triangles; w = 0, except v0's w of a triangle with
    shading normals (the int32 bits of its row in :func:`normal_buffer` + 1)."""
    tv = np.asarray(tri_verts, np.float32).reshape(-1, 3, 3)
    out = np.zeros((len(tv), 3, 4), np.float32)
    out[:, :, :3] = tv
    smooth = smooth_mask(tri_normals, len(tv))
    slot = np.zeros(len(tv), np.int32)
    slot[smooth] = np.arange(1, int(smooth.sum()) + 1, dtype=np.int32)
    out[:, 0, 3] = slot.view(np.float32)
    return out


def smooth_mask(tri_normals, n_tris: int) -> np.ndarray:
    """(T,) bool: the triangles with shading normals (a non-zero row of ``tri_normals``)."""
    if tri_normals is None:
        return np.zeros(n_tris, bool)
    n = np.asarray(tri_normals, np.float32).reshape(-1, 9)
    if len(n) != n_tris:
        raise ValueError(f"tri_normals has {len(n)} rows, the scene has {n_tris} triangles")
    return np.any(n != 0, axis=1)


def normal_buffer(tri_normals, n_tris: int) -> np.ndarray:
    """(K, 3, 4) float32, w = 0: the corner normals of the K triangles with shading normals."""
    smooth = smooth_mask(tri_normals, n_tris)
    out = np.zeros((int(smooth.sum()), 3, 4), np.float32)
    if len(out):
        out[:, :, :3] = np.asarray(tri_normals, np.float32).reshape(-1, 3, 3)[smooth]
    return out


class DeviceScene:
    """A scene uploaded to one device: ``DeviceScene(device, scene, bvh=None)``."""

    def __init__(self, device, scene, bvh: BVH | None = None, **build_options):
        self.device = device
        self.scene = scene
        tv = np.asarray(scene.tri_verts, np.float32).reshape(-1, 3, 3)
        sp = np.asarray(scene.spheres, np.float32).reshape(-1, 4)
        if bvh is None:
            bvh = build_bvh(tv, sp, **build_options)
        if bvh.n_tris != len(tv) or bvh.n_spheres != len(sp):
            raise ValueError(f"BVH is over {bvh.n_tris} triangles and {bvh.n_spheres} spheres, "
                             f"the scene has {len(tv)} and {len(sp)}")
        self.bvh = bvh
        self.build_time = bvh.build_time
        self.n_tris = len(tv)
        self.n_spheres = len(sp)
        self.n_prims = self.n_tris + self.n_spheres

        up = device.to_device
        self.bvh_nodes = up(bvh.nodes)
        self.bvh_prims = up(bvh.prims)
        normals = getattr(scene, "tri_normals", None)
        self.tri_verts = up(tri_buffer(tv, normals))
        self.spheres = up(sp)
        nb = normal_buffer(normals, len(tv))
        self.n_smooth = int(len(nb))
        self.tri_nrm = up(nb)                   # a 4-byte placeholder when no triangle is smooth

        self.materials = up(np.asarray(scene.material_table(), MATERIAL))
        self.prim_mat_host = np.asarray(scene.prim_material(), np.int32)
        self.prim_mat = up(self.prim_mat_host)
        table, cdf, total = scene.emitters()
        self.n_emitters = int(len(table))
        self.emitters = up(np.asarray(table, np.float32))
        self.emitter_cdf = up(np.asarray(cdf, np.float32))
        self.emitter_weight = up(np.ones(max(len(table), 1), np.float32))   # 1: picked by power
        self.shadow_bits = np.zeros(max(len(table), 1), np.int32)
        self.emitter_shadow = up(self.shadow_bits)
        self.total_power = np.asarray(total, np.float64)
        self.luminaires = up(np.asarray(scene.luminaire_table()[0], np.float32))

    def set_emission(self, cdf: np.ndarray, weight: np.ndarray) -> None:
        """Replace the selection CDF and the per-row photon weights (guided emission,
        ppm_cl/guided.py: ``weight`` = power share / selection probability); the next photon pass
        uses them."""
        import pyopencl as cl
        cdf, weight = np.asarray(cdf, np.float32), np.asarray(weight, np.float32)
        if cdf.shape != (self.n_emitters,) or weight.shape != (self.n_emitters,):
            raise ValueError(f"emission tables of shape {cdf.shape}, {weight.shape}; the scene has "
                             f"{self.n_emitters} emitter rows")
        if self.n_emitters:
            cl.enqueue_copy(self.device.queue, self.emitter_cdf, cdf)
            cl.enqueue_copy(self.device.queue, self.emitter_weight, weight)

    def set_shadowed(self, rows: np.ndarray, bit: int) -> None:
        """Set ``bit`` (``constants.SHADOW_SENSORS`` or ``SHADOW_SURFACES``) on the emitter rows
        where ``rows`` (E,) is non-zero and clear it elsewhere (``DirectLight.shadowed_rows``: the
        rows whose direct light shadow rays compute); the next photon pass reads it."""
        import pyopencl as cl
        rows = np.asarray(rows).reshape(-1)
        if rows.shape != (self.n_emitters,):
            raise ValueError(f"shadow flags for {rows.shape[0]} emitter rows; the scene has {self.n_emitters}")
        if not self.n_emitters:
            return
        bits = self.shadow_bits.copy()
        bits[:self.n_emitters] = np.where(rows != 0, bits[:self.n_emitters] | bit, bits[:self.n_emitters] & ~bit)
        self.shadow_bits = bits
        cl.enqueue_copy(self.device.queue, self.emitter_shadow, bits)

    @property
    def scene_args(self) -> tuple:
        """Kernel arguments in ``SCENE_PARAMS`` order."""
        return (np.int32(self.n_tris), self.bvh_nodes, self.bvh_prims, self.tri_verts, self.spheres, self.tri_nrm)

    def __repr__(self) -> str:
        return (f"DeviceScene({self.n_tris} triangles, {self.n_spheres} spheres, "
                f"{self.bvh.n_nodes} nodes, built in {self.build_time:.3f} s)")
