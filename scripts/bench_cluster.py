"""Cluster render against one process on this machine: speed-up, per-block overhead, bytes per block.

    python scripts/bench_cluster.py --resolution 512x384 --photons 200000 --passes 32 --block 8 --workers 1 2
    python scripts/bench_cluster.py --quick          # 128x96, 50k photons, 16 passes, blocks of 4

For each configuration: the wall time of the passes (the pilot pass, the kernel builds and the
cluster's start are reported apart), and from the cluster render's log (one record per block):
the worker's compute seconds per block, the host's fetch (transfer + deserialisation of the
block's sums once it is done), merge and estimate seconds, and the bytes of the sums. A second
run with one block in flight (``window = 1``, one worker) measures the scheduling round trip:
the time from submitting a block to having its sums on the host, less the worker's compute
seconds and the fetch. Prints a Markdown table and
writes the numbers as JSON (``--json``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ppm_cl import cluster, run  # noqa: E402
from ppm_cl.progressive import ProgressiveState  # noqa: E402
from ppm_cl.render import Renderer  # noqa: E402


def single(scene, passes, **kw):
    r = Renderer(scene, passes=passes, **kw)
    t = time.perf_counter()
    run.loop(r)
    return time.perf_counter() - t, r


def on_cluster(base, n_workers, passes, block, window=None):
    t = time.perf_counter()
    conn = cluster.Connection(f"local:{n_workers}")
    up = time.perf_counter() - t
    try:
        r = cluster.ClusterRenderer.attach(base, conn.client, state=ProgressiveState.new(base.state.r1_sq,
                                                                                         base.state.rl1_sq),
                                           sensor_state=base.sensors.initial_arrays() if base.sensors else None,
                                           passes=passes, block_passes=block)
        r.window = window
        t = time.perf_counter()
        run.loop(r)
        wall = time.perf_counter() - t
    finally:
        conn.close()
    return up, wall, r


def block_stats(r, skip_first=True):
    recs = [x["block"] for x in r.log]
    first = recs[0]
    recs = recs[1:] if skip_first and len(recs) > 1 else recs   # the first holds the workers' kernel builds
    m = lambda k: float(np.median([x[k] for x in recs]))       # noqa: E731
    return {"blocks": len(r.log), "first_wait_s": first["wait"], "worker_s": m("seconds"), "fetch_s": m("fetch"),
            "merge_s": m("merge"), "estimate_s": m("estimate"), "bytes": int(recs[-1]["bytes"]),
            "wait_s": m("wait")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="scenes/smallppm.toml")
    ap.add_argument("--resolution", default="512x384")
    ap.add_argument("--photons", type=int, default=200_000)
    ap.add_argument("--passes", type=int, default=32)
    ap.add_argument("--block", type=int, default=8)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--overhead-blocks", type=int, default=4, help="blocks of the window = 1 run")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    if a.quick:
        a.resolution, a.photons, a.passes, a.block = "128x96", 50_000, 16, 4
    w, h = (int(s) for s in a.resolution.split("x"))
    kw = dict(resolution=(w, h), photons_per_pass=a.photons, seed=1)
    out = {"machine": f"{platform.node()}: {os.cpu_count()} cores", "scene": a.scene, "resolution": a.resolution,
           "photons_per_pass": a.photons, "passes": a.passes, "block_passes": a.block}

    t_single, r1 = single(a.scene, a.passes, **kw)
    out["single_s"] = t_single
    out["single_pass_s"] = t_single / a.passes
    print(f"one process: {t_single:.2f} s for {a.passes} passes ({t_single / a.passes * 1e3:.0f} ms a pass, "
          f"estimate and record every pass)", flush=True)
    t = time.perf_counter()
    base = Renderer(a.scene, **kw)
    out["host_setup_s"] = time.perf_counter() - t
    runs = {}
    for n in a.workers:
        up, wall, r = on_cluster(base, n, a.passes, a.block)
        st = block_stats(r)
        runs[n] = {"cluster_start_s": up, "wall_s": wall, "speedup": t_single / wall, **st}
        same = all(np.allclose(x, r1.state.arrays()[k], rtol=1e-9, atol=1e-12 * (np.max(np.abs(x)) if np.ndim(x) else 1))
                   for k, x in r.state.arrays().items())
        runs[n]["agrees_with_single"] = bool(same)
        print(f"local:{n}: {wall:.2f} s (speed-up {t_single / wall:.2f}); start {up:.1f} s, first block waited "
              f"{st['first_wait_s']:.2f} s; per block: worker {st['worker_s']:.2f} s, fetch {st['fetch_s'] * 1e3:.0f} ms, "
              f"merge {st['merge_s'] * 1e3:.0f} ms, estimate {st['estimate_s'] * 1e3:.0f} ms, "
              f"{st['bytes'] / 1e6:.1f} MB", flush=True)
    out["cluster"] = runs
    # the scheduling round trip: one worker, one block in flight at a time
    nb = a.overhead_blocks
    up, wall, r = on_cluster(base, 1, nb * a.block, a.block, window=1)
    recs = [x["block"] for x in r.log][1:]
    per = [(rec["wait"] + rec["merge"] + rec["estimate"]) for rec in recs]
    sched = [rec["latency"] - rec["seconds"] - rec["fetch"] for rec in recs]
    out["serial_window"] = {"blocks": len(recs), "host_per_block_s": float(np.median(per)),
                            "worker_s": float(np.median([x["seconds"] for x in recs])),
                            "scheduling_s": float(np.median(sched)),
                            "fetch_s": float(np.median([x["fetch"] for x in recs])),
                            "merge_s": float(np.median([x["merge"] for x in recs])),
                            "estimate_s": float(np.median([x["estimate"] for x in recs])),
                            "bytes": int(recs[-1]["bytes"])}
    s = out["serial_window"]
    over = s["scheduling_s"] + s["fetch_s"] + s["merge_s"]
    s["overhead_s"], s["overhead_share"] = over, over / s["worker_s"]
    print(f"window 1, local:1: per block worker {s['worker_s']:.2f} s, scheduling {s['scheduling_s'] * 1e3:.1f} ms, "
          f"fetch {s['fetch_s'] * 1e3:.1f} ms, merge {s['merge_s'] * 1e3:.1f} ms (overhead {over * 1e3:.0f} ms = "
          f"{100 * over / s['worker_s']:.1f} % of the block), estimate {s['estimate_s'] * 1e3:.0f} ms, "
          f"{s['bytes'] / 1e6:.1f} MB", flush=True)

    print(f"\n| {a.resolution}, {a.photons} photons, {a.passes} passes, blocks of {a.block} | wall (s) | speed-up |")
    print("|---|---|---|")
    print(f"| one process | {t_single:.2f} | 1.00 |")
    for n, v in runs.items():
        print(f"| local:{n} | {v['wall_s']:.2f} | {v['speedup']:.2f} |")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
