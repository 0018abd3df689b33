"""Where the wall time of a short render goes: imports, OpenCL context, program builds, BVH, pilot
pass, the pass itself, outputs, and the process's own start and exit.

For each scene it runs ``ppm-cl render SCENE -o TMP --passes 1 -q [ARGS]`` in fresh processes
(``python -m ppm_cl.cli``, the same code as the console script):

* **cold**: the program cache empty (``PPM_CL_CACHE_DIR`` and ``POCL_CACHE_DIR`` pointed at new
  empty folders), so every OpenCL program is compiled from source;
* **warm**: the same run again with those folders kept, i.e. what a user sees from the second
  render on;
* **no-cache**: ``PPM_CL_NO_CACHE=1`` with PoCL's own cache warm (``POCL_CACHE_DIR`` kept): what
  PoCL's cache alone gives;
* **baseline** (with ``--baseline TREE``): another source tree of ppm-cl (say ``git worktree add
  /tmp/base <commit>``), its caches warm, run the same way: before and after in one run.

Each variant runs ``--repeat`` times, interleaved, and the table gives the median of the whole
process's wall time (spawn to exit), its CPU time (user + system, all threads), and the per-phase
breakdown of the median run. The breakdown
comes from the process itself: it wraps the functions named below with timers that charge each
phase its *exclusive* time (a program build inside the pilot pass counts as build, not pilot), so
the phases add up to the total:

  start     interpreter start-up, until the script's first line (spawn to there)
  import    ``import ppm_cl.cli`` and ``ppm_cl.run`` (what the CLI imports before it renders)
  scene     load_scene (the TOML, meshes, material tables)
  device    platform and device enumeration and the OpenCL context (``render.open_devices``)
  build     ``Device.program``: every OpenCL program build (from source, or a cache hit)
  bvh       ``build_bvh``
  pilot     the pilot passes that choose the initial radius (``Renderer.default_radius``),
            including PoCL's compilation of each kernel's work-group function at its first launch
  pass      the render's pass(es) (``Renderer.step``)
  outputs   EXR, PNG, JSON and checkpoint (``run.write_outputs``)
  other     everything else in the process (option checks, buffers, the log, the progress bar)
  exit      from the end of ``main`` until the process is gone (``cli.exit_now`` where the tree has
            it, as the command does; the interpreter's and PoCL's teardown where not)

    python scripts/bench_startup.py                          # smallppm 512x384, office --no-image
    python scripts/bench_startup.py --repeat 5 --variants warm
    python scripts/bench_startup.py --scene scenes/cornell-caustics.toml --args "--resolution 256x192"
    python scripts/bench_startup.py --scene scenes/office.toml --args "--no-image --max-time 2" --passes 0

Timings are wall-clock on a possibly shared machine: compare variants of one run, not runs.

Before the runs, the ``ppm_cl`` packages of this tree and of ``--baseline`` are byte-compiled
(``compileall``, into their ``__pycache__``), as ``pip install`` leaves an installed package:
without it, and with ``PYTHONDONTWRITEBYTECODE`` set (as in some CI and agent shells), every run
compiles ppm_cl's sources again and its imports take twice as long (0.27 instead of 0.13 s here).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PHASES = ("start", "import", "scene", "device", "build", "bvh", "pilot", "pass", "outputs", "other", "exit")
DEFAULT_SETS = [("scenes/smallppm.toml", "--resolution 512x384"), ("scenes/office.toml", "--no-image")]
VARIANTS = ("cold", "warm", "no-cache")


# --- the child: one instrumented render ------------------------------------------------------------
class Timers:
    """Exclusive wall time per phase: a nested phase's time is not charged to the one around it."""

    def __init__(self):
        self.acc = dict.fromkeys(PHASES, 0.0)
        self.stack: list[list] = []          # [phase, start, time of nested phases]
        self.builds: list[dict] = []

    def wrap(self, phase, fn, describe=None):
        def wrapped(*a, **kw):
            info = describe(*a, **kw) if describe is not None else None
            t0 = time.perf_counter()
            self.stack.append([phase, t0, 0.0])
            try:
                return fn(*a, **kw)
            finally:
                _, t0, nested = self.stack.pop()
                dt = time.perf_counter() - t0
                self.acc[phase] += dt - nested
                if self.stack:
                    self.stack[-1][2] += dt
                if info is not None:
                    self.builds.append({**info, "seconds": dt - nested})
        return wrapped


