"""The deciding benchmark: photon paths per second end to end, with and without error estimation.

For smallppm and cornell-caustics at 512x384 and 1024x768 and a few photons-per-pass settings it
renders, with three renderers alive side by side and their passes interleaved (so that they see
the same machine load):

  estimate      the default: radiance and Laplacian gathers, statistics and the error bound
  no-estimate   RenderOptions(estimate_error=False): plain PPM, the baseline
  box           estimate_error=False with kernel='box' (the cheapest radiance kernel)

and reports, per pass (median over the timed passes, after a warm-up pass):

* photon paths/s end to end (eye pass, photon trace, grid build, gather, host statistics and
  error estimation: the wall time of Renderer.step), and per CPU-second of the process;
* ray segments per second (segments counted by the photon kernel), end to end and in the trace;
* the per-stage breakdown (bench_pass.STAGES);
* the error-estimation overhead: estimate / no-estimate - 1 (and against box);
* memory: device buffer bytes (every buffer PassKernels holds; on a CPU device they live in host
  memory), the peak RSS of the process that ran the setting (each setting runs in a fresh process,
  all three variants alive in it), and its RSS growth from the first to the last timed pass
  (memory must not depend on the number of passes);
* the ray ceiling: the photon kernel re-run with PPM_DUMP_RAYS records the segments of the
  first photons of one pass; Embree (embreex, through trimesh's RayMeshIntersector.intersects_first)
  intersects the same rays against the scene with its spheres tessellated (trimesh icospheres),
  timed here, next to our own ppm_cl.intersect on the same rays. embreex runs on one thread, so
  "of ceiling" compares our end-to-end segment rate with one Embree thread (and x cores).

It prints a table and writes JSON (--json, default out/bench.json) with the machine (lscpu model,
cores), the OpenCL device and the PoCL version.

    python scripts/bench.py            # 2 scenes x 512x384, 1024x768 x 200k, 500k, 1M, 2M photons
    python scripts/bench.py --quick    # 2 scenes x 512x384 x 200k, 1M; about 2 minutes

The machine may be shared: wall-clock rates fall when other work runs, CPU-second rates much less
(the process CPU includes PoCL's worker threads while they wait, so those understate efficiency).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_pass import (ROOT, STAGES, Runner, cpu_seconds, fmt_count, parse_count, parse_res,  # noqa: E402
                        parse_sets, reset_peak_rss, rss_bytes)

VARIANTS = {
    "estimate": {},
    "no-estimate": {"estimate_error": False},
    "box": {"estimate_error": False, "kernel": "box"},
}


def machine_info(device=None) -> dict:
    model = platform.processor()
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    from ppm_cl.device import open_device
    info = open_device(device).info
    import numpy
    import pyopencl
    return {"cpu_model": model, "cores": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
            "loadavg_start": os.getloadavg(), "device": info, "python": platform.python_version(),
            "numpy": numpy.__version__, "pyopencl": pyopencl.VERSION_TEXT, "platform": platform.platform()}


def scene_mesh(scene, subdivisions: int = 4):
    """The scene's triangles plus its spheres as icospheres, one trimesh.Trimesh."""
    import trimesh
    parts = []
    tv = np.asarray(scene.tri_verts, np.float64).reshape(-1, 3, 3)
    if len(tv):
        parts.append(trimesh.Trimesh(tv.reshape(-1, 3), np.arange(3 * len(tv)).reshape(-1, 3), process=False))
    for c in np.asarray(scene.spheres, np.float64).reshape(-1, 4):
        s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=c[3])
        s.apply_translation(c[:3])
        parts.append(s)
    return trimesh.util.concatenate(parts)


def ray_ceiling(runner: Runner, n_photons: int, repeat: int = 3) -> dict:
    """Embree and ppm_cl.intersect on the segments the first n_photons photons of a pass trace."""
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    from ppm_cl.intersect import intersect
    r = runner.r
    k = r.pass_kernels
    o, d = k.dump_rays(r.options.seed, r.state.passes + 1, n_photons)
    mesh = scene_mesh(r.scene)
    t0 = time.perf_counter()
    emb = RayMeshIntersector(mesh)
    emb.intersects_first(o[:16], d[:16])                    # builds the BVH
    build = time.perf_counter() - t0
    best_e = best_o = np.inf
    cpu_e = cpu_o = np.inf
    for _ in range(repeat):
        c0, t0 = cpu_seconds(), time.perf_counter()
        tri = emb.intersects_first(o, d)
        best_e, cpu_e = min(best_e, time.perf_counter() - t0), min(cpu_e, cpu_seconds() - c0)
        c0, t0 = cpu_seconds(), time.perf_counter()
        hits = intersect(k.dscene, o, d, device=k.device)
        best_o, cpu_o = min(best_o, time.perf_counter() - t0), min(cpu_o, cpu_seconds() - c0)
    agree = float(np.mean((tri >= 0) == hits.hit))
    n = len(o)
    return {"rays": n, "mesh_triangles": int(len(mesh.faces)), "embree_build_seconds": build,
            "embree_rays_per_second": n / best_e, "embree_rays_per_cpu_second": n / cpu_e,
            "ours_rays_per_second": n / best_o, "ours_rays_per_cpu_second": n / cpu_o,
            "hit_agreement": agree, "hit_fraction": float(np.mean(hits.hit))}


