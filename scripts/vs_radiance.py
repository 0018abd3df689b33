"""ppm-cl against Radiance on the same scene and the same sensor points: error against wall time.

    python scripts/vs_radiance.py scenes/office.toml --quick
    python scripts/vs_radiance.py scenes/headlamp-screen.toml --caustic

For each sensor of SCENE this script

1. exports the scene to Radiance (:func:`ppm_cl.scene.to_radiance`);
2. takes a **reference**. Where the scene has a closed form (no geometry), that is the reference.
   Otherwise it makes a long run of each system: ppm-cl for ``--ref-time`` seconds, with its
   per-point bound at the confidence; Radiance at the top rung of its ladder with every point
   repeated ``--ref-repeats`` times, the spread of the repeats giving a standard error. The two
   must **agree with each other** within their own errors before either counts: per point,
   ``|E_ppm - E_rad| <= sqrt(b_ppm^2 + (t s_rad)^2)``. The script prints the share of points that
   agree and fails (exit 2) when it is below the confidence minus ``--agree-margin``. The
   reference is then the inverse-variance weighted mean of the two, with its own standard error
   stated. A system is never judged against itself alone.
3. climbs **Radiance's ladder**: ``rtrace -I`` with ``-aa 0`` (no cache: independent per point)
   at growing ``-ab``/``-ad``, then with ambient caching; with ``--caustic`` instead a caustic
   photon map (``mkpmap -apc``) of growing size, each point's irradiance read off the diffuse
   wall behind it (``E = pi L / rho``), because ``rtrace -I`` cannot see a caustic
   (:func:`ppm_cl.validation.radiance.rtrace_surface_irradiance`);
4. climbs **ppm-cl's ladder** of ``--max-time`` budgets (``ppm-cl render --no-image``, one
   process each);
5. prints a table of wall time, mean and max relative error over the points, and ppm-cl's own
   mean relative bound; the time each ladder needs to reach 5 % and 2 % mean error (log-log
   interpolation between rungs) and their ratio; and writes ``OUT/NAME.png`` (error against time
   on one chart, ppm-cl's estimated bound beside its actual error), ``OUT/NAME.md`` (the table)
   and ``OUT/NAME.points.csv`` (every point: reference, Radiance, ppm-cl, bound, agreement).

Both systems get the same threads (``--threads``, default 2: ``rtrace -n`` and PoCL's CPU
device, which uses every core; on a larger machine set ``POCL_MAX_PTHREAD_COUNT``). Wall time
is the whole process for both (import, kernel build and pilot for ppm-cl; octree load and
``mkpmap`` for Radiance). The octree is built once and not counted.

Lux: both compute ``179 (w . E_rgb)``, with ppm-cl's weights applied to Radiance's RGB (the
module text of :mod:`ppm_cl.scene.radiance` says why).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ppm_cl.photometry import LUMINOUS_EFFICACY  # noqa: E402
from ppm_cl.scene.format import load_scene  # noqa: E402
from ppm_cl.scene.radiance import to_radiance  # noqa: E402
from ppm_cl.validation.radiance import (CAUSTIC_LADDER, DIFFUSE_LADDER, RtraceSettings, radiance_lux,  # noqa: E402
                                        rtrace_irradiance, rtrace_surface_irradiance)
from ppm_cl.validation.sensor_closed_form import scene_sensor_lux  # noqa: E402

#: Radiance with its irradiance cache (what a lighting engineer runs): -aa accuracy, -ar resolution.
#: With a few hundred points and no ambient file the cache does not amortise (measured on the office:
#: -ab 3 -ad 512 -as 256 -aa 0.2 took 27 s against 2.4 s for -ab 3 -ad 256 -aa 0), so the rungs are few.
CACHED_LADDER = [RtraceSettings(ab=ab, ad=ad, aa=aa, extra=("-ar", str(ar)))
                 for ab, ad, aa, ar in [(3, 256, 0.2, 32), (5, 512, 0.15, 64), (7, 1024, 0.1, 128)]]
#: Radiance's reference rung (no cache, many bounces: -ab 10 leaves rho^11 of the light, 0.4 % of
#: the indirect part in a room of albedo 0.6) and the shorter one of --quick.
REFERENCE = RtraceSettings(ab=10, ad=4096, lw=1e-5)
QUICK_REFERENCE = RtraceSettings(ab=8, ad=512, lw=1e-5)
CAUSTIC_REFERENCE = RtraceSettings(ab=1, ad=512, lw=1e-5, global_photons=1_000_000, caustic_photons=3_000_000,
                                   bwidth=100)
QUICK_CAUSTIC_REFERENCE = RtraceSettings(ab=1, ad=256, lw=1e-5, global_photons=300_000, caustic_photons=1_000_000,
                                         bwidth=100)
PPM_TIMES = [2, 4, 8, 16, 32, 64, 128]
QUICK_PPM_TIMES = [2, 4, 8, 16]


@dataclass
class Rung:
    system: str            # "ppm-cl", "Radiance (-aa 0)", ...
    label: str
    seconds: float
    lux: dict              # sensor -> (P,)
    bound: dict | None = None   # ppm-cl: sensor -> (P,) bound at the confidence
    flag: dict | None = None


def run_ppm(scene_path: Path, out: Path, seconds: float, confidence: float, seed: int, threads: int) -> Rung:
    """One ``ppm-cl render --no-image`` process of ``seconds`` budget; its sensors' lux and bounds."""
    out.mkdir(parents=True, exist_ok=True)
    stem = out / "r"
    env = dict(os.environ)
    env.setdefault("POCL_MAX_PTHREAD_COUNT", str(threads))
    cmd = [sys.executable, "-m", "ppm_cl.cli", "render", str(scene_path), "-o", str(stem), "--no-image",
           "--max-time", str(seconds), "--error", "1e-9", "--relative", "--confidence", str(confidence),
           "--seed", str(seed), "--checkpoint-every", "0", "--quiet"]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"ppm-cl failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-2000:]}")
    lux, bound, flag = {}, {}, {}
    for p in sorted(out.glob("r.*.csv")):
        name = p.name[2:-4]
        rows = list(csv.DictReader(p.open()))
        unit, scale = ("lux", 1.0) if "E_lux" in rows[0] else ("W/m^2", LUMINOUS_EFFICACY)   # irradiance sensors
        lux[name] = scale * np.array([float(x[f"E_{unit}"]) for x in rows])
        bound[name] = scale * np.array([float(x[f"bound_{unit}"]) for x in rows])
        flag[name] = np.array([bool(x["flag"]) for x in rows])
    return Rung("ppm-cl", f"--max-time {seconds:g}", wall, lux, bound, flag)


