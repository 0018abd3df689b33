"""Writes the small luminaire files that tests/test_photometry.py reads (run from anywhere:
``python tests/data/luminaires/make_luminaires.py``). Every number comes from the formulas below,
written for these tests; nothing is taken from a maker's file.

Files:
  v1986.ies v1991.ies v1995.ies v2002.ies v2019.ies  one axial table under each LM-63 header
  sym_<s>.ies, sym_<s>_full.ies                       a table reduced by symmetry s and the same
                                                      table written out over 0..360
  ldt_isym<k>.ldt                                     EULUMDAT, Isym k, the same tables as the IES
  vrange_0_90.ies vrange_90_180.ies                   a downlight and an uplight (vertical ranges)
  iso.ies hemi.ies                                    100 cd everywhere / in the lower hemisphere
  lambert.ies lambert.ldt                             (1000/pi) cos(gamma) cd, 1000 lm, both formats
  wrapped.ies                                         sym_bilateral_0_180.ies, numbers wrapped oddly
"""
from __future__ import annotations

import math
from pathlib import Path

HERE = Path(__file__).resolve().parent
GAMMA = [15.0 * k for k in range(13)]              # 0..180
C_STEP = 15.0


def base(g):
    return 10.0 + 100.0 * (1.0 + math.cos(math.radians(g)))


MOD = {   # the C dependence, each with exactly the symmetry its name says
    "axial": lambda c, g: 1.0,
    "quadrant": lambda c, g: 1.0 + 0.4 * math.cos(math.radians(2 * c)) * math.sin(math.radians(g)),
    "bilateral_0_180": lambda c, g: 1.0 + (0.3 * math.cos(math.radians(c))
                                           + 0.2 * math.cos(math.radians(2 * c))) * math.sin(math.radians(g)),
    "bilateral_90_270": lambda c, g: 1.0 + (0.3 * math.sin(math.radians(c))
                                            + 0.2 * math.cos(math.radians(2 * c))) * math.sin(math.radians(g)),
    "none": lambda c, g: 1.0 + (0.3 * math.cos(math.radians(c)) + 0.2 * math.sin(math.radians(c))
                                + 0.1 * math.sin(math.radians(2 * c))) * math.sin(math.radians(g)),
}
RANGE = {"axial": (0.0, 0.0), "quadrant": (0.0, 90.0), "bilateral_0_180": (0.0, 180.0),
         "bilateral_90_270": (90.0, 270.0), "none": (0.0, 360.0)}


def value(sym, c, g):
    return round(base(g) * MOD[sym](c, g), 1)


def angles(lo, hi, step):
    n = int(round((hi - lo) / step))
    return [lo + step * k for k in range(n + 1)]


def fmt(x):
    return f"{x:.1f}" if abs(x - round(x, 1)) < 1e-9 else repr(x)


def lines_of(values, per_line=10):
    out = []
    for i in range(0, len(values), per_line):
        out.append(" ".join(fmt(v) for v in values[i:i + per_line]))
    return out


def ies_text(header, keywords, ballast_line, vert, horiz, table, *, lumens=1000.0,
             multiplier=1.0, lamps=1):
    out = [] if header is None else [header]
    out += keywords
    out.append("TILT=NONE")
    out.append(f"{lamps} {fmt(lumens)} {fmt(multiplier)} {len(vert)} {len(horiz)} 1 2 0.1 0.1 0.05")
    out.append(ballast_line)
    out += lines_of(vert)
    out += lines_of(horiz)
    for row in table:
        out += lines_of(row)
    return "\n".join(out) + "\n"


KEYS_2002 = ["[TEST] ppm-cl synthetic test table", "[TESTLAB] none (generated)",
             "[ISSUEDATE] 2024-01-01", "[MANUFAC] ppm-cl tests", "[LUMCAT] TEST-1",
             "[LUMINAIRE] synthetic", "[MORE] written by make_luminaires.py", "[LAMP] none"]


