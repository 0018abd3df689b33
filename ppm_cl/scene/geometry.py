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


class MeshError(ValueError):
    """A mesh file that cannot be used; the message says why in the user's terms."""


#: Formats that trimesh parses as text. It decodes them with ``trimesh.util.decode_text``, which
#: imports the optional package ``charset_normalizer`` for anything that is not UTF-8, so a
#: non-UTF-8 or binary file failed with ``ModuleNotFoundError``; :func:`read_mesh` decodes these
#: itself. (An STL file is text unless it is a well-formed binary STL.)
TEXT_MESH_FORMATS = ("obj", "off", "stl")
_TEXT_CONTROL = frozenset(b"\t\n\r\f\v")


def _is_binary_stl(data: bytes) -> bool:
    """An 80-byte header, a uint32 triangle count n and n records of 50 bytes, nothing else."""
    return len(data) >= 84 and len(data) == 84 + 50 * int.from_bytes(data[80:84], "little")


def _text_mesh_bytes(data: bytes, fmt: str) -> bytes | None:
    """``data`` as UTF-8 that trimesh decodes without guessing, or ``None`` when trimesh can read
    the file as it is. Raises :class:`MeshError` for binary data in a text format.

    UTF-8 (a byte-order mark is dropped) is taken as is; other text is read as Latin-1, which
    decodes every byte (mesh keywords and numbers are ASCII, so only comments and names can
    differ); data with NUL bytes or more than 10 % control characters is not text.
    """
    if fmt == "stl" and _is_binary_stl(data):
        return None
    bom = data.startswith(b"\xef\xbb\xbf")
    try:
        data.decode("utf-8")
        return data[3:] if bom else None
    except UnicodeDecodeError as e:
        bad = e.start
    head = data[:65536]
    control = sum(1 for b in head if (b < 32 and b not in _TEXT_CONTROL) or b == 127)
    nul = b"\0" in data
    if nul or control > 0.1 * len(head):
        raise MeshError(f"not a text {fmt.upper()} file: binary data (byte 0x{data[bad]:02x} at offset {bad} "
                        "is not UTF-8" + (", and the file has NUL bytes)" if nul else ")"))
    return data.decode("latin-1").encode("utf-8")


def read_mesh(path, normals: bool = False):
    """``(vertices, faces)`` of the mesh file at ``path``: float64 (V, 3) and int64 (F, 3); with
    ``normals=True``, ``(vertices, faces, vertex_normals)`` where ``vertex_normals`` is the file's
    own (V, 3) float64 normals as stored (not normalised, NaN and zero rows kept), or ``None``
    when the file has none (or not every object in it has them).

    Any format trimesh reads (OBJ, PLY, STL, glTF/GLB, OFF...); multi-object files (a glTF scene)
    are flattened into one mesh with their node transforms applied (normals with the inverse
    transpose). The data is taken as stored (no vertex merging or repair), so that
    :func:`clean_triangles` sees and counts every bad triangle. Raises :class:`MeshError` for
    binary data in a text format, a file without triangles or faces that refer to missing
    vertices; trimesh's own exceptions pass through.
    """
    import io

    import trimesh  # imported lazily: it is slow to import and only meshes need it

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    text = _text_mesh_bytes(path.read_bytes(), fmt) if fmt in TEXT_MESH_FORMATS else None
    # what trimesh.load(force="mesh") does (load_scene(...).to_mesh()), keeping the scene so that
    # the file's vertex normals can be read before to_mesh()'s copies drop them
    if text is None:
        loaded = trimesh.load_scene(str(path), process=False)
    else:
        loaded = trimesh.load_scene(io.BytesIO(text), file_type=fmt, process=False,
                                    resolver=trimesh.resolvers.FilePathResolver(str(path)))
    mesh = loaded.to_mesh()
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=float).reshape(-1, 3)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise MeshError("the file contains no triangles")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError("the file has faces that refer to missing vertices")
    if not normals:
        return vertices, faces
    return vertices, faces, _file_normals(loaded, len(vertices))


