"""Direct light by shadow rays: exact for point-like lights, sampled for area lights.

Two users, one class: the sensors (fixed points, :class:`DirectLight` built with them,
:meth:`DirectLight.sample` per pass) and the image with ``direct_light = "rays"`` (the eye pass's
diffuse hitpoints, which move every pass: :meth:`DirectLight.image` on the eye pass's device
buffers; ``ppm_cl.render.Renderer.direct_term`` multiplies by the eye weight).

At a point x with unit normal n (the side it measures), a point-like light at p with radiant
intensity I(w) towards the unit direction w = (x - p) / d gives

    E = I(w) cos(eps) / d^2,        cos(eps) = n . (p - x) / d,

if nothing lies between (one shadow ray on the render's device BVH, ``t`` in ``(eps, d - eps)``),
and 0 within ``eps`` of the light (where no shadow ray can be tested and ``1/d^2`` has no useful
float32 value: a hitpoint at a light gives 0, never inf). At sensor points this is computed once,
in float64 on the host (the shadow ray, ``ppm_cl.intersect.occluded``, is the only float32 step
and it only says yes or no), so on an unoccluded plane it equals the closed form to float64
precision. At the image's hitpoints, which are float32 kernel results anyway, the kernel
``direct_point`` (``cl/trace.cl``) computes it in float32 from the eye
pass's buffers (point and spot lights, and measured luminaires with their bilinear candela
table); a light whose intensity is any other host function stays float64 on the host with its
shadow rays started on the device (``intersect.visible_from_point``). An area light (uniform
radiance L on triangles, emitting on their winding side) is sampled each pass: ``m`` points y uniform over its area A (the triangle by
a stratified draw over the area CDF, the point uniform in it),

    E_pass = (A / m) sum_k L cos(theta_x) cos(theta_y) / |x - y|^2 V(x, y),

an unbiased estimate whose pass-to-pass spread enters the sensor bound like the photons' noise
(the per-pass sample is ``L_j = photon part + E_pass``; samples closer than ``eps`` to x add 0).
The sampling runs in the same kernel, for the image and for the sensors; its random numbers are
Philox keyed by (seed, pass) and counted by (point, stream) (``cl/rng.h``), so a seed reproduces a
pass on any device; the sensors and the image use different streams (:data:`AREA_STREAM`,
:data:`IMAGE_STREAM`).

**The light interface.** Every light kind plugs in through :func:`point_source`: a function of the
light that returns a :class:`PointSource` -- a position and ``intensity(w) -> (n, 3)`` W/sr
towards unit directions ``w`` leaving the light -- or ``None`` for lights that are not point-like
(area lights: :func:`area_source`). Point and spot lights are implemented here; a luminaire (or
any light object) plugs in by either having a ``radiant_intensity(w)`` method (W/sr, RGB) or the
``intensity(w)`` (cd) and ``watts_per_lumen()`` pair of ``ppm_cl.scene.types.LuminaireLight``.
A light none of these recognises gets its direct light from photons instead (its emitter rows
keep their first-segment plane crossings and first-hit photons, :meth:`DirectLight.shadowed_rows`,
``DeviceScene.set_shadowed``): never counted twice, never dropped.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .constants import GRAZING_COS
from .scene.types import AreaLight, LuminaireLight, PointLight, SpotLight

#: The Philox stream tags of the area-light samples (cl/rng.h; keyed with the seed and the pass,
#: counted by the point): at the sensor points, and at the image's hitpoints.
AREA_STREAM = 0x5E4
IMAGE_STREAM = 0x5E5

Intensity = Callable[[np.ndarray], np.ndarray]


@dataclass
class PointSource:
    """A point-like light: ``intensity(w)`` is its radiant intensity (W/sr, RGB, (n, 3)) towards
    the unit directions ``w`` (n, 3) leaving ``position``."""

    position: np.ndarray
    intensity: Intensity


def _point(light: PointLight) -> PointSource:
    I = np.asarray(light.intensity, float)
    return PointSource(np.asarray(light.position, float), lambda w: np.broadcast_to(I, (len(w), 3)).copy())


def _spot(light: SpotLight) -> PointSource:
    """I(theta) = I0 cos^n(theta) inside the cone the device samples (float32 cos(cone), as the
    photons and the light's power normalisation use), 0 outside."""
    I0 = np.asarray(light.intensity, float)
    axis = np.asarray(light.direction, float)
    axis = axis / np.linalg.norm(axis)
    c_max, n = light.cos_cone(), float(light.falloff)

    def intensity(w):
        c = np.asarray(w, float) @ axis
        f = np.where(c >= c_max, np.maximum(c, 0.0) ** n if n else 1.0, 0.0)
        return f[:, None] * I0[None, :]
    return PointSource(np.asarray(light.position, float), intensity)


def point_source(light) -> PointSource | None:
    """The light as a :class:`PointSource`, or None if it is not point-like or not known here
    (see the module docstring: this is where luminaires plug in)."""
    if isinstance(light, PointLight):
        return _point(light)
    if isinstance(light, SpotLight):
        return _spot(light)
    pos = getattr(light, "position", None)
    if pos is None:
        return None
    if callable(getattr(light, "radiant_intensity", None)):
        return PointSource(np.asarray(pos, float), lambda w: np.asarray(light.radiant_intensity(w), float).reshape(-1, 3))
    if callable(getattr(light, "intensity", None)) and callable(getattr(light, "watts_per_lumen", None)):
        wpl = np.asarray(light.watts_per_lumen(), float).reshape(3)
        return PointSource(np.asarray(pos, float),
                           lambda w: np.asarray(light.intensity(w), float).reshape(-1)[:, None] * wpl[None, :])
    return None


def area_source(light) -> AreaLight | None:
    return light if isinstance(light, AreaLight) else None


def emitter_rows(light) -> int:
    """How many rows of ``Scene.emitters()`` this light has (one per area-light triangle, else one)."""
    return len(light.triangles) if isinstance(light, AreaLight) else 1


class DirectLight:
    """The direct light from every light of ``scene``, with shadow rays on ``dscene`` (a
    DeviceScene); ``eps`` is the rays' offset, ``area_samples`` the samples per point, area light
    and pass. ``points`` (P, 3) with unit ``normals`` (P, 3), or None: fixed points (the sensors),
    whose exact part is computed once (:attr:`exact`, :meth:`sample`); the image's hitpoints, which
    move every pass: :meth:`image`.

    Where the kernels do the work: point and spot lights, measured luminaires and every area light
    are evaluated by ``direct_point`` and ``direct_area`` (``cl/trace.cl``) at
    points already on the device, in float32, one launch per light and pass for the whole image
    (the lights in kernel arguments, an area light's triangles in a
    :data:`ppm_cl.layouts.AREA_TRIANGLE` table, a luminaire's C and gamma angles and candela as
    floats). A light whose intensity is any other host function (a ``radiant_intensity`` object)
    is evaluated on the host in float64 with its shadow rays on the device (:meth:`from_point`).
    At 512x384 this cut the direct term from 44 to 25 ms a pass on smallppm, 79 to 21 on
    cornell-caustics and 148 to 37 on the two luminaires of scenes/luminaires.toml
    (docs/performance.md, "Round four"). The sensors' exact
    part is host float64 for every point-like light (computed once: an unoccluded plane equals the
    closed form to float64 precision); their area part is the kernel's, at their own points, with
    the stream :data:`AREA_STREAM` (the image's is :data:`IMAGE_STREAM`)."""

    def __init__(self, scene, dscene, points: np.ndarray | None, normals: np.ndarray | None, eps: float,
                 area_samples: int):
        from .layouts import AREA_TRIANGLE
        self.scene, self.dscene = scene, dscene
        self.eps = float(eps)
        self.area_samples = int(area_samples)
        self.sources = [point_source(li) for li in scene.lights]
        self.areas = [area_source(li) for li in scene.lights]
        #: the point-like sources the kernels do not evaluate (host intensity functions)
        self.host_sources = [s for li, s in zip(scene.lights, self.sources)
                             if s is not None and not isinstance(li, (PointLight, SpotLight, LuminaireLight))]
        #: ``direct_point``'s arguments per point-like light the kernel evaluates: position (w 0),
        #: ax, ay, az, rgb (float4 each), nc, ng, and its table (float32, or None). A point or spot
        #: light: ax its axis (w: falloff exponent), rgb its intensity (w: the cone's cosine, -2 for
        #: none), nc = ng = 0; a measured luminaire: ax, ay, az its local +X, +Y, +Z, rgb its W/sr
        #: per cd, nc and ng its C and gamma counts, table [C angles, gamma angles, candela].
        self._point_args, self._point_tables = [], []
        for li, s in zip(scene.lights, self.sources):
            if s is None or not isinstance(li, (PointLight, SpotLight, LuminaireLight)):
                continue
            pos, ax, ay, az, rgb = (np.zeros(4, np.float32) for _ in range(5))
            pos[:3] = li.position
            table, nc, ng = None, 0, 0
            if isinstance(li, LuminaireLight):
                for f, k in zip((ax, ay, az), range(3)):
                    f[:3] = np.asarray(li.frame, float)[:, k]
                rgb[:3] = li.watts_per_lumen()
                ph = li.photometry
                nc, ng = len(ph.c_angles), len(ph.gamma_angles)
                table = np.concatenate([ph.c_angles, ph.gamma_angles, np.asarray(ph.candela).ravel()]).astype(np.float32)
            else:
                rgb[:3], rgb[3] = li.intensity, -2.0
                if isinstance(li, SpotLight):
                    d = np.asarray(li.direction, float)
                    ax[:3], ax[3] = d / np.linalg.norm(d), float(li.falloff)
                    rgb[3] = np.float32(li.cos_cone())             # what the photons' sampler uses
            self._point_args.append((pos, ax, ay, az, rgb, np.int32(nc), np.int32(ng)))
            self._point_tables.append(table)
        #: ``direct_area``'s per light: radiance (w: total area), first triangle row, triangle count
        self._area_args, tris = [], []
        for a in self.areas:
            if a is None:
                continue
            t = np.asarray(a.triangles, float)
            ar = a.areas()
            e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
            nn = np.cross(e1, e2)
            tt = np.zeros(len(t), AREA_TRIANGLE)
            tt["v0"][:, :3], tt["e1"][:, :3], tt["e2"][:, :3] = t[:, 0], e1, e2
            tt["normal"][:, :3] = nn / np.linalg.norm(nn, axis=-1, keepdims=True)
            tt["v0"][:, 3] = np.cumsum(ar) / ar.sum()
            rad = np.zeros(4, np.float32)
            rad[:3], rad[3] = a.radiance, float(ar.sum())
            self._area_args.append((rad, np.int32(sum(len(x) for x in tris)), np.int32(len(t))))
            tris.append(tt)
        self._triangle_table = np.concatenate(tris) if tris else np.zeros(1, AREA_TRIANGLE)
        self._device = None
        self.points = None if points is None else np.asarray(points, float)
        self.normals = None if normals is None else np.asarray(normals, float)
        self.exact = None if points is None else self.exact_at(self.points, self.normals)
        self._fixed_points = None

    @property
    def has_area(self) -> bool:
        return bool(self._area_args)

    def shadowed_rows(self) -> np.ndarray:
        """(E,) int32 per emitter row of ``Scene.emitters()``: 1 where this class computes the
        light's direct part (so photons leaving that row skip their first segment's crossings,
        or their first diffuse hit: ``DeviceScene.set_shadowed``)."""
        flags = []
        for li, s, a in zip(self.scene.lights, self.sources, self.areas):
            flags += [int(s is not None or a is not None)] * emitter_rows(li)
        return np.asarray(flags, np.int32)

    def _visible(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(n,) bool: nothing between x and y (each (n, 3)) but their ends."""
        from .intersect import occluded
        d = y - x
        r = np.linalg.norm(d, axis=1)
        if not len(r):
            return np.zeros(0, bool)
        rel = self.eps / np.maximum(r, 1e-300)
        return ~occluded(self.dscene, x, d, tmin=rel, tmax=np.maximum(1.0 - rel, 0.0))

    def exact_at(self, points: np.ndarray, normals: np.ndarray, device_points: tuple | None = None,
                 sources=None) -> np.ndarray:
        """(P, 3): the point-like lights' direct light at ``points`` with ``normals``, exactly, in
        float64 on the host (``sources``: these of :attr:`sources`, default all). ``device_points``:
        ``(pos, nrm)``, float4 device buffers on ``dscene``'s device holding the same P points
        (``nrm.w > 0`` where there is one: the eye pass's hitpoint buffers), so that the shadow
        rays start there (``intersect.visible_from_point``) instead of crossing over."""
        out = np.zeros((len(points), 3))
        for s in (self.sources if sources is None else sources):
            if s is not None:
                out += self.from_point(s, points, normals, device_points)
        return out

    def from_point(self, s: PointSource, points: np.ndarray | None = None, normals: np.ndarray | None = None,
                   device_points: tuple | None = None) -> np.ndarray:
        """(P, 3): E = I(w) cos(eps) / d^2 where the light is seen, exactly (float64); at
        ``points`` (default: this object's; ``device_points`` as for :meth:`exact_at`)."""
        points = self.points if points is None else np.asarray(points, float)
        normals = self.normals if normals is None else np.asarray(normals, float)
        d = s.position[None, :] - points
        r2 = np.einsum("ij,ij->i", d, d)
        r = np.sqrt(r2)
        cos = np.einsum("ij,ij->i", d, normals) / np.maximum(r, 1e-300)
        out = np.zeros((len(points), 3))
        front = (cos > GRAZING_COS) & (r > self.eps)
        if device_points is not None:                # the image's host-evaluated lights: rays from its buffers
            front &= self._device_visible(s.position, len(points), device_points)
            g = np.divide(cos, r2, out=np.zeros_like(r2), where=front)
            idx = np.flatnonzero(front)
            w = d[idx]
            w /= -r[idx, None]                           # from the light towards the points
            out[idx] = s.intensity(w) * g[idx, None]
            return out
        if not front.any():
            return out
        idx = np.flatnonzero(front)
        w = -d[idx] / r[idx, None]                       # from the light towards the points
        I = s.intensity(w)
        lit = np.any(I > 0, axis=1)
        idx, I = idx[lit], I[lit]
        vis = self._visible(points[idx], np.broadcast_to(s.position, (len(idx), 3)))
        idx, I = idx[vis], I[vis]
        out[idx] = I * (cos[idx] / r2[idx])[:, None]
        return out

    def _device_visible(self, target: np.ndarray, n: int, device_points: tuple) -> np.ndarray:
        from .intersect import visible_from_point
        buf = getattr(self, "_vis_buf", None)
        if buf is None or buf.size < n:
            buf = self._vis_buf = self.dscene.device.empty(max(n, 1))
        return visible_from_point(self.dscene, *device_points, n, target, self.eps, buf)

    def kernel_irradiance(self, device_points: tuple, n: int, seed: int = 0, pass_index: int = 0,
                          stream: int = IMAGE_STREAM, points: bool = True, area: bool = True,
                          out=None) -> np.ndarray | None:
        """(n, 3) float64: ``direct_point`` and ``direct_area`` (cl/trace.cl), one launch per light,
        at the ``n`` points of ``device_points`` (as for :meth:`exact_at`): the point, spot and
        luminaire lights exactly (``points``) plus pass ``pass_index``'s sample of the area lights
        (``area``; Philox keyed by (seed, pass), counted by (point, ``stream``)). 0 where ``nrm.w``
        is not positive. With ``out`` (a device buffer of ``n`` float4) the irradiance stays there,
        unread, and None is returned (the image's device sums read it: ppm_cl/device_sums.py)."""
        launches = ([("p", k) for k in range(len(self._point_args))] if points else []) + \
                   ([("a", a) for a in self._area_args] if area else [])
        n = int(n)
        if out is not None and n and not launches:
            import pyopencl as cl
            cl.enqueue_fill_buffer(self.dscene.device.queue, out, np.float32(0), 0, 16 * n)
            return None
        if not n or not launches:
            return np.zeros((n, 3))
        dev, ds = self.dscene.device, self.dscene
        if self._device is None or self._device[0] is not dev:
            tri = dev.to_device(self._triangle_table)
            self._device = (dev, tri, {}, [tri if t is None else dev.to_device(t) for t in self._point_tables])
        _, tri, outs, tables = self._device                 # (a point light's table: any buffer, unread)
        keep = out is not None
        if not keep:
            out = outs.get(n)
            if out is None:
                out = outs[n] = dev.empty(16 * n)
        eps = np.float32(self.eps)
        for k, (kind, a) in enumerate(launches):
            add = np.int32(k > 0)
            if kind == "p":
                dev.launch(dev.kernel("trace.cl", "direct_point"), n, *ds.scene_args, *device_points,
                           *self._point_args[a], tables[a], eps, add, out)
            else:
                dev.launch(dev.kernel("trace.cl", "direct_area"), n, *ds.scene_args, *device_points, *a, tri,
                           np.int32(self.area_samples), eps, np.uint32(seed), np.uint32(pass_index),
                           np.uint32(stream), add, out)
        if keep:
            return None
        return dev.read(out, (n, 4), np.float32)[:, :3].astype(np.float64)

    def image(self, device_points: tuple, n: int, seed: int, pass_index: int, points: bool = True,
              area: bool = True, host_points: tuple | None = None) -> np.ndarray:
        """(n, 3) float64 direct irradiance at the image's ``n`` hitpoints (``device_points``: the
        eye pass's buffers): :meth:`kernel_irradiance` with :data:`IMAGE_STREAM`, plus, with
        ``points``, the host-evaluated lights (:attr:`host_sources`) at ``host_points`` =
        (positions, normals) (P, 3) each, which they need."""
        out = self.kernel_irradiance(device_points, n, seed, pass_index, IMAGE_STREAM, points, area)
        if points and self.host_sources:
            pts, nrm = host_points
            out += self.exact_at(pts, nrm, device_points, self.host_sources)
        return out

    def area_pass(self, seed: int, pass_index: int) -> np.ndarray:
        """(P, 3): this pass's unbiased estimate of the area lights' direct light at the fixed
        points (the kernel's sample, stream :data:`AREA_STREAM`)."""
        P = len(self.points)
        if self._fixed_points is None:
            dev = self.dscene.device
            pos, nrm = np.zeros((P, 4), np.float32), np.zeros((P, 4), np.float32)
            pos[:, :3], nrm[:, :3], nrm[:, 3] = self.points, self.normals, 1.0
            self._fixed_points = (dev.to_device(pos), dev.to_device(nrm))
        return self.kernel_irradiance(self._fixed_points, P, seed, pass_index, AREA_STREAM, points=False)

    def sample(self, seed: int, pass_index: int) -> np.ndarray:
        """(P, 3) direct light of pass ``pass_index`` at the fixed points: the exact part plus the area sample."""
        return self.exact + self.area_pass(seed, pass_index) if self.has_area else self.exact.copy()


__all__ = ["PointSource", "point_source", "area_source", "emitter_rows", "DirectLight", "AREA_STREAM", "IMAGE_STREAM"]
