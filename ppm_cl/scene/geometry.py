"""Geometry primitives as triangles, mesh loading, affine transforms and triangle cleaning.

Everything here works on float64 ``(T, 3, 3)`` triangle arrays (vertex ``i`` of triangle ``t`` is
``tris[t, i]``); the winding normal of a triangle is ``(v1 - v0) x (v2 - v0)``. The loader
(:mod:`.format`) validates the inputs, casts to float32 and cleans. Analytic spheres are not
tessellated and do not appear here.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: A triangle is degenerate when twice its area is at most this times its longest edge squared,
#: i.e. when its height is below about one float32 ulp of its longest edge.
DEGENERATE_RATIO = 1e-7


def quad(corner, u, v) -> np.ndarray:
    """The parallelogram ``corner + s*u + t*v`` (s, t in [0, 1]) as two triangles.

    Both triangles wind so that their normal is ``u x v``.
    """
    c, u, v = (np.asarray(x, float) for x in (corner, u, v))
    return np.array([[c, c + u, c + u + v], [c, c + u + v, c + v]])


def box(lo, hi) -> np.ndarray:
    """The axis-aligned box ``[lo, hi]`` as 12 triangles with outward normals."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = np.diag(hi - lo)
    faces = [
        quad(lo, dz, dy),                          # x = lo.x, normal z × y = -x
        quad([hi[0], lo[1], lo[2]], dy, dz),       # x = hi.x, normal y × z = +x
        quad(lo, dx, dz),                          # y = lo.y, normal x × z = -y
        quad([lo[0], hi[1], lo[2]], dz, dx),       # y = hi.y, normal z × x = +y
        quad(lo, dy, dx),                          # z = lo.z, normal y × x = -z
        quad([lo[0], lo[1], hi[2]], dx, dy),       # z = hi.z, normal x × y = +z
    ]
    return np.concatenate(faces)


def load_mesh(path) -> np.ndarray:
    """Triangles of the mesh file at ``path`` (any format trimesh reads: OBJ, PLY, STL, glTF/GLB...).

    Multi-object files (a glTF scene) are flattened into one mesh with their node transforms
    applied. The data is taken as stored (no vertex merging or repair), so that
    :func:`clean_triangles` sees and counts every bad triangle. Raises ``ValueError`` when the
    file holds no triangles; trimesh's own exceptions pass through for unreadable files.
    """
    import trimesh  # imported lazily: it is slow to import and only meshes need it

    mesh = trimesh.load(str(Path(path)), force="mesh", process=False)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=float)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError("the file contains no triangles")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError("the file has faces that refer to missing vertices")
    return vertices[faces]


def rotation_matrix(axis, degrees: float) -> np.ndarray:
    """3x3 rotation by ``degrees`` about ``axis`` (right-hand rule: counter-clockwise when the
    axis points at the viewer)."""
    a = np.asarray(axis, float)
    x, y, z = a / np.linalg.norm(a)
    t = np.radians(degrees)
    c, s = np.cos(t), np.sin(t)
    k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])   # cross-product matrix of the axis
    return c * np.eye(3) + s * k + (1.0 - c) * np.outer([x, y, z], [x, y, z])


def transform_matrix(translate=(0.0, 0.0, 0.0), scale=1.0, rotate=None) -> np.ndarray:
    """4x4 affine matrix that scales, then rotates, then translates: ``p' = T R S p``.

    ``scale`` is a number or a 3-vector; ``rotate`` is ``None`` or ``[axis x, y, z, degrees]``.
    """
    m = np.eye(4)
    m[:3, :3] = np.diag(np.broadcast_to(np.asarray(scale, float), (3,)))
    if rotate is not None:
        m[:3, :3] = rotation_matrix(rotate[:3], rotate[3]) @ m[:3, :3]
    m[:3, 3] = np.asarray(translate, float)
    return m


def apply_transform(tris: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Triangles mapped by the 4x4 affine ``matrix``.

    A mirroring matrix (negative determinant) would turn the winding normals inward, so the
    winding is reversed there to keep the surface's outside outside (glass relies on it).
    """
    m = np.asarray(matrix, float)
    out = np.asarray(tris, float) @ m[:3, :3].T + m[:3, 3]
    if np.linalg.det(m[:3, :3]) < 0:
        out = out[:, [0, 2, 1]]
    return out


def triangle_areas(tris) -> np.ndarray:
    """Area of each triangle (float64)."""
    t = np.asarray(tris, float)
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def degenerate_mask(tris) -> np.ndarray:
    """True for each triangle that is non-finite, zero-area or too thin to intersect reliably."""
    t = np.asarray(tris, float).reshape(-1, 3, 3)
    finite = np.isfinite(t).all(axis=(1, 2))
    t = np.where(finite[:, None, None], t, 0.0)          # keep the arithmetic below warning-free
    edges = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 1], t[:, 0] - t[:, 2]], axis=1)
    longest2 = (edges ** 2).sum(axis=2).max(axis=1)
    area2 = np.linalg.norm(np.cross(edges[:, 0], -edges[:, 2]), axis=1)
    return ~finite | ~(area2 > DEGENERATE_RATIO * longest2)


def clean_triangles(tris) -> tuple[np.ndarray, int]:
    """Drop non-finite, zero-area and needle triangles.

    The test runs on the float32-rounded vertices (what the device will see). Returns
    ``(kept float32 (K, 3, 3), number dropped)``.
    """
    with np.errstate(over="ignore", invalid="ignore"):
        t32 = np.asarray(tris, float).reshape(-1, 3, 3).astype(np.float32)
    bad = degenerate_mask(t32)
    return np.ascontiguousarray(t32[~bad]), int(bad.sum())
