"""Every render option, defined once: name, type, default, unit, choices and help.

:class:`RenderOptions` *is* the table: each field is declared with :func:`option`, whose metadata
the command line (:func:`add_arguments` generates argparse from it), the scene file's optional
``[render]`` table (:func:`from_sources`) and Python keywords all read. Lower layers take their
values from a ``RenderOptions`` and keep no defaults of their own.

Precedence: the defaults below < the scene file's ``[render]`` table < command-line flags or
Python keywords. An unknown name is an error with a "did you mean"; so is a value of the wrong
type or outside its choices (as pbrt-v4 reports unused parameters, and Mitsuba 3 checks plugin
parameters against their declaration). Older spellings keep working: ``kernel`` for
``radiance_kernel``; the radius schedules ``pppm`` and ``ppm`` for ``global`` and ``per-pixel``.

Each option says whether it may change when a render is resumed (``resume=True``: what ends the
render or what is printed, such as the pass cap, the time cap, the error target and the
checkpoint cadence); everything else shapes the estimate and must stay as the checkpoint has it.
"""
from __future__ import annotations

import difflib
import math
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any, Callable

from . import smoothing
from .constants import EDGE_RAYS_AUTO, GUIDED_FLOOR, GUIDED_MAX_BINS
from .errors import PpmClError
from .estimate import CHANNELS, METRICS, SAMPLES
from .progressive import SCHEDULE_ALIASES, SCHEDULES
from .termination import RECORD_SPACING_NO_TARGET, RECORD_SPACING_TARGET, TARGETS

#: --target sensors: the error target is the sensors' (ppm_cl/sensors.py); --metric simultaneous:
#: the largest point bound at the level at which every sensor point holds together.
SENSOR_TARGET, SIMULTANEOUS_METRIC = "sensors", "simultaneous"
SIMULTANEOUS = ("sidak", "bonferroni")
SENSOR_DIRECT = ("shadow-rays", "photons")
#: direct_light: the image's direct light from photons (every photon stored at its first diffuse
#: hit) or by shadow rays at the hitpoints (ppm_cl/direct.py; photons carry only the light that
#: bounced, caustics included).
DIRECT_LIGHT = ("photons", "rays")

MODES = ("sppm", "ppm")
#: The value of a "switch" (a bool) or "count" (a whole number) option that lets it decide from the
#: others (RenderOptions.resolved).
AUTO = "auto"
#: The 'auto' options a cluster cannot split (each block of the adaptive radius and of the edge rays
#: depends on the merged blocks before it), and their value off: RenderOptions.splittable and
#: ppm_cl.cluster.ClusterRenderer.attach.
NOT_SPLITTABLE = {"adaptive_radius": False, "edge_rays": 0}
#: Where in its pixel each pass's eye ray starts (sppm): "independent" (a new uniform point every
#: pass) or "sobol" (the pixel's Owen-scrambled Sobol (0,2)-sequence, point j - 1 at pass j: each
#: point uniform, the passes stratified; cl/rng.h, pixel_sobol).
PIXEL_SAMPLINGS = ("independent", "sobol")
KERNELS = tuple(smoothing.KERNELS)
MAX_SIDE = 16384


class OptionError(PpmClError, ValueError):
    """A render option with an unknown name, a wrong type or a value out of range."""


# --- value kinds: (parse a string from the command line, check a typed value) -----------------

def _resolution(v: Any) -> tuple[int, int] | str:
    if isinstance(v, str):
        try:
            v = [int(s) for s in v.lower().split("x")]
        except ValueError:
            return "expected WxH, e.g. 512x384"
    if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_int(s) for s in v)):
        return "expected [width, height] (or WxH)"
    w, h = int(v[0]), int(v[1])
    if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
        return f"each side must be 1..{MAX_SIDE}"
    return w, h


def _probe(v: Any) -> tuple[int, int] | str:
    if isinstance(v, str):
        try:
            v = [int(s) for s in v.split(",")]
        except ValueError:
            return "expected X,Y pixel coordinates"
    if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(_is_int(s) for s in v)):
        return "expected a pixel [x, y]"
    x, y = int(v[0]), int(v[1])
    if x < 0 or y < 0:
        return "pixel coordinates are >= 0"
    return x, y


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) or type(v).__module__ == "numpy" and float(v).is_integer()


