#!/usr/bin/env python3
"""Calibration of the error bound: does the X % bound hold for X % of the pixels?

    python scripts/calibrate.py --quick          # ~2 min on 2 cores: passes 4..64, fewer combos
    python scripts/calibrate.py                  # passes 4..1024, every combo (3 seeds: ~40 min)
    python scripts/calibrate.py --quick --docs   # also write docs/img/calibration-quick.png
    python scripts/calibrate.py --fail [--quick] [--docs]   # the failure cases (fail-*.toml), maps
    python scripts/calibrate.py --framework-table  # docs/error-framework.md's point-plane table (~2 min)

For each scene with a reference -- ``point-plane`` and ``sphere-point`` (closed forms,
``ppm_cl.validation.closed_form``; sphere-point rendered with photon_slots = 16 so the photon mapper computes the
full bounce series) and ``cornell-diffuse`` (photon_slots = 16 too) against the Mitsuba EXR of ``scripts/reference.py``
(``--cornell-ref``, default the shipped ``scenes/ref/cornell-diffuse-64x48.exr``; skipped with a
message if absent) --
and for a one-at-a-time design around the default (radius schedule pppm/ppm, kernel
biweight/triweight/smoothstep, Laplacian radius scale 1/2/3), several seeds, it renders in
``--mode sppm`` (the default; the references are pixel averages) and after passes 4, 8, ..., N
computes, **from the same render**, the estimate at every confidence (50, 90, 95, 99 %) and for
both sample formulations (``paired``, ``pooled``) with ``ppm_cl.estimate.estimate``:

* ``coverage``: the fraction of covered pixels whose actual error |L_i - L| is within the bound
  |B_i| + E_i (luminance);
* ``centred``: the fraction with |L_i - B_i - L| <= E_i (the centred interval alone);
* ``ratio``: mean bound / mean actual error over the covered pixels (1 = a tight bound on average;
  a calibrated Gaussian 90 % interval would give about 2.06 for pure noise).

Against the Mitsuba reference the actual error includes the reference's own noise: there the
bound is widened to sqrt(bound^2 + (z se_ref)^2) (z the normal quantile at the confidence, se_ref
the reference's per-pixel standard error layer) -- at 16384 spp se_ref is ~0.3 % of L, small
next to the bounds measured here.

``--fail`` renders the purpose-built failure scenes instead (``scenes/fail-*.toml``, all with
closed forms, and ``point-plane`` as the control) and scores, at 90 % and 99 %, where the bound
fails (actual error > bound + the reference's own quadrature error) against two flags: the
renderer's ``ErrorEstimate.flagged()`` and ``ppm_cl.validation.diagnostics.suspect()`` (the curvature-ratio
detector proposed there); it writes ``fail.json``, ``fail.md`` and ``fail-maps.png`` (reference,
error / bound, the bounded-pixel map, the two flags), ``--docs`` copies the PNG to docs/img/.

Outputs in ``--out`` (default ``out/calibrate``): ``results.json`` (every row), ``table.md`` (the
summary, also printed) and ``coverage.png``; ``--docs`` copies the PNG to ``docs/img/``. Pixel
coverage fractions are over correlated pixels (photons are shared), so their scatter over seeds
(``sd`` in results.json) is the honest uncertainty, not a binomial one.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ppm_cl.validation import closed_form as analytic  # noqa: E402
from ppm_cl.estimate import estimate  # noqa: E402
from ppm_cl.render import Renderer  # noqa: E402
from ppm_cl.scene.format import load_scene  # noqa: E402

CONFIDENCES = (0.5, 0.9, 0.95, 0.99)
SAMPLES = ("paired", "pooled")
DEFAULT = {"radius_schedule": "pppm", "kernel": "biweight", "laplacian_radius_scale": 3.0}
CONFIGS = {                                     # one at a time around the default
    "default": {},
    "sched=ppm": {"radius_schedule": "ppm"},
    "kernel=triweight": {"kernel": "triweight"},
    "kernel=smoothstep": {"kernel": "smoothstep"},
    "lap-scale=1": {"laplacian_radius_scale": 1.0},
    "lap-scale=2": {"laplacian_radius_scale": 2.0},
}
SCENES = {
    # name: (resolution, photons per pass, extra render options)
    "point-plane": ((64, 64), 50_000, {}),
    "sphere-point": ((48, 48), 50_000, {"photon_slots": 16}),
    "cornell-diffuse": ((64, 48), 50_000, {"photon_slots": 16}),
}


def plan(quick: bool, seeds: int | None):
    """(scene, config names, seeds, max passes)."""
    if quick:
        return [("point-plane", list(CONFIGS), seeds or 3, 64),
                ("sphere-point", ["default", "sched=ppm", "lap-scale=1"], seeds or 2, 64),
                ("cornell-diffuse", ["default", "sched=ppm", "lap-scale=1"], seeds or 2, 64)]
    return [(s, list(CONFIGS), seeds or 3, 1024) for s in SCENES]


def reference(scene_name: str, res, cornell_ref: Path):
    """(L, se) luminance per pixel in the renderer's order; se = None for closed forms."""
    if scene_name == "cornell-diffuse":
        from ppm_cl.validation import references
        path = cornell_ref or references.shipped_reference(ROOT / "scenes" / f"{scene_name}.toml", res)
        try:
            L, se, _ = references.load_reference(path, ROOT / "scenes" / f"{scene_name}.toml", res)
        except FileNotFoundError:
            return None
        except ValueError as err:
            raise SystemExit(str(err)) from None
        return L, se
    scene = load_scene(ROOT / "scenes" / f"{scene_name}.toml", resolution=res)
    return analytic.reference_luminance(scene, res[0], res[1], "sppm"), None


