"""What a render reports: the output files' paths, the EXR layers, the metadata, the per-pass log
record, the actual error against a reference, and the ETA.

:class:`OutputSet` turns ``-o NAME[.exr]`` into the set of files a render writes and checks
every one of them *before* the first pass (folder creatable and writable, no folder in the way,
a known extension), so that a render never runs to the end only to fail writing. The rest are
pure functions of a :class:`~ppm_cl.render.Renderer` and its :class:`~ppm_cl.estimate.ErrorEstimate`;
:mod:`.film` does the file formats.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import __version__, photometry
from .constants import LUMINANCE_WEIGHTS
from .errors import PpmClError
from .estimate import ErrorEstimate
from .film import LayerStack
from .termination import StopPredictor, mean_error_estimate

#: What ``-o`` may end in: the set is named by the stem, whichever of its members is given.
SET_SUFFIXES = (".exr", ".png", ".json", ".jsonl")
#: Image formats ppm-cl does not write: ``-o x.hdr`` is refused rather than guessed at.
OTHER_FORMATS = (".hdr", ".pfm", ".tif", ".tiff", ".jpg", ".jpeg", ".npz", ".npy", ".txt", ".csv")

#: The value written where a layer has no defined value (background pixels of
#: ``noise_bias_ratio``): EXR readers and compositing tools choke on NaN.
UNDEFINED = 0.0


class OutputError(PpmClError, ValueError):
    """An output path that cannot be written; raised before the first pass."""


@dataclass(frozen=True)
class OutputSet:
    """The files of one render: ``NAME.exr`` (layers + header metadata), ``NAME.json`` (the same
    metadata), ``NAME.png`` (preview), ``NAME.jsonl`` (the log), ``NAME.ckpt.npz`` (checkpoint)."""

    exr: Path
    png: Path
    json: Path
    jsonl: Path
    checkpoint: Path

    @classmethod
    def for_output(cls, output: str | os.PathLike, checkpoint: str | os.PathLike | None = None) -> "OutputSet":
        out = Path(output)
        if out.suffix.lower() in SET_SUFFIXES:
            stem = out.with_suffix("")
        elif out.suffix.lower() not in OTHER_FORMATS:
            stem = out                                   # NAME, or a NAME with dots in it
        else:
            raise OutputError(f"-o {output}: ppm-cl writes an OpenEXR image with a PNG preview, a JSON sidecar, a "
                              f"JSON-lines log and a checkpoint; name them NAME or NAME.exr (not {out.suffix!r})")
        if stem.name in ("", ".", ".."):
            raise OutputError(f"-o {output}: needs a file name, not a folder")
        named = lambda suffix: stem.with_name(stem.name + suffix)  # noqa: E731
        ckpt = Path(checkpoint) if checkpoint is not None else named(".ckpt.npz")
        return cls(named(".exr"), named(".png"), named(".json"), named(".jsonl"), ckpt)

    @property
    def files(self) -> dict[str, Path]:
        return {k: Path(v) for k, v in asdict(self).items()}

    def check(self) -> None:
        """Create the folders and check that every file can be written, before any work."""
        for what, path in self.files.items():
            folder = path.parent
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise OutputError(f"{what} {path}: cannot create the folder {folder} ({err.strerror or err})") from None
            if path.is_dir():
                raise OutputError(f"{what} {path}: is a folder")
            try:
                with tempfile.NamedTemporaryFile(dir=folder, prefix=f".{path.name}.", suffix=".probe"):
                    pass
            except OSError as err:
                raise OutputError(f"{what} {path}: the folder {folder} is not writable ({err.strerror or err})") from None
            if path.exists() and not os.access(path, os.W_OK):
                raise OutputError(f"{what} {path}: exists and is not writable")

    @property
    def lock(self) -> Path:
        return self.exr.with_name(self.exr.name + ".lock")


# --- per pass ---------------------------------------------------------------------------------

def pass_record(r, est: ErrorEstimate | None, r2, rl2, host: float) -> dict:
    """The log record of the pass just run: photons, time, radii, the bound's aggregates and its
    bias and noise parts, the flagged share, probe pixels, stage times."""
    o, st = r.options, r.state       # (its sums are not read here: with device sums none is added up)
    base = {"pass": st.passes, "photons": st.emitted, "time": r.elapsed,
            "stage_seconds": {**r.group.stage_times(), "host": host}}
    if getattr(r, "guided", None) is not None:     # guided emission: the light probabilities of the next pass
        base["emission"] = {"q": r.guided.q.tolist(), "power_share": r.guided.share.tolist()}
        if r.guided.bins > 1:                       # and each light's direction-cell probabilities
            base["emission"]["cell_q"] = r.guided.q_bins.tolist()
    if est is None:
        return base
    valid = est.covered              # n_valid > 0 (from the estimate: no sum is added up again for it)
    summ = est.summaries(("bound", "bias", "noise"), o.channel, o.relative)
    flags = est.flagged()            # unfiltered, cheap: the share the stop rule reads
    err = summ["bound"]
    err.update(target=o.error, metric=o.metric, relative=o.relative, channel=o.channel, target_kind=o.target)
    return {
        **base,
        "mean_radius": float(np.sqrt(r2[valid]).mean()) if valid.any() else None,
        "laplacian_radius": float(np.sqrt(rl2[valid]).mean()) if valid.any() else None,
        "stored_photons": r.group.stored,
        "error": err, "bias": summ["bias"], "noise": summ["noise"],
        "mean_error": mean_error_estimate(est, o.channel, o.relative, o.confidence,
                                          blind=est.dark if est.dark is not None else blind_pixels(r),
                                          flagged=flags).as_dict(),
        "flagged": float(flags[valid].mean()) if valid.any() else 0.0,
        "probes": probes(r),
    }


def blind_pixels(r) -> np.ndarray:
    """(P,) covered pixels that no photon has reached in any pass: their photon part is exactly 0
    (``termination.mean_error_estimate(blind=)``; emission seen and shadow-ray direct light there
    count by their own spread)."""
    st = r.state
    return (st.s_count == 0) & (st.n_valid > 0)


def probes(r) -> list:
    pts = r.options.probes
    if pts is None:
        W, H = r.width, r.height
        pts = [(W // 2, H // 2), (W // 4, 3 * H // 4), (3 * W // 4, H // 4)]
    est = r.estimate(pixels=[int(y) * r.width + int(x) for x, y in pts])
    return [{"x": int(x), "y": int(y), "L": est.radiance[n, :3].tolist(), "bound": est.bound[n, :3].tolist(),
             "bias": est.bias[n, :3].tolist(), "noise": est.noise[n, :3].tolist()}
            for n, (x, y) in enumerate(pts)]


def actual_error(est: ErrorEstimate, reference: np.ndarray) -> dict:
    """Mean absolute, RMS and mean relative luminance error against a reference (H, W, 3)."""
    ref = np.asarray(reference, np.float64).reshape(-1, 3) @ np.asarray(LUMINANCE_WEIGHTS)
    d = (est.radiance[:, -1] - ref)[est.covered]
    floor = 1e-3 * np.abs(ref).mean()
    return {"mean": float(np.abs(d).mean()), "rmse": float(np.sqrt((d * d).mean())),
            "relative_mean": float((np.abs(d) / np.maximum(np.abs(ref[est.covered]), floor)).mean())}


def target_value(rec: dict, o) -> float:
    """The number the error target compares with: the bound's ``metric`` aggregate, or the upper
    confidence limit of the image's actual mean error (``target = mean-error``), or the sensor
    points' ``metric`` aggregate (``target = sensors``)."""
    if o.target == "sensors":
        v = rec.get("sensors", {}).get("error", {}).get(o.metric)
        return float("nan") if v is None else float(v)
    if "error" not in rec:
        return float("nan")
    v = rec["mean_error"]["upper"] if o.target == "mean-error" else rec["error"][o.metric]
    return float("nan") if v is None else float(v)


