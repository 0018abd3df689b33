"""The in-memory scene: what the loader produces and the device buffers are made from.

Units: lengths in scene units (metres by convention), point and spot intensity in W/sr (RGB),
area-light radiance in W/(m^2 sr) (RGB), emitted power in W (RGB). Colours are linear RGB.
Lights given photometrically (cd, lm, cd/m^2) are converted to these units by the loader with
:func:`ppm_cl.photometry.photometric_to_radiometric` (the one conversion: ``rgb = value / K *
colour / luminance(colour)``, K = :data:`ppm_cl.photometry.LUMINOUS_EFFICACY` = 179 lm/W), so
every light below is radiometric; a :class:`LuminaireLight` keeps its candela table (cd) and
converts with the same function (:meth:`LuminaireLight.watts_per_lumen`).

Geometry is flat: ``tri_verts`` (T, 3, 3) triangles and ``spheres`` (S, 4) centre + radius, each
with a material index; mirror and glass meshes may add per-corner shading normals
(``tri_normals``). The global primitive id space is triangles ``[0, T)`` then spheres
``[T, T+S)``; the BVH, ``intersect`` and the kernels all use it. Area lights are emissive
triangles: they are part of ``tri_verts`` (with a material whose ``emission`` is their radiance)
and also listed in :class:`AreaLight` for photon emission.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..constants import (EMITTER_AREA, EMITTER_LUMINAIRE, EMITTER_POINT, EMITTER_SPOT,  # noqa: F401
                         LUMINAIRE_HEADER, MATERIAL_KINDS)
from ..layouts import MATERIAL
from ..photometry import Photometry, photometric_to_radiometric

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


@dataclass(eq=False)
class LuminaireLight:
    """A measured luminaire (IES LM-63 or EULUMDAT), emitting from the point ``position``.

    ``photometry`` is its candela table (cd, type C, already scaled by the scene's multiplier,
    maintenance factor and target flux; :func:`ppm_cl.photometry.load_luminaire`), ``frame`` the
    3x3 matrix whose columns are the world directions of the luminaire's local +X (C = 0), +Y
    (C = 90) and +Z (zenith; gamma = 0 is -Z, the aim) from
    :func:`ppm_cl.photometry.luminaire_frame`, ``colour`` its linear RGB normalised to luminance 1.
    Its radiant intensity towards a world direction w is ``I(C, gamma) * watts_per_lumen()``
    (W/sr, RGB), with I bilinear in (C, gamma); the luminous dimensions in the file are not used
    (the light is a point: docs/scene-format.md)."""

    position: np.ndarray
    frame: np.ndarray
    photometry: Photometry
    colour: np.ndarray = field(default_factory=lambda: np.ones(3))
    file: str = ""

    def watts_per_lumen(self) -> np.ndarray:
        """RGB W per lm (and W/sr per cd) of this light's colour: the one photometric conversion."""
        return photometric_to_radiometric(1.0, self.colour)

    def flux(self) -> float:
        """Luminous flux (lm): the exact integral of the bilinear candela table."""
        return self.photometry.flux()

    def power(self) -> np.ndarray:
        """Radiant flux, RGB W."""
        return self.flux() * self.watts_per_lumen()

    def to_local(self, d) -> np.ndarray:
        """World directions (..., 3) in the luminaire frame. (einsum, not ``@``: with many
        directions -- the image's hitpoints every pass with ``direct_light = "rays"`` -- a BLAS
        matmul of (n, 3) by (3, 3) took 148 ms against einsum's 9 at n = 196608 on the 2-core test
        machine under load, its threads competing with PoCL's.)"""
        return np.einsum("...k,kj->...j", np.asarray(d, float), np.asarray(self.frame, float))

    def intensity(self, d) -> np.ndarray:
        """Luminous intensity (cd) towards world directions (..., 3)."""
        return self.photometry.intensity_local(self.to_local(d))

    def table(self) -> np.ndarray:
        """This luminaire's part of the device's luminaire table (float64; see :func:`luminaire_table`)."""
        st = self.photometry.sampling_table()
        nc, ng = st.c_edges.size, st.gamma_edges.size
        inorm = np.asarray(self.photometry.candela, float) / st.flux       # cd / lm = 1/sr
        half = 0.5 * st.gamma_edges           # 1 -+ cos g as 2 sin^2(g/2), 2 cos^2(g/2): exact near both poles
        return np.concatenate([[nc, ng], st.c_edges, st.gamma_edges, 2.0 * np.sin(half) ** 2, 2.0 * np.cos(half) ** 2,
                               st.marginal_cdf, st.conditional_cdf.ravel(), inorm.ravel(), st.cell_pdf.ravel()])


def luminaire_table_size(n_c: int, n_g: int) -> int:
    """Floats of one luminaire's entry in the luminaire table (``cl/sampling.h`` reads the same)."""
    return LUMINAIRE_HEADER + 2 * n_c + 3 * n_g + (n_c - 1) * n_g + n_c * n_g + (n_c - 1) * (n_g - 1)


