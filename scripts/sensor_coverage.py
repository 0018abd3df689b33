"""Coverage of the sensor bound against closed forms: seeds x points, at 90 % and 95 %.

For each case, renders ``--seeds`` seeds of a closed-form sensor scene (``scenes/sensor-*.toml``)
and counts the points whose true value lies within their bound ``|E - E_true| <= bound`` at each
confidence; points flagged by the bias model (``curvature`` or ``cut``) are counted apart.
Neighbouring points share photons (their discs overlap while the radius exceeds half the
spacing), so the points of one render are not independent: the standard error of the coverage is
taken from the spread of the per-seed coverages (seeds are independent), not from the binomial
formula over all points. Prints a table (case, seeds x points, coverage at each level with its
standard error, flagged share, and the share of seeds whose E_avg, E_min, E_max and U0 intervals
hold the true value at 90 / 95 %) and with ``--json`` writes it.

    python scripts/sensor_coverage.py --quick          # 12 seeds per case, ~1 min on 2 cores
    python scripts/sensor_coverage.py --seeds 60       # the numbers in docs/sensors.md
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ppm_cl.render import Renderer
from ppm_cl.validation import sensor_closed_form as C

LEVELS = (0.9, 0.95)


def truth(case: str, r) -> np.ndarray:
    ss = r.sensor_set
    x, n = ss.world, ss.normals
    light = r.scene.lights[0]
    if case.startswith("point"):
        return C.point_irradiance(x, n, light.position, light.intensity[0])
    if case.startswith("spot"):
        return C.spot_irradiance(x, n, light.position, light.direction, light.intensity[0], light.cos_cone(),
                                 light.falloff)
    if case.startswith("area"):
        t = light.triangles
        c0 = t[0][0]                                  # a quad light: triangles (v0, v1, v2), (v0, v2, v3)
        u, v = t[0][1] - t[0][0], t[1][2] - t[1][0]
        return C.parallel_rectangle_irradiance(x, c0, u, v, light.radiance[0])
    if case.startswith("luminaire"):
        return C.luminaire_irradiance(x, n, light)
    if case.startswith("sphere"):
        e = C.point_irradiance(x, n, light.position, light.intensity[0])
        ind = C.sphere_indirect_irradiance(light.intensity[0], 1.0, 0.5, bounces=r.options.photon_slots - 1)
        return e + ind
    raise KeyError(case)


CASES = {
    # name: (scene, options)
    "point/photons": ("scenes/sensor-point.toml", dict(sensor_direct="photons", photons_per_pass=20000)),
    "spot/photons": ("scenes/sensor-spot.toml", dict(sensor_direct="photons", photons_per_pass=20000)),
    "area/shadow-rays": ("scenes/sensor-area.toml", dict(photons_per_pass=2000, sensor_area_samples=4)),
    "area/photons": ("scenes/sensor-area.toml", dict(sensor_direct="photons", photons_per_pass=20000)),
    "luminaire/photons": ("scenes/sensor-luminaire.toml", dict(sensor_direct="photons", photons_per_pass=20000)),
    "sphere/shadow-rays": ("scenes/sensor-sphere.toml", dict(photons_per_pass=20000)),
}


def run_case(case: str, seeds: int, passes: int) -> dict:
    scene, kw = CASES[case]
    hits = {c: [] for c in LEVELS}
    hits_all = {c: [] for c in LEVELS}
    flagged, npts = [], 0
    summ = {k: {c: [] for c in LEVELS} for k in ("E_avg", "E_min", "E_max", "U0")}
    for seed in range(1, seeds + 1):
        r = Renderer(scene, image=False, seed=seed, passes=passes, **kw)
        for _ in range(passes):
            r.step()
        E = truth(case, r)
        ng = r.sensor_set.sensors[0].n_grid
        true = {"E_avg": E[:ng].mean(), "E_min": E[:ng].min(), "E_max": E[:ng].max()}
        true["U0"] = true["E_min"] / true["E_avg"]
        for c in LEVELS:
            object.__setattr__(r.options, "confidence", c)
            sm = r.sensors.summary(0)
            for k in summ:
                summ[k][c].append(sm[k]["low"] <= true[k] <= sm[k]["high"])
        for c in LEVELS:
            pt = r.sensors.points(confidence=c)
            ok = np.abs(pt.E - E) <= pt.bound
            keep = ~pt.flagged
            hits[c].append(ok[keep].mean() if keep.any() else np.nan)
            hits_all[c].append(ok.mean())
        flagged.append(pt.flagged.mean())
        npts = len(E)
    out = {"case": case, "seeds": seeds, "points": npts, "passes": passes, "flagged": float(np.mean(flagged))}
    for c in LEVELS:
        h = np.array(hits[c])
        out[f"coverage_{c:g}"] = float(np.nanmean(h))
        out[f"se_{c:g}"] = float(np.nanstd(h, ddof=1) / np.sqrt(np.sum(np.isfinite(h))))
        out[f"coverage_all_{c:g}"] = float(np.mean(hits_all[c]))
        for k in summ:
            out[f"{k}_{c:g}"] = float(np.mean(summ[k][c]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=60)
    ap.add_argument("--passes", type=int, default=16)
    ap.add_argument("--quick", action="store_true", help="12 seeds")
    ap.add_argument("--case", action="append", choices=sorted(CASES))
    ap.add_argument("--json")
    ap.add_argument("--reference", metavar="STEM", help="instead: coverage of --scene against the CSVs STEM.NAME.csv "
                    "of a long render (e.g. ppm-cl render scenes/office.toml -o out/office-ref --no-image --passes 1000 "
                    "--seed 1000)")
    ap.add_argument("--scene", default="scenes/office.toml")
    a = ap.parse_args(argv)
    if a.reference:
        row = reference_coverage(a.scene, a.reference, 12 if a.quick else a.seeds, a.passes)
        print(json.dumps(row, indent=2))
        if a.json:
            with open(a.json, "w") as f:
                json.dump(row, f, indent=2)
        return
    seeds = 12 if a.quick else a.seeds
    rows = []
    print(f"{'case':20s} {'seeds x pts':>12s} " + " ".join(f"{'cov ' + format(c, '.0%'):>14s}" for c in LEVELS)
          + f" {'flagged':>8s} {'all pts 90%':>11s} {'s':>6s}")
    for case in a.case or CASES:
        t0 = time.perf_counter()
        row = run_case(case, seeds, a.passes)
        rows.append(row)
        cov = " ".join(f"{100 * row[f'coverage_{c:g}']:6.1f} +- {100 * row[f'se_{c:g}']:4.1f}" for c in LEVELS)
        print(f"{case:20s} {row['seeds']:>5d} x {row['points']:<4d} {cov} {100 * row['flagged']:7.1f}% "
              f"{100 * row['coverage_all_0.9']:10.1f}% {time.perf_counter() - t0:6.0f}   intervals (per seed) "
              + " ".join(f"{k} {100 * row[f'{k}_0.9']:.0f}/{100 * row[f'{k}_0.95']:.0f}%"
                         for k in ("E_avg", "E_min", "E_max", "U0")), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=2)



def reference_coverage(scene: str, stem: str, seeds: int, passes: int, **kw) -> dict:
    """Coverage against a long render's CSVs (``STEM.NAME.csv``, e.g. 1000 passes of another seed):
    per point at 90 / 95 %, and the share of seeds in which *every* point is within its
    simultaneous (Sidak, all points of all sensors) bound at 90 / 95 %. The reference's own error
    is reported beside (its largest per-point 95 % bound relative to the tested ones)."""
    import csv
    r0 = Renderer(scene, image=False, passes=1, **kw)
    ref, ref_bound = [], []
    for s in r0.sensor_set.sensors:
        with open(f"{stem}.{s.name}.csv") as f:
            rows = list(csv.reader(f))[1:]
        ref += [float(row[8]) for row in rows]
        ref_bound += [float(row[11]) for row in rows]
    ref, ref_bound = np.array(ref), np.array(ref_bound)
    per = {c: [] for c in LEVELS}
    every = {c: [] for c in LEVELS}
    ratio = []
    for seed in range(1, seeds + 1):
        r = Renderer(scene, image=False, seed=seed, passes=passes, **kw)
        for _ in range(passes):
            r.step()
        for c in LEVELS:
            pt = r.sensors.points(confidence=c)
            per[c].append(np.mean(np.abs(pt.E - ref) <= pt.bound))
            object.__setattr__(r.options, "confidence", c)
            sim = r.sensors.simultaneous_points()
            every[c].append(bool(np.all(np.abs(sim.E - ref) <= sim.bound)))
            if c == 0.95:
                ratio.append(float(np.median(ref_bound / pt.bound)))
    out = {"scene": scene, "seeds": seeds, "points": len(ref), "passes": passes,
           "reference_bound_over_bound": float(np.mean(ratio))}
    for c in LEVELS:
        h = np.array(per[c])
        out[f"coverage_{c:g}"] = float(h.mean())
        out[f"se_{c:g}"] = float(h.std(ddof=1) / np.sqrt(len(h)))
        out[f"every_point_{c:g}"] = float(np.mean(every[c]))
    return out


if __name__ == "__main__":
    main()