def target_flagged(rec: dict, o) -> float:
    """The flagged share that must stay below ``max_flagged``: the pixels', or the sensor points'."""
    if o.target == "sensors":
        return float(rec.get("sensors", {}).get("flagged", 0.0))
    return float(rec.get("flagged", 0.0))


def stop_predictor(o, sensor_level: float | None = None) -> StopPredictor:
    """The predictor of the pass and time at which ``o``'s target will be met. For the sensors'
    target it reads :func:`predictor_records` (the simultaneous metric as the max of the points'
    bounds at ``sensor_level``, the per-point confidence of the simultaneous bound)."""
    if o.target == "sensors":
        sim = o.metric == "simultaneous"
        return StopPredictor(o.error, target="bound", metric="max" if sim else o.metric,
                             confidence=sensor_level if sim and sensor_level else o.confidence, alpha=o.alpha)
    return StopPredictor(o.error, target=o.target, metric=o.metric, confidence=o.confidence, alpha=o.alpha)


def predictor_records(log: list, o) -> list:
    """The log as the predictor reads it: for the sensors' target, each record's sensor
    aggregates in the places of the image's (the simultaneous metric under "max")."""
    if o.target != "sensors":
        return log
    out = []
    for rec in log:
        s = rec.get("sensors")
        if not s or "error" not in s:
            continue
        pick = (lambda d: {"max": d.get("simultaneous")}) if o.metric == "simultaneous" else (lambda d: d)
        out.append({"pass": rec["pass"], "photons": rec["photons"], "time": rec["time"],
                    "error": pick(s["error"]), "bias": pick(s["bias"]), "noise": pick(s["noise"])})
    return out


