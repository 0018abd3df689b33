"""Run Radiance on an exported scene (:func:`ppm_cl.scene.radiance.to_radiance`): illuminance at
the sensor points by ``rtrace -I``, with or without a photon map from ``mkpmap``.

:func:`rtrace_irradiance` returns Radiance's RGB irradiance (W/m^2) at a sensor's points and the
wall time it took. :func:`radiance_lux` turns it into lux: ``179 (w . E)`` with ppm-cl's weights
(the same quantity ppm-cl reports, for comparisons) or with Radiance's own (what Radiance's tools
would print); the module text of :mod:`ppm_cl.scene.radiance` explains the difference. A sensor's
``maintenance_factor`` is applied as ppm-cl applies it.

Settings: ``rtrace`` with ``-aa 0`` does no ambient caching, so every value is an independent
Monte Carlo estimate (the error falls as 1/sqrt(``-ad``) at a fixed ``-ab``); with ``-aa > 0`` the
irradiance cache interpolates between points, which is faster but biased in ways that do not
average out. :data:`DIFFUSE_LADDER` and :data:`CAUSTIC_LADDER` are the ladders the comparison
script climbs. ``-ab`` bounds the number of diffuse bounces (light after more bounces is lost, a
bias of ``rho^(ab + 1) / (1 - rho)`` relative to the first bounce for a room of albedo rho), and
``-lw`` drops rays whose weight falls below it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..constants import LUMINANCE_WEIGHTS
from ..photometry import LUMINOUS_EFFICACY
from ..scene.radiance import RADIANCE_WEIGHTS, RadianceError, RadianceExport, run_radiance


@dataclass(frozen=True)
class RtraceSettings:
    """One rung of a Radiance ladder: ``rtrace`` ambient settings and, optionally, photon maps."""

    ab: int = 2
    ad: int = 1024
    as_: int = 0
    aa: float = 0.0
    lw: float = 1e-4
    lr: int = -10                      # Russian roulette past |lr| reflections (negative: roulette only)
    global_photons: int = 0            # mkpmap -apg (0: none)
    caustic_photons: int = 0           # mkpmap -apc (0: none)
    bwidth: int = 50                   # photons per density estimate (rtrace -ap FILE BWIDTH)
    extra: tuple = field(default_factory=tuple)

    def args(self) -> list[str]:
        a = ["-ab", str(self.ab), "-ad", str(self.ad), "-as", str(self.as_), "-aa", f"{self.aa:g}",
             "-lw", f"{self.lw:g}", "-lr", str(self.lr)]
        return a + list(self.extra)

    def label(self) -> str:
        s = f"-ab {self.ab} -ad {self.ad} -aa {self.aa:g}"
        if self.global_photons:
            s += f" -apg {self.global_photons:.0e}"
        if self.caustic_photons:
            s += f" -apc {self.caustic_photons:.0e}"
        return s


#: Diffuse scenes: bounces and ambient divisions, no caching (every point independent).
DIFFUSE_LADDER = [RtraceSettings(ab=ab, ad=ad) for ab, ad in
                  [(2, 128), (3, 256), (4, 512), (6, 1024), (8, 2048), (8, 4096), (10, 8192)]]
#: Caustic scenes: a caustic photon map of growing size and a global one of a third of it, with
#: direct light by shadow rays. The caustic map alone is consulted where rays first meet a diffuse
#: surface, so the light a caustic spreads further (a headlamp's beam spot lighting the floor,
#: which lights the wall beside the beam) needs the global map: measured on the headlamp, the
#: caustic map alone put the wall outside the beam 15 % low at any -ab, with both maps 1 %.
CAUSTIC_LADDER = [RtraceSettings(ab=1, ad=256, global_photons=n // 3, caustic_photons=n) for n in
                  (10_000, 30_000, 100_000, 300_000, 1_000_000, 3_000_000)]


@dataclass
class RadianceResult:
    rgb: np.ndarray                    # (P, 3) irradiance, W/m^2, per channel
    seconds: float                     # wall time of mkpmap (if any) + rtrace
    settings: RtraceSettings
    pmap_seconds: float = 0.0


def make_photon_maps(export: RadianceExport, s: RtraceSettings, *, threads: int = 1, seed: int = 1,
                     timeout: float | None = None) -> tuple[list[str], float]:
    """``mkpmap`` for the rung's photon maps; (rtrace arguments that use them, seconds)."""
    if not (s.global_photons or s.caustic_photons):
        return [], 0.0
    args, use = ["mkpmap", "-fo+", "-n", str(threads), "-t", "0", "-apr", str(seed)], []
    if s.global_photons:
        args += ["-apg", "global.pm", str(s.global_photons)]
        use += ["-ap", "global.pm", str(s.bwidth)]
    if s.caustic_photons:
        args += ["-apc", "caustic.pm", str(s.caustic_photons)]
        use += ["-ap", "caustic.pm", str(s.bwidth)]
    t0 = time.perf_counter()
    run_radiance(args + [export.octree.name], cwd=export.folder, timeout=timeout)
    return use, time.perf_counter() - t0


