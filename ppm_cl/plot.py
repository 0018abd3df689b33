"""Convergence plots of a render log (``ppm-cl plot LOG.jsonl``).

:func:`plot_log` reads the JSON-lines log a render writes (one object per pass, optionally
preceded by a ``{"header": {...}}`` line) and draws, in the spirit of figure 1 of the paper:

* **left**: the estimated error (the ``mean`` and ``p95`` of the per-pixel bound) against the
  photon count on log-log axes, its ``bias`` and ``noise`` parts as thinner lines, the actual
  error against a reference when the render had one (``actual``), the termination target as a
  horizontal line, and the least-squares log-log slope over the second half of the passes;
* **right**, one small panel per probe pixel: the estimated bound (green) and, given a
  reference image, the actual error ``|L - L_ref|`` (red) against photons. Both are luminances,
  ``Y = w . (R, G, B)`` with the Rec. 709 weights ``w`` of
  :data:`ppm_cl.constants.LUMINANCE_WEIGHTS`; the per-channel bound is combined with the same
  weights. Probe values are taken to be absolute radiance, like the reference image.

Null (or missing) fields are gaps in the lines. Only matplotlib's Agg canvas is used, so no
display is needed. Problems with the input are reported as :class:`PlotError`.
"""
from __future__ import annotations

from .errors import PpmClError

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .constants import LUMINANCE_WEIGHTS
from .film import FilmError, atomic_target, read_exr, read_jsonl

#: Rec. 709 luminance weights, for probe radiance, bound and reference alike.
LUMINANCE = np.array(LUMINANCE_WEIGHTS)
#: Probe panels drawn when ``probes`` is not given (the first ones in the log).
MAX_PROBES = 6
DPI = 120

_EST, _BIAS, _NOISE, _ACTUAL, _BOUND = "tab:blue", "tab:orange", "tab:purple", "tab:red", "tab:green"


