"""Per-pass time of a render broken down by stage, and photon ray segments per second.

For each scene, resolution and photons-per-pass setting it renders a few passes (after one warm-up
pass, which compiles the kernels) and prints, per pass (the median over the timed passes):

  eye      the eye pass (camera rays to the first diffuse hit, read-back of the hitpoints)
  direct   the direct light by shadow rays at the hitpoints (direct_light = "rays"; the kernels and the host's share)
  trace    the photon pass (the photon kernel alone)
  grid     both photon grids built on the device (radix sort, bucket starts, permutation)
  gather   both gathers (radiance and Laplacian) and their read-back
  host     the host statistics (Progressive.update) and, with error estimation, the estimate
  other    the rest of Renderer.step (radii, grid placement, the log record's image aggregates)

Every timed pass computes its full record (``Renderer.step(record=True)``), as every pass did
before ``record_spacing``; bench.py's ``estimate-skip`` variant times the passes it skips. With
``--schedule`` the passes compute it where a render would (``record_spacing``'s schedule: every
pass up to 8, then fewer), and the A/B line also gives the mean pass, what a render of that many
passes costs:

    python scripts/bench_pass.py --scenes scenes/smallppm.toml --res 512x384 --photons 100k --passes 63 \
        --schedule --baseline /tmp/base

plus photon paths per second (end to end), ray segments per photon path, segments per second of
the photon kernel, stored photons per path, and the process CPU seconds per pass (all threads:
PoCL's and the host's), whose ratio to the wall time shows how many cores the pass kept busy.
Segments are counted by the photon kernel itself (one uint per photon, read back only here).

    python scripts/bench_pass.py            # cornell-caustics, smallppm; 512x384, 1024x768; 100k..1M
    python scripts/bench_pass.py --quick    # 512x384 only, 100k and 200k photons, 3 passes
    python scripts/bench_pass.py --scenes scenes/smallppm.toml --res 512x384 --photons 200k,1M --passes 8
    python scripts/bench_pass.py --scenes scenes/smallppm.toml --res 512x384 --photons 200k,1M --passes 16 \
        --baseline /tmp/base        # another version (git archive COMMIT | tar -x -C /tmp/base), interleaved

Scaling sweeps (smallppm; a table, --json and a stacked-bar chart --plot, as in docs/performance.md):

    python scripts/bench_pass.py --scaling photons --plot docs/img/perf-photons.png      # 50k .. 2M photons/pass
    python scripts/bench_pass.py --scaling resolution --plot docs/img/perf-resolution.png  # 256x192 .. 2048x1536
    python scripts/bench_pass.py --scaling triangles --plot docs/img/perf-triangles.png    # 1.3k .. 1.3M triangles

The triangle sweep replaces smallppm's diffuse (white) sphere by an icosphere mesh of 20 x 4^s
triangles, s = 3 .. 8, written with its scene into a temporary folder.

Timings are wall clock on a machine shared with other work: compare rows of one run, and repeat.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("eye", "direct", "trace", "grid", "gather", "host", "other")


def cpu_seconds() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)   # every thread of this process (PoCL's too)
    return r.ru_utime + r.ru_stime


def parse_count(s: str) -> int:
    s = s.strip().lower()
    mult = {"k": 1_000, "m": 1_000_000}.get(s[-1:], 1)
    return int(float(s[:-1] if s[-1:] in "km" else s) * mult)


def parse_res(s: str) -> tuple[int, int]:
    w, h = s.lower().split("x")
    return int(w), int(h)


def fmt_count(n: int) -> str:
    return f"{n / 1e6:.3g}M" if n >= 1_000_000 else f"{n / 1e3:.3g}k" if n >= 1000 else str(n)


def rss_bytes() -> tuple[int, int]:
    """(current, peak) resident set size of this process, from /proc (0, 0 where unavailable)."""
    cur = peak = 0
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                cur = int(line.split()[1]) * 1024
            elif line.startswith("VmHWM:"):
                peak = int(line.split()[1]) * 1024
    except OSError:
        pass
    return cur, peak


def reset_peak_rss() -> bool:
    """Linux: restart VmHWM from the current RSS (writing 5 to /proc/self/clear_refs)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