def child(argv: list[str]) -> None:
    t_start = time.time()
    out_path = argv[0]
    T = Timers()
    t0 = time.perf_counter()
    import ppm_cl.cli as cli
    import ppm_cl.run as run_module  # (cmd_render imports it)
    T.acc["import"] = time.perf_counter() - t0
    assert run_module.render is not None
    import importlib
    device, render, run, buffers = (importlib.import_module(f"ppm_cl.{m}")   # (ppm_cl.render is also a function)
                                    for m in ("device", "render", "run", "scene.buffers"))

    prog = device.Device.program

    def describe(self, source, defines=None):
        key = (str(device._source_path(source)), tuple(sorted((defines or {}).items())))
        return {"source": Path(str(source)).name, "defines": len(defines or {}), "new": key not in self._programs}
    device.Device.program = T.wrap("build", prog, describe)
    render.load_scene = T.wrap("scene", render.load_scene)
    render.open_devices = T.wrap("device", render.open_devices)
    buffers.build_bvh = T.wrap("bvh", buffers.build_bvh)
    render.Renderer.default_radius = T.wrap("pilot", render.Renderer.default_radius)
    render.Renderer.step = T.wrap("pass", render.Renderer.step)
    run.write_outputs = T.wrap("outputs", run.write_outputs)
    t1 = time.perf_counter()
    rc = cli.main(argv[1:])
    total = time.perf_counter() - t1
    T.acc["other"] = total - sum(T.acc[p] for p in PHASES if p not in ("import", "start", "exit"))
    builds = [b for b in T.builds if b["new"]]
    Path(out_path).write_text(json.dumps({"rc": rc, "t_start": t_start, "t_end": time.time(), "phases": T.acc,
                                          "builds": builds}))
    if hasattr(cli, "exit_now"):             # the command's own exit (python -m ppm_cl.cli, ppm-cl)
        cli.exit_now(rc)


