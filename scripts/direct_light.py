#!/usr/bin/env python3
"""Direct light by shadow rays (``direct_light = "rays"``) against photons (the default): cost and accuracy.

    python scripts/direct_light.py --stages      # per-pass stage times at 512x384, 200k photons (~1 min)
    python scripts/direct_light.py --accuracy    # smallppm 512x384 against pbrt-v4 at 5, 10, 20 s (~3 min)
    python scripts/direct_light.py --coverage    # closed forms: the 90 % bound's coverage (~3 min)
    python scripts/direct_light.py --area        # cornell-diffuse: photons, rays with 1 and 4 area samples (~2 min)
    python scripts/direct_light.py --all         # all four; --json OUT.json keeps the numbers

Every comparison runs its renderers side by side in one process, one pass of each in turn, so
that load from other work on a shared machine falls on all of them alike; "seconds" are each
renderer's own ``Renderer.elapsed`` (the passes' wall time: eye, direct, photons, grids,
gather, statistics, estimate), without the pilot passes that choose the initial radius.

* ``--stages``: smallppm (a point light) and cornell-diffuse (an area light, 1 sample per
  hitpoint) at 512x384, 200k photons a pass: the medians over ``--passes`` timed passes (after two untimed ones) of each
  stage in ms (``stage_seconds`` of the log records: eye, direct = hitpoint read-back + host light
  math + shadow rays, photons, grid, gather, host statistics; other = the rest of the pass), the
  pass, and the photons stored per pass.
* ``--accuracy``: smallppm at 512x384, 200k photons a pass, against pbrt-v4 SPPM's 1024 x 200k
  render (``--pbrt``; default ``../shared/bench/smallppm_pbrt4_sppm_1024x200k.exr`` beside the
  checkout; its own RMSE is ~0.008 and it is spectral, so its channels differ from an RGB
  renderer's by a few per cent: luminance is the fairer comparison). At the first pass of each
  renderer past each time in ``--times``: RMSE over R, G, B of all pixels (pbrt-v4-curve.json's
  metric), RMSE of the luminance, and the share of the covered pixels whose luminance error is
  within their 90 % bound (the reference's own error counts as error here).
* ``--coverage``: point-plane and sphere-point at 128x128 (docs/error-framework.md's table),
  fail-caustic at 64x64, 100k photons, seed 1: the 90 % bound's coverage (also over the unflagged
  pixels, and the centred interval's; mean bound / mean error) against the closed forms' pixel
  averages after 16 and 64 passes. With rays point-plane stores no photon: its image is the
  jittered direct term and its bound the zero-photon Poisson limit on the (absent) photon part;
  sphere-point's photon part is its indirect light, fail-caustic's the caustic.
* ``--area``: cornell-diffuse at 64x48, 50k photons, against the shipped Mitsuba reference
  (scenes/ref, 16384 spp, its standard error per pixel), pixels that see the lamp left out:
  RMSE of the luminance at equal time for photons and for rays with ``direct_area_samples`` 1
  and 4, and the 90 % bound's coverage at the end.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ppm_cl.estimate import estimate  # noqa: E402
from ppm_cl.render import Renderer  # noqa: E402

LUMA = np.array([0.2126, 0.7152, 0.0722])
PBRT = ROOT.parent / "shared" / "bench" / "smallppm_pbrt4_sppm_1024x200k.exr"
SMALLPPM = ROOT / "scenes" / "smallppm.toml"
STAGES = ("eye", "direct", "photons", "grid", "gather", "host", "other")


def interleaved(renderers: dict, until, after=None) -> None:
    """Step every renderer in turn (one pass each) while ``until(name, renderer)`` is true for
    any; ``after(name, renderer)`` after each of its passes (outside its elapsed time)."""
    live = dict(renderers)
    while live:
        for name in list(live):
            r = live[name]
            if not until(name, r):
                del live[name]
                continue
            r.step()
            if after is not None:
                after(name, r)


def stages(a) -> dict:
    return {name: stages_of(a, name) for name in a.stage_scenes}


def stages_of(a, name: str) -> dict:
    rs = {m: Renderer(ROOT / "scenes" / f"{name}.toml", resolution=(512, 384), photons_per_pass=a.photons,
                      direct_light=m, seed=2) for m in ("photons", "rays")}
    rows = {m: [] for m in rs}
    prev = {}

    def after(m, r):
        rec = r.log[-1]
        st = rec["stage_seconds"]
        p = prev.get(m, {"stored": 0, "time": 0.0})
        d = {s: 1e3 * (st[s] - p.get(s, 0.0)) for s in STAGES[:5]}
        d["host"] = 1e3 * st["host"]
        d["pass"] = 1e3 * (rec["time"] - p["time"])
        d["other"] = d["pass"] - sum(d[s] for s in STAGES[:6])
        d["stored"] = rec["stored_photons"] - p["stored"]
        prev[m] = {**st, "stored": rec["stored_photons"], "time": rec["time"]}
        if r.state.passes > 2:
            rows[m].append(d)
    interleaved(rs, lambda m, r: r.state.passes < a.passes + 2, after)
    out = {m: {k: float(np.median([x[k] for x in v])) for k in v[0]} for m, v in rows.items()}
    print(f"\n{name} 512x384, {a.photons} photons a pass, medians of {a.passes} interleaved passes (ms)")
    print("| direct_light | pass | " + " | ".join(STAGES) + " | stored photons per pass |")
    print("|---|" + "---|" * (len(STAGES) + 2))
    for m, v in out.items():
        print(f"| {m} | {v['pass']:.0f} | " + " | ".join(f"{v[s]:.1f}" for s in STAGES) + f" | {v['stored']:.0f} |")
    return out


def load_pbrt(path: Path) -> np.ndarray:
    from ppm_cl.film import read_exr
    layers, _ = read_exr(path)
    return layers["rgb"].astype(np.float64).reshape(-1, 3)


def accuracy(a) -> list:
    ref = load_pbrt(a.pbrt)
    ref_y = ref @ LUMA
    times = sorted(a.times)
    rs = {m: Renderer(SMALLPPM, resolution=(512, 384), photons_per_pass=a.photons, direct_light=m, seed=a.seed)
          for m in ("photons", "rays")}
    todo = {m: list(times) for m in rs}
    rows = []

    def after(m, r):
        while todo[m] and r.elapsed >= todo[m][0]:
            rows.append(row(m, r, todo[m].pop(0)))

    def row(m, r, T):
        est = estimate(r.progressive, r.radiance_kernel.k2, 0.9, r.options.samples, r.photon_bound)
        rgb = est.radiance[:, :3]
        cov = est.covered
        err = np.abs(est.radiance[:, 3] - ref_y)
        out = {"mode": m, "T": T, "seconds": r.elapsed, "passes": r.state.passes,
               "rmse_rgb": float(np.sqrt(np.mean((rgb - ref) ** 2))),
               "rmse_y": float(np.sqrt(np.mean((est.radiance[:, 3] - ref_y) ** 2))),
               "coverage90": float(np.mean((err <= est.bound[:, 3])[cov])),
               "flagged": float(est.flagged()[cov].mean()), "mean_bound": float(est.bound[cov, 3].mean())}
        print(f"  {m:8s} {r.elapsed:6.1f} s  {r.state.passes:3d} passes  RMSE rgb {out['rmse_rgb']:.5f}  "
              f"Y {out['rmse_y']:.5f}  90 % coverage {out['coverage90']:.3f}", flush=True)
        return out
    interleaved(rs, lambda m, r: bool(todo[m]), after)
    rows.sort(key=lambda x: (x["T"], x["mode"]))
    print(f"\nsmallppm 512x384, {a.photons} photons a pass, seed {a.seed}, against {a.pbrt.name}")
    print("| direct_light | target s | wall s | passes | RMSE RGB | RMSE luminance | 90 % coverage | flagged |")
    print("|---|---|---|---|---|---|---|---|")
    for x in rows:
        print(f"| {x['mode']} | {x['T']:g} | {x['seconds']:.1f} | {x['passes']} | {x['rmse_rgb']:.5f} | "
              f"{x['rmse_y']:.5f} | {x['coverage90']:.3f} | {x['flagged']:.3f} |")
    return rows


def coverage(a) -> list:
    from ppm_cl.scene.format import load_scene
    from ppm_cl.validation import closed_form as cf
    marks, rows = (16, 64), []
    for name, res in (("point-plane", (128, 128)), ("sphere-point", (128, 128)), ("fail-caustic", (64, 64))):
        path = ROOT / "scenes" / f"{name}.toml"
        L = cf.reference_luminance(load_scene(path), *res, "sppm")
        rs = {m: Renderer(path, resolution=res, photons_per_pass=100_000, direct_light=m, seed=1)
              for m in ("photons", "rays")}
        stored0 = {m: r.group.stored for m, r in rs.items()}       # the pilot passes'

        def after(m, r):
            if r.state.passes in marks:
                est = estimate(r.progressive, r.radiance_kernel.k2, 0.9, r.options.samples, r.photon_bound)
                cov = est.covered
                d = est.radiance[cov, 3] - L[cov]
                fl = est.flagged()[cov]
                rows.append({"scene": name, "res": res, "mode": m, "passes": r.state.passes, "seconds": r.elapsed,
                             "coverage90": float(np.mean(np.abs(d) <= est.bound[cov, 3])),
                             "unflagged90": float(np.mean((np.abs(d) <= est.bound[cov, 3])[~fl])),
                             "centred90": float(np.mean(np.abs(d - est.bias[cov, 3]) <= est.noise[cov, 3])),
                             "ratio": float(est.bound[cov, 3].mean() / np.abs(d).mean()), "flagged": float(fl.mean()),
                             "rmse": float(np.sqrt(np.mean(d ** 2))),
                             "stored": (r.group.stored - stored0[m]) / r.state.passes})
        interleaved(rs, lambda m, r: r.state.passes < marks[-1], after)
    rows.sort(key=lambda x: (x["scene"], x["passes"], x["mode"]))
    print("\n100k photons a pass, seed 1, against the closed forms (pixel averages)")
    print("| scene | direct_light | passes | wall s | RMSE | 90 % coverage | unflagged | centred 90 % | flagged "
          "| mean bound / mean error | stored photons per pass |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for x in rows:
        print(f"| {x['scene']} {x['res'][0]}x{x['res'][1]} | {x['mode']} | {x['passes']} | {x['seconds']:.1f} | "
              f"{x['rmse']:.5f} | {x['coverage90']:.3f} | {x['unflagged90']:.3f} | {x['centred90']:.3f} | "
              f"{x['flagged']:.3f} | {x['ratio']:.2f} | {x['stored']:.0f} |")
    return rows


def area(a) -> list:
    from ppm_cl.validation import references
    sc, res = ROOT / "scenes" / "cornell-diffuse.toml", (64, 48)
    L, se, _ = references.load_reference(references.shipped_reference(sc, res), sc, res)
    variants = {"photons": {"direct_light": "photons"}, "rays, 1 sample": {"direct_light": "rays"},
                "rays, 4 samples": {"direct_light": "rays", "direct_area_samples": 4}}
    rs = {k: Renderer(sc, resolution=res, photons_per_pass=50_000, seed=3, **kw) for k, kw in variants.items()}
    curves = {k: ([], []) for k in rs}

    def after(k, r):
        st = r.state
        keep = (st.n_valid > 0) & (L < 5 * L[st.n_valid > 0].mean())      # not the lamp's own pixels
        Y = r.progressive.radiance()[:, 3]
        curves[k][0].append(r.elapsed)
        curves[k][1].append(float(np.sqrt(np.mean((Y - L)[keep] ** 2))))
    interleaved(rs, lambda k, r: r.state.passes < a.area_passes, after)
    T = min(c[0][-1] for c in curves.values())
    rows = []
    for k, r in rs.items():
        t, e = np.log(curves[k][0]), np.log(curves[k][1])
        est = estimate(r.progressive, r.radiance_kernel.k2, 0.9, r.options.samples, r.photon_bound)
        keep = est.covered & (L < 5 * L[est.covered].mean())
        z = 1.6449 * se                        # the reference's own 90 % noise, added in quadrature
        cov = np.abs(est.radiance[:, 3] - L) <= np.sqrt(est.bound[:, 3] ** 2 + z ** 2)
        rows.append({"variant": k, "T": T, "rmse_at_T": float(np.exp(np.interp(np.log(T), t, e))),
                     "passes": r.state.passes, "seconds": r.elapsed, "rmse_end": curves[k][1][-1],
                     "coverage90": float(np.mean(cov[keep]))})
    print(f"\ncornell-diffuse 64x48, 50k photons a pass, seed 3, {a.area_passes} passes each, against the "
          f"shipped Mitsuba reference (lamp pixels left out)")
    print("| variant | RMSE at %.1f s | passes | wall s | RMSE at the end | 90 %% coverage |" % T)
    print("|---|---|---|---|---|---|")
    for x in rows:
        print(f"| {x['variant']} | {x['rmse_at_T']:.5f} | {x['passes']} | {x['seconds']:.1f} | "
              f"{x['rmse_end']:.5f} | {x['coverage90']:.3f} |")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stages", action="store_true")
    ap.add_argument("--accuracy", action="store_true")
    ap.add_argument("--coverage", action="store_true")
    ap.add_argument("--area", action="store_true")
    ap.add_argument("--all", action="store_true")
    ap.add_argument("--photons", type=int, default=200_000)
    ap.add_argument("--passes", type=int, default=12, help="timed passes of --stages")
    ap.add_argument("--stage-scenes", nargs="+", default=["smallppm", "cornell-diffuse"],
                    help="scenes/NAME.toml of --stages (smallppm: a point light; cornell-diffuse: an area light)")
    ap.add_argument("--times", type=float, nargs="+", default=[5.0, 10.0, 20.0])
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--area-passes", type=int, default=64)
    ap.add_argument("--pbrt", type=Path, default=PBRT)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    out = {}
    if a.stages or a.all:
        out["stages"] = stages(a)
    if a.accuracy or a.all:
        if not a.pbrt.is_file():
            print(f"no pbrt reference at {a.pbrt} (--pbrt): --accuracy skipped")
        else:
            out["accuracy"] = accuracy(a)
    if a.coverage or a.all:
        out["coverage"] = coverage(a)
    if a.area or a.all:
        out["area"] = area(a)
    if not out:
        ap.error("choose --stages, --accuracy, --coverage, --area or --all")
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