def _file_normals(loaded, n_vertices: int) -> np.ndarray | None:
    """The vertex normals the file stored, in the order of ``loaded.to_mesh()``'s vertices (the
    scene's geometry nodes in order, as ``Scene.dump`` bakes them), or ``None``.

    trimesh keeps loaded normals only in a mesh's cache (``_cache.cache["vertex_normals"]``, the
    test its own exporters use: an access to ``vertex_normals`` would compute them when absent).
    """
    import trimesh

    parts = []
    for node in loaded.graph.nodes_geometry:
        transform, name = loaded.graph[node]
        g = loaded.geometry[name]
        if not isinstance(g, trimesh.Trimesh):
            continue
        vn = g._cache.cache.get("vertex_normals")
        if vn is None or np.shape(vn) != np.shape(g.vertices):
            return None
        parts.append(transform_normals(np.asarray(vn, float), transform))
    if not parts:
        return None
    out = np.concatenate(parts)
    return out if out.shape == (n_vertices, 3) else None


def load_mesh(path) -> np.ndarray:
    """Triangles (T, 3, 3) float64 of the mesh file at ``path``; see :func:`read_mesh`."""
    vertices, faces = read_mesh(path)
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


def transform_points(points, matrix) -> np.ndarray:
    """Points (..., 3) mapped by the 4x4 affine ``matrix`` (float64)."""
    m = np.asarray(matrix, float)
    return np.asarray(points, float) @ m[:3, :3].T + m[:3, 3]


def transform_normals(normals, matrix) -> np.ndarray:
    """Normals (..., 3) mapped by the 4x4 affine ``matrix``: by the inverse transpose of its linear
    part, ``n' = M^-T n`` (float64, not normalised), so that they stay perpendicular to the mapped
    surface under non-uniform scale and shear. Non-finite rows stay non-finite."""
    m = np.asarray(matrix, float)[:3, :3]
    with np.errstate(invalid="ignore", over="ignore"):
        return np.asarray(normals, float) @ np.linalg.inv(m)      # (M^-T n)^T = n^T M^-1


