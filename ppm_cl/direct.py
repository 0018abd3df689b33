"""Direct light by shadow rays: exact for point-like lights, sampled for area lights.

Two users, one place for the light math: the sensors (fixed points, :class:`DirectLight` built
with them, :meth:`DirectLight.sample` per pass) and the image with ``direct_light = "rays"``
(the eye pass's diffuse hitpoints, which move every pass: :meth:`DirectLight.at` with the pass's
positions, normals and index; ``ppm_cl.render.Renderer.direct_term`` multiplies by the eye weight).

At a point x with unit normal n (the side it measures), a point-like light at p with radiant
intensity I(w) towards the unit direction w = (x - p) / d gives

    E = I(w) cos(eps) / d^2,        cos(eps) = n . (p - x) / d,

if nothing lies between (one shadow ray, ``ppm_cl.intersect.occluded`` on the render's device
BVH, ``t`` in ``(eps, d - eps)``; at the image's hitpoints ``intersect.visible_from_point``,
started from the eye pass's buffers on the device), and 0 within ``eps`` of the light (where no
shadow ray can be tested and ``1/d^2`` has no useful float32 value: a hitpoint at a light gives 0,
never inf). At sensor points this is computed once, in float64 on the host (the shadow ray
is the only float32 step and it only says yes or no), so on an unoccluded plane it equals the
closed form to float64 precision. An area light (uniform radiance L on triangles, emitting on
their winding side) is sampled each pass: ``m`` points y uniform over its area A (the triangle by
a stratified draw over the area CDF, the point uniform in it),

    E_pass = (A / m) sum_k L cos(theta_x) cos(theta_y) / |x - y|^2 V(x, y),

an unbiased estimate whose pass-to-pass spread enters the sensor bound like the photons' noise
(the per-pass sample is ``L_j = photon part + E_pass``; samples closer than ``eps`` to x add 0).
The random numbers come from numpy's Philox keyed by (stream, seed, pass), so a seed reproduces a
pass; the sensors and the image use different streams (:data:`AREA_STREAM`, :data:`IMAGE_STREAM`).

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
from .scene.types import AreaLight, PointLight, SpotLight

#: The numpy Philox streams of the area-light samples (keyed with the seed and the pass): at the
#: sensor points, and at the image's hitpoints.
AREA_STREAM = 0x5E4
IMAGE_STREAM = 0x5E5

Intensity = Callable[[np.ndarray], np.ndarray]


@dataclass
class PointSource:
    """A point-like light: ``intensity(w)`` is its radiant intensity (W/sr, RGB, (n, 3)) towards
    the unit directions ``w`` (n, 3) leaving ``position``."""

    position: np.ndarray
    intensity: Intensity
    isotropic: np.ndarray | None = None    # (3,) the same intensity towards every direction (a point light)


def _point(light: PointLight) -> PointSource:
    I = np.asarray(light.intensity, float)
    return PointSource(np.asarray(light.position, float), lambda w: np.broadcast_to(I, (len(w), 3)).copy(), I)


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
    whose exact part is computed once (:attr:`exact`, :meth:`sample`); any points per pass:
    :meth:`at`."""

    def __init__(self, scene, dscene, points: np.ndarray | None, normals: np.ndarray | None, eps: float,
                 area_samples: int):
        self.scene, self.dscene = scene, dscene
        self.eps = float(eps)
        self.area_samples = int(area_samples)
        self.sources = [point_source(li) for li in scene.lights]
        self.areas = [area_source(li) for li in scene.lights]
        self._tables = []
        for a in self.areas:
            if a is not None:
                t = np.asarray(a.triangles, float)
                areas = a.areas()
                e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
                n = np.cross(e1, e2)
                n /= np.linalg.norm(n, axis=-1, keepdims=True)
                self._tables.append(((t[:, 0].copy(), e1, e2, n), np.asarray(a.radiance, float), areas,
                                     np.cumsum(areas) / areas.sum(), float(areas.sum())))
        self.points = None if points is None else np.asarray(points, float)
        self.normals = None if normals is None else np.asarray(normals, float)
        self.exact = None if points is None else self.exact_at(self.points, self.normals)

    @property
    def has_area(self) -> bool:
        return bool(self._tables)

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

    def exact_at(self, points: np.ndarray, normals: np.ndarray, device_points: tuple | None = None) -> np.ndarray:
        """(P, 3): the point-like lights' direct light at ``points`` with ``normals``, exactly.
        ``device_points``: ``(pos, nrm)``, float4 device buffers on ``dscene``'s device holding the
        same P points (``nrm.w > 0`` where there is one: the eye pass's hitpoint buffers), so that
        the shadow rays start there (``intersect.visible_from_point``) instead of crossing over."""
        out = np.zeros((len(points), 3))
        for s in self.sources:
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
        if device_points is not None:                # the image's hot path: every pass, every pixel
            front &= self._device_visible(s.position, len(points), device_points)
            g = np.divide(cos, r2, out=np.zeros_like(r2), where=front)
            if s.isotropic is not None:
                return np.multiply(g[:, None], s.isotropic[None, :], out=out)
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
        if device_points is None:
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

    def area_at(self, points: np.ndarray, normals: np.ndarray, seed: int, pass_index: int,
                stream: int = AREA_STREAM) -> np.ndarray:
        """(P, 3): pass ``pass_index``'s unbiased estimate of the area lights' direct light at
        ``points`` with ``normals`` (``area_samples`` per point and light, Philox ``stream``)."""
        points, normals = np.asarray(points, float), np.asarray(normals, float)
        out = np.zeros((len(points), 3))
        if not self._tables or not len(points):
            return out
        rng = np.random.Generator(np.random.Philox(key=(int(stream) << 64) | (int(seed) << 32) | int(pass_index)))
        P, m = len(points), self.area_samples
        for (v0, e1, e2, tn), L, _, cdf, A in self._tables:
            strata = (np.arange(m)[None, :] + rng.random((P, m))) / m           # stratified over the area
            k = np.minimum(np.searchsorted(cdf, strata, side="right"), len(v0) - 1)
            u1, u2 = rng.random((P, m)), rng.random((P, m))
            su = np.sqrt(u1)
            b1, b2 = su * (1.0 - u2), su * u2
            y = v0[k] + b1[..., None] * e1[k] + b2[..., None] * e2[k]          # (P, m, 3) on triangle k
            ny = tn[k]                                                          # its unit (emitting) normal
            x = np.broadcast_to(points[:, None, :], y.shape)
            d = y - x
            r2 = np.einsum("...k,...k->...", d, d)
            r = np.sqrt(r2)
            near = r <= self.eps                                                # no ray to test, no finite 1/d^2
            r, r2 = np.where(near, 1.0, r), np.where(near, 1.0, r2)
            cx = np.einsum("...k,...k->...", d, np.broadcast_to(normals[:, None, :], d.shape)) / r
            cy = -np.einsum("...k,...k->...", d, ny) / r
            g = np.where((cx > GRAZING_COS) & (cy > GRAZING_COS) & ~near, cx * cy / r2, 0.0)
            sel = np.flatnonzero(g.ravel() > 0)
            if len(sel):
                vis = self._visible(x.reshape(-1, 3)[sel], y.reshape(-1, 3)[sel])
                gv = np.zeros(g.size)
                gv[sel[vis]] = g.ravel()[sel[vis]]
                g = gv.reshape(g.shape)
            out += (A / m) * g.sum(axis=1)[:, None] * L[None, :]
        return out

    def area_pass(self, seed: int, pass_index: int) -> np.ndarray:
        """(P, 3): this pass's unbiased estimate of the area lights' direct light at the fixed points."""
        return self.area_at(self.points, self.normals, seed, pass_index)

    def sample(self, seed: int, pass_index: int) -> np.ndarray:
        """(P, 3) direct light of pass ``pass_index`` at the fixed points: the exact part plus the area sample."""
        return self.exact + self.area_pass(seed, pass_index) if self._tables else self.exact.copy()

    def at(self, points: np.ndarray, normals: np.ndarray, seed: int, pass_index: int,
           stream: int = IMAGE_STREAM, device_points: tuple | None = None) -> np.ndarray:
        """(P, 3) direct irradiance of pass ``pass_index`` at any ``points`` with unit ``normals``
        (the side they receive on): the exact part (``device_points`` as for :meth:`exact_at`)
        plus the area sample (Philox ``stream``)."""
        out = self.exact_at(points, normals, device_points)
        if self._tables:
            out += self.area_at(points, normals, seed, pass_index, stream)
        return out


__all__ = ["PointSource", "point_source", "area_source", "emitter_rows", "DirectLight", "AREA_STREAM", "IMAGE_STREAM"]
