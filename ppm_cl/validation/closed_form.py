"""Closed-form radiance at the camera's first hits, for scenes whose answer is known exactly.

Two textbook cases and one small evaluator cover every analytic scene in ``scenes/``:

* **point-plane** (:func:`point_plane_radiance`): a point light of intensity I at height h above a
  diffuse plane of albedo rho: ``L(r) = (rho / pi) I h / (h^2 + r^2)^(3/2)``; its Laplacian on the
  plane (:func:`point_plane_laplacian`) is ``(rho/pi) I h * 3 (5 r^2 / (h^2 + r^2) - 2) / (h^2 + r^2)^(5/2)``.
* **sphere-point** (:func:`sphere_point_radiance`): a point light at the centre of a closed diffuse
  sphere of radius a: every wall point gets the same direct irradiance ``E_d = I / a^2``, and as a
  diffuse sphere's interior form factor to any patch dA is ``dA / (4 pi a^2)`` (independent of
  where you stand), each bounce adds the same uniform fraction rho:
  ``L = rho E_d / (pi (1 - rho))`` (the direct part alone: ``rho E_d / pi``).
* **direct-only scenes** (:func:`direct_radiance`, used by :func:`reference_image`): point lights
  and measured luminaires (with shadow rays, so black occluders give exact hard shadows; a
  luminaire's intensity towards each point is its table's bilinear interpolant), small area lights (Lambert's
  polygon formula, unoccluded) and the image of each point light in each planar mirror quad
  (the exact one-bounce caustic, with its sharp edges), at diffuse points reached from the camera
  through mirror chains. It is exact only for scenes without diffuse interreflection, which the
  ``fail-*`` scenes are built to be (black occluders, coplanar receivers, a vertical mirror that
  sends the floor's own reflected light upward and out); :func:`reference_image` refuses the
  scenes it knows are not.

Pixel values: ``--mode sppm`` jitters the eye ray uniformly in the pixel every pass, so its image
converges to the **pixel average** (a box filter, what Mitsuba's ``box`` rfilter computes); ``--mode
ppm`` keeps the pixel-centre ray. :func:`reference_image` returns either, averaging an ``ss x ss``
grid of stratum centres per pixel for the former (the midpoint rule: for smooth L its error is
O(1/ss^2), on a pixel an edge crosses up to about 1/(2 ss) of the local contrast; its
``return_error`` estimates it per pixel).

Camera rays follow ``cl/eye.cl`` exactly: ``d = normalize(f + sx * right * tan(fov/2) * W/H +
sy * up * tan(fov/2))`` with ``sx = 2 (px + jx) / W - 1`` and ``sy = 1 - 2 (py + jy) / H``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..constants import LUMINANCE_WEIGHTS
from ..scene.types import AreaLight, LuminaireLight, PointLight, Scene, SpotLight

LUMA = np.array(LUMINANCE_WEIGHTS)
EPS = 1e-4   # ray offset, scene units (the shipped analytic scenes are O(1) in size)


# --- the two textbook closed forms ----------------------------------------------------------
def point_plane_radiance(r, h: float = 1.0, intensity: float = 10.0, albedo: float = 0.5):
    """L(r) = (rho/pi) I h / (h^2 + r^2)^(3/2) on a diffuse plane below a point light."""
    r2 = np.asarray(r, float) ** 2
    return albedo / np.pi * intensity * h / (h * h + r2) ** 1.5


def point_plane_laplacian(r, h: float = 1.0, intensity: float = 10.0, albedo: float = 0.5):
    """The 2D Laplacian of :func:`point_plane_radiance` on the plane, at distance r from the foot."""
    r2 = np.asarray(r, float) ** 2
    s = h * h + r2
    return albedo / np.pi * intensity * h * 3.0 * (5.0 * r2 / s - 2.0) / s ** 2.5


def sphere_point_radiance(albedo=0.5, intensity=1.0, radius: float = 1.0, direct_only: bool = False,
                          bounces: int | None = None):
    """Radiance of the wall of a closed diffuse sphere with a point light at its centre.

    ``bounces``: keep only the light that reached the wall at most this many times (1 = direct
    only), the truncated series ``rho E_d / pi * sum_{k<bounces} rho^k``. A photon mapper that
    stores a photon at most ``photon_slots`` times computes exactly this with
    ``bounces = photon_slots``; ``None`` is the full series."""
    rho = np.asarray(albedo, float)
    e_d = np.asarray(intensity, float) / radius ** 2
    if direct_only:
        bounces = 1
    if bounces is None:
        return rho * e_d / (np.pi * (1.0 - rho))
    return rho * e_d / np.pi * (1.0 - rho ** int(bounces)) / (1.0 - rho)


def luminance(rgb) -> np.ndarray:
    return np.asarray(rgb, float) @ LUMA


# --- camera ------------------------------------------------------------------------------------
def camera_rays(scene: Scene, width: int | None = None, height: int | None = None, ss=1,
                centre: bool = False, window: tuple[int, int, int, int] | None = None):
    """Origins and unit directions of the camera rays, ``(H, W, S, 3)`` with ``S = ss^2``.

    ``centre=True``: one ray through each pixel centre (``ss`` ignored), as ``--mode ppm``;
    otherwise the centres of an ``ss x ss`` grid of strata in each pixel (for the pixel average);
    ``ss = (sx, sy)`` gives an anisotropic grid (``S = sx * sy``), e.g. many columns across stripes.
    ``window = (x0, x1, y0, y1)``: only the pixels x0 <= x < x1, y0 <= y < y1.
    """
    cam = scene.camera
    W = int(width or cam.width)
    H = int(height or cam.height)
    f, r, u = cam.frame()
    ty = np.tan(np.radians(cam.fov_y) / 2.0)
    tx = ty * W / H
    if centre:
        jx1 = jy1 = np.array([0.5])
    else:
        sx_, sy_ = (ss, ss) if np.ndim(ss) == 0 else ss
        jx1, jy1 = (np.arange(sx_) + 0.5) / sx_, (np.arange(sy_) + 0.5) / sy_
    jx, jy = np.meshgrid(jx1, jy1)
    jx, jy = jx.ravel(), jy.ravel()
    x0, x1, y0, y1 = window if window is not None else (0, W, 0, H)
    px = np.arange(x0, x1)[None, :, None] + jx[None, None, :]
    py = np.arange(y0, y1)[:, None, None] + jy[None, None, :]
    sx = 2.0 * px / W - 1.0
    sy = 1.0 - 2.0 * py / H
    sx, sy = np.broadcast_arrays(sx, sy)
    d = f + sx[..., None] * (r * tx) + sy[..., None] * (u * ty)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.broadcast_to(np.asarray(cam.position, float), d.shape)
    return o, d


@dataclass
class Hits:
    """First diffuse hits of camera rays (after mirror chains), flat arrays of n rays."""

    valid: np.ndarray       # (n,) a diffuse point was reached
    pos: np.ndarray         # (n, 3)
    normal: np.ndarray      # (n, 3) facing the incoming ray
    albedo: np.ndarray      # (n, 3)
    throughput: np.ndarray  # (n, 3) product of mirror reflectances on the way
    emitted: np.ndarray     # (n, 3) emission seen on the way (one-sided area lights)
    material: np.ndarray    # (n,) material index of the diffuse hit (-1 if none)


def trace_camera(scene: Scene, origins, directions, max_depth: int = 8, device=None,
                 primary_emission: bool = True) -> Hits:
    """Follow camera rays through mirrors to the first diffuse surface, as ``cl/eye.cl`` does.
    ``primary_emission=False`` leaves out the emission of lights the camera sees directly (for
    :func:`reference_image`, which integrates those exactly over each pixel).

    Glass is not supported (a ``ValueError``): its random reflect/refract choice has no single
    closed-form continuation here."""
    from ..intersect import intersect

    o = np.asarray(origins, float).reshape(-1, 3).copy()
    d = np.asarray(directions, float).reshape(-1, 3).copy()
    n = len(o)
    kinds = np.array([m.kind for m in scene.materials])
    colors = np.array([m.color for m in scene.materials], float)
    emis = np.array([m.emission for m in scene.materials], float)
    thr = np.ones((n, 3))
    out = Hits(np.zeros(n, bool), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)),
               np.zeros((n, 3)), np.full(n, -1))
    alive = np.arange(n)
    tmin = 0.0
    for depth in range(max_depth):
        if len(alive) == 0:
            break
        h = intersect(scene, o[alive], d[alive], device=device, tmin=tmin)
        hit = h.hit
        alive, t, nrm, mat = alive[hit], h.t[hit].astype(float), h.normal[hit].astype(float), h.material[hit]
        if len(alive) == 0:
            break
        p = o[alive] + t[:, None] * d[alive]
        cosd = np.einsum("ij,ij->i", nrm, d[alive])
        nf = np.where(cosd[:, None] < 0, nrm, -nrm)
        front = (cosd < 0) & (primary_emission or depth > 0)
        out.emitted[alive] += np.where(front[:, None], thr[alive] * emis[mat], 0.0)
        k = kinds[mat]
        if np.any(k == "glass"):
            raise ValueError(f"{scene.path}: camera rays reach glass; no closed form here")
        dif = k == "diffuse"
        a = alive[dif]
        out.valid[a] = True
        out.pos[a], out.normal[a] = p[dif], nf[dif]
        out.albedo[a], out.throughput[a], out.material[a] = colors[mat[dif]], thr[a], mat[dif]
        mir = k == "mirror"
        m = alive[mir]
        thr[m] *= colors[mat[mir]]
        dm = d[m]
        nm = nf[mir]
        d[m] = dm - 2.0 * np.einsum("ij,ij->i", dm, nm)[:, None] * nm
        o[m] = p[mir] + EPS * nm
        alive = m
        tmin = 0.0
    return out


# --- direct light -------------------------------------------------------------------------------
def _mirror_quads(scene: Scene):
    """Planar mirror quads: pairs of consecutive mirror triangles sharing a plane (the loader
    writes a quad as two triangles). Returns a list of (corner, u, v, normal, reflectance)."""
    out = []
    tm = np.asarray(scene.tri_mat)
    tv = np.asarray(scene.tri_verts, float)
    i = 0
    while i < len(tv):
        m = scene.materials[int(tm[i])]
        if m.kind == "mirror":
            if i + 1 >= len(tv) or int(tm[i + 1]) != int(tm[i]):
                raise ValueError(f"{scene.path}: a mirror made of one triangle: only quads are handled")
            a, b = tv[i], tv[i + 1]
            n = np.cross(a[1] - a[0], a[2] - a[0])
            n /= np.linalg.norm(n)
            if abs(np.dot(b[1] - a[0], n)) > 1e-6 or abs(np.dot(b[2] - a[0], n)) > 1e-6:
                raise ValueError(f"{scene.path}: mirror triangles {i}, {i + 1} are not one planar quad")
            # quad corner + s u + t v: triangles (c, c+u, c+u+v), (c, c+u+v, c+v) (geometry.py)
            c, u, v = a[0], a[1] - a[0], b[2] - a[0]
            out.append((c, u, v, n, np.asarray(m.color, float)))
            i += 2
        else:
            i += 1
    if len(scene.spheres) and any(scene.materials[int(k)].kind != "diffuse" for k in scene.sphere_mat):
        raise ValueError(f"{scene.path}: specular spheres have no closed form here")
    return out


def _in_quad(p, c, u, v):
    """Whether points p (on the quad's plane) lie in c + s u + t v, s, t in [0, 1]."""
    uu, uv, vv = u @ u, u @ v, v @ v
    w = p - c
    wu, wv = w @ u, w @ v
    det = uu * vv - uv * uv
    s = (vv * wu - uv * wv) / det
    t = (uu * wv - uv * wu) / det
    return (s >= 0) & (s <= 1) & (t >= 0) & (t <= 1)


def _lambert_polygon(x, n, poly):
    """Irradiance factor of a uniform polygon emitter of unit radiance at points x with normals n
    (Lambert's formula): E / L = 1/2 sum_i angle_i (n . unit(cross(v_i, v_{i+1}))), with
    v_i = poly_i - x; positive for a polygon whose vertices wind clockwise seen from x."""
    acc = np.zeros(len(x))
    k = len(poly)
    for i in range(k):
        a = poly[i][None, :] - x
        b = poly[(i + 1) % k][None, :] - x
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        c = np.cross(a, b)
        s = np.linalg.norm(c, axis=1)
        ang = np.arctan2(s, np.einsum("ij,ij->i", a, b))
        acc += ang * np.einsum("ij,ij->i", c, n) / np.maximum(s, 1e-300)
    return 0.5 * np.abs(acc)


def _shadow_ray(scene: Scene, x, nrm, P, device):
    """(w = P - x, |w|^2, cos at x, lit) for a point source at P seen from points x with normals
    nrm: lit where it is in front of x and nothing blocks the segment."""
    from ..intersect import occluded
    w = P - x
    d2 = np.einsum("ij,ij->i", w, w)
    dist = np.sqrt(d2)
    cos = np.einsum("ij,ij->i", w, nrm) / dist
    occ = occluded(scene, x + EPS * nrm, w / dist[:, None], device=device, tmax=dist * (1 - 1e-5))
    return w, d2, cos, (cos > 0) & ~occ


def direct_radiance(scene: Scene, hits: Hits, device=None) -> np.ndarray:
    """(n, 3) outgoing radiance at the diffuse hits from direct light (point lights with shadow
    rays, area lights by Lambert's formula without occlusion, point lights mirrored in planar
    mirror quads with their shadow rays), times the eye throughput, plus the emission seen."""
    from ..intersect import occluded

    L = hits.emitted.copy()
    v = np.flatnonzero(hits.valid)
    if len(v) == 0:
        return L
    x, nrm = hits.pos[v], hits.normal[v]
    E = np.zeros((len(v), 3))
    mirrors = _mirror_quads(scene)
    for light in scene.lights:
        if isinstance(light, SpotLight):
            raise ValueError(f"{scene.path}: spot lights have no closed form here")
        if isinstance(light, PointLight):
            P = np.asarray(light.position, float)
            I = np.asarray(light.intensity, float)
            w, d2, cos, lit = _shadow_ray(scene, x, nrm, P, device)
            E += np.where(lit, cos / d2, 0.0)[:, None] * I
            for c, u, vv, mn, refl in mirrors:
                # the light's image in the mirror plane; the path x -> crossing -> P is valid if the
                # segment x -> P' crosses the plane inside the quad and both legs are unobstructed
                Pm = P - 2.0 * np.dot(P - c, mn) * mn
                dx = np.dot(x - c, mn)
                dP = np.dot(P - c, mn)
                same_side = dx * dP > 0
                w = Pm - x
                den = w @ mn
                with np.errstate(divide="ignore", invalid="ignore"):
                    s = -dx / den
                cross = x + s[:, None] * w
                ok = same_side & (s > 0) & (s < 1) & _in_quad(cross, c, u, vv)
                d2 = np.einsum("ij,ij->i", w, w)
                dist = np.sqrt(d2)
                cos = np.einsum("ij,ij->i", w, nrm) / dist
                ok &= cos > 0
                if ok.any():
                    idx = np.flatnonzero(ok)
                    leg1 = cross[idx] - x[idx]
                    l1 = np.linalg.norm(leg1, axis=1)
                    occ1 = occluded(scene, x[idx] + EPS * nrm[idx], leg1 / l1[:, None], device=device,
                                    tmax=l1 * (1 - 1e-4))
                    leg2 = P - cross[idx]
                    l2 = np.linalg.norm(leg2, axis=1)
                    occ2 = occluded(scene, cross[idx] + 1e-3 * leg2 / l2[:, None], leg2 / l2[:, None],
                                    device=device, tmax=l2 * (1 - 1e-4))
                    ok[idx] = ~(occ1 | occ2)
                E += np.where(ok, cos / d2, 0.0)[:, None] * I * refl
        elif isinstance(light, LuminaireLight):
            # a point source with the table's bilinear intensity towards x (shadow rays, no mirrors)
            w, d2, cos, lit = _shadow_ray(scene, x, nrm, np.asarray(light.position, float), device)
            cd = light.intensity(-w / np.sqrt(d2)[:, None])
            E += np.where(lit, cd * cos / d2, 0.0)[:, None] * light.watts_per_lumen()
        elif isinstance(light, AreaLight):
            Le = np.asarray(light.radiance, float)
            for tri in np.asarray(light.triangles, float):
                ln = np.cross(tri[1] - tri[0], tri[2] - tri[0])
                ln /= np.linalg.norm(ln)
                front = (x - tri[0]) @ ln > 0          # one-sided: x must be on the emitting side
                # the receiver's horizon: the shipped scenes keep every light above it
                E += np.where(front, _lambert_polygon(x, nrm, tri), 0.0)[:, None] * Le
        else:
            raise TypeError(f"unknown light {light!r}")
    L[v] += hits.throughput[v] * hits.albedo[v] / np.pi * E
    return L


# --- exact pixel coverage of lights seen directly -----------------------------------------------
def _clip_area(poly: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> float:
    """Area of the convex polygon ``poly`` (k, 2) inside the box [x0, x1] x [y0, y1]
    (Sutherland-Hodgman clipping, then the shoelace formula)."""
    pts = [tuple(p) for p in poly]
    for axis, bound, keep_less in ((0, x0, False), (0, x1, True), (1, y0, False), (1, y1, True)):
        out = []
        n = len(pts)
        for i in range(n):
            a, b = pts[i], pts[(i + 1) % n]
            ina = (a[axis] <= bound) if keep_less else (a[axis] >= bound)
            inb = (b[axis] <= bound) if keep_less else (b[axis] >= bound)
            if ina:
                out.append(a)
            if ina != inb:
                t = (bound - a[axis]) / (b[axis] - a[axis])
                out.append((a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])))
        pts = out
        if not pts:
            return 0.0
    p = np.array(pts)
    return 0.5 * abs(float(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(p[:, 1], np.roll(p[:, 0], -1))))


