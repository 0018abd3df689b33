#!/usr/bin/env python3
"""Render a Mitsuba 3 path-traced reference of a ppm-cl scene.

    python scripts/reference.py scenes/cornell-diffuse.toml -o out/ref/cornell-diffuse.exr --spp 16384

The scene goes through ``ppm_cl.validation.mitsuba.to_mitsuba`` (same camera, box pixel filter,
geometry, materials and lights; see that module for the mapping and the spot-light caveat) and is
rendered with Mitsuba's ``path`` integrator (unbounded depth, Russian roulette) as ``--seeds``
independent renders of ``spp / seeds`` samples each. The EXR (``ppm_cl.film.write_exr``) holds

* ``rgb``: the mean of the seeds (the reference),
* ``stderr`` (RGB) and ``stderr_Y`` (luminance): its per-pixel standard error, the sample standard
  deviation over the seeds divided by sqrt(seeds): the reference's own noise, to be added to the
  tested renderer's when comparing,

and its header/sidecar the spp, seeds, variant, Mitsuba version, render times and the scene file's
SHA-256 (``ppm_cl.validation.references.load_reference`` refuses the reference once the scene file
changes). The references the validation scripts use ship in ``scenes/ref/`` (see that module).

Variant: ``--variant auto`` (default) uses ``llvm_ad_rgb`` when a tiny test render works in a
child process (Dr.Jit's LLVM backend needs a recent libLLVM: with the system's LLVM 15 it aborts
with "LLVM ERROR: Cannot select ... fminimum"), else ``scalar_rgb``.
Needs the reference extra: ``pip install .[reference]``.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def parse_resolution(s: str):
    try:
        w, h = (int(x) for x in s.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"resolution {s!r}: write WxH, e.g. 64x48") from None
    return w, h


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("-o", "--output", type=Path, required=True, help="the EXR to write")
    ap.add_argument("--spp", type=int, default=4096, help="samples per pixel in all (default 4096)")
    ap.add_argument("--seeds", type=int, default=8, help="independent renders (>= 2; default 8)")
    ap.add_argument("--resolution", type=parse_resolution, default=None, help="WxH (default: the scene's)")
    ap.add_argument("--variant", default="auto", help="auto | scalar_rgb | llvm_ad_rgb | ... (default auto)")
    ap.add_argument("--max-depth", type=int, default=-1, help="path length cap (-1: unbounded, default)")
    a = ap.parse_args(argv)
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        print("reference.py: the reference extra is not installed: pip install .[reference]", file=sys.stderr)
        return 2
    import numpy as np

    from ppm_cl.constants import LUMINANCE_WEIGHTS
    from ppm_cl.film import write_exr, write_png
    from ppm_cl.scene.format import load_scene
    from ppm_cl.validation.mitsuba import render_reference, usable_variant
    from ppm_cl.validation.references import scene_sha256

    scene = load_scene(a.scene, resolution=a.resolution)
    variant = usable_variant(a.variant)
    print(f"{a.scene}: {scene.camera.width}x{scene.camera.height}, {a.spp} spp as {a.seeds} seeds, "
          f"variant {variant}", flush=True)
    t0 = time.perf_counter()
    ref = render_reference(scene, a.spp, a.seeds, variant, a.max_depth,
                           on_seed=lambda k, s: print(f"  seed {k + 1}/{a.seeds}: {s:.1f} s", flush=True))
    total = time.perf_counter() - t0
    meta = {"reference": "mitsuba", "scene": str(a.scene), "variant": ref["variant"],
            "mitsuba_version": ref["mitsuba_version"], "spp": ref["spp"], "seeds": ref["seeds"],
            "spp_per_seed": ref["spp_per_seed"], "max_depth": a.max_depth, "seconds_per_seed": ref["seconds"],
            "seconds": total, "resolution": [scene.camera.width, scene.camera.height],
            "scene_sha256": scene_sha256(a.scene)}
    a.output.parent.mkdir(parents=True, exist_ok=True)
    write_exr(a.output, {"rgb": ref["rgb"], "stderr": ref["stderr"], "stderr_Y": ref["stderr_Y"]}, meta)
    write_png(a.output.with_suffix(".png"), ref["rgb"].astype("float32"))
    Y = ref["rgb"] @ np.array(LUMINANCE_WEIGHTS)
    rel = ref["stderr_Y"] / max(Y.mean(), 1e-12)
    print(f"wrote {a.output} ({total:.1f} s): mean luminance {Y.mean():.5f}, standard error mean "
          f"{ref['stderr_Y'].mean():.2e} (median {100 * float(np.median(rel)):.2f} % of the mean)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
