"""Photometric units and measured luminaires (IES LM-63, EULUMDAT), host side, device independent.

This module has three parts:

1. **Photometric units** (:data:`LUMINOUS_EFFICACY`, :data:`LUMINANCE_WEIGHTS`,
   :func:`normalise_colour`, :func:`photometric_to_radiometric`, :func:`radiometric_to_photometric`
   and the named wrappers :func:`candela_to_radiant_intensity`, :func:`lumens_to_watts`,
   :func:`nits_to_radiance`, :func:`lux_to_irradiance`, :func:`radiant_intensity_to_candela`,
   :func:`watts_to_lumens`, :func:`radiance_to_nits`, :func:`irradiance_to_lux`).
2. **Readers** for IES LM-63 (:func:`read_ies`, :func:`parse_ies`) and EULUMDAT
   (:func:`read_ldt`, :func:`parse_ldt`) files, and :func:`load_luminaire`, which picks the reader
   by extension and applies the scene's multiplier, maintenance factor and target flux.
3. **The candela table** :class:`Photometry` (bilinear intensity, exact flux, scaling) and its
   :class:`SamplingTable` for emitting photons in proportion to the intensity.

The conversion between radiometric RGB and photometric values
------------------------------------------------------------
ppm-cl renders linear Rec. 709 RGB and has no spectrum. A photometric value ``P`` (cd, lm, cd/m^2
or lux) of a light of colour ``c`` becomes the radiometric RGB triple ::

    rgb = P / K * c_hat,        c_hat = c / (w . c)          (so that w . c_hat = 1)

and back, ``P = K * (w . rgb)``, where

* ``w`` = :data:`LUMINANCE_WEIGHTS` = (0.2126, 0.7152, 0.0722): the Y row of the Rec. 709 (sRGB,
  D65) RGB -> XYZ matrix, i.e. the luminance of ppm-cl's linear RGB primaries. A colour is
  *normalised* when ``w . c = 1``; white (1, 1, 1) is already normalised (the weights sum to 1).
* ``K`` = :data:`LUMINOUS_EFFICACY` = 179 lm/W. 683 lm/W is the peak of the photopic luminous
  efficiency function (at 555 nm) and is the efficacy of monochromatic 555 nm light only; an RGB
  renderer has no spectrum from which to compute a real efficacy, so any constant is a convention.
  179 lm/W is Radiance's (its ``WHTEFFICACY``: the efficacy of equal-energy white light over the
  visible band). ppm-cl uses the same number so that, for the same photometric scene, its
  radiometric quantities equal Radiance's, and lux or cd/m^2 compare directly. For a grey light
  (r = g = b) the weights do not matter either (they sum to 1 in both programs; Radiance's own
  weights are 0.265, 0.670, 0.065).
* With photometric input **and** photometric output the constant cancels exactly: the renderer is
  linear in the emitted power, the input is divided by ``K`` and the output multiplied by it. The
  tests check this with K = 179 and K = 683.

Measured luminaires: the frame and the angles
---------------------------------------------
A luminaire's table is given in type C photometry: the vertical angle ``gamma`` (0..180 deg) is
measured from the luminaire's nadir, and the C angle (0..360 deg) turns about the nadir axis
counter-clockwise seen from above the luminaire. In the luminaire's **local frame**:

* gamma = 0 (nadir) is local **-Z**, the direction the luminaire is aimed;
* C = 0 lies along local **+X**, C = 90 along local **+Y** (right-handed, so +Z is the zenith);
* the direction of (C, gamma) is ``(sin g cos C, sin g sin C, -cos g)``
  (:func:`direction_from_angles`, :func:`angles_from_direction`).

IES and EULUMDAT both put C = 0 along the luminaire's length (its photometric 0-180 plane) and turn
counter-clockwise seen from above, so both map onto this frame unchanged.
:func:`luminaire_frame` places that frame in the world: an un-aimed luminaire hangs straight down
(local -Z = world -Y, ppm-cl's scenes being y-up) with C = 0 along world +X; ``aim`` turns it by
the smallest rotation that takes world -Y to ``aim``; ``roll`` then turns it about its own aim
axis (positive roll turns C = 0 towards C = 90).

Every bad input raises :class:`PhotometryError` (a :class:`~ppm_cl.errors.PpmClError` and a
``ValueError``) whose message names the file, the line or the field, and the value.
"""
from __future__ import annotations

import math
import re
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .constants import LUMINANCE_WEIGHTS as _WEIGHTS
from .errors import PpmClError

__all__ = [
    "LUMINOUS_EFFICACY", "LUMINANCE_WEIGHTS", "FOOT",
    "PhotometryError", "PhotometryWarning",
    "normalise_colour", "luminance",
    "photometric_to_radiometric", "radiometric_to_photometric",
    "candela_to_radiant_intensity", "lumens_to_watts", "nits_to_radiance", "lux_to_irradiance",
    "radiant_intensity_to_candela", "watts_to_lumens", "radiance_to_nits", "irradiance_to_lux",
    "direction_from_angles", "angles_from_direction", "luminaire_frame", "aim_from_look_at",
    "Photometry", "SamplingTable",
    "parse_ies", "read_ies", "parse_ldt", "read_ldt", "read_photometry", "load_luminaire",
]

#: Luminous efficacy of ppm-cl's "white" RGB, lm/W (Radiance's convention; see the module text).
LUMINOUS_EFFICACY = 179.0
#: Luminance of the linear Rec. 709 primaries (the Y row of RGB -> XYZ, D65), from ppm_cl.constants.
LUMINANCE_WEIGHTS: tuple[float, float, float] = tuple(float(x) for x in _WEIGHTS)
#: One international foot in metres (IES units type 1).
FOOT = 0.3048


# --- errors ------------------------------------------------------------------------------------

class PhotometryError(PpmClError, ValueError):
    """A photometric value or luminaire file that cannot be used.

    ``file``, ``line``, ``field`` and ``value`` locate the problem (``None`` where they do not
    apply); the message reads ``FILE:LINE: field 'F' = V: reason``.
    """

    def __init__(self, file: Any, reason: str, *, line: int | None = None,
                 field: str | None = None, value: Any = None):
        self.file = None if file is None else str(file)
        self.line, self.field, self.value, self.reason = line, field, value, reason
        where = ""
        if self.file is not None:
            where = self.file + (f":{line}" if line is not None else "") + ": "
        elif line is not None:
            where = f"line {line}: "
        if field is not None:
            where += f"field '{field}'"
            if value is not None:
                where += f" = {_show(value)}"
            where += ": "
        elif value is not None:
            where += f"{_show(value)}: "
        super().__init__(where + reason)


class PhotometryWarning(UserWarning):
    """Something in a luminaire file that was accepted but looks wrong (e.g. a non-unity value in
    a field the format reserves)."""


def _show(value: Any, limit: int = 60) -> str:
    if isinstance(value, str):
        text = repr(value)
    elif isinstance(value, np.ndarray):
        text = np.array2string(value, precision=6, separator=", ", threshold=8)
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


# --- photometric units -------------------------------------------------------------------------

def luminance(rgb: Any) -> np.ndarray | float:
    """``w . rgb`` with ``w`` = :data:`LUMINANCE_WEIGHTS`, over the last axis."""
    a = np.asarray(rgb, dtype=np.float64)
    out = a @ np.asarray(LUMINANCE_WEIGHTS)
    return float(out) if np.ndim(out) == 0 else out


