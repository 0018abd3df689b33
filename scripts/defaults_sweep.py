#!/usr/bin/env python3
"""Photons per pass and the initial radius: actual error against time for several settings.

    python scripts/defaults_sweep.py --quick            # ~15 min on 2 cores
    python scripts/defaults_sweep.py --quick --docs     # also docs/img/defaults-sweep-quick.png
    python scripts/defaults_sweep.py --scenes cornell-diffuse sphere-point --budget 6

What the two options trade (docs/performance.md, "Defaults by measurement"). The initial radius
comes from ``radius_photons`` = k, the photons of one pass in a disc on average, so with N photons
a pass R_1^2 ~ k / N, and the pppm schedule shrinks it as R_i^2 ~ R_1^2 i^(alpha - 1). After M = N i
photons in all, with alpha = 2/3,

    R_i^2 ~ k / (N^(2/3) M^(1/3)),   bias^2 ~ R^4 ~ u^2 M^(-2/3),   variance ~ 1 / (M R^2) ~ M^(-2/3) / u,

with u = k / N^(2/3): at equal photons in all the density estimate's error depends on N and k only
through u. So each row of ``SETTINGS`` either keeps u at the default's (k scaled as N^(2/3): what
more photons per pass buy is then only the per-pass costs that do not depend on N -- eye pass,
gather, statistics -- spread over more photons, against fewer passes, i.e. fewer eye samples per
pixel and a coarser stop), or moves u at the default N (the bias/noise balance itself).

Each scene is rendered with every setting at once, in this process, interleaved (the setting
whose clock is furthest behind runs the next pass), so load from other work falls on all alike;
the clock is the process's CPU time over 2 (the renderer's threads; on a loaded machine a
steadier estimate of a quiet machine's wall time than the wall clock, which is recorded too; it
counts single-threaded host work at half its wall time) spent in ``Renderer.step`` -- the passes with their statistics and estimate, not the pilot passes nor the
error measurement. Per pass it records that clock and the RMSE of the luminance against the
scene's reference (and RGB RMSE and relative MSE for the pbrt-referenced scenes, the metrics of
``scripts/vs_pbrt.py``); the table gives each setting's RMSE at the budget's end and at half of
it (log-log interpolation between passes), relative to the default's, and the geometric mean of
those ratios over the scenes. References: pbrt-v4 SPPM's 1024-iteration renders (smallppm's from
the shared bench folder, cornell-caustics' in scenes/pbrt), the shipped Mitsuba EXR for
cornell-diffuse (pixels that see the lamp left out, as in scripts/speed_accuracy.py), closed forms
for sphere-point and fail-caustic. Writes ``OUT/defaults.{json,md,png}``.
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
sys.path.insert(0, str(ROOT / "scripts"))

from pbrt_curve import luminance, metrics, read_rgb  # noqa: E402
from ppm_cl.options import RenderOptions  # noqa: E402
from ppm_cl.render import Renderer  # noqa: E402
from ppm_cl.validation.interleave import Clock, interleaved  # noqa: E402

DEFAULT_N = RenderOptions.__dataclass_fields__["photons_per_pass"].default
DEFAULT_K = RenderOptions.__dataclass_fields__["radius_photons"].default


def k_at(n: int, u_factor: float = 1.0) -> float:
    """radius_photons that keeps u = k / N^(2/3) at ``u_factor`` times the defaults' value."""
    return u_factor * DEFAULT_K * (n / DEFAULT_N) ** (2.0 / 3.0)


def setting_label(n: int, u_factor: float) -> str:
    size = f"{n / 1e6:g}M" if n >= 1_000_000 else f"{n // 1000}k"
    return f"{size}, u x{u_factor:g}" + (" (default)" if n == DEFAULT_N and u_factor == 1.0 else "")


#: (label, photons_per_pass, radius_photons): photons per pass at the default u, and u at the
#: default photons per pass (multiples of the defaults)
SETTINGS = [(setting_label(int(f * DEFAULT_N), u), int(f * DEFAULT_N), k_at(int(f * DEFAULT_N), u))
            for f, u in ((0.5, 1.0), (1.0, 1.0), (2.0, 1.0), (5.0, 1.0), (10.0, 1.0), (1.0, 0.5), (1.0, 2.0))]
DEFAULT_LABEL = setting_label(DEFAULT_N, 1.0)