def ldt_text(isym, mc, gamma, planes, lamp_flux, *, name):
    """planes: list of rows (cd/klm) in the stored order."""
    dc = 360.0 / mc if mc > 1 else 0.0
    head = ["ppm-cl tests (synthetic)", "1" if isym == 1 else "3", str(isym), str(mc), fmt(dc),
            str(len(gamma)), fmt(gamma[1] - gamma[0]), "report-0", name, "TEST-1", f"{name}.ldt",
            "2024-01-01", "100", "100", "50", "90", "90", "0", "0", "0", "0",
            "50.0", "80.0", "1.0", "0", "1", "1", "LED module", fmt(lamp_flux), "3000 K", "1B", "12.0"]
    head += ["0.5"] * 10
    head += [fmt(dc * k) for k in range(mc)]
    head += [fmt(g) for g in gamma]
    for row in planes:
        head += [repr(v) if isinstance(v, float) and abs(v - round(v, 2)) > 1e-12 else f"{v:.2f}"
                 for v in row]
    return "\r\n".join(head) + "\r\n"


def main():
    # -- header versions: raw axial table, multiplier 2, ballast 0.95, 2nd ballast field varies --
    vert = [30.0 * k for k in range(7)]
    raw = [[100.0, 90.0, 70.0, 40.0, 20.0, 10.0, 5.0]]
    versions = {
        "v1986.ies": (None, ["Synthetic test luminaire, LM-63-1986 form", "no keywords in this form"], "0.95 0.9 20"),
        "v1991.ies": ("IESNA91", ["[TEST] synthetic", "[MANUFAC] ppm-cl tests"], "0.95 0.9 20"),
        "v1995.ies": ("IESNA:LM-63-1995", ["[TEST] synthetic", "[MANUFAC] ppm-cl tests"], "0.95 1.0 20"),
        "v2002.ies": ("IESNA:LM-63-2002", KEYS_2002, "0.95 1.0 20"),
        "v2019.ies": ("IES:LM-63-2019", KEYS_2002, "0.95 1.10100 20"),
    }
    for name, (header, keys, ballast) in versions.items():
        (HERE / name).write_text(ies_text(header, keys, ballast, vert, [0.0], raw, multiplier=2.0))

    # -- symmetries, reduced and full --
    full_c = angles(0.0, 360.0, C_STEP)
    for sym, (lo, hi) in RANGE.items():
        given = [0.0] if sym == "axial" else angles(lo, hi, C_STEP)
        table = [[value(sym, c, g) for g in GAMMA] for c in given]
        full = [[value(sym, c, g) for g in GAMMA] for c in full_c]
        # the formulas' symmetry survives rounding (checked, so the "full" files are honest)
        for c, row in zip(full_c, full):
            mirrors = {"quadrant": [360 - c, 180 - c], "bilateral_0_180": [360 - c],
                       "bilateral_90_270": [180 - c], "axial": [0.0], "none": []}[sym]
            for m in mirrors:
                assert row == [value(sym, m % 360, g) for g in GAMMA], (sym, c, m)
        (HERE / f"sym_{sym}.ies").write_text(ies_text("IESNA:LM-63-2002", KEYS_2002, "1.0 1.0 20",
                                                      GAMMA, given, table))
        if sym != "none":
            (HERE / f"sym_{sym}_full.ies").write_text(ies_text("IESNA:LM-63-2002", KEYS_2002,
                                                               "1.0 1.0 20", GAMMA, full_c, full))

    # -- EULUMDAT, each Isym, the same tables (lamp flux 2000 lm: cd/klm = cd / 2) --
    mc = 24
    cs = [C_STEP * k for k in range(mc)]
    stored = {0: list(range(mc)), 1: [0], 2: list(range(mc // 2 + 1)),
              3: [(3 * mc // 4 + k) % mc for k in range(mc // 2 + 1)], 4: list(range(mc // 4 + 1))}
    sym_of = {0: "none", 1: "axial", 2: "bilateral_0_180", 3: "bilateral_90_270", 4: "quadrant"}
    for isym, idx in stored.items():
        planes = [[value(sym_of[isym], cs[i], g) / 2.0 for g in GAMMA] for i in idx]
        (HERE / f"ldt_isym{isym}.ldt").write_text(
            ldt_text(isym, mc, GAMMA, planes, 2000.0, name=f"isym{isym}"), newline="")

    # -- vertical ranges --
    down = [0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0]
    (HERE / "vrange_0_90.ies").write_text(ies_text(
        "IESNA:LM-63-2002", KEYS_2002, "1.0 1.0 20", down, [0.0, 90.0],
        [[500.0, 450.0, 300.0, 150.0, 50.0, 10.0, 0.0], [500.0, 430.0, 280.0, 120.0, 40.0, 5.0, 0.0]]))
    up = [90.0, 105.0, 120.0, 135.0, 150.0, 165.0, 180.0]
    (HERE / "vrange_90_180.ies").write_text(ies_text(
        "IESNA:LM-63-2002", KEYS_2002, "1.0 1.0 20", up, [0.0],
        [[0.0, 20.0, 60.0, 100.0, 130.0, 150.0, 160.0]]))

    # -- closed forms --
    g10 = [10.0 * k for k in range(19)]
    (HERE / "iso.ies").write_text(ies_text("IESNA:LM-63-2002", KEYS_2002, "1.0 1.0 20", g10, [0.0],
                                           [[100.0] * 19], lumens=-1.0))
    g10h = [10.0 * k for k in range(10)]
    (HERE / "hemi.ies").write_text(ies_text("IESNA:LM-63-2002", KEYS_2002, "1.0 1.0 20", g10h,
                                            [0.0, 90.0, 180.0, 270.0, 360.0], [[100.0] * 10] * 5,
                                            lumens=-1.0))
    g5 = [5.0 * k for k in range(19)]
    lam = [f"{1000.0 / math.pi * math.cos(math.radians(g)):.6f}" for g in g5]
    lam[-1] = "0.000000"
    text = ["IESNA:LM-63-2002", *KEYS_2002, "TILT=NONE", "1 1000 1 19 1 1 2 0.1 0.1 0",
            "1.0 1.0 10", " ".join(fmt(g) for g in g5), "0", " ".join(lam)]
    (HERE / "lambert.ies").write_text("\n".join(text) + "\n")
    head = ["ppm-cl tests (synthetic)", "1", "1", "1", "0", "19", "5", "report-0", "lambert", "TEST-1",
            "lambert.ldt", "2024-01-01", "100", "0", "50", "90", "0", "0", "0", "0", "0",
            "100.0", "100.0", "1.0", "0", "1", "1", "LED module", "1000", "3000 K", "1B", "10.0"]
    head += ["0.5"] * 10 + ["0"] + [fmt(g) for g in g5] + lam
    (HERE / "lambert.ldt").write_text("\r\n".join(head) + "\r\n", newline="")

    # -- wrapping: sym_bilateral_0_180.ies with its numbers wrapped every which way --
    src = (HERE / "sym_bilateral_0_180.ies").read_text().splitlines()
    t = src.index("TILT=NONE")
    nums = " ".join(src[t + 1:]).split()
    out, i, widths = src[:t + 1], 0, [3, 1, 7, 2, 11, 5, 1, 1, 13, 4]
    k = 0
    while i < len(nums):
        w = widths[k % len(widths)]
        out.append(("  " if k % 3 else "") + "   ".join(nums[i:i + w]) + (" " if k % 2 else ""))
        i += w
        k += 1
    (HERE / "wrapped.ies").write_text("\n".join(out) + "\n")


if __name__ == "__main__":
    main()