def _coerce(kind: str, v: Any) -> Any:
    """``v`` as a value of ``kind``, or a string saying why it is not one."""
    if kind == "int":
        if isinstance(v, str):
            try:
                return int(v)
            except ValueError:
                return "expected a whole number"
        return int(v) if _is_int(v) else "expected a whole number"
    if kind == "float":
        if isinstance(v, str):
            try:
                return float(v)
            except ValueError:
                return "expected a number"
        if isinstance(v, bool) or not isinstance(v, (int, float)) and type(v).__module__ != "numpy":
            return "expected a number"
        return float(v)
    if kind == "bool":
        if isinstance(v, str) and v.lower() in ("true", "false", "1", "0", "yes", "no"):
            return v.lower() in ("true", "1", "yes")
        return v if isinstance(v, bool) else "expected true or false"
    if kind in ("switch", "count"):     # a bool / a whole number, or "auto" (None): decided from the others
        if isinstance(v, str) and v.lower() == AUTO:
            return None
        v = _coerce("bool" if kind == "switch" else "int", v)
        if isinstance(v, str):
            return "expected true, false or 'auto'" if kind == "switch" else "expected a whole number or 'auto'"
        return v
    if kind == "str":
        return v if isinstance(v, str) else "expected a string"
    if kind == "resolution":
        return _resolution(v)
    if kind == "probes":
        if not isinstance(v, (list, tuple)):
            return "expected a list of pixels [[x, y], ...]"
        out = [_probe(p) for p in v]
        bad = [p for p in out if isinstance(p, str)]
        return bad[0] if bad else out
    raise AssertionError(kind)


def option(default: Any, help: str, *, kind: str, unit: str | None = None, choices: tuple | None = None,
           aliases: dict | None = None, resume: bool = False, check: Callable[[Any], str | None] | None = None,
           old_names: tuple = (), flag: str | None = None, cli: bool = True, group: str = "render",
           shown_default: str | None = None):
    """A :class:`RenderOptions` field with its table row in ``metadata``. ``check(value)`` returns
    why a value is refused (or None); ``aliases`` maps accepted spellings to choices; ``resume``:
    may differ from the checkpoint's value on ``--resume``; ``shown_default``: what ``--help`` prints
    for a None default (``none`` unless given)."""
    meta = dict(help=help, kind=kind, unit=unit, choices=choices, aliases=aliases or {}, resume=resume,
                check=check, old_names=old_names, flag=flag, cli=cli, group=group, shown_default=shown_default)
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=meta)
    return field(default=default, metadata=meta)


def _positive(v) -> str | None:
    return None if v > 0 and math.isfinite(v) else "must be a finite number > 0"


def _at_least(n):
    return lambda v: None if v >= n else f"must be >= {n}"


def _smooth(name: str) -> str | None:
    try:
        smoothing.get_kernel(name, for_laplacian=True)
    except ValueError as err:
        return str(err)
    return None


def _open_unit(v) -> str | None:
    return None if 0 < v < 1 else "must be in (0, 1)"