def run_config_isolated(*args, **kw) -> dict:
    """run_config in a fresh process, so that its peak RSS is its own."""
    import multiprocessing as mp
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(run_config, args, kw)


def run_config(scene, res, photons, passes, variants, device=None, ceiling_photons=200_000, options=None) -> dict:
    reset_peak_rss()
    runners, rss_setup = {}, {}
    for name, opts in variants.items():
        before = rss_bytes()[0]
        runners[name] = Runner(scene, res, photons, device, **{**(options or {}), **opts})
        rss_setup[name] = rss_bytes()[0] - before
    for run in runners.values():
        run.step(keep=False)                                    # warm-up
    rss_first = None
    for p in range(passes):
        for run in runners.values():
            run.step()
        if p == 0:
            rss_first = rss_bytes()[0]
    rss_last, rss_peak = rss_bytes()
    out = {"scene": Path(scene).stem, "resolution": list(res), "photons_per_pass": photons, "passes": passes,
           "variants": {}, "rss_peak_bytes": rss_peak, "rss_growth_bytes": rss_last - rss_first}
    for name, run in runners.items():
        s = run.summary()
        s["device_bytes"] = run.device_bytes
        s["rss_setup_bytes"] = rss_setup[name]
        s["stage_cpu_seconds"] = {st: float(np.median([rr["cpu_" + st] for rr in run.records]))
                                  for st in ("eye", "trace", "grid", "gather")}
        out["variants"][name] = s
    est, base = out["variants"]["estimate"], out["variants"].get("no-estimate")
    if base:
        out["estimate_overhead"] = est["pass_seconds"] / base["pass_seconds"] - 1.0
        out["estimate_overhead_cpu"] = est["cpu_seconds"] / base["cpu_seconds"] - 1.0
    if "box" in out["variants"]:
        out["estimate_overhead_vs_box"] = est["pass_seconds"] / out["variants"]["box"]["pass_seconds"] - 1.0
    out["ray_ceiling"] = ray_ceiling(runners["estimate"], min(photons, ceiling_photons))
    seg = est["segments_per_second"]
    if seg and out["ray_ceiling"]:
        c = out["ray_ceiling"]
        out["of_embree_1_thread"] = seg / c["embree_rays_per_second"]
        out["of_embree_all_cores"] = seg / (c["embree_rays_per_second"] * (os.cpu_count() or 1))
    del runners
    return out


