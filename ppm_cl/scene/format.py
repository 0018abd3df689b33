"""The TOML scene format: :func:`load_scene` reads a scene file, validates every field and builds a
:class:`~ppm_cl.scene.types.Scene`.

The format is documented in ``docs/scene-format.md``. In short::

    name = "..."                       # optional
    [camera]                           # position, look_at, up, fov (vertical, degrees), resolution
    [materials.NAME]                   # type = "diffuse" | "mirror" | "glass"
    [[shapes]]                         # type = "quad" | "box" | "sphere" | "mesh", material = NAME
    [[lights]]                         # type = "point" | "spot" | "area"
    [[sensors]]                        # virtual illuminance grids (ppm_cl/scene/sensors.py)

Every problem raises :class:`SceneError` whose message names the file, the table, the field and
the offending value, e.g.
``scenes/x.toml: [materials.glass] field 'ior' = -1.0: must be a finite number >= 0.01 and <= 100``.
Mesh triangles that are degenerate are dropped with a :class:`SceneWarning` that counts them.

Every number that reaches the device is bounded by what the kernels' float32 arithmetic survives
(the constants below say why): coordinates by :data:`MAX_COORD`, sizes relative to the scene's
extent by :data:`MIN_SIZE_RATIO`, light powers by :data:`MIN_POWER` / :data:`MAX_POWER`, spot
cones by :data:`MIN_CONE_ANGLE` and :data:`MAX_FALLOFF`, and glass by :data:`MIN_IOR` / :data:`MAX_IOR`.
"""
from __future__ import annotations

from ..errors import PpmClError

import difflib
import json
import logging
import math
import time
import tomllib
import warnings
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from . import geometry
from .. import photometry
from .types import AreaLight, Camera, LuminaireLight, Material, PointLight, Scene, SpotLight
from .sensors import parse_sensors

# --- the schema --------------------------------------------------------------------------------

TOP_LEVEL = ("name", "camera", "materials", "shapes", "lights", "sensors", "render")
CAMERA_FIELDS = ("position", "look_at", "up", "fov", "resolution")
MATERIAL_FIELDS = {
    "diffuse": ("type", "albedo"),
    "mirror": ("type", "reflectance"),
    "glass": ("type", "ior", "tint"),
}
TRANSFORM_FIELDS = ("translate", "scale", "rotate", "matrix")
QUAD_FIELDS = ("corner", "u", "v")
MESH_FIELDS = ("file", *TRANSFORM_FIELDS)
#: Shading normals of a mesh shape (not of an area light's mesh): "flat" (the geometric normal of
#: each triangle), "file" (the file's vertex normals) or "smooth" (computed, with a crease angle).
NORMALS = ("flat", "file", "smooth")
MESH_SHADING_FIELDS = ("normals", "crease_angle")
#: Default crease angle (degrees) of normals = "smooth": edges where the triangles' normals differ
#: by less are smoothed over. 60 keeps a cube's edges (90) and a coarse cylinder's (360/n for n >= 7
#: segments smooth) apart; the common default of modelling tools (Blender's auto smooth: 30 to 60).
DEFAULT_CREASE_ANGLE = 60.0
SHAPE_FIELDS = {
    "quad": ("type", "material", *QUAD_FIELDS),
    "box": ("type", "material", "min", "max"),
    "sphere": ("type", "material", "center", "radius"),
    "mesh": ("type", "material", *MESH_FIELDS, *MESH_SHADING_FIELDS),
}
#: A light's emission: exactly one of its radiometric field (RGB), its photometric field (one
#: number) or ``flux`` (lm, one number: the light's total luminous flux); ``colour`` (linear RGB,
#: normalised to luminance 1) goes with the photometric ones only.
PHOTOMETRIC_FIELDS = ("flux", "colour")
LUMINAIRE_FIELDS = ("type", "file", "position", "aim", "look_at", "roll", "multiplier", "maintenance_factor",
                    "flux", "colour")
LIGHT_FIELDS = {
    "point": ("type", "position", "intensity", "candela", *PHOTOMETRIC_FIELDS),
    "spot": ("type", "position", "direction", "look_at", "intensity", "candela", *PHOTOMETRIC_FIELDS,
             "cone_angle", "falloff"),
    "area": ("type", "radiance", "luminance", *PHOTOMETRIC_FIELDS, "shape", "material"),   # + its shape's
    "luminaire": LUMINAIRE_FIELDS,
    "ies": LUMINAIRE_FIELDS,                                     # an alias of "luminaire"
}
#: (radiometric field, its unit; photometric field, its unit) of each light type with both.
EMISSION_FIELDS = {"point": ("intensity", "W/sr", "candela", "cd"), "spot": ("intensity", "W/sr", "candela", "cd"),
                   "area": ("radiance", "W/(m^2 sr)", "luminance", "cd/m^2")}
LUMINAIRE_EXTENSIONS = (".ies", ".ldt")
AREA_SHAPE_FIELDS = {"quad": QUAD_FIELDS, "mesh": MESH_FIELDS}

DEFAULT_RESOLUTION = (512, 384)
MAX_RESOLUTION = 16384               # per side
MAX_PIXELS = 1 << 26                 # 64 Mpixel in all
MAX_ABS = 1e20                       # any number that is not a coordinate (colours, scales, matrices)
LIGHT_MATERIAL_PREFIX = "__light_"