class Runner:
    """One Renderer whose passes are timed stage by stage."""

    def __init__(self, scene, resolution, photons, device=None, record=True, renderer=None, **options):
        from ppm_cl.render import Renderer
        Renderer = renderer or Renderer
        self.record = record       # Renderer.step(record=): True every pass's full record, None the schedule
        t0 = time.perf_counter()
        self.r = Renderer(scene, device=device, resolution=resolution, photons_per_pass=photons,
                          passes=10**9, **options)
        self.setup_seconds = time.perf_counter() - t0
        self.photons = photons
        for k in self.r.group.kernels:
            k.count_segments = True
        self.records: list[dict] = []

    def _times(self) -> dict:
        out = {"eye": 0.0, "direct": 0.0, "trace": 0.0, "grid": 0.0, "gather": 0.0, "stored": 0, "segments": 0,
               "cpu_eye": 0.0, "cpu_direct": 0.0, "cpu_trace": 0.0, "cpu_grid": 0.0, "cpu_gather": 0.0}
        for k in self.r.group.kernels:
            t = k.times
            for ours, theirs in (("eye", "eye"), ("direct", "direct"), ("trace", "photons"), ("grid", "grid"),
                                 ("gather", "gather")):
                out[ours] += getattr(t, theirs)
                out["cpu_" + ours] += t.cpu[theirs]
            out["stored"] += t.stored
            out["segments"] += t.segments
        return out

    def step(self, keep: bool = True) -> dict:
        before, c0, w0 = self._times(), cpu_seconds(), time.perf_counter()
        rec = self.r.step(record=self.record)
        wall, cpu = time.perf_counter() - w0, cpu_seconds() - c0
        after = self._times()
        d = {k: after[k] - before[k] for k in after}
        d["host"] = float(rec["stage_seconds"]["host"])
        d["other"] = wall - sum(d[s] for s in STAGES if s != "other")
        # the process CPU outside the device stages: the host statistics, the estimate and the record
        # (single-threaded numpy; PoCL's threads sleep meanwhile), less sensitive to load than their wall time
        d["cpu_host_other"] = cpu - sum(d["cpu_" + s] for s in ("eye", "direct", "trace", "grid", "gather"))
        d.update(wall=wall, cpu=cpu, pass_index=int(self.r.state.passes))
        if keep:
            self.records.append(d)
        return d

    @property
    def device_bytes(self) -> int:
        return sum(k.device_bytes for k in self.r.group.kernels)

    def summary(self) -> dict:
        """Medians over the timed passes (and derived rates)."""
        recs = self.records
        med = {k: float(np.median([r[k] for r in recs])) for k in (*STAGES, "wall", "cpu")}
        n = self.photons
        segs = sum(r["segments"] for r in recs)
        stored = sum(r["stored"] for r in recs)
        trace = sum(r["trace"] for r in recs)
        wall = sum(r["wall"] for r in recs)
        out = {"passes": len(recs), "photons_per_pass": n, "stage_seconds": {s: med[s] for s in STAGES},
               "pass_seconds": med["wall"], "mean_pass_seconds": float(np.mean([r["wall"] for r in recs])),
               "cpu_seconds": med["cpu"], "cores_busy": med["cpu"] / med["wall"],
               "paths_per_second": n / med["wall"], "paths_per_cpu_second": n / med["cpu"],
               "stored_per_path": stored / (n * len(recs)),
               "segments_per_path": segs / (n * len(recs)),
               "trace_segments_per_second": segs / trace if trace > 0 else None,
               "segments_per_second": segs / wall,
               "first_pass_index": recs[0]["pass_index"], "setup_seconds": self.setup_seconds,
               "cpu_host_other_seconds": float(np.median([r["cpu_host_other"] for r in recs]))}
        return out


def parse_sets(items) -> dict:
    """--set KEY=VALUE render options (numbers parsed; for pinning options across code versions)."""
    out = {}
    for item in items or []:
        k, v = item.split("=", 1)
        for conv in (int, float):
            try:
                v = conv(v)
                break
            except ValueError:
                pass
        out[k] = v
    return out