def emitter_coverage(scene: Scene, width: int, height: int) -> np.ndarray:
    """(H, W, 3) pixel average of the emission of the area lights the camera sees directly: each
    light triangle facing the camera is projected to the image (a pinhole maps it to a triangle)
    and clipped against every pixel, so a light smaller than a pixel is integrated exactly.
    Occlusion of the lights by other geometry is not handled (no shipped analytic scene has it)."""
    cam = scene.camera
    f, r, u = cam.frame()
    ty = np.tan(np.radians(cam.fov_y) / 2.0)
    tx = ty * width / height
    pos = np.asarray(cam.position, float)
    out = np.zeros((height, width, 3))
    for light in scene.lights:
        if not isinstance(light, AreaLight):
            continue
        for tri in np.asarray(light.triangles, float):
            ln = np.cross(tri[1] - tri[0], tri[2] - tri[0])
            if np.dot(pos - tri[0], ln) <= 0:
                continue                       # the camera sees its back (black) side
            v = tri - pos
            z = v @ f
            if np.any(z <= 0):
                raise ValueError(f"{scene.path}: a light straddles the camera plane")
            sx = (v @ r) / z / tx
            sy = (v @ u) / z / ty
            poly = np.stack([(sx + 1.0) * 0.5 * width, (1.0 - sy) * 0.5 * height], axis=1)
            lo = np.maximum(np.floor(poly.min(axis=0)).astype(int), 0)
            hi = np.minimum(np.ceil(poly.max(axis=0)).astype(int), [width, height])
            for py in range(lo[1], hi[1]):
                for px in range(lo[0], hi[0]):
                    a = _clip_area(poly, px, py, px + 1, py + 1)
                    out[py, px] += a * np.asarray(light.radiance, float)
    return out