class PlotError(PpmClError, RuntimeError):
    """The log (or reference) cannot be plotted; the message names the path."""

    def __init__(self, path: os.PathLike | str, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


# --------------------------------------------------------------------------------------------
# Reading the log
# --------------------------------------------------------------------------------------------

def load_log(log_path: os.PathLike | str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The header (``{}`` if none) and the data records of a render log, in order.

    Records without a positive photon count cannot go on a log axis and are left out; a log
    with no data left raises :class:`PlotError`.
    """
    log_path = Path(log_path)
    try:
        lines = read_jsonl(log_path)
    except FilmError as exc:
        raise PlotError(log_path, exc.problem) from None
    header: dict[str, Any] = {}
    records = []
    for line in lines:
        if "header" in line:
            if isinstance(line["header"], Mapping):
                header.update(line["header"])
        else:
            records.append(line)
    if not records:
        raise PlotError(log_path, "no data lines (only a header, or empty): nothing to plot")
    records = [r for r in records if _positive(_number(r.get("photons")))]
    if not records:
        raise PlotError(log_path, "no data line has a positive 'photons' count")
    return header, records


def _number(value: Any) -> float:
    """``value`` as a float, NaN for null, missing or non-numeric values."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return math.nan
    return float(value)


def _positive(value: float) -> bool:
    return math.isfinite(value) and value > 0


def series(records: Sequence[Mapping[str, Any]], group: str, key: str | None = None) -> np.ndarray:
    """``record[group][key]`` (or ``record[group]``) for every record, NaN where absent/null."""
    out = []
    for record in records:
        value = record.get(group)
        if key is not None:
            value = value.get(key) if isinstance(value, Mapping) else None
        out.append(_number(value))
    return np.array(out, dtype=float)


def _last_value(records: Sequence[Mapping[str, Any]], group: str, key: str) -> Any:
    """The last non-null ``record[group][key]``, or None."""
    for record in reversed(records):
        value = record.get(group)
        if isinstance(value, Mapping) and value.get(key) is not None:
            return value[key]
    return None


def fit_slope(photons: np.ndarray, values: np.ndarray) -> float | None:
    """Least-squares slope of log(values) against log(photons) over the second half of the passes.

    Only finite, positive points count; None when fewer than two distinct photon counts remain.
    """
    photons, values = np.asarray(photons, float), np.asarray(values, float)
    half = slice(len(photons) // 2, None)
    x, y = photons[half], values[half]
    keep = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    x, y = np.log(x[keep]), np.log(y[keep])
    if np.unique(x).size < 2:
        return None
    slope, _ = np.polyfit(x, y, 1)
    return float(slope)


def luminance(rgb: Any) -> float:
    """Rec. 709 luminance of an [r, g, b] list (NaN if it is null or malformed)."""
    if rgb is None:
        return math.nan
    values = np.array([_number(v) for v in rgb], dtype=float) if isinstance(rgb, (list, tuple)) else None
    if values is None or values.shape != (3,):
        return math.nan
    return float(LUMINANCE @ values)


# --------------------------------------------------------------------------------------------
# Probes
# --------------------------------------------------------------------------------------------

def _probe_key(probe: Any) -> tuple[int, int] | None:
    if not isinstance(probe, Mapping):
        return None
    x, y = _number(probe.get("x")), _number(probe.get("y"))
    if not (math.isfinite(x) and math.isfinite(y)):
        return None
    return int(x), int(y)


def _probe_pixels(records: Sequence[Mapping[str, Any]]) -> list[tuple[int, int]]:
    """Every probe pixel (x, y) of the log, in order of first appearance."""
    seen: dict[tuple[int, int], None] = {}
    for record in records:
        for probe in record.get("probes") or ():
            key = _probe_key(probe)
            if key is not None:
                seen.setdefault(key, None)
    return list(seen)


def _probe_series(records: Sequence[Mapping[str, Any]], pixel: tuple[int, int]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Luminance of the probe's radiance L and bound, per record (NaN where absent)."""
    radiance, bound = [], []
    for record in records:
        match = next((p for p in record.get("probes") or () if _probe_key(p) == pixel), None)
        radiance.append(luminance(match.get("L")) if match else math.nan)
        bound.append(luminance(match.get("bound")) if match else math.nan)
    return np.array(radiance), np.array(bound)


def _select_probes(log_path: Path, available: list[tuple[int, int]],
                   probes: Iterable[Sequence[int]] | None) -> list[tuple[int, int]]:
    if probes is None:
        return available[:MAX_PROBES]
    chosen = []
    for probe in probes:
        pixel = (int(probe[0]), int(probe[1]))
        if pixel not in available:
            have = ", ".join(f"({x}, {y})" for x, y in available) or "none"
            raise PlotError(log_path, f"probe pixel {pixel} is not in the log (probes: {have})")
        chosen.append(pixel)
    return chosen


def _reference_luminance(reference: Path) -> np.ndarray:
    try:
        layers, _ = read_exr(reference, required=["rgb"])
    except FilmError as exc:
        raise PlotError(reference, f"cannot use as reference: {exc.problem}") from None
    return layers["rgb"].astype(np.float64) @ LUMINANCE


# --------------------------------------------------------------------------------------------
# Drawing
# --------------------------------------------------------------------------------------------

def _masked(values: np.ndarray) -> np.ndarray:
    """NaN where a value cannot be drawn on a log axis."""
    values = np.array(values, dtype=float)
    values[~(values > 0)] = np.nan
    return values


def _line(ax: Any, x: np.ndarray, y: np.ndarray, **style: Any) -> bool:
    """Draw y against x through the drawable points (passes whose record skipped the estimate,
    ``record_spacing``, have none); True if something was drawn."""
    y = _masked(y)
    keep = np.isfinite(y) & np.isfinite(np.asarray(x, float))
    if not keep.any():
        return False
    ax.plot(np.asarray(x, float)[keep], y[keep], marker="." if keep.sum() < 3 else None, **style)
    return True


def _describe(value: Any) -> str:
    if isinstance(value, Mapping):
        value = value.get("name") or value.get("path") or ""
    return str(value) if value not in (None, "") else ""


def _title(header: Mapping[str, Any], log_path: Path) -> str:
    scene = _describe(header.get("scene")) or _describe(header.get("scene_name"))
    device = _describe(header.get("device"))
    if scene:
        scene = Path(scene).name if ("/" in scene or os.sep in scene) else scene
    parts = [p for p in (scene, device) if p]
    return " \u2014 ".join(parts) + f"  ({log_path.name})" if parts else log_path.name


def _draw_error_panel(ax: Any, records: Sequence[Mapping[str, Any]]) -> None:
    photons = series(records, "photons")
    metric = _last_value(records, "error", "metric") or "mean"
    relative = bool(_last_value(records, "error", "relative"))

    def slope_label(label: str, values: np.ndarray) -> str:
        slope = fit_slope(photons, values)
        return label if slope is None else f"{label}, slope {slope:+.2f}"

    est_mean = series(records, "error", "mean")
    _line(ax, photons, est_mean, color=_EST, lw=2.2, label=slope_label("estimated (mean)", est_mean))
    _line(ax, photons, series(records, "error", "p95"), color=_EST, lw=2.2, ls="--", label="estimated (p95)")
    _line(ax, photons, series(records, "bias", "mean"), color=_BIAS, lw=1.0, label="bias (mean)")
    _line(ax, photons, series(records, "noise", "mean"), color=_NOISE, lw=1.0, label="noise (mean)")
    _line(ax, photons, series(records, "mean_error", "value"), color=_ACTUAL, lw=1.4, ls="--",
          label="estimated actual (mean)")
    _line(ax, photons, series(records, "mean_error", "upper"), color=_ACTUAL, lw=0.9, ls="-.",
          label="estimated actual, upper limit")
    actual_mean = series(records, "actual", "mean")
    _line(ax, photons, actual_mean, color=_ACTUAL, lw=2.2, label=slope_label("actual (mean)", actual_mean))
    _line(ax, photons, series(records, "actual", "rmse"), color=_ACTUAL, lw=1.0, ls=":", label="actual (RMSE)")

    target = _number(_last_value(records, "error", "target"))
    if _positive(target):
        kind = _last_value(records, "error", "target_kind") or "bound"
        what = "upper limit of the mean actual error" if kind == "mean-error" else f"{metric} bound"
        ax.axhline(target, color="0.3", lw=1.0, ls="-.", label=f"target ({what}) = {target:.3g}")

    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("photons")
    ax.set_ylabel("relative error" if relative else "error")
    ax.set_title("image error", fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    labels = ax.get_legend_handles_labels()[1]
    if labels:
        title = "slope: log-log fit over the 2nd half" if any("slope" in lb for lb in labels) else None
        ax.legend(fontsize=7, loc="best", title=title, title_fontsize=7)


def _draw_probe_panel(ax: Any, records: Sequence[Mapping[str, Any]], pixel: tuple[int, int],
                      reference_y: np.ndarray | None) -> None:
    photons = series(records, "photons")
    radiance, bound = _probe_series(records, pixel)
    drawn = _line(ax, photons, bound, color=_BOUND, lw=1.6, label="estimated bound")
    if reference_y is not None:
        x, y = pixel
        drawn |= _line(ax, photons, np.abs(radiance - reference_y[y, x]), color=_ACTUAL, lw=1.6,
                       label="actual |L \u2212 L_ref|")
    ax.set_title(f"pixel ({pixel[0]}, {pixel[1]})", fontsize=9)
    ax.tick_params(which="both", labelsize=7)
    if not drawn:
        ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center", color="0.5")
        return
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.25)


def plot_log(log_path: os.PathLike | str, out_png: os.PathLike | str | None = None,
             reference: os.PathLike | str | None = None,
             probes: Iterable[Sequence[int]] | None = None) -> Path:
    """Plot a render log to a PNG and return its path.

    ``out_png`` defaults to ``NAME-error.png`` beside ``NAME.jsonl`` (not ``NAME.png``: that is
    the render's preview). ``reference`` is an EXR with
    an ``rgb`` layer (as written by :func:`ppm_cl.film.write_exr`), used for the probes' actual
    error. ``probes`` picks probe pixels as (x, y) pairs; by default the first
    :data:`MAX_PROBES` of the log are drawn.
    """
    log_path = Path(log_path)
    out_png = Path(out_png) if out_png is not None else log_path.with_name(log_path.stem + "-error.png")
    header, records = load_log(log_path)

    pixels = _select_probes(log_path, _probe_pixels(records), probes)
    reference_y = None
    if reference is not None and pixels:
        reference = Path(reference)
        reference_y = _reference_luminance(reference)
        height, width = reference_y.shape
        outside = [p for p in pixels if not (0 <= p[0] < width and 0 <= p[1] < height)]
        if outside:
            raise PlotError(reference, f"probe pixel(s) {outside} lie outside the {width}x{height} reference")

    if pixels:
        ncols = 1 if len(pixels) <= 2 else 2
        nrows = math.ceil(len(pixels) / ncols)
        fig = Figure(figsize=(11.0, 4.8), dpi=DPI, layout="constrained")
        grid = fig.add_gridspec(1, 2, width_ratios=[1.3, 1.0])
        _draw_error_panel(fig.add_subplot(grid[0, 0]), records)
        probe_grid = grid[0, 1].subgridspec(nrows, ncols)
        axes = []
        for i, pixel in enumerate(pixels):
            ax = fig.add_subplot(probe_grid[i // ncols, i % ncols], sharex=axes[0] if axes else None)
            _draw_probe_panel(ax, records, pixel, reference_y)
            axes.append(ax)
        handles = {}
        for ax in axes:
            for handle, label in zip(*ax.get_legend_handles_labels()):
                handles.setdefault(label, handle)
        if handles:
            fig.legend(handles.values(), handles.keys(), fontsize=8, loc="outside lower right", ncols=2)
        for column in range(ncols):  # the lowest panel of each column gets the axis label
            axes[column::ncols][-1].set_xlabel("photons", fontsize=8)
    else:
        fig = Figure(figsize=(6.4, 4.8), dpi=DPI, layout="constrained")
        _draw_error_panel(fig.add_subplot(1, 1, 1), records)
    fig.suptitle(_title(header, log_path), fontsize=11)

    FigureCanvasAgg(fig)
    try:
        with atomic_target(out_png) as tmp:
            fig.savefig(tmp, format="png", dpi=DPI)
    except FilmError as exc:
        raise PlotError(out_png, exc.problem) from None
    return out_png
