"""pbrt-v4 SPPM error-against-time curves (issue 15): run pbrt, measure its images, load the curves.

    python scripts/pbrt_curve.py ladder PBRT scenes/pbrt/cornell-caustics.pbrt REF.exr OUT.json \\
        --iterations 8 16 32 64 --photons 200000 --seed 2 --nthreads 2
    python scripts/pbrt_curve.py metrics IMAGE.exr REF.exr

* :func:`load_curve`: the ``runs`` of a curve JSON (``scenes/pbrt/*-curve.json``).
* :func:`run_pbrt`: one pbrt SPPM render with the iteration count, photons per iteration, seed and
  output file substituted; returns the wall seconds of the whole pbrt process.
* :func:`metrics`: RGB RMSE, luminance RMSE and relative MSE of an image against a reference, by
  the definitions in :data:`METRIC_DEFINITIONS` (the text the curve JSONs carry).

Needs numpy, OpenImageIO (ppm-cl's EXR library) and ppm_cl.constants (the luminance weights).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ppm_cl.constants import LUMINANCE_WEIGHTS  # noqa: E402  (Rec. 709, the renderer's own)
RELMSE_EPSILON = 0.01                           # added to ref^2 in the relative MSE's denominator

METRIC_DEFINITIONS = (
    "x: the image, r: the reference, both linear RGB, all pixels. "
    "rmse = sqrt(mean over pixels and the R, G, B channels of (x - r)^2). "
    "rmse_luminance = sqrt(mean over pixels of (Y(x) - Y(r))^2), Y = 0.2126 R + 0.7152 G + 0.0722 B. "
    "relmse = mean over pixels of (Y(x) - Y(r))^2 / (Y(r)^2 + 0.01) (luminance). "
    "seconds: wall time of the whole pbrt process (parse, build, render, write).")


def luminance(img: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance of an (..., 3) RGB array."""
    return np.asarray(img, dtype=np.float64)[..., :3] @ np.array(LUMINANCE_WEIGHTS)


def metrics(img: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """``rmse``, ``rmse_luminance`` and ``relmse`` of ``img`` against ``ref`` ((H, W, 3) arrays)."""
    x = np.asarray(img, dtype=np.float64)[..., :3]
    r = np.asarray(ref, dtype=np.float64)[..., :3]
    if x.shape != r.shape:
        raise ValueError(f"image {x.shape} and reference {r.shape} differ in size")
    dy = luminance(x) - luminance(r)
    return {"rmse": float(np.sqrt(np.mean((x - r) ** 2))),
            "rmse_luminance": float(np.sqrt(np.mean(dy ** 2))),
            "relmse": float(np.mean(dy ** 2 / (luminance(r) ** 2 + RELMSE_EPSILON)))}


def read_rgb(path: os.PathLike | str) -> np.ndarray:
    """The first three channels (R, G, B) of an EXR file as an (H, W, 3) float64 array."""
    import OpenImageIO as oiio
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OSError(f"{path}: cannot open: {oiio.geterror()}")
    try:
        spec = inp.spec()
        names = [spec.channelnames[k] for k in range(spec.nchannels)]
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
    finally:
        inp.close()
    idx = [names.index(c) for c in "RGB"] if all(c in names for c in "RGB") else [0, 1, 2]
    return np.asarray(pixels, dtype=np.float64).reshape(spec.height, spec.width, -1)[..., idx]


def load_curve(path: os.PathLike | str) -> list[dict]:
    """The ``runs`` of a curve JSON, each a dict (iterations, photons, seconds, rmse, ...)."""
    with open(path) as f:
        data = json.load(f)
    return list(data["runs"])


def _set_int(text: str, name: str, value: int, directive: str) -> str:
    """Set ``"integer NAME" [ value ]`` in ``text``; add it after ``directive`` when absent."""
    pat = re.compile(r'("integer\s+' + name + r'"\s*\[\s*)[-+]?\d+(\s*\])')
    if len(pat.findall(text)) > 1:
        raise ValueError(f'"integer {name}" appears more than once; cannot tell which to set')
    new, n = pat.subn(lambda m: f"{m.group(1)}{int(value)}{m.group(2)}", text)
    if n == 1:
        return new
    d = re.compile(directive)
    if not d.search(text):
        raise ValueError(f"no {directive!r} to add \"integer {name}\" to")
    return d.sub(lambda m: f'{m.group(0)} "integer {name}" [ {int(value)} ]', text, count=1)


def rewrite_scene(text: str, iterations: int, photons: int, seed: int) -> str:
    """The .pbrt ``text`` with SPPM's iterations (the sampler's pixelsamples), photons per
    iteration and seed set to these values."""
    text = _set_int(text, "pixelsamples", iterations, r'Sampler\s+"\w+"')
    text = _set_int(text, "photonsperiteration", photons, r'Integrator\s+"sppm"')
    return _set_int(text, "seed", seed, r'Integrator\s+"sppm"')


def dump_curve(data: dict) -> str:
    """A curve as JSON text, one line per field and per run (as the bench's pbrt-v4-curve.json)."""
    head = [f" {json.dumps(k)}: {json.dumps(v)}" for k, v in data.items() if k != "runs"]
    runs = ",\n".join("  " + json.dumps(r) for r in data["runs"])
    return "{\n" + ",\n".join(head) + ',\n "runs": [\n' + runs + "\n ]}\n"


def run_pbrt_timed(pbrt_bin: os.PathLike | str, scene_pbrt: os.PathLike | str, iterations: int,
                   photons: int, seed: int, out_exr: os.PathLike | str, nthreads: int = 2) -> dict:
    """:func:`run_pbrt`, returning ``{"seconds": wall, "cpu_seconds": user + system}`` of the pbrt
    process (CPU time is the steadier figure on a shared machine)."""
    text = rewrite_scene(Path(scene_pbrt).read_text(), iterations, photons, seed)
    out_exr = Path(out_exr).resolve()
    with tempfile.TemporaryDirectory(prefix="pbrt_curve_") as tmp:
        scene = Path(tmp) / Path(scene_pbrt).name
        scene.write_text(text)
        cmd = [str(pbrt_bin), "--nthreads", str(int(nthreads)), "--seed", str(int(seed)),
               "--outfile", str(out_exr), "--quiet", str(scene)]
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        seconds = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout[-4000:]}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return {"seconds": seconds, "cpu_seconds": cpu}


