#!/usr/bin/env python3
"""ppm-cl against pbrt-v4 SPPM: error against wall time, and the ratio of times at equal error.

    python scripts/vs_pbrt.py --quick          # both scenes, ppm-cl at 2, 5, 10 s (~3 min without pbrt)
    python scripts/vs_pbrt.py                  # ppm-cl at 2, 5, 10, 20, 40 s
    python scripts/bench.py --vs-pbrt [--quick]    # the same

For ``smallppm`` (512x384) and ``cornell-caustics`` (256x192) it runs the ``ppm-cl render`` command
with ``--max-time T`` for a ladder of T, as a fresh process each (import, kernel build or cache,
pilot, passes and the EXR write all count: the wall time of the whole process, as pbrt's is), and
scores each image against pbrt-v4 SPPM's long reference render of the same scene description with
three metrics (``scripts/pbrt_curve.py``, ``metrics``): RGB RMSE, luminance RMSE and relative MSE.
pbrt-v4's own ladder comes from running ``pbrt`` in the same run when a binary is found (``--pbrt``
or ``pbrt`` on the PATH; its iterations ``--pbrt-iterations``), and from the curve JSONs measured
on this machine class (``scenes/pbrt/*-curve.json``, which say how they were made; one is
cornell-caustics at another SPPM radius, 0.02, which gives pbrt a lower relative MSE).

**Clocks.** Every run records its process's wall time and its CPU time; both renderers run two
threads, so CPU / 2 estimates the wall time on a quiet machine (the shipped curves were measured at
load averages of 4-8, where pbrt's smallppm at 8 iterations took 41.7 s wall and 25.4 CPU s, and
12.7 s on a quiet machine). The ratios are given on the CPU / 2 clock and, when pbrt ran in the
same run (the same load), on the wall clock too.

**The ratio at equal error.** For each ppm-cl point (t, e) the time pbrt needs for the error e is
read off each pbrt curve (the fastest counts), log-log interpolated between the two bracketing points (or extrapolated
along the nearest segment's slope, marked ``~``); ``ratio = t_pbrt(e) / t``: how many times
faster ppm-cl is at that error.

``--variant NAME:OPTS`` adds ppm-cl ladders with other options (e.g. ``--variant
independent:--pixel-sampling=independent`` shows what the default's Sobol pixel samples buy), run
interleaved with the default's at each T so that they see the same machine load.

Writes ``OUT/vs_pbrt.json`` (every run, the machine, the OpenCL device), ``OUT/vs_pbrt.md`` (the
tables, also printed) and ``OUT/vs_pbrt.png`` (error against time, log-log, one panel per scene and
metric); ``--docs`` copies the chart to ``docs/img/``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
from pbrt_curve import load_curve, metrics, read_rgb, run_pbrt_timed  # noqa: E402

#: ``../shared/bench`` beside the project (the smallppm reference is 1.8 MB and not shipped here)
BENCH = ROOT.parent / "shared" / "bench"
METRICS = ("rmse", "rmse_luminance", "relmse")
LABEL = {"rmse": "RGB RMSE", "rmse_luminance": "luminance RMSE", "relmse": "relative MSE"}


def scenes(bench: Path) -> dict:
    """name -> resolution, our scene, pbrt's description, its reference, its measured curves (the
    first is the shipped description's; others, e.g. another SPPM radius, also count for the ratio)."""
    pb = ROOT / "scenes" / "pbrt"
    return {
        "smallppm": {"res": (512, 384), "toml": ROOT / "scenes" / "smallppm.toml", "pbrt": pb / "smallppm.pbrt",
                     "ref": bench / "smallppm_pbrt4_sppm_1024x200k.exr", "curves": [pb / "smallppm-curve.json"]},
        "cornell-caustics": {"res": (256, 192), "toml": ROOT / "scenes" / "cornell-caustics.toml",
                             "pbrt": pb / "cornell-caustics.pbrt", "ref": pb / "cornell-caustics_pbrt4_sppm_1024x200k.exr",
                             "curves": [pb / "cornell-caustics-curve.json", pb / "cornell-caustics-r0.02-curve.json"]},
    }


#: the clocks a ratio can be read on: the process's wall time, or its CPU time / 2 (both renderers
#: run 2 threads; on a loaded machine CPU / 2 is the steadier estimate of a quiet machine's wall
#: time: pbrt's smallppm at 8 iterations took 41.7 s wall at load 7, 25.4 CPU s, and 12.7 s quiet)
CLOCKS = {"wall": "seconds", "cpu": "cpu2"}