def evaluate(r: Renderer, L, se, passes: int) -> list[dict]:
    rows = []
    for smp in SAMPLES:
        for c in CONFIDENCES:
            e = estimate(r.progressive, r.radiance_kernel.k2, c, smp, r.photon_bound)
            cov = e.covered
            Y, B, N, bound = e.radiance[cov, 3], e.bias[cov, 3], e.noise[cov, 3], e.bound[cov, 3]
            Lc = L[cov]
            if se is not None:
                z = stats.norm.ppf(0.5 + c / 2)
                bound = np.sqrt(bound ** 2 + (z * se[cov]) ** 2)
                N = np.sqrt(N ** 2 + (z * se[cov]) ** 2)
            err = np.abs(Y - Lc)
            rows.append({"passes": passes, "samples": smp, "confidence": c,
                         "coverage": float(np.mean(err <= bound)),
                         "centred": float(np.mean(np.abs(Y - B - Lc) <= N)),
                         "ratio": float(bound.mean() / max(err.mean(), 1e-300)),
                         "mean_error": float(err.mean()), "mean_bound": float(bound.mean()),
                         "flagged": float(e.flagged()[cov].mean())})
    return rows


def run(args) -> list[dict]:
    """Every combo of the plan; rows are saved to ``out/results.json`` after each render, and
    with ``--resume`` the combos already there are skipped (a long run survives interruption)."""
    path = args.out / "results.json"
    out_rows = json.loads(path.read_text())["rows"] if (args.resume and path.is_file()) else []
    done = {(r["scene"], r["config"], r["seed"]) for r in out_rows}
    t_start = time.perf_counter()
    for scene_name, configs, n_seeds, max_passes in plan(args.quick, args.seeds):
        res, photons, extra = SCENES[scene_name]
        ref = reference(scene_name, res, args.cornell_ref)
        if ref is None:
            from ppm_cl.validation import references
            path = args.cornell_ref or references.shipped_reference(ROOT / "scenes" / f"{scene_name}.toml", res)
            print(f"{scene_name}: no reference at {path}: skipped (make one with "
                  f"{references.make_command(f'scenes/{scene_name}.toml', path, res)})")
            continue
        L, se = ref
        checkpoints = {2 ** k for k in range(2, 11) if 2 ** k <= max_passes}
        for cname in configs:
            opts = {**DEFAULT, **CONFIGS[cname], **extra}
            for seed in range(1, n_seeds + 1):
                if (scene_name, cname, seed) in done:
                    continue
                t0 = time.perf_counter()
                r = Renderer(ROOT / "scenes" / f"{scene_name}.toml", passes=max_passes, photons_per_pass=photons,
                             resolution=res, seed=seed, **opts)
                for j in range(1, max_passes + 1):
                    r.step()
                    if j in checkpoints:
                        for row in evaluate(r, L, se, j):
                            out_rows.append({"scene": scene_name, "config": cname, "seed": seed, **row})
                path.write_text(json.dumps({"quick": args.quick, "rows": out_rows}))
                print(f"{scene_name:16s} {cname:18s} seed {seed}: {max_passes} passes in "
                      f"{time.perf_counter() - t0:5.1f} s (total {time.perf_counter() - t_start:6.1f} s)", flush=True)
    return out_rows