def run_pbrt(pbrt_bin: os.PathLike | str, scene_pbrt: os.PathLike | str, iterations: int, photons: int,
             seed: int, out_exr: os.PathLike | str, nthreads: int = 2) -> float:
    """Render ``scene_pbrt`` with pbrt-v4 SPPM: ``iterations`` iterations of ``photons`` photons,
    ``seed``, ``nthreads`` threads, into ``out_exr``. Returns the wall seconds of the pbrt process.

    pbrt-v4 takes SPPM's iteration count from the sampler's pixelsamples (``--spp`` overrides it),
    but photons per iteration and the integrator's seed (it scrambles the photons' Halton points)
    only from the file, and a seed in the file wins over ``--seed``. So this writes a temporary
    copy of the scene with the three values set, and passes ``--seed`` as well (the camera
    sampler's seed, which the shipped files leave to the command line) and ``--outfile``. The copy
    lies in a temporary folder: the scene must not load other files by relative path.
    """
    return run_pbrt_timed(pbrt_bin, scene_pbrt, iterations, photons, seed, out_exr, nthreads)["seconds"]


def ladder(pbrt_bin, scene_pbrt, ref_exr, iterations, photons, seed, nthreads, workdir) -> list[dict]:
    """One :func:`run_pbrt` per iteration count, with :func:`metrics` against ``ref_exr``."""
    ref = read_rgb(ref_exr)
    runs = []
    for it in iterations:
        out = Path(workdir) / f"{Path(scene_pbrt).stem}_{it}x{photons}_s{seed}.exr"
        t = run_pbrt_timed(pbrt_bin, scene_pbrt, it, photons, seed, out, nthreads)
        m = metrics(read_rgb(out), ref)
        runs.append({"iterations": it, "photons": it * photons, "seconds": round(t["seconds"], 1),
                     "cpu_seconds": round(t["cpu_seconds"], 1), "load_average": round(os.getloadavg()[0], 2),
                     **{k: float(f"{v:.5g}") for k, v in m.items()}})
        print(json.dumps(runs[-1]), flush=True)
    return runs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    lad = sub.add_parser("ladder", help="render an iteration ladder and write a curve JSON")
    lad.add_argument("pbrt")
    lad.add_argument("scene")
    lad.add_argument("reference")
    lad.add_argument("output", help="curve JSON to write")
    lad.add_argument("--iterations", type=int, nargs="+", default=[8, 16, 32, 64])
    lad.add_argument("--photons", type=int, default=200_000)
    lad.add_argument("--seed", type=int, default=2)
    lad.add_argument("--nthreads", type=int, default=2)
    lad.add_argument("--workdir", default=None, help="where the EXRs go (default: a temporary folder)")
    lad.add_argument("--header", default="{}", help="JSON object of extra top-level fields")
    met = sub.add_parser("metrics", help="print the metrics of an EXR against a reference EXR")
    met.add_argument("image")
    met.add_argument("reference")
    a = ap.parse_args(argv)
    if a.cmd == "metrics":
        print(json.dumps(metrics(read_rgb(a.image), read_rgb(a.reference))))
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        runs = ladder(a.pbrt, a.scene, a.reference, a.iterations, a.photons, a.seed, a.nthreads,
                      a.workdir or tmp)
    data = {**json.loads(a.header), "metric_definitions": METRIC_DEFINITIONS, "runs": runs}
    Path(a.output).write_text(dump_curve(data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