# --- the parent: fresh processes, variants interleaved ---------------------------------------------
def run_once(scene: str, args: str, env: dict, tmp: Path, passes: int = 1) -> dict:
    import resource
    rec = tmp / "child.json"
    rec.unlink(missing_ok=True)
    cmd = [sys.executable, __file__, "--child", str(rec), "render", scene, "-o", str(tmp / "out"),
           *(["--passes", str(passes)] if passes else []), "-q", *args.split()]
    u0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.time()
    p = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    t1 = time.time()
    u1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0 or not rec.is_file():
        raise SystemExit(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")
    r = json.loads(rec.read_text())
    r["phases"]["start"] = r["t_start"] - t0
    r["phases"]["exit"] = t1 - r["t_end"]
    r["wall"] = t1 - t0
    r["cpu"] = (u1.ru_utime - u0.ru_utime) + (u1.ru_stime - u0.ru_stime)
    return r


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        return child(sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", action="append", help="scene .toml (repeatable; default smallppm and office)")
    ap.add_argument("--args", action="append", help="extra render flags, one string per --scene")
    ap.add_argument("--repeat", type=int, default=3, help="runs per variant (default 3)")
    ap.add_argument("--passes", type=int, default=1, help="passes per render (default 1; 0: none given, the stop "
                                                            "comes from --args, e.g. --args '--max-time 2')")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"subset of {','.join(VARIANTS)}")
    ap.add_argument("--baseline", metavar="TREE", help="also run this source tree of ppm-cl (variant 'baseline')")
    ap.add_argument("--json", help="write every run's record here")
    a = ap.parse_args()
    sets = DEFAULT_SETS if not a.scene else list(zip(a.scene, (a.args or []) + [""] * len(a.scene)))
    variants = [v for v in a.variants.split(",") if v]
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"--variants: {v!r} is not one of {VARIANTS}")
    if a.baseline:
        if not (Path(a.baseline) / "ppm_cl" / "__init__.py").is_file():
            ap.error(f"--baseline {a.baseline}: no ppm_cl/ there")
        variants = ["baseline", *variants]
    env0 = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    for k in ("PPM_CL_NO_CACHE", "PPM_CL_CACHE_DIR", "POCL_CACHE_DIR", "POCL_KERNEL_CACHE"):
        env0.pop(k, None)
    import compileall
    for tree in (ROOT, *([Path(a.baseline)] if a.baseline else [])):
        compileall.compile_dir(str(Path(tree) / "ppm_cl"), quiet=1)
    records = []
    with tempfile.TemporaryDirectory(prefix="ppm-bench-startup-") as td:
        tmp = Path(td)
        for scene, args in sets:
            warm_dirs = {"PPM_CL_CACHE_DIR": str(tmp / "warm-ppm"), "POCL_CACHE_DIR": str(tmp / "warm-pocl")}
            run_once(scene, args, {**env0, **warm_dirs}, tmp, a.passes)          # fill the warm caches
            base_env = None
            if a.baseline:
                base_env = {**env0, "PYTHONPATH": str(Path(a.baseline).resolve()),
                            "POCL_CACHE_DIR": str(tmp / "base-pocl"), "PPM_CL_CACHE_DIR": str(tmp / "base-ppm")}
                run_once(scene, args, base_env, tmp, a.passes)
            runs = {v: [] for v in variants}
            for i in range(a.repeat):
                for v in variants:
                    if v == "cold":
                        cold = tmp / f"cold-{i}"
                        env = {**env0, "PPM_CL_CACHE_DIR": str(cold / "ppm"), "POCL_CACHE_DIR": str(cold / "pocl")}
                    elif v == "warm":
                        env = {**env0, **warm_dirs}
                    elif v == "baseline":
                        env = base_env
                    else:
                        env = {**env0, "POCL_CACHE_DIR": warm_dirs["POCL_CACHE_DIR"], "PPM_CL_NO_CACHE": "1"}
                    r = run_once(scene, args, env, tmp, a.passes)
                    runs[v].append(r)
                    records.append({"scene": scene, "args": args, "variant": v, **r})
                    if v == "cold":
                        shutil.rmtree(tmp / f"cold-{i}", ignore_errors=True)
            stop = f" --passes {a.passes}" if a.passes else ""
            print(f"\n{scene} {args}{stop}   (wall s, median of {a.repeat}; phases of the median run)")
            print("| variant | wall (all runs) | CPU | " + " | ".join(PHASES) + " |")
            print("|---|---|---|" + "---|" * len(PHASES))
            for v in variants:
                rs = sorted(runs[v], key=lambda r: r["wall"])
                med = rs[len(rs) // 2]
                walls = ", ".join(f"{r['wall']:.2f}" for r in runs[v])
                print(f"| {v} | **{med['wall']:.2f}** ({walls}) | {med['cpu']:.2f} | "
                      + " | ".join(f"{med['phases'][p]:.2f}" for p in PHASES) + " |")
            for v in variants:
                rs = sorted(runs[v], key=lambda r: r["wall"])
                med = rs[len(rs) // 2]
                bl = ", ".join(f"{b['source']}{'+' + str(b['defines']) + 'D' if b['defines'] else ''} {b['seconds']:.2f}"
                               for b in med["builds"])
                print(f"  {v} builds: {bl}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(records, indent=1))


if __name__ == "__main__":
    main()