def run_ppmcl(scene: dict, seconds: float, extra: list[str], out: Path) -> dict:
    """One ``ppm-cl render`` process: its wall time, passes and the image's metrics."""
    W, H = scene["res"]
    exe = shutil.which("ppm-cl") or "ppm-cl"
    cmd = [exe, "render", str(scene["toml"]), "-o", str(out), "--resolution", f"{W}x{H}",
           "--max-time", str(seconds), "--passes", "1000000", *extra]
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    if p.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    log = [json.loads(x) for x in out.with_suffix(".jsonl").read_text().splitlines() if x.strip()]
    passes = max((r.get("pass", 0) for r in log if isinstance(r, dict)), default=0)
    return {"max_time": seconds, "seconds": wall, "cpu_seconds": cpu, "cpu2": cpu / 2, "passes": passes,
            "loadavg": os.getloadavg()[0], "command": shlex.join(cmd[1:]),
            **metrics(read_rgb(out), scene["ref_img"])}


def interp_time(curve: list[dict], metric: str, err: float, clock: str = "seconds") -> tuple[float, bool]:
    """pbrt's time (``clock``: a run's key) at error ``err`` by log-log interpolation of its curve;
    (t, extrapolated)."""
    pts = sorted(((c[clock], c[metric]) for c in curve if c.get(metric) is not None and c[metric] > 0
                  and c.get(clock) is not None))
    if len(pts) < 2 or not err > 0:
        return float("nan"), True
    lt = np.log([p[0] for p in pts])
    le = np.log([p[1] for p in pts])
    x = math.log(err)
    # the segment that brackets x (errors fall with time), else the nearest end segment
    k = next((i for i in range(len(pts) - 1) if (le[i] - x) * (le[i + 1] - x) <= 0), None)
    extrapolated = k is None
    if k is None:
        k = 0 if x > le[0] else len(pts) - 2
    if le[k + 1] == le[k]:
        return float("nan"), True
    f = (x - le[k]) / (le[k + 1] - le[k])
    return float(math.exp(lt[k] + f * (lt[k + 1] - lt[k]))), extrapolated


def ratios(runs: list[dict], curves: list[list[dict]], clock: str = "seconds") -> None:
    """``ratio_<metric>``: pbrt's time at each run's error over the run's, on ``clock``, against the
    fastest of ``curves`` at that error (each pbrt setting measured; its best counts)."""
    for r in runs:
        for m in METRICS:
            best, ex = float("nan"), True
            for curve in curves:
                t, e = interp_time(curve, m, r[m], clock)
                if np.isfinite(t) and not (t >= best):
                    best, ex = t, e
            key = "" if clock == "seconds" else f"_{clock}"
            r[f"ratio{key}_{m}"] = best / r[clock] if np.isfinite(best) and r.get(clock) else float("nan")
            r[f"ratio{key}_{m}_extrapolated"] = ex


def fmt_ratio(r: dict, m: str, clock: str = "seconds") -> str:
    key = "" if clock == "seconds" else f"_{clock}"
    v = r.get(f"ratio{key}_{m}", float("nan"))
    return "n/a" if not np.isfinite(v) else ("~" if r[f"ratio{key}_{m}_extrapolated"] else "") + f"{v:.1f}x"