@dataclass
class RenderOptions:
    """The render's settings (see the module docstring; ``ppm-cl render --help`` prints this table)."""

    # --- termination ---------------------------------------------------------------------------
    passes: int | None = option(None, "cap on passes (default 64; no cap with an error target)", kind="int",
                                unit="passes", resume=True, check=_at_least(1), group="termination")
    max_time: float | None = option(None, "cap on the render's wall time", kind="float", unit="s", resume=True,
                                    check=_positive, group="termination")
    error: float | None = option(None, "stop when the estimated image error reaches this (default: no target)",
                                 kind="float", unit="radiance (or relative with --relative)", resume=True,
                                 check=_positive, group="termination")
    target: str = option("mean-error", "what --error is compared with: mean-error (an upper confidence limit of "
                         "the image's actual mean absolute, or relative, error: stops with the actual error at "
                         "0.8-1.0 of the target), bound (the --metric of the per-pixel bounds: each pixel within "
                         "its bound at the confidence; stops with the actual mean error at about half the target, "
                         "5-10x later) or sensors (the --metric of the sensor points' bounds; implied by "
                         "--no-image)", kind="str", choices=TARGETS + (SENSOR_TARGET,), resume=True,
                         group="termination")
    relative: bool = option(False, "error relative to each pixel's radiance (floored at 1e-3 of the image mean)",
                            kind="bool", resume=True, group="termination")
    metric: str = option("mean", "aggregate of the per-pixel (per-point) bound that the target compares with "
                         "(median, p95, max: with --target bound or sensors); simultaneous (sensors only): the "
                         "largest point bound at the Sidak/Bonferroni level at which every sensor point is within "
                         "its bound together", kind="str", choices=METRICS + (SIMULTANEOUS_METRIC,), resume=True,
                         group="termination")
    channel: str = option("luminance", "per-pixel error of the luminance or of the worst RGB channel",
                          kind="str", choices=CHANNELS, resume=True, group="termination")
    confidence: float = option(0.9, "confidence 1 - beta of the bound", kind="float", resume=True,
                               check=_open_unit, group="termination")
    max_flagged: float = option(0.05, "the error target counts as met only while at most this share of the covered "
                                "pixels is flagged (the bound's assumptions fail there)", kind="float",
                                unit="share of pixels", resume=True,
                                check=lambda v: None if 0 <= v <= 1 else "must be in [0, 1]", group="termination")
    min_passes: int = option(4, "no termination before this many passes", kind="int", unit="passes", resume=True,
                             check=_at_least(0), group="termination")
    record_spacing: float | None = option(None, "a pass's record (the error estimate, the log's error fields, the "
                                          "stop check) is computed at every pass up to 2 / this, then at passes "
                                          "at most this share of the pass number apart, and at the last pass: the "
                                          "stop comes less than this share of the passes after the target is met "
                                          "(default 0.05 with an error target, 0.25 without; 0: every pass; "
                                          "with --cluster every block)", kind="float",
                                          unit="share of the passes", resume=True,
                                          check=lambda v: None if 0 <= v <= 1 else "must be in [0, 1]",
                                          group="termination")
    # --- sampling ------------------------------------------------------------------------------
    photons_per_pass: int = option(100_000, "photons emitted per pass (the default by measurement: "
                                   "docs/performance.md, 'Defaults by measurement')", kind="int", unit="photons",
                                   check=_at_least(1))
    resolution: tuple[int, int] | None = option(None, "image size, overrides the scene's camera", kind="resolution",
                                                unit="WxH pixels")
    mode: str = option("sppm", "sppm: a new jittered eye ray every pass (pixel average); ppm: fixed hitpoints "
                       "at the pixel centres", kind="str", choices=MODES)
    pixel_sampling: str = option("sobol", "sppm: where each pass's eye ray starts in its pixel: independent "
                                 "(uniform, new every pass) or sobol (the pixel's scrambled Sobol sequence across "
                                 "passes: stratified, each point still uniform)", kind="str", choices=PIXEL_SAMPLINGS)
    edge_rays: int | None = option(None, "sppm: extra eye rays per pass, for the emission they see only, in the "
                                   "pixels where the emission seen (an emitter's outline, directly or through "
                                   "mirror and glass) is at least a quarter of the pixel's per-pass variance, "
                                   "chosen after each block of block_passes passes (ppm_cl/footprint.py); 0: off; "
                                   f"auto: {EDGE_RAYS_AUTO} wherever they apply (sppm with an image; off with "
                                   "--cluster, which cannot split them)", kind="count", unit="rays",
                                   check=_at_least(0), shown_default=AUTO)
    seed: int = option(1, "random seed (the kernels' counter-based RNG key)", kind="int",
                       check=lambda v: None if 0 <= v < 2**32 else
                       "must be an integer in [0, 2**32 - 1] (the kernels' RNG key is 32-bit)")
    device_sums: bool | None = option(None, "add each pass into the image's per-pixel sums on the device, in "
                                      "float32 partial sums that the host adds into its float64 sums every 8 "
                                      "passes and at each block end (ppm_cl/device_sums.py: the same sums to "
                                      "~1e-7; a default pass 15-17 % shorter at 512x384); auto: on wherever it "
                                      "applies (an image, the global schedule; on several devices the sums stay "
                                      "on the host) and the render may run 16 passes or more", kind="switch",
                                      shown_default=AUTO)
    photon_slots: int = option(12, "diffuse hits stored per photon path (6 lost 2 % of a Cornell box, 12 ~0.06 %)",
                               kind="int", unit="hits", check=_at_least(1))
    photon_depth: int = option(32, "bounces per photon path, specular included", kind="int", unit="bounces",
                               check=_at_least(1))
    eye_depth: int = option(16, "specular bounces of an eye ray before its diffuse hitpoint", kind="int",
                            unit="bounces", check=_at_least(1))
    direct_light: str = option("rays", "the image's direct light: rays (shadow rays at each pass's hitpoints: "
                               "exact for point, spot and luminaire lights, direct_area_samples per hitpoint for area "
                               "lights; photons then carry only light that bounced, caustics included; "
                               "docs/error-framework.md, 'Direct light by shadow rays') or photons (every photon is "
                               "stored at its first diffuse hit, as classic PPM)", kind="str", choices=DIRECT_LIGHT)
    direct_area_samples: int = option(1, "direct_light = rays: shadow rays per hitpoint, area light and pass",
                                      kind="int", unit="rays", check=_at_least(1))
    # --- radii ---------------------------------------------------------------------------------
    radius_schedule: str = option("global", "global: Knaus & Zwicker's radius sequence (independent passes); "
                                  "per-pixel: Hachisuka et al. 2008", kind="str", choices=SCHEDULES,
                                  aliases=SCHEDULE_ALIASES)
    alpha: float = option(2.0 / 3.0, "radius schedule exponent alpha", kind="float", check=_open_unit)
    radius: float | None = option(None, "initial radius (default: from radius_photons)", kind="float",
                                  unit="scene units", check=_positive)
    adaptive_radius: bool | None = option(None, "per-pixel radius scale s in [1/4, 2] times the global schedule, "
                                          "set after each block of block_passes passes from the pixel's estimated "
                                          "bias^2/variance balance (docs/error-framework.md, 'Adaptive radius'); "
                                          "auto: on wherever it applies (an image, the global schedule and the "
                                          "error estimate; off with --cluster, which cannot split it): it lowered "
                                          "the RMSE at equal time on every shipped scene measured "
                                          "(docs/validation.md)", kind="switch", shown_default=AUTO)
    guided_emission: bool = option(False, "learn each light's share of the photons from its photons' second moment "
                                   "at the hitpoints, after each block of block_passes passes, frozen within the "
                                   "next; each photon weighs power share / probability, so passes stay unbiased "
                                   "(ppm_cl/guided.py; image only)", kind="bool")
    guided_floor: float = option(GUIDED_FLOOR, "guided emission: this fraction of the photons is emitted by power "
                                 "whatever was learnt (a light's photon weight is at most 1 / floor)", kind="float",
                                 check=lambda v: None if 0 < v <= 1 else "must be in (0, 1]")
    guided_bins: int = option(1, "guided emission: also learn, within each light, the share of each of n x n cells "
                              "of its direction sampler's two uniforms (its primary sample space) and warp them "
                              "in proportion (docs/error-framework.md, 'Emission direction bins'); 1: the light "
                              "shares only", kind="int", unit="cells per axis",
                              check=lambda v: None if 1 <= v <= GUIDED_MAX_BINS else f"must be in 1..{GUIDED_MAX_BINS}")
    guided_cost: bool = option(False, "guided emission: weigh each light's (or cell's) share by its photons' cost "
                               "too, sqrt(M / c) instead of sqrt(M), c = 1 + kappa x the photons stored per photon "
                               "emitted there (docs/error-framework.md, 'Emission cost'): least variance x time "
                               "instead of variance per photon", kind="bool")
    radius_photons: float = option(20.0, "default initial radius: this many photons of one pass per disc on average "
                                   "(20 at 100k photons a pass: docs/performance.md, 'Defaults by measurement')",
                                   kind="float", unit="photons", check=_positive)
    # --- the error estimate --------------------------------------------------------------------
    radiance_kernel: str = option("biweight", "smoothing kernel of the radiance estimate", kind="str",
                                  choices=KERNELS, old_names=("kernel",), flag="--kernel")
    laplacian_kernel: str = option("biweight", "smoothing kernel of the Laplacian (smooth at its rim)", kind="str",
                                   choices=KERNELS, check=lambda v: _smooth(v))
    laplacian_radius_scale: float = option(3.0, "initial Laplacian radius / initial radius (calibrated: "
                                           "docs/validation.md)", kind="float", unit="x radius", check=_positive)
    alpha_laplacian: float = option(0.8, "the Laplacian radius' own schedule exponent", kind="float",
                                    check=lambda v: None if 0 < v <= 1 else "must be in (0, 1]")
    laplacian_every: int = option(8, "the Laplacian uses the photons of one path in this many", kind="int",
                                  unit="paths", check=_at_least(1))
    estimate_error: bool = option(True, "estimate the error (off: plain PPM, no Laplacian and no bound)", kind="bool")
    samples: str = option("paired", "bias-corrected samples of the variance: each pass with its own Laplacian "
                          "(paired) or the current one (pooled)", kind="str", choices=SAMPLES)
    # --- sensors (ppm_cl/sensors.py) ------------------------------------------------------------
    image: bool = option(True, "render the image; --no-image skips the eye pass entirely: sensors only (-o names "
                         "the output stem: a CSV, JSON and PNG per sensor beside it, and the JSON, log and "
                         "checkpoint; no EXR)", kind="bool", group="sensors")
    sensor_direct: str = option("shadow-rays", "direct light at sensor points: shadow-rays (exact for point, spot "
                                "and luminaire lights, sampled for area lights; photons carry only bounced light) "
                                "or photons (everything from plane-crossing photons: the closed-form check)",
                                kind="str", choices=SENSOR_DIRECT, group="sensors")
    sensor_area_samples: int = option(16, "shadow rays per sensor point, area light and pass", kind="int",
                                      unit="rays", check=_at_least(1), group="sensors")
    sensor_slots: int = option(8, "sensor-plane crossings stored per photon path (the log's sensors.lost says how "
                               "many did not fit)", kind="int", unit="crossings", check=_at_least(1), group="sensors")
    sensor_radius: float | None = option(None, "initial radius at sensor points (default: from the sensor's photon "
                                         "density and point spacing)", kind="float", unit="scene units",
                                         check=_positive, group="sensors")
    simultaneous: str = option("sidak", "how the simultaneous bound over sensor points is made: sidak "
                               "((1 - beta)^(1/P) per point) or bonferroni (1 - beta/P)", kind="str",
                               choices=SIMULTANEOUS, resume=True, group="sensors")
    # --- outputs -------------------------------------------------------------------------------
    probes: list | None = option(None, "pixels logged every pass", kind="probes", unit="X,Y", resume=True,
                                 flag="--probe", group="output")
    checkpoint_every: int = option(8, "passes between checkpoints (0: only at the end)", kind="int", unit="passes",
                                   resume=True, check=_at_least(0), group="output")
    exposure: float = option(0.0, "exposure of the PNG preview", kind="float", unit="stops", resume=True,
                             check=lambda v: None if abs(v) <= 64 else "must be within +-64 stops", group="output")
    # --- a cluster render (--cluster, a run argument like --device: where it runs, not what) ------
    block_passes: int = option(8, "passes per block: with --cluster a task runs one block, the host merges blocks in "
                               "pass order, logs one line and applies the stop rules per block (the result is "
                               "bit-identical for a given block size; another size changes only the rounding); "
                               "with adaptive_radius the radius scale is recomputed after each block and frozen "
                               "within it",
                               kind="int", unit="passes", resume=True, check=_at_least(1), group="cluster")
    checkpoint_seconds: float = option(120.0, "with --cluster: the least wall time between periodic checkpoints; a "
                                       "merged block that crosses a multiple of checkpoint_every writes one only "
                                       "if this long has passed since the last (or the start), since each rewrites "
                                       "the whole state, 432 bytes a pixel (340 MB at 1024x768); the final "
                                       "checkpoint is always written; 0: every such block", kind="float", unit="s",
                                       resume=True, check=_at_least(0), group="cluster")

    @property
    def no_image(self) -> bool:
        """Sensors only: no eye pass, no image (``image = false``, ``--no-image``)."""
        return not self.image

    @property
    def edge_rays_apply(self) -> bool:
        """Whether edge rays can apply: ``sppm`` with an image."""
        return self.mode == "sppm" and not self.no_image

    @property
    def edge_rays_on(self) -> bool:
        """Whether the eye pass traces edge rays: ``edge_rays`` > 0 (or 'auto') where they apply."""
        return (EDGE_RAYS_AUTO if self.edge_rays is None else self.edge_rays) > 0 and self.edge_rays_apply

    @property
    def adaptive_radius_conflict(self) -> str | None:
        """Why the adaptive radius cannot apply to this render (None: it can)."""
        if self.radius_schedule != "global":
            return "radius_schedule = 'per-pixel' shrinks each pixel's radius its own way"
        if not self.estimate_error:
            return "estimate_error = false: the rule needs the Laplacian and the variance"
        if self.no_image:
            return "image = false: the rule scales the image's radii (the sensors' stay on the global schedule)"
        return None

    @property
    def device_sums_conflict(self) -> str | None:
        """Why the image's sums cannot be added on the device here (None: they can; the renderer
        also needs one device, and 'auto' a render of at least device_sums.MIN_PASSES passes)."""
        if self.no_image:
            return "image = false: there are no image sums (the sensors' stay on the host)"
        if self.radius_schedule != "global":
            return "radius_schedule = 'per-pixel' updates each pixel's radius and flux on the host every pass"
        return None

    def auto_names(self) -> tuple[str, ...]:
        """The options left 'auto' (None) here."""
        return tuple(n for n in AUTO_OPTIONS if getattr(self, n) is None)

    def resolved(self) -> "RenderOptions":
        """These options with every 'auto' (None) decided: ``adaptive_radius`` on wherever it
        applies (:attr:`adaptive_radius_conflict`), ``edge_rays`` ``EDGE_RAYS_AUTO`` wherever they
        apply (:attr:`edge_rays_apply`), else 0. The renderer keeps the resolved options, so a
        checkpoint records what the render did and a resume cannot change it. (A cluster render
        resolves them to off first: :meth:`splittable`.)"""
        kw = {}
        if self.adaptive_radius is None:
            kw["adaptive_radius"] = self.adaptive_radius_conflict is None
        if self.edge_rays is None:
            kw["edge_rays"] = EDGE_RAYS_AUTO if self.edge_rays_apply else 0
        if self.device_sums is None:
            from .device_sums import MIN_PASSES
            kw["device_sums"] = self.device_sums_conflict is None and self.pass_cap >= MIN_PASSES
        return self.replace(**kw) if kw else self

    def splittable(self) -> "RenderOptions":
        """These options with what 'auto' would turn on and a cluster cannot split off
        (:data:`NOT_SPLITTABLE`)."""
        kw = {k: v for k, v in NOT_SPLITTABLE.items() if getattr(self, k) is None}
        return self.replace(**kw) if kw else self

    @property
    def pass_cap(self) -> float:
        """``passes``, or 64 without an error target; with a target only ``max_time`` or an
        explicit ``passes`` caps the render."""
        if self.passes is not None:
            return self.passes
        return math.inf if self.error is not None else 64

    @property
    def record_share(self) -> float:
        """``record_spacing``, or its default: 0.05 with an error target, 0.25 without."""
        if self.record_spacing is not None:
            return self.record_spacing
        return RECORD_SPACING_TARGET if self.error is not None else RECORD_SPACING_NO_TARGET

    def __post_init__(self):
        self.validate()

    def validate(self, source: str = "render option") -> "RenderOptions":
        """Coerce every value to its kind, map aliases, check it; raises :class:`OptionError`."""
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None:
                object.__setattr__(self, f.name, check_value(f.name, v, source))
        if self.no_image and self.target != SENSOR_TARGET:
            object.__setattr__(self, "target", SENSOR_TARGET)        # no image: the target is the sensors'
        if self.metric == SIMULTANEOUS_METRIC and self.target != SENSOR_TARGET:
            raise OptionError(f"{source} metric = 'simultaneous': only for the sensors' target (target = sensors "
                              f"or image = false)")
        if self.error is not None and not self.estimate_error:
            raise OptionError(f"{source} error = {self.error!r}: a target needs the error estimate "
                              f"(estimate_error = true)")
        if self.adaptive_radius and (why := self.adaptive_radius_conflict) is not None:
            raise OptionError(f"{source} adaptive_radius = true: {why}; it scales the global schedule from the "
                              f"image's error estimate (leave it 'auto' to have it wherever it applies)")
        if self.device_sums and (why := self.device_sums_conflict) is not None:
            raise OptionError(f"{source} device_sums = true: {why} (leave it 'auto')")
        if self.guided_emission and (self.no_image or self.target == SENSOR_TARGET):
            raise OptionError(f"{source} guided_emission = true: it learns each light's share from the image's "
                              f"hitpoints, and this render's target is its sensors (image = false or target = "
                              f"'sensors'); leave guided_emission off")
        if self.guided_cost and not self.guided_emission:
            raise OptionError(f"{source} guided_cost = true: the cost-aware rule is part of guided emission; set "
                              f"guided_emission = true as well (or guided_cost = false)")
        if self.guided_bins > 1 and not self.guided_emission:
            raise OptionError(f"{source} guided_bins = {self.guided_bins}: the direction bins are part of guided "
                              f"emission; set guided_emission = true as well (or guided_bins = 1)")
        if self.error is not None and self.target == "mean-error" and self.metric != "mean":
            raise OptionError(f"{source} metric = {self.metric!r}: aggregates the per-pixel bounds, so it needs "
                              f"target = 'bound' (the mean-error target is the image's mean error)")
        return self

    def as_dict(self) -> dict:
        return asdict(self)

    def replace(self, **kw) -> "RenderOptions":
        return RenderOptions(**{**self.as_dict(), **canonical_names(kw, "render option")})


