"""Illuminance sensors of a scene: the ``[[sensors]]`` tables and their grids of measurement points.

A sensor is a *virtual* rectangle (it blocks nothing) with a grid of points at which ppm-cl
measures irradiance (W/m^2) or illuminance (lux) on the side that ``normal`` points to (the side
that faces the light): a workplane 0.8 m above the floor, a test screen in front of a lamp. ::

    [[sensors]]
    name = "workplane"                 # letters, digits, '-' and '_' (it names the output files)
    corner = [0.5, 0.8, 0.5]           # the rectangle corner + s u + t v, s, t in [0, 1]
    u = [4.0, 0.0, 0.0]                # u and v must be perpendicular
    v = [0.0, 0.0, 3.0]
    normal = [0.0, 1.0, 0.0]           # the measuring side: +-(u x v); light arriving from it counts
    points = [8, 6]                    # optional: points along u and v (default: EN 12464-1's rule)
    quantity = "illuminance"           # or "irradiance" (default illuminance)
    maintenance_factor = 0.8           # optional, in (0, 1]: every reported value is multiplied by it
    distance = 25.0                    # optional: a screen at this distance from the lamp; with
    test_points = { HV = [2.0, 1.5] }  #   named points (metres along u and v from the corner) the
                                       #   results give I = E d^2 there (cd for lux, W/sr for W/m^2)

Points sit at the cell centres of an ``nx x ny`` grid (``corner + (i + 1/2)/nx u + (j + 1/2)/ny v``;
point ``k = j nx + i``). Without ``points`` the grid follows EN 12464-1:2011, clause 4.4 (from
EN 12193): the largest cell side is ``p = 0.2 * 5^log10(d)`` metres (at most 10 m), ``d`` the
longer side of the area (the shorter when the longer is at least twice it); the number of points
along ``d`` is the next whole number ``n >= d / p``, ``p = d / n``, and the other side gets
``ceil(other / p)``. The rule assumes metres. The standard's 0.5 m border zone next to walls is
the scene author's to leave out (give the rectangle without it), since a sensor does not know
where the walls are.

Illuminance is ``179 lm/W`` times the luminance-weighted irradiance (Radiance's convention, see
:mod:`ppm_cl.photometry`); irradiance is reported luminance-weighted too (for grey light the same
as every channel).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

QUANTITIES = ("illuminance", "irradiance")
SENSOR_FIELDS = ("name", "type", "corner", "u", "v", "normal", "points", "quantity", "maintenance_factor",
                 "distance", "test_points")
SENSOR_TYPES = ("grid",)
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
#: Points per sensor at most (the gather is one work-item per point; this keeps a typo cheap).
MAX_POINTS = 1 << 20
#: u and v must be perpendicular to this relative tolerance (|u.v| <= tol |u| |v|), and the normal
#: parallel to u x v to the same tolerance (a sensor's disc is measured in the plane's own frame).
ORTHO_TOL = 1e-6


@dataclass
class Sensor:
    """One ``[[sensors]]`` table, validated (lengths in scene units)."""

    name: str
    corner: np.ndarray
    u: np.ndarray
    v: np.ndarray
    normal: np.ndarray                  # unit, the measuring side
    nx: int
    ny: int
    quantity: str = "illuminance"
    maintenance_factor: float = 1.0
    distance: float | None = None
    test_points: dict = field(default_factory=dict)    # name -> (s, t) metres along u, v
    grid_rule: str = "points"           # "points" (given) or "EN 12464-1:2011 4.4"

    @property
    def e1(self) -> np.ndarray:
        return self.u / np.linalg.norm(self.u)

    @property
    def e2(self) -> np.ndarray:
        return self.v / np.linalg.norm(self.v)

    @property
    def size(self) -> tuple[float, float]:
        return float(np.linalg.norm(self.u)), float(np.linalg.norm(self.v))

    @property
    def spacing(self) -> tuple[float, float]:
        lu, lv = self.size
        return lu / self.nx, lv / self.ny

    @property
    def n_grid(self) -> int:
        return self.nx * self.ny

    def grid_local(self) -> np.ndarray:
        """(nx ny, 2) plane coordinates (metres along u and v from the corner) of the grid points."""
        lu, lv = self.size
        s = (np.arange(self.nx) + 0.5) / self.nx * lu
        t = (np.arange(self.ny) + 0.5) / self.ny * lv
        S, T = np.meshgrid(s, t)                 # (ny, nx): point k = j nx + i
        return np.stack([S.ravel(), T.ravel()], axis=1)

    def local(self) -> np.ndarray:
        """(P, 2) plane coordinates of every point: the grid, then the test points in name order."""
        tp = np.array([self.test_points[k] for k in self.test_point_names], float).reshape(-1, 2)
        return np.concatenate([self.grid_local(), tp])

    @property
    def test_point_names(self) -> list[str]:
        return list(self.test_points)

    def world(self, local: np.ndarray | None = None) -> np.ndarray:
        """World positions of plane coordinates (default: every point)."""
        st = self.local() if local is None else np.asarray(local, float)
        return self.corner[None, :] + st[:, :1] * self.e1[None, :] + st[:, 1:2] * self.e2[None, :]

    @property
    def n_points(self) -> int:
        return self.n_grid + len(self.test_points)


def en12464_grid(length_u: float, length_v: float) -> tuple[int, int]:
    """Points along u and v by EN 12464-1:2011, clause 4.4 (see the module docstring)."""
    lu, lv = float(length_u), float(length_v)
    longer, shorter = max(lu, lv), min(lu, lv)
    d = longer if longer < 2.0 * shorter else shorter
    p = min(0.2 * 5.0 ** math.log10(d), 10.0)
    n_d = max(1, math.ceil(d / p - 1e-9))
    p = d / n_d
    n = lambda side: n_d if side == d else max(1, math.ceil(side / p - 1e-9))  # noqa: E731
    return n(lu), n(lv)


def parse_sensors(top, builder) -> list[Sensor]:
    """The scene's ``[[sensors]]`` tables (``top``: the file's top-level table reader of
    :mod:`ppm_cl.scene.format`; ``builder`` records coordinates and sizes for its extent checks).
    Every problem is a SceneError naming the file, the table, the field and the value."""
    from .format import MAX_COORD, _array_of_tables
    out: list[Sensor] = []
    seen: dict[str, str] = {}
    for t in _array_of_tables(top, "sensors"):
        t.allow(SENSOR_FIELDS, "a sensor")
        name = t.string("name")
        if not NAME.match(name):
            t.fail("name", "must be 1-64 letters, digits, '-' or '_', starting with a letter or digit "
                           "(it names the sensor's output files)", name)
        if name in seen:
            t.fail("name", f"is already the name of [{seen[name]}]: sensor names must be unique", name)
        seen[name] = t.name
        t.choice("type", SENSOR_TYPES, "sensor type", default="grid")
        corner, u, v = t.vec3("corner"), t.vec3("u", nonzero=True), t.vec3("v", nonzero=True)
        lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
        if abs(float(u @ v)) > ORTHO_TOL * lu * lv:
            t.fail("v", f"must be perpendicular to u = {list(map(float, u))} (a sensor is a rectangle; "
                        f"u . v = {float(u @ v):.6g})", t.data["v"])
        builder.coords(t, "corner", [corner, corner + u, corner + v, corner + u + v])
        builder.sizes.append((t, "u" if lu <= lv else "v", min(lu, lv), "sensor's shorter edge"))
        w = np.cross(u, v)
        w /= np.linalg.norm(w)
        nrm = t.vec3("normal", nonzero=True)
        nrm = nrm / np.linalg.norm(nrm)
        if np.linalg.norm(np.cross(nrm, w)) > ORTHO_TOL:
            t.fail("normal", f"must be perpendicular to the sensor's plane: +-(u x v) = +-{[float(x) for x in w]} "
                             "(it says which side faces the light)", t.data["normal"])
        nrm = (w if nrm @ w > 0 else -w) + 0.0         # (+ 0.0: no negative zeros)
        rule = "points"
        if t.has("points"):
            pts = t.raw("points")
            ok = (isinstance(pts, list) and len(pts) == 2
                  and all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in pts))
            if not ok or pts[0] * pts[1] > MAX_POINTS:
                t.fail("points", f"must be [nx, ny]: two whole numbers >= 1 (points along u and v), at most "
                                 f"{MAX_POINTS} points in all", pts)
            nx, ny = int(pts[0]), int(pts[1])
        else:
            nx, ny = en12464_grid(lu, lv)
            rule = "EN 12464-1:2011 4.4"
            if nx * ny > MAX_POINTS:
                t.fail("u", f"the EN 12464-1 grid of this rectangle has {nx * ny} points (more than {MAX_POINTS}); "
                            "give points = [nx, ny]", t.data["u"])
        quantity = t.choice("quantity", QUANTITIES, "sensor quantity", default="illuminance")
        mf = t.number("maintenance_factor", 1.0, gt=0, le=1)
        distance = t.number("distance", None, gt=0, limit=MAX_COORD) if t.has("distance") else None
        tps = {}
        if t.has("test_points"):
            raw = t.raw("test_points")
            if not isinstance(raw, dict) or not raw:
                t.fail("test_points", "must be a table of named points, e.g. { HV = [2.0, 1.5] } "
                                      "(metres along u and v from the corner)", raw)
            for k, p in raw.items():
                ok = isinstance(p, list) and len(p) == 2 and all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in p)
                if not ok or not (0 <= p[0] <= lu and 0 <= p[1] <= lv):
                    t.fail("test_points", f"point {k!r} = {p!r}: must be [s, t] with 0 <= s <= {lu:g} and "
                                          f"0 <= t <= {lv:g} (metres along u and v from the corner)", raw)
                tps[str(k)] = (float(p[0]), float(p[1]))
            if distance is None:
                t.fail("test_points", "need the screen's 'distance' from the lamp (I = E d^2 at each point)", raw)
        out.append(Sensor(name, corner, u, v, nrm, nx, ny, quantity, mf, distance, tps, rule))
    return out


__all__ = ["Sensor", "parse_sensors", "en12464_grid", "QUANTITIES", "SENSOR_FIELDS"]
