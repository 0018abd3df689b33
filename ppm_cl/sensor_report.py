"""What a render writes per sensor: a CSV of the points, a JSON summary and a PNG heat map.

For ``-o OUT`` and a sensor named ``NAME``: ``OUT.NAME.csv``, ``OUT.NAME.json``, ``OUT.NAME.png``
(paths checked before the first pass, with the rest of the output set: :func:`sensor_paths`).

* **CSV**, one row per point (grid points ``k = j nx + i``, then the named test points):
  ``point, i, j, s, t, x, y, z`` (plane coordinates in metres along u and v from the corner, world
  position), ``E, bias, noise, bound`` in the sensor's unit (lux or W/m^2, maintenance factor
  applied; ``bound = |bias| + noise`` at the render's confidence, per point), ``bound_simultaneous``
  (at the level at which all of this sensor's points hold together), ``direct`` (the shadow-ray
  part), ``photons`` (photons gathered within R over all passes) and ``flag`` (empty, or any of
  ``curvature``, ``cut``, ``structure``, ``;``-separated: ppm_cl/sensors.py says what they mean).
* **JSON**: :meth:`ppm_cl.sensors.SensorStats.summary` -- E_avg, E_min, E_max and U0 each with
  its interval, the flags, the grid, the radii, and ``I = E d^2`` at the test points.
* **PNG**: the heat map (the grid's values as cells, isolux (iso-irradiance) contours labelled in
  the unit, the points as dots, flagged points crossed, test points named) beside a map of each
  point's relative bound (%).
"""
from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np

from .film import atomic_target, to_jsonable
from .sensors import UNITS, simultaneous_level

KINDS = ("csv", "json", "png")


def sensor_paths(stem: Path, names) -> dict[str, dict[str, Path]]:
    """{sensor name: {"csv": OUT.NAME.csv, "json": ..., "png": ...}} for the output stem OUT."""
    stem = Path(stem)
    return {n: {k: stem.with_name(f"{stem.name}.{n}.{k}") for k in KINDS} for n in names}


def stem_of(files) -> Path:
    """The output set's stem (``OutputSet.exr`` without its suffix)."""
    return Path(files.exr).with_suffix("")


def check_paths(paths: dict) -> None:
    from .outputs import OutputError
    for name, kinds in paths.items():
        for kind, p in kinds.items():
            if p.is_dir():
                raise OutputError(f"sensor {name} {kind} {p}: is a folder")
            if p.exists() and not os.access(p, os.W_OK):
                raise OutputError(f"sensor {name} {kind} {p}: exists and is not writable")


