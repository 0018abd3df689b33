"""The in-memory scene: what the loader produces and the device buffers are made from.

Units: lengths in scene units (metres by convention), point and spot intensity in W/sr (RGB),
area-light radiance in W/(m^2 sr) (RGB), emitted power in W (RGB). Colours are linear RGB.

Geometry is flat: ``tri_verts`` (T, 3, 3) triangles and ``spheres`` (S, 4) centre + radius, each
with a material index. The global primitive id space is triangles ``[0, T)`` then spheres
``[T, T+S)``; the BVH, ``intersect`` and the kernels all use it. Area lights are emissive
triangles: they are part of ``tri_verts`` (with a material whose ``emission`` is their radiance)
and also listed in :class:`AreaLight` for photon emission.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..constants import EMITTER_AREA, EMITTER_POINT, EMITTER_SPOT, MATERIAL_KINDS  # noqa: F401
from ..layouts import MATERIAL

#: The smallest share of the total power an emitter row's scalar power is given in the device
#: table (see :meth:`Scene.emitters`): the kernel's total / scalar stays <= 2^40, finite in float32.
MIN_EMITTER_SHARE = 2.0 ** -40


@dataclass
class Material:
    name: str
    kind: str                      # diffuse | mirror | glass
    color: np.ndarray              # diffuse albedo, mirror reflectance or glass transmittance tint, RGB in [0, 1]
    ior: float = 1.5               # glass only
    emission: np.ndarray = field(default_factory=lambda: np.zeros(3))  # W/(m^2 sr), area lights only


@dataclass
class Camera:
    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray
    fov_y: float                   # vertical field of view, degrees
    width: int
    height: int

    def frame(self):
        """(forward, right, up) unit vectors; right points to the image's +x."""
        f = np.asarray(self.look_at, float) - np.asarray(self.position, float)
        f /= np.linalg.norm(f)
        r = np.cross(f, np.asarray(self.up, float))
        r /= np.linalg.norm(r)
        u = np.cross(r, f)
        return f, r, u


@dataclass
class PointLight:
    position: np.ndarray
    intensity: np.ndarray          # W/sr, RGB

    def power(self) -> np.ndarray:
        return 4.0 * np.pi * np.asarray(self.intensity, float)


@dataclass
class SpotLight:
    position: np.ndarray
    direction: np.ndarray          # unit vector
    intensity: np.ndarray          # W/sr on the axis, RGB
    cone_angle: float              # half angle, degrees; no light outside it
    falloff: float = 0.0           # I(theta) = intensity * cos(theta)^falloff inside the cone

    def cos_cone(self) -> float:
        """cos(cone_angle) as the device has it (float32, in the emitter table), as a float."""
        return float(np.float32(np.cos(np.radians(self.cone_angle))))

    def power(self) -> np.ndarray:
        """2 pi I (1 - c^(n+1)) / (n + 1) for the cone the device samples (c = :meth:`cos_cone`).

        ``1 - c^(n+1)`` is ``-expm1((n + 1) log1p(c - 1))`` (``c - 1`` is exact): no cancellation,
        so a narrow cone keeps its small power instead of 0 (which made the kernel's photon flux
        power / power = 0/0); and the normalisation is that of the float32 cone the photons really
        leave in, not of the exact angle (they differ by 1.7 % in solid angle at 0.1 degrees).
        A cone whose float32 cosine is 1 (below ~0.014 degrees) is empty: power 0.
        """
        n = float(self.falloff)
        frac = -np.expm1((n + 1.0) * np.log1p(self.cos_cone() - 1.0)) / (n + 1.0)
        return 2.0 * np.pi * np.asarray(self.intensity, float) * frac


@dataclass
class AreaLight:
    triangles: np.ndarray          # (K, 3, 3); emits on the side of the winding normal (v1-v0) x (v2-v0)
    radiance: np.ndarray           # W/(m^2 sr), RGB, uniform, one-sided

    def areas(self) -> np.ndarray:
        t = np.asarray(self.triangles, float)
        return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)

    def power(self) -> np.ndarray:
        return np.pi * self.areas().sum() * np.asarray(self.radiance, float)