def apply_transform(tris: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Triangles mapped by the 4x4 affine ``matrix``.

    A mirroring matrix (negative determinant) would turn the winding normals inward, so the
    winding is reversed there to keep the surface's outside outside (glass relies on it).
    """
    m = np.asarray(matrix, float)
    out = transform_points(tris, m)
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


def keep_mask(tris) -> np.ndarray:
    """The triangles :func:`clean_triangles` keeps: (T,) bool."""
    with np.errstate(over="ignore", invalid="ignore"):
        t32 = np.asarray(tris, float).reshape(-1, 3, 3).astype(np.float32)
    return ~degenerate_mask(t32)


# --- shading normals ------------------------------------------------------------------------
#
# Per-corner normals: (T, 3, 3), normal of corner i of triangle t at [t, i]. The device
# interpolates them with the hit's barycentrics (cl/intersect.h, prim_shading_normal).

def face_normals(tris) -> np.ndarray:
    """Unit winding normals (T, 3) float64 of non-degenerate triangles."""
    t = np.asarray(tris, float).reshape(-1, 3, 3)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def corner_angles(tris) -> np.ndarray:
    """Interior angle (radians) at each corner (T, 3) of non-degenerate triangles."""
    t = np.asarray(tris, float).reshape(-1, 3, 3)
    a = t[:, [1, 2, 0]] - t
    b = t[:, [2, 0, 1]] - t
    cos = (a * b).sum(axis=2) / (np.linalg.norm(a, axis=2) * np.linalg.norm(b, axis=2))
    return np.arccos(np.clip(cos, -1.0, 1.0))


def smooth_normals(tris, crease_angle: float) -> np.ndarray:
    """Corner normals (T, 3, 3) of a smooth surface through the triangles, float64 unit vectors.

    Corners at the same position (exact equality: files that repeat vertices per face, such as
    STL, are smoothed too) share a normal across every edge whose two triangles' normals differ by
    less than ``crease_angle`` degrees (the dihedral angle; an edge of more than two triangles, or
    between triangles of opposite winding, is always a crease). Each such group of corners, the
    corners that can be reached from one another across smooth edges around the vertex, gets the
    angle-weighted mean of its triangles' normals (Thuermer & Wuethrich 1998: independent of how
    the fan is cut into triangles). A corner alone in its group keeps its face normal, so
    ``crease_angle = 0`` gives flat shading. ``tris`` must be non-degenerate (cleaned).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t = np.asarray(tris, float).reshape(-1, 3, 3)
    T = len(t)
    fn = face_normals(t)
    _, vid = np.unique(t.reshape(-1, 3), axis=0, return_inverse=True)
    vid = vid.reshape(T, 3)
    # the 3T directed edges (corner k -> corner k + 1 of face f), grouped by their vertex pair
    f = np.repeat(np.arange(T), 3)
    k = np.tile(np.arange(3), T)
    va, vb = vid[f, k], vid[f, (k + 1) % 3]
    lo, hi = np.minimum(va, vb), np.maximum(va, vb)
    order = np.lexsort((hi, lo))
    lo_s, hi_s = lo[order], hi[order]
    starts = np.flatnonzero(np.r_[True, (lo_s[1:] != lo_s[:-1]) | (hi_s[1:] != hi_s[:-1])])
    two = starts[np.diff(np.r_[starts, len(order)]) == 2]     # edges of exactly two faces
    i1, i2 = order[two], order[two + 1]
    f1, f2 = f[i1], f[i2]
    ok = f1 != f2
    cos_crease = np.cos(np.radians(float(crease_angle)))
    dot = (fn[f1] * fn[f2]).sum(axis=1)
    ok &= (va[i1] != va[i2])                     # opposite directions along the edge: consistent winding
    ok &= dot > cos_crease                        # dihedral angle below the crease angle
    i1, i2, f1, f2 = i1[ok], i2[ok], f1[ok], f2[ok]
    k1, k2 = k[i1], k[i2]
    # corner ids 3 f + k: f1's corner k1 (vertex va1) matches f2's corner k2 + 1 (its vb = va1)
    a1, b1 = 3 * f1 + k1, 3 * f1 + (k1 + 1) % 3
    a2, b2 = 3 * f2 + (k2 + 1) % 3, 3 * f2 + k2
    rows = np.concatenate([a1, b1])
    cols = np.concatenate([a2, b2])
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(3 * T, 3 * T))
    _, label = connected_components(graph, directed=False)
    w = (corner_angles(t)[:, :, None] * fn[:, None, :]).reshape(-1, 3)
    acc = np.zeros((label.max() + 1, 3))
    np.add.at(acc, label, w)
    out = acc[label].reshape(T, 3, 3)
    length = np.linalg.norm(out, axis=2, keepdims=True)
    out = out / np.where(length > 0, length, 1.0)
    # a mean that turned away from its own face (possible only across creases above 90 degrees)
    # is no shading normal for it: that corner keeps the face normal
    bad = (out * fn[:, None, :]).sum(axis=2) <= 1e-3
    out[bad] = np.broadcast_to(fn[:, None, :], out.shape)[bad]
    return out


def orient_corner_normals(tris, normals) -> tuple[np.ndarray, np.ndarray]:
    """Corner normals (T, 3, 3) made unit and turned to their triangle's winding side, and a (T,)
    bool mask of the triangles whose normals are unusable: a corner normal that is not finite, zero
    (or below 1e-20 in length) or perpendicular to its triangle (|cos| < 1e-6 with its face normal).

    The flip makes every corner's normal lie within 90 degrees of its face normal, so the
    interpolated normal never vanishes; which side a normal points to is decided by the geometry
    (the winding) anyway, so a file whose normals point inward shades like one pointing outward.
    """
    t = np.asarray(tris, float).reshape(-1, 3, 3)
    n = np.asarray(normals, float).reshape(-1, 3, 3)
    with np.errstate(invalid="ignore", over="ignore"):
        length = np.linalg.norm(n, axis=2, keepdims=True)
        finite = np.isfinite(n).all(axis=2) & np.isfinite(length[..., 0])
        good = finite & (length[..., 0] > 1e-20)
        u = np.where(good[..., None], n / np.where(good[..., None], length, 1.0), 0.0)
    c = (u * face_normals(t)[:, None, :]).sum(axis=2)
    good &= np.abs(c) >= 1e-6
    u = np.where((c < 0)[..., None], -u, u)
    bad = ~good.all(axis=1)
    u[bad] = 0.0
    return u, bad