# --- whole images -------------------------------------------------------------------------------
#: Scenes the direct-only evaluator is exact for (no diffuse interreflection by construction).
DIRECT_ONLY = ("point-plane", "fail-shadow", "fail-caustic", "fail-stripes", "fail-tiny-light")
#: Scenes with a closed form of their own.
CLOSED_FORM = ("sphere-point",)


def has_reference(scene: Scene) -> bool:
    return scene.name in DIRECT_ONLY + CLOSED_FORM


#: Scenes whose pixel average needs a finer grid across one image axis: (sx, sy).
SUPERSAMPLING = {"fail-stripes": (512, 2), "fail-shadow": 32, "fail-caustic": 32}


def reference_image(scene: Scene, width: int | None = None, height: int | None = None, mode: str = "sppm",
                    ss=None, device=None, chunk: int = 1 << 20, return_error: bool = False):
    """(H, W, 3) exact radiance of a closed-form scene: the pixel average (``mode='sppm'``, an
    ``ss x ss`` midpoint grid per pixel, default 16, or :data:`SUPERSAMPLING`'s grid) or the
    pixel-centre value (``mode='ppm'``). The emission
    of area lights seen directly is integrated exactly over each pixel (:func:`emitter_coverage`).
    ``photon_slots``-style truncation is not applied: sphere-point gets the full series.

    ``return_error=True`` returns ``(image, error)`` with ``error = |image - image at half the
    grid|``: the midpoint rule's error at a discontinuity halves with each doubling of the grid,
    so this is a conservative estimate of the image's own quadrature error (0 where L is smooth;
    on a pixel an edge crosses, up to about 1/(2 ss) of the local contrast)."""
    if not has_reference(scene):
        raise ValueError(f"{scene.name!r}: no closed form (known: {DIRECT_ONLY + CLOSED_FORM})")
    W = int(width or scene.camera.width)
    H = int(height or scene.camera.height)
    if ss is None:
        ss = SUPERSAMPLING.get(scene.name, 16)
    o, d = camera_rays(scene, W, H, ss, centre=(mode == "ppm"))
    exact_lights = mode != "ppm" and any(isinstance(li, AreaLight) for li in scene.lights)
    S = o.shape[2]
    o, d = o.reshape(-1, 3), d.reshape(-1, 3)
    out = np.zeros((len(o), 3))
    for a in range(0, len(o), chunk):
        b = min(len(o), a + chunk)
        hits = trace_camera(scene, o[a:b], d[a:b], device=device, primary_emission=not exact_lights)
        if scene.name == "sphere-point":
            s = np.asarray(scene.spheres, float)[0]
            I = np.asarray(scene.lights[0].intensity, float)
            L = hits.emitted.copy()
            L[hits.valid] += hits.throughput[hits.valid] * sphere_point_radiance(hits.albedo[hits.valid], I, s[3])
        else:
            L = direct_radiance(scene, hits, device=device)
        out[a:b] = L
    img = out.reshape(H, W, S, 3).mean(axis=2)
    if exact_lights:
        img += emitter_coverage(scene, W, H)
    if not return_error:
        return img
    if mode == "ppm":
        return img, np.zeros_like(img)
    sx_, sy_ = (ss, ss) if np.ndim(ss) == 0 else ss
    half = reference_image(scene, W, H, mode, (max(1, sx_ // 2), max(1, sy_ // 2)), device, chunk)
    return img, np.abs(img - half)


def reference_luminance(scene: Scene, width=None, height=None, mode="sppm", ss=None, device=None,
                        return_error: bool = False):
    """(H*W,) luminance of :func:`reference_image`, in the renderer's pixel order (and its
    quadrature error with ``return_error``)."""
    if return_error:
        img, err = reference_image(scene, width, height, mode, ss, device, return_error=True)
        return luminance(img).ravel(), luminance(err).ravel()
    return luminance(reference_image(scene, width, height, mode, ss, device)).ravel()


__all__ = ["point_plane_radiance", "point_plane_laplacian", "sphere_point_radiance", "camera_rays",
           "trace_camera", "direct_radiance", "reference_image", "reference_luminance", "has_reference",
           "luminance", "Hits", "emitter_coverage"]