#: name: (resolution, options besides the swept ones, reference kind, CPU budget factor)
SCENES = {
    "smallppm": ((512, 384), {}, "pbrt", 2.0),
    "cornell-caustics": ((256, 192), {"photon_slots": 16}, "pbrt", 2.0),
    "cornell-diffuse": ((64, 48), {"photon_slots": 16}, "mitsuba", 0.5),
    "sphere-point": ((128, 128), {"photon_slots": 16}, "closed", 1.0),
    "fail-caustic": ((64, 64), {}, "closed", 0.5),
}


def reference(name: str, res, kind: str, bench: Path):
    """(reference RGB (H, W, 3) or None, reference luminance (P,), mask of the pixels measured)."""
    W, H = res
    if kind == "pbrt":
        path = (bench / "smallppm_pbrt4_sppm_1024x200k.exr" if name == "smallppm"
                else ROOT / "scenes" / "pbrt" / f"{name}_pbrt4_sppm_1024x200k.exr")
        if not path.exists():
            raise SystemExit(f"{path}: the pbrt-v4 reference of {name} is missing")
        rgb = read_rgb(path)
        return rgb, luminance(rgb).reshape(-1), np.ones(W * H, bool)
    from speed_accuracy import term_reference
    L, _ = term_reference(name, res, None)
    mask = L <= 5.0 * L.mean() if kind == "mitsuba" else np.ones(len(L), bool)     # the lamp left out
    return None, L, mask


class Run:
    """One setting's renderer and its per-pass rows (the CPU/2 clock, wall, the metrics)."""

    clock = property(lambda self: self.timer.clock)
    wall = property(lambda self: self.timer.wall)

    def __init__(self, name, res, extra, n, k, seed, ref):
        self.res, self.ref, self.rows = res, ref, []
        self.timer = Clock()
        self.r = Renderer(ROOT / "scenes" / f"{name}.toml", resolution=res, photons_per_pass=n, radius_photons=k,
                          seed=seed, passes=1_000_000, **extra)

    def step(self) -> None:
        rgb_ref, L, mask = self.ref
        W, H = self.res
        self.timer.time(self.r.step)
        img = self.r.progressive.radiance()
        row = {"pass": self.r.state.passes, "cpu2": self.clock, "wall": self.wall,
               "rmse_luminance": float(np.sqrt(np.mean((img[mask, 3] - L[mask]) ** 2)))}
        if rgb_ref is not None:
            m = metrics(img[:, :3].reshape(H, W, 3), rgb_ref)
            row.update(rmse=m["rmse"], relmse=m["relmse"])
        self.rows.append(row)


def at(rows, t: float, clock: str = "cpu2", metric: str = "rmse_luminance") -> float:
    """``metric`` at ``clock`` = t, log-log between passes (clamped to the run's ends)."""
    x = np.log([q[clock] for q in rows])
    y = np.log([max(q[metric], 1e-300) for q in rows])
    return float(np.exp(np.interp(np.log(t), x, y)))


def summary(data: dict) -> str:
    """Per setting and scene the RMSE relative to the default's at the end of the CPU/2 budget and,
    in brackets, at equal wall time (the earliest end of the scene's runs): the settings ran
    interleaved, so the wall clock shared the load alike; the geometric means over the scenes."""
    scenes = list(data["scenes"])
    base = data.get("default_label", DEFAULT_LABEL)
    labels = list(dict.fromkeys(lab for s in scenes for lab in data["scenes"][s]["runs"]))
    lines = [f"RMSE of the luminance relative to the default ({base}) at the end of each scene's CPU/2 "
             f"budget (and at equal wall time); seed {data['seed']}", "",
             "| setting | " + " | ".join(scenes) + " | geometric mean (CPU/2) | geometric mean (wall) |",
             "|---|" + "---|" * (len(scenes) + 2)]
    for lab in labels:
        cells, g_cpu, g_wall = [], [], []
        for s in scenes:
            runs, T = data["scenes"][s]["runs"], data["scenes"][s]["budget"]
            if lab not in runs:
                cells.append("-")
                continue
            Tw = min(r["rows"][-1]["wall"] for r in runs.values())
            rc = at(runs[lab]["rows"], T) / at(runs[base]["rows"], T)
            rw = at(runs[lab]["rows"], Tw, "wall") / at(runs[base]["rows"], Tw, "wall")
            g_cpu.append(rc)
            g_wall.append(rw)
            cells.append(f"{rc:.3f} ({rw:.3f}), {runs[lab]['rows'][-1]['pass']} passes")
        gm = lambda v: f"{np.exp(np.mean(np.log(v))):.3f}" if v else "-"  # noqa: E731
        lines.append(f"| {lab} | " + " | ".join(cells) + f" | {gm(g_cpu)} | {gm(g_wall)} |")
    lines += ["", "Absolute RMSE (luminance) of the default at the end: " + ", ".join(
        f"{s} {at(data['scenes'][s]['runs'][base]['rows'], data['scenes'][s]['budget']):.5f}"
        f" at {data['scenes'][s]['budget']:.1f} CPU/2 s" for s in scenes)]
    return "\n".join(lines) + "\n"


