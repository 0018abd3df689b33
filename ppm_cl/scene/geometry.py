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


def read_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices, faces)`` of the mesh file at ``path``: float64 (V, 3) and int64 (F, 3).

    Any format trimesh reads (OBJ, PLY, STL, glTF/GLB, OFF...); multi-object files (a glTF scene)
    are flattened into one mesh with their node transforms applied. The data is taken as stored
    (no vertex merging or repair), so that :func:`clean_triangles` sees and counts every bad
    triangle. Raises :class:`MeshError` for binary data in a text format, a file without
    triangles or faces that refer to missing vertices; trimesh's own exceptions pass through.
    """
    import io

    import trimesh  # imported lazily: it is slow to import and only meshes need it

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    text = _text_mesh_bytes(path.read_bytes(), fmt) if fmt in TEXT_MESH_FORMATS else None
    if text is None:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    else:
        mesh = trimesh.load(io.BytesIO(text), file_type=fmt, force="mesh", process=False,
                            resolver=trimesh.resolvers.FilePathResolver(str(path)))
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=float).reshape(-1, 3)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise MeshError("the file contains no triangles")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError("the file has faces that refer to missing vertices")
    return vertices, faces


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
