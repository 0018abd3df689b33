"""Closed forms for sensor scenes: irradiance on a virtual plane, from first principles.

* a point light of intensity I at p: ``E = I cos(eps) / d^2`` (:func:`point_irradiance`);
* a spot light: ``I(theta) = I0 cos^n(theta)`` inside its cone, 0 outside (:func:`spot_irradiance`);
* a measured luminaire: the same with the file's candela I(w) (:func:`luminaire_irradiance`, lux);
* a uniform Lambertian rectangle of radiance L over a parallel plane: ``E = pi L F``, with F the
  configuration factor from a differential element to the rectangle, assembled from the textbook
  corner case (element under one corner of an a x b rectangle at distance c, X = a/c, Y = b/c)::

      F = 1/(2 pi) [ X/sqrt(1+X^2) atan(Y/sqrt(1+X^2)) + Y/sqrt(1+Y^2) atan(X/sqrt(1+Y^2)) ]

  by signed sums over the four rectangles that share the element's foot point
  (:func:`parallel_rectangle_irradiance`);
* a point light at the centre of a closed diffuse sphere (radius a, albedo rho): every wall point
  has the same radiance, so any point inside, facing any way, gets the same indirect irradiance
  ``E_ind = (I / a^2) sum_{k=1}^{K} rho^k`` (K bounces: ``rho (1 - rho^K) / (1 - rho)``; a photon path
  that stores at most ``photon_slots`` photons carries K = slots - 1 bounces past the plane)
  (:func:`sphere_indirect_irradiance`).
"""
from __future__ import annotations

import numpy as np


def point_irradiance(x, n, position, intensity) -> np.ndarray:
    """(P,) E = I cos(eps) / d^2 at points x (P, 3) with unit normals n (P, 3), unoccluded."""
    x, n = np.atleast_2d(np.asarray(x, float)), np.atleast_2d(np.asarray(n, float))
    w = np.asarray(position, float)[None, :] - x
    d2 = np.einsum("ij,ij->i", w, w)
    cos = np.einsum("ij,ij->i", w, n) / np.sqrt(d2)
    return np.where(cos > 0, float(intensity) * cos / d2, 0.0)


def spot_irradiance(x, n, position, axis, intensity, cos_cone: float, falloff: float) -> np.ndarray:
    """(P,) E = I0 cos^n(theta) cos(eps) / d^2 inside the cone cos(theta) >= cos_cone, else 0."""
    x = np.atleast_2d(np.asarray(x, float))
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    w = x - np.asarray(position, float)[None, :]
    c = (w @ a) / np.linalg.norm(w, axis=1)
    f = np.where(c >= cos_cone, np.maximum(c, 0.0) ** falloff, 0.0)
    return f * point_irradiance(x, n, position, intensity)


def luminaire_irradiance(x, n, light) -> np.ndarray:
    """(P,) lux at points x (P, 3) with unit normals n from a measured luminaire (LuminaireLight):
    ``179 lm/W x (w . I(w) x W/lm) cos(eps) / d^2`` with I the file's candela towards each point,
    i.e. plainly ``I_cd(w) cos(eps) / d^2`` for a white luminaire, unoccluded."""
    x = np.atleast_2d(np.asarray(x, float))
    d = x - np.asarray(light.position, float)[None, :]
    r = np.linalg.norm(d, axis=1)
    w = d / r[:, None]
    cos = -np.einsum("ij,ij->i", w, np.atleast_2d(np.asarray(n, float)))
    cd = np.asarray(light.intensity(w), float).reshape(-1)
    return np.where(cos > 0, cd * cos / r ** 2, 0.0)


def corner_factor(a, b, c) -> np.ndarray:
    """Configuration factor from a differential element to a parallel a x b rectangle at distance
    c, the element facing it and under one of its corners (signed: negative a or b give the
    signed factor used by :func:`parallel_rectangle_irradiance`)."""
    X, Y = np.asarray(a, float) / c, np.asarray(b, float) / c
    sx, sy = np.sqrt(1.0 + X * X), np.sqrt(1.0 + Y * Y)
    return (X / sx * np.arctan(Y / sx) + Y / sy * np.arctan(X / sy)) / (2.0 * np.pi)


