"""Write scenes/meshes/paraboloid.obj: a paraboloid reflector with its exact vertex normals.

The surface is z = (x^2 + y^2) / (4 f) for x^2 + y^2 <= r_max^2, vertex at the origin, focus at
(0, 0, f), opening toward +z. The mesh is a polar grid: a centre vertex, `rings` rings at radii
r_max i / rings and `segments` vertices per ring; triangles wind so that their normal points into
the bowl (toward the focus), and every vertex has `vn` = the exact unit normal of the paraboloid
there, (-x / 2f, -y / 2f, 1) / |...|. Light from the focus leaves the exact surface parallel to the
axis (+z).

Usage::

    python scripts/make_paraboloid_mesh.py [--rings 32] [--segments 128] [--focal 0.05] [--radius 0.2]
                                           [--out scenes/meshes/paraboloid.obj] [--bound]

`--bound` prints the deviation from the axis that the tessellation allows a ray from the focus
after one reflection with the interpolated normals (:func:`beam_bound`), and the flat-facet figure.

The bound (per triangle, exact arithmetic). Let the triangle's vertices project to x_i in the
plane z = 0 and let a ray from the focus F hit it at barycentrics b; x = sum b_i x_i, and
Q = sum b_i |x_i - x|^2 <= rho^2, where rho is the radius of the smallest disc holding the
projected triangle. Write S = (x, z(x)) for the point of the surface above x: the exact normal N(S)
reflects the direction F -> S into the axis. The reflected direction r' differs from the axis by
at most delta + 2 epsilon (a reflection is an isometry in the incoming direction and turns by twice
the normal's angle):

* delta, the angle at F between the hit point p' and S: the facet lies above the convex surface by
  the sag z' - z(x) = Q / (4 f) (z is quadratic), and |S - F| = z(S) + f >= f (the directrix), so
  delta <= asin(Q / (4 f^2));
* epsilon, the angle between the interpolated normal n' = normalize(sum b_i N_i) and N(S). With
  m(x) = (-x / 2f, 1), linear in x, N = g m with g = 1 / |m| = (1 + u^2)^(-1/2), u = |x| / 2f. Then
  sum b_i g_i m_i = g(x) m(x) + e with e = sum b_i (g_i - g(x)) (m_i - m(x)) (the mean of m_i - m(x)
  is 0), |m_i - m(x)| = |x_i - x| / 2f and |g_i - g(x)| <= G |x_i - x|, G = max |grad g| over the
  triangle = max u (1 + u^2)^(-3/2) / 2f (at most 0.19245 / f, at u = 1/sqrt 2). So |e| <= G Q / 2f
  and, as g(x) |m(x)| = 1, epsilon <= asin(G Q / 2f).

Hence  angle(r', axis) <= asin(Q / 4f^2) + 2 asin(G Q / 2f) <= asin(rho^2 / 4f^2) + 2 asin(G rho^2 / 2f):
second order in the facet size. A flat facet's normal differs from N by up to about the curvature
times the facet size, first order, and the reflection doubles it: the flat beam is O(h) wide.
Float32 (vertices, normals, the kernels' arithmetic) adds a few 1e-6 rad.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np


def paraboloid_obj(rings: int = 32, segments: int = 128, focal: float = 0.05, radius: float = 0.2) -> str:
    f = float(focal)
    lines = [f"# paraboloid reflector z = (x^2 + y^2) / (4 f), f = {f:g}, rim radius {radius:g}, "
             f"{rings} rings x {segments} segments, exact vertex normals",
             "# written by scripts/make_paraboloid_mesh.py"]
    pts = [(0.0, 0.0)]
    for i in range(1, rings + 1):
        r = radius * i / rings
        for j in range(segments):
            a = 2.0 * math.pi * j / segments
            pts.append((r * math.cos(a), r * math.sin(a)))
    for x, y in pts:
        lines.append(f"v {x:.8g} {y:.8g} {(x * x + y * y) / (4 * f):.8g}")
    for x, y in pts:
        m = (-x / (2 * f), -y / (2 * f), 1.0)
        n = math.sqrt(sum(c * c for c in m))
        lines.append("vn " + " ".join(f"{c / n:.8g}" for c in m))

    def ring(i, j):            # OBJ index (from 1) of vertex j of ring i (ring 0: the centre)
        return 1 if i == 0 else 2 + (i - 1) * segments + j % segments

    faces = []
    for j in range(segments):
        faces.append((ring(0, 0), ring(1, j), ring(1, j + 1)))
    for i in range(1, rings):
        for j in range(segments):
            p, q, s, t = ring(i, j), ring(i, j + 1), ring(i + 1, j + 1), ring(i + 1, j)
            faces += [(p, t, s), (p, s, q)]      # counter-clockwise seen from +z: normals into the bowl
    lines += ["f " + " ".join(f"{k}//{k}" for k in face) for face in faces]
    return "\n".join(lines) + "\n"


def enclosing_radius(tri2) -> np.ndarray:
    """Radius of the smallest disc holding each 2-D triangle (T, 3, 2): the circumradius of an
    acute triangle, half the longest edge of a right or obtuse one."""
    t = np.asarray(tri2, float)
    e = np.stack([t[:, 2] - t[:, 1], t[:, 0] - t[:, 2], t[:, 1] - t[:, 0]], axis=1)   # edge opposite corner i
    l2 = (e ** 2).sum(axis=2)
    area2 = np.abs(e[:, 1, 0] * e[:, 2, 1] - e[:, 1, 1] * e[:, 2, 0])
    la = np.sqrt(l2)
    circum = la.prod(axis=1) / (2 * area2)
    longest = l2.max(axis=1)
    obtuse = 2 * longest >= l2.sum(axis=1)          # right or obtuse: longest^2 >= sum of the others
    return np.where(obtuse, 0.5 * np.sqrt(longest), circum)


def beam_bound(tris_local, focal: float) -> np.ndarray:
    """Per triangle (T,), radians: the largest angle to the axis of a ray from the focus after one
    reflection with the interpolated exact vertex normals (module docstring). ``tris_local``:
    (T, 3, 3) triangles in the paraboloid's own frame (axis +z, vertex at the origin)."""
    t = np.asarray(tris_local, float)
    f = float(focal)
    rho = enclosing_radius(t[:, :, :2])
    r = np.linalg.norm(t[:, :, :2], axis=2)
    u_lo, u_hi = r.min(axis=1) / (2 * f), r.max(axis=1) / (2 * f)   # the triangle lies within these radii

    def slope(u):
        return u * (1 + u * u) ** -1.5 / (2 * f)
    peak = 1 / math.sqrt(2)
    G = np.where((u_lo <= peak) & (peak <= u_hi), slope(peak), np.maximum(slope(u_lo), slope(u_hi)))
    Q = rho ** 2
    return np.arcsin(np.minimum(Q / (4 * f * f), 1)) + 2 * np.arcsin(np.minimum(G * Q / (2 * f), 1))