#: Luminaire table offsets are carried as float32 in the emitter row: exact below 2^24.
MAX_LUMINAIRE_TABLE = 1 << 24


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
    #: every file the scene loaded (meshes, luminaires), resolved, each once, in the order first
    #: loaded: what a checkpoint must hash besides the scene file itself
    files: list[Path] = field(default_factory=list)
    #: Shading normals: None (every triangle flat, the default), or (T, 3, 3) float32 unit corner
    #: normals, [t, i] at vertex i of triangle t, turned to the side of the winding normal; an
    #: all-zero row marks a flat triangle. Only mirror and glass triangles have them (the loader
    #: refuses them on diffuse meshes); the device interpolates them with the hit's barycentrics.
    tri_normals: np.ndarray | None = None
    sensors: list = field(default_factory=list)  # ppm_cl.scene.sensors.Sensor: virtual illuminance grids

    # --- flat arrays for the device -------------------------------------------------
    @property
    def n_tris(self) -> int:
        return int(len(self.tri_verts))

    @property
    def n_smooth(self) -> int:
        """How many triangles have shading normals."""
        if self.tri_normals is None:
            return 0
        return int(np.any(np.asarray(self.tri_normals).reshape(-1, 9) != 0, axis=1).sum())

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

    def luminaire_table(self) -> tuple[np.ndarray, list[int]]:
        """The luminaires' sampling tables, one after the other, as the device reads them: a flat
        float32 array and the offset of each :class:`LuminaireLight` (in ``self.lights`` order).

        One luminaire's entry at offset ``o`` (floats): ``nC, nG``, then the C edges (nC, radians),
        the gamma edges (nG, radians), ``1 - cos`` and ``1 + cos`` of them (nG each, as
        2 sin^2(g/2) and 2 cos^2(g/2), so that float32 keeps sin g and g exact near the nadir and
        the zenith, where 1 - cos^2 would cancel), the marginal CDF over the C columns
        (nC), the conditional CDFs over gamma ((nC - 1) x nG, column-major by C), the candela
        divided by the table's flux (nC x nG, 1/sr), and the cell pdf ((nC - 1) x (nG - 1), 1/sr),
        all from :class:`ppm_cl.photometry.SamplingTable`. At least one float (OpenCL has no
        empty buffers)."""
        parts, offsets, n = [], [], 0
        for light in self.lights:
            if isinstance(light, LuminaireLight):
                t = light.table()
                offsets.append(n)
                parts.append(t)
                n += t.size
        if n >= MAX_LUMINAIRE_TABLE:
            raise ValueError(f"the luminaire tables hold {n} floats: at most {MAX_LUMINAIRE_TABLE - 1} "
                             f"(offsets travel as float32)")
        out = np.concatenate(parts).astype(np.float32) if parts else np.zeros(1, np.float32)
        return out, offsets

    def luminaire_offsets(self) -> list[int]:
        """The offset of each luminaire's entry in :meth:`luminaire_table` (without building it)."""
        out, n = [], 0
        for light in self.lights:
            if isinstance(light, LuminaireLight):
                p = light.photometry
                out.append(n)
                n += luminaire_table_size(p.c_angles.size, p.gamma_angles.size)
        return out

    def emitters(self):
        """Every emitter as one row, and the CDF to pick them in proportion to power.

        Returns ``(table, cdf, total_power)``: ``table`` (E, 4, 4) float32 with rows
        [position or v0, type], [direction or edge1, cos cone], [edge2, falloff], [power RGB, scalar power];
        a luminaire's rows are [position, type], [its local +X (C = 0) in the world, offset of its
        sampling table in :meth:`luminaire_table`], [its local +Y (C = 90), 0], [power, scalar];
        ``cdf`` (E,) float32 cumulative scalar power normalised to end at 1; ``total_power`` RGB float64.
        Scalar power is the mean of the RGB power. Area lights contribute one row per triangle.

        The table's scalar power is floored at :data:`MIN_EMITTER_SHARE` of the total: the photon
        kernel computes a photon's flux as ``power * (total / scalar power) / n``, and a row whose
        float32 scalar power is 0 (a tiny area-light triangle) would give 0 * inf = NaN if ever
        picked (the float32 CDF can give it a non-zero width). Such a row is picked with
        probability ~its share, so the floor changes the expected power by less than its share.
        """
        rows = []
        lum_offsets = iter(self.luminaire_offsets())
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
            elif isinstance(light, LuminaireLight):
                m = np.asarray(light.frame, float)
                rows.append(([*light.position, EMITTER_LUMINAIRE], [*m[:, 0], next(lum_offsets)],
                             [*m[:, 1], 0], light.power()))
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

    def emitter_lights(self) -> np.ndarray:
        """(E,) int32: the index in :attr:`lights` of each row of :meth:`emitters` (an area light has
        one row per triangle; every other light one row), for guided emission (ppm_cl.guided)."""
        counts = [len(np.asarray(light.triangles, float).reshape(-1, 3, 3)) if isinstance(light, AreaLight) else 1
                  for light in self.lights]
        return np.repeat(np.arange(len(self.lights), dtype=np.int32), counts).astype(np.int32)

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