# --- at the end -------------------------------------------------------------------------------

#: The EXR layers (README's table) and their channels, in the order the EXR holds them.
LAYERS = (("rgb", 3), ("bias", 3), ("noise", 3), ("error", 3), ("error_Y", 1), ("bias_Y", 1), ("noise_Y", 1),
          ("noise_bias_ratio", 1), ("laplacian", 3), ("radius", 1), ("laplacian_radius", 1), ("photons", 1),
          ("flagged", 1))


def layers(r, est: ErrorEstimate | None = None) -> LayerStack:
    """The EXR layers (README's table, :data:`LAYERS`), float32, every value finite: one
    :class:`~ppm_cl.film.LayerStack`, which :func:`~ppm_cl.film.write_exr` writes without a copy."""
    own = est is None                     # an estimate made here is dropped array by array as it is copied
    est = est or r.estimate()
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = est.noise[:, 3] / np.abs(est.bias[:, 3])
    # no hitpoint, or no bound yet: UNDEFINED; no bias at all: the largest float32 (noise only)
    ratio = np.where(np.isnan(ratio), UNDEFINED, np.minimum(ratio, np.finfo(np.float32).max))
    out = LayerStack(r.height, r.width, list(LAYERS))
    out["flagged"] = r.flagged(est).astype(np.float32)
    out["noise_bias_ratio"] = ratio
    for name, field, sl in (("rgb", "radiance", slice(0, 3)), ("bias", "bias", slice(0, 3)),
                            ("bias_Y", "bias", 3), ("noise", "noise", slice(0, 3)), ("noise_Y", "noise", 3),
                            ("error", "bound", slice(0, 3)), ("error_Y", "bound", 3),
                            ("laplacian", "laplacian", slice(0, 3))):
        out[name] = getattr(est, field)[:, sl]
        if own and name in ("rgb", "bias_Y", "noise_Y", "error_Y", "laplacian"):   # its last use
            setattr(est, field, None)
    out["radius"] = np.sqrt(r.progressive.bias_radius_sq())
    out["laplacian_radius"] = np.sqrt(r.progressive.radii()[1])
    out["photons"] = r.state.s_count
    return out


def metadata(r) -> dict:
    """What the EXR header, the JSON sidecar and the log's header line record."""
    o = r.options
    meta = {"ppm_cl_version": __version__, "scene": str(r.scene.path), "device": r.device.info,
            "devices": [d.info for d in r.devices], "photon_shares": list(r.group.shares),
            "options": json.loads(json.dumps(asdict(o), default=list)),
            "passes": r.state.passes, "photons": r.state.emitted, "seconds": r.elapsed,
            "k2": r.radiance_kernel.k2, "nu": "passes - 1",
            # R, G, B are W/(m^2 sr); luminance in cd/m^2 = K (w . RGB) (docs/scene-format.md)
            "luminous_efficacy_lm_per_W": photometry.LUMINOUS_EFFICACY,
            "luminance_weights": list(photometry.LUMINANCE_WEIGHTS),
            "scene_files": [str(f) for f in r.scene.files],
            **({"sensors": r.sensor_set.names()} if r.sensor_set is not None else {})}
    if r.cluster_info() is not None:         # a cluster render: its workers, blocks merged, failures
        meta["cluster"] = r.cluster_info()
    return meta