def radiance_rung(export, scene, s: RtraceSettings, system: str, threads: int, repeats: int = 1,
                 surface: bool = False):
    """One rtrace process per sensor (mkpmap once per rung, its time counted once per sensor);
    lux, and with repeats the standard error of the mean. Repeated points get independent samples
    (rtrace's sample index moves on with every primary ray). With a few repeats each point's own
    spread is a poor estimate (2 degrees of freedom for 3), so the relative variance is pooled
    over the sensor's lit points. With a photon map the repeats are independent maps instead
    (``mkpmap -apr``), each point's own spread (its density estimates differ per point).
    ``surface``: read the irradiance off the wall behind each point
    (:func:`rtrace_surface_irradiance`; the caustic scenes)."""
    measure = rtrace_surface_irradiance if surface else rtrace_irradiance
    lux, se, total = {}, {}, 0.0
    dof = {}
    for sen in scene.sensors:
        if repeats > 1 and (s.global_photons or s.caustic_photons):
            # a photon map's noise is frozen in the map: repeat with independent maps (-apr seeds)
            runs = [measure(export, sen.name, s, threads=threads, seed=1 + k) for k in range(repeats)]
            v = np.stack([radiance_lux(r.rgb, maintenance_factor=sen.maintenance_factor) for r in runs])
            r = runs[0]
            total += sum(x.seconds for x in runs[1:])
            lux[sen.name], se[sen.name] = v.mean(0), v.std(0, ddof=1) / math.sqrt(repeats)
            dof[sen.name] = repeats - 1
        elif repeats > 1:
            pts = export.sensor_input(sen.name)
            rep = export.folder / f"{sen.name}.rep.pts"
            rep.write_bytes(pts * repeats)
            export.sensors[f"{sen.name}.rep"] = rep
            r = measure(export, f"{sen.name}.rep", s, threads=threads)
            v = radiance_lux(r.rgb, maintenance_factor=sen.maintenance_factor).reshape(repeats, -1)
            m = v.mean(0)
            lit = m > 1e-3 * max(m.max(), 1e-30)
            rel_var = float(np.mean((v.std(0, ddof=1)[lit] / m[lit]) ** 2)) if lit.any() else 0.0
            lux[sen.name], se[sen.name] = m, np.abs(m) * math.sqrt(rel_var / repeats)
            dof[sen.name] = (repeats - 1) * max(int(lit.sum()), 1)
        else:
            r = measure(export, sen.name, s, threads=threads)
            lux[sen.name] = radiance_lux(r.rgb, maintenance_factor=sen.maintenance_factor)
        total += r.seconds
    return Rung(system, s.label(), total, lux), (se, dof)


