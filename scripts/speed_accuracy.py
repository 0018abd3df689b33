#!/usr/bin/env python3
"""Speed against accuracy: actual error against wall time, and termination at error thresholds.

    python scripts/speed_accuracy.py --quick           # ~5 min on 2 cores
    python scripts/speed_accuracy.py                   # longer runs (~25 min)
    python scripts/speed_accuracy.py --quick --docs    # also docs/img/speed-accuracy*.png
    python scripts/speed_accuracy.py --termination --quick [--docs]   # both targets, every scene
    python scripts/speed_accuracy.py --adaptive --quick    # adaptive radius on/off: RMSE at equal time
    python scripts/speed_accuracy.py --adaptive --quick --scenes smallppm doorway headlamp office
    python scripts/speed_accuracy.py --adaptive --quick --scenes fail-shadow fail-stripes fail-tiny-light \
        sphere-point fail-big-ground luminaires corridor
    python scripts/speed_accuracy.py --guided --quick      # guided emission on/off: RMSE at equal time

Scene: ``cornell-diffuse`` (64 x 48) against the Mitsuba reference of ``scripts/reference.py``
(``--ref``; default the one shipped in ``scenes/ref/cornell-diffuse-64x48.exr``, 16384 spp, so no
run needs Mitsuba or waits for a reference; ``ppm_cl.validation.references``), or ``--scene
point-plane`` against its closed form. The Mitsuba *timing* curve needs the ``reference`` extra
and is left out, with a message, without it. Every ppm-cl run is ``--mode sppm`` with 50k photons per pass and ``photon_slots =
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

Termination (this scene, seed 7): ppm-cl rendered with ``error=T`` and each ``target``
(``mean-error``, the default: the upper confidence limit of the image's actual mean error;
``bound``: the mean of the 90 % bounds) for relative thresholds T = 0.5, 0.25, 0.125, 0.0625 and
absolute thresholds T x ``--abs-scale`` (default 0.2, i.e. 0.1 ... 0.0125 W/(m^2 sr): the image's
mean luminance is 0.26, so they are 38 % ... 4.8 % of it), capped at ``--max-passes`` (each
halving of the threshold costs 8x the passes: the smallest may hit the cap); reported: passes,
time, the actual mean error when it stopped, and its ratio to the threshold (mean-error target:
0.8-1.0 is what was asked; bound target: about 0.5, as a calibrated 90 % bound is about 2x the mean
absolute error, 1.645 sigma against 0.80 sigma for Gaussian noise).

``--termination`` runs the termination study instead: both targets on every scene with a
reference (closed forms; the shipped Mitsuba references of cornell-diffuse and cornell-caustics),
relative thresholds 0.5 ... 0.0625 and absolute ones the same fractions of each scene's mean
luminance, over ``--seeds`` seeds (quick: 3, cap 512 passes; ~6-11 min on 2 shared cores). One
render per (scene, seed) is replayed against every (threshold, target): the loop's stop rule is a
function of the log records alone, and a real ``loop`` run is checked to stop at the replay's pass
(both record every pass, ``record_spacing = 0``, so that they measure the rule itself; a default
render checks it on a schedule and stops at the first recorded pass at or after, less than 5 % of
the passes later: ``ppm_cl.termination.RecordSchedule``).
It prints, per scene and threshold, the passes, seconds and actual error / threshold at the stop
for both targets, the stop prediction's error after 10 % and 50 % of the passes
(``StopPredictor`` fed the records so far), the time saved, the rates the issue asks for, and the
estimator's own check at every pass; it writes ``OUT/termination.{json,md,png}`` (``--docs``:
``docs/img/termination-quick.png``).

``--adaptive`` compares the adaptive radius (``adaptive_radius``, issue 16 part 1) with the
default on ``ADAPT_SCENES``: per scene and seed (``--seeds`` from ``--first-seed``; default one)
one render without and one with it (same seed and photons), rendered in this process interleaved
on a CPU/2 clock (``ppm_cl.validation.interleave``, as ``scripts/defaults_sweep.py``: the render
whose clock is furthest behind runs the next pass, so load from other work falls on both alike;
the clock counts the process's CPU time over 2 in the render's own steps). The off render runs
``--passes`` passes; its clock then is T, the equal-time point, and the on render runs until its
clock reaches T and it has done as many passes. Reported: the RMSE of the luminance at CPU/2 time
T (log-log between passes) and at equal passes, and, at equal passes, the coverage of the 90 %
and 95 % bounds (``|L_i - L| <= |B| + E``) and of the centred intervals (``|L_i - B - L| <= E``)
over the covered pixels; with several seeds, per scene the mean, sd and range of both changes.
References: closed forms, the shipped Mitsuba EXRs (their own noise counted in neither), and for
``ring`` a non-adaptive render of ``--ref-passes`` passes (its own RMS 90 % bound is printed: it
is part of every number measured against it; one per scene, whatever the seeds). Pixels that see
emission directly (or through mirrors and glass) are left out of every number: their error is the
eye ray's, identical in both renders. Writes ``OUT/adaptive.{json,md,png}``. ``--scenes`` may also
name ``ADAPT_MORE_SCENES``, the rest of the issue's list, which the default run leaves out:
``smallppm`` at 128x96 against pbrt-v4's 512x384 render box-averaged 4x4 (``pbrt_reference``; the
shared bench folder beside the checkout; luminance, as pbrt is spectral; its own error is stated,
not measured), and ``doorway``, ``headlamp`` and ``office`` against long renders as ``ring``
(office: the image; its sensors' radii do not adapt, so the switch leaves them unchanged), and the
remaining shipped scenes with an image: ``fail-shadow``, ``fail-stripes``, ``fail-tiny-light`` and
``sphere-point`` against their closed forms (as ``DIRECT_SCENES``), ``fail-big-ground``,
``luminaires`` and ``corridor`` (its image) against long renders.

``--pixels`` and ``--edges`` do the same for the pixel samples (``pixel_sampling`` independent
against sobol, issue 15) and the edge rays (``edge_rays`` 0 against 4, issue 16 part 3) on
``ADAPT_SCENES``, but over every pixel, those that see emission included: the eye ray is what they
change. Write ``OUT/pixels.{json,md}``, ``OUT/edges.{json,md}``; ``--combined`` the adaptive radius
and the edge rays together against neither (``OUT/combined.{json,md}``).

``--guided`` does the same for guided emission (``guided_emission``, issue 16 part 2) on
``GUIDED_SCENES``, the shipped scenes with more than one light plus ``doorway`` (most of its light
lands where nothing looks); each reference is a long render without it (``--ref-passes``), and the
table gives the learnt light probabilities Q against the power shares. Three renders per scene: off,
the light shares only (``guided_emission``) and the direction bins on top (``guided_bins``, the
``--guided-bins`` cells per axis, default 8); the single-light caustics (``cornell-caustics``,
``fail-caustic``) and ``point-plane`` (where guiding should change nothing) are in ``GUIDED_SCENES``
too, their references the Mitsuba EXR and the closed forms. The table gives RMSE at equal passes
first, then at equal CPU/2 time (the three interleaved). Writes ``OUT/guided.{json,md}``.
``--guided-cost`` adds two renders, the light shares and the bins with the cost-aware rule
(``guided_cost``: sqrt(M / c), docs/error-framework.md "Emission cost"), all five interleaved, and a
second table comparing the old rule with the new one (``OUT/guided.md`` holds both).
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
    """(L, se) per pixel: the Mitsuba EXR (``--ref``, default the one shipped in scenes/ref/) or the
    closed form (se 0)."""
    if scene_name == "cornell-diffuse":
        from ppm_cl.validation import references
        path = ref_path or references.shipped_reference(ROOT / "scenes" / f"{scene_name}.toml", res)
        try:
            L, se, meta = references.load_reference(path, ROOT / "scenes" / f"{scene_name}.toml", res)
        except (FileNotFoundError, ValueError) as err:
            raise SystemExit(f"{err} (or --scene point-plane)") from None
        print(f"reference: {path} ({meta.get('spp')} spp, {meta.get('seeds')} seeds, Mitsuba "
              f"{meta.get('mitsuba_version')})", flush=True)
        return L, se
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
    for target_kind in ("mean-error", "bound"):
        for relative in (True, False):
            for T in THRESHOLDS:
                target = T if relative else T * abs_scale
                r = Renderer(scene_path, passes=max_passes, photons_per_pass=photons, resolution=res, seed=7,
                             error=target, relative=relative, target=target_kind, **SLOTS)
                reason = loop(r)
                Y = r.progressive.radiance()[:, 3]
                rmse, rel, mae = errors(Y, L, r.state.n_valid > 0)
                actual = rel if relative else mae
                rec = r.log[-1]
                estimated = rec["mean_error"]["upper"] if target_kind == "mean-error" else rec["error"]["mean"]
                out.append({"target": target_kind, "relative": relative, "threshold": target, "stop": reason,
                            "passes": r.state.passes, "time": r.elapsed, "estimated": estimated, "actual": actual,
                            "actual_over_threshold": actual / target})
                print(f"  {target_kind} target, {'relative' if relative else 'absolute'} {target:.4g}: {reason} after "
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
    for tk, col in (("mean-error", "tab:green"), ("bound", "tab:purple")):
        for relative, mk, lab in ((True, "o", "relative"), (False, "s", "absolute")):
            rs = [r for r in term if r["relative"] == relative and r.get("target", "bound") == tk]
            if rs:
                ax[2].loglog([r["threshold"] for r in rs], [r["actual"] for r in rs], mk, color=col,
                             label=f"{tk} target, {lab}: actual at stop")
    if term:
        x = np.array([min(r["threshold"] for r in term) / 1.5, max(r["threshold"] for r in term) * 1.5])
        ax[2].loglog(x, x, "k-", lw=0.8, label="= threshold")
        ax[2].loglog(x, 0.5 * x, "k:", lw=0.8, label="threshold / 2")
        ax[2].set_xlabel("threshold")
        ax[2].set_title("termination: mean error when rendering stopped", fontsize=9)
        ax[2].legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


# --- the termination study (--termination) -------------------------------------------------------
#: name: (resolution, render options besides the defaults); references: closed forms, or the
#: Mitsuba EXRs shipped in scenes/ref/ (ppm_cl.validation.references)
TERM_SCENES = {
    "point-plane": ((64, 64), {}),
    "sphere-point": ((48, 48), {"photon_slots": 16}),
    "cornell-diffuse": ((64, 48), {"photon_slots": 16}),
    "fail-caustic": ((64, 64), {}),
    "cornell-caustics": ((64, 48), {"photon_slots": 16}),
    "fail-shadow": ((64, 64), {}),
    "fail-tiny-light": ((64, 48), {}),
    "fail-stripes": ((64, 64), {}),
}
MITSUBA_SCENES = ("cornell-diffuse", "cornell-caustics")
TARGET_KINDS = ("bound", "mean-error")
KINDS = ("relative", "absolute")
PREDICT_AT = (0.1, 0.5)


def term_reference(name, res, ref_dir: Path | None):
    """(L, se) per pixel: the closed form (se 0), or the shipped (or ``ref_dir``) Mitsuba EXR."""
    from ppm_cl.validation import references
    scene_path = ROOT / "scenes" / f"{name}.toml"
    if name in MITSUBA_SCENES:
        path = (ref_dir / f"{name}-{res[0]}x{res[1]}.exr") if ref_dir else references.shipped_reference(ROOT / "scenes" / f"{name}.toml", res)
        L, se, _ = references.load_reference(path, scene_path, res)
        return L, se
    scene = load_scene(scene_path, resolution=res)
    return analytic.reference_luminance(scene, res[0], res[1], "sppm"), np.zeros(res[0] * res[1])


def _actual(Y, L, cov):
    """The actual mean absolute and mean relative luminance error over the covered pixels (relative to
    the reference, floored at 1e-3 of its mean as ErrorEstimate.per_pixel floors the estimate)."""
    d = np.abs(Y - L)[cov]
    Lc = np.abs(L[cov])
    return float(d.mean()), float((d / np.maximum(Lc, 1e-3 * Lc.mean())).mean())


def term_render(name, res, extra, L, seed, photons, cap, thresholds):
    """One render per (scene, seed), replayed against every (kind, threshold, target): the loop's
    stop rule (``ppm_cl.run.loop``: pass >= max(min_passes, 2), target value <= T and flagged share
    <= max_flagged) is a function of the log records alone, so the first pass where it holds is
    where a render with ``error=T`` would have stopped, at the time it would have taken (``elapsed``
    counts only the renderer's own work). The render goes on until every combination has stopped or
    the cap. Returns (per-pass rows, per-kind log records, {(kind, T, target): stop pass or None})."""
    from ppm_cl.outputs import blind_pixels
    from ppm_cl.termination import mean_error_estimate
    r = Renderer(ROOT / "scenes" / f"{name}.toml", passes=cap, photons_per_pass=photons, resolution=res,
                 seed=seed, record_spacing=0, **extra)      # every pass: the rule's own stop, no schedule
    o = r.options
    first = max(o.min_passes, 2)
    recs = {k: [] for k in KINDS}
    rows = []
    stops = {(k, T, t): None for k in KINDS for T in thresholds[k] for t in TARGET_KINDS}
    for j in range(1, cap + 1):
        rec = r.step()
        if "error" not in rec:
            continue
        est = r.estimate(luminance_only=True)
        a_abs, a_rel = _actual(est.radiance[:, -1], L, est.covered)
        flags = est.flagged()
        row = {"pass": j, "time": r.elapsed, "flagged": rec["flagged"], "actual": {"absolute": a_abs, "relative": a_rel}}
        for kind in KINDS:
            rel = kind == "relative"
            summ = lambda w: est.summary(w, "luminance", rel)  # noqa: E731
            me = mean_error_estimate(est, "luminance", rel, o.confidence, blind=blind_pixels(r), flagged=flags)
            kr = {"pass": j, "photons": rec["photons"], "time": rec["time"], "error": summ("bound"),
                  "bias": summ("bias"), "noise": summ("noise"), "mean_error": me.as_dict(), "flagged": rec["flagged"]}
            recs[kind].append(kr)
            row[kind] = {"bound": kr["error"]["mean"], "value": me.value, "upper": me.upper, "se": me.se}
        rows.append(row)
        if j >= first and rec["flagged"] <= o.max_flagged:
            for (kind, T, tgt), s in stops.items():
                v = row[kind]["bound" if tgt == "bound" else "upper"]
                if s is None and v <= T:
                    stops[(kind, T, tgt)] = j
        if all(s is not None for s in stops.values()):
            break
    return rows, recs, stops, o


def predict_stop(records, T, target, stop, frac, min_passes, confidence):
    """The StopPredictor's pass after ``frac`` of the passes to ``stop`` (None: no prediction)."""
    from ppm_cl.termination import StopPredictor
    k = max(1, int(round(frac * stop)))
    pred = StopPredictor(T, target=target, metric="mean", confidence=confidence).predict(
        [x for x in records if x["pass"] <= k])
    if not pred.ok:
        return {"at": k, "passes": None, "reason": pred.reason}
    p = max(pred.passes, min_passes)
    return {"at": k, "passes": p, "low": max(pred.passes_low, min_passes), "high": max(pred.passes_high, min_passes),
            "error": p / stop - 1.0, "inside": bool(max(pred.passes_low, min_passes) <= stop <= pred.passes_high)}


def run_termination_study(a):
    scenes = a.scenes or list(TERM_SCENES)
    seeds = range(a.first_seed, a.first_seed + (a.seeds or (3 if a.quick else 8)))
    cap = a.max_passes or (512 if a.quick else 2048)
    out, diag = [], []
    t_start = time.perf_counter()
    for name in scenes:
        res, extra = TERM_SCENES[name]
        try:
            L, se = term_reference(name, res, a.ref_dir)
        except (FileNotFoundError, ValueError) as err:
            print(f"{name}: skipped: {err}", flush=True)
            continue
        covered_mean = float(np.abs(L[L > 0]).mean())
        thresholds = {"relative": list(THRESHOLDS), "absolute": [t * covered_mean for t in THRESHOLDS]}
        for seed in seeds:
            t0 = time.perf_counter()
            rows, recs, stops, o = term_render(name, res, {**extra}, L, seed, a.photons, cap, thresholds)
            by_pass = {row["pass"]: row for row in rows}
            for (kind, T, tgt), s in stops.items():
                frac = THRESHOLDS[thresholds[kind].index(T)]
                res_row = {"scene": name, "seed": seed, "kind": kind, "threshold": T, "fraction": frac, "target": tgt,
                           "stop": "error" if s is not None else "cap", "passes": s or rows[-1]["pass"]}
                at = by_pass[res_row["passes"]]
                res_row.update(time=at["time"], actual=at["actual"][kind], flagged=at["flagged"],
                               estimated=at[kind]["bound" if tgt == "bound" else "upper"],
                               value=at[kind]["value"], se=at[kind]["se"])
                res_row["actual_over_threshold"] = res_row["actual"] / T
                # what held the stop: min_passes (the target was met at the first pass it could be),
                # flags (the target was met a pass before, the flagged share held it), else the target
                key = "bound" if tgt == "bound" else "upper"
                prev = by_pass.get((s or 0) - 1)
                res_row["limited_by"] = ("cap" if s is None else "min_passes" if s <= max(o.min_passes, 2)
                                         else "flags" if prev is not None and prev[kind][key] <= T else "target")
                res_row["min_passes_stop"] = res_row["limited_by"] == "min_passes"
                res_row["predictions"] = {str(f): predict_stop(recs[kind], T, tgt, s, f, max(o.min_passes, 2),
                                                               o.confidence) if s else None for f in PREDICT_AT}
                out.append(res_row)
            for row in rows:        # the estimator's own check, at every pass
                for kind in KINDS:
                    diag.append({"scene": name, "seed": seed, "pass": row["pass"], "kind": kind,
                                 "actual": row["actual"][kind], **row[kind], "flagged": row["flagged"]})
            print(f"{name:16s} seed {seed}: {rows[-1]['pass']} passes, {rows[-1]['time']:.1f} s rendering "
                  f"({time.perf_counter() - t0:.0f} s with the bookkeeping; total {time.perf_counter() - t_start:.0f} s)",
                  flush=True)
    return out, diag


def term_cross_check(photons):
    """The replay's stop pass equals a real ``loop`` with ``error=T, target=mean-error`` (point-plane)."""
    res, extra = TERM_SCENES["point-plane"]
    L, _ = term_reference("point-plane", res, None)
    T = 0.0625
    r = Renderer(ROOT / "scenes" / "point-plane.toml", photons_per_pass=photons, resolution=res, seed=1,
                 error=T, relative=True, target="mean-error", record_spacing=0, **extra)
    reason = loop(r)
    _, _, stops, _ = term_render("point-plane", res, extra, L, 1, photons, 512,
                                 {"relative": [T], "absolute": [1e9]})
    return reason, r.state.passes, stops[("relative", T, "mean-error")]


def _fmt_pred(p):
    if p is None:
        return "cap"
    if p["passes"] is None:
        return "none"
    return f"{100 * p['error']:+.0f} %"


def term_summary(out, diag) -> str:
    lines = []
    me = [r for r in out if r["target"] == "mean-error"]
    bd = [r for r in out if r["target"] == "bound"]
    lines.append("| scene | kind | T | bound: passes | s | actual / T | mean-error: passes | s | actual / T "
                 "| prediction @10 % | @50 % | time saved |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|---|")
    keys = []
    for r in me:
        k = (r["scene"], r["kind"], r["fraction"])
        if k not in keys:
            keys.append(k)

    def med(v):
        v = [x for x in v if x is not None]
        return float(np.median(v)) if v else float("nan")

    for k in keys:
        m = [r for r in me if (r["scene"], r["kind"], r["fraction"]) == k]
        b = [r for r in bd if (r["scene"], r["kind"], r["fraction"]) == k]
        T = m[0]["threshold"]
        cell = lambda rs: (f"{'>' if any(x['stop'] == 'cap' for x in rs) else ''}{med([x['passes'] for x in rs]):.0f}",  # noqa: E731
                           f"{med([x['time'] for x in rs]):.1f}",
                           " ".join(f"{x['actual_over_threshold']:.2f}" for x in rs))
        preds = [" ".join(_fmt_pred(x["predictions"][str(f)]) for x in m) for f in PREDICT_AT]
        saved = [1.0 - x["time"] / y["time"] for x, y in zip(m, b) if y["time"] > 0]
        capped = any(y["stop"] == "cap" for y in b)
        lines.append(f"| {k[0]} | {k[1][:3]} | {T:.3g} | " + " | ".join(cell(b)) + " | " + " | ".join(cell(m))
                     + f" | {preds[0]} | {preds[1]} | {'>=' if capped else ''}{100 * med(saved):.0f} % |")
    # the rates the issue asks for
    def rate(rs, f):
        return (sum(1 for r in rs if f(r)), len(rs))
    ok = lambda r: r["stop"] == "error"  # noqa: E731
    met = [r for r in me if ok(r)]
    binding = [r for r in met if r["limited_by"] == "target"]
    lines.append("")
    for lab, rs in (("all mean-error runs", me), ("stopped by the target (not the cap)", met),
                    ("... where the target held the stop (not min_passes, not the flags)", binding)):
        n_in, n = rate(rs, lambda r: 0.8 <= r["actual_over_threshold"] <= 1.0)
        n_hi, _ = rate(rs, lambda r: r["actual_over_threshold"] > 1.0)
        lines.append(f"- {lab}: {n} runs; actual / T in [0.8, 1.0]: {n_in} ({100 * n_in / max(n, 1):.0f} %), "
                     f"above 1: {n_hi} ({100 * n_hi / max(n, 1):.0f} %)")
    lim = {}
    for r in me:
        lim[r["limited_by"]] = lim.get(r["limited_by"], 0) + 1
    lines.append("- what held the mean-error runs' stop: " + ", ".join(f"{k} {v}" for k, v in sorted(lim.items())))
    for tgt, rs in (("mean-error", met), ("bound", [r for r in bd if ok(r)])):
        for f in PREDICT_AT:
            ps = [r["predictions"][str(f)] for r in rs]
            n_ok = sum(1 for p in ps if p and p["passes"] is not None and abs(p["error"]) <= 0.25)
            n_pred = sum(1 for p in ps if p and p["passes"] is not None)
            n_in = sum(1 for p in ps if p and p["passes"] is not None and p["inside"])
            lines.append(f"- prediction ({tgt} target) after {int(100 * f)} % of the passes: within +-25 % in "
                         f"{n_ok} of {len(ps)} runs ({100 * n_ok / max(len(ps), 1):.0f} %; {len(ps) - n_pred} without "
                         f"a prediction); of those predicted, {n_ok} / {n_pred} within +-25 %, the interval holds the "
                         f"stop in {n_in} / {n_pred}")
    # the estimator at every pass: actual / value, and how often actual > upper
    lines.append("\n| scene | kind | passes | actual / estimated value (median) | actual > upper | se / value |")
    lines.append("|---|---|---|---|---|---|")
    for sc in dict.fromkeys(d["scene"] for d in diag):
        for kind in KINDS:
            for lo, hi in ((4, 16), (17, 64), (65, 10 ** 9)):
                ds = [d for d in diag if d["scene"] == sc and d["kind"] == kind and lo <= d["pass"] <= hi
                      and d["value"] == d["value"]]
                if not ds:
                    continue
                ratio = np.median([d["actual"] / d["value"] for d in ds])
                over = np.mean([d["actual"] > d["upper"] for d in ds])
                sev = np.median([d["se"] / d["value"] for d in ds])
                lines.append(f"| {sc} | {kind[:3]} | {lo}-{hi if hi < 10 ** 9 else 'end'} | {ratio:.3f} | "
                             f"{100 * over:.0f} % | {100 * sev:.1f} % |")
    return "\n".join(lines) + "\n"


def term_plot(out, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = list(dict.fromkeys(r["scene"] for r in out))
    fig, ax = plt.subplots(1, 3, figsize=(14, 4.6))
    cols = dict(zip(scenes, plt.rcParams["axes.prop_cycle"].by_key()["color"] * 2))
    off = {s: 0.88 + 0.24 * k / max(len(scenes) - 1, 1) for k, s in enumerate(scenes)}
    ticks = sorted(THRESHOLDS)
    for r in out:
        x = r["fraction"] * off[r["scene"]] * (1.0 if r["kind"] == "relative" else 1.03)
        y = min(r["actual_over_threshold"], 1.58)
        c = cols[r["scene"]]
        mk = "o" if r["kind"] == "relative" else "s"
        if r["target"] == "bound":
            ax[0].semilogx(x, y, mk, color="0.6", ms=2.5)
        elif r["limited_by"] == "target":
            ax[0].semilogx(x, y, mk, color=c, ms=4.5)
        elif r["limited_by"] == "cap":
            ax[0].semilogx(x, y, "x", color=c, ms=4)
        else:
            ax[0].semilogx(x, y, mk, color=c, ms=4, mfc="none")
    ax[0].axhspan(0.8, 1.0, color="tab:green", alpha=0.12)
    ax[0].axhline(1.0, color="k", lw=0.8)
    for s in scenes:
        ax[0].plot([], [], "o", color=cols[s], label=s)
    ax[0].plot([], [], "ko", ms=4.5, label="mean-error target, stop held by the target")
    ax[0].plot([], [], "ko", ms=4, mfc="none", label="... by min_passes or the flags")
    ax[0].plot([], [], "kx", ms=4, label="... cap (flagged share > 5 %)")
    ax[0].plot([], [], "o", color="0.6", ms=2.5, label="bound target")
    ax[0].set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax[0].minorticks_off()
    ax[0].set_xlabel("threshold (relative: o; absolute, x mean luminance: s)")
    ax[0].set_ylabel("actual mean error at the stop / threshold")
    ax[0].set_title("actual error at the stop (band 0.8-1.0; clipped at 1.6)", fontsize=9)
    ax[0].set_ylim(0, 1.6)
    ax[0].legend(fontsize=6, loc="upper left", ncol=2)
    for k, f in enumerate(PREDICT_AT):
        for r in out:
            if r["target"] != "mean-error" or r["stop"] != "error":
                continue
            p = r["predictions"][str(f)]
            y = p["error"] if p and p["passes"] is not None else None
            if y is None:
                ax[1].semilogx(r["passes"], -0.9, "x", color=cols[r["scene"]], ms=4)
            else:
                ax[1].semilogx(r["passes"], np.clip(y, -0.9, 2.0), "o" if k == 0 else "^", color=cols[r["scene"]],
                               ms=4, mfc="none" if k == 0 else cols[r["scene"]])
    ax[1].axhspan(-0.25, 0.25, color="tab:green", alpha=0.12)
    ax[1].axhline(0, color="k", lw=0.8)
    ax[1].plot([], [], "ko", mfc="none", label="after 10 % of the passes")
    ax[1].plot([], [], "k^", label="after 50 %")
    ax[1].plot([], [], "kx", label="no prediction (< 4 records)")
    ax[1].set_ylim(-1.0, 2.05)
    ax[1].set_xlabel("actual stopping pass (mean-error target)")
    ax[1].set_ylabel("predicted / actual stopping pass - 1 (clipped at 2)")
    ax[1].set_title("stop prediction (band +-25 %)", fontsize=9)
    ax[1].legend(fontsize=7)
    for s in scenes:
        m = {(r["kind"], r["fraction"], r["seed"]): r for r in out if r["scene"] == s and r["target"] == "mean-error"}
        b = {(r["kind"], r["fraction"], r["seed"]): r for r in out if r["scene"] == s and r["target"] == "bound"}
        if all(r["stop"] == "cap" for r in m.values()):
            continue
        xs = sorted({key[1] for key in m})
        for kind, mk in (("relative", "o-"), ("absolute", "s--")):
            ys = [np.median([b[key]["time"] / max(m[key]["time"], 1e-9) for key in m if key[:2] == (kind, x)])
                  for x in xs]
            ax[2].loglog(xs, ys, mk, color=cols[s], ms=4, label=s if kind == "relative" else None)
    ax[2].set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax[2].minorticks_off()
    ax[2].set_xlabel("threshold (relative; absolute: x mean luminance)")
    ax[2].set_ylabel("time to the bound target's stop / mean-error target's")
    ax[2].set_title("time saved (o- relative, s-- absolute; bound capped at 512: a lower limit)", fontsize=8)
    ax[2].legend(fontsize=6)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def main_termination(a) -> int:
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if a.merge:
        parts = [json.loads(p.read_text()) for p in a.merge]
        data = {"quick": a.quick, "runs": [r for d in parts for r in d["runs"]],
                "per_pass": [r for d in parts for r in d["per_pass"]]}
    elif a.from_json:
        data = json.loads(a.from_json.read_text())
    else:
        reason, passes, replay = term_cross_check(a.photons)
        print(f"cross-check (point-plane, relative 0.0625, mean-error): loop stopped ({reason}) at pass {passes}, "
              f"the replay at pass {replay}", flush=True)
        if replay != passes:
            raise SystemExit("the replay of the stop rule disagrees with ppm_cl.run.loop")
        out, diag = run_termination_study(a)
        data = {"quick": a.quick, "photons_per_pass": a.photons, "runs": out, "per_pass": diag}
        (a.out / "termination.json").write_text(json.dumps(data))
    md = term_summary(data["runs"], data["per_pass"])
    print(md)
    (a.out / "termination.md").write_text(md)
    png = a.out / "termination.png"
    term_plot(data["runs"], png)
    if a.docs:
        img = ROOT / "docs" / "img"
        img.mkdir(parents=True, exist_ok=True)
        shutil.copy(png, img / f"termination{'-quick' if a.quick else ''}.png")
    print(f"wrote {a.out}/termination.json, .md, .png in {time.perf_counter() - t0:.0f} s")
    return 0


# --- the adaptive radius (--adaptive) -----------------------------------------------------------
#: name: (resolution, options besides the defaults, reference kind)
ADAPT_SCENES = {
    "point-plane": ((64, 64), {}, "closed"),
    "fail-caustic": ((64, 64), {}, "closed"),
    "cornell-diffuse": ((64, 48), {"photon_slots": 16}, "mitsuba"),
    "cornell-caustics": ((64, 48), {"photon_slots": 16}, "mitsuba"),
    "ring": ((64, 48), {}, "long"),
}
#: --adaptive --scenes NAME...: the rest of issue 16's list (not in the default run, whose rows stay
#: as they were): smallppm against pbrt-v4's render box-averaged to this resolution, the doorway
#: (most light wasted), headlamp and office (the image: the sensors' own radii do not adapt,
#: ppm_cl/sensors.py) against long non-adaptive renders
ADAPT_MORE_SCENES = {
    "smallppm": ((128, 96), {}, "pbrt"),
    "doorway": ((64, 48), {}, "long"),
    "headlamp": ((64, 48), {}, "long"),
    "office": ((64, 48), {}, "long"),
    # the remaining shipped scenes with an image: the closed forms of --direct (DIRECT_SCENES) and
    # long renders for the rest (corridor: the image; its sensors' radii do not adapt either)
    "fail-shadow": ((64, 64), {}, "closed"),
    "fail-stripes": ((64, 64), {}, "closed"),
    "fail-tiny-light": ((64, 48), {}, "closed"),
    "sphere-point": ((48, 48), {"photon_slots": 16}, "closed"),
    "fail-big-ground": ((64, 48), {}, "long"),
    "luminaires": ((64, 48), {}, "long"),
    "corridor": ((64, 48), {}, "long"),
}
#: smallppm's pbrt-v4 SPPM render (512x384, 1024 iterations of 200k photons, box pixel filter of
#: radius 0.5), in the shared bench folder beside the checkout; its own luminance RMSE is ~0.007
#: at 512x384 (docs/performance.md), and it is spectral: a few per cent of colour shift
PBRT_REFERENCES = {"smallppm": ROOT.parent / "shared" / "bench" / "smallppm_pbrt4_sppm_1024x200k.exr"}
PBRT_OWN_RMSE = {"smallppm": 0.007}


def box_downsample(img: np.ndarray, res) -> np.ndarray:
    """(H, W, ...) -> (res[1], res[0], ...): the mean over each f x f block of pixels (f = W / res[0],
    an integer, the same for both axes). With a box pixel filter of radius 0.5 (pbrt's here, and
    ppm-cl's pixel sample, uniform over the pixel) a low-resolution pixel's expected value is the
    mean of the high-resolution pixels it covers."""
    H, W = img.shape[:2]
    w, h = res
    f = W // w
    if f * w != W or f * h != H:
        raise ValueError(f"{W}x{H} is not an integer multiple of {w}x{h} on both axes")
    return img.reshape(h, f, w, f, *img.shape[2:]).mean(axis=(1, 3))


def pbrt_reference(name, res, path: Path | None = None):
    """(luminance per pixel (P,), note): the pbrt-v4 render ``PBRT_REFERENCES[name]`` (or ``path``)
    box-averaged to ``res``, its Rec. 709 luminance as ppm-cl's (pbrt is spectral: luminance is the
    fairer comparison), the pixels in ppm-cl's order (row-major from the top)."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from pbrt_curve import luminance, read_rgb
    path = Path(path or PBRT_REFERENCES[name])
    if not path.exists():
        raise SystemExit(f"{path}: the pbrt-v4 reference of {name} is missing")
    rgb = read_rgb(path)
    f = rgb.shape[1] // res[0]
    L = luminance(box_downsample(rgb, res)).reshape(-1)
    own = PBRT_OWN_RMSE.get(name)
    note = (f"pbrt-v4 SPPM 1024 x 200k, {rgb.shape[1]}x{rgb.shape[0]} box-averaged {f}x{f}"
            + (f" (its own luminance RMSE ~{own} at full size, noise part ~{own / f:.4f} here; its spectral "
               "shift stays)" if own else ""))
    return L, note


#: guided emission (--guided): the scenes with several lights seen by the camera, the doorway, the
#: single-light caustics (direction bins: photons through glass toward a small solid angle) and
#: point-plane (one light, every direction useful: guiding should do nothing there)
GUIDED_SCENES = {
    "doorway": ((64, 48), {}, "long"),
    "headlamp": ((64, 48), {}, "long"),
    "luminaires": ((64, 48), {}, "long"),
    "office": ((64, 48), {}, "long"),
    "cornell-caustics": ((64, 48), {"photon_slots": 16}, "mitsuba"),
    "fail-caustic": ((64, 64), {}, "closed"),
    "point-plane": ((64, 64), {}, "closed"),
}
#: direct light by shadow rays (--direct): every shipped scene with a reference and a light the rays
#: handle -- the closed forms (point-plane's photon part is empty with rays: its bound is then the
#: zero-photon Poisson limit), the Mitsuba-referenced Cornell boxes, and long renders for the rest
DIRECT_SCENES = {
    "point-plane": ((64, 64), {}, "closed"),
    "sphere-point": ((48, 48), {"photon_slots": 16}, "closed"),
    "fail-caustic": ((64, 64), {}, "closed"),
    "fail-shadow": ((64, 64), {}, "closed"),
    "fail-tiny-light": ((64, 48), {}, "closed"),
    "fail-stripes": ((64, 64), {}, "closed"),
    "cornell-diffuse": ((64, 48), {"photon_slots": 16}, "mitsuba"),
    "cornell-caustics": ((64, 48), {"photon_slots": 16}, "mitsuba"),
    "ring": ((64, 48), {}, "long"),
    "doorway": ((64, 48), {}, "long"),
    "luminaires": ((64, 48), {}, "long"),
}
#: --guided: the third render, direction bins on top of the light shares (--guided-bins cells per axis)
GUIDED_BINS_SWITCH = ("guided_emission", "guided_bins")
#: --guided --guided-cost: the fourth and fifth renders, the light shares and the bins with the cost-aware rule
GUIDED_COST_SWITCHES = (("guided_emission", "guided_cost"), ("guided_emission", "guided_bins", "guided_cost"))
#: mode: (the option each comparison switches, its value off, on; whether pixels that see emission count)
SWITCH = {"adaptive": ("adaptive_radius", False, True, False), "guided": ("guided_emission", False, True, False),
          "pixels": ("pixel_sampling", "independent", "sobol", True), "edges": ("edge_rays", 0, 4, True),
          "combined": (("adaptive_radius", "edge_rays"), (False, 0), (True, 4), True),
          "direct": ("direct_light", "photons", "rays", False)}
#: --pixels / --edges compare on ADAPT_SCENES at the other default (edges: with sobol pixel samples)


def adapt_reference(name, res, extra, kind, photons, ref_passes, ref_options=None):
    """(L, note): the closed form, the shipped Mitsuba EXR, or a long non-adaptive render (with
    ``ref_options`` besides the defaults)."""
    if kind == "pbrt":
        return pbrt_reference(name, res)
    if kind != "long":
        L, _ = term_reference(name, res, None)
        return L, "closed form" if kind == "closed" else "Mitsuba (shipped EXR)"
    ref_options = ref_options or {}
    r = Renderer(ROOT / "scenes" / f"{name}.toml", passes=ref_passes, photons_per_pass=photons, resolution=res,
                 seed=999, **extra, **ref_options)
    for _ in range(ref_passes):
        r.step()
    est = r.estimate()
    cov = est.covered
    own = float(np.sqrt(np.mean(est.bound[cov, 3] ** 2)))
    what = ", ".join(f"{k} {v}" for k, v in ref_options.items()) or "default options"
    return est.radiance[:, 3], f"{what}, {ref_passes} passes, seed 999 (its RMS 90 % bound {own:.4f})"


class AdaptRun:
    """One render of a switch comparison, stepped by :func:`ppm_cl.validation.interleave.interleave`.

    Per pass: its CPU/2 clock and wall clock (``Clock``: the step alone, not the error measurement)
    and the RMSE over the covered pixels that never see emission directly (or through mirrors and
    glass: their error is the eye ray's, the same in both renders, and the lamp's 80x radiance would
    swamp the RMSE) or, with ``emission``, over every pixel (the pixel sampling's comparisons, whose
    point is the eye ray). At pass ``cover_at`` (the comparison's equal passes) the bound's coverage
    over the covered pixels (those), the scale's percentiles and, guided, the learnt light
    probabilities. ``switch = value`` is the option compared. The pixels that have seen emission are
    those whose emission sum ``s_e`` is not 0 (the direct sums hold the shadow rays' light too)."""

    def __init__(self, name, res, extra, L, photons, value, seed, switch="adaptive_radius", emission=False,
                 cover_at=64):
        from ppm_cl.validation.interleave import Clock
        opts = dict(zip(switch, value)) if isinstance(switch, tuple) else {switch: value}
        self.r = Renderer(ROOT / "scenes" / f"{name}.toml", passes=10 ** 6, photons_per_pass=photons,
                          resolution=res, seed=seed, **opts, **extra)
        self.L, self.emission, self.cover_at = L, emission, cover_at
        self.timer = Clock()
        self.out = {"time": [], "wall": [], "rmse": []}

    clock = property(lambda self: self.timer.clock)
    passes = property(lambda self: self.r.state.passes)

    def step(self) -> None:
        r, L, out = self.r, self.L, self.out
        self.timer.time(r.step)
        Y = r.progressive.radiance()[:, 3]
        cov = (r.state.n_valid > 0) & (r.state.s_e == 0)
        out["time"].append(self.timer.clock)
        out["wall"].append(self.timer.wall)
        out["rmse"].append(float(np.sqrt(np.mean(((Y - L) if self.emission else (Y - L)[cov]) ** 2))))
        if r.state.passes == self.cover_at:
            self.cover(cov)

    def cover(self, cov) -> None:
        from ppm_cl.estimate import estimate
        r, L, out = self.r, self.L, self.out
        if self.emission:
            cov = r.state.n_valid > 0
        out.update(rmse_n=out["rmse"][-1], passes_n=r.state.passes, time_n=self.timer.clock,
                   scale=np.percentile(r.state.scale[cov], [5, 50, 95]).tolist(), pixels=int(cov.sum()))
        if getattr(r, "guided", None) is not None:
            out["q"], out["share"] = r.guided.q.tolist(), r.guided.share.tolist()
        for c in (0.9, 0.95):
            est = estimate(r.progressive.view(luminance_only=True), r.radiance_kernel.k2, c, r.options.samples,
                           r.photon_bound)
            d = est.radiance[:, 0] - L
            out[f"bound{int(100 * c)}"] = float(np.mean((np.abs(d) <= est.bound[:, 0])[cov]))
            out[f"tight{int(100 * c)}"] = float(np.mean(est.bound[cov, 0]) / max(np.mean(np.abs(d[cov])), 1e-300))
            out[f"centred{int(100 * c)}"] = float(np.mean((np.abs(d - est.bias[:, 0]) <= est.noise[:, 0])[cov]))


#: the seed of the warm-up renders of main_adaptive (none of the compared renders uses it)
WARM_UP_SEED = 99_999


def compare_interleaved(runs: list, passes: int) -> float:
    """Step ``runs`` (the first the baseline, "off") interleaved on their CPU/2 clocks: the baseline
    to ``passes`` passes; every other run to ``passes`` passes too and on until its clock reaches the
    baseline's at its end, T, which it returns: the equal-time point, that every run's rows reach
    (a faster run goes past ``passes``, a slower one spends T in fewer passes and then goes on to
    ``passes`` for the equal-pass figures)."""
    from ppm_cl.validation.interleave import interleave
    base = runs[0]

    def done(r):
        if r is base:
            return r.passes >= passes
        return r.passes >= passes and base.passes >= passes and r.clock >= base.clock
    interleave(runs, done)
    return base.clock


def at_time(run, T):
    """RMSE at CPU/2 time T (log-log interpolation between passes; clamped to the run's ends)."""
    t, e = np.log(run["time"]), np.log(np.maximum(run["rmse"], 1e-300))
    return float(np.exp(np.interp(np.log(T), t, e)))


def switch_chart(rows, title: str, path: Path) -> None:
    """RMSE against CPU/2 time (log-log), the switch off and on, one panel per scene."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(rows), figsize=(3.2 * len(rows), 3.0), squeeze=False)
    for ax, r in zip(axes[0], rows):
        for key, style in (("off", "o-"), ("on", "s-"), ("bins", "^-")):
            if key in r:
                ax.loglog(r[key]["time"], r[key]["rmse"], style, ms=2, lw=1, label=key)
        ax.set_title(r["scene"], fontsize=9)
        ax.set_xlabel("CPU/2 s")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("RMSE (luminance)")
    axes[0][0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def guided_table(rows, passes: int, a) -> list[str]:
    """--guided: off / light shares only (on) / direction bins too, at equal passes and equal time."""
    pct = lambda x: f"{100 * x:+.1f} %"  # noqa: E731
    lines = [f"guided emission, {passes} passes of {a.photons} photons per render, interleaved on a CPU/2 clock; off / "
             f"light shares only (guided_emission) / direction bins too (guided_bins = {a.guided_bins}); RMSE of "
             f"the luminance at equal passes, then at equal CPU/2 time (the baseline's end)", "",
             "| scene | seed | RMSE off | lights | bins | lights, equal passes | bins, equal passes | CPU/2 s | "
             "lights, equal time | bins, equal time | 90 % bound off / lights / bins | 95 % bound off / lights / bins "
             "| Q learnt (power share) | reference |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f, n, b = r["off"], r["on"], r["bins"]
        cov = lambda k: f"{f[k]:.3f} / {n[k]:.3f} / {b[k]:.3f}"  # noqa: E731
        q = f"{'/'.join(f'{x:.2f}' for x in b['q'])} ({'/'.join(f'{x:.2f}' for x in b['share'])})"
        lines.append(f"| {r['scene']} | {r['seed']} | {f['rmse_n']:.5f} | {n['rmse_n']:.5f} | {b['rmse_n']:.5f} | "
                     f"{pct(r['change_passes'])} | {pct(r['change_bins_passes'])} | {r['T']:.1f} | "
                     f"{pct(r['change'])} | {pct(r['change_bins'])} | {cov('bound90')} | {cov('bound95')} | {q} | "
                     f"{r['reference']} |")
    return lines


def guided_cost_table(rows, passes: int, a) -> list[str]:
    """--guided --guided-cost: the old rule (sqrt M) against the cost-aware one (sqrt(M / c)), changes
    against off, for the light shares and the bins, at equal passes and equal time, and coverage."""
    pct = lambda x: f"{100 * x:+.1f} %"  # noqa: E731
    lines = [f"guided emission, old rule sqrt(M) against the cost-aware rule sqrt(M / c) (guided_cost), {passes} "
             f"passes of {a.photons} photons, five renders interleaved on a CPU/2 clock; RMSE change against off", "",
             "| scene | lights, equal passes (old / cost) | bins, equal passes (old / cost) | CPU/2 s | "
             "lights, equal time (old / cost) | bins, equal time (old / cost) | passes at T off/l/b/lc/bc | "
             "90 % bound off / l / b / lc / bc | 95 % bound off / l / b / lc / bc | Q learnt, bins old / cost |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        runs = [r["off"], r["on"], r["bins"], r["cost"], r["bcost"]]
        cov = lambda k: " / ".join(f"{x[k]:.3f}" for x in runs)  # noqa: E731
        q = lambda x: "/".join(f"{v:.2f}" for v in x["q"])  # noqa: E731
        lines.append(f"| {r['scene']} | {pct(r['change_passes'])} / {pct(r['change_cost_passes'])} | "
                     f"{pct(r['change_bins_passes'])} / {pct(r['change_bcost_passes'])} | {r['T']:.1f} | "
                     f"{pct(r['change'])} / {pct(r['change_cost'])} | {pct(r['change_bins'])} / {pct(r['change_bcost'])} | "
                     f"{'/'.join(map(str, r['passes_at_T']))} | {cov('bound90')} | {cov('bound95')} | "
                     f"{q(r['bins'])} / {q(r['bcost'])} |")
    return lines


def seed_summary(rows, title: str) -> list[str]:
    """Per scene over its seeds: the change at equal CPU/2 time and at equal passes, mean +- sd (and
    the range), and the coverage means, off / on."""
    lines = [f"{title}: per scene over the seeds, change of the RMSE, mean +- sd (min .. max); coverage means", "",
             "| scene | seeds | CPU/2 s | change at equal time | change at equal passes | 90 % bound off / on "
             "| 95 % bound off / on | 90 % centred off / on | 95 % centred off / on |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in dict.fromkeys(r["scene"] for r in rows):
        rs = [r for r in rows if r["scene"] == name]

        def ms(key):
            v = 100 * np.array([r[key] for r in rs])
            sd = f" ± {v.std(ddof=1):.1f}" if len(v) > 1 else ""
            return f"{v.mean():+.1f}{sd} % ({v.min():+.1f} .. {v.max():+.1f})"

        def cell(k):
            return f"{np.mean([r['off'][k] for r in rs]):.3f} / {np.mean([r['on'][k] for r in rs]):.3f}"
        lines.append(f"| {name} | {','.join(str(r['seed']) for r in rs)} | {np.mean([r['T'] for r in rs]):.1f} | "
                     f"{ms('change')} | {ms('change_passes')} | {cell('bound90')} | {cell('bound95')} | "
                     f"{cell('centred90')} | {cell('centred95')} |")
    return lines


def main_adaptive(a, mode: str = "adaptive") -> int:
    a.out.mkdir(parents=True, exist_ok=True)
    switch, v_off, v_on, emission = SWITCH[mode]
    table = {"guided": GUIDED_SCENES, "direct": DIRECT_SCENES}.get(mode, ADAPT_SCENES)
    default = list(table)
    if mode == "adaptive":      # ADAPT_MORE_SCENES by name only (--scenes): the default run as it was
        table = {**ADAPT_SCENES, **ADAPT_MORE_SCENES}
    # the direct rays' long references use the rays: their direct part has no density-estimation
    # bias, so the reference's own bias is the photon part's alone (the same in both renders)
    ref_options = {"direct_light": "rays"} if mode == "direct" else None
    passes = a.passes or (64 if a.quick else 256)
    ref_passes = a.ref_passes or (16 * passes)
    seeds = list(range(a.first_seed, a.first_seed + (a.seeds or 1)))
    t0 = time.perf_counter()
    rows = []
    for name in a.scenes or default:
        res, extra, kind = table[name]
        L, note = adapt_reference(name, res, extra, kind, a.photons, ref_passes, ref_options)
        args = (name, res, extra, L, a.photons)
        settings = [(v_off, switch), (v_on, switch)] + ([((True, a.guided_bins), GUIDED_BINS_SWITCH)]
                                                        if mode == "guided" else [])
        if mode == "guided" and a.guided_cost:
            settings += [((True, True), GUIDED_COST_SWITCHES[0]), ((True, a.guided_bins, True), GUIDED_COST_SWITCHES[1])]
        # warm-up, not measured: the process's one-time costs (the OpenCL programs' first builds and
        # launches, scipy's import at the adaptive rule's first block end: 0.2 s against 0.01 s a
        # pass on fail-caustic) would otherwise fall on whichever render meets them first
        for v, sw in settings:
            w = AdaptRun(*args, v, WARM_UP_SEED, sw, emission, 0)
            for _ in range(w.r.options.block_passes + 1):
                w.r.step()
            del w
        for seed in seeds:
            runs = [AdaptRun(*args, v, seed, sw, emission, passes) for v, sw in settings]
            T = compare_interleaved(runs, passes)
            off, on = runs[0].out, runs[1].out
            row = {"scene": name, "seed": seed, "reference": note, "passes": passes, "T": T,
                   "rmse_off": at_time(off, T), "rmse_on": at_time(on, T), "off": off, "on": on,
                   "passes_at_T": [int(np.searchsorted(q.out["time"], T)) + 1 for q in runs]}
            row["change"] = row["rmse_on"] / row["rmse_off"] - 1.0
            row["change_passes"] = on["rmse_n"] / off["rmse_n"] - 1.0
            # --guided: the third render (bins) and, with --guided-cost, the fourth and fifth
            for key, run in zip(("bins", "cost", "bcost"), runs[2:]):
                row.update({key: run.out, f"rmse_{key}": at_time(run.out, T)})
                row[f"change_{key}"] = row[f"rmse_{key}"] / row["rmse_off"] - 1.0
                row[f"change_{key}_passes"] = run.out["rmse_n"] / off["rmse_n"] - 1.0
            if mode == "guided":
                row["guided_bins"] = a.guided_bins
            if mode == "guided" and a.guided_cost:
                print(f"  cost-aware: lights {100 * row['change_cost']:+.1f} % at equal time, "
                      f"{100 * row['change_cost_passes']:+.1f} % at equal passes; bins {100 * row['change_bcost']:+.1f} % "
                      f"/ {100 * row['change_bcost_passes']:+.1f} %", flush=True)
            rows.append(row)
            del runs
            what = (f"Q {'/'.join(f'{x:.2f}' for x in on['q'])} (power {'/'.join(f'{x:.2f}' for x in on['share'])})"
                    if mode == "guided" else f"s 5/50/95 % {on['scale'][0]:.2f}/{on['scale'][1]:.2f}/{on['scale'][2]:.2f}")
            print(f"{name} seed {seed}: at {T:.2f} CPU/2 s (passes {'/'.join(map(str, row['passes_at_T']))}) RMSE off "
                  f"{row['rmse_off']:.5f} on {row['rmse_on']:.5f} ({100 * row['change']:+.1f} %); equal passes "
                  f"{100 * row['change_passes']:+.1f} %; "
                  + (f"bins {row['rmse_bins']:.5f} ({100 * row['change_bins']:+.1f} %), equal passes "
                     f"{100 * row['change_bins_passes']:+.1f} %; " if "bins" in row else "")
                  + f"90 % cover {off['bound90']:.3f}/{on['bound90']:.3f}; {what}; reference: {note} "
                  f"[{time.perf_counter() - t0:.0f} s]", flush=True)
            (a.out / f"{mode}.json").write_text(json.dumps(rows))
    title = {"adaptive": "adaptive radius", "guided": "guided emission",
             "pixels": "pixel samples: independent (off) / sobol (on), every pixel",
             "edges": "edge rays: 0 (off) / 4 (on), every pixel",
             "combined": "adaptive radius and 4 edge rays together, off / on, every pixel",
             "direct": "direct light: photons (off) / shadow rays (on)"}[mode]
    col = {"guided": "Q learnt (power share)", "direct": "mean 90 % bound / mean error, off / on"}.get(mode, "s (5/50/95 %)")
    lines = [f"{title}, {passes} passes of {a.photons} photons per render, off and on interleaved in one process on a "
             f"CPU/2 clock; RMSE of the luminance at equal CPU/2 time (the off render's at its last pass; passes at "
             f"that time off / on) and at equal passes; coverage at equal passes", "",
             f"| scene | seed | CPU/2 s | passes at T | RMSE off | RMSE on | change at equal time | change at equal passes "
             f"| {col} | 90 % bound off / on | 95 % bound off / on | 90 % centred off / on | 95 % centred off / on "
             "| reference |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f, n = r["off"], r["on"]
        cell = lambda k: f"{f[k]:.3f} / {n[k]:.3f}"  # noqa: E731
        what = (f"{'/'.join(f'{x:.2f}' for x in n['q'])} ({'/'.join(f'{x:.2f}' for x in n['share'])})"
                if mode == "guided" else f"{f['tight90']:.2f} / {n['tight90']:.2f}" if mode == "direct"
                else '/'.join(f'{x:.2f}' for x in n['scale']))
        lines.append(f"| {r['scene']} | {r['seed']} | {r['T']:.1f} | {'/'.join(map(str, r['passes_at_T']))} | "
                     f"{r['rmse_off']:.5f} | {r['rmse_on']:.5f} | "
                     f"{100 * r['change']:+.1f} % | {100 * r['change_passes']:+.1f} % | {what} | {cell('bound90')} | "
                     f"{cell('bound95')} | {cell('centred90')} | {cell('centred95')} | {r['reference']} |")
    if mode == "guided":
        lines = guided_table(rows, passes, a)
        if a.guided_cost:
            lines += [""] + guided_cost_table(rows, passes, a)
    if len(seeds) > 1:
        lines += [""] + seed_summary(rows, title)
    md = "\n".join(lines) + "\n"
    print(md)
    (a.out / f"{mode}.md").write_text(md)
    (a.out / f"{mode}.json").write_text(json.dumps(rows))
    switch_chart([r for r in rows if r["seed"] == seeds[0]], title, a.out / f"{mode}.png")
    if a.docs:
        shutil.copy(a.out / f"{mode}.png", ROOT / "docs" / "img" / f"switch-{mode}{'-quick' if a.quick else ''}.png")
    print(f"wrote {a.out}/{mode}.json, .md, .png in {time.perf_counter() - t0:.0f} s")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="actual error against time; termination at thresholds")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scene", default="cornell-diffuse", choices=sorted(RES))
    ap.add_argument("--ref", type=Path, default=None,
                    help="the Mitsuba reference EXR (default: scenes/ref/cornell-diffuse-64x48.exr, shipped)")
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
    ap.add_argument("--termination", action="store_true",
                    help="the termination study: both targets on every scene with a reference")
    ap.add_argument("--scenes", nargs="+", default=None,
                    choices=sorted(set(TERM_SCENES) | set(ADAPT_SCENES) | set(ADAPT_MORE_SCENES) | set(GUIDED_SCENES)
                                | set(DIRECT_SCENES)),
                    help="--termination / --adaptive: these scenes (default all)")
    ap.add_argument("--seeds", type=int, default=None,
                    help="seeds per scene (--termination: default 8, quick 3; --adaptive and the other switches: 1)")
    ap.add_argument("--first-seed", type=int, default=1, help="seeds from this one (default 1)")
    ap.add_argument("--merge", type=Path, nargs="+", default=None,
                    help="--termination: only summarise these termination.json files together")
    ap.add_argument("--ref-dir", type=Path, default=None,
                    help="--termination: Mitsuba references NAME-WxH.exr from here (default: scenes/ref/)")
    ap.add_argument("--adaptive", action="store_true",
                    help="the adaptive radius against the default at equal time (ADAPT_SCENES; "
                         "--scenes may name ADAPT_MORE_SCENES too)")
    ap.add_argument("--ref-passes", type=int, default=None,
                    help="--adaptive / --guided: passes of the long reference renders (default 16x --passes)")
    ap.add_argument("--guided", action="store_true",
                    help="guided emission against the default at equal time (GUIDED_SCENES)")
    ap.add_argument("--guided-cost", action="store_true",
                    help="--guided: also the light shares and the bins with the cost-aware rule (guided_cost)")
    ap.add_argument("--guided-bins", type=int, default=8,
                    help="--guided: direction cells per axis of the third render (guided_bins; default 8)")
    ap.add_argument("--pixels", action="store_true",
                    help="Sobol pixel samples against independent ones at equal time (ADAPT_SCENES, every pixel)")
    ap.add_argument("--edges", action="store_true",
                    help="edge_rays = 4 against 0 at equal time (ADAPT_SCENES, every pixel)")
    ap.add_argument("--combined", action="store_true",
                    help="adaptive_radius and edge_rays = 4 together against neither (ADAPT_SCENES, every pixel)")
    ap.add_argument("--direct", action="store_true",
                    help="direct_light = rays against photons at equal time (DIRECT_SCENES)")
    a = ap.parse_args(argv)
    if a.direct:
        if a.scenes and set(a.scenes) - set(DIRECT_SCENES):
            raise SystemExit(f"--direct scenes: choose from {sorted(DIRECT_SCENES)}")
        return main_adaptive(a, "direct")
    for mode in ("pixels", "edges", "combined"):
        if getattr(a, mode):
            if a.scenes and set(a.scenes) - set(ADAPT_SCENES):
                raise SystemExit(f"--{mode} scenes: choose from {sorted(ADAPT_SCENES)}")
            return main_adaptive(a, mode)
    if a.guided:
        if a.scenes and set(a.scenes) - set(GUIDED_SCENES):
            raise SystemExit(f"--guided scenes: choose from {sorted(GUIDED_SCENES)}")
        return main_adaptive(a, "guided")
    if a.adaptive:
        if a.scenes and set(a.scenes) - set(ADAPT_SCENES) - set(ADAPT_MORE_SCENES):
            raise SystemExit(f"--adaptive scenes: choose from {sorted(set(ADAPT_SCENES) | set(ADAPT_MORE_SCENES))}")
        return main_adaptive(a)
    if a.termination:
        return main_termination(a)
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
    print("\n| target | threshold | kind | stop | passes | seconds | estimated | actual | actual / threshold |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in data["termination"]:
        print(f"| {r['target']} | {r['threshold']:.4g} | {'relative' if r['relative'] else 'absolute'} | {r['stop']} | {r['passes']} | "
              f"{r['time']:.1f} | {r['estimated']:.4g} | {r['actual']:.4g} | {r['actual_over_threshold']:.2f} |")
    if a.docs:
        img = ROOT / "docs" / "img"
        img.mkdir(parents=True, exist_ok=True)
        shutil.copy(png, img / f"speed-accuracy-{a.scene}{'-quick' if a.quick else ''}.png")
    print(f"\nwrote {a.out}/{a.scene}.json and .png in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