OPTIONS = {f.name: f for f in fields(RenderOptions)}
#: The options that may be 'auto' (their kind "switch" or "count").
AUTO_OPTIONS = tuple(n for n, f in OPTIONS.items() if f.metadata["kind"] in ("switch", "count"))
OLD_NAMES = {old: f.name for f in OPTIONS.values() for old in f.metadata["old_names"]}


def default(name: str) -> Any:
    f = OPTIONS[name]
    return f.default_factory() if f.default is MISSING else f.default


def canonical_names(values: dict, source: str) -> dict:
    """``values`` keyed by option names (old spellings mapped); an unknown name is an error."""
    out = {}
    for k, v in values.items():
        name = OLD_NAMES.get(k, k)
        if name not in OPTIONS:
            hint = difflib.get_close_matches(k, list(OPTIONS) + list(OLD_NAMES), n=1)
            raise OptionError(f"{source}: unknown option {k!r}" + (f" (did you mean {hint[0]!r}?)" if hint else "")
                              + "; `ppm-cl render --help` lists every option")
        out[name] = v
    return out


def check_value(name: str, value: Any, source: str = "render option") -> Any:
    """``value`` coerced to option ``name``'s kind, aliases mapped; an error names the option,
    the value and the source (a scene file's ``[render]`` table, the command line, Python)."""
    m = OPTIONS[name].metadata

    def bad(why):
        raise OptionError(f"{source} {name} = {value!r}: {why}")
    v = _coerce(m["kind"], value)
    if isinstance(v, str) and m["kind"] != "str":
        bad(v)
    if m["kind"] == "str" and isinstance(v, str):
        v = m["aliases"].get(v, v)
        if m["choices"] and v not in m["choices"]:
            hint = difflib.get_close_matches(v, m["choices"], n=1)
            bad(f"choose one of {', '.join(m['choices'] + tuple(m['aliases']))}"
                + (f" (did you mean {hint[0]!r}?)" if hint else ""))
    elif m["kind"] == "str":
        bad("expected a string")
    if v is not None and m["check"] is not None and (why := m["check"](v)) is not None:   # None: 'auto'
        bad(why)
    return v


