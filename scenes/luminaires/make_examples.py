"""Writes the example luminaires in this folder (``python scenes/luminaires/make_examples.py``).

They are synthetic: every candela value comes from the closed-form models below, made up for
ppm-cl, and is scaled so that the table integrates (bilinearly, as ppm-cl reads it) to the flux the
file states. No maker's data is used.

* ``downlight-oval.ies`` / ``downlight-oval.ldt``: a recessed LED downlight with an oval beam tilted
  8 degrees towards C0 (bilateral, symmetric about the C0-C180 plane), 1800 lm module, LOR 85 %;
  the same table in IES LM-63-2002 and in EULUMDAT (Isym 2).
* ``wall-washer.ldt``: an asymmetric wall-washer throwing towards C0 (the wall) at about 50 degrees
  from nadir, wide sideways, little light behind; EULUMDAT Isym 2, 2200 lm, LOR 78 %.
* ``linear-pendant.ies``: a 1.2 m direct/indirect linear pendant, 65 % down / 35 % up, batwing
  across the luminaire (C90), IES LM-63-2019 absolute photometry (4000 lm), quadrant symmetric,
  file generation type 1.00010 (computer simulation, which it is).
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))
from ppm_cl.photometry import Photometry, direction_from_angles  # noqa: E402


def smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def flux_of(c_half, gamma, table, expand):
    """Flux of a reduced table, through Photometry (so it is what ppm-cl will compute)."""
    c_full, full = expand(c_half, table)
    return Photometry(c_full, gamma, full).flux()


def mirror_0_180(c, t):            # planes 0..180 -> 0..360
    c2 = np.concatenate([c, 360.0 - c[-2::-1]])
    return c2, np.concatenate([t, t[-2::-1]])


def mirror_quadrant(c, t):         # planes 0..90 -> 0..360
    c1, t1 = np.concatenate([c, 180.0 - c[-2::-1]]), np.concatenate([t, t[-2::-1]])
    return mirror_0_180(c1, t1)


def downlight():
    c = np.arange(0.0, 180.0 + 1e-9, 22.5)
    g = np.arange(0.0, 90.0 + 1e-9, 2.5)
    cc, gg = np.meshgrid(c, g, indexing="ij")
    d = direction_from_angles(cc, gg)
    tilt = math.radians(8.0)
    axis = np.array([math.sin(tilt), 0.0, -math.cos(tilt)])
    u = np.arccos(np.clip(d @ axis, -1, 1))                          # angle from the beam axis
    side = np.stack([math.cos(tilt), 0.0, math.sin(tilt)])           # axis-frame x (towards C0)
    phi = np.arctan2(d[..., 1], d @ side)
    sx, sy = math.radians(17.0), math.radians(26.0)
    sigma = 1.0 / np.sqrt((np.cos(phi) / sx) ** 2 + (np.sin(phi) / sy) ** 2)
    shape = np.exp(-0.5 * (u / sigma) ** 2) + 0.04 * np.cos(np.radians(gg))
    shape *= 1.0 - smoothstep(60.0, 80.0, gg)
    target = 0.85 * 1800.0
    shape *= target / flux_of(c, g, shape, mirror_0_180)
    return c, g, np.round(shape, 1)


def wall_washer():
    c = np.arange(0.0, 180.0 + 1e-9, 15.0)
    g = np.arange(0.0, 180.0 + 1e-9, 5.0)
    cc, gg = np.meshgrid(c, g, indexing="ij")
    d = direction_from_angles(cc, gg)
    alpha = np.degrees(np.arctan2(d[..., 0], -d[..., 2]))           # in the C0-C180 plane, + towards C0
    beta = np.degrees(np.arcsin(np.clip(d[..., 1], -1, 1)))          # sideways
    down = np.maximum(0.0, -d[..., 2])
    shape = np.exp(-0.5 * ((alpha - 50.0) / 16.0) ** 2) * np.exp(-0.5 * (beta / 38.0) ** 2) + 0.06 * down ** 2
    shape *= 1.0 - smoothstep(80.0, 90.0, gg)
    shape[:, g > 90.0] = 0.0
    # cd/klm: integrates to LOR x 1000 lm
    shape *= 780.0 / flux_of(c, g, shape, mirror_0_180)
    return c, g, np.round(shape, 2)


def pendant():
    c = np.arange(0.0, 90.0 + 1e-9, 15.0)
    g = np.arange(0.0, 180.0 + 1e-9, 5.0)
    cc, gg = np.meshgrid(c, g, indexing="ij")
    cg, sc = np.cos(np.radians(gg)), np.sin(np.radians(cc))
    bat = 0.55 + 0.45 * sc ** 2 * np.sin(np.radians(np.minimum(gg, 90.0)) * 1.6) ** 2
    down = np.where(gg <= 90.0, np.maximum(cg, 0.0) ** 0.8 * bat, 0.0)
    up = np.where(gg >= 90.0, np.maximum(-cg, 0.0) ** 1.3 * (0.8 + 0.2 * sc ** 2), 0.0)
    down *= 0.65 * 4000.0 / flux_of(c, g, down, mirror_quadrant)
    up *= 0.35 * 4000.0 / flux_of(c, g, up, mirror_quadrant)
    return c, g, np.round(down + up, 1)


def rows(values, per_line=10, fmtstr="{:.1f}"):
    v = list(values)
    return [" ".join(fmtstr.format(x) for x in v[i:i + per_line]) for i in range(0, len(v), per_line)]


def write_ies(path, header, keywords, lamps, lumens, c, g, table, ballast_line, dims):
    out = [header, *keywords, "TILT=NONE",
           f"{lamps} {lumens:g} 1.0 {g.size} {c.size} 1 2 {dims[0]:g} {dims[1]:g} {dims[2]:g}",
           ballast_line]
    out += rows(g) + rows(c)
    for r in table:
        out += rows(r)
    path.write_text("\n".join(out) + "\n")


def write_ldt(path, isym, name, number, c_all, g, planes, lamp, lor, dff, dims_mm):
    n_lamps, lamp_type, flux, cct, cri, watts = lamp
    head = ["ppm-cl examples (synthetic, not a real product)", "3", str(isym), str(c_all.size),
            f"{c_all[1] - c_all[0]:g}", str(g.size), f"{g[1] - g[0]:g}", "synthetic-1", name, number,
            path.name, "ppm-cl make_examples.py", *[f"{x:g}" for x in dims_mm],
            f"{dff:.1f}", f"{lor:.1f}", "1.00", "0", "1", str(n_lamps), lamp_type, f"{flux:g}", cct, cri,
            f"{watts:g}"]
    head += ["0.00"] * 10
    head += [f"{x:g}" for x in c_all] + [f"{x:g}" for x in g]
    for r in planes:
        head += [f"{x:.2f}" for x in r]
    path.write_text("\r\n".join(head) + "\r\n", newline="")


def main():
    keys = ["[TEST] synthetic-1", "[TESTLAB] none: computed by ppm-cl make_examples.py",
            "[ISSUEDATE] 2024-01-01", "[MANUFAC] ppm-cl examples (not a real product)"]
    c, g, t = downlight()
    write_ies(HERE / "downlight-oval.ies", "IESNA:LM-63-2002",
              keys + ["[LUMCAT] PPM-DL-OVAL", "[LUMINAIRE] recessed downlight, oval beam tilted 8 deg to C0",
                      "[LAMP] LED module 1800 lm"],
              1, 1800.0, c, g, t, "1.0 1.0 19", (0.12, 0.12, 0.0))
    c_all = np.arange(0.0, 360.0 - 1e-9, 22.5)
    write_ldt(HERE / "downlight-oval.ldt", 2, "recessed downlight, oval beam", "PPM-DL-OVAL", c_all, g,
              t * 1000.0 / 1800.0, (1, "LED module", 1800.0, "3000", "1B", 19.0),
              lor=100.0 * float(flux_of(c, g, t, mirror_0_180)) / 1800.0, dff=100.0,
              dims_mm=(150, 0, 80, 120, 0, 0, 0, 0, 0))
    c, g, t = wall_washer()
    lor = float(flux_of(c, g, t, mirror_0_180)) / 10.0
    write_ldt(HERE / "wall-washer.ldt", 2, "asymmetric wall-washer", "PPM-WW-1",
              np.arange(0.0, 360.0 - 1e-9, 15.0), g, t, (1, "LED module", 2200.0, "4000", "1B", 24.0),
              lor=lor, dff=100.0, dims_mm=(160, 160, 90, 130, 130, 0, 0, 0, 0))
    c, g, t = pendant()
    write_ies(HERE / "linear-pendant.ies", "IES:LM-63-2019",
              keys + ["[LUMCAT] PPM-LP-1200", "[LUMINAIRE] direct/indirect linear pendant 1.2 m, 65/35",
                      "[LAMP] LED, absolute photometry"],
              1, -1, c, g, t, "1.0 1.00010 32", (0.06, 1.2, 0.04))


if __name__ == "__main__":
    main()