def run_config(scene, res, photons, passes, device=None, record=True, **options) -> dict:
    run = Runner(scene, res, photons, device, record=record, **options)
    run.step(keep=False)                       # warm-up: kernel builds, first-touch of buffers
    for _ in range(passes):
        run.step()
    s = run.summary()
    s.update(scene=Path(scene).stem, resolution=list(res), device_bytes=run.device_bytes)
    del run
    return s


def baseline_renderer(tree: str):
    """The Renderer class of another version's source tree, imported as the package ``ppm_cl_base``
    next to this one (relative imports only, so both live in one process; each finds its own
    ``cl/`` next to its package)."""
    import importlib
    import importlib.util
    init = Path(tree).resolve() / "ppm_cl" / "__init__.py"
    spec = importlib.util.spec_from_file_location("ppm_cl_base", init, submodule_search_locations=[str(init.parent)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ppm_cl_base"] = mod
    spec.loader.exec_module(mod)
    return importlib.import_module("ppm_cl_base.render").Renderer


def run_ab(scene, res, photons, passes, tree, device=None, record=True, **options) -> dict:
    """This tree's renderer and the baseline's (``tree``) in one process, their passes interleaved
    (the order alternating), so that both see the same machine load: {"this": row, "baseline": row}."""
    runs = {"baseline": Runner(scene, res, photons, device, record=record, renderer=baseline_renderer(tree),
                               **options),
            "this": Runner(scene, res, photons, device, record=record, **options)}
    for run in runs.values():
        run.step(keep=False)
    for p in range(passes):
        for name in (list(runs) if p % 2 == 0 else list(runs)[::-1]):
            runs[name].step()
    out = {}
    for name, run in runs.items():
        s = run.summary()
        s.update(scene=f"{Path(scene).stem} ({name})", resolution=list(res), device_bytes=run.device_bytes)
        out[name] = s
    return out


def print_table(rows: list[dict], file=sys.stdout, with_triangles: bool = False):
    cols = ["scene", *(["triangles"] if with_triangles else []), "res", "photons", "pass ms", *[f"{s} ms" for s in STAGES], "kpaths/s", "kpaths/cpu-s",
            "cores", "seg/path", "Mseg/s trace", "stored/path"]
    print("| " + " | ".join(cols) + " |", file=file)
    print("|" + "|".join("-" * (len(c) + 2) for c in cols) + "|", file=file)
    for r in rows:
        st = r["stage_seconds"]
        vals = [r["scene"], *([str(r["triangles"])] if with_triangles else []), "x".join(map(str, r["resolution"])),
                fmt_count(r["photons_per_pass"]),
                f"{1e3 * r['pass_seconds']:.0f}", *[f"{1e3 * st[s]:.0f}" for s in STAGES],
                f"{r['paths_per_second'] / 1e3:.0f}", f"{r['paths_per_cpu_second'] / 1e3:.0f}",
                f"{r['cores_busy']:.2f}",
                "-" if r["segments_per_path"] is None else f"{r['segments_per_path']:.2f}",
                "-" if r["trace_segments_per_second"] is None else f"{r['trace_segments_per_second'] / 1e6:.2f}",
                f"{r['stored_per_path']:.2f}"]
        print("| " + " | ".join(v.rjust(len(c)) for v, c in zip(vals, cols)) + " |", file=file)


def device_line(device=None) -> str:
    from ppm_cl.device import open_device
    info = open_device(device).info
    return (f"device: {info['device']} ({info['platform_version']}), {info['compute_units']} compute units; "
            f"PoCL {info['pocl_version']}")


SWEEPS = {
    "photons": {"res": ["512x384"], "photons": ["50k", "100k", "200k", "500k", "1M", "2M"]},
    "resolution": {"res": ["256x192", "512x384", "1024x768", "2048x1536"], "photons": ["1M"]},
    "triangles": {"res": ["512x384"], "photons": ["1M"], "subdivisions": [3, 4, 5, 6, 7, 8]},
}

WHITE_SPHERE = """[[shapes]]
type = "sphere"
material = "white"
center = [50.0, 8.5, 60.0]
radius = 8.5"""


def mesh_scene(folder: Path, subdivisions: int) -> tuple[str, int]:
    """smallppm with its white sphere as an icosphere of 20 * 4**subdivisions triangles."""
    import trimesh
    text = (ROOT / "scenes" / "smallppm.toml").read_text()
    if WHITE_SPHERE not in text:
        raise SystemExit("scenes/smallppm.toml: the white sphere is not where bench_pass.py expects it")
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    mesh.export(folder / f"sphere-{subdivisions}.ply")
    shape = ('[[shapes]]\ntype = "mesh"\nmaterial = "white"\n'
             f'file = "sphere-{subdivisions}.ply"\ntranslate = [50.0, 8.5, 60.0]\nscale = 8.5')
    path = folder / f"smallppm-mesh-{subdivisions}.toml"
    path.write_text(text.replace(WHITE_SPHERE, shape))
    return str(path), len(mesh.faces)


def run_sweep(kind: str, args) -> list[dict]:
    import tempfile
    sw = SWEEPS[kind]
    res = [parse_res(x) for x in (args.res.split(",") if args.res else sw["res"])]
    photons = [parse_count(x) for x in (args.photons.split(",") if args.photons else sw["photons"])]
    passes = args.passes or 3
    scene = str(ROOT / "scenes" / "smallppm.toml")
    rows = []
    if kind == "triangles":
        with tempfile.TemporaryDirectory() as tmp:
            for sub in sw["subdivisions"]:
                path, tris = mesh_scene(Path(tmp), sub)
                t0 = time.perf_counter()
                row = run_config(path, res[0], photons[0], passes, args.device, estimate_error=not args.no_estimate,
                                 **parse_sets(args.set))
                row.update(triangles=tris + 10, x=tris + 10)       # + smallppm's 5 quads
                rows.append(row)
                print(f"  {tris + 10} triangles: {1e3 * row['pass_seconds']:.0f} ms/pass, setup "
                      f"{row['setup_seconds']:.1f} s (BVH, pilot pass) in {time.perf_counter() - t0:.0f} s", flush=True)
    else:
        for wh in res:
            for n in photons:
                row = run_config(scene, wh, n, passes, args.device, record=record,
                                 estimate_error=not args.no_estimate, **parse_sets(args.set))
                row["x"] = n if kind == "photons" else wh[0] * wh[1]
                rows.append(row)
                print(f"  {wh[0]}x{wh[1]} {fmt_count(n)}: {1e3 * row['pass_seconds']:.0f} ms/pass, "
                      f"{row['paths_per_second'] / 1e3:.0f}k paths/s", flush=True)
    return rows


def plot_sweep(kind: str, rows: list[dict], path: str):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(7.5, 4.2), dpi=110)
    bottom = np.zeros(len(rows))
    colors = dict(eye="#8da0cb", direct="#ffd92f", trace="#fc8d62", grid="#66c2a5", gather="#e78ac3", host="#a6d854", other="#bbbbbb")
    for st in STAGES:
        v = np.array([1e3 * r["stage_seconds"][st] for r in rows])
        ax.bar(x, v, 0.65, bottom=bottom, label=st, color=colors[st])
        bottom += v
    if kind == "photons":
        labels = [fmt_count(r["photons_per_pass"]) for r in rows]
    elif kind == "resolution":
        labels = ["x".join(map(str, r["resolution"])) for r in rows]
    else:
        labels = [fmt_count(r["triangles"]) for r in rows]
    ax.set_xticks(x, labels)
    ax.set_xlabel({"photons": "photons per pass (smallppm, 512x384)",
                   "resolution": f"resolution (smallppm, {fmt_count(rows[0]['photons_per_pass'])} photons/pass)",
                   "triangles": f"triangles (smallppm, white sphere as a mesh; 512x384, "
                                f"{fmt_count(rows[0]['photons_per_pass'])} photons/pass)"}[kind])
    ax.set_ylabel("ms per pass (median)")
    ax2 = ax.twinx()
    ax2.plot(x, [r["paths_per_second"] / 1e3 for r in rows], "k.-", label="k paths/s")
    ax2.set_ylabel("photon paths / s (thousands), end to end")
    ax2.set_ylim(0, None)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8, ncol=2)
    ax.set_title(f"time per pass by stage, {kind} sweep")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="512x384, 100k and 200k photons, 3 passes")
    ap.add_argument("--scenes", default="scenes/cornell-caustics.toml,scenes/smallppm.toml")
    ap.add_argument("--res", default=None, help="comma-separated WxH (default 512x384,1024x768)")
    ap.add_argument("--photons", default=None, help="photons per pass, comma-separated (default 100k,200k,500k,1M)")
    ap.add_argument("--passes", type=int, default=None, help="timed passes per setting (default 5)")
    ap.add_argument("--no-estimate", action="store_true", help="RenderOptions(estimate_error=False)")
    ap.add_argument("--device", default=None)
    ap.add_argument("--schedule", action="store_true",
                    help="full records where a render computes them (record_spacing), not at every pass")
    ap.add_argument("--json", default=None, help="also write the rows to this JSON file")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="a RenderOptions field, e.g. photon_slots=16")
    ap.add_argument("--scaling", choices=sorted(SWEEPS), default=None, help="run a scaling sweep on smallppm")
    ap.add_argument("--plot", default=None, help="with --scaling: write a chart (PNG) here")
    ap.add_argument("--baseline", default=None, metavar="TREE",
                    help="also time another version's source tree (git archive COMMIT | tar -x -C TREE) in the same "
                         "process, passes interleaved; prints both and this / baseline")
    args = ap.parse_args(argv)
    if args.scaling:
        print(device_line(args.device), flush=True)
        rows = run_sweep(args.scaling, args)
        print()
        print_table(rows, with_triangles=args.scaling == "triangles")
        print(f"\nmedian of {args.passes or 3} passes after one warm-up pass; estimate_error={not args.no_estimate}")
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(rows, indent=1))
        if args.plot:
            plot_sweep(args.scaling, rows, args.plot)
            print(f"wrote {args.plot}")
        return
    res = [parse_res(s) for s in (args.res or ("512x384" if args.quick else "512x384,1024x768")).split(",")]
    photons = [parse_count(s) for s in (args.photons or ("100k,200k" if args.quick else "100k,200k,500k,1M")).split(",")]
    passes = args.passes or (3 if args.quick else 5)
    record = None if args.schedule else True
    scenes = [str(ROOT / s) if not Path(s).is_absolute() and (ROOT / s).exists() else s for s in args.scenes.split(",")]
    print(device_line(args.device), flush=True)
    rows = []
    if args.baseline:
        for scene in scenes:
            for wh in res:
                for n in photons:
                    ab = run_ab(scene, wh, n, passes, args.baseline, args.device, record=record,
                                estimate_error=not args.no_estimate, **parse_sets(args.set))
                    rows += [ab["baseline"], ab["this"]]
                    b, t = ab["baseline"], ab["this"]
                    ratio = {k: t["stage_seconds"][k] / b["stage_seconds"][k] if b["stage_seconds"][k] else float("nan")
                             for k in STAGES}
                    print(f"  {Path(scene).stem} {wh[0]}x{wh[1]} {fmt_count(n)}: this / baseline pass "
                          f"{t['pass_seconds'] / b['pass_seconds']:.3f} (median), "
                          f"{t['mean_pass_seconds'] / b['mean_pass_seconds']:.3f} (mean: {1e3 * t['mean_pass_seconds']:.0f} "
                          f"/ {1e3 * b['mean_pass_seconds']:.0f} ms), cpu {t['cpu_seconds'] / b['cpu_seconds']:.3f}; "
                          + ", ".join(f"{k} {v:.2f}" for k, v in ratio.items()), flush=True)
        print()
        print_table(rows)
        print(f"\nmedian of {passes} interleaved passes each after one warm-up pass; load average "
              f"{os.getloadavg()[0]:.2f}")
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(rows, indent=1))
        return
    for scene in scenes:
        for wh in res:
            for n in photons:
                row = run_config(scene, wh, n, passes, args.device, record=record,
                                 estimate_error=not args.no_estimate, **parse_sets(args.set))
                rows.append(row)
                print(f"  {row['scene']} {wh[0]}x{wh[1]} {fmt_count(n)}: {1e3 * row['pass_seconds']:.0f} ms/pass, "
                      f"{row['paths_per_second'] / 1e3:.0f}k paths/s", flush=True)
    print()
    print_table(rows)
    print(f"\nmedian of {passes} passes after one warm-up pass; estimate_error={not args.no_estimate}; "
          "cores = CPU seconds / wall seconds of the process")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