def chart(data: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    scenes = list(data["scenes"])
    fig, axes = plt.subplots(1, len(scenes), figsize=(3.3 * len(scenes), 3.2), squeeze=False)
    for ax, s in zip(axes[0], scenes):
        base = data.get("default_label", DEFAULT_LABEL)
        for lab, run in data["scenes"][s]["runs"].items():
            rows = run["rows"]
            ax.loglog([q["cpu2"] for q in rows], [q["rmse_luminance"] for q in rows],
                      "-" if "u x1" in lab else "--", lw=2.0 if lab == base else 1.0, label=lab)
        ax.set_title(s, fontsize=9)
        ax.set_xlabel("CPU s / 2")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("RMSE (luminance)")
    axes[0][-1].legend(fontsize=6)
    fig.suptitle("photons per pass and radius_photons: error against time (solid: u = k / N^(2/3) as the default's)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="budget 8 CPU s per unit (default 30)")
    ap.add_argument("--budget", type=float, default=None, help="CPU/2 seconds per render per unit of SCENES' factor")
    ap.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    ap.add_argument("--settings", nargs="+", default=None, help="labels of SETTINGS to run (default all)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--bench", type=Path, default=ROOT.parent / "shared" / "bench")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "defaults")
    ap.add_argument("--docs", action="store_true")
    ap.add_argument("--from-json", type=Path, nargs="+", default=None,
                    help="only summarise and redraw these runs (merged: same scenes, more settings)")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    if a.from_json:
        parts = [json.loads(p.read_text()) for p in a.from_json]
        data = parts[0]
        for extra in parts[1:]:             # runs of other settings of the same scenes, merged in
            for name, entry in extra["scenes"].items():
                data["scenes"].setdefault(name, entry)["runs"].update(entry["runs"])
        data.setdefault("default_label", next(lab for lab in next(iter(data["scenes"].values()))["runs"]
                                              if lab.endswith("(default)")))
    else:
        unit = a.budget or (8.0 if a.quick else 30.0)
        chosen = [s for s in SETTINGS if a.settings is None or s[0] in a.settings or s[0] == DEFAULT_LABEL]
        data = {"seed": a.seed, "unit": unit, "default_label": DEFAULT_LABEL, "scenes": {}}
        t0 = time.perf_counter()
        for name in a.scenes:
            res, extra, kind, factor = SCENES[name]
            ref = reference(name, res, kind, a.bench)
            entry = data["scenes"][name] = {"budget": unit * factor, "res": list(res), "runs": {}}
            runs = {label: Run(name, res, extra, n, k, a.seed, ref) for label, n, k in chosen}
            interleaved(runs, unit * factor)
            for label, run in runs.items():
                entry["runs"][label] = {"rows": run.rows}
                last = run.rows[-1]
                print(f"{name} {label}: {last['pass']} passes, RMSE {last['rmse_luminance']:.5f} at "
                      f"{last['cpu2']:.1f} CPU/2 s ({last['wall']:.1f} wall s)  [{time.perf_counter() - t0:.0f} s]",
                      flush=True)
            del runs
            (a.out / "defaults.json").write_text(json.dumps(data))
    md = summary(data)
    print(md)
    (a.out / "defaults.md").write_text(md)
    chart(data, a.out / "defaults.png")
    if a.docs:
        shutil.copy(a.out / "defaults.png", ROOT / "docs" / "img" / f"defaults-sweep{'-quick' if a.quick else ''}.png")
    print(f"wrote {a.out}/defaults.json, .md, .png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