#: Coordinates and lengths (every 3-vector, radii, mesh vertices after their transform):
#: |x| <= 1e12. The binding float32 product is the watertight triangle test of cl/intersect.h.
#: With every coordinate within X, a vertex relative to a ray origin is within 2X per component,
#: its sheared ray-space x, y within 4X (|sx|, |sy| <= 1), the edge functions u, v, w within
#: 2 (4X)^2 = 32 X^2, and T = sz (u A.z + v B.z + w C.z) within sqrt(3) * 3 * 32 X^2 * 2X ~ 333 X^3
#: (sz = 1 / d_major <= sqrt(3) for unit directions, which every kernel uses). float32 holds it
#: while 333 X^3 <= 3.4e38, i.e. X <= 1.0e12 (beyond, T = inf and the ray misses; the sphere's
#: |o - c|^2 <= 12 X^2 overflows only near X = 5e18, the 1.8e19 of |p|^2 for a single point).
MAX_COORD = 1e12
#: Every shape (sphere radius, quad and box edge, a mesh's bounding-box diagonal) must be at least
#: this times the scene's extent (the diagonal of the box around the geometry, camera and point and
#: spot lights). float32 carries 24 bits: positions are rounded to ~6e-8 of the coordinates rays
#: travel between, so a shape below 1e-6 of the extent spans fewer than ~17 rounding steps; its
#: hits, normals and the ray offset (1e-4 of the extent) are noise, and no photon radius can
#: resolve it (render options refuse radii below the same 1e-6 of the scene). An error, not a
#: warning: the render would be silently wrong.
MIN_SIZE_RATIO = 1e-6
#: The geometry's bounding-box diagonal must be at least this: the triangle test forms products
#: of three lengths (T ~ size^2 x distance), which in a scene of diagonal D with shapes down to
#: 1e-6 D and distances down to the 1e-4 D ray offset are ~1e-16 D^3: below D ~ 5e-8 they leave
#: float32's normal range (1.2e-38), and the kernels' ray offset stops scaling below D = 1e-6.
MIN_EXTENT = 1e-6
#: Spot cone half angle in degrees. The device samples the cone with cos(cone) in float32, whose
#: spacing just below 1 is 2^-24 = 6e-8, while 1 - cos(theta) = theta^2 / 2: below 0.014 degrees
#: cos rounds to 1 (an empty cone: zero power, and the kernel's flux power / power is 0/0 = NaN);
#: at 0.1 degrees 1 - cos = 1.5e-6 is 26 steps, so the device's cone differs from the one asked
#: for by up to 2 % in solid angle (the power is normalised to the device's cone, so no energy is
#: lost, but narrower cones are quantised to a handful of rings).
MIN_CONE_ANGLE = 0.1
#: Spot falloff exponent n: cos^n(theta) ~ exp(-n theta^2 / 2) confines the beam to
#: theta ~ sqrt(2 / n); above 1e5 that is below 0.26 degrees, as narrow as a cone float32 can
#: barely resolve (MIN_CONE_ANGLE).
MAX_FALLOFF = 1e5
#: Light power (W, the mean over r, g, b; the device's scalar power): every photon carries
#: total power / photons per pass, which must stay a normal float32 (>= 1.2e-38) with up to 2^31
#: photons per pass: >= 1e-20 W leaves 1e8 for attenuation; <= 1e20 W keeps the gather's float32
#: flux sums (at most the pass's power times kernel weights and the Laplacian scale) far from 3.4e38.
MIN_POWER, MAX_POWER = 1e-20, 1e20
#: Glass index of refraction: real materials are 1 to ~4 (relative indices from ~0.25); every
#: crossing scales float32 radiance by (eta_i / eta_t)^2, at most 1e4 within these bounds.
MIN_IOR, MAX_IOR = 0.01, 100.0

log = logging.getLogger(__name__)

_REQUIRED = object()


# --- errors ------------------------------------------------------------------------------------

class SceneError(PpmClError, ValueError):
    """A scene file that cannot be loaded. ``file``, ``table``, ``field`` and ``value`` locate the
    problem (``None`` where they do not apply; a missing field has no value)."""

    def __init__(self, file, table: str | None, field: str | None, value: Any, reason: str):
        self.file, self.table, self.field, self.value, self.reason = str(file), table, field, value, reason
        where = [self.file + ":"]
        if table is not None:
            where.append(f"[{table}]")
        if field is not None:
            where.append(f"field '{field}'")
        if value is not None:
            where.append(f"= {format_value(value)}")
        where[-1] += "" if len(where) == 1 else ":"
        super().__init__(" ".join(where) + " " + reason)


class SceneWarning(UserWarning):
    """Something in a scene file that was repaired rather than refused (degenerate triangles)."""