def flat_estimate(tris_local, focal: float) -> np.ndarray:
    """Per triangle: twice the largest angle between the facet normal and the exact normal at its
    corners (what a flat facet's reflection deviates by, to first order)."""
    t = np.asarray(tris_local, float)
    fn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    m = np.concatenate([-t[:, :, :2] / (2 * focal), np.ones(t.shape[:2] + (1,))], axis=2)
    m /= np.linalg.norm(m, axis=2, keepdims=True)
    return 2 * np.arccos(np.clip((m * fn[:, None]).sum(axis=2), -1, 1)).max(axis=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rings", type=int, default=32)
    ap.add_argument("--segments", type=int, default=128)
    ap.add_argument("--focal", type=float, default=0.05)
    ap.add_argument("--radius", type=float, default=0.2)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "scenes/meshes/paraboloid.obj")
    ap.add_argument("--bound", action="store_true", help="print the predicted beam deviation")
    args = ap.parse_args()
    text = paraboloid_obj(args.rings, args.segments, args.focal, args.radius)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out} ({args.segments * (2 * args.rings - 1)} triangles)")
    if args.bound:
        v = np.array([[float(x) for x in ln.split()[1:]] for ln in text.splitlines() if ln.startswith("v ")])
        f = np.array([[int(k.split("//")[0]) - 1 for k in ln.split()[1:]] for ln in text.splitlines()
                      if ln.startswith("f ")])
        b, fl = beam_bound(v[f], args.focal), flat_estimate(v[f], args.focal)
        print(f"interpolated normals: deviation from the axis <= {b.max():.3g} rad ({math.degrees(b.max()):.3g} deg) "
              f"(median triangle {np.median(b):.3g} rad)")
        print(f"flat facets: up to ~{fl.max():.3g} rad ({math.degrees(fl.max()):.3g} deg), median triangle "
              f"{np.median(fl):.3g} rad")


if __name__ == "__main__":
    main()