def parallel_rectangle_irradiance(x, corner, u, v, radiance) -> np.ndarray:
    """(P,) irradiance at points x (P, 3) on a plane parallel to the uniform Lambertian rectangle
    corner + s u + t v (u, v perpendicular), the points facing it: pi L F, F by corner sums."""
    x = np.atleast_2d(np.asarray(x, float))
    c0, u, v = (np.asarray(a, float) for a in (corner, u, v))
    lu, lv = np.linalg.norm(u), np.linalg.norm(v)
    e1, e2 = u / lu, v / lv
    nrm = np.cross(e1, e2)
    rel = x - c0[None, :]
    c = np.abs(rel @ nrm)
    s, t = rel @ e1, rel @ e2              # the foot point in the rectangle's frame
    # [0, lu] x [0, lv] seen from the foot (s, t) is [-s, lu - s] x [-t, lv - t]: split at the foot
    # into four corner rectangles; the corner factor is odd in each extent, so the signs take care
    # of feet outside the rectangle
    F = sum(corner_factor(a, b, c) for a in (lu - s, s) for b in (lv - t, t))
    return np.pi * float(radiance) * F


def sphere_indirect_irradiance(intensity: float, radius: float, albedo: float, bounces: int | None = None) -> float:
    """Indirect irradiance anywhere inside a diffuse sphere with a point light at its centre."""
    rho = float(albedo)
    e_d = float(intensity) / radius ** 2
    if bounces is None:
        return e_d * rho / (1.0 - rho)
    return e_d * rho * (1.0 - rho ** int(bounces)) / (1.0 - rho)


def scene_sensor_lux(scene, sensor) -> np.ndarray | None:
    """(P,) lux (or W/m^2 x 179 for an irradiance sensor) at every point of ``sensor`` from the
    closed forms above, times the sensor's maintenance factor; ``None`` where the scene has
    geometry (nothing then is closed-form) or an area light that is not one parallel rectangle
    facing the sensor. Each light counts by the luminance of its RGB (so a coloured light
    gives the lux ppm-cl reports, with its Rec. 709 weights)."""
    from ..constants import LUMINANCE_WEIGHTS
    from ..photometry import LUMINOUS_EFFICACY
    from ..scene.types import AreaLight, LuminaireLight, PointLight, SpotLight

    area_tris = sum(len(l.triangles) for l in scene.lights if isinstance(l, AreaLight))
    if len(scene.spheres) or len(scene.tri_verts) != area_tris:
        return None
    x = sensor.world()
    n = np.broadcast_to(np.asarray(sensor.normal, float), x.shape)
    w = np.asarray(LUMINANCE_WEIGHTS, float)
    E = np.zeros(len(x))
    for light in scene.lights:
        if isinstance(light, PointLight):
            E += LUMINOUS_EFFICACY * point_irradiance(x, n, light.position, float(np.asarray(light.intensity) @ w))
        elif isinstance(light, SpotLight):
            E += LUMINOUS_EFFICACY * spot_irradiance(x, n, light.position, light.direction,
                                                     float(np.asarray(light.intensity) @ w), light.cos_cone(),
                                                     light.falloff)
        elif isinstance(light, LuminaireLight):
            E += luminaire_irradiance(x, n, light)
        elif isinstance(light, AreaLight):
            t = np.asarray(light.triangles, float)
            if len(t) != 2:
                return None
            corner, u, v = t[0, 0], t[0, 1] - t[0, 0], t[1, 2] - t[0, 0]
            nrm = np.cross(u, v)
            if abs(np.dot(u, v)) > 1e-9 * np.dot(u, u) or np.linalg.norm(np.cross(nrm, sensor.normal)) > 1e-9 * np.linalg.norm(nrm):
                return None
            E += LUMINOUS_EFFICACY * parallel_rectangle_irradiance(x, corner, u, v, float(np.asarray(light.radiance) @ w))
        else:
            return None
    return E * float(sensor.maintenance_factor)


__all__ = ["scene_sensor_lux", "point_irradiance", "spot_irradiance", "luminaire_irradiance", "corner_factor", "parallel_rectangle_irradiance",
           "sphere_indirect_irradiance"]