# --- summaries ------------------------------------------------------------------------------------
def aggregate(rows):
    """Mean and sd over seeds per (scene, config, samples, passes, confidence)."""
    groups = {}
    for r in rows:
        k = (r["scene"], r["config"], r["samples"], r["passes"], r["confidence"])
        groups.setdefault(k, []).append(r)
    out = {}
    for k, rs in groups.items():
        out[k] = {m: (float(np.mean([r[m] for r in rs])), float(np.std([r[m] for r in rs])))
                  for m in ("coverage", "centred", "ratio", "flagged", "mean_error", "mean_bound")}
        out[k]["n"] = len(rs)
    return out


def table(agg, passes_list) -> str:
    lines = []
    scenes = sorted({k[0] for k in agg}, key=list(SCENES).index)
    for P in passes_list:
        lines.append(f"\n**After {P} passes** (sppm; coverage of the bound |B|+E / of the centred interval E, "
                     f"mean over seeds; ratio = mean bound / mean actual error at 90 %)\n")
        lines.append("| scene | config | samples | 50 % | 90 % | 95 % | 99 % | ratio @90 |")
        lines.append("|---|---|---|---|---|---|---|---|")
        for s in scenes:
            for cname in CONFIGS:
                for smp in SAMPLES:
                    ks = [(s, cname, smp, P, c) for c in CONFIDENCES]
                    if not all(k in agg for k in ks):
                        continue
                    cells = [f"{agg[k]['coverage'][0]:.2f} / {agg[k]['centred'][0]:.2f}" for k in ks]
                    ratio = agg[(s, cname, smp, P, 0.9)]["ratio"][0]
                    lines.append(f"| {s} | {cname} | {smp} | " + " | ".join(cells) + f" | {ratio:.2f} |")
    return "\n".join(lines) + "\n"


def save_png(fig, path, dpi=72):
    """Save and quantise to a 256-colour palette (charts stay well under 200 KB for docs/img)."""
    from PIL import Image
    fig.savefig(path, dpi=dpi)
    Image.open(path).convert("RGB").quantize(256, dither=Image.Dither.NONE).save(path, optimize=True)