def format_value(value: Any, limit: int = 80) -> str:
    """A value as it would be written in TOML, cut to ``limit`` characters."""
    def fmt(v, depth=0):
        if depth > 8:
            return "..."
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v, ensure_ascii=False)
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x, depth + 1) for x in v[:limit]) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {fmt(x, depth + 1)}" for k, x in list(v.items())[:limit]) + "}"
        return str(v)                                           # TOML dates and times
    text = fmt(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _type_name(v: Any) -> str:
    for t, name in ((bool, "a boolean"), (int, "an integer"), (float, "a float"), (str, "a string"),
                    (list, "an array"), (dict, "a table")):
        if isinstance(v, t):
            return name
    return "a date/time"


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _suggest(word: str, choices, what: str) -> str:
    close = difflib.get_close_matches(word, sorted(choices), n=3, cutoff=0.6)
    known = ", ".join(sorted(choices))
    if close:
        return f"did you mean {' or '.join(repr(c) for c in close)}? ({what}: {known})"
    return f"{what}: {known}"


# --- reading one table -------------------------------------------------------------------------

class _Table:
    """One TOML table of the scene with typed, validated accessors for its fields.

    Every accessor raises :class:`SceneError` naming this table and the field.
    """

    def __init__(self, file: str, name: str | None, data: dict):
        self.file, self.name, self.data = file, name, data

    def fail(self, field: str | None, reason: str, value: Any = None) -> NoReturn:
        raise SceneError(self.file, self.name, field, value, reason)

    def has(self, key: str) -> bool:
        return key in self.data

    def allow(self, fields, what: str, family: dict[str, tuple] | None = None) -> None:
        """Refuse any key not in ``fields``, suggesting close names (typos) and, from ``family``
        (label -> fields of the sibling types), which other type the key belongs to."""
        for key, value in self.data.items():
            if key not in fields:
                owners = [label for label, f in (family or {}).items() if key in f]
                hint = f"'{key}' is a field of {' and '.join(owners)}; " if owners else ""
                self.fail(key, f"unknown field for {what}; {hint}" + _suggest(key, fields, "its fields are"), value)

    def raw(self, key: str, default: Any = _REQUIRED) -> Any:
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            self.fail(key, "required field is missing")
        return default

    def string(self, key: str, default: Any = _REQUIRED) -> str | None:
        v = self.raw(key, default)
        if v is None and default is None:                   # absent and optional
            return None
        if not isinstance(v, str):
            self.fail(key, f"must be a string, not {_type_name(v)}", v)
        return v

    def choice(self, key: str, choices, what: str, default: Any = _REQUIRED) -> str:
        v = self.string(key, default)
        if v not in choices:
            self.fail(key, f"unknown {what}; " + _suggest(v, choices, "known"), v)
        return v

    def _real(self, key: str, v: Any, whole: Any, must: str, index: int | None = None,
              limit: float = MAX_ABS) -> float:
        """``v`` as a finite float with ``|v| <= limit``, else fail with ``must`` (and the component)."""
        subject = "it is" if index is None else f"component {index} is"
        if not _is_number(v):
            problem = f"{subject} {_type_name(v)}"
        elif isinstance(v, float) and not math.isfinite(v):
            problem = f"{subject} {v!r}"
        elif abs(v) > limit:
            why = (", the limit for coordinates and lengths: float32 ray-triangle arithmetic overflows beyond"
                   if limit == MAX_COORD else "")
            problem = f"{subject} too large (|x| > {limit:g}{why})"
        else:
            return float(v)
        self.fail(key, f"{must}; {problem}", whole)

    def number(self, key: str, default: Any = _REQUIRED, *, gt=None, ge=None, lt=None, le=None,
               limit: float = MAX_ABS, why: dict[str, str] | None = None) -> float:
        """A finite number within the bounds (compared in float32, as the device sees it);
        ``why`` maps a bound's name (``"ge"``...) to the reason appended when it is violated."""
        v = self.raw(key, default)
        bounds = [f"{op} {b:g}" for op, b in ((">", gt), (">=", ge), ("<", lt), ("<=", le)) if b is not None]
        must = "must be a finite number" + (" " + " and ".join(bounds) if bounds else "")
        x = self._real(key, v, v, must, limit=limit)
        x32 = float(np.float32(x))                  # compare as the device will see it
        for name, b, ok in (("gt", gt, lambda b: x32 > b), ("ge", ge, lambda b: x32 >= b),
                            ("lt", lt, lambda b: x32 < b), ("le", le, lambda b: x32 <= b)):
            if b is not None and not ok(b):
                reason = (why or {}).get(name)
                self.fail(key, must + (f": {reason}" if reason else ""), v)
        return x

    def vector(self, key: str, n: int, default: Any = _REQUIRED, what: str = "a 3-vector [x, y, z]",
               limit: float = MAX_ABS) -> np.ndarray:
        v = self.raw(key, default)
        must = f"must be {what} of finite numbers"
        if not isinstance(v, list):
            self.fail(key, f"{must}, not {_type_name(v)}", v)
        if len(v) != n:
            self.fail(key, f"{must}; it has {len(v)} component{'s' * (len(v) != 1)}", v)
        return np.array([self._real(key, x, v, must, i, limit) for i, x in enumerate(v)])

    def vec3(self, key: str, default: Any = _REQUIRED, nonzero: bool = False) -> np.ndarray:
        """A coordinate or direction: a 3-vector with every component within :data:`MAX_COORD`."""
        x = self.vector(key, 3, default, limit=MAX_COORD)
        if nonzero and not np.any(np.float32(x)):
            self.fail(key, "must not be the zero vector", self.data.get(key))
        return x

    def rgb(self, key: str, default: Any = _REQUIRED, *, reflectance: bool = False) -> np.ndarray:
        """An RGB triple given as ``[r, g, b]`` or one number for all three channels.

        Every channel must be >= 0; a reflectance must also be <= 1 (more would create energy).
        """
        v = self.raw(key, default)
        must = ("must be a colour: a number or [r, g, b], each in [0, 1]" if reflectance
                else "must be a number or [r, g, b], each finite and >= 0")
        if _is_number(v):
            c = np.full(3, self._real(key, v, v, must))
        elif isinstance(v, list):
            if len(v) != 3:
                self.fail(key, f"{must}; it has {len(v)} component{'s' * (len(v) != 1)}", v)
            c = np.array([self._real(key, x, v, must, i) for i, x in enumerate(v)])
        else:
            self.fail(key, f"{must}, not {_type_name(v)}", v)
        for i, x in enumerate(c):
            if x < 0:
                self.fail(key, f"{must}; component {i} is negative", v)
            if reflectance and x > 1:
                self.fail(key, f"{must}; component {i} is above 1: the surface would reflect more "
                               "light than it receives (energy gain)", v)
        return c

    def emission(self, key: str) -> np.ndarray:
        """A non-negative RGB emission that is not zero in every channel."""
        c = self.rgb(key)
        if not np.any(np.float32(c) > 0):
            self.fail(key, "a light that emits nothing: at least one channel must be > 0", self.data[key])
        return c

    def resolution(self, key: str, value: Any, suffix: str = "") -> tuple[int, int]:
        must = f"must be [width, height]: two integers in [1, {MAX_RESOLUTION}], at most {MAX_PIXELS} pixels"
        if isinstance(value, tuple):
            value = list(value)
        ok = (isinstance(value, list) and len(value) == 2
              and all(isinstance(x, (int, np.integer)) and not isinstance(x, bool) for x in value))
        if ok:
            w, h = (int(x) for x in value)
            ok = 1 <= w <= MAX_RESOLUTION and 1 <= h <= MAX_RESOLUTION and w * h <= MAX_PIXELS
        if not ok:
            self.fail(key, must + suffix, value)
        return w, h

    def sub_table(self, key: str, name: str) -> "_Table":
        v = self.raw(key)
        if not isinstance(v, dict):
            self.fail(key, f"must be a table [{name}], not {_type_name(v)}", v)
        return _Table(self.file, name, v)


# --- the parts of a scene ----------------------------------------------------------------------

def _camera(t: _Table, resolution) -> Camera:
    t.allow(CAMERA_FIELDS, "the camera")
    position = t.vec3("position")
    look_at = t.vec3("look_at")
    up = t.vec3("up", [0.0, 1.0, 0.0], nonzero=True)
    fov = t.number("fov", gt=0, lt=180)
    if resolution is None:
        w, h = t.resolution("resolution", t.raw("resolution", list(DEFAULT_RESOLUTION)))
    else:
        w, h = t.resolution("resolution", resolution, " (the resolution argument)")
    view = look_at - position
    if not np.linalg.norm(view) > 1e-6 * max(1.0, np.linalg.norm(position)):
        t.fail("look_at", f"equals the camera position {format_value(t.data['position'])}: no view direction",
               t.data["look_at"])
    f, u = view / np.linalg.norm(view), up / np.linalg.norm(up)
    if np.linalg.norm(np.cross(f, u)) < 1e-6:
        t.fail("up", "is parallel to the view direction (look_at - position): the image has no "
                     "defined orientation", t.data.get("up", [0.0, 1.0, 0.0]))
    return Camera(position=position, look_at=look_at, up=up, fov_y=fov, width=w, height=h)


def _material(t: _Table, name: str) -> Material:
    if name.startswith("__"):
        t.fail(None, "material names starting with '__' are reserved for the loader")
    kind = t.choice("type", MATERIAL_FIELDS, "material type")
    t.allow(MATERIAL_FIELDS[kind], f"a {kind} material", {f"{k} materials": f for k, f in MATERIAL_FIELDS.items()})
    if kind == "diffuse":
        return Material(name, kind, t.rgb("albedo", reflectance=True))
    if kind == "mirror":
        return Material(name, kind, t.rgb("reflectance", 1.0, reflectance=True))
    ior = t.number("ior", 1.5, ge=MIN_IOR, le=MAX_IOR,
                   why={k: f"real materials are 1 to ~4, and every crossing scales the float32 radiance by "
                           f"(eta_i / eta_t)^2, at most {MAX_IOR ** 2:g} within these bounds" for k in ("ge", "le")})
    return Material(name, kind, t.rgb("tint", 1.0, reflectance=True), ior=ior)


class _Builder:
    """Collects the scene's flat arrays while the tables are read, in file order."""

    def __init__(self, file: str, base: Path, progress=None):
        self.file, self.base, self.progress = file, base, progress
        self.materials: list[Material] = []
        self.index: dict[str, int] = {}
        self.tris: list[np.ndarray] = []
        self.tri_mat: list[np.ndarray] = []
        self.tri_nrm: list[np.ndarray | None] = []     # per entry of tris: corner normals, or None (flat)
        self.spheres: list[list[float]] = []
        self.sphere_mat: list[int] = []
        self.lights: list = []
        self.warnings: list[str] = []             # issued by load_scene, once the scene is valid
        self._meshes: dict[Path, tuple[np.ndarray, np.ndarray, np.ndarray | None]] = {}
        self.files: list[Path] = []               # every file loaded, once each (Scene.files)
        #: (table, field, size, what) of every shape, checked against the scene's extent at the end
        self.sizes: list[tuple[_Table, str, float, str]] = []

    def report(self, message: str) -> None:
        report(self.progress, message)

    def add_material(self, m: Material) -> int:
        self.index[m.name] = len(self.materials)
        self.materials.append(m)
        return self.index[m.name]

    def material_ref(self, t: _Table, key: str = "material", default: Any = _REQUIRED) -> int | None:
        """Index of the material that field ``key`` names (``None`` when absent and optional)."""
        name = t.string(key, default)
        if name is None:
            return None
        if name not in self.index or name.startswith("__"):
            user = [n for n in self.index if not n.startswith("__")]
            t.fail(key, "unknown material; " + (_suggest(name, user, "defined materials") if user
                                                 else "the scene defines no [materials.NAME] table"), name)
        return self.index[name]

    def add_triangles(self, tris: np.ndarray, material: int, normals: np.ndarray | None = None) -> None:
        self.tris.append(tris)
        self.tri_mat.append(np.full(len(tris), material, np.int32))
        self.tri_nrm.append(normals)

    # -- geometry with validation --------------------------------------------------------------

    def quad(self, t: _Table, what: str) -> np.ndarray:
        corner, u, v = t.vec3("corner"), t.vec3("u"), t.vec3("v")
        tris, dropped = geometry.clean_triangles(geometry.quad(corner, u, v))
        if dropped:
            t.fail("v", f"{what} has zero area: u = {format_value(t.data['u'])} and v are parallel, "
                        "zero or too short", t.data["v"])
        self.coords(t, "corner", tris)
        lu, lv = np.linalg.norm(u), np.linalg.norm(v)
        self.sizes.append((t, "u" if lu <= lv else "v", min(lu, lv), f"{what[4:]}'s shorter edge"))
        return tris

    def coords(self, t: _Table, key: str, points) -> None:
        """Fail unless every derived coordinate (a quad's far corner...) is within MAX_COORD."""
        p = np.asarray(points, float).reshape(-1, 3)
        if len(p) and not np.all(np.abs(p) <= MAX_COORD):
            far = p[np.argmax(np.abs(p).max(axis=1))]
            t.fail(key, f"the shape reaches {format_value([float(f'{x:.6g}') for x in far])}, outside "
                        f"|x| <= {MAX_COORD:g}, the limit for coordinates (float32 ray-triangle arithmetic "
                        "overflows beyond)", t.data.get(key))

    def box(self, t: _Table) -> np.ndarray:
        lo, hi = t.vec3("min"), t.vec3("max")
        tris, dropped = geometry.clean_triangles(geometry.box(lo, hi))
        if not np.all(hi > lo) or dropped:
            t.fail("max", f"must be greater than min = {format_value(t.data['min'])} in every component "
                          "(the box would be flat or inside out)", t.data["max"])
        self.sizes.append((t, "max", float(np.min(hi - lo)), "box's shortest edge"))
        return tris

    def transform(self, t: _Table) -> np.ndarray:
        if t.has("matrix"):
            others = [k for k in ("translate", "scale", "rotate") if t.has(k)]
            if others:
                t.fail("matrix", f"cannot be combined with {', '.join(others)}: put the whole transform "
                                 "in the matrix", t.data["matrix"])
            return self.matrix(t)
        translate = t.vec3("translate", [0.0, 0.0, 0.0])
        scale = t.raw("scale", 1.0)
        if isinstance(scale, list):
            s = t.vector("scale", 3)
        else:
            s = t.number("scale", 1.0)
        if not np.all(np.float32(s) != 0):
            t.fail("scale", "must be a non-zero number or a 3-vector of non-zero numbers (negative mirrors)",
                   scale)
        rotate = None
        if t.has("rotate"):
            rotate = t.vector("rotate", 4, what="[axis x, axis y, axis z, angle in degrees]")
            if not np.linalg.norm(rotate[:3]) > 0:
                t.fail("rotate", "the rotation axis (the first three numbers) must not be zero", t.data["rotate"])
        return geometry.transform_matrix(translate, s, rotate)

    def matrix(self, t: _Table) -> np.ndarray:
        v = t.data["matrix"]
        must = "must be a 4x4 affine matrix: 4 rows of 4 finite numbers, last row [0, 0, 0, 1]"
        if not (isinstance(v, list) and len(v) == 4 and all(isinstance(r, list) and len(r) == 4 for r in v)):
            t.fail("matrix", must, v)
        m = np.array([[t._real("matrix", x, v, must) for x in row] for row in v])
        if not np.array_equal(m[3], [0, 0, 0, 1]):
            t.fail("matrix", must + "; the last row is not [0, 0, 0, 1]", v)
        scale = np.abs(m[:3, :3]).max()
        if not abs(np.linalg.det(m[:3, :3])) > 1e-12 * scale ** 3:
            t.fail("matrix", must + "; it is singular (it flattens the mesh)", v)
        return m

    def mesh(self, t: _Table) -> np.ndarray:
        """The mesh's cleaned float32 triangles (K, 3, 3)."""
        return self._mesh(t)[0]

    def _mesh(self, t: _Table):
        """(kept float32 triangles, (T,) bool mask of the file's triangles kept, the file's vertex
        normals moved by the transform in the kept triangles' corner order, or None)."""
        name = t.string("file")
        path = (self.base / name).resolve()
        if not path.is_file():
            t.fail("file", f"mesh file not found: {path} (paths are relative to the scene file)", name)
        if path not in self._meshes:
            self.report(f"loading mesh {name}")
            t0 = time.perf_counter()
            if path not in self.files:
                self.files.append(path)
            try:
                self._meshes[path] = geometry.read_mesh(path, normals=True)
            except (KeyboardInterrupt, SystemExit):
                raise
            except BaseException as e:   # trimesh raises anything from a broken file
                t.fail("file", f"could not load the mesh {path}: {_mesh_problem(e, path)}", name)
            n = len(self._meshes[path][1])
            self.report(f"loaded mesh {name}: {_count(n, 'triangle')} in {time.perf_counter() - t0:.2f} s")
        vertices, faces, vnormals = self._meshes[path]
        matrix = self.transform(t)
        with np.errstate(over="ignore", invalid="ignore"):
            moved = geometry.transform_points(vertices, matrix)
        used = np.zeros(len(vertices), bool)
        used[faces.ravel()] = True
        finite = np.isfinite(vertices).all(axis=1)
        far = np.nonzero(used & finite & ~(np.abs(moved) <= MAX_COORD).all(axis=1))[0]
        if len(far):
            k = int(far[0])
            where = (f" in the file, {format_value([float(f'{x:.6g}') for x in moved[k]])} after the transform"
                     if not np.array_equal(matrix, np.eye(4)) else "")
            t.fail("file", f"vertex {k} (0-based) = {format_value([float(x) for x in vertices[k]])}{where}: "
                           f"outside |x| <= {MAX_COORD:g}, the limit for coordinates (float32 ray-triangle "
                           "arithmetic overflows beyond)", name)
        nonfinite = np.nonzero(used & ~finite)[0]
        first_bad = (f"; first non-finite vertex: {int(nonfinite[0])} (0-based) = "
                     f"{format_value([float(x) for x in vertices[nonfinite[0]]])}" if len(nonfinite) else "")
        tris = moved[faces]
        corners = None if vnormals is None else geometry.transform_normals(vnormals, matrix)[faces]
        if np.linalg.det(matrix[:3, :3]) < 0:              # mirrored: keep the outside outside
            tris = tris[:, [0, 2, 1]]
            corners = None if corners is None else corners[:, [0, 2, 1]]
        kept, dropped = geometry.clean_triangles(tris)
        keep = geometry.keep_mask(tris)
        if not len(kept):
            t.fail("file", f"no usable triangle: all {dropped} are degenerate, zero-area or not finite"
                           + first_bad, name)
        if dropped:
            self.warnings.append(f"{self.file}: [{t.name}] mesh {name!r}: dropped {dropped} of "
                                 f"{dropped + len(kept)} triangles (degenerate, zero-area or not finite)"
                                 + first_bad)
        flat = kept.reshape(-1, 3).astype(float)
        self.sizes.append((t, "file", float(np.linalg.norm(flat.max(axis=0) - flat.min(axis=0))),
                           "mesh's bounding-box diagonal"))
        return kept, keep, None if corners is None else corners[keep]

    def mesh_shape(self, t: _Table, material: int) -> tuple[np.ndarray, np.ndarray | None]:
        """A mesh shape's triangles and corner normals ((K, 3, 3) float32, or None for flat)."""
        mode = t.choice("normals", NORMALS, "normals mode", default="flat")
        if t.has("crease_angle") and mode != "smooth":
            t.fail("crease_angle", f'is used only with normals = "smooth" (normals = "{mode}" here)',
                   t.data["crease_angle"])
        crease = t.number("crease_angle", DEFAULT_CREASE_ANGLE, ge=0, le=180)
        kind = self.materials[material].kind
        if mode != "flat" and kind not in ("mirror", "glass"):
            t.fail("normals", f"shading normals are used by mirror and glass materials only; this mesh's "
                              f"material {self.materials[material].name!r} is {kind}, which keeps the geometric "
                              'normal (leave normals out or set it to "flat")', mode)
        kept, keep, corners = self._mesh(t)
        name = t.data["file"]
        if mode == "flat":
            return kept, None
        if mode == "smooth":
            return kept, geometry.smooth_normals(kept, crease).astype(np.float32)
        if corners is None:
            t.fail("normals", f'the mesh file {name!r} has no vertex normals (OBJ "vn" lines, PLY nx ny nz, glTF '
                              'NORMAL; for a file of several objects: not every object has them); use '
                              'normals = "smooth" to compute them', mode)
        unit, bad = geometry.orient_corner_normals(kept, corners)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            shown = format_value([[float(f"{x:.6g}") for x in c] for c in corners[i]])
            self.warnings.append(
                f"{self.file}: [{t.name}] mesh {name!r}: {int(bad.sum())} of {len(kept)} triangles have a vertex "
                f"normal in the file that is not finite, zero or in the triangle's plane; they are shaded flat "
                f"(first: kept triangle {i} (0-based), corner normals after the transform {shown})")
        unit[bad] = 0.0
        return kept, unit.astype(np.float32)

    # -- tables --------------------------------------------------------------------------------

    def shape(self, t: _Table) -> None:
        kind = t.choice("type", SHAPE_FIELDS, "shape type")
        t.allow(SHAPE_FIELDS[kind], f"a {kind} shape", {f"{k} shapes": f for k, f in SHAPE_FIELDS.items()})
        material = self.material_ref(t)
        if kind == "sphere":
            center, radius = t.vec3("center"), t.number("radius", gt=0, limit=MAX_COORD)
            self.coords(t, "center", [center - radius, center + radius])
            self.sizes.append((t, "radius", radius, "sphere's radius"))
            self.spheres.append([*center, radius])
            self.sphere_mat.append(material)
            return
        if kind == "mesh":
            tris, normals = self.mesh_shape(t, material)
            self.add_triangles(tris, material, normals)
            return
        tris = {"quad": lambda: self.quad(t, "the quad"), "box": lambda: self.box(t)}[kind]()
        self.add_triangles(tris, material)

    def scene(self, path: str, camera: Camera, name: str) -> Scene:
        tris = np.concatenate(self.tris).astype(np.float32) if self.tris else np.zeros((0, 3, 3), np.float32)
        tri_mat = np.concatenate(self.tri_mat).astype(np.int32) if self.tri_mat else np.zeros(0, np.int32)
        spheres = np.array(self.spheres, np.float32).reshape(-1, 4)
        normals = None
        if any(n is not None for n in self.tri_nrm):     # zero rows: flat triangles
            normals = np.concatenate([np.zeros((len(tr), 3, 3), np.float32) if n is None else n
                                      for tr, n in zip(self.tris, self.tri_nrm)]).astype(np.float32)
        return Scene(path=path, camera=camera, materials=self.materials, tri_verts=tris, tri_mat=tri_mat,
                     spheres=spheres, sphere_mat=np.array(self.sphere_mat, np.int32), lights=self.lights,
                     name=name, files=list(self.files), tri_normals=normals)


class _Lights:
    """Reads ``[[lights]]`` tables into light objects (radiometric or photometric emission, measured
    luminaires), adding area lights' triangles and materials to the builder ``b``."""

    def __init__(self, b: _Builder):
        self.b = b
        self.cache: dict[Path, photometry.Photometry] = {}     # luminaire files, read once each

    def light(self, t: _Table, i: int):
        kind = t.choice("type", LIGHT_FIELDS, "light type")
        family = {"point lights": LIGHT_FIELDS["point"], "spot lights": LIGHT_FIELDS["spot"],
                  **{f"{s} area lights": LIGHT_FIELDS["area"] + f for s, f in AREA_SHAPE_FIELDS.items()},
                  "luminaire lights": LUMINAIRE_FIELDS}
        if kind == "point":
            t.allow(LIGHT_FIELDS[kind], "a point light", family)
            position = t.vec3("position")
            rgb, key = self.emission(t, kind, lambda: 4.0 * math.pi)
            return self.powered(t, key, PointLight(position=position, intensity=rgb))
        if kind == "spot":
            t.allow(LIGHT_FIELDS[kind], "a spot light", family)
            return self.spot(t)
        if kind in ("luminaire", "ies"):
            t.allow(LIGHT_FIELDS[kind], "a luminaire light", family)
            return self.luminaire(t)
        shape = t.choice("shape", AREA_SHAPE_FIELDS, "area light shape", default="quad")
        t.allow(LIGHT_FIELDS["area"] + AREA_SHAPE_FIELDS[shape], f"a {shape} area light", family)
        self.emission_key(t, kind)                      # exactly one emission field, before the shape
        ref = self.b.material_ref(t, default=None)
        surface = None if ref is None else self.b.materials[ref]
        if surface is not None and surface.kind != "diffuse":
            t.fail("material", f"must name a diffuse material (an emitter's surface is diffuse); "
                               f"this one is {surface.kind}", t.data["material"])
        tris = self.b.quad(t, "the light") if shape == "quad" else self.b.mesh(t)
        area = AreaLight(triangles=tris.copy(), radiance=np.ones(3))
        radiance, key = self.emission(t, kind, lambda: float(np.pi * area.areas().sum()))
        area.radiance = radiance
        color = surface.color.copy() if surface is not None else np.zeros(3)
        index = self.b.add_material(Material(f"{LIGHT_MATERIAL_PREFIX}{i}", "diffuse", color, emission=radiance))
        self.b.add_triangles(tris, index)
        return self.powered(t, key, area)

    # -- emission: radiometric or photometric ------------------------------------------------

    def emission_key(self, t: _Table, kind: str) -> str:
        """The one emission field of a point, spot or area light (its radiometric field, its
        photometric field or ``flux``); refuses none, two, and ``colour`` beside a radiometric one."""
        radio, runit, photo, punit = EMISSION_FIELDS[kind]
        given = [k for k in (radio, photo, "flux") if t.has(k)]
        if len(given) != 1:
            what = (f"give exactly one of '{radio}' ({runit}, RGB), '{photo}' ({punit}) and 'flux' (lm, the "
                    f"light's total luminous flux)")
            if not given:
                t.fail(radio, what + ": the light has no emission")
            t.fail(given[1], what + f": both '{given[0]}' and '{given[1]}' are given", t.data[given[1]])
        if given[0] == radio and t.has("colour"):
            t.fail("colour", f"goes only with a photometric emission ('{photo}' or 'flux'): '{radio}' is "
                             f"already a radiometric RGB with its own colour", t.data["colour"])
        return given[0]

    def colour(self, t: _Table) -> np.ndarray:
        """The ``colour`` field (default white) normalised to luminance 1 (ppm_cl.photometry)."""
        c = t.rgb("colour", 1.0)
        try:
            return photometry.normalise_colour(c)
        except photometry.PhotometryError as e:
            t.fail("colour", e.reason, t.data.get("colour"))

    def photometric_number(self, t: _Table, key: str, unit: str) -> float:
        v = t.raw(key)
        if isinstance(v, list):
            t.fail(key, f"must be one number ({unit}): a photometric value has no channels; give its colour "
                        "in 'colour' (linear RGB, normalised to luminance 1)", v)
        return t.number(key, gt=0)

    def emission(self, t: _Table, kind: str, unit_power) -> tuple[np.ndarray, str]:
        """(radiometric RGB, the field it came from) of a point, spot or area light.

        ``unit_power()`` is the light's power (W) per unit of its radiometric field (4 pi sr for a
        point light, the spot's cone integral, pi x area for an area light): ``flux`` (lm) becomes
        ``lumens_to_watts(flux, colour) / unit_power()``. The one conversion is
        :func:`ppm_cl.photometry.photometric_to_radiometric` (K = LUMINOUS_EFFICACY, read now)."""
        radio, _, photo, punit = EMISSION_FIELDS[kind]
        key = self.emission_key(t, kind)
        if key == radio:
            return t.emission(radio), key
        colour = self.colour(t)
        if key == photo:
            return photometry.photometric_to_radiometric(self.photometric_number(t, photo, punit), colour), key
        lm = self.photometric_number(t, "flux", "lm")
        g = float(unit_power())
        if not g > 0:
            t.fail("flux", "cannot be met: the light's shape emits nothing per unit intensity", t.data["flux"])
        return photometry.photometric_to_radiometric(lm, colour) / g, key

    # -- measured luminaires ------------------------------------------------------------------

    def luminaire(self, t: _Table) -> LuminaireLight:
        name = t.string("file")
        path = (self.b.base / name).resolve()
        if path.suffix.lower() not in LUMINAIRE_EXTENSIONS:
            t.fail("file", f"must be an IES LM-63 ('.ies') or EULUMDAT ('.ldt') file; this one has extension "
                           f"{path.suffix or '(none)'!r}", name)
        if not path.is_file():
            t.fail("file", f"luminaire file not found: {path} (paths are relative to the scene file)", name)
        position = t.vec3("position")
        if t.has("aim") and t.has("look_at"):
            t.fail("aim", "give at most one of 'aim' (a direction) and 'look_at' (a point); without either "
                          "the luminaire hangs straight down (aim [0, -1, 0])", t.data["aim"])
        if t.has("look_at"):
            aim = t.vec3("look_at") - position
            if not np.linalg.norm(aim) > 1e-6 * max(1.0, np.linalg.norm(position)):
                t.fail("look_at", "equals the luminaire's position: no aim direction", t.data["look_at"])
        else:
            aim = t.vec3("aim", [0.0, -1.0, 0.0], nonzero=True)
        roll = t.number("roll", 0.0)
        multiplier = t.number("multiplier", 1.0, gt=0)
        maintenance = t.number("maintenance_factor", 1.0, gt=0, le=1, why={"le": (
            "a maintenance (light loss) factor models depreciation and dirt: it only lowers the output")})
        target = t.number("flux", gt=0) if t.has("flux") else None
        colour = self.colour(t)
        if path not in self.cache:
            if path not in self.b.files:
                self.b.files.append(path)
            self.b.report(f"loading luminaire {name}")
            try:
                self.cache[path] = photometry.read_photometry(path)
            except photometry.PhotometryError as e:
                t.fail("file", f"cannot read the luminaire file: {e}", name)
        table = self.cache[path]
        if not table.flux() > 0:
            t.fail("file", f"the luminaire emits nothing: every candela value in {path} is 0", name)
        try:
            table = table.scaled(multiplier, maintenance_factor=maintenance, target_flux=target)
        except photometry.PhotometryError as e:         # not expected after the checks above
            t.fail(e.field, e.reason, e.value)
        frame = photometry.luminaire_frame(aim, roll)
        light = LuminaireLight(position=position, frame=frame, photometry=table, colour=colour, file=str(path))
        key = "flux" if t.has("flux") else "multiplier" if t.has("multiplier") else "file"
        return self.powered(t, key, light)

    def powered(self, t: _Table, key: str, light):
        """``light``, unless its power leaves what float32 photon fluxes can carry."""
        with np.errstate(over="ignore"):
            p = float(np.mean(light.power()))
        if not MIN_POWER <= p <= MAX_POWER:
            t.fail(key, f"the light emits {p:.3g} W (the mean over r, g, b): must be between {MIN_POWER:g} "
                        f"and {MAX_POWER:g} W: every photon carries power / photons, which must stay a "
                        "normal float32 (>= 1.2e-38) with up to 2^31 photons, and the gather's float32 "
                        "sums of them must stay far below 3.4e38", t.data[key])
        return light

    def spot(self, t: _Table) -> SpotLight:
        position = t.vec3("position")
        if t.has("direction") == t.has("look_at"):
            t.fail("direction", "give exactly one of 'direction' and 'look_at'" +
                   (" (both are given)" if t.has("direction") else ""), t.data.get("direction"))
        if t.has("direction"):
            direction = t.vec3("direction", nonzero=True)
        else:
            direction = t.vec3("look_at") - position
            if not np.linalg.norm(direction) > 1e-6 * max(1.0, np.linalg.norm(position)):
                t.fail("look_at", "equals the light's position: no direction", t.data["look_at"])
        cone = t.number("cone_angle", ge=MIN_CONE_ANGLE, le=90, why={"ge": (
            f"float32 cos(cone) = 1 - cone^2 / 2 has steps of 6e-8 near 1: below 0.014 degrees it rounds to 1 "
            f"(an empty cone), below {MIN_CONE_ANGLE:g} degrees the cone the device samples differs from this one by "
            "more than 2 % and is quantised to a few rings")})
        falloff = t.number("falloff", 0.0, ge=0, le=MAX_FALLOFF, why={"le": (
            f"cos^n confines the beam to about sqrt(2 / n) radians, below {math.degrees(math.sqrt(2 / MAX_FALLOFF)):.2g} "
            f"degrees for n > {MAX_FALLOFF:g}, narrower than float32 directions resolve")})
        light = SpotLight(position=position, direction=direction / np.linalg.norm(direction),
                          intensity=np.ones(3), cone_angle=cone, falloff=falloff)
        light.intensity, key = self.emission(t, "spot", lambda: float(np.mean(light.power())))
        return self.powered(t, key, light)


def _array_of_tables(top: _Table, key: str) -> list[_Table]:
    v = top.raw(key, [])
    if isinstance(v, dict):
        top.fail(key, f"must be an array of tables: write [[{key}]], not [{key}]", None)
    if not isinstance(v, list):
        top.fail(key, f"must be an array of tables [[{key}]], not {_type_name(v)}", v)
    out = []
    for i, item in enumerate(v):
        if not isinstance(item, dict):
            raise SceneError(top.file, f"{key}[{i}]", None, item, f"must be a table, not {_type_name(item)}")
        out.append(_Table(top.file, f"{key}[{i}]", item))
    return out


# --- progress, extents ------------------------------------------------------------------------

def report(progress, message: str) -> None:
    """Log ``message`` (logger ``ppm_cl.scene.*``, level INFO: silent unless the application
    enables it) and pass it to the ``progress`` callback, if any."""
    log.info(message)
    if progress is not None:
        progress(message)


def _count(n: int, word: str) -> str:
    return f"{n:,} {word}{'s' * (n != 1)}"


def _mesh_problem(e: BaseException, path: Path) -> str:
    """What went wrong reading a mesh, in words (trimesh's exceptions are often bare)."""
    if isinstance(e, geometry.MeshError):
        return str(e)
    if isinstance(e, ModuleNotFoundError):
        return (f"reading a {path.suffix or 'suffix-less'} file needs the Python package {e.name!r}, "
                "which is not installed")
    if isinstance(e, RecursionError):
        return "the file is nested too deeply to read"
    return f"{type(e).__name__}: {e}"


def _check_extent(b: _Builder, camera: Camera) -> None:
    """Fail when the geometry is too small for float32 or a shape too small for the scene."""
    pts = [np.concatenate(b.tris).reshape(-1, 3).astype(float)] if b.tris else []
    if b.spheres:
        sp = np.array(b.spheres, float)
        pts += [sp[:, :3] - sp[:, 3:], sp[:, :3] + sp[:, 3:]]
    if pts:
        g = np.concatenate(pts)
        diag = float(np.linalg.norm(g.max(axis=0) - g.min(axis=0)))
        if diag < MIN_EXTENT:
            raise SceneError(b.file, None, None, None,
                             f"the geometry spans {diag:.3g} (its bounding-box diagonal) < {MIN_EXTENT:g}: float32 "
                             "products of three lengths (the triangle test's size^2 x distance) underflow in a "
                             "scene this small; scale it up (units are arbitrary)")
    pts.append(np.asarray(camera.position, float)[None])
    pts += [np.asarray(li.position, float)[None] for li in b.lights if hasattr(li, "position")]
    a = np.concatenate(pts)
    extent = float(np.linalg.norm(a.max(axis=0) - a.min(axis=0)))
    for t, key, size, what in b.sizes:
        if size < MIN_SIZE_RATIO * extent:
            t.fail(key, f"is below 1e-6 of the scene's extent: the {what} {size:.3g} < {MIN_SIZE_RATIO:g} x "
                        f"{extent:.3g} (the diagonal of the box around the geometry, the camera and the point "
                        "and spot lights); float32 positions in a scene this large cannot resolve it",
                   t.data.get(key))


# --- the entry point ---------------------------------------------------------------------------

def load_scene(path, resolution=None, *, progress=None) -> Scene:
    """Read and validate the TOML scene at ``path``; ``resolution`` ``(w, h)`` overrides the camera's.

    ``progress``: ``None`` or a callable taking one string, called with a line at each slow step
    (``"loading mesh X"``, ``"loaded mesh X: N triangles in T s"``, and ``"loaded scene ..."`` at
    the end). The same lines go to the logger ``ppm_cl.scene.format`` at level INFO.

    Raises :class:`SceneError` for every problem; warns (:class:`SceneWarning`) when degenerate
    mesh triangles are dropped.
    """
    file = str(path)
    try:
        return _load(path, file, resolution, progress)
    except RecursionError:
        raise SceneError(file, None, None, None, "tables or arrays nested too deeply to read (deeper than "
                                                 "Python's recursion limit allows)") from None


def _load(path, file: str, resolution, progress) -> Scene:
    t0 = time.perf_counter()
    try:
        text = Path(path).read_bytes().decode("utf-8")
        data = tomllib.loads(text[1:] if text.startswith("\ufeff") else text)   # a UTF-8 byte-order mark
    except OSError as e:
        raise SceneError(file, None, None, None, f"cannot read the scene file: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise SceneError(file, None, None, None, f"not UTF-8 text (byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise SceneError(file, None, None, None, f"TOML syntax error: {e}") from None

    top = _Table(file, None, data)
    for key, value in data.items():
        if key not in TOP_LEVEL:
            hint = _suggest(key, TOP_LEVEL, "top-level keys are")
            if isinstance(value, dict) or (isinstance(value, list) and value and isinstance(value[0], dict)):
                raise SceneError(file, key, None, None, f"unknown top-level table; {hint}")
            top.fail(key, f"unknown top-level key; {hint}", value)

    name = top.string("name", Path(path).stem)
    if not top.has("camera"):
        raise SceneError(file, "camera", None, None, "the scene has no [camera] table")
    camera = _camera(top.sub_table("camera", "camera"), resolution)

    b = _Builder(file, Path(path).parent, progress)
    if top.has("materials"):
        materials = top.sub_table("materials", "materials")
        for mname in materials.data:
            b.add_material(_material(materials.sub_table(mname, f"materials.{mname}"), mname))
    for t in _array_of_tables(top, "shapes"):
        b.shape(t)
    lights = _Lights(b)
    for i, t in enumerate(_array_of_tables(top, "lights")):
        b.lights.append(lights.light(t, i))
    if not b.lights:
        raise SceneError(file, "lights", None, None, "the scene has no light: add at least one [[lights]] table")
    sensors = parse_sensors(top, b)              # [[sensors]]: their own parser (ppm_cl/scene/sensors.py)
    _check_extent(b, camera)
    for message in b.warnings:
        warnings.warn(message, SceneWarning, stacklevel=3)
    scene = b.scene(file, camera, name)
    scene.sensors = sensors
    if top.has("render"):      # render settings: checked by name and type in ppm_cl.options
        scene.render_settings = dict(top.sub_table("render", "render").data)
    report(progress, f"loaded scene {file}: {_count(scene.n_tris, 'triangle')}, {_count(len(scene.spheres), 'sphere')}, "
                     f"{_count(len(scene.lights), 'light')} in {time.perf_counter() - t0:.2f} s")
    return scene
