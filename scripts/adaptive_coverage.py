#!/usr/bin/env python3
"""Where and why the bound over-covers with the adaptive radius on (docs/validation.md section 10).

    python scripts/adaptive_coverage.py                      # fail-caustic, cornell-diffuse, cornell-caustics; seeds 1-3
    python scripts/adaptive_coverage.py --scenes fail-caustic --seeds 5

Per scene and seed one render with ``adaptive_radius`` off and one on (64 passes of 50k photons, as
``speed_accuracy.py --adaptive --quick``; same references and pixels: covered, never seeing
emission). At the last pass, the pixels are split by the scale the rule chose for the last block
(from the on render: shrunk s < 1, s = 1, grown 1 < s < 2, at the 2x clamp) and, separately, by
their distance to the nearest pixel the rule flagged; per class, off and on: the coverage of the
90 % bound ``|L_i - L| <= |B| + E`` and of the centred interval ``|L_i - B - L| <= E``, the mean
of ``|B| / E``, and the share of the paired samples' variance that is the bias estimate's own
(``h^2 var(R_j^2 DL_j)`` over ``var(X_j)``, X_j = L_j - h R_j^2 DL_j, without the covariance).

The bound is ``|B| + E``: it holds whenever the centred interval does (``L_i - L = (X - L) + B``),
and where ``|B|`` is comparable to E it also holds on the side opposite to B beyond the interval:
with B exact and Gaussian noise its coverage rises from the nominal 90 % (B = 0) to 95 % (|B| >> E).
The last column is what an interval of exactly nominal coverage *given B* would cover: E' per pixel
with ``F(E'/sd) - F(-(2|B| + E')/sd) = 0.9`` (F the t distribution of the centred interval, sd = E /
its quantile), i.e. the bound less that one-sided slack; not used by the renderer.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from speed_accuracy import ADAPT_SCENES, adapt_reference  # noqa: E402
from ppm_cl.adaptive import flag_distance  # noqa: E402
from ppm_cl.estimate import estimate  # noqa: E402
from ppm_cl.render import Renderer  # noqa: E402


def exact_given_b(B, E, tq, dof, conf=0.9):
    """E' with P(-|B| - E' <= B + sd T <= |B| + E') = conf, T ~ t(dof), sd = E / tq (bisection)."""
    from scipy.stats import t as tdist
    sd = np.maximum(E / tq, 1e-300)
    b = np.abs(B) / sd
    lo, hi = np.zeros_like(b), np.full_like(b, tq)
    for _ in range(50):
        m = 0.5 * (lo + hi)
        cov = tdist.cdf(m, dof) - tdist.cdf(-(2 * b + m), dof)
        lo, hi = np.where(cov < conf, m, lo), np.where(cov < conf, hi, m)
    return np.abs(B) + hi * sd


def render(name, res, extra, seed, on, passes, photons):
    r = Renderer(ROOT / "scenes" / f"{name}.toml", passes=passes, photons_per_pass=photons, resolution=res,
                 seed=seed, adaptive_radius=on, **extra)
    for _ in range(passes):
        r.step()
    return r