def plot(agg, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({k[0] for k in agg}, key=list(SCENES).index)
    fig, axes = plt.subplots(2, max(3, len(scenes)), figsize=(12, 6.6), squeeze=False)
    colors = dict(zip(CONFIDENCES, ("tab:blue", "tab:orange", "tab:green", "tab:red")))

    def series(s, cname, smp, c, m):
        ks = sorted(k for k in agg if k[:3] == (s, cname, smp) and k[4] == c)
        return np.array([k[3] for k in ks]), np.array([agg[k][m][0] for k in ks])

    for ax, s in zip(axes[0], scenes):
        for c in CONFIDENCES:
            x, y = series(s, "default", "paired", c, "coverage")
            ax.plot(x, y, "-o", ms=3, color=colors[c], label=f"{int(c * 100)} % bound")
            x, y = series(s, "default", "paired", c, "centred")
            ax.plot(x, y, "--", color=colors[c], alpha=0.7)
            ax.axhline(c, color=colors[c], lw=0.8, ls=":")
        ax.set_xscale("log", base=2)
        ax.set_ylim(0.3, 1.01)
        ax.set_title(f"{s} (default; dashed: centred)", fontsize=9)
        ax.set_xlabel("passes")
    axes[0][0].set_ylabel("fraction of pixels inside")
    axes[0][0].legend(fontsize=7, loc="lower right")
    # bottom: point-plane (or the first scene) variations at 90 %
    s = "point-plane" if "point-plane" in scenes else scenes[0]
    lap = (("lap-scale=1", "tab:red"), ("lap-scale=2", "tab:orange"), ("default", "tab:blue"))
    lab = lambda c: "lap-scale=3" if c == "default" else c  # noqa: E731
    ax = axes[1][0]
    for cname, col in lap:
        for smp, ls in (("paired", "-"), ("pooled", "--")):
            x, y = series(s, cname, smp, 0.9, "centred")
            if len(x):
                ax.plot(x, y, ls, color=col, label=f"{lab(cname)} {smp}")
    ax.axhline(0.9, color="k", lw=0.8, ls=":")
    ax.set_title(f"{s} @90 %: centred interval, paired vs pooled", fontsize=9)
    ax.legend(fontsize=7)
    ax = axes[1][1]
    for cname, col in lap:
        x, y = series(s, cname, "paired", 0.9, "coverage")
        if len(x):
            ax.plot(x, y, "-o", ms=3, color=col, label=f"{lab(cname)} bound")
    ax.axhline(0.9, color="k", lw=0.8, ls=":")
    ax.set_title(f"{s} @90 %: bound |B|+E, Laplacian radius scale", fontsize=9)
    ax.legend(fontsize=7)
    ax = axes[1][2]
    for cname in ("default", "sched=ppm", "kernel=triweight", "kernel=smoothstep"):
        x, y = series(s, cname, "paired", 0.9, "coverage")
        if len(x):
            ax.plot(x, y, "-o", ms=3, label=cname)
    ax.axhline(0.9, color="k", lw=0.8, ls=":")
    ax.set_title(f"{s} @90 %: schedule and kernel (bound)", fontsize=9)
    ax.legend(fontsize=7)
    for ax in axes[1]:
        ax.set_xscale("log", base=2)
        ax.set_xlabel("passes")
        ax.set_ylim(0.3, 1.01)
    for ax in axes.ravel()[len(scenes):3]:
        ax.axis("off")
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


# --- the failure cases ----------------------------------------------------------------------------
FAIL_SCENES = {"fail-shadow": (64, 64), "fail-caustic": (64, 64), "fail-tiny-light": (64, 48),
               "fail-stripes": (64, 64), "point-plane": (64, 64)}


def run_fail(args):
    from ppm_cl.validation import diagnostics as D

    quick = args.quick
    checks = (16, 64) if quick else (16, 64, 256)
    n_seeds = args.seeds or (1 if quick else 3)
    rows, maps, light_px = [], {}, []
    t_start = time.perf_counter()
    for name, res in FAIL_SCENES.items():
        W, H = res
        scene = load_scene(ROOT / "scenes" / f"{name}.toml", resolution=res)
        L, Lerr = analytic.reference_luminance(scene, W, H, "sppm", return_error=True)
        band = D.edge_band(L, (H, W))
        lights = np.flatnonzero(analytic.luminance(analytic.emitter_coverage(scene, W, H)).ravel() > 0)
        for seed in range(1, n_seeds + 1):
            r = Renderer(ROOT / "scenes" / f"{name}.toml", passes=max(checks), photons_per_pass=50_000,
                         resolution=res, seed=seed, **DEFAULT)
            for j in range(1, max(checks) + 1):
                r.step()
                if j not in checks:
                    continue
                for c in (0.9, 0.99):
                    e = estimate(r.progressive, r.radiance_kernel.k2, c, "paired", r.photon_bound)
                    miss = D.misses(e, L, Lerr)
                    sus = D.suspect(r.progressive, e, r.radiance_kernel.k2, (H, W))
                    for flag_name, flag in (("flagged()", e.flagged()), ("suspect()", sus)):
                        sc = D.score(flag, miss, e.covered)
                        inb, offb = band & e.covered, ~band & e.covered
                        sc["flag_in_band"] = float(flag[inb].mean()) if inb.any() else float("nan")
                        sc["flag_off_band"] = float(flag[offb].mean()) if offb.any() else float("nan")
                        rows.append({"scene": name, "seed": seed, "passes": j, "confidence": c, "flag": flag_name, **sc,
                                     "coverage": float(1 - miss[e.covered].mean()),
                                     "miss_in_band": float(miss[inb].mean()) if inb.any() else float("nan"),
                                     "miss_off_band": float(miss[offb].mean()) if offb.any() else float("nan")})
                    for p in lights:
                        light_px.append({"scene": name, "seed": seed, "passes": j, "confidence": c, "pixel": int(p),
                                         "L": float(L[p]), "Y": float(e.radiance[p, 3]), "bound": float(e.bound[p, 3])})
                    if seed == 1 and j == max(checks):
                        maps[(name, c)] = {"L": L, "Y": e.radiance[:, 3].copy(), "bound": e.bound[:, 3].copy(),
                                           "Lerr": Lerr, "miss": miss, "flagged": e.flagged(), "suspect": sus,
                                           "covered": e.covered, "shape": (H, W)}
            print(f"{name:16s} seed {seed}: {max(checks)} passes (total {time.perf_counter() - t_start:5.1f} s)", flush=True)
    return rows, maps, light_px


def fail_table(rows) -> str:
    keys = sorted({(r["scene"], r["passes"], r["confidence"], r["flag"]) for r in rows},
                  key=lambda k: (list(FAIL_SCENES).index(k[0]), k[1], k[2], k[3]))
    lines = ["| scene | passes | conf. | coverage | outside, in edge band / off | flag | flagged | in edge band / off "
             "| recall | outside, flagged / unflagged |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for k in keys:
        rs = [r for r in rows if (r["scene"], r["passes"], r["confidence"], r["flag"]) == k]
        def m(f):
            v = np.array([r[f] for r in rs], float)
            return float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
        lines.append(f"| {k[0]} | {k[1]} | {int(k[2] * 100)} % | {m('coverage'):.3f} | "
                     f"{m('miss_in_band'):.3f} / {m('miss_off_band'):.3f} | {k[3]} | {m('flagged'):.3f} | "
                     f"{m('flag_in_band'):.2f} / {m('flag_off_band'):.3f} | {m('recall'):.2f} | "
                     f"{m('miss_flagged'):.3f} / {m('miss_unflagged'):.3f} |")
    return "\n".join(lines) + "\n"


def fail_plot(maps, path: Path, confidence: float = 0.9):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    names = [n for n in FAIL_SCENES if (n, confidence) in maps]
    fig, axes = plt.subplots(len(names), 5, figsize=(11, 2.25 * len(names)), squeeze=False)
    cm3 = ListedColormap(["#ffffff", "#999999", "#d62728", "#1f4e99"])
    for row, name in zip(axes, names):
        m, m99 = maps[(name, confidence)], maps.get((name, 0.99))
        H, W = m["shape"]
        im = lambda a: np.asarray(a, float).reshape(H, W)  # noqa: E731
        L = im(m["L"])
        row[0].imshow(np.clip(L / np.percentile(L, 99.5), 0, 1) ** (1 / 2.2), cmap="gray")
        row[0].set_ylabel(name, fontsize=8)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.abs(im(m["Y"]) - L) / (im(m["bound"]) + im(m["Lerr"]))
        a = row[1].imshow(np.log10(np.clip(ratio, 1e-2, 1e2)), cmap="RdBu_r", vmin=-2, vmax=2)
        fig.colorbar(a, ax=row[1], fraction=0.046, pad=0.02).ax.tick_params(labelsize=6)
        cls = np.zeros((H, W))
        cls[im(m["miss"]) > 0] = 1
        if m99 is not None:
            cls[im(m99["miss"]) > 0] = 2
        cls[~(im(m["covered"]) > 0)] = 3
        row[2].imshow(cls, cmap=cm3, vmin=0, vmax=3, interpolation="nearest")
        row[3].imshow(im(m["flagged"]), cmap="gray_r", vmin=0, vmax=1, interpolation="nearest")
        row[4].imshow(im(m["suspect"]), cmap="gray_r", vmin=0, vmax=1, interpolation="nearest")
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    titles = ["reference", "log10 |error| / bound (90 %)", "outside 90 % (grey), 99 % (red)",
              "ErrorEstimate.flagged()", "diagnostics.suspect()"]
    for ax, t in zip(axes[0], titles):
        ax.set_title(t, fontsize=8)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)


def main_fail(a) -> int:
    t0 = time.perf_counter()
    rows, maps, light_px = run_fail(a)
    (a.out / "fail.json").write_text(json.dumps({"quick": a.quick, "rows": rows, "light_pixels": light_px}))
    md = fail_table(rows)
    if light_px:
        md += "\n**Pixels that see the tiny light** (fail-tiny-light): reference, estimate, bound\n\n"
        md += "| seed | passes | conf. | pixel | L | estimate | bound | inside |\n|---|---|---|---|---|---|---|---|\n"
        for p in light_px:
            md += (f"| {p['seed']} | {p['passes']} | {int(p['confidence'] * 100)} % | {p['pixel']} | {p['L']:.1f} | "
                   f"{p['Y']:.1f} | {p['bound']:.1f} | {abs(p['Y'] - p['L']) <= p['bound']} |\n")
    print(md)
    (a.out / "fail.md").write_text(md)
    fail_plot(maps, a.out / "fail-maps.png")
    if a.docs:
        img = ROOT / "docs" / "img"
        img.mkdir(parents=True, exist_ok=True)
        shutil.copy(a.out / "fail-maps.png", img / "fail-maps.png")
    print(f"wrote {a.out}/fail.json, fail.md, fail-maps.png in {time.perf_counter() - t0:.0f} s")
    return 0


def main_framework_table(a) -> int:
    """docs/error-framework.md's table: point-plane at 128 x 128, 100k photons a pass, seed 1, default
    options, radius schedules global (pppm) and per-pixel (ppm); coverage of the bound and of the
    centred interval at 50/90/95/99 % after 4, 16, 64, 256 passes (~1-2 min on 2 cores)."""
    res, checks = (128, 128), (4, 16, 64, 256)
    L, _ = reference("point-plane", res, None)
    lines = ["| schedule | passes | 50 % | 90 % | 95 % | 99 % |", "|---|---|---|---|---|---|"]
    t0 = time.perf_counter()
    for sched in ("pppm", "ppm"):
        r = Renderer(ROOT / "scenes" / "point-plane.toml", passes=max(checks), photons_per_pass=100_000,
                     resolution=res, seed=1, radius_schedule=sched)
        for j in range(1, max(checks) + 1):
            r.step()
            if j in checks:
                rows = {row["confidence"]: row for row in evaluate(r, L, None, j) if row["samples"] == "paired"}
                lines.append(f"| {sched} | {j} | " + " | ".join(
                    f"{rows[c]['coverage']:.3f} ({rows[c]['centred']:.3f})" for c in CONFIDENCES) + " |")
        print(f"{sched}: R_1 = {float(np.sqrt(r.state.r1_sq[0])):.4f}, {max(checks)} passes "
              f"(total {time.perf_counter() - t0:.0f} s)", flush=True)
    md = "\n".join(lines) + "\n"
    print(md)
    (a.out / "framework-table.md").write_text(md)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="coverage of the error bound against references")
    ap.add_argument("--quick", action="store_true", help="passes up to 64 and fewer combos (~2 min)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per combo (default 3; quick 3/2)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "calibrate")
    ap.add_argument("--cornell-ref", type=Path, default=None,
                    help="Mitsuba reference EXR (default: scenes/ref/cornell-diffuse-64x48.exr, shipped)")
    ap.add_argument("--docs", action="store_true", help="copy the chart to docs/img/calibration-{quick,full}.png")
    ap.add_argument("--from-json", type=Path, default=None, help="redo table and plot from a results.json")
    ap.add_argument("--fail", action="store_true", help="the failure scenes (fail-*.toml) and the flags instead")
    ap.add_argument("--resume", action="store_true", help="keep the combos already in OUT/results.json")
    ap.add_argument("--framework-table", action="store_true",
                    help="only docs/error-framework.md's point-plane table (128x128, 100k photons, seed 1)")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.framework_table:
        return main_framework_table(a)
    if a.fail:
        return main_fail(a)
    t0 = time.perf_counter()
    if a.from_json:
        rows = json.loads(a.from_json.read_text())["rows"]
    else:
        rows = run(a)
        (a.out / "results.json").write_text(json.dumps({"quick": a.quick, "rows": rows}))
    agg = aggregate(rows)
    passes = sorted({k[3] for k in agg})
    show = [p for p in (16, 64, 256, 1024) if p in passes] or passes[-1:]
    md = table(agg, show)
    print(md)
    (a.out / "table.md").write_text(md)
    plot(agg, a.out / "coverage.png")
    if a.docs:
        tag = "quick" if (a.quick or max(passes) <= 64) else "full"
        img = ROOT / "docs" / "img"
        img.mkdir(parents=True, exist_ok=True)
        shutil.copy(a.out / "coverage.png", img / f"calibration-{tag}.png")
    print(f"wrote {a.out}/results.json, table.md, coverage.png in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