def from_sources(scene_settings: dict | None = None, scene_file: str | None = None, **keywords) -> RenderOptions:
    """Defaults < the scene's ``[render]`` table < ``keywords`` (CLI flags or Python keywords)."""
    values = {}
    if scene_settings:
        values.update(canonical_names(scene_settings, f"{scene_file}: [render]"))
        for k, v in values.items():
            values[k] = check_value(k, v, f"{scene_file}: [render] field")
    values.update(canonical_names(keywords, "render option"))
    return RenderOptions(**values)


def resume_conflicts(recorded: dict, given: dict) -> list[str]:
    """The options in ``given`` that may not change on resume and differ from ``recorded``."""
    out = []
    for name, v in canonical_names(given, "resume option").items():
        if OPTIONS[name].metadata["resume"]:
            continue
        was = recorded.get(name, default(name))
        now = check_value(name, v)
        was = check_value(name, was) if was is not None else None
        if now != was:
            out.append(f"{name} (checkpoint: {was!r}, given: {now!r})")
    return out


# --- the command line, generated from the table ------------------------------------------------

def flag_of(name: str) -> str:
    return OPTIONS[name].metadata["flag"] or "--" + name.replace("_", "-")


def _help(f) -> str:
    m = f.metadata
    d = default(f.name)
    parts = [m["help"]]
    if m["unit"]:
        parts.append(f"[{m['unit']}]")
    if m["choices"]:
        parts.append("{" + "|".join(m["choices"]) + "}" + (f" (also {', '.join(m['aliases'])})" if m["aliases"] else ""))
    parts.append(f"(default: {(m['shown_default'] or 'none') if d is None else d})")
    return " ".join(parts).replace("%", "%%")