def errors(rung: Rung, ref: dict, lit: dict) -> tuple[float, float]:
    e = np.concatenate([np.abs(rung.lux[k][lit[k]] / ref[k][lit[k]] - 1.0) for k in ref])
    return float(e.mean()), float(e.max())


def mean_rel_bound(rung: Rung, ref: dict, lit: dict) -> float:
    return float(np.concatenate([rung.bound[k][lit[k]] / ref[k][lit[k]] for k in ref]).mean())


def coverage(rung: Rung, ref: dict, ref_se: dict, lit: dict, tq: float) -> tuple[float, float]:
    """Share of the lit points whose reference lies within ppm-cl's bound (widened by the
    reference's own interval), over all points and over the unflagged ones."""
    ok = {k: np.abs(rung.lux[k] - ref[k]) <= np.sqrt(rung.bound[k] ** 2 + (tq * ref_se[k]) ** 2) for k in ref}
    every = np.concatenate([ok[k][lit[k]] for k in ref])
    unflagged = np.concatenate([ok[k][lit[k] & ~rung.flag[k]] for k in ref])
    return float(every.mean()), float(unflagged.mean()) if unflagged.size else float("nan")


def pct(x: float) -> str:
    return f"{100 * x:.3g} %"


def time_to(rows: list, target: float) -> float | None:
    """First wall time at which the mean error reaches ``target``, log-log between rungs."""
    prev = None
    for t, e in rows:
        if e <= target:
            if prev is None:
                return t
            (t0, e0) = prev
            if e0 <= 0 or e <= 0 or e0 == e:
                return t
            f = math.log(target / e0) / math.log(e / e0)
            return math.exp(math.log(t0) + f * (math.log(t) - math.log(t0)))
        prev = (t, e)
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", type=Path)
    ap.add_argument("--quick", action="store_true", help="short ladders and reference runs (a few minutes)")
    ap.add_argument("--caustic", action="store_true",
                    help="a caustic scene: Radiance climbs its caustic photon-map ladder only, and reads each point's "
                         "irradiance off the diffuse wall behind it (rtrace -I cannot see a caustic)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "vs_radiance")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--confidence", type=float, default=0.9)
    ap.add_argument("--ref-time", type=float, default=None, help="seconds of ppm-cl's reference run")
    ap.add_argument("--ref-repeats", type=int, default=None, help="repeats of each point in Radiance's reference")
    ap.add_argument("--agree-margin", type=float, default=0.1, help="share of points allowed below the confidence")
    a = ap.parse_args(argv)
    scene_path = a.scene.resolve()
    scene = load_scene(scene_path)
    if not scene.sensors:
        raise SystemExit(f"{scene_path}: no [[sensors]]: nothing to compare")
    name = scene.name or scene_path.stem
    out = a.out / name
    out.mkdir(parents=True, exist_ok=True)
    export = to_radiance(scene, out / "radiance")
    for n in export.notes:
        print(f"export note: {n}")
    tq = stats.norm.ppf(0.5 + a.confidence / 2)
    quick = a.quick
    diffuse = [] if a.caustic else DIFFUSE_LADDER[:4] if quick else DIFFUSE_LADDER
    cached = [] if a.caustic else CACHED_LADDER[:1] if quick else CACHED_LADDER
    caustic = (CAUSTIC_LADDER[:4] if quick else CAUSTIC_LADDER) if a.caustic else []
    ppm_times = QUICK_PPM_TIMES if quick else PPM_TIMES
    ref_time = a.ref_time or (60.0 if quick else 600.0)
    repeats = a.ref_repeats or (3 if quick else 4)

    # --- the reference ---------------------------------------------------------------------------
    closed = {s.name: scene_sensor_lux(scene, s) for s in scene.sensors}
    info = {}
    if all(v is not None for v in closed.values()):
        ref, ref_se = closed, {k: np.zeros_like(v) for k, v in closed.items()}
        info["reference"] = "closed form (ppm_cl/validation/sensor_closed_form.py)"
        ppm_long = rad_long = None
    else:
        if a.caustic:
            top = QUICK_CAUSTIC_REFERENCE if quick else CAUSTIC_REFERENCE
        else:
            top = QUICK_REFERENCE if quick else REFERENCE
        print(f"reference: ppm-cl {ref_time:g} s and Radiance {top.label()} x {repeats} repeats ...", flush=True)
        ppm_long = run_ppm(scene_path, out / "ppm-ref", ref_time, a.confidence, seed=1000, threads=a.threads)
        rad_long, (rad_se, rad_dof) = radiance_rung(export, scene, top, "Radiance", a.threads, repeats,
                                                   surface=a.caustic)
        agree_share, ref, ref_se, ppm_weight = [], {}, {}, []
        for k in ppm_long.lux:
            sp = ppm_long.bound[k] / tq                 # ppm-cl's standard error (bias included as a bound)
            sr = rad_se[k]
            # Radiance's interval from its repeats: Student-t with their degrees of freedom (2 for
            # three photon maps per point; many when the variance is pooled over the points)
            tr = stats.t.ppf(0.5 + a.confidence / 2, rad_dof[k])
            d = np.abs(ppm_long.lux[k] - rad_long.lux[k])
            ok = d <= np.sqrt(ppm_long.bound[k] ** 2 + (tr * sr) ** 2)
            use = ~ppm_long.flag[k]
            agree_share.append((ok[use].sum(), use.sum()))
            w1, w2 = 1.0 / np.maximum(sp, 1e-30) ** 2, 1.0 / np.maximum(sr, 1e-30) ** 2
            ref[k] = (w1 * ppm_long.lux[k] + w2 * rad_long.lux[k]) / (w1 + w2)
            ref_se[k] = 1.0 / np.sqrt(w1 + w2)
            ppm_weight.append(w1 / (w1 + w2))
        n_ok, n_all = map(sum, zip(*agree_share))
        share = n_ok / max(n_all, 1)
        info.update(reference=f"long runs agreeing: ppm-cl {ppm_long.seconds:.0f} s, Radiance {top.label()} x{repeats} "
                              f"({rad_long.seconds:.0f} s); {n_ok}/{n_all} unflagged points agree at {a.confidence:.0%}",
                    agree_share=share, ppm_weight=float(np.concatenate(ppm_weight).mean()))
        print(f"  ppm-cl {ppm_long.seconds:.1f} s, Radiance {rad_long.seconds:.1f} s: {n_ok}/{n_all} points agree "
              f"({share:.1%}) within the combined {a.confidence:.0%} bound", flush=True)
        if share < a.confidence - a.agree_margin:
            print(f"the long runs disagree on {1 - share:.0%} of the points: no reference (see {out})")
            write_points(out / f"{name}.points.csv", scene, ref, ref_se, rad_long, ppm_long)
            return 2
    lit = {k: v > 1e-3 * max(v.max(), 1e-30) for k, v in ref.items()}
    rel_se = float(np.concatenate([ref_se[k][lit[k]] / ref[k][lit[k]] for k in ref]).mean())
    info["reference_mean_relative_se"] = rel_se
    print(f"reference: {info['reference']}; its mean relative standard error {rel_se:.2%}", flush=True)

    # --- the ladders ------------------------------------------------------------------------------
    rungs: list[Rung] = []
    for s in diffuse:
        rungs.append(radiance_rung(export, scene, s, "Radiance -aa 0", a.threads)[0])
        print(f"  {rungs[-1].system:18s} {rungs[-1].label:32s} {rungs[-1].seconds:7.2f} s", flush=True)
    for s in cached:
        rungs.append(radiance_rung(export, scene, s, "Radiance cached", a.threads)[0])
        print(f"  {rungs[-1].system:18s} {rungs[-1].label:32s} {rungs[-1].seconds:7.2f} s", flush=True)
    for s in caustic:
        rungs.append(radiance_rung(export, scene, s, "Radiance pmap", a.threads, surface=True)[0])
        print(f"  {rungs[-1].system:18s} {rungs[-1].label:32s} {rungs[-1].seconds:7.2f} s", flush=True)
    for i, t in enumerate(ppm_times):
        rungs.append(run_ppm(scene_path, out / f"ppm-{t:g}", t, a.confidence, seed=1 + i, threads=a.threads))
        print(f"  {'ppm-cl':18s} {rungs[-1].label:32s} {rungs[-1].seconds:7.2f} s", flush=True)

    # --- report -----------------------------------------------------------------------------------
    table = ["| system | settings | wall s | mean rel. error | max rel. error | ppm-cl's mean rel. bound "
             f"| ppm-cl's {a.confidence:.0%} bound covers (all / unflagged) |",
             "|---|---|---|---|---|---|---|"]
    curves: dict[str, list] = {}
    for r in rungs:
        me, mx = errors(r, ref, lit)
        b = mean_rel_bound(r, ref, lit) if r.bound is not None else None
        curves.setdefault(r.system, []).append((r.seconds, me, mx, b))
        cov = "" if r.bound is None else "%.3f / %.3f" % coverage(r, ref, ref_se, lit, tq)
        table.append(f"| {r.system} | `{r.label}` | {r.seconds:.2f} | {pct(me)} | {pct(mx)} | "
                     f"{'' if b is None else pct(b)} | {cov} |")
    weight = (f"; ppm-cl's long run carries {info['ppm_weight']:.0%} of its weight (a bias common to ppm-cl's runs "
              f"is that much less visible)" if "ppm_weight" in info else "")
    lines = ["", f"Reference: {info['reference']}; mean relative standard error {pct(rel_se)}{weight}.", ""]
    for target in (0.05, 0.02):
        times = {k: time_to([(t, e) for t, e, _, _ in v], target) for k, v in curves.items()}
        ppm_t = times.get("ppm-cl")
        parts = []
        for k, t in times.items():
            parts.append(f"{k} {'not reached' if t is None else f'{t:.1f} s'}")
        ratio = ""
        best_rad = min((t for k, t in times.items() if k != "ppm-cl" and t is not None), default=None)
        if ppm_t and best_rad:
            ratio = f"; fastest Radiance / ppm-cl = {best_rad / ppm_t:.2f}"
        lines.append(f"- time to {target:.0%} mean relative error: " + ", ".join(parts) + ratio)
    text = "\n".join(table + lines)
    print(text)
    (out / f"{name}.md").write_text(f"### {name}\n\n{text}\n")
    (out / f"{name}.json").write_text(json.dumps({"info": info, "curves": curves}, indent=1))
    # per point: the long runs where they were made, else each system's most accurate rung
    best = {k: min((r for r in rungs if (r.system == "ppm-cl") == (k == "ppm-cl")), key=lambda r: errors(r, ref, lit)[0])
            for k in ("ppm-cl", "Radiance")}
    write_points(out / f"{name}.points.csv", scene, ref, ref_se, rad_long or best["Radiance"], ppm_long or best["ppm-cl"])
    chart(out / f"{name}.png", name, curves, rel_se)
    print(f"wrote {out / (name + '.png')}, {out / (name + '.md')}, {out / (name + '.points.csv')}")
    return 0


