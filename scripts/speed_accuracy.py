#!/usr/bin/env python3
"""Speed against accuracy: actual error against wall time, and termination at error thresholds.

    python scripts/speed_accuracy.py --quick           # ~5 min on 2 cores
    python scripts/speed_accuracy.py                   # longer runs (~25 min)
    python scripts/speed_accuracy.py --quick --docs    # also docs/img/speed-accuracy*.png

Scene: ``cornell-diffuse`` (64 x 48) against the Mitsuba reference of ``scripts/reference.py``
(``--ref``, default ``out/ref/cornell-diffuse.exr``), or ``--scene point-plane`` against its
closed form. Every ppm-cl run is ``--mode sppm`` with 50k photons per pass and ``photon_slots =
16`` (``--photon-slots``, explicit; 6 drops the light of paths with more than 6 diffuse photon
hits, 2 % of this scene's radiance, a bias no error estimate sees):

* ppm-cl with the error estimate: radius schedule pppm with the biweight, triweight and
  smoothstep kernels, and schedule ppm with biweight;
* plain box-kernel PPM without error estimation (``estimate_error=False, kernel='box'``), with
  the pppm and with the ppm schedule: the same photons and gathers minus the Laplacian gather and
  the statistics, so the time difference is what the estimate costs;
* Mitsuba 3 path tracing (``scalar_rgb``, the same scene through ``to_mitsuba``) at 1, 2, 4, ...
  spp, each a fresh render with a seed the reference did not use, timed without scene loading.

Per pass (and per spp) it records wall time, the RMSE and the mean relative error of the
luminance against the reference (relative to max(L, 1e-3 mean L)), and for ppm-cl the estimated
mean bound (90 %, absolute and relative) drawn over the actual error. These curves leave out the
pixels that see the lamp itself (reference > 5 x its mean: 1.2 % of the image): their radiance
(20) is 80x the image mean and a jittered pixel edge on it dominates any RMSE, identically for
every ppm-cl variant (same eye rays). The termination runs use all covered pixels, as the
renderer's own stopping rule does. The reference's own noise
puts a floor under the measured error of everything (its RMS standard error, drawn as a line).

Termination: ppm-cl (default options) rendered with ``error=T`` for relative thresholds
T = 0.5, 0.25, 0.125, 0.0625 (mean relative bound at 90 %; the seed's figure uses these numbers)
and absolute thresholds T x ``--abs-scale`` (default 0.2, i.e. 0.1 ... 0.0125 W/(m^2 sr): the
image's mean luminance is 0.26, so they are 38 % ... 4.8 % of it), capped at ``--max-passes``
(the mean bound falls like passes^(-1/3) with pppm, so each halving of the threshold costs 8x the
passes: the smallest thresholds may hit the cap); reported: passes, time, the actual mean error when it stopped, and its ratio to
the threshold. A calibrated 90 % bound is about 2x the mean absolute error (1.645 sigma against
0.80 sigma for Gaussian noise), so actual / threshold near 0.5 means the stop rule is honest,
near 1 or above that it stopped too early.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ppm_cl.validation import closed_form as analytic  # noqa: E402
from ppm_cl.render import Renderer  # noqa: E402
from ppm_cl.run import loop  # noqa: E402
from ppm_cl.scene.format import load_scene  # noqa: E402

RES = {"cornell-diffuse": (64, 48), "point-plane": (64, 64)}
METHODS = {
    "pppm biweight": {"radius_schedule": "pppm", "kernel": "biweight"},
    "pppm triweight": {"radius_schedule": "pppm", "kernel": "triweight"},
    "pppm smoothstep": {"radius_schedule": "pppm", "kernel": "smoothstep"},
    "ppm biweight": {"radius_schedule": "ppm", "kernel": "biweight"},
    "box pppm, no estimate": {"radius_schedule": "pppm", "kernel": "box", "estimate_error": False},
    "box ppm, no estimate": {"radius_schedule": "ppm", "kernel": "box", "estimate_error": False},
}
THRESHOLDS = (0.5, 0.25, 0.125, 0.0625)


def errors(Y, L, covered=None):
    if covered is not None:
        Y, L = Y[covered], L[covered]
    d = Y - L
    floor = 1e-3 * np.abs(L).mean()
    return float(np.sqrt(np.mean(d * d))), float(np.mean(np.abs(d) / np.maximum(np.abs(L), floor))), \
        float(np.mean(np.abs(d)))


def load_reference(scene_name, res, ref_path):
    if scene_name == "cornell-diffuse":
        from ppm_cl.film import read_exr
        if not ref_path.is_file():
            raise SystemExit(f"{ref_path} missing: python scripts/reference.py scenes/cornell-diffuse.toml "
                             f"-o {ref_path} --spp 16384 --seeds 16 (or --scene point-plane)")
        layers, meta = read_exr(ref_path, required=("rgb", "stderr_Y"))
        return analytic.luminance(layers["rgb"].astype(float)).ravel(), layers["stderr_Y"].astype(float).ravel()
    scene = load_scene(ROOT / "scenes" / f"{scene_name}.toml", resolution=res)
    return analytic.reference_luminance(scene, res[0], res[1], "sppm"), np.zeros(res[0] * res[1])


SLOTS = {"photon_slots": 16}


def run_ppm(scene_path, res, L, passes, photons, opts, seed=1, mask=None):
    r = Renderer(scene_path, passes=passes, photons_per_pass=photons, resolution=res, seed=seed, **SLOTS, **opts)
    rows = []
    for _ in range(passes):
        rec = r.step()
        Y = r.progressive.radiance()[:, 3]
        rmse, rel, mae = errors(Y, L, (r.state.n_valid > 0) & (True if mask is None else mask))
        row = {"passes": r.state.passes, "photons": r.state.emitted, "time": r.elapsed, "rmse": rmse,
               "relative": rel, "mae": mae}
        if "error" in rec:
            row["bound"] = rec["error"]["mean"]
            est = r.estimate()
            row["bound_relative"] = est.summary("bound", relative=True)["mean"]
        rows.append(row)
    return rows


def run_mitsuba(scene_path, res, L, max_spp, mask=None):
    import mitsuba as mi
    mi.set_variant("scalar_rgb")
    from ppm_cl.validation.mitsuba import to_mitsuba
    scene = load_scene(scene_path, resolution=res)
    rows = []
    spp = 1
    while spp <= max_spp:
        sc = mi.load_dict(to_mitsuba(scene, spp=spp, seed=10_000 + spp))
        t0 = time.perf_counter()
        img = np.array(mi.render(sc, spp=spp, seed=10_000 + spp), dtype=float)[..., :3]
        t = time.perf_counter() - t0
        rmse, rel, mae = errors(analytic.luminance(img).ravel(), L, mask)
        rows.append({"spp": spp, "time": t, "rmse": rmse, "relative": rel, "mae": mae})
        print(f"  mitsuba {spp:5d} spp: {t:6.2f} s  rmse {rmse:.4f}  rel {rel:.4f}", flush=True)
        spp *= 2
    return rows


def run_termination(scene_path, res, L, photons, max_passes, abs_scale):
    out = []
    for relative in (True, False):
        for T in THRESHOLDS:
            target = T if relative else T * abs_scale
            r = Renderer(scene_path, passes=max_passes, photons_per_pass=photons, resolution=res, seed=7,
                         error=target, relative=relative, **SLOTS)
            reason = loop(r)
            Y = r.progressive.radiance()[:, 3]
            rmse, rel, mae = errors(Y, L, r.state.n_valid > 0)
            actual = rel if relative else mae
            est = r.estimate()
            out.append({"relative": relative, "threshold": target, "stop": reason, "passes": r.state.passes,
                        "time": r.elapsed, "estimated": r.current_error(est), "actual": actual,
                        "actual_over_threshold": actual / target})
            print(f"  stop at {'relative' if relative else 'absolute'} {target:.4g}: {reason} after "
                  f"{r.state.passes} passes, {r.elapsed:.1f} s, actual mean error {actual:.4g} "
                  f"({actual / target:.2f} x threshold)", flush=True)
    return out


def save_png(fig, path, dpi=72):
    """Save and quantise to a 256-colour palette (charts stay well under 200 KB for docs/img)."""
    from PIL import Image
    fig.savefig(path, dpi=dpi)
    Image.open(path).convert("RGB").quantize(256, dither=Image.Dither.NONE).save(path, optimize=True)


def plot(data, path: Path, floor: float):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 4.2))
    cols = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (name, rows), c in zip(data["ppm"].items(), cols):
        t = [r["time"] for r in rows]
        ax[0].loglog(t, [r["rmse"] for r in rows], "-", color=c, label=name)
        ax[1].loglog(t, [r["relative"] for r in rows], "-", color=c, label=name)
        if "bound_relative" in rows[-1]:
            ax[1].loglog(t[1:], [r["bound_relative"] for r in rows[1:]], "--", color=c, lw=0.9)
    mt = data.get("mitsuba") or []
    if mt:
        ax[0].loglog([r["time"] for r in mt], [r["rmse"] for r in mt], "k-o", ms=3, label="Mitsuba path tracing")
        ax[1].loglog([r["time"] for r in mt], [r["relative"] for r in mt], "k-o", ms=3, label="Mitsuba path tracing")
    if floor > 0:
        ax[0].axhline(floor, color="gray", ls=":", lw=0.8, label="reference's own RMS noise")
    ax[0].set_title("RMSE (luminance) vs wall time", fontsize=9)
    ax[1].set_title("mean relative error (solid), ppm-cl's mean relative 90 % bound (dashed)", fontsize=8)
    for a in ax[:2]:
        a.set_xlabel("seconds")
    ax[0].legend(fontsize=7)
    term = data.get("termination") or []
    for relative, mk, lab in ((True, "o", "relative"), (False, "s", "absolute")):
        rs = [r for r in term if r["relative"] == relative]
        if rs:
            ax[2].loglog([r["threshold"] for r in rs], [r["actual"] for r in rs], mk, label=f"{lab}: actual at stop")
            ax[2].loglog([r["threshold"] for r in rs], [r["estimated"] for r in rs], mk, mfc="none",
                         label=f"{lab}: estimated at stop")
    if term:
        x = np.array([min(r["threshold"] for r in term) / 1.5, max(r["threshold"] for r in term) * 1.5])
        ax[2].loglog(x, x, "k-", lw=0.8, label="= threshold")
        ax[2].loglog(x, 0.5 * x, "k:", lw=0.8, label="threshold / 2")
        ax[2].set_xlabel("threshold (mean bound, 90 %)")
        ax[2].set_title("termination: mean error when rendering stopped", fontsize=9)
        ax[2].legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="actual error against time; termination at thresholds")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scene", default="cornell-diffuse", choices=sorted(RES))
    ap.add_argument("--ref", type=Path, default=ROOT / "out" / "ref" / "cornell-diffuse.exr")
    ap.add_argument("--photons", type=int, default=50_000)
    ap.add_argument("--passes", type=int, default=None, help="passes per ppm-cl run (default 256; quick 64)")
    ap.add_argument("--max-spp", type=int, default=None, help="Mitsuba up to this spp (default 2048; quick 256)")
    ap.add_argument("--max-passes", type=int, default=None, help="termination cap (default 2048; quick 512)")
    ap.add_argument("--abs-scale", type=float, default=0.2, help="absolute thresholds = 0.5..0.0625 x this")
    ap.add_argument("--no-mitsuba", action="store_true")
    ap.add_argument("--photon-slots", type=int, default=16)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "speed_accuracy")
    ap.add_argument("--docs", action="store_true", help="copy the chart to docs/img/")
    ap.add_argument("--from-json", type=Path, default=None, help="only redraw the chart from a saved .json")
    a = ap.parse_args(argv)
    if a.from_json:
        data = json.loads(a.from_json.read_text())
        png = a.from_json.with_suffix(".png")
        plot(data, png, data["reference_rms_stderr"])
        if a.docs:
            shutil.copy(png, ROOT / "docs" / "img" / f"speed-accuracy-{data['scene']}{'-quick' if a.quick else ''}.png")
        return 0
    SLOTS["photon_slots"] = a.photon_slots
    passes = a.passes or (64 if a.quick else 256)
    max_spp = a.max_spp or (256 if a.quick else 2048)
    max_passes = a.max_passes or (512 if a.quick else 2048)
    res = RES[a.scene]
    scene_path = ROOT / "scenes" / f"{a.scene}.toml"
    L, se = load_reference(a.scene, res, a.ref)
    mask = (L > 0) & (L <= 5.0 * L.mean())    # covered pixels, less those that see the lamp
    floor = float(np.sqrt(np.mean(se[mask] ** 2)))
    t0 = time.perf_counter()
    data = {"scene": a.scene, "resolution": res, "photons_per_pass": a.photons, "reference_rms_stderr": floor,
            "excluded_pixels": int((~mask).sum()),
            "ppm": {}, "mitsuba": [], "termination": []}
    for name, opts in METHODS.items():
        rows = run_ppm(scene_path, res, L, passes, a.photons, opts, mask=mask)
        data["ppm"][name] = rows
        last = rows[-1]
        print(f"{name:22s}: {passes} passes {last['time']:6.1f} s  rmse {last['rmse']:.4f}  rel {last['relative']:.4f}"
              + (f"  bound/mae {last['bound'] / last['mae']:.2f}" if "bound" in last else ""), flush=True)
    if not a.no_mitsuba:
        try:
            data["mitsuba"] = run_mitsuba(scene_path, res, L, max_spp, mask)
        except ImportError:
            print("mitsuba not installed: no path-tracing curve (pip install .[reference])")
    data["termination"] = run_termination(scene_path, res, L, a.photons, max_passes, a.abs_scale)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / f"{a.scene}.json").write_text(json.dumps(data))
    png = a.out / f"{a.scene}.png"
    plot(data, png, floor)
    # summary table: error at equal time
    print("\n| method | passes | seconds | RMSE | mean rel. error | time per pass (ms) |")
    print("|---|---|---|---|---|---|")
    for name, rows in data["ppm"].items():
        r = rows[-1]
        print(f"| {name} | {r['passes']} | {r['time']:.1f} | {r['rmse']:.4f} | {r['relative']:.4f} | "
              f"{1000 * r['time'] / r['passes']:.0f} |")
    for r in data["mitsuba"][-3:]:
        print(f"| Mitsuba path | {r['spp']} spp | {r['time']:.1f} | {r['rmse']:.4f} | {r['relative']:.4f} | |")
    print("\n| threshold | kind | stop | passes | seconds | estimated | actual | actual / threshold |")
    print("|---|---|---|---|---|---|---|---|")
    for r in data["termination"]:
        print(f"| {r['threshold']:.4g} | {'relative' if r['relative'] else 'absolute'} | {r['stop']} | {r['passes']} | "
              f"{r['time']:.1f} | {r['estimated']:.4g} | {r['actual']:.4g} | {r['actual_over_threshold']:.2f} |")
    if a.docs:
        img = ROOT / "docs" / "img"
        img.mkdir(parents=True, exist_ok=True)
        shutil.copy(png, img / f"speed-accuracy-{a.scene}{'-quick' if a.quick else ''}.png")
    print(f"\nwrote {a.out}/{a.scene}.json and .png in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