def add_arguments(parser) -> None:
    """One flag per option, in groups; every flag's default is 'not given' (argparse.SUPPRESS),
    so only what the user typed overrides the scene's ``[render]`` table or a checkpoint."""
    import argparse
    groups = {}
    for f in OPTIONS.values():
        m = f.metadata
        if not m["cli"]:
            continue
        g = groups.get(m["group"]) or groups.setdefault(m["group"], parser.add_argument_group(f"{m['group']} options"))
        flags = list(dict.fromkeys([flag_of(f.name), "--" + f.name.replace("_", "-")]))
        kw = dict(dest=f.name, default=argparse.SUPPRESS, help=_help(f))
        if m["kind"] in ("bool", "switch"):
            g.add_argument(*flags, action=argparse.BooleanOptionalAction, **kw)
        elif m["kind"] == "probes":
            g.add_argument(*flags, action="append", type=_arg_type("probes", f.name), metavar="X,Y", **kw)
        else:
            g.add_argument(*flags, type=_arg_type(m["kind"], f.name), metavar=(m["unit"] or m["kind"]).split()[0].upper()
                           if not m["choices"] else "{" + ",".join(m["choices"]) + "}", **kw)


def _arg_type(kind: str, name: str):
    import argparse

    def parse(s: str):
        v = _probe(s) if kind == "probes" else _coerce(kind, s)
        if isinstance(v, str) and kind != "str":
            raise argparse.ArgumentTypeError(f"{s!r}: {v}")
        return v
    parse.__name__ = name
    return parse


__all__ = ["RenderOptions", "OPTIONS", "OptionError", "from_sources", "check_value", "canonical_names",
           "resume_conflicts", "add_arguments", "MODES", "PIXEL_SAMPLINGS", "SCHEDULES", "KERNELS", "METRICS", "CHANNELS", "SAMPLES"]