def write_points(path: Path, scene, ref, ref_se, rad: Rung, ppm: Rung) -> None:
    """Every point: the reference, Radiance's and ppm-cl's lux (and which runs, in the header)."""
    with path.open("w", newline="") as f:
        f.write(f"# radiance: {rad.system} {rad.label} ({rad.seconds:.1f} s); ppm-cl: {ppm.label} ({ppm.seconds:.1f} s)\n")
        w = csv.writer(f)
        w.writerow(["sensor", "point", "reference_lux", "reference_se_lux", "radiance_lux", "ppm_lux", "ppm_bound_lux",
                    "ppm_flag", "radiance_minus_ppm_lux", "within_ppm_bound"])
        for s in scene.sensors:
            k = s.name
            for i in range(len(ref[k])):
                d = rad.lux[k][i] - ppm.lux[k][i]
                w.writerow([k, i, f"{ref[k][i]:.6g}", f"{ref_se[k][i]:.3g}", f"{rad.lux[k][i]:.6g}",
                            f"{ppm.lux[k][i]:.6g}", f"{ppm.bound[k][i]:.3g}", int(ppm.flag[k][i]), f"{d:.4g}",
                            int(abs(d) <= ppm.bound[k][i])])


def chart(path: Path, name: str, curves: dict, rel_se: float) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5))
    colours = {"ppm-cl": "C0", "Radiance -aa 0": "C1", "Radiance cached": "C2", "Radiance pmap": "C3"}
    for k, v in curves.items():
        t = [x[0] for x in v]
        c = colours.get(k, None)
        ax.loglog(t, [x[1] for x in v], "o-", color=c, label=f"{k}: mean error")
        ax.loglog(t, [x[2] for x in v], "^:", color=c, alpha=0.6, label=f"{k}: max error")
        if k == "ppm-cl":
            ax.loglog(t, [x[3] for x in v], "s--", color=c, alpha=0.8, label="ppm-cl: its own mean bound (estimated)")
    for y in (0.05, 0.02):
        ax.axhline(y, color="grey", lw=0.6)
    if rel_se > 0:
        ax.axhline(rel_se, color="k", lw=0.6, ls="--", label="reference's own standard error")
    ax.set_xlabel("wall time, s (whole process)")
    ax.set_ylabel("relative error over the sensor points")
    ax.set_title(f"{name}: ppm-cl and Radiance against the reference")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
