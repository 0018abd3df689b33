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
or ``pbrt`` on the PATH; its iterations ``--pbrt-iterations``), else from the curve JSON measured
on this machine class (``scenes/pbrt/*-curve.json``, which says how it was made).

**The ratio at equal error.** For each ppm-cl point (t, e) the time pbrt needs for the error e is
read off pbrt's curve, log-log interpolated between the two bracketing points (or extrapolated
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
from pbrt_curve import load_curve, metrics, run_pbrt  # noqa: E402

#: ``../shared/bench`` beside the project (the smallppm reference is 1.8 MB and not shipped here)
BENCH = ROOT.parent / "shared" / "bench"
METRICS = ("rmse", "rmse_luminance", "relmse")
LABEL = {"rmse": "RGB RMSE", "rmse_luminance": "luminance RMSE", "relmse": "relative MSE"}


def scenes(bench: Path) -> dict:
    """name -> resolution, our scene, pbrt's description, its reference, its measured curve."""
    pb = ROOT / "scenes" / "pbrt"
    ref_cc = sorted(pb.glob("cornell-caustics_pbrt4_sppm_*.exr"))
    return {
        "smallppm": {"res": (512, 384), "toml": ROOT / "scenes" / "smallppm.toml", "pbrt": pb / "smallppm.pbrt",
                     "ref": bench / "smallppm_pbrt4_sppm_1024x200k.exr",
                     "curve": pb / "smallppm-curve.json" if (pb / "smallppm-curve.json").is_file()
                     else bench / "pbrt-v4-curve.json"},
        "cornell-caustics": {"res": (256, 192), "toml": ROOT / "scenes" / "cornell-caustics.toml",
                             "pbrt": pb / "cornell-caustics.pbrt", "ref": ref_cc[-1] if ref_cc else pb / "missing.exr",
                             "curve": pb / "cornell-caustics-curve.json"},
    }


def read_rgb(path: Path) -> np.ndarray:
    from ppm_cl.film import read_exr
    layers, _ = read_exr(path, required=("rgb",))
    return layers["rgb"].astype(np.float64)


def run_ppmcl(scene: dict, seconds: float, extra: list[str], out: Path) -> dict:
    """One ``ppm-cl render`` process: its wall time, passes and the image's metrics."""
    W, H = scene["res"]
    exe = shutil.which("ppm-cl") or "ppm-cl"
    cmd = [exe, "render", str(scene["toml"]), "-o", str(out), "--resolution", f"{W}x{H}",
           "--max-time", str(seconds), "--passes", "1000000", *extra]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    log = [json.loads(x) for x in out.with_suffix(".jsonl").read_text().splitlines() if x.strip()]
    passes = max((r.get("pass", 0) for r in log if isinstance(r, dict)), default=0)
    return {"max_time": seconds, "seconds": wall, "passes": passes, "command": shlex.join(cmd[1:]),
            **metrics(read_rgb(out), scene["ref_img"])}


def interp_time(curve: list[dict], metric: str, err: float) -> tuple[float, bool]:
    """pbrt's wall time at error ``err`` by log-log interpolation of its curve; (t, extrapolated)."""
    pts = sorted(((c["seconds"], c[metric]) for c in curve if c.get(metric) is not None and c[metric] > 0))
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


def ratios(runs: list[dict], curve: list[dict]) -> None:
    for r in runs:
        for m in METRICS:
            t, ex = interp_time(curve, m, r[m])
            r[f"ratio_{m}"] = t / r["seconds"] if np.isfinite(t) else float("nan")
            r[f"ratio_{m}_extrapolated"] = ex


def fmt_ratio(r: dict, m: str) -> str:
    v = r[f"ratio_{m}"]
    return "n/a" if not np.isfinite(v) else ("~" if r[f"ratio_{m}_extrapolated"] else "") + f"{v:.1f}x"


def tables(result: dict) -> str:
    lines = []
    for name, s in result["scenes"].items():
        W, H = s["res"]
        lines += [f"### {name} ({W}x{H})", "",
                  f"pbrt-v4 SPPM ({s['pbrt_source']}):", "",
                  "| iterations | wall s | RGB RMSE | luminance RMSE | relMSE |", "|---|---|---|---|---|"]
        for c in s["pbrt"]:
            lines.append(f"| {c.get('iterations', '?')} | {c['seconds']:.1f} | {c['rmse']:.4f} | "
                         + " | ".join("n/a" if c.get(m) is None else f"{c[m]:.4f}" for m in METRICS[1:]) + " |")
        lines += ["", "ppm-cl (ratio = pbrt's time at the same error / ppm-cl's; ~ extrapolated beyond pbrt's "
                  "ladder):", "",
                  "| variant | --max-time | wall s | passes | RGB RMSE | luminance RMSE | relMSE | ratio RGB | "
                  "ratio lum | ratio relMSE |", "|---|---|---|---|---|---|---|---|---|---|"]
        for v, runs in s["ppmcl"].items():
            for r in runs:
                lines.append(f"| {v} | {r['max_time']:g} | {r['seconds']:.1f} | {r['passes']} | {r['rmse']:.4f} | "
                             f"{r['rmse_luminance']:.4f} | {r['relmse']:.4f} | "
                             + " | ".join(fmt_ratio(r, m) for m in METRICS) + " |")
        lines.append("")
    return "\n".join(lines)


def chart(result: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(result["scenes"])
    fig, axes = plt.subplots(len(names), 3, figsize=(13, 3.6 * len(names)), squeeze=False)
    for i, name in enumerate(names):
        s = result["scenes"][name]
        for j, m in enumerate(METRICS):
            ax = axes[i][j]
            pb = [c for c in s["pbrt"] if c.get(m) is not None]
            ax.loglog([c["seconds"] for c in pb], [c[m] for c in pb], "s-", color="k", label="pbrt-v4 SPPM")
            for v, runs in s["ppmcl"].items():
                ax.loglog([r["seconds"] for r in runs], [r[m] for r in runs], "o-", label=f"ppm-cl {v}")
            ax.set_title(f"{name}: {LABEL[m]}", fontsize=9)
            ax.set_xlabel("wall seconds (whole process)")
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
    a = ap.parse_args(argv)
    times = a.times or ([2, 5, 10] if a.quick else [2, 5, 10, 20, 40])
    iters = a.pbrt_iterations or ([8, 16] if a.quick else [8, 16, 32, 64])
    pbrt_bin = a.pbrt or shutil.which("pbrt")
    a.out.mkdir(parents=True, exist_ok=True)
    table = scenes(a.bench)
    unknown = [s for s in a.scenes if s not in table]
    if unknown:
        raise SystemExit(f"--scenes {unknown}: choose from {sorted(table)}")
    for name in a.scenes:            # every input is checked before any long work starts
        s = table[name]
        for key in ("toml", "ref") + (("pbrt",) if pbrt_bin else ("curve",)):
            if not Path(s[key]).is_file():
                raise SystemExit(f"{name}: {key} file {s[key]} does not exist (see scenes/pbrt/README.md)")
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
            if pbrt_bin:
                curve, source = [], f"run here: {pbrt_bin}"
                for it in iters:
                    out = Path(tmp) / f"{name}-pbrt-{it}.exr"
                    sec = run_pbrt(pbrt_bin, s["pbrt"], it, 200_000, 2, out)
                    curve.append({"iterations": it, "seconds": sec, **metrics(read_rgb(out), s["ref_img"])})
                    print(f"{name} pbrt {it} iterations: {sec:.1f} s, RMSE {curve[-1]['rmse']:.4f}", flush=True)
            else:
                curve, source = load_curve(s["curve"]), f"from {Path(s['curve']).name}"
            for v in runs:
                ratios(runs[v], curve)
            result["scenes"][name] = {"res": s["res"], "reference": Path(s["ref"]).name, "pbrt": curve,
                                      "pbrt_source": source, "ppmcl": runs}
    result["loadavg_end"] = os.getloadavg()
    md = tables(result)
    print("\n" + md)
    (a.out / "vs_pbrt.json").write_text(json.dumps(result, indent=1, default=float))
    (a.out / "vs_pbrt.md").write_text(md + "\n")
    chart(result, a.out / "vs_pbrt.png")
    if a.docs:
        shutil.copy(a.out / "vs_pbrt.png", ROOT / "docs" / "img" / "vs-pbrt.png")
    print(f"wrote {a.out}/vs_pbrt.json, .md, .png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