def print_tables(rows, file=sys.stdout):
    cols = ["scene", "res", "photons", "variant", "pass ms", *[f"{s}" for s in STAGES], "kpaths/s", "kpaths/cpu-s",
            "cores", "Mseg/s", "MB dev", "overhead"]
    print("| " + " | ".join(cols) + " |", file=file)
    print("|" + "|".join("-" * (len(c) + 2) for c in cols) + "|", file=file)
    for row in rows:
        for name, s in row["variants"].items():
            st = s["stage_seconds"]
            ov = ""
            if name == "estimate" and "estimate_overhead" in row:
                ov = f"{100 * row['estimate_overhead']:+.0f}% (cpu {100 * row['estimate_overhead_cpu']:+.0f}%)"
            vals = [row["scene"], "x".join(map(str, row["resolution"])), fmt_count(row["photons_per_pass"]), name,
                    f"{1e3 * s['pass_seconds']:.0f}", *[f"{1e3 * st[x]:.0f}" for x in STAGES],
                    f"{s['paths_per_second'] / 1e3:.0f}", f"{s['paths_per_cpu_second'] / 1e3:.0f}",
                    f"{s['cores_busy']:.2f}",
                    "-" if not s["segments_per_second"] else f"{s['segments_per_second'] / 1e6:.2f}",
                    f"{s['device_bytes'] / 2**20:.0f}", ov]
            print("| " + " | ".join(v.rjust(len(c)) for v, c in zip(vals, cols)) + " |", file=file)
    print(file=file)
    cols = ["scene", "res", "photons", "seg/path", "rays", "embree Mray/s (1 thr)", "ours Mray/s", "ours e2e Mseg/s",
            "of embree 1 thr", "hit agree %", "peak RSS MB", "RSS growth MB"]
    print("| " + " | ".join(cols) + " |", file=file)
    print("|" + "|".join("-" * (len(c) + 2) for c in cols) + "|", file=file)
    for row in rows:
        c, e = row["ray_ceiling"], row["variants"]["estimate"]
        if c is None:
            c = {"rays": "-", "embree_rays_per_second": float("nan"), "ours_rays_per_second": float("nan"),
                 "hit_agreement": float("nan")}
        vals = [row["scene"], "x".join(map(str, row["resolution"])), fmt_count(row["photons_per_pass"]),
                "-" if e["segments_per_path"] is None else f"{e['segments_per_path']:.2f}", str(c["rays"]),
                f"{c['embree_rays_per_second'] / 1e6:.2f}", f"{c['ours_rays_per_second'] / 1e6:.2f}",
                "-" if not e["segments_per_second"] else f"{e['segments_per_second'] / 1e6:.2f}",
                "-" if "of_embree_1_thread" not in row else f"{row['of_embree_1_thread']:.2f}",
                f"{100 * c['hit_agreement']:.2f}", f"{row['rss_peak_bytes'] / 2**20:.0f}",
                f"{row['rss_growth_bytes'] / 2**20:+.1f}"]
        print("| " + " | ".join(v.rjust(len(c)) for v, c in zip(vals, cols)) + " |", file=file)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="512x384, 200k and 1M photons, 2 timed passes")
    ap.add_argument("--scenes", default="scenes/smallppm.toml,scenes/cornell-caustics.toml")
    ap.add_argument("--res", default=None, help="comma-separated WxH (default 512x384,1024x768)")
    ap.add_argument("--photons", default=None, help="photons per pass (default 200k,500k,1M,2M)")
    ap.add_argument("--passes", type=int, default=None, help="timed passes per variant (default 5; quick 2)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"subset of {','.join(VARIANTS)}")
    ap.add_argument("--device", default=None)
    ap.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="a RenderOptions field for every variant, e.g. photon_slots=16 (pins options across versions)")
    ap.add_argument("--json", default=str(ROOT / "out" / "bench.json"))
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    res = [parse_res(s) for s in (args.res or ("512x384" if args.quick else "512x384,1024x768")).split(",")]
    photons = [parse_count(s) for s in (args.photons or ("200k,1M" if args.quick else "200k,500k,1M,2M")).split(",")]
    passes = args.passes or (2 if args.quick else 5)
    variants = {v: VARIANTS[v] for v in args.variants.split(",")}
    if "estimate" not in variants:
        raise SystemExit("--variants must include 'estimate'")
    scenes = [str(ROOT / s) if (ROOT / s).exists() else s for s in args.scenes.split(",")]
    info = machine_info(args.device)
    info["options"] = parse_sets(args.set)
    dv = info["device"]
    print(f"machine: {info['cpu_model']}, {info['cores']} cores, load {info['loadavg_start'][0]:.2f}; "
          f"device: {dv['device']} ({dv['platform_version']}); PoCL {dv['pocl_version']}", flush=True)
    rows = []
    for scene in scenes:
        for wh in res:
            for n in photons:
                row = run_config_isolated(scene, wh, n, passes, variants, args.device,
                                          ceiling_photons=100_000 if args.quick else 200_000,
                                          options=parse_sets(args.set))
                rows.append(row)
                e = row["variants"]["estimate"]
                print(f"  {row['scene']} {wh[0]}x{wh[1]} {fmt_count(n)}: {e['paths_per_second'] / 1e3:.0f}k paths/s, "
                      f"overhead {100 * row.get('estimate_overhead', float('nan')):+.0f}%", flush=True)
    print()
    print_tables(rows)
    info["loadavg_end"] = os.getloadavg()
    info["seconds"] = time.perf_counter() - t_start
    print(f"\nmedians of {passes} interleaved passes per variant after a warm-up pass; overhead = estimate / "
          f"no-estimate - 1 (wall; cpu: process CPU seconds); load average {info['loadavg_start'][0]:.2f} -> "
          f"{info['loadavg_end'][0]:.2f}; {info['seconds']:.0f} s")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"machine": info, "rows": rows}, indent=1, default=float))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
