"""Memory of a render: device buffers by name, their growth over passes, and the peak RSS.

Two measurements, each in fresh processes (so that a peak is the measurement's own):

* ``buffers``: for each photons-per-pass setting, a Renderer (its pilot passes included) runs
  ``--passes`` passes; the device buffers (``PassKernels.buffer_bytes``, or, for a tree from
  before it, the same buffers found by their attribute names) after the first and after the last
  pass, and the process's peak RSS;
* ``rss``: ``ppm-cl render SCENE -o TMP ARGS -q`` (the defaults unless ``--args`` says otherwise),
  its peak RSS (``ru_maxrss`` of that child, what ``/usr/bin/time -v`` reports) over ``--repeat``
  runs.

``--baseline TREE`` runs the same in a source tree of another version (e.g. ``git archive
COMMIT | tar -x -C /tmp/base``) through ``PYTHONPATH``, interleaved with this one::

    python scripts/bench_memory.py --photons 200k,1M --baseline /tmp/base
    python scripts/bench_memory.py --what rss --repeat 3 --args "--resolution 512x384"
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: For trees without PassKernels.buffer_bytes: buffer attributes by the names buffer_bytes uses.
OLD_BUFFERS = {
    "hitpoints (4 float4 per pixel)": ("hp_pos", "hp_nrm", "hp_wgt", "direct"),
    "radii, gather output (per pixel)": ("r2_buf", "rl2_buf", "out_flux", "out_lap"),
    "photon data (3 float4 per slot / pool entry)": ("ph",), "radiance keys (uint per slot / pool entry)": ("ph_key",),
    "Laplacian keys (uint per subset slot)": ("ph_lkey",),
    "per path: stored and segment counts": ("seg_count",),
}

CHILD = r"""
import json, sys
from pathlib import Path
def rss():
    cur = peak = 0
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"): cur = int(line.split()[1]) * 1024
        elif line.startswith("VmHWM:"): peak = int(line.split()[1]) * 1024
    return cur, peak
a = json.loads(sys.argv[1])
from ppm_cl.render import Renderer
r = Renderer(a["scene"], resolution=tuple(a["res"]), photons_per_pass=a["photons"], passes=10**9)
k = r.pass_kernels
def buffers():
    if hasattr(k, "buffer_bytes"):
        return k.buffer_bytes()
    out, seen = {}, set()
    def add(name, bufs):
        out[name] = out.get(name, 0)
        for b in bufs:
            if b is not None and id(b) not in seen:
                seen.add(id(b)); out[name] += int(b.size)
    for name, attrs in a["old"].items():
        add(name, [getattr(k, x) for x in attrs])
    sc = k.grid.scratch
    add("radix sort scratch, histograms", [*sc.keys, *sc.vals, sc.hist])
    for name, g in (("radiance", k.grid), ("Laplacian", k.lgrid)):
        add(f"{name} grid planes (10 floats per entry)", [g.pos, g.flux, g.dir, g._rows])
        add(f"{name} grid cell starts", [g.cell_start, g.count])
    ds = k.dscene
    add("scene", [ds.bvh_nodes, ds.bvh_prims, ds.tri_verts, ds.spheres, ds.tri_nrm, ds.materials, ds.prim_mat,
                  ds.emitters, ds.emitter_cdf, ds.emitter_weight, ds.luminaires])
    return out
r.step()
first, rss_first, dev_first = buffers(), rss()[0], k.device_bytes
for _ in range(a["passes"] - 2):
    r.step()
s0 = k.times.stored
r.step()
last = buffers()
cur, peak = rss()
print(json.dumps({"first": first, "last": last, "device_first": dev_first, "device_last": k.device_bytes,
                  "stored_per_path": (k.times.stored - s0) / a["photons"],
                  "rss_first": rss_first, "rss_last": cur, "rss_peak": peak,
                  "retraced": getattr(k.times, "retraced", None)}))