def normalise_colour(colour: Any = (1.0, 1.0, 1.0), *, what: str = "colour",
                     file: Any = None) -> np.ndarray:
    """``colour / luminance(colour)``: a linear RGB triple of luminance 1.

    A scalar means grey. Refused (:class:`PhotometryError` naming ``what``): anything that is not
    three finite numbers, a negative component, and black (luminance 0), which carries no light
    whatever its photometric value.
    """
    try:
        c = np.asarray(colour, dtype=np.float64)
    except (TypeError, ValueError):
        raise PhotometryError(file, "must be an RGB triple of numbers", field=what, value=colour) from None
    if c.ndim == 0:
        c = np.full(3, float(c))
    if c.shape != (3,):
        raise PhotometryError(file, f"must be an RGB triple (3 numbers), got shape {c.shape}",
                              field=what, value=colour)
    if not np.all(np.isfinite(c)):
        raise PhotometryError(file, "must be finite numbers", field=what, value=colour)
    if np.any(c < 0):
        raise PhotometryError(file, "has a negative component: a light colour is a non-negative "
                                    "linear RGB", field=what, value=colour)
    y = luminance(c)
    if not y > 0:
        raise PhotometryError(file, "is black (luminance 0): a photometric light needs a colour "
                                    "with luminance > 0, which is then normalised to 1",
                              field=what, value=colour)
    return c / y


def _check_efficacy(efficacy: float | None) -> float:
    """``efficacy``, or :data:`LUMINOUS_EFFICACY` read *now* when it is ``None`` (so the one
    constant is looked up at call time: a test may monkeypatch it, and every conversion follows)."""
    k = float(LUMINOUS_EFFICACY if efficacy is None else efficacy)
    if not (math.isfinite(k) and k > 0):
        raise PhotometryError(None, "must be a finite number > 0 (lm/W)", field="efficacy", value=efficacy)
    return k


def photometric_to_radiometric(value: Any, colour: Any = (1.0, 1.0, 1.0), *,
                               efficacy: float | None = None, what: str = "value") -> np.ndarray:
    """A photometric value (cd, lm, cd/m^2 or lux; scalar or array) -> radiometric RGB (W/sr, W,
    W/(m^2 sr) or W/m^2), ``value / efficacy * normalise_colour(colour)``; the RGB is the last axis.
    Negative or non-finite values are refused."""
    v = np.asarray(value, dtype=np.float64)
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise PhotometryError(None, "must be finite and >= 0", field=what, value=value)
    return v[..., None] / _check_efficacy(efficacy) * normalise_colour(colour)


def radiometric_to_photometric(rgb: Any, *, efficacy: float | None = None) -> np.ndarray | float:
    """Radiometric RGB (last axis) -> photometric value, ``efficacy * luminance(rgb)``: W/sr -> cd,
    W -> lm, W/(m^2 sr) -> cd/m^2, W/m^2 -> lux."""
    return _check_efficacy(efficacy) * luminance(rgb)


def candela_to_radiant_intensity(cd, colour=(1.0, 1.0, 1.0), *, efficacy=None):
    """Luminous intensity (cd) -> radiant intensity RGB (W/sr)."""
    return photometric_to_radiometric(cd, colour, efficacy=efficacy, what="intensity")


def lumens_to_watts(lm, colour=(1.0, 1.0, 1.0), *, efficacy=None):
    """Luminous flux (lm) -> radiant flux RGB (W)."""
    return photometric_to_radiometric(lm, colour, efficacy=efficacy, what="flux")


def nits_to_radiance(cd_m2, colour=(1.0, 1.0, 1.0), *, efficacy=None):
    """Luminance (cd/m^2) -> radiance RGB (W/(m^2 sr))."""
    return photometric_to_radiometric(cd_m2, colour, efficacy=efficacy, what="luminance")


def lux_to_irradiance(lux, colour=(1.0, 1.0, 1.0), *, efficacy=None):
    """Illuminance (lux) -> irradiance RGB (W/m^2)."""
    return photometric_to_radiometric(lux, colour, efficacy=efficacy, what="illuminance")


def radiant_intensity_to_candela(rgb, *, efficacy=None):
    """Radiant intensity RGB (W/sr) -> luminous intensity (cd)."""
    return radiometric_to_photometric(rgb, efficacy=efficacy)


def watts_to_lumens(rgb, *, efficacy=None):
    """Radiant flux RGB (W) -> luminous flux (lm)."""
    return radiometric_to_photometric(rgb, efficacy=efficacy)


def radiance_to_nits(rgb, *, efficacy=None):
    """Radiance RGB (W/(m^2 sr)) -> luminance (cd/m^2)."""
    return radiometric_to_photometric(rgb, efficacy=efficacy)


def irradiance_to_lux(rgb, *, efficacy=None):
    """Irradiance RGB (W/m^2) -> illuminance (lux)."""
    return radiometric_to_photometric(rgb, efficacy=efficacy)


# --- the frame ---------------------------------------------------------------------------------

def direction_from_angles(c_deg: Any, gamma_deg: Any) -> np.ndarray:
    """Unit directions (..., 3) in the luminaire frame: ``(sin g cos C, sin g sin C, -cos g)``."""
    c, g = np.radians(np.asarray(c_deg, dtype=np.float64)), np.radians(np.asarray(gamma_deg, dtype=np.float64))
    c, g = np.broadcast_arrays(c, g)
    sg = np.sin(g)
    return np.stack([sg * np.cos(c), sg * np.sin(c), -np.cos(g)], axis=-1)


def angles_from_direction(d: Any) -> tuple[np.ndarray, np.ndarray]:
    """(C in [0, 360), gamma in [0, 180]) in degrees of directions (..., 3) in the luminaire frame
    (need not be unit length; a zero vector gives gamma = 90, C = 0)."""
    d = np.asarray(d, dtype=np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    gamma = np.degrees(np.arctan2(np.hypot(x, y), -z))
    c = np.mod(np.degrees(np.arctan2(y, x)), 360.0)
    c = np.where(c >= 360.0, 0.0, c)
    return c, gamma


def aim_from_look_at(position: Any, look_at: Any) -> np.ndarray:
    """The unit aim direction from ``position`` towards ``look_at`` (refused when they coincide)."""
    p, q = np.asarray(position, dtype=np.float64), np.asarray(look_at, dtype=np.float64)
    v = q - p
    n = float(np.linalg.norm(v))
    if not (math.isfinite(n) and n > 0):
        raise PhotometryError(None, "equals the luminaire's position: no aim direction",
                              field="look_at", value=list(map(float, q)))
    return v / n


def luminaire_frame(aim: Any = (0.0, -1.0, 0.0), roll_deg: float = 0.0) -> np.ndarray:
    """The 3x3 matrix whose columns are the world directions of the luminaire's local +X (C = 0),
    +Y (C = 90) and +Z (zenith); ``world = M @ local``.

    With ``aim`` = world -Y (straight down) and no roll, local X, Y, Z = world +X, -Z, +Y. Another
    aim turns that frame by the smallest rotation taking world -Y onto ``aim`` (straight up, where
    that rotation is not unique, uses a half turn about world +X). ``roll_deg`` then turns the
    luminaire about its aim axis, C = 0 towards C = 90.
    """
    a = np.asarray(aim, dtype=np.float64)
    n = float(np.linalg.norm(a)) if a.shape == (3,) else float("nan")
    if not (math.isfinite(n) and n > 0):
        raise PhotometryError(None, "must be a non-zero 3-vector", field="aim", value=aim)
    r = float(roll_deg)
    if not math.isfinite(r):
        raise PhotometryError(None, "must be a finite angle in degrees", field="roll", value=roll_deg)
    a = a / n
    down = np.array([0.0, -1.0, 0.0])
    base = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])   # columns X, Y, Z
    cosang = float(np.clip(down @ a, -1.0, 1.0))
    if cosang < -1.0 + 1e-12:
        rot = np.diag([1.0, -1.0, -1.0])
    else:                                   # Rodrigues, axis down x a, written without the angle
        v = np.cross(down, a)
        vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
        rot = np.eye(3) + vx + vx @ vx / (1.0 + cosang)
    m = rot @ base
    cr, sr = math.cos(math.radians(r)), math.sin(math.radians(r))
    x, y = m[:, 0] * cr + m[:, 1] * sr, -m[:, 0] * sr + m[:, 1] * cr
    return np.stack([x, y, m[:, 2]], axis=1)