def tables(result: dict) -> str:
    lines = []
    for name, s in result["scenes"].items():
        W, H = s["res"]
        lines += [f"### {name} ({W}x{H})", "",
                  "pbrt-v4 SPPM:", "",
                  "| setting | iterations | wall s | CPU s / 2 | load | RGB RMSE | luminance RMSE | relMSE |",
                  "|---|---|---|---|---|---|---|---|"]
        for name_c, curve in zip(s["pbrt_sources"], s["pbrt"]):
            for c in curve:
                cpu2 = "n/a" if c.get("cpu2") is None else f"{c['cpu2']:.1f}"
                lines.append(f"| {name_c} | {c.get('iterations', '?')} | {c['seconds']:.1f} | {cpu2} | "
                             f"{c.get('load_average', c.get('loadavg', float('nan'))):.1f} | {c['rmse']:.4f} | "
                             + " | ".join("n/a" if c.get(m) is None else f"{c[m]:.4f}" for m in METRICS[1:]) + " |")
        lines += ["", "ppm-cl (ratio = the fastest pbrt setting's time at the same error / ppm-cl's, on the CPU / 2 "
                  "clock and, after the slash, on the wall clock; ~ extrapolated beyond pbrt's ladder):", "",
                  "| variant | --max-time | wall s | CPU s / 2 | load | passes | RGB RMSE | luminance RMSE | relMSE | "
                  "ratio RGB | ratio lum | ratio relMSE |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for v, runs in s["ppmcl"].items():
            for r in runs:
                lines.append(f"| {v} | {r['max_time']:g} | {r['seconds']:.1f} | {r['cpu2']:.1f} | {r['loadavg']:.1f} | "
                             f"{r['passes']} | {r['rmse']:.4f} | {r['rmse_luminance']:.4f} | {r['relmse']:.4f} | "
                             + " | ".join(f"{fmt_ratio(r, m, 'cpu2')} / {fmt_ratio(r, m)}" for m in METRICS) + " |")
        lines.append("")
    return "\n".join(lines)


def chart(result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter
    names = list(result["scenes"])
    fig, axes = plt.subplots(len(names), 3, figsize=(13, 3.6 * len(names)), squeeze=False)
    for i, name in enumerate(names):
        s = result["scenes"][name]
        for j, m in enumerate(METRICS):
            ax = axes[i][j]
            for name_c, curve, style in zip(s["pbrt_sources"], s["pbrt"], ("s-", "s--", "s:")):
                pb = [c for c in curve if c.get(m) is not None and c.get("cpu2") is not None]
                ax.loglog([c["cpu2"] for c in pb], [c[m] for c in pb], style, color="k", label=f"pbrt-v4 {name_c}")
            for v, runs in s["ppmcl"].items():
                ax.loglog([r["cpu2"] for r in runs], [r[m] for r in runs], "o-", label=f"ppm-cl {v}")
            ax.set_title(f"{name}: {LABEL[m]}", fontsize=9)
            ax.set_xlabel("CPU seconds / 2 (whole process)")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_variant(text: str) -> tuple[str, list[str]]:
    name, _, opts = text.partition(":")
    if not name or not opts:
        raise SystemExit(f"--variant {text!r}: write NAME:OPTIONS, e.g. independent:--pixel-sampling=independent")
    return name, shlex.split(opts)


def write_result(result: dict, out: Path, docs: bool) -> None:
    md = tables(result)
    print("\n" + md)
    (out / "vs_pbrt.json").write_text(json.dumps(result, indent=1, default=float))
    (out / "vs_pbrt.md").write_text(md + "\n")
    chart(result, out / "vs_pbrt.png")
    if docs:
        shutil.copy(out / "vs_pbrt.png", ROOT / "docs" / "img" / "vs-pbrt.png")
    print(f"wrote {out}/vs_pbrt.json, .md, .png")


def pbrt_ladder(pbrt_bin: str, name: str, s: dict, ref: np.ndarray, iterations, tmp: Path) -> list[dict]:
    """pbrt-v4 at each of ``iterations`` (200k photons, 2 threads) on scene ``s``: wall and CPU
    time, load, and the errors against ``ref``, one whole process each."""
    curve = []
    for it in iterations:
        out = Path(tmp) / f"{name}-pbrt-{it}.exr"
        t = run_pbrt_timed(pbrt_bin, s["pbrt"], it, 200_000, 2, out)
        curve.append({"iterations": it, **t, "cpu2": t["cpu_seconds"] / 2, "loadavg": os.getloadavg()[0],
                      **metrics(read_rgb(out), ref)})
        print(f"{name} pbrt {it} iterations: {t['seconds']:.1f} s, RMSE {curve[-1]['rmse']:.4f}", flush=True)
    return curve


def measured_curve(result: dict, name: str, path: Path, flag: str) -> list[dict]:
    """The pbrt curve measured in the run ``result`` (a vs_pbrt.json, read from ``path``) for scene
    ``name``, refused by name when that run did not run pbrt."""
    got = result["scenes"].get(name)
    if got is None or not got["pbrt_sources"] or "run here" not in got["pbrt_sources"][0]:
        raise SystemExit(f"{flag} {path}: no pbrt curve run there for {name}")
    return got["pbrt"][0]


def extend(a) -> int:
    """``--extend``: more pbrt iterations for a finished run (errors below pbrt's ladder were
    extrapolated along its last segment; measured points replace that), then the ratios again."""
    pbrt_bin = a.pbrt or shutil.which("pbrt")
    if not pbrt_bin or not a.pbrt_iterations:
        raise SystemExit("--extend needs a pbrt binary (--pbrt) and --pbrt-iterations")
    result = json.loads(a.extend.read_text())
    table = scenes(a.bench)
    a.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.scenes:
            curve = measured_curve(result, name, a.extend, "--extend")
            curve += pbrt_ladder(pbrt_bin, name, table[name], read_rgb(table[name]["ref"]), a.pbrt_iterations, tmp)
            got = result["scenes"][name]
            curve.sort(key=lambda c: c["iterations"])
            for runs in got["ppmcl"].values():
                ratios(runs, got["pbrt"], "cpu2")
                ratios(runs, got["pbrt"][:1], "seconds")          # the wall clock: this run's pbrt only
    result["loadavg_end"] = os.getloadavg()
    write_result(result, a.out, a.docs)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="ppm-cl at 2, 5, 10 s; pbrt (if run) 8 and 16 iterations")
    ap.add_argument("--times", type=float, nargs="+", default=None, help="ppm-cl's --max-time ladder (s)")
    ap.add_argument("--scenes", nargs="+", default=["smallppm", "cornell-caustics"])
    ap.add_argument("--variant", action="append", default=[], type=parse_variant,
                    help="NAME:OPTIONS, another ppm-cl ladder with these render options (repeatable)")
    ap.add_argument("--pbrt", default=None, help="pbrt-v4 binary (default: pbrt on the PATH; none: the curve JSON)")
    ap.add_argument("--pbrt-iterations", type=int, nargs="+", default=None,
                    help="pbrt's ladder when it runs (default 8 16 32 64; quick 8 16)")
    ap.add_argument("--bench", type=Path, default=BENCH, help="the folder holding smallppm's pbrt reference")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "vs_pbrt")
    ap.add_argument("--docs", action="store_true", help="copy the chart to docs/img/vs-pbrt.png")
    ap.add_argument("--extend", type=Path, default=None, metavar="JSON",
                    help="pbrt only: run --pbrt-iterations more on a previous run's vs_pbrt.json (its ppm-cl "
                         "runs kept), add them to its pbrt curve and redo the ratios and tables")
    ap.add_argument("--pbrt-from", type=Path, default=None, metavar="JSON",
                    help="take pbrt's curve from a previous run's vs_pbrt.json on this machine instead of running "
                         "pbrt (pbrt unchanged: only ppm-cl is measured again; its wall ratios are then against "
                         "that run's pbrt)")
    a = ap.parse_args(argv)
    if a.extend is not None:
        return extend(a)
    times = a.times or ([2, 5, 10] if a.quick else [2, 5, 10, 20, 40])
    iters = a.pbrt_iterations or ([8, 16] if a.quick else [8, 16, 32, 64])
    prev = json.loads(a.pbrt_from.read_text()) if a.pbrt_from is not None else None
    pbrt_bin = None if prev is not None else (a.pbrt or shutil.which("pbrt"))
    a.out.mkdir(parents=True, exist_ok=True)
    table = scenes(a.bench)
    unknown = [s for s in a.scenes if s not in table]
    if unknown:
        raise SystemExit(f"--scenes {unknown}: choose from {sorted(table)}")
    for name in a.scenes:            # every input is checked before any long work starts
        s = table[name]
        for key in ("toml", "ref") + (("pbrt",) if pbrt_bin else ()):
            if not Path(s[key]).is_file():
                raise SystemExit(f"{name}: {key} file {s[key]} does not exist (see scenes/pbrt/README.md)")
        if prev is not None:
            measured_curve(prev, name, a.pbrt_from, "--pbrt-from")
        elif not pbrt_bin and not Path(s["curves"][0]).is_file():
            raise SystemExit(f"{name}: no pbrt binary and no curve {s['curves'][0]}")
    from bench import machine_info
    result = {"machine": machine_info(), "loadavg_start": os.getloadavg(), "scenes": {}}
    variants = [("default", [])] + a.variant
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.scenes:
            s = dict(table[name])
            s["ref_img"] = read_rgb(s["ref"])
            runs = {v: [] for v, _ in variants}
            for T in times:
                for v, extra in variants:
                    r = run_ppmcl(s, T, extra, Path(tmp) / f"{name}-{v}-{T:g}.exr")
                    runs[v].append(r)
                    print(f"{name} ppm-cl {v} --max-time {T:g}: {r['seconds']:.1f} s, {r['passes']} passes, "
                          f"RMSE {r['rmse']:.4f}, lum {r['rmse_luminance']:.4f}, relMSE {r['relmse']:.4f}", flush=True)
            curves, sources = [], []
            if pbrt_bin:
                curve = pbrt_ladder(pbrt_bin, name, s, s["ref_img"], iters, Path(tmp))
                curves.append(curve)
                sources.append(f"{Path(s['pbrt']).name}, run here")
            elif prev is not None:
                curves.append(measured_curve(prev, name, a.pbrt_from, "--pbrt-from"))
                sources.append(f"{Path(s['pbrt']).name}, run here ({a.pbrt_from.name})")
            measured = pbrt_bin or prev is not None
            for path in s["curves"]:           # the shipped curves (another radius, say) count too
                if Path(path).is_file() and not (measured and path == s["curves"][0]):
                    c = load_curve(path)
                    for run in c:
                        run.setdefault("cpu2", run["cpu_seconds"] / 2 if "cpu_seconds" in run else None)
                    curves.append(c)
                    sources.append(Path(path).name)
            for v in runs:
                ratios(runs[v], curves, "cpu2")
                if measured:          # the wall clock only against a pbrt measured here: a shipped curve's is another load's
                    ratios(runs[v], curves[:1], "seconds")
            result["scenes"][name] = {"res": s["res"], "reference": Path(s["ref"]).name, "pbrt": curves,
                                      "pbrt_sources": sources, "ppmcl": runs}
    result["loadavg_end"] = os.getloadavg()
    write_result(result, a.out, a.docs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