"""


def parse_count(s: str) -> int:
    s = s.strip().lower()
    mult = {"k": 1_000, "m": 1_000_000}.get(s[-1:], 1)
    return int(float(s[:-1] if s[-1:] in "km" else s) * mult)


def env_for(tree: Path | None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree or ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def buffers(tree, scene, res, photons, passes) -> dict:
    arg = json.dumps({"scene": scene, "res": res, "photons": photons, "passes": passes, "old": OLD_BUFFERS})
    p = subprocess.run([sys.executable, "-c", CHILD, arg], env=env_for(tree), capture_output=True, text=True,
                       cwd=tempfile.gettempdir())
    if p.returncode:
        raise SystemExit(p.stderr)
    return json.loads(p.stdout.strip().splitlines()[-1])


def peak_rss(tree, scene, args: str) -> int:
    """ru_maxrss (bytes) of one ``ppm-cl render`` child."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-c", "import sys; from ppm_cl.cli import main; sys.exit(main())", "render", scene,
               "-o", str(Path(tmp) / "out"), "-q", *shlex.split(args)]
        proc = subprocess.Popen(cmd, env=env_for(tree), cwd=tmp, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        _, status, usage = os.wait4(proc.pid, 0)
        err = proc.stderr.read().decode()
        proc.stderr.close()
        if status:
            raise SystemExit(f"render failed ({status}): {err}")
        return usage.ru_maxrss * 1024


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--what", default="buffers,rss", help="buffers, rss or both")
    ap.add_argument("--scene", default="scenes/smallppm.toml")
    ap.add_argument("--res", default="512x384")
    ap.add_argument("--photons", default="200k,1M")
    ap.add_argument("--passes", type=int, default=4, help="passes per buffers measurement (at least 2)")
    ap.add_argument("--args", default="--resolution 512x384", help="ppm-cl render arguments of the rss measurement")
    ap.add_argument("--repeat", type=int, default=1, help="rss measurements per tree")
    ap.add_argument("--baseline", default=None, help="a source tree of another version, measured the same way")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    scene = str((ROOT / a.scene) if (ROOT / a.scene).exists() else Path(a.scene).resolve())
    res = [int(x) for x in a.res.lower().split("x")]
    trees = {"this": None, **({"baseline": Path(a.baseline).resolve()} if a.baseline else {})}
    out: dict = {"scene": a.scene, "res": res, "buffers": {}, "rss": {}}
    what = a.what.split(",")
    if "buffers" in what:
        for n in [parse_count(x) for x in a.photons.split(",")]:
            for name, tree in trees.items():
                m = buffers(tree, scene, res, n, a.passes)
                out["buffers"].setdefault(str(n), {})[name] = m
                print(f"{name:8s} {n:>8d} photons: device {m['device_first'] / 2**20:7.1f} MiB after pass 1, "
                      f"{m['device_last'] / 2**20:7.1f} after pass {a.passes}; RSS peak {m['rss_peak'] / 2**20:.0f} MiB; "
                      f"stored/path {m['stored_per_path']:.2f}", flush=True)
        names = []
        for per in out["buffers"].values():
            for m in per.values():
                names += [k for k in m["last"] if k not in names]
        cols = [f"{t} {n}" for n in out["buffers"] for t in trees]
        print("\n| buffer | " + " | ".join(f"{c} (MiB)" for c in cols) + " |")
        print("|---|" + "---|" * len(cols))
        for b in names + ["total"]:
            vals = []
            for n, per in out["buffers"].items():
                for t in trees:
                    last = per[t]["last"]
                    v = sum(last.values()) if b == "total" else last.get(b)
                    vals.append("-" if not v else f"{v / 2**20:.1f}")
            print(f"| {b} | " + " | ".join(vals) + " |")
    if "rss" in what:
        for i in range(a.repeat):
            for name, tree in trees.items():
                v = peak_rss(tree, scene, a.args)
                out["rss"].setdefault(name, []).append(v)
                print(f"{name:8s} ppm-cl render {a.scene} {a.args}: peak RSS {v / 2**20:.0f} MiB ({v / 1e6:.0f} MB)",
                      flush=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
