"""ppm_cl.photometry: photometric units, IES LM-63 and EULUMDAT readers, the candela table, its
flux and its sampling. Host only (numpy), no device.

The data files are in tests/data/luminaires/ (written by make_luminaires.py there, from formulas)
and scenes/luminaires/ (the shipped examples). Each numeric check states its tolerance and why.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from ppm_cl import photometry as ph
from ppm_cl.errors import PpmClError
from ppm_cl.photometry import (LUMINOUS_EFFICACY, Photometry, PhotometryError, PhotometryWarning,
                               parse_ies, read_ies, read_ldt, read_photometry)

DATA = Path(__file__).parent / "data" / "luminaires"
EXAMPLES = Path(__file__).parents[1] / "scenes" / "luminaires"
EXACT = 1e-12          # "exact" up to float64 rounding of a few hundred operations


# --- photometric units -------------------------------------------------------------------------

def test_constants():
    assert ph.LUMINANCE_WEIGHTS == (0.2126, 0.7152, 0.0722)
    assert math.isclose(sum(ph.LUMINANCE_WEIGHTS), 1.0, rel_tol=1e-15)
    assert LUMINOUS_EFFICACY == 179.0


@pytest.mark.parametrize("colour", [(1, 1, 1), (1.0, 0.5, 0.2), (0.0, 0.0, 3.0), 0.25])
def test_normalise_colour_has_luminance_one(colour):
    c = ph.normalise_colour(colour)
    assert c.shape == (3,)
    assert math.isclose(ph.luminance(c), 1.0, rel_tol=1e-15)
    # the hue is kept: c is the input divided by its luminance
    rgb = np.broadcast_to(np.asarray(colour, float), (3,))
    np.testing.assert_allclose(c * ph.luminance(rgb), rgb, rtol=1e-15)
    if np.ndim(colour) == 0 or len(set(np.atleast_1d(colour))) == 1:
        assert np.allclose(c, 1.0, rtol=1e-15)                   # grey -> white (weights sum to 1)


@pytest.mark.parametrize("colour, words", [
    ((0, 0, 0), "black"), ((1, -0.1, 1), "negative"), ((1, float("nan"), 1), "finite"),
    ((1, 1), "RGB triple"), ("red", "numbers"),
])
def test_normalise_colour_refuses(colour, words):
    with pytest.raises(PhotometryError) as e:
        ph.normalise_colour(colour, what="lights[0].colour")
    assert "lights[0].colour" in str(e.value) and words in str(e.value)
    assert isinstance(e.value, PpmClError) and isinstance(e.value, ValueError)


@pytest.mark.parametrize("efficacy", [179.0, 683.0])
@pytest.mark.parametrize("colour", [(1, 1, 1), (1.0, 0.5, 0.2)])
def test_point_light_illuminance_round_trip(efficacy, colour):
    """A photometric point light of I cd at distance d gives E = I / d^2 lux after going through
    radiometric units, whatever the efficacy (it cancels): rtol 1e-13, float rounding."""
    intensity, d = 1234.5, 2.5
    w_sr = ph.candela_to_radiant_intensity(intensity, colour, efficacy=efficacy)     # RGB W/sr
    irradiance = w_sr / d ** 2                                                       # RGB W/m^2
    lux = ph.irradiance_to_lux(irradiance, efficacy=efficacy)
    assert math.isclose(lux, intensity / d ** 2, rel_tol=1e-13)
    # the radiometric value itself does depend on the constant (so the test is not vacuous)
    assert math.isclose(ph.luminance(w_sr), intensity / efficacy, rel_tol=1e-13)


def test_conversions_invert():
    """Each photometric -> radiometric wrapper and its inverse compose to the identity (1e-13)."""
    col = (0.3, 0.6, 0.9)
    pairs = [(ph.lumens_to_watts, ph.watts_to_lumens), (ph.nits_to_radiance, ph.radiance_to_nits),
             (ph.lux_to_irradiance, ph.irradiance_to_lux),
             (ph.candela_to_radiant_intensity, ph.radiant_intensity_to_candela)]
    values = np.array([0.0, 1.0, 850.0, 3.2e4])
    for fwd, back in pairs:
        rgb = fwd(values, col)
        assert rgb.shape == (4, 3)
        np.testing.assert_allclose(back(rgb), values, rtol=1e-13)
        np.testing.assert_allclose(rgb[2] / rgb[2][0], np.array(col) / col[0], rtol=1e-13)
    with pytest.raises(PhotometryError, match="flux.*-5.0.*>= 0"):
        ph.lumens_to_watts(-5.0)
    with pytest.raises(PhotometryError, match="efficacy"):
        ph.lumens_to_watts(5.0, efficacy=0.0)


# --- the frame ---------------------------------------------------------------------------------

def test_direction_convention():
    d = ph.direction_from_angles([0, 90, 0, 0, 180], [90, 90, 0, 180, 90])
    np.testing.assert_allclose(d, [[1, 0, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1], [-1, 0, 0]], atol=1e-15)
    rng = np.random.default_rng(1)
    c, g = rng.uniform(0, 360, 1000), rng.uniform(0.01, 179.99, 1000)
    c2, g2 = ph.angles_from_direction(ph.direction_from_angles(c, g))
    np.testing.assert_allclose(g2, g, atol=1e-9)
    np.testing.assert_allclose(c2, c, atol=1e-9)


def test_luminaire_frame():
    m = ph.luminaire_frame()
    np.testing.assert_allclose(m, [[1, 0, 0], [0, 0, 1], [0, -1, 0]], atol=1e-15)
    rng = np.random.default_rng(2)
    for aim in [*rng.normal(size=(20, 3)), (0, 1, 0), (0, -1, 0), (1, 0, 0)]:
        for roll in (0.0, 37.0):
            m = ph.luminaire_frame(aim, roll)
            np.testing.assert_allclose(m.T @ m, np.eye(3), atol=1e-12)                 # orthonormal
            assert np.linalg.det(m) == pytest.approx(1.0, abs=1e-12)                   # right-handed
            np.testing.assert_allclose(-m[:, 2], np.asarray(aim) / np.linalg.norm(aim), atol=1e-12)
    # roll 90 turns C0 to where C90 was
    a = (0.3, -1.0, 0.2)
    np.testing.assert_allclose(ph.luminaire_frame(a, 90.0)[:, 0], ph.luminaire_frame(a)[:, 1], atol=1e-12)
    np.testing.assert_allclose(ph.aim_from_look_at([0, 3, 0], [0, 0, 0]), [0, -1, 0])
    with pytest.raises(PhotometryError, match="look_at"):
        ph.aim_from_look_at([1, 2, 3], [1, 2, 3])
    with pytest.raises(PhotometryError, match="aim"):
        ph.luminaire_frame((0, 0, 0))


# --- IES versions ------------------------------------------------------------------------------

RAW = np.array([100.0, 90.0, 70.0, 40.0, 20.0, 10.0, 5.0])


@pytest.mark.parametrize("name, version, factor", [
    ("v1986.ies", "LM-63-1986", 2.0 * 0.95 * 0.9),      # multiplier x ballast x ballast-lamp factor
    ("v1991.ies", "LM-63-1991", 2.0 * 0.95 * 0.9),
    ("v1995.ies", "LM-63-1995", 2.0 * 0.95),            # 2nd field "future use" (= 1), not applied
    ("v2002.ies", "LM-63-2002", 2.0 * 0.95),
    ("v2019.ies", "LM-63-2019", 2.0 * 0.95),            # 1.10100 is a file generation type, no factor
])
def test_ies_versions(name, version, factor):
    p = read_ies(DATA / name)
    assert (p.format, p.version, p.symmetry) == ("IES", version, "axial")
    np.testing.assert_allclose(p.c_angles, [0, 360])
    np.testing.assert_allclose(p.gamma_angles, 30.0 * np.arange(7))
    np.testing.assert_allclose(p.candela, np.stack([RAW, RAW]) * factor, rtol=1e-15)
    assert p.lamp_flux == 1000.0
    if version == "LM-63-2019":
        assert p.info["file_generation"] == "test at an accredited lab, lumen scaled"
    if version == "LM-63-1986":
        assert p.info["labels"][0].startswith("Synthetic test luminaire")
    if version == "LM-63-2002":
        assert p.info["keywords"]["LUMINAIRE"] == "synthetic\nwritten by make_luminaires.py"
        assert p.info["keywords"]["TESTLAB"] == "none (generated)"


def test_ies_future_use_not_one_warns_and_is_ignored():
    text = (DATA / "v1995.ies").read_text().replace("0.95 1.0 20", "0.95 0.5 20")
    with pytest.warns(PhotometryWarning, match="future use.*0.5"):
        p = parse_ies(text, "odd.ies")
    np.testing.assert_allclose(p.candela[0], RAW * 2.0 * 0.95, rtol=1e-15)


# --- symmetry ----------------------------------------------------------------------------------

@pytest.mark.parametrize("sym", ["quadrant", "bilateral_0_180", "bilateral_90_270"])
def test_symmetry_expansion_equals_the_full_file(sym):
    """The reduced file, expanded, is the file written out over 0..360: same planes, same values
    (exact: both are copies of the same decimal numbers)."""
    reduced, full = read_ies(DATA / f"sym_{sym}.ies"), read_ies(DATA / f"sym_{sym}_full.ies")
    assert reduced.symmetry == sym.replace("_", "-", 1).replace("_", "-")
    assert full.symmetry == "none"
    np.testing.assert_array_equal(reduced.c_angles, full.c_angles)
    np.testing.assert_array_equal(reduced.gamma_angles, full.gamma_angles)
    np.testing.assert_array_equal(reduced.candela, full.candela)


def test_axial_expansion_equals_the_full_file():
    reduced, full = read_ies(DATA / "sym_axial.ies"), read_ies(DATA / "sym_axial_full.ies")
    np.testing.assert_array_equal(reduced.c_angles, [0.0, 360.0])
    rng = np.random.default_rng(3)
    c, g = rng.uniform(-720, 720, 5000), rng.uniform(0, 180, 5000)
    np.testing.assert_allclose(reduced.intensity(c, g), full.intensity(c, g), rtol=EXACT)
    assert reduced.flux() == pytest.approx(full.flux(), rel=EXACT)


@pytest.mark.parametrize("sym, mirror", [
    ("quadrant", lambda c: [360 - c, 180 - c, 180 + c]),
    ("bilateral_0_180", lambda c: [360 - c]),
    ("bilateral_90_270", lambda c: [180 - c]),
])
def test_expanded_intensity_has_the_symmetry(sym, mirror):
    """Off the tabulated angles too, the interpolated intensity keeps the symmetry (1e-12)."""
    p = read_ies(DATA / f"sym_{sym}.ies")
    rng = np.random.default_rng(4)
    c, g = rng.uniform(0, 360, 2000), rng.uniform(0, 180, 2000)
    for c2 in mirror(c):
        np.testing.assert_allclose(p.intensity(c2, g), p.intensity(c, g), rtol=EXACT)


@pytest.mark.parametrize("isym, ies", [(0, "sym_none.ies"), (1, "sym_axial.ies"),
                                       (2, "sym_bilateral_0_180_full.ies"),
                                       (3, "sym_bilateral_90_270_full.ies"),
                                       (4, "sym_quadrant_full.ies")])
def test_ldt_each_isym_equals_the_ies_table(isym, ies):
    """EULUMDAT Isym k (cd/klm x 2000 lm / 1000) expands to the same table as the IES file written
    in full (exact: halving and doubling decimal numbers is exact in binary)."""
    ldt, ref = read_ldt(DATA / f"ldt_isym{isym}.ldt"), read_ies(DATA / ies)
    assert ldt.info["isym"] == isym and ldt.lamp_flux == 2000.0
    np.testing.assert_array_equal(ldt.c_angles, ref.c_angles)
    np.testing.assert_array_equal(ldt.gamma_angles, ref.gamma_angles)
    np.testing.assert_array_equal(ldt.candela, ref.candela)


def test_ldt_isym1_with_one_c_plane():
    lines = (DATA / "ldt_isym1.ldt").read_text().splitlines()
    # Mc = 1, Dc = 0, and the C angle list is the one angle 0
    lines[3], lines[4] = "1", "0"
    lines = lines[:43] + lines[66:]
    p = ph.parse_ldt("\n".join(lines), "one-plane.ldt")
    np.testing.assert_array_equal(p.candela, read_ldt(DATA / "ldt_isym1.ldt").candela)


def test_ldt_lamp_sets_and_conversion_factor():
    """cd = cd/klm x (sum of the sets' total flux) / 1000 x conversion factor; the sets' fields are
    read field by field (n numbers of lamps, then n types, ...)."""
    base = read_ldt(DATA / "ldt_isym2.ldt")
    lines = (DATA / "ldt_isym2.ldt").read_text().splitlines()
    assert lines[25] == "1" and lines[28] == "2000.0"
    lines[23] = "1.5"                                       # conversion factor
    lines[25] = "2"                                         # two lamp sets
    sets = ["1", "2", "LED module", "LED module", "2000.0", "1000.0", "3000 K", "3000 K", "1B", "1B",
            "12.0", "6.0"]
    text = "\n".join(lines[:26] + sets + lines[32:])
    p = ph.parse_ldt(text, "two-sets.ldt")
    np.testing.assert_allclose(p.candela, base.candela * 1.5 * 3000.0 / 2000.0, rtol=1e-15)
    assert p.lamp_flux == 3000.0 and [s["lamps"] for s in p.info["lamp_sets"]] == [1, 2]


def test_ldt_absolute_photometry():
    lines = (DATA / "ldt_isym2.ldt").read_text().splitlines()
    lines[26] = "-1"
    p = ph.parse_ldt("\n".join(lines), "absolute.ldt")
    assert p.lamp_flux is None and p.info["absolute"]
    np.testing.assert_array_equal(p.candela, read_ldt(DATA / "ldt_isym2.ldt").candela)


def test_vertical_ranges():
    down = read_ies(DATA / "vrange_0_90.ies")
    assert down.symmetry == "quadrant"
    assert down.intensity(0.0, 0.0) == 500.0 and down.intensity(10.0, 90.0 + 1e-9) == 0.0
    assert np.all(down.intensity(np.arange(0, 360, 7.0), 135.0) == 0.0)
    up = read_ies(DATA / "vrange_90_180.ies")
    np.testing.assert_array_equal(up.gamma_angles, 90.0 + 15.0 * np.arange(7))
    assert up.intensity(0.0, 89.0) == 0.0 and up.intensity(33.0, 180.0) == 160.0
    d, _ = up.sample(*np.random.default_rng(5).random((2, 1000)))
    assert np.all(d[:, 2] >= -1e-12)                                # upward only (+Z is the zenith)
    d, _ = down.sample(*np.random.default_rng(6).random((2, 1000)))
    assert np.all(d[:, 2] <= 1e-12)


def test_wrapped_numbers():
    """Numbers wrapped across lines in any way (the numeric header split, blocks run together)
    read the same as the tidy file (exact)."""
    a, b = read_ies(DATA / "wrapped.ies"), read_ies(DATA / "sym_bilateral_0_180.ies")
    np.testing.assert_array_equal(a.c_angles, b.c_angles)
    np.testing.assert_array_equal(a.candela, b.candela)
    assert len((DATA / "wrapped.ies").read_text().splitlines()) > len((DATA / "sym_bilateral_0_180.ies").read_text().splitlines())


# --- flux --------------------------------------------------------------------------------------

def test_isotropic_and_hemispherical_flux_are_exact():
    """A constant table integrates exactly (the bilinear interpolant of a constant is the constant):
    4 pi I0 and 2 pi I0, to float rounding (1e-12)."""
    assert read_ies(DATA / "iso.ies").flux() == pytest.approx(4 * math.pi * 100.0, rel=EXACT)
    assert read_ies(DATA / "hemi.ies").flux() == pytest.approx(2 * math.pi * 100.0, rel=EXACT)
    assert read_ies(DATA / "iso.ies").lamp_flux is None                  # -1: absolute photometry


def _lambert(step_deg):
    g = np.arange(0.0, 90.0 + 1e-9, step_deg)
    i0 = 1000.0 / math.pi
    return Photometry([0, 360], g, np.stack([i0 * np.cos(np.radians(g))] * 2)), i0


@pytest.mark.parametrize("step", [5.0, 1.0, 0.25])
def test_lambertian_flux_within_interpolation_bound(step):
    """I0 cos(gamma) over the lower hemisphere has flux pi I0. Linear interpolation of the concave
    cos under-estimates it by at most h^2/8 (h the step in radians), so the flux is low by at most
    2 pi I0 h^2/8, i.e. a relative error in [0, h^2/4]; and it converges as h^2 (the error over
    the bound is above 0.2 for every step)."""
    p, i0 = _lambert(step)
    h = math.radians(step)
    rel = (math.pi * i0 - p.flux()) / (math.pi * i0)
    assert 0.0 <= rel <= h * h / 4
    assert rel > 0.2 * h * h / 4


def test_lambertian_file_flux_and_both_formats_agree():
    """lambert.ies (cd) and lambert.ldt (cd/klm for 1000 lm) hold the same numbers: same table,
    exactly; their flux is 1000 lm within the 5-degree bound h^2/4 = 1.9e-3."""
    a, b = read_ies(DATA / "lambert.ies"), read_ldt(DATA / "lambert.ldt")
    np.testing.assert_array_equal(a.c_angles, b.c_angles)
    np.testing.assert_array_equal(a.gamma_angles, b.gamma_angles)
    np.testing.assert_array_equal(a.candela, b.candela)
    h = math.radians(5.0)
    assert 0.0 <= (1000.0 - a.flux()) / 1000.0 <= h * h / 4 + 1e-8          # + the 6-digit rounding
    assert b.info["computed_lor_percent"] == pytest.approx(100.0, abs=0.2)


def test_flux_closed_form_matches_brute_force_quadrature():
    """The closed-form integral of the bilinear interpolant against a midpoint rule on intensity()
    itself, 24 x 24 points per cell: the midpoint rule's error is O(h^2 f''), about 1e-6 relative
    here, so rtol 2e-5."""
    p = read_ies(DATA / "sym_none.ies")
    n = 24
    C, G = p.c_angles, p.gamma_angles
    tc = (np.arange(n) + 0.5) / n
    cs = (C[:-1, None] + np.diff(C)[:, None] * tc).ravel()
    gs = (G[:-1, None] + np.diff(G)[:, None] * tc).ravel()
    wc = np.repeat(np.radians(np.diff(C)) / n, n)
    wg = np.repeat(np.radians(np.diff(G)) / n, n)
    cc, gg = np.meshgrid(cs, gs, indexing="ij")
    brute = float(np.sum(p.intensity(cc, gg) * np.sin(np.radians(gg)) * wc[:, None] * wg[None, :]))
    assert p.flux() == pytest.approx(brute, rel=2e-5)


def test_intensity_interpolation():
    p = read_ies(DATA / "sym_none.ies")
    cc, gg = np.meshgrid(p.c_angles, p.gamma_angles, indexing="ij")
    np.testing.assert_allclose(p.intensity(cc, gg), p.candela, rtol=EXACT)            # at the nodes
    np.testing.assert_allclose(p.intensity(cc + 360.0, gg), p.intensity(cc - 720.0, gg), rtol=EXACT)
    # the centre of a cell is the mean of its four corners (bilinear)
    t = p.candela
    mid = p.intensity(0.5 * (p.c_angles[:-1, None] + p.c_angles[1:, None]),
                      0.5 * (p.gamma_angles[None, :-1] + p.gamma_angles[None, 1:]))
    np.testing.assert_allclose(mid, 0.25 * (t[:-1, :-1] + t[1:, :-1] + t[:-1, 1:] + t[1:, 1:]), rtol=EXACT)
    d = ph.direction_from_angles(cc, gg)
    np.testing.assert_allclose(p.intensity_local(d)[:, 1:-1], p.candela[:, 1:-1], rtol=1e-9)


def test_scaling():
    p = read_ies(DATA / "sym_quadrant.ies")
    f = p.flux()
    assert p.scaled(2.5).flux() == pytest.approx(2.5 * f, rel=EXACT)
    assert p.scaled(maintenance_factor=0.8).flux() == pytest.approx(0.8 * f, rel=EXACT)
    assert p.scaled(target_flux=1234.0).flux() == pytest.approx(1234.0, rel=EXACT)
    assert p.scaled(2.0, maintenance_factor=0.5, target_flux=1234.0).flux() == pytest.approx(1234.0, rel=EXACT)
    q = ph.load_luminaire(DATA / "ldt_isym4.ldt", target_flux=500.0, maintenance_factor=0.9)
    assert q.flux() == pytest.approx(450.0, rel=EXACT)
    for kw, field in [({"multiplier": 0.0}, "multiplier"), ({"multiplier": float("nan")}, "multiplier"),
                      ({"maintenance_factor": 1.5}, "maintenance_factor"),
                      ({"target_flux": -3.0}, "target_flux")]:
        with pytest.raises(PhotometryError) as e:
            p.scaled(**kw)
        assert "sym_quadrant.ies" in str(e.value) and field in str(e.value)
    zero = Photometry([0, 360], [0, 90], np.zeros((2, 2)), source="dark.ies")
    with pytest.raises(PhotometryError, match="dark.ies.*emits nothing"):
        zero.scaled(target_flux=10.0)
    with pytest.raises(PhotometryError, match="dark.ies.*emits nothing"):
        zero.sample([0.5], [0.5])


# --- sampling ----------------------------------------------------------------------------------

SAMPLED = [DATA / "sym_none.ies", DATA / "vrange_0_90.ies", EXAMPLES / "wall-washer.ldt",
           EXAMPLES / "linear-pendant.ies"]
ALPHA = 1e-3                                  # family-wise; Bonferroni over the files below


@pytest.mark.parametrize("path", SAMPLED, ids=lambda p: p.name)
def test_sample_chi_square_against_the_table(path):
    """200 000 seeded samples binned on each cell split 2 x 2 (in C and in cos gamma): the counts
    must fit expected = N x cell flux / 4 / total flux (chi-square, p > ALPHA / 4 files, bins with
    expected < 5 merged). This tests the choice of cell (the table's exact cell flux) and the
    uniform placement inside it. Cells of zero flux must get no sample."""
    p = read_photometry(path)
    t = p.sampling_table()
    n = 200_000
    u = np.random.default_rng(7).random((2, n))
    d, pdf = p.sample(u[0], u[1])
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    c, g = ph.angles_from_direction(d)
    c, cg = np.radians(c), np.cos(np.radians(g))
    j = np.clip(np.searchsorted(t.c_edges, c, side="right") - 1, 0, t.c_edges.size - 2)
    k = np.clip(np.searchsorted(-t.cos_edges, -cg, side="right") - 1, 0, t.cos_edges.size - 2)
    half_c = (c > 0.5 * (t.c_edges[j] + t.c_edges[j + 1])).astype(int)
    half_g = (cg < 0.5 * (t.cos_edges[k] + t.cos_edges[k + 1])).astype(int)
    nj, nk = t.cell_flux.shape
    bins = ((j * nk + k) * 2 + half_c) * 2 + half_g
    counts = np.bincount(bins, minlength=nj * nk * 4).astype(float)
    truth = p.cell_flux()                      # the table's exact cell flux, not the sampler's copy
    assert t.flux == pytest.approx(p.flux(), rel=EXACT)
    expected = np.repeat(truth.ravel() / truth.sum() / 4.0, 4) * n
    assert counts[expected == 0].sum() == 0
    keep = expected > 0
    counts, expected = counts[keep], expected[keep]
    small = expected < 5
    if small.any():
        counts = np.append(counts[~small], counts[small].sum())
        expected = np.append(expected[~small], expected[small].sum())
    chi2, pval = stats.chisquare(counts, expected * counts.sum() / expected.sum())
    assert pval > ALPHA / len(SAMPLED), (chi2, counts.size, pval)


@pytest.mark.parametrize("path", SAMPLED, ids=lambda p: p.name)
def test_sample_pdf_and_weights(path):
    """The returned pdf is the table's pdf at the direction (1e-9; cell edges aside), the pdf
    integrates to 1 over the sphere (1e-12), it is > 0 wherever the intensity is, and the photon
    weight I / pdf averages to the flux (within 5 standard errors of 100 000 samples)."""
    p = read_photometry(path)
    t = p.sampling_table()
    u = np.random.default_rng(8).random((2, 100_000))
    d, pdf = p.sample(u[0], u[1])
    np.testing.assert_allclose(p.pdf(d), pdf, rtol=1e-9)
    omega = np.diff(t.c_edges)[:, None] * (t.cos_edges[:-1] - t.cos_edges[1:])[None, :]
    assert float(np.sum(t.cell_pdf * omega)) == pytest.approx(1.0, rel=EXACT)
    cc, gg = np.meshgrid(np.linspace(0, 360, 181), np.linspace(p.gamma_angles[0], p.gamma_angles[-1], 91))
    dirs = ph.direction_from_angles(cc, gg)
    lit = p.intensity(cc, gg) > 0
    assert np.all(p.pdf(dirs)[lit] > 0)
    w = p.intensity_local(d) / pdf
    assert abs(w.mean() - p.flux()) < 5 * w.std() / math.sqrt(w.size)
    assert np.all(np.isfinite(w))


def test_sample_edges_of_the_unit_square():
    """u = 0 and u = 1 (clamped below 1) give valid directions in lit cells."""
    p = read_ies(DATA / "vrange_0_90.ies")
    d, pdf = p.sample([0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0])
    assert np.all(pdf > 0) and np.all(np.isfinite(d))


# --- the shipped examples ----------------------------------------------------------------------

def test_examples():
    """The examples integrate to the flux they state (0.1 %: their values are rounded to 0.1 cd),
    the IES and LDT downlights agree (0.01 cd: LDT rounded to 0.01 cd/klm x 1.8), and the
    wall-washer throws towards C0."""
    dl = read_ies(EXAMPLES / "downlight-oval.ies")
    dl2 = read_ldt(EXAMPLES / "downlight-oval.ldt")
    assert (dl.version, dl.symmetry, dl2.symmetry) == ("LM-63-2002", "bilateral-0-180", "bilateral-0-180")
    assert dl.flux() == pytest.approx(0.85 * 1800.0, rel=1e-3)
    np.testing.assert_allclose(dl2.candela, dl.candela, atol=0.01)
    assert dl2.info["computed_lor_percent"] == pytest.approx(dl2.info["lor_percent"], abs=0.1)
    ww = read_ldt(EXAMPLES / "wall-washer.ldt")
    assert ww.info["computed_lor_percent"] == pytest.approx(78.0, abs=0.1)
    assert ww.intensity(0.0, 50.0) > 10 * ww.intensity(180.0, 50.0)
    lp = read_ies(EXAMPLES / "linear-pendant.ies")
    assert (lp.version, lp.symmetry, lp.lamp_flux) == ("LM-63-2019", "quadrant", None)
    assert lp.flux() == pytest.approx(4000.0, rel=1e-3)
    assert lp.info["opening_m"] == (0.06, 1.2, 0.04)


# --- bad input ---------------------------------------------------------------------------------

V2002 = (DATA / "v2002.ies").read_text()          # TILT on line 10, numbers on 11.., candela on 15
QUAD = (DATA / "sym_quadrant.ies").read_text()


def _sub(text, old, new, count=1):
    assert old in text, old
    return text.replace(old, new, count)


IES_BAD = [   # name, text, words the message must contain, line (None: not checked)
    ("empty", "", ["empty"], None),
    ("truncated", V2002.rsplit("\n", 2)[0] + "\n", ["ends before", "candela value"], None),
    ("extra-values", V2002 + "7.0\n", ["1 value(s) after the last candela value", "'7.0'"], 16),
    ("negative-candela", _sub(V2002, " 40.0 ", " -40.0 "), ["candela value", "-40.0", "negative"], 15),
    ("nan-candela", _sub(V2002, " 40.0 ", " nan "), ["candela value", "nan", "not a finite number"], 15),
    ("overflow-candela", _sub(V2002, " 40.0 ", " 1e999 "), ["candela value", "inf", "not a finite number"], 15),
    ("not-a-number", _sub(V2002, " 40.0 ", " 4O.0 "), ["'4O.0'", "not a number"], 15),
    ("tilt-include", _sub(V2002, "TILT=NONE", "TILT=INCLUDE"), ["TILT=INCLUDE is not supported", "TILT=NONE"], 10),
    ("tilt-file", _sub(V2002, "TILT=NONE", "TILT=lamp45.tlt"), ["tilt file ('lamp45.tlt')", "not supported"], 10),
    ("no-tilt", _sub(V2002, "TILT=NONE\n", ""), ["no 'TILT=' line"], None),
    ("unknown-header", _sub(V2002, "IESNA:LM-63-2002", "IESNA:LM-63-2005"), ["LM-63-2005", "header"], 1),
    ("type-a", _sub(V2002, "7 1 1 2", "7 1 3 2"), ["type A", "not supported", "type C"], 11),
    ("type-b", _sub(V2002, "7 1 1 2", "7 1 2 2"), ["type B", "not supported"], 11),
    ("type-9", _sub(V2002, "7 1 1 2", "7 1 9 2"), ["photometric type", "must be 1"], 11),
    ("units", _sub(V2002, "7 1 1 2", "7 1 1 3"), ["units type", "feet"], 11),
    ("lamps-0", _sub(V2002, "\n1 1000.0", "\n0 1000.0"), ["number of lamps", ">= 1"], 11),
    ("lumens-0", _sub(V2002, "\n1 1000.0", "\n1 0"), ["lumens per lamp", "-1 for absolute"], 11),
    ("multiplier-0", _sub(V2002, "1000.0 2.0", "1000.0 0"), ["candela multiplier", "> 0"], 11),
    ("n-vertical-float", _sub(V2002, "2.0 7 1", "2.0 7.5 1"), ["number of vertical angles", "integer"], 11),
    ("ballast-negative", _sub(V2002, "0.95 1.0 20", "-0.95 1.0 20"), ["ballast factor", "> 0"], 12),
    ("vertical-not-monotonic", _sub(V2002, "60.0 90.0", "90.0 60.0"), ["vertical angle", "increase strictly"], 13),
    ("vertical-range", _sub(V2002, "\n0.0 30.0 60.0", "\n10.0 30.0 60.0"), ["vertical angles", "from 10 to 180"], 13),
    ("horizontal-not-monotonic", _sub(QUAD, "\n0.0 15.0 30.0 45.0 60.0 75.0 90.0\n", "\n0.0 30.0 15.0 45.0 60.0 75.0 90.0\n"),
     ["horizontal angle", "increase strictly"], 15),
    ("horizontal-range", _sub(QUAD, "\n0.0 15.0 30.0 45.0 60.0 75.0 90.0\n", "\n0.0 20.0 40.0 60.0 80.0 100.0 120.0\n"),
     ["horizontal angles", "from 0 to 120"], 15),
]


def check_bad_file(path, text, reader, words, line):
    """``reader(path)`` refuses ``text`` with a PhotometryError naming the path, the line and ``words``."""
    path.write_text(text)
    with pytest.raises(PhotometryError) as e:
        reader(path)
    msg = str(e.value)
    assert str(path) in msg, msg
    for w in words:
        assert w in msg, (w, msg)
    if line is not None:
        assert e.value.line == line and f"{path}:{line}:" in msg, msg


@pytest.mark.parametrize("name, text, words, line", IES_BAD, ids=[b[0] for b in IES_BAD])
def test_bad_ies(tmp_path, name, text, words, line):
    check_bad_file(tmp_path / f"{name}.ies", text, read_ies, words, line)


LDT = (DATA / "ldt_isym2.ldt").read_text().splitlines()   # C angles on 43..66, gamma 67..79, values 80..248


def _ldt(**changes):
    lines = list(LDT)
    for lineno, value in changes.items():
        lines[int(lineno[1:]) - 1] = value
    return "\n".join(lines) + "\n"


LDT_BAD = [
    ("empty", "", ["empty"], None),
    ("truncated", "\n".join(LDT[:200]), ["ends before", "luminous intensity"], None),
    ("extra-value", "\n".join(LDT + ["1.0"]), ["after the last luminous intensity"], 249),
    ("isym-5", _ldt(l3="5"), ["Isym", "from 0 to 4", "5"], 3),
    ("ityp", _ldt(l2="x"), ["Ityp", "not a number"], 2),
    ("mc-odd", _ldt(l4="23"), ["Isym 2 needs an even number of C planes", "23"], 4),
    ("negative-intensity", _ldt(l100="-3.5"), ["luminous intensity", "-3.5", "negative"], 100),
    ("nan-intensity", _ldt(l100="NaN"), ["luminous intensity", "not a finite number"], 100),
    ("gamma-not-monotonic", _ldt(l70="10.0"), ["gamma angle", "increase strictly"], 70),
    ("gamma-range", _ldt(l79="190.0"), ["gamma angles", "0..180"], 67),
    ("c-not-monotonic", _ldt(l50="80.0"), ["C angle", "increase strictly"], 50),
    ("c-plane-180-missing", _ldt(l55="179.0"), ["Isym 2 needs C plane 13 of 24 at 180", "179"], 55),
    ("lamp-flux-0", _ldt(l29="0"), ["total luminous flux", "> 0"], 29),
    ("lamps-0", _ldt(l27="0"), ["number of lamps", "must not be 0"], 27),
    ("conversion-0", _ldt(l24="0"), ["conversion factor", "> 0"], 24),
    ("dc-negative", _ldt(l5="-15"), ["Dc", ">= 0"], 5),
]


@pytest.mark.parametrize("name, text, words, line", LDT_BAD, ids=[b[0] for b in LDT_BAD])
def test_bad_ldt(tmp_path, name, text, words, line):
    check_bad_file(tmp_path / f"{name}.ldt", text, read_ldt, words, line)


def test_bad_table_and_extension(tmp_path):
    with pytest.raises(PhotometryError, match="t.ies.*c_angles.*0 to 360"):
        Photometry([0, 180], [0, 90], np.ones((2, 2)), source="t.ies")
    with pytest.raises(PhotometryError, match="t.ies.*candela.*-1.0"):
        Photometry([0, 360], [0, 90], [[1, 1], [1, -1]], source="t.ies")
    with pytest.raises(PhotometryError, match="gamma_angles"):
        Photometry([0, 360], [90, 0], np.ones((2, 2)))
    (tmp_path / "lamp.xyz").write_text("x")
    with pytest.raises(PhotometryError, match=r"lamp.xyz.*'\.xyz'.*\.ies.*\.ldt"):
        read_photometry(tmp_path / "lamp.xyz")
    with pytest.raises(PhotometryError, match="missing.ies.*cannot be read"):
        read_ies(tmp_path / "missing.ies")