def _maps(export: RadianceExport, settings: RtraceSettings, threads: int, seed: int, timeout) -> tuple[list, float]:
    """Both measurements' start: the export must have its octree; the rung's photon maps."""
    if export.octree is None:
        raise RadianceError(f"{export.folder}: no octree (export with octree=True)")
    return make_photon_maps(export, settings, threads=threads, seed=seed, timeout=timeout)


def rtrace_irradiance(export: RadianceExport, sensor: str, settings: RtraceSettings = RtraceSettings(), *,
                      threads: int = 1, seed: int = 1, timeout: float | None = None) -> RadianceResult:
    """Radiance's irradiance (RGB, W/m^2) at ``sensor``'s points, by ``rtrace -I`` (``seed``: the
    photon maps', if the settings have any)."""
    pm, t_pm = _maps(export, settings, threads, seed, timeout)
    pts = export.sensor_input(sensor)
    t0 = time.perf_counter()
    out = run_radiance(["rtrace", "-h", "-I+", "-ov", "-n", str(threads), *settings.args(), *pm,
                        export.octree.name], cwd=export.folder, stdin=pts, timeout=timeout)
    seconds = time.perf_counter() - t0
    vals = np.array(out.split(), float)
    n = len(pts.splitlines())
    if vals.size != 3 * n:
        raise RadianceError(f"rtrace returned {vals.size} numbers for {n} points of sensor {sensor!r}")
    rgb = vals.reshape(n, 3)
    if not np.all(np.isfinite(rgb)):
        raise RadianceError(f"rtrace returned non-finite irradiance for sensor {sensor!r}")
    return RadianceResult(rgb=rgb, seconds=seconds + t_pm, settings=settings, pmap_seconds=t_pm)


def rtrace_surface_irradiance(export: RadianceExport, sensor: str, settings: RtraceSettings = RtraceSettings(), *,
                              threads: int = 1, seed: int = 1, max_distance: float = 0.05,
                              timeout: float | None = None) -> RadianceResult:
    """Radiance's irradiance at ``sensor``'s points **read off the diffuse surface behind them**:
    a ray from each point against its measuring normal finds the surface (within
    ``max_distance``), and ``E = pi L / rho`` per channel (a Lambertian surface of albedo rho
    under irradiance E has radiance rho E / pi).

    This is how a Radiance user measures a caustic (a headlamp's beam on its test screen):
    ``rtrace -I`` at a point gathers by backward rays only, and a backward ray that reaches a lamp
    through a mirror counts nothing (light sources are direct light only), while the caustic
    photon map is looked up where rays hit surfaces. Measured on ``scenes/headlamp-screen.toml``,
    0.2 M caustic photons: ``-I`` at HV gives 71 lux, the wall's luminance gives 716 lux.
    ppm-cl's virtual screen 1 cm in front of the wall sees the same light as the wall, except for
    the light that crosses the 1 cm gap at a grazing angle."""
    pm, t_pm = _maps(export, settings, threads, seed, timeout)
    p = np.loadtxt(export.sensors[sensor], ndmin=2)
    rays = np.hstack([p[:, :3], -p[:, 3:]])
    t0 = time.perf_counter()
    out = run_radiance(["rtrace", "-h", "-ovLm", "-n", str(threads), *settings.args(), *pm, export.octree.name],
                       cwd=export.folder, stdin="\n".join(" ".join(f"{x:.9g}" for x in r) for r in rays).encode() + b"\n",
                       timeout=timeout)
    seconds = time.perf_counter() - t0
    rows = [line.split() for line in out.decode().splitlines() if line.strip()]
    if len(rows) != len(p):
        raise RadianceError(f"rtrace returned {len(rows)} rows for {len(p)} points of sensor {sensor!r}")
    rgb = np.empty((len(p), 3))
    for i, r in enumerate(rows):
        L, dist, mod = np.array(r[:3], float), float(r[3]), r[4]
        rho = export.albedo.get(mod)
        if rho is None or not dist <= max_distance or np.any(rho <= 0):
            raise RadianceError(f"sensor {sensor!r} point {i}: behind it (within {max_distance}) is {mod!r} at "
                                f"{dist:g}, not a diffuse surface with albedo > 0 in every channel: it cannot be "
                                "read off a surface")
        rgb[i] = np.pi * L / rho
    return RadianceResult(rgb=rgb, seconds=seconds + t_pm, settings=settings, pmap_seconds=t_pm)


def radiance_lux(rgb, *, maintenance_factor: float = 1.0, weights: str = "ppm-cl") -> np.ndarray:
    """Lux from RGB irradiance: ``179 (w . E) x maintenance_factor`` with ppm-cl's Rec. 709 weights
    (``weights="ppm-cl"``, for comparing with ppm-cl) or Radiance's (``"radiance"``)."""
    w = {"ppm-cl": LUMINANCE_WEIGHTS, "radiance": RADIANCE_WEIGHTS}[weights]
    return LUMINOUS_EFFICACY * (np.asarray(rgb, float) @ np.asarray(w, float)) * float(maintenance_factor)


__all__ = ["RtraceSettings", "RadianceResult", "DIFFUSE_LADDER", "CAUSTIC_LADDER", "rtrace_irradiance",
           "rtrace_surface_irradiance",
           "radiance_lux", "make_photon_maps"]