# --- the candela table -------------------------------------------------------------------------

def _gamma_weights(g0: np.ndarray, g1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``int_{g0}^{g1} w(g) sin g dg`` of the two linear hat weights of an interval (radians):
    ``W0`` for the weight 1 at g0, ``W1`` for the weight 1 at g1."""
    h = g1 - g0
    ds = (np.sin(g1) - np.sin(g0)) / h
    return np.cos(g0) - ds, ds - np.cos(g1)


@dataclass(frozen=True, eq=False)
class Photometry:
    """A luminaire's luminous intensity, type C, expanded to the full sphere of C planes.

    * ``c_angles`` (nC,), degrees, strictly increasing from 0 to 360 (the 360 plane closes the
      turn; an axially symmetric table has exactly the two planes 0 and 360);
    * ``gamma_angles`` (nG >= 2,), degrees, strictly increasing within [0, 180]; the intensity is
      **zero outside** [gamma_angles[0], gamma_angles[-1]] (e.g. above the horizon of a 0-90 file);
    * ``candela`` (nC, nG), cd, finite and >= 0, already including the file's multipliers;
    * ``source`` (the file), ``format`` ("IES" or "EULUMDAT"), ``version`` (e.g. "LM-63-2002"),
      ``symmetry`` (the file's), ``lamp_flux`` (rated lamp lumens the table was measured for;
      ``None`` for absolute photometry), ``info`` (everything else the file said).

    Between the tabulated angles the intensity is **bilinear in (C, gamma)** (periodic in C), and
    :meth:`flux` is the exact integral of that interpolant over the sphere.
    """

    c_angles: np.ndarray
    gamma_angles: np.ndarray
    candela: np.ndarray
    source: str = "<photometry>"
    format: str = "table"
    version: str = ""
    symmetry: str = "none"
    lamp_flux: float | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        src = self.source
        c = np.array(self.c_angles, dtype=np.float64).ravel()
        g = np.array(self.gamma_angles, dtype=np.float64).ravel()
        t = np.array(self.candela, dtype=np.float64)
        if c.size < 2 or not np.all(np.isfinite(c)) or c[0] != 0.0 or c[-1] != 360.0 \
                or np.any(np.diff(c) <= 0):
            raise PhotometryError(src, "must increase strictly from 0 to 360 degrees",
                                  field="c_angles", value=c)
        if g.size < 2 or not np.all(np.isfinite(g)) or g[0] < 0.0 or g[-1] > 180.0 \
                or np.any(np.diff(g) <= 0):
            raise PhotometryError(src, "must be at least 2 angles increasing strictly within "
                                       "[0, 180] degrees", field="gamma_angles", value=g)
        if t.shape != (c.size, g.size):
            raise PhotometryError(src, f"has shape {t.shape}, expected (len(c_angles), "
                                       f"len(gamma_angles)) = {(c.size, g.size)}", field="candela")
        bad = ~np.isfinite(t) | (t < 0)
        if np.any(bad):
            j, k = np.argwhere(bad)[0]
            raise PhotometryError(src, f"must be finite and >= 0 (at C = {c[j]:g}, gamma = "
                                       f"{g[k]:g} deg)", field="candela", value=float(t[j, k]))
        for a in (c, g, t):
            a.setflags(write=False)
        object.__setattr__(self, "c_angles", c)
        object.__setattr__(self, "gamma_angles", g)
        object.__setattr__(self, "candela", t)
        object.__setattr__(self, "info", dict(self.info))
        object.__setattr__(self, "_table", None)

    # -- evaluation --

    def intensity(self, c_deg: Any, gamma_deg: Any) -> np.ndarray:
        """Luminous intensity (cd) at C, gamma (degrees, broadcast): bilinear in (C, gamma),
        periodic in C, zero for gamma outside the tabulated range."""
        c = np.mod(np.asarray(c_deg, dtype=np.float64), 360.0)
        g = np.asarray(gamma_deg, dtype=np.float64)
        c, g = np.broadcast_arrays(c, g)
        C, G, T = self.c_angles, self.gamma_angles, self.candela
        j = np.clip(np.searchsorted(C, c, side="right") - 1, 0, C.size - 2)
        k = np.clip(np.searchsorted(G, g, side="right") - 1, 0, G.size - 2)
        t = (c - C[j]) / (C[j + 1] - C[j])
        s = (g - G[k]) / (G[k + 1] - G[k])
        val = ((1 - t) * ((1 - s) * T[j, k] + s * T[j, k + 1])
               + t * ((1 - s) * T[j + 1, k] + s * T[j + 1, k + 1]))
        inside = (g >= G[0]) & (g <= G[-1])
        return np.where(inside, val, 0.0)

    def intensity_local(self, d: Any) -> np.ndarray:
        """Intensity (cd) towards directions (..., 3) given in the luminaire frame."""
        return self.intensity(*angles_from_direction(d))

    def cell_flux(self) -> np.ndarray:
        """(nC-1, nG-1): the exact luminous flux (lm) of the bilinear interpolant in each cell
        [C_j, C_j+1] x [g_k, g_k+1], ``int int I(C, g) sin g dg dC``."""
        C, G, T = np.radians(self.c_angles), np.radians(self.gamma_angles), self.candela
        w0, w1 = _gamma_weights(G[:-1], G[1:])
        dc = np.diff(C)[:, None]
        lo = T[:-1, :-1] + T[1:, :-1]                  # the two C corners at g_k
        hi = T[:-1, 1:] + T[1:, 1:]                    # ... at g_k+1
        return 0.5 * dc * (lo * w0[None, :] + hi * w1[None, :])

    def flux(self) -> float:
        """Total luminous flux (lm): the exact integral over the sphere of the bilinear
        interpolant (so an isotropic table gives exactly 4 pi I)."""
        return float(self.cell_flux().sum())

    @property
    def peak(self) -> float:
        """The largest tabulated intensity (cd)."""
        return float(self.candela.max())

    # -- scaling --

    def scaled(self, multiplier: float = 1.0, *, maintenance_factor: float = 1.0,
               target_flux: float | None = None) -> "Photometry":
        """A copy with its intensities scaled, for the scene's luminaire fields.

        ``target_flux`` (lm), when given, first rescales the table so that :meth:`flux` equals it
        (it replaces the file's absolute level, keeping its shape); ``multiplier`` and
        ``maintenance_factor`` then multiply the result, so the emitted flux is
        ``(target_flux or flux()) * multiplier * maintenance_factor``.
        ``multiplier`` > 0; 0 < ``maintenance_factor`` <= 1 (it models depreciation); ``target_flux`` > 0.
        """
        def positive(name, v, upper=None):
            try:
                x = float(v)
            except (TypeError, ValueError):
                raise PhotometryError(self.source, "must be a number", field=name, value=v) from None
            if not (math.isfinite(x) and x > 0) or (upper is not None and x > upper):
                rng = f"in (0, {upper:g}]" if upper is not None else "> 0"
                raise PhotometryError(self.source, f"must be a finite number {rng}", field=name, value=v)
            return x

        factor = positive("multiplier", multiplier) * positive("maintenance_factor", maintenance_factor, 1.0)
        if target_flux is not None:
            want = positive("target_flux", target_flux)
            have = self.flux()
            if not have > 0:
                raise PhotometryError(self.source, "cannot be met: the luminaire emits nothing "
                                                   "(every candela value is 0)", field="target_flux",
                                      value=target_flux)
            factor *= want / have
        info = dict(self.info)
        info["scale"] = info.get("scale", 1.0) * factor
        return replace(self, candela=self.candela * factor, info=info)

    # -- sampling --

    def sampling_table(self) -> "SamplingTable":
        """The (cached) :class:`SamplingTable` of this table."""
        if self._table is None:
            object.__setattr__(self, "_table", SamplingTable.build(self))
        return self._table

    def sample(self, u1: Any, u2: Any) -> tuple[np.ndarray, np.ndarray]:
        """Directions (N, 3) in the luminaire frame and their pdf (1/sr); see :class:`SamplingTable`."""
        return self.sampling_table().sample(u1, u2)

    def pdf(self, d: Any) -> np.ndarray:
        """The sampling pdf (1/sr) of directions (..., 3) in the luminaire frame."""
        return self.sampling_table().pdf(d)


@dataclass(frozen=True, eq=False)
class SamplingTable:
    """A piecewise-constant distribution of directions over the cells of a :class:`Photometry`.

    Cell (j, k) = [C_j, C_j+1] x [g_k, g_k+1] is chosen with probability ``cell_flux / flux`` (the
    exact flux of the bilinear intensity in it, i.e. proportional to the integral of I sin g over
    the cell); inside the cell the direction is uniform in solid angle (uniform in C and in
    cos g). So the pdf is constant per cell, ``cell_pdf = cell_flux / (flux * cell solid angle)``
    (1/sr), and it is > 0 wherever the intensity is. A photon leaving in direction w then carries
    luminous power ``I(w) / pdf(w)`` (lm), whose expectation is exactly :meth:`Photometry.flux`:
    the radiant intensity weighting is exact, only its variance depends on the table.

    Two uniform numbers make a direction (inversion, one per dimension): ``u1`` picks the column j
    from ``marginal_cdf`` (C), ``u2`` the row k from ``conditional_cdf[j]`` (gamma); each, rescaled
    within its bin, places C (linearly) and cos g (linearly) inside the cell. The arrays are meant
    to be copied to the device as they are (float32 is enough for the CDFs).
    """

    c_edges: np.ndarray          # (nC,) radians
    gamma_edges: np.ndarray      # (nG,) radians
    cos_edges: np.ndarray        # (nG,) cos(gamma_edges), decreasing
    marginal_cdf: np.ndarray     # (nC,)   0 .. 1 over the C columns
    conditional_cdf: np.ndarray  # (nC-1, nG) 0 .. 1 over the gamma rows of each column
    cell_flux: np.ndarray        # (nC-1, nG-1) lm
    cell_pdf: np.ndarray         # (nC-1, nG-1) 1/sr
    flux: float                  # lm

    @classmethod
    def build(cls, p: Photometry) -> "SamplingTable":
        mass = p.cell_flux()
        mass = np.where(mass > 0, mass, 0.0)                  # rounding can leave -0.0
        total = float(np.cumsum(mass.sum(axis=1))[-1])
        if not total > 0:
            raise PhotometryError(p.source, "the luminaire emits nothing (every candela value is 0): "
                                            "there is nothing to sample", field="candela")
        ce, ge = np.radians(p.c_angles), np.radians(p.gamma_angles)
        cos_e = np.cos(ge)
        # Each CDF is divided by its own last partial sum, so it ends at exactly 1 and bins of
        # zero mass at either end have exactly equal bounds: u in [0, 1) never lands in them.
        col = mass.sum(axis=1)
        marg = np.concatenate([[0.0], np.cumsum(col)])
        marg /= marg[-1]
        cond = np.concatenate([np.zeros((mass.shape[0], 1)), np.cumsum(mass, axis=1)], axis=1)
        last = cond[:, -1:]
        with np.errstate(invalid="ignore", divide="ignore"):
            cond = np.where(last > 0, cond / np.where(last > 0, last, 1.0),
                            np.linspace(0.0, 1.0, mass.shape[1] + 1)[None, :])
        omega = np.diff(ce)[:, None] * (cos_e[:-1] - cos_e[1:])[None, :]
        pdf = mass / (total * omega)
        arrays = [ce, ge, cos_e, marg, cond, mass, pdf]
        for a in arrays:
            a.setflags(write=False)
        return cls(*arrays, total)

    def sample(self, u1: Any, u2: Any) -> tuple[np.ndarray, np.ndarray]:
        """Directions (N, 3) in the luminaire frame and their pdf (N,) in 1/sr from uniform numbers
        ``u1``, ``u2`` in [0, 1) (values of 1 are clamped just below)."""
        one = np.nextafter(1.0, 0.0)
        u1 = np.clip(np.asarray(u1, dtype=np.float64).ravel(), 0.0, one)
        u2 = np.clip(np.asarray(u2, dtype=np.float64).ravel(), 0.0, one)
        if u1.shape != u2.shape:
            raise PhotometryError(None, f"u1 and u2 differ in size ({u1.size} and {u2.size})",
                                  field="u")
        m = self.marginal_cdf
        j = np.clip(np.searchsorted(m, u1, side="right") - 1, 0, m.size - 2)
        t = np.clip((u1 - m[j]) / (m[j + 1] - m[j]), 0.0, 1.0)
        cond = self.conditional_cdf[j]                                  # (N, nG)
        k = np.clip((cond <= u2[:, None]).sum(axis=1) - 1, 0, cond.shape[1] - 2)
        lo, hi = cond[np.arange(k.size), k], cond[np.arange(k.size), k + 1]
        s = np.clip((u2 - lo) / (hi - lo), 0.0, 1.0)
        c = self.c_edges[j] + t * (self.c_edges[j + 1] - self.c_edges[j])
        cg = self.cos_edges[k] + s * (self.cos_edges[k + 1] - self.cos_edges[k])
        sg = np.sqrt(np.maximum(0.0, 1.0 - cg * cg))
        d = np.stack([sg * np.cos(c), sg * np.sin(c), -cg], axis=-1)
        return d, self.cell_pdf[j, k]

    def pdf(self, d: Any) -> np.ndarray:
        """The pdf (1/sr) of directions (..., 3) in the luminaire frame; 0 outside the table."""
        c, g = angles_from_direction(d)
        c, g = np.radians(c), np.radians(g)
        ce, ge = self.c_edges, self.gamma_edges
        j = np.clip(np.searchsorted(ce, c, side="right") - 1, 0, ce.size - 2)
        k = np.clip(np.searchsorted(ge, g, side="right") - 1, 0, ge.size - 2)
        inside = (g >= ge[0]) & (g <= ge[-1])
        return np.where(inside, self.cell_pdf[j, k], 0.0)


# --- symmetry expansion ------------------------------------------------------------------------

_ROUND = 6        # decimals to which angles are identified with their mirror images


def _r(a: float) -> float:
    return round(float(a), _ROUND) + 0.0


def _expand(c_given: np.ndarray, rows: np.ndarray, symmetry: str) -> tuple[np.ndarray, np.ndarray]:
    """Complete the C planes ``c_given`` (rows: (n, nG)) to 0..360 by the symmetry:

    * ``axial``: one plane, the same in every direction (-> planes 0 and 360);
    * ``quadrant``: planes 0..90, mirrored about the 0-180 and the 90-270 planes;
    * ``bilateral-0-180``: planes 0..180, mirrored about the 0-180 plane, I(C) = I(360 - C);
    * ``bilateral-90-270``: planes 90..270, mirrored about the 90-270 plane, I(C) = I(180 - C);
    * ``none``: planes 0..360 (or 0..<360: the 360 plane is then a copy of the 0 plane).
    """
    if symmetry == "axial":
        return np.array([0.0, 360.0]), np.stack([rows[0], rows[0]])
    lookup = {_r(a): i for i, a in enumerate(c_given)}
    if symmetry == "none":
        lookup.setdefault(360.0, lookup[0.0])
        full = sorted(lookup)
        return np.array(full, dtype=np.float64), rows[np.array([lookup[a] for a in full])]
    if symmetry == "quadrant":
        images = [c_given, 180.0 - c_given, 180.0 + c_given, 360.0 - c_given]

        def src(a):
            a = a if a <= 180.0 else 360.0 - a
            return a if a <= 90.0 else 180.0 - a
    elif symmetry == "bilateral-0-180":
        images = [c_given, 360.0 - c_given]

        def src(a):
            return a if a <= 180.0 else 360.0 - a
    elif symmetry == "bilateral-90-270":
        images = [c_given, 180.0 - c_given]

        def src(a):
            return a if 90.0 <= a <= 270.0 else (180.0 - a) % 360.0
    else:                                                   # pragma: no cover - internal
        raise ValueError(symmetry)
    full = sorted({_r(a % 360.0) for a in np.concatenate(images)} | {360.0})
    idx = [lookup[_r(src(a))] for a in full]
    return np.array(full, dtype=np.float64), rows[np.array(idx)]


# --- number reading ----------------------------------------------------------------------------

_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")


def _number(tok: str, source: str, line: int, what: str) -> float:
    if _NUMBER.match(tok):
        return float(tok)
    low = tok.strip().lower().lstrip("+-")
    if low in ("nan", "inf", "infinity"):
        raise PhotometryError(source, "is not a finite number", line=line, field=what, value=tok)
    raise PhotometryError(source, "is not a number", line=line, field=what, value=tok)


class _Tokens:
    """The whitespace- (or comma-) separated numbers of ``lines`` from ``start`` on, each with its
    1-based line number, read in order however they wrap across lines."""

    def __init__(self, lines: Sequence[str], start: int, source: str):
        self.source = source
        self.items: list[tuple[str, int]] = []
        for i in range(start, len(lines)):
            for tok in re.split(r"[\s,]+", lines[i].strip()):
                if tok:
                    self.items.append((tok, i + 1))
        self.pos = 0
        self.last_line = len(lines)

    def number(self, what: str) -> tuple[float, int]:
        if self.pos >= len(self.items):
            raise PhotometryError(self.source, f"the file ends before {what} (truncated file, or "
                                               f"a count earlier in the file is too large)",
                                  line=self.last_line)
        tok, line = self.items[self.pos]
        self.pos += 1
        return _number(tok, self.source, line, what), line

    def integer(self, what: str) -> tuple[int, int]:
        x, line = self.number(what)
        if x != int(x):
            raise PhotometryError(self.source, "must be an integer", line=line, field=what, value=x)
        return int(x), line

    def numbers(self, n: int, what: str) -> tuple[np.ndarray, list[int]]:
        vals, lines = [], []
        for i in range(n):
            x, line = self.number(f"{what} {i + 1} of {n}")
            vals.append(x)
            lines.append(line)
        return np.array(vals, dtype=np.float64), lines

    def finish(self, what: str) -> None:
        left = len(self.items) - self.pos
        if left:
            tok, line = self.items[self.pos]
            raise PhotometryError(self.source, f"{left} value(s) after the last {what} (first {tok!r}): "
                                               f"a count earlier in the file is too small, or the "
                                               f"file has extra data", line=line)


def _strictly_increasing(a: np.ndarray, lines: list[int], source: str, what: str) -> None:
    bad = np.nonzero(np.diff(a) <= 0)[0]
    if bad.size:
        i = int(bad[0]) + 1
        raise PhotometryError(source, f"must increase strictly: {a[i - 1]:g} is followed by {a[i]:g}",
                              line=lines[i], field=what, value=float(a[i]))


def _intensities_ok(vals: np.ndarray, lines: list[int], source: str, what: str) -> None:
    for x, line in zip(vals.tolist(), lines):                     # Python floats: plain reprs
        if not math.isfinite(x):
            raise PhotometryError(source, "is not a finite number", line=line, field=what, value=x)
        if x < 0:
            raise PhotometryError(source, "is negative: luminous intensities are >= 0",
                                  line=line, field=what, value=x)


def _read_text(path: Any) -> tuple[str, str]:
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise PhotometryError(p, f"cannot be read: {e.strerror or e}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")           # IES and EULUMDAT files predate UTF-8; any byte is a char
    return text.lstrip("\ufeff"), str(p)


# --- IES LM-63 ---------------------------------------------------------------------------------

_IES_HEADERS = {
    "IESNA:LM-63-1995": "LM-63-1995",
    "IESNA:LM-63-2002": "LM-63-2002",
    "IES:LM-63-2019": "LM-63-2019",
    "IESNA91": "LM-63-1991",
}
_FILE_GENERATION_TYPES = {       # LM-63-2019, the 2nd number of the ballast line
    1.00001: "undefined", 1.00010: "computer simulation",
    1.00000: "test at an unaccredited lab", 1.00100: "test at an unaccredited lab, lumen scaled",
    1.01000: "test at an unaccredited lab, interpolated angles",
    1.01100: "test at an unaccredited lab, interpolated angles, lumen scaled",
    1.10000: "test at an accredited lab", 1.10100: "test at an accredited lab, lumen scaled",
    1.11000: "test at an accredited lab, interpolated angles",
    1.11100: "test at an accredited lab, interpolated angles, lumen scaled",
}
_TILT = re.compile(r"^\s*TILT\s*=\s*(.*?)\s*$", re.IGNORECASE)
_KEYWORD = re.compile(r"^\s*\[([^\]]*)\]\s*(.*?)\s*$")


def read_ies(path: Any) -> Photometry:
    """Read an IES LM-63 file; see :func:`parse_ies`."""
    text, source = _read_text(path)
    return parse_ies(text, source)


def parse_ies(text: str, source: str = "<ies>") -> Photometry:
    """Parse the text of an IES LM-63 photometric file (1986 header-less, ``IESNA91``,
    ``IESNA:LM-63-1995``, ``IESNA:LM-63-2002``, ``IES:LM-63-2019``) into a :class:`Photometry`.

    Read: the header line, the keyword lines (``[KEY] value``, ``[MORE]`` continuing the previous
    one; the 1986 form's free label lines), ``TILT=NONE``, then numbers separated by white space
    (or commas), wrapped across lines in any way::

        lamps  lumens/lamp  multiplier  nV  nH  type  units  width  length  height
        ballast-factor  <2nd field>  input-watts
        nV vertical angles, nH horizontal angles, nH x nV candela (one horizontal angle at a time)

    The candela values are multiplied by the **candela multiplier** and the **ballast factor**.
    The 2nd field of the ballast line depends on the version: in LM-63-1986 and -1991 it is the
    *ballast-lamp photometric factor* and multiplies the candela too; LM-63-1995 found that
    makers fold it into the ballast factor and made it "future use" (set to 1), as is LM-63-2002
    (so it is not applied there, and a value other than 1 gives a :class:`PhotometryWarning`); in
    LM-63-2019 it is the *file generation type* (e.g. 1.10100, accredited lab, lumen scaled), a
    code, never a factor (recorded in ``info``). ``lumens/lamp`` = -1 means absolute photometry
    (``lamp_flux`` None); otherwise ``lamp_flux`` = lamps x lumens/lamp, and the candela stay as
    the file gives them (for those lamps). The luminous opening (width, length, height; feet for
    units 1, metres for 2) goes into ``info`` in metres.

    Only **type C** photometry (photometric type 1) is read. Types A (3) and B (2) put the polar
    axis horizontally; turning them into type C means resampling the table on another grid, which
    is not exact, so they are refused. ``TILT=INCLUDE`` and ``TILT=<file>`` (lamp-tilt factors for
    HID lamps) are refused too: only ``TILT=NONE``.

    Type C angles: vertical from 0 to 90, 90 to 180 or 0 to 180 (zero intensity outside);
    horizontal 0 (one angle: axially symmetric), 0 to 90 (quadrant symmetric), 0 to 180 (symmetric
    about the 0-180 plane), 90 to 270 (symmetric about the 90-270 plane) or 0 to 360 (none); the
    table is expanded to the full 0..360 turn (see :func:`_expand`).
    """
    lines = text.lstrip("\ufeff").splitlines()
    if not any(ln.strip() for ln in lines):
        raise PhotometryError(source, "is empty: not an IES LM-63 file")
    first = lines[0].strip()
    head = first.upper().replace(" ", "")
    version = None
    for key, ver in _IES_HEADERS.items():
        if head == key:
            version = ver
    if version is None:
        if head.startswith("IESNA") or head.startswith("IES:"):
            raise PhotometryError(source, "is not a known LM-63 header (known: IESNA:LM-63-1995, "
                                          "IESNA:LM-63-2002, IES:LM-63-2019, IESNA91, or none for "
                                          "LM-63-1986)", line=1, value=first)
        version, start = "LM-63-1986", 0
    else:
        start = 1

    keywords: dict[str, str] = {}
    labels: list[str] = []
    last_key = None
    tilt_at = None
    for i in range(start, len(lines)):
        ln = lines[i]
        m = _TILT.match(ln)
        if m:
            tilt_at, tilt = i, m.group(1)
            break
        if not ln.strip():
            continue
        k = _KEYWORD.match(ln)
        if k and version != "LM-63-1986":
            name, value = k.group(1).strip().upper(), k.group(2)
            if name == "MORE" and last_key is not None:
                keywords[last_key] += "\n" + value
            else:
                keywords[name] = value if name not in keywords else keywords[name] + "\n" + value
                last_key = name
        else:
            labels.append(ln.rstrip())
    if tilt_at is None:
        raise PhotometryError(source, "has no 'TILT=' line: every LM-63 file has one after its "
                                      "keywords (truncated file, or not an IES file)",
                              line=len(lines))
    if tilt.upper() == "INCLUDE":
        raise PhotometryError(source, "TILT=INCLUDE is not supported: ppm-cl reads only TILT=NONE "
                                      "(no lamp-tilt factors)", line=tilt_at + 1, value=lines[tilt_at].strip())
    if tilt.upper() != "NONE":
        raise PhotometryError(source, f"TILT names a tilt file ({tilt!r}), which is not supported: "
                                      f"ppm-cl reads only TILT=NONE (no lamp-tilt factors)",
                              line=tilt_at + 1, value=lines[tilt_at].strip())

    tk = _Tokens(lines, tilt_at + 1, source)
    n_lamps, ln_ = tk.integer("number of lamps")
    if n_lamps < 1:
        raise PhotometryError(source, "must be >= 1", line=ln_, field="number of lamps", value=n_lamps)
    lumens, ln_ = tk.number("lumens per lamp")
    if not (lumens > 0 or lumens == -1):
        raise PhotometryError(source, "must be > 0, or -1 for absolute photometry", line=ln_,
                              field="lumens per lamp", value=lumens)
    multiplier, ln_ = tk.number("candela multiplier")
    if not multiplier > 0:
        raise PhotometryError(source, "must be > 0", line=ln_, field="candela multiplier", value=multiplier)
    n_v, ln_ = tk.integer("number of vertical angles")
    if n_v < 2:
        raise PhotometryError(source, "must be >= 2", line=ln_, field="number of vertical angles", value=n_v)
    n_h, ln_ = tk.integer("number of horizontal angles")
    if n_h < 1:
        raise PhotometryError(source, "must be >= 1", line=ln_, field="number of horizontal angles", value=n_h)
    ptype, ln_ = tk.integer("photometric type")
    if ptype in (2, 3):
        name = {2: "B", 3: "A"}[ptype]
        raise PhotometryError(source, f"type {name} photometry is not supported: ppm-cl reads type C "
                                      f"(photometric type 1) only; types A and B have a horizontal "
                                      f"polar axis and converting them needs resampling",
                              line=ln_, field="photometric type", value=ptype)
    if ptype != 1:
        raise PhotometryError(source, "must be 1 (type C), 2 (type B) or 3 (type A)", line=ln_,
                              field="photometric type", value=ptype)
    units, ln_ = tk.integer("units type")
    if units not in (1, 2):
        raise PhotometryError(source, "must be 1 (feet) or 2 (metres)", line=ln_, field="units type", value=units)
    dims = [tk.number(w)[0] for w in ("width", "length", "height")]
    ballast, ln_ = tk.number("ballast factor")
    if not ballast > 0:
        raise PhotometryError(source, "must be > 0", line=ln_, field="ballast factor", value=ballast)
    second_name = {"LM-63-1986": "ballast-lamp photometric factor",
                   "LM-63-1991": "ballast-lamp photometric factor",
                   "LM-63-2019": "file generation type"}.get(version, "future use")
    second, ln2 = tk.number(second_name)
    watts, ln_ = tk.number("input watts")
    if watts < 0:
        raise PhotometryError(source, "must be >= 0", line=ln_, field="input watts", value=watts)

    factor = multiplier * ballast
    info: dict[str, Any] = {"keywords": keywords, "labels": labels, "n_lamps": n_lamps,
                            "lumens_per_lamp": None if lumens == -1 else lumens,
                            "multiplier": multiplier, "ballast_factor": ballast,
                            "input_watts": watts, "units": "feet" if units == 1 else "metres",
                            "opening_m": tuple(x * (FOOT if units == 1 else 1.0) for x in dims)}
    if second_name == "ballast-lamp photometric factor":
        if not second > 0:
            raise PhotometryError(source, "must be > 0", line=ln2, field=second_name, value=second)
        factor *= second
        info["ballast_lamp_factor"] = second
    elif second_name == "future use":
        if second != 1.0:
            warnings.warn(f"{source}:{ln2}: field 'future use' = {second!r}: {version} reserves this "
                          f"field (the former ballast-lamp photometric factor) and expects 1; it is "
                          f"not applied", PhotometryWarning, stacklevel=2)
        info["future_use"] = second
    else:
        info["file_generation_type"] = second
        info["file_generation"] = next((v for k, v in _FILE_GENERATION_TYPES.items()
                                        if abs(k - second) < 5e-6), "unknown code")

    vert, vlines = tk.numbers(n_v, "vertical angle")
    horiz, hlines = tk.numbers(n_h, "horizontal angle")
    _strictly_increasing(vert, vlines, source, "vertical angle")
    _strictly_increasing(horiz, hlines, source, "horizontal angle")
    if vert[0] not in (0.0, 90.0) or vert[-1] not in (90.0, 180.0) or vert[0] == vert[-1]:
        raise PhotometryError(source, f"type C vertical angles must run from 0 to 90, 90 to 180 or "
                                      f"0 to 180 degrees; these run from {vert[0]:g} to {vert[-1]:g}",
                              line=vlines[0], field="vertical angles")
    h0, h1 = horiz[0], horiz[-1]
    if n_h == 1 and h0 == 0.0:
        symmetry = "axial"
    elif h0 == 0.0 and h1 == 90.0:
        symmetry = "quadrant"
    elif h0 == 0.0 and h1 == 180.0:
        symmetry = "bilateral-0-180"
    elif h0 == 90.0 and h1 == 270.0:
        symmetry = "bilateral-90-270"
    elif h0 == 0.0 and h1 == 360.0:
        symmetry = "none"
    else:
        raise PhotometryError(source, f"type C horizontal angles must be 0 alone, or run from 0 to "
                                      f"90, 0 to 180, 90 to 270 or 0 to 360 degrees; these run from "
                                      f"{h0:g} to {h1:g} ({n_h} angles)",
                              line=hlines[0], field="horizontal angles")
    cd, cdlines = tk.numbers(n_h * n_v, "candela value")
    _intensities_ok(cd, cdlines, source, "candela value")
    tk.finish("candela value")
    rows = cd.reshape(n_h, n_v) * factor
    c_full, table = _expand(horiz, rows, symmetry)
    return Photometry(c_full, vert, table, source=source, format="IES", version=version,
                      symmetry=symmetry, lamp_flux=None if lumens == -1 else n_lamps * lumens,
                      info=info)


# --- EULUMDAT ----------------------------------------------------------------------------------

_LDT_SYMMETRY = {0: "none", 1: "axial", 2: "bilateral-0-180", 3: "bilateral-90-270", 4: "quadrant"}


def read_ldt(path: Any) -> Photometry:
    """Read a EULUMDAT file; see :func:`parse_ldt`."""
    text, source = _read_text(path)
    return parse_ldt(text, source)


def parse_ldt(text: str, source: str = "<ldt>") -> Photometry:
    """Parse the text of a EULUMDAT (.ldt) file into a :class:`Photometry`.

    The format is one field per line: 1 company, 2 Ityp (0..3), 3 Isym (0..4), 4 Mc (C planes in
    0..360), 5 Dc, 6 Ng (gamma angles), 7 Dg, 8-12 report number, luminaire name and number, file
    name, date, 13-21 luminaire and luminous-area dimensions (mm), 22 downward flux fraction (%),
    23 LOR (%), 24 conversion factor for the intensities, 25 tilt during measurement, 26 number n
    of lamp sets, then per field n lines (26a numbers of lamps, 26b types, 26c total luminous flux
    of each set (lm), 26d colour, 26e colour rendering, 26f watts), 27 ten direct ratios, 28 the
    Mc C angles, 29 the Ng gamma angles, 30 the intensities in cd/klm (one C plane at a time) of
    the planes Mc1..Mc2 that the symmetry keeps (lines 28 on may also wrap several numbers per
    line):

    * Isym 0: no symmetry, all Mc planes (the 360 plane is a copy of the 0 plane);
    * Isym 1: symmetric about the vertical axis, one plane;
    * Isym 2: symmetric to the C0-C180 plane, planes 0..180 (Mc/2 + 1);
    * Isym 3: symmetric to the C90-C270 plane, planes 270..360/0..90 in that order (Mc/2 + 1);
    * Isym 4: symmetric to both, planes 0..90 (Mc/4 + 1).

    cd = cd/klm x (lamp flux / 1000) x conversion factor, where the lamp flux is the sum of the
    sets' 26c (each already the *total* flux of its set's lamps, so it is not multiplied by the
    number of lamps). A negative number of lamps marks absolute photometry, where 26c is the
    luminaire's flux; the same formula then gives absolute candela (``lamp_flux`` None). The LOR
    is **not** applied: the cd/klm values already include it (their integral is LOR x 1000 lm);
    the file's LOR and the one the table integrates to are both kept in ``info``.
    """
    lines = text.lstrip("\ufeff").splitlines()
    if not any(ln.strip() for ln in lines):
        raise PhotometryError(source, "is empty: not a EULUMDAT file")
    pos = [0]

    def raw(what: str) -> tuple[str, int]:
        i = pos[0]
        if i >= len(lines):
            raise PhotometryError(source, f"the file ends before line {i + 1} ({what}): truncated "
                                          f"EULUMDAT file", line=len(lines))
        pos[0] += 1
        return lines[i].strip(), i + 1

    def num(what: str) -> float:
        s, line = raw(what)
        tok = s.replace(",", ".") if s.count(",") == 1 and "." not in s else s
        return _number(tok, source, line, what)

    def integer(what: str, lo: int | None = None, hi: int | None = None) -> tuple[int, int]:
        x = num(what)
        line = pos[0]
        if x != int(x):
            raise PhotometryError(source, "must be an integer", line=line, field=what, value=x)
        v = int(x)
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f"from {lo} to {hi}" if hi is not None else f">= {lo}"
            raise PhotometryError(source, f"must be {rng}", line=line, field=what, value=v)
        return v, line

    company, _ = raw("company identification")
    ityp, _ = integer("Ityp (type indicator)", 0, 3)
    isym, _ = integer("Isym (symmetry indicator)", 0, 4)
    mc, mc_line = integer("Mc (number of C planes)", 1)

    def need(ok: bool, reason: str) -> None:
        if not ok:
            raise PhotometryError(source, reason, line=mc_line, field="Mc (number of C planes)", value=mc)

    need(isym != 0 or mc >= 2, "Isym 0 (no symmetry) needs at least 2 C planes")
    need(isym not in (2,) or mc % 2 == 0, "Isym 2 needs an even number of C planes")
    need(isym not in (3, 4) or mc % 4 == 0, f"Isym {isym} needs a number of C planes divisible by 4")
    dc = num("Dc (distance between C planes)")
    if dc < 0:
        raise PhotometryError(source, "must be >= 0 (0: not equidistant)", line=pos[0],
                              field="Dc (distance between C planes)", value=dc)
    ng, _ = integer("Ng (number of gamma angles)", 2)
    dg = num("Dg (distance between gamma angles)")
    if dg < 0:
        raise PhotometryError(source, "must be >= 0 (0: not equidistant)", line=pos[0],
                              field="Dg (distance between gamma angles)", value=dg)
    texts = [raw(w)[0] for w in ("measurement report number", "luminaire name", "luminaire number",
                                 "file name", "date/user")]
    dims = [num(w) for w in ("length/diameter of luminaire", "width of luminaire", "height of luminaire",
                             "length/diameter of luminous area", "width of luminous area",
                             "height of luminous area C0", "height of luminous area C90",
                             "height of luminous area C180", "height of luminous area C270")]
    dff = num("downward flux fraction (%)")
    lor = num("light output ratio LORL (%)")
    if not 0 <= lor:
        raise PhotometryError(source, "must be >= 0", line=pos[0], field="light output ratio LORL (%)", value=lor)
    cfli = num("conversion factor for luminous intensities")
    if not cfli > 0:
        raise PhotometryError(source, "must be > 0 (it multiplies every intensity)", line=pos[0],
                              field="conversion factor for luminous intensities", value=cfli)
    tilt = num("tilt of luminaire during measurement")
    n_sets, _ = integer("number of standard sets of lamps", 1)
    counts = []
    for i in range(n_sets):
        v, line = integer(f"number of lamps (set {i + 1})")
        if v == 0:
            raise PhotometryError(source, "must not be 0 (negative marks absolute photometry)",
                                  line=line, field=f"number of lamps (set {i + 1})", value=v)
        counts.append(v)
    types = [raw(f"type of lamps (set {i + 1})")[0] for i in range(n_sets)]
    fluxes = []
    for i in range(n_sets):
        v = num(f"total luminous flux of lamps (set {i + 1})")
        if not v > 0:
            raise PhotometryError(source, "must be > 0 (lm): the intensities are per 1000 lm of it",
                                  line=pos[0], field=f"total luminous flux of lamps (set {i + 1})", value=v)
        fluxes.append(v)
    colours = [raw(f"colour appearance (set {i + 1})")[0] for i in range(n_sets)]
    cris = [raw(f"colour rendering (set {i + 1})")[0] for i in range(n_sets)]
    watts = [num(f"wattage including ballast (set {i + 1})") for i in range(n_sets)]
    direct = [num(f"direct ratio {i + 1} of 10") for i in range(10)]

    tk = _Tokens(lines, pos[0], source)
    c_all, c_lines = tk.numbers(mc, "C angle")
    g_all, g_lines = tk.numbers(ng, "gamma angle")
    _strictly_increasing(c_all, c_lines, source, "C angle")
    _strictly_increasing(g_all, g_lines, source, "gamma angle")
    if c_all[0] != 0.0 or c_all[-1] >= 360.0:
        raise PhotometryError(source, f"C angles must start at 0 and stay below 360 degrees (they run "
                                      f"from {c_all[0]:g} to {c_all[-1]:g})", line=c_lines[0],
                              field="C angles")
    if g_all[0] < 0.0 or g_all[-1] > 180.0:
        raise PhotometryError(source, f"gamma angles must lie within 0..180 degrees (they run from "
                                      f"{g_all[0]:g} to {g_all[-1]:g})", line=g_lines[0],
                              field="gamma angles")

    def plane_at(i: int, angle: float) -> None:
        if abs(c_all[i] - angle) > 1e-6:
            raise PhotometryError(source, f"Isym {isym} needs C plane {i + 1} of {mc} at {angle:g} "
                                          f"degrees, found {c_all[i]:g}", line=c_lines[i],
                                  field="C angle", value=float(c_all[i]))

    if isym == 0:
        stored = list(range(mc))
    elif isym == 1:
        stored = [0]
    elif isym == 2:
        stored = list(range(mc // 2 + 1))
        plane_at(mc // 2, 180.0)
    elif isym == 3:
        stored = [(3 * mc // 4 + k) % mc for k in range(mc // 2 + 1)]
        plane_at(3 * mc // 4, 270.0)
        plane_at(mc // 4, 90.0)
    else:
        stored = list(range(mc // 4 + 1))
        plane_at(mc // 4, 90.0)
    vals, vlines = tk.numbers(len(stored) * ng, "luminous intensity (cd/klm)")
    _intensities_ok(vals, vlines, source, "luminous intensity (cd/klm)")
    tk.finish("luminous intensity")

    lamp_flux = float(sum(fluxes))
    scale = lamp_flux / 1000.0 * cfli
    rows = vals.reshape(len(stored), ng) * scale
    c_given = c_all[stored]
    symmetry = _LDT_SYMMETRY[isym]
    if isym == 3:                         # 270..360/0..90 -> its mirror image 90..270, same rows
        c_given = np.mod(180.0 - c_given, 360.0)
        order = np.argsort(c_given)
        c_given, rows = c_given[order], rows[order]
    absolute = any(n < 0 for n in counts)
    info = {"company": company, "ityp": ityp, "isym": isym, "mc": mc, "dc": dc, "ng": ng, "dg": dg,
            "report": texts[0], "luminaire_name": texts[1], "luminaire_number": texts[2],
            "file_name": texts[3], "date_user": texts[4], "dimensions_mm": tuple(dims),
            "dff_percent": dff, "lor_percent": lor, "conversion_factor": cfli, "tilt_deg": tilt,
            "lamp_sets": [{"lamps": n, "type": t, "flux_lm": f, "colour": c, "cri": r, "watts": w}
                          for n, t, f, c, r, w in zip(counts, types, fluxes, colours, cris, watts)],
            "direct_ratios": tuple(direct), "absolute": absolute}
    c_full, table = _expand(c_given, rows, symmetry)
    p = Photometry(c_full, g_all, table, source=source, format="EULUMDAT", version="EULUMDAT",
                   symmetry=symmetry, lamp_flux=None if absolute else lamp_flux, info=info)
    p.info["computed_lor_percent"] = 100.0 * p.flux() / lamp_flux
    return p


# --- by extension ------------------------------------------------------------------------------

def read_photometry(path: Any) -> Photometry:
    """Read ``path`` as IES (``.ies``) or EULUMDAT (``.ldt``), by its extension (any case)."""
    ext = Path(path).suffix.lower()
    if ext == ".ies":
        return read_ies(path)
    if ext == ".ldt":
        return read_ldt(path)
    raise PhotometryError(path, f"has extension {ext or '(none)'!r}: a luminaire file is IES LM-63 "
                                f"('.ies') or EULUMDAT ('.ldt')")


def load_luminaire(path: Any, *, multiplier: float = 1.0, maintenance_factor: float = 1.0,
                   target_flux: float | None = None) -> Photometry:
    """:func:`read_photometry` then :meth:`Photometry.scaled` with the scene's fields."""
    return read_photometry(path).scaled(multiplier, maintenance_factor=maintenance_factor,
                                        target_flux=target_flux)