def pixel_stats(r, L):
    st, k2 = r.state, r.radiance_kernel.k2
    h, i = 0.5 * k2, st.passes
    est = estimate(r.progressive.view(luminance_only=True), k2, 0.9, r.options.samples, r.photon_bound)
    d = est.radiance[:, 0] - L
    B, E = est.bias[:, 0], est.noise[:, 0]
    var_q = h * h * np.maximum(st.s_qq[:, -1] - st.s_q[:, -1] ** 2 / i, 0) / (i - 1)
    sx = (st.s_l - h * st.s_q)[:, -1]
    var_x = np.maximum((st.s_ll - 2 * h * st.s_lq + h * h * st.s_qq)[:, -1] - sx * sx / i, 0) / (i - 1)
    flags = estimate(r.progressive.view(luminance_only=True), k2, curvature_of="photons").flagged(
        (r.height, r.width), dilate=r.flag_dilation)
    return {"bound": np.abs(d) <= np.abs(B) + E, "centred": np.abs(d - B) <= E,
            "exact": np.abs(d) <= exact_given_b(B, E, est.t_quantile, i - 1),
            "b_over_e": np.abs(B) / np.maximum(E, 1e-300), "q_share": var_q / np.maximum(var_x, 1e-300),
            "cov": (st.n_valid > 0) & (st.s_e == 0), "scale": st.scale.copy(), "flags": flags,
            "dist": flag_distance(flags, (r.height, r.width)),
            "dark": est.dark if est.dark is not None else np.zeros(len(L), bool)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["fail-caustic", "cornell-diffuse", "cornell-caustics"],
                    choices=sorted(ADAPT_SCENES))
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--passes", type=int, default=64)
    ap.add_argument("--photons", type=int, default=50_000)
    a = ap.parse_args(argv)
    print("| scene | pixels (share) | 90 % bound off / on | centred off / on | mean abs(B)/E off / on "
          "| mean B-estimate variance share off / on | exact-given-B interval off / on |")
    print("|---|---|---|---|---|---|---|")
    for name in a.scenes:
        res, extra, kind = ADAPT_SCENES[name]
        L, note = adapt_reference(name, res, extra, kind, a.photons, 16 * a.passes)
        acc = {}
        for seed in range(1, a.seeds + 1):
            off = pixel_stats(render(name, res, extra, seed, False, a.passes, a.photons), L)
            on = pixel_stats(render(name, res, extra, seed, True, a.passes, a.photons), L)
            cov = off["cov"] & on["cov"]
            s, dist = on["scale"], on["dist"]
            lit = ~(off["dark"] | on["dark"])
            classes = {"all": cov, "no photon (off or on)": cov & ~lit, "with photons": cov & lit, "s < 1": cov & (s < 0.999), "s = 1": cov & (np.abs(s - 1) < 1e-3), "s = 1, with photons": cov & lit & (np.abs(s - 1) < 1e-3),
                       "1 < s < 2": cov & (s > 1.001) & (s < 1.999), "s = 2": cov & (s >= 1.999),
                       "flagged (on)": cov & on["flags"], "1-3 px from a flag": cov & (dist > 0) & (dist <= 3),
                       "> 3 px from a flag": cov & (dist > 3)}
            for w, x in (("off", off), ("on", on)):         # by the render's own |B| / E, photons only
                be = x["b_over_e"]
                for lo, hi in ((0, 0.25), (0.25, 1.0), (1.0, np.inf)):
                    classes[f"{w}: {lo:g} <= abs(B)/E < {hi:g}, with photons"] = cov & lit & (be >= lo) & (be < hi)
            for c, m in classes.items():
                q = acc.setdefault(c, {"n": 0, "N": 0, **{f"{k}_{w}": [] for k in ("bound", "centred", "exact")
                                                         for w in ("off", "on")}, "be_off": [], "be_on": [],
                                       "qs_off": [], "qs_on": []})
                q["n"] += int(m.sum())
                q["N"] += int(cov.sum())
                for w, x in (("off", off), ("on", on)):
                    for k in ("bound", "centred", "exact"):
                        q[f"{k}_{w}"].append(x[k][m])
                    q[f"be_{w}"].append(x["b_over_e"][m])
                    q[f"qs_{w}"].append(x["q_share"][m])
        for c, q in acc.items():
            if q["n"] == 0:
                continue
            f = lambda k: float(np.concatenate(q[k]).mean())  # noqa: E731
            md = lambda k: float(np.mean(np.concatenate(q[k])))  # noqa: E731
            print(f"| {name}: {c} | {q['n']} ({q['n'] / q['N']:.0%}) | {f('bound_off'):.3f} / {f('bound_on'):.3f} | "
                  f"{f('centred_off'):.3f} / {f('centred_on'):.3f} | {md('be_off'):.2f} / {md('be_on'):.2f} | "
                  f"{md('qs_off'):.2f} / {md('qs_on'):.2f} | {f('exact_off'):.3f} / {f('exact_on'):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