def _fmt(x) -> str:
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def csv_text(stats, k: int) -> str:
    """Sensor k's CSV (module docstring)."""
    ss = stats.sset
    s = ss.sensors[k]
    sl = ss.slices[k]
    o = stats.r.options
    pt = stats.points()
    sim = stats.points(confidence=simultaneous_level(o.confidence, s.n_grid or 1, o.simultaneous))
    unit = UNITS[s.quantity]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["point", "i", "j", "s_m", "t_m", "x", "y", "z", f"E_{unit}", f"bias_{unit}", f"noise_{unit}",
                f"bound_{unit}", f"bound_simultaneous_{unit}", f"direct_{unit}", "photons", "flag"])
    names = [str(n) for n in range(s.n_grid)] + s.test_point_names
    for n in range(s.n_points):
        p = sl.start + n
        i, j = (n % s.nx, n // s.nx) if n < s.n_grid else ("", "")
        flags = (("curvature", pt.curvature[p]), ("cut", pt.cut[p]),
                 ("structure", pt.structure is not None and pt.structure[p]))
        flag = ";".join(f for f, on in flags if on)
        w.writerow([names[n], i, j, *(_fmt(float(v)) for v in ss.local[p]), *(_fmt(float(v)) for v in ss.world[p]),
                    *(_fmt(float(getattr(pt, a)[p])) for a in ("E", "bias", "noise", "bound")),
                    _fmt(float(sim.bound[p])), _fmt(float(pt.direct[p])), int(pt.photons[p]), flag])
    return buf.getvalue()


def summary_json(stats, k: int) -> dict:
    o = stats.r.options
    out = stats.summary(k)
    st = stats.state
    sl = stats.sset.slices[k]
    out["radius"] = {"initial": float(np.sqrt(st.r1_sq[sl]).mean()),
                     "now": float(np.sqrt(stats.progressive.radii()[0][sl]).mean()),
                     "laplacian_initial": float(np.sqrt(st.rl1_sq[sl]).mean())}
    out["sensor_direct"] = o.sensor_direct
    out["per_point_bound"] = ("each point's value is within its bound at the confidence (per point); "
                              "bound_simultaneous holds for all grid points together")
    return out


def heat_map(stats, k: int, path: Path) -> Path:
    """Sensor k's PNG (module docstring)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator
    ss = stats.sset
    s = ss.sensors[k]
    sl = ss.slices[k]
    pt = stats.points()
    summ = stats.summary(k)
    unit = UNITS[s.quantity]
    lu, lv = s.size
    ng = s.n_grid
    E = pt.E[sl][:ng].reshape(s.ny, s.nx)
    rel = 100.0 * pt.per_point("bound", True)[sl][:ng].reshape(s.ny, s.nx)
    loc = ss.local[sl]
    flagged = pt.flagged[sl]
    fig = Figure(figsize=(12.0, 5.0), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    extent = (0.0, lu, 0.0, lv)
    for ax, data, title, cmap, label in (
            (axes[0], E, f"{s.name}: {s.quantity} ({unit})", "inferno", unit),
            (axes[1], rel, f"relative bound at {stats.r.options.confidence:.0%} (per point, %)", "viridis", "%")):
        im = ax.imshow(data, origin="lower", extent=extent, cmap=cmap, interpolation="nearest", aspect="equal")
        fig.colorbar(im, ax=ax, label=label, shrink=0.85)
        ax.plot(loc[:ng, 0], loc[:ng, 1], ".", color="white", ms=2.5, alpha=0.8)
        if flagged[:ng].any():
            f = np.flatnonzero(flagged[:ng])
            ax.plot(loc[f, 0], loc[f, 1], "x", color="cyan", ms=5, mew=1.2, label="flagged")
            ax.legend(loc="upper right", fontsize=8, framealpha=0.6)
        for n, name in enumerate(s.test_point_names):
            x, y = loc[ng + n]
            ax.plot([x], [y], "+", color="lime", ms=9, mew=1.5)
            ax.annotate(name, (x, y), xytext=(4, 4), textcoords="offset points", color="lime", fontsize=8)
        ax.set_xlabel("s along u (m)")
        ax.set_ylabel("t along v (m)")
        ax.set_title(title, fontsize=10)
    if s.nx >= 2 and s.ny >= 2 and np.ptp(E) > 0:
        xs = loc[:ng, 0].reshape(s.ny, s.nx)
        ys = loc[:ng, 1].reshape(s.ny, s.nx)
        levels = MaxNLocator(nbins=8).tick_values(float(E.min()), float(E.max()))
        levels = levels[(levels > E.min()) & (levels < E.max())]
        if len(levels):
            cs = axes[0].contour(xs, ys, E, levels=levels, colors="white", linewidths=0.9)
            axes[0].clabel(cs, fmt=lambda v: f"{v:g}", fontsize=7, colors="white")
    if "E_avg" in summ:
        a, m, u0 = summ["E_avg"], summ["E_min"], summ["U0"]
        fig.suptitle(f"E_avg {a['value']:.4g} [{a['low']:.4g}, {a['high']:.4g}]   E_min {m['value']:.4g} "
                     f"[{m['low']:.4g}, {m['high']:.4g}]   U0 {u0['value']:.3f} [{u0['low']:.3f}, {u0['high']:.3f}]  "
                     f"{unit}, {summ['confidence']:.0%} intervals; {s.nx}x{s.ny} points, {summ['passes']} passes, "
                     f"{summ['photons']:.3g} photons"
                     + ("" if summ.get("intervals_trusted", True) else
                        f"\n{summ['flagged']} points flagged: the intervals assume the bias model holds everywhere"),
                     fontsize=9)
    with atomic_target(path) as tmp:
        fig.savefig(tmp, format="png")
    return Path(path)


def write(stats, paths: dict) -> tuple[dict, dict]:
    """Every sensor's CSV, JSON and PNG, each on its own: (written, failed), keyed ``NAME.kind``."""
    from .film import FilmError
    written, failed = {}, {}
    for k, s in enumerate(stats.sset.sensors):
        p = paths[s.name]

        def text(path, body):
            with atomic_target(path) as tmp:
                Path(tmp).write_text(body)
        jobs = {"csv": lambda: text(p["csv"], csv_text(stats, k)),
                "json": lambda: text(p["json"], json.dumps(to_jsonable(summary_json(stats, k)), indent=2,
                                                           allow_nan=False) + "\n"),
                "png": lambda: heat_map(stats, k, p["png"])}
        for kind, job in jobs.items():
            key = f"{s.name}.{kind}"
            try:
                job()
                written[key] = p[kind]
            except (FilmError, OSError, ValueError, OverflowError) as err:
                failed[key] = f"{p[kind]}: {getattr(err, 'strerror', None) or err}"
    return written, failed


__all__ = ["sensor_paths", "check_paths", "write", "csv_text", "summary_json", "heat_map", "stem_of"]