@dataclass
class Scene:
    path: str
    camera: Camera
    materials: list[Material]
    tri_verts: np.ndarray          # (T, 3, 3) float32
    tri_mat: np.ndarray            # (T,) int32
    spheres: np.ndarray            # (S, 4) float32: centre xyz, radius
    sphere_mat: np.ndarray         # (S,) int32
    lights: list = field(default_factory=list)
    name: str = ""
    render_settings: dict = field(default_factory=dict)   # the scene file's [render] table, unchecked
    files: list = field(default_factory=list)   # every file the scene was read from: the scene, its meshes
    sensors: list = field(default_factory=list)  # ppm_cl.scene.sensors.Sensor: virtual illuminance grids

    # --- flat arrays for the device -------------------------------------------------
    @property
    def n_tris(self) -> int:
        return int(len(self.tri_verts))

    @property
    def n_prims(self) -> int:
        return int(len(self.tri_verts) + len(self.spheres))

    def prim_material(self) -> np.ndarray:
        return np.concatenate([np.asarray(self.tri_mat, np.int32), np.asarray(self.sphere_mat, np.int32)])

    def material_table(self) -> np.ndarray:
        """(M,) :data:`ppm_cl.layouts.MATERIAL` rows, at least one: color = [r, g, b, kind],
        emission = [emission r, g, b, ior]."""
        out = np.zeros(max(len(self.materials), 1), MATERIAL)
        for i, m in enumerate(self.materials):
            out["color"][i, :3] = m.color
            out["color"][i, 3] = MATERIAL_KINDS[m.kind]
            out["emission"][i, :3] = m.emission
            out["emission"][i, 3] = m.ior
        return out

    def emitters(self):
        """Every emitter as one row, and the CDF to pick them in proportion to power.

        Returns ``(table, cdf, total_power)``: ``table`` (E, 4, 4) float32 with rows
        [position or v0, type], [direction or edge1, cos cone], [edge2, falloff], [power RGB, scalar power];
        ``cdf`` (E,) float32 cumulative scalar power normalised to end at 1; ``total_power`` RGB float64.
        Scalar power is the mean of the RGB power. Area lights contribute one row per triangle.

        The table's scalar power is floored at :data:`MIN_EMITTER_SHARE` of the total: the photon
        kernel computes a photon's flux as ``power * (total / scalar power) / n``, and a row whose
        float32 scalar power is 0 (a tiny area-light triangle) would give 0 * inf = NaN if ever
        picked (the float32 CDF can give it a non-zero width). Such a row is picked with
        probability ~its share, so the floor changes the expected power by less than its share.
        """
        rows = []
        for light in self.lights:
            if isinstance(light, PointLight):
                rows.append(([*light.position, EMITTER_POINT], [0, 0, 0, 0], [0, 0, 0, 0], light.power()))
            elif isinstance(light, SpotLight):
                d = np.asarray(light.direction, float)
                d = d / np.linalg.norm(d)
                rows.append(([*light.position, EMITTER_SPOT], [*d, np.cos(np.radians(light.cone_angle))],
                             [0, 0, 0, light.falloff], light.power()))
            elif isinstance(light, AreaLight):
                t = np.asarray(light.triangles, float)
                for tri, area in zip(t, light.areas()):
                    rows.append(([*tri[0], EMITTER_AREA], [*(tri[1] - tri[0]), 0], [*(tri[2] - tri[0]), 0],
                                 np.pi * area * np.asarray(light.radiance, float)))
            else:
                raise TypeError(f"unknown light {light!r}")
        table = np.zeros((len(rows), 4, 4), np.float32)
        power = np.zeros((len(rows), 3))
        for i, (a, b, c, p) in enumerate(rows):
            table[i, 0], table[i, 1], table[i, 2] = a, b, c
            table[i, 3, :3] = p
            table[i, 3, 3] = np.mean(p)
            power[i] = p
        scalar = power.mean(axis=1)
        table[:, 3, 3] = np.maximum(scalar, MIN_EMITTER_SHARE * scalar.sum())
        cdf = np.cumsum(scalar) / max(scalar.sum(), 1e-300)
        if len(cdf):
            cdf[-1] = 1.0
        return table, cdf.astype(np.float32), power.sum(axis=0)

    def total_power(self) -> np.ndarray:
        return self.emitters()[2]

    def diffuse_area(self) -> float:
        """Total area of the diffuse surfaces with a non-zero albedo (where photons are stored)."""
        kinds = np.array([m.kind == "diffuse" and float(np.max(m.color)) > 0 for m in self.materials] or [False])
        t = np.asarray(self.tri_verts, float).reshape(-1, 3, 3)
        a = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
        area = float(a[kinds[np.asarray(self.tri_mat, int)]].sum()) if len(t) else 0.0
        if len(self.spheres):
            s = np.asarray(self.spheres, float)
            area += float((4 * np.pi * s[:, 3] ** 2)[kinds[np.asarray(self.sphere_mat, int)]].sum())
        return area

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = [np.asarray(self.tri_verts, float).reshape(-1, 3)]
        if len(self.spheres):
            s = np.asarray(self.spheres, float)
            pts += [s[:, :3] - s[:, 3:], s[:, :3] + s[:, 3:]]
        p = np.concatenate(pts) if sum(len(x) for x in pts) else np.zeros((1, 3))
        return p.min(axis=0), p.max(axis=0)
