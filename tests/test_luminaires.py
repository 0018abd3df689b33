"""Measured luminaires and photometric lights, end to end: the device sampler against the numpy
SamplingTable, photon directions (chi-square) and intensities (per direction bin) read back from
a photon pass, total flux in a closed black box, photometric in/out independent of the luminous
efficacy, luminance in cd/m^2 against a closed form, the IES parser against Radiance's ies2rad,
fuzzed luminaire files, and the shipped scene.

Every draw is seeded, so each test is deterministic; each tolerance says why it is what it is.
Chi-square tests: N_CHI2 = 3 in this file, each must have p > ALPHA / N_CHI2 with a family-wise
ALPHA = 1e-3 (Bonferroni, as tests/test_sampling.py); every bin expects >= 200 photons.

``python tests/test_luminaires.py`` prints the table of bad luminaire files and their messages for
docs/robustness.md (from :data:`BAD_FILES`).
"""
from __future__ import annotations

import math
import re
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from conftest import PHOTON_DIRECT, closed_box_walls
from ppm_cl import photometry
from ppm_cl.photometry import PhotometryError, PhotometryWarning, SamplingTable, read_photometry
from ppm_cl.render import Renderer
from ppm_cl.run import loop
from ppm_cl.scene.format import SceneError, load_scene
from ppm_cl.scene.types import LuminaireLight, PointLight, Scene
from ppm_cl.validation.closed_form import point_plane_radiance

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "luminaires"
EXAMPLES = ROOT / "scenes" / "luminaires"
TEST_CL = ROOT / "tests" / "cl" / "sampling_test.cl"
N_CHI2 = 3
ALPHA = 1e-3
P_MIN = ALPHA / N_CHI2
SEED = 20240611


def lum_block(file, position=(0.0, 0.0, 0.0), **fields) -> str:
    """A [[lights]] table of type luminaire (``fields`` in TOML syntax, e.g. roll = 30.0)."""
    lines = ['[[lights]]', 'type = "luminaire"', f'file = "{file}"', f"position = {list(position)}"]
    lines += [f"{k} = {v!r}" if not isinstance(v, (list, tuple)) else f"{k} = {list(v)}" for k, v in fields.items()]
    return "\n".join(lines) + "\n"


def sphere_scene(folder: Path, lights: str, albedo: float = 0.0) -> Path:
    """A closed black sphere of radius 1 around the origin, camera inside: every photon from a
    light at the origin is stored once, at the point of the sphere in its direction."""
    p = Path(folder) / "sphere.toml"
    p.write_text(textwrap.dedent(f"""\
        [camera]
        position = [0.0, 0.0, 0.5]
        look_at = [0.0, 0.0, -1.0]
        fov = 60.0
        resolution = [8, 8]
        [materials.black]
        type = "diffuse"
        albedo = {albedo}
        [[shapes]]
        type = "sphere"
        material = "black"
        center = [0.0, 0.0, 0.0]
        radius = 1.0
        """) + lights)
    return p


def box_scene(folder: Path, lights: str, albedo: float = 0.0, resolution=(16, 16)) -> Path:
    """A closed box [-1, 1]^3 of one diffuse material, camera inside (as tests/test_render.py's)."""
    walls = closed_box_walls("wall")
    p = Path(folder) / "box.toml"
    p.write_text(textwrap.dedent(f"""\
        [camera]
        position = [0.0, 0.0, 0.9]
        look_at = [0.0, 0.0, 0.0]
        fov = 70.0
        resolution = {list(resolution)}
        [materials.wall]
        type = "diffuse"
        albedo = {albedo}
        """) + walls + lights)
    return p


def photon_pass(scene_path, device, n: int, seed: int = SEED):
    """One photon pass of ``n`` photons: (scene, stored positions (k, 3), stored RGB flux (k, 3)),
    float64, read back from the radiance grid."""
    r = Renderer(scene_path, passes=1, photons_per_pass=n, radius=0.1, device=device, photon_slots=1, **PHOTON_DIRECT)
    k = r.pass_kernels
    stored = k.photons(seed, 1)
    g = k.grid.read(stored)
    return r.scene, g["pos"].astype(np.float64), g["pow"].astype(np.float64)


def lumens(rgb) -> np.ndarray:
    """Luminous flux (lm) of radiometric RGB power (W): K x luminance, the one conversion back."""
    return photometry.watts_to_lumens(rgb)


# --- the device sampler against the numpy SamplingTable -----------------------------------------

SAMPLER_FILES = [DATA / "sym_none.ies", DATA / "hemi.ies", DATA / "vrange_90_180.ies", DATA / "iso.ies",
                 EXAMPLES / "downlight-oval.ies", EXAMPLES / "wall-washer.ldt", EXAMPLES / "linear-pendant.ies"]


def _float32_table(st: SamplingTable) -> SamplingTable:
    """``st`` with the arrays the device reads rounded to float32 (its bins are then the device's)."""
    f = lambda a: np.asarray(a, np.float32).astype(np.float64)  # noqa: E731
    return SamplingTable(f(st.c_edges), f(st.gamma_edges), np.cos(f(st.gamma_edges)), f(st.marginal_cdf),
                         f(st.conditional_cdf), st.cell_flux, f(st.cell_pdf), st.flux)


@pytest.mark.parametrize("path", SAMPLER_FILES, ids=[p.name for p in SAMPLER_FILES])
def test_device_sampler_matches_the_numpy_table(device, path):
    """cl/sampling.h sample_luminaire_local against SamplingTable.sample on the same uniform numbers
    (t_rng's stream), the table placed second in a two-luminaire buffer (the offset is used).
    The numpy table gets the device's float32 CDFs, so both pick the same cell for every sample;
    inside it the float32 arithmetic differs from float64 by a few ulps: directions within 2e-6
    (the largest difference measured is ~5e-7: float32 cos/sin of angles up to 2 pi), weights
    I / (Phi pdf) within 2e-5 relative plus 5e-6 absolute (the weights are ~1: bilinear I and the
    pdf in float32, and the interpolation parameters, gamma by atan2, a few float32 ulps off, which
    near a zero of I, e.g. at the horizon of a 90-180 table, is a relative error of ~3e-5 on a
    weight of 0.03; measured worst absolute difference 1.3e-6)."""
    n = 200_000
    first = LuminaireLight(np.zeros(3), np.eye(3), read_photometry(DATA / "lambert.ies"))
    light = LuminaireLight(np.zeros(3), np.eye(3), read_photometry(path))
    a, b = first.table(), light.table()
    buf = device.to_device(np.concatenate([a, b]).astype(np.float32))
    out = device.empty(16 * n)
    device.launch(device.kernel(TEST_CL, "t_luminaire"), n, np.uint32(SEED), np.uint32(0), buf,
                  np.uint32(a.size), out)
    got = device.read(out, (n, 4), np.float32).astype(np.float64)
    u = device.empty(4 * n * 2)
    device.launch(device.kernel(TEST_CL, "t_rng"), n, np.uint32(SEED), np.uint32(0), np.int32(2), u)
    uu = device.read(u, (n, 2), np.float32).astype(np.float64)

    st = light.photometry.sampling_table()
    ref = _float32_table(st)
    d, pdf = ref.sample(uu[:, 0], uu[:, 1])
    w = light.photometry.intensity_local(d) / (st.flux * pdf)
    assert np.abs(got[:, :3] - d).max() < 2e-6
    np.testing.assert_allclose(np.linalg.norm(got[:, :3], axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(got[:, 3], w, rtol=2e-5, atol=5e-6)
    # the weights average to 1: E[I / (Phi pdf)] = 1 (4 standard errors)
    assert abs(got[:, 3].mean() - 1.0) < 4 * got[:, 3].std() / math.sqrt(n) + 1e-6


# --- photon directions and intensities, read back from a photon pass ----------------------------

#: (file, aim, roll): aimed and rolled so that a wrong device frame (swapped, mirrored or unrolled
#: axes) puts photons in the wrong cells; sym_none has no symmetry at all (I(C) != I(-C)).
PASS_CASES = [("sym_none.ies", (0.3, -0.8, 0.5), 35.0), ("downlight-oval.ies", (1.0, 0.2, 0.0), -60.0),
              ("wall-washer.ldt", (0.0, -1.0, 0.0), 90.0)]
N_PASS = 400_000


def _file(name):
    return DATA / name if (DATA / name).exists() else EXAMPLES / name


@pytest.fixture(scope="module")
def sphere_passes(device, tmp_path_factory):
    """One photon pass of N_PASS photons per PASS_CASES entry, the luminaire at the centre of the
    black sphere: {file: (light, local unit directions (k, 3), stored luminous flux (k,) lm)}."""
    out = {}
    for name, aim, roll in PASS_CASES:
        d = tmp_path_factory.mktemp(name.replace(".", "_"))
        shutil.copy(_file(name), d / name)
        scene, pos, pw = photon_pass(sphere_scene(d, lum_block(name, aim=list(aim), roll=roll,
                                                                 colour=[1.0, 0.6, 0.3])), device, N_PASS)
        light = scene.lights[0]
        local = light.to_local(pos / np.linalg.norm(pos, axis=1, keepdims=True))
        out[name] = (light, local, lumens(pw))
    return out


@pytest.mark.parametrize("name", [c[0] for c in PASS_CASES])
def test_photon_directions_chi_square_against_the_candela_table(sphere_passes, name):
    """Every photon is stored once, on the sphere in its direction. Binned in the luminaire's
    (C, gamma) cells (in its own frame, from the host's aim and roll), the counts must follow the
    table: cell probability = the exact flux of the bilinear candela in the cell / the table's
    flux (Photometry.cell_flux). Cells expecting < 200 photons are pooled into one bin; cells of
    zero flux must get no photon at all."""
    light, local, _ = sphere_passes[name]
    p = light.photometry
    assert len(local) == N_PASS
    c, g = photometry.angles_from_direction(local)
    j = np.clip(np.searchsorted(p.c_angles, c, side="right") - 1, 0, p.c_angles.size - 2)
    k = np.clip(np.searchsorted(p.gamma_angles, g, side="right") - 1, 0, p.gamma_angles.size - 2)
    inside = (g >= p.gamma_angles[0] - 1e-4) & (g <= p.gamma_angles[-1] + 1e-4)
    assert inside.all(), f"{(~inside).sum()} photons outside the table's gamma range"
    counts = np.zeros((p.c_angles.size - 1, p.gamma_angles.size - 1))
    np.add.at(counts, (j, k), 1.0)
    prob = p.cell_flux() / p.flux()
    assert counts[prob <= 0].sum() == 0
    exp = prob.ravel() * N_PASS
    obs = counts.ravel()
    small = exp < 200
    o = np.append(obs[~small], obs[small].sum())
    e = np.append(exp[~small], exp[small].sum())
    if e[-1] < 200:                                  # too little to pool: fold it into the largest bin
        big = np.argmax(e[:-1])
        o[big] += o[-1]
        e[big] += e[-1]
        o, e = o[:-1], e[:-1]
    res = stats.chisquare(o, e * o.sum() / e.sum())
    print(f"{name}: chi-square {res.statistic:.1f} on {len(o) - 1} dof, p = {res.pvalue:.3g}")
    assert res.pvalue > P_MIN, f"chi-square {res.statistic:.1f} on {len(o) - 1} dof, p = {res.pvalue:.3g}"


@pytest.mark.parametrize("name", [c[0] for c in PASS_CASES])
def test_intensity_in_each_direction_equals_the_table(sphere_passes, name):
    """The black-sphere check: the luminous flux (lm) stored in each direction bin (12 x 9 bins in
    (C, gamma) that cut across the table's cells, so the bilinear weighting inside a cell is
    tested, not only the cell probabilities) equals the integral of the table's bilinear
    intensity over the bin (midpoint rule on 48 x 48 sub-cells per bin in (C, gamma) with the sin
    gamma Jacobian: < 1e-4 relative). Tolerance: 5 standard deviations of the bin's Monte Carlo
    sum (sqrt of the sum of its photons' squared flux, compound Poisson) plus 2e-4 of the
    expectation (float32 rounding, quadrature): the average intensity flux / solid angle of every
    bin is the table's to that precision. A bin the table gives nothing gets exactly nothing."""
    light, local, lm = sphere_passes[name]
    p = light.photometry
    c, g = photometry.angles_from_direction(local)
    ce, ge = np.linspace(0.0, 360.0, 13) + 7.0, np.linspace(0.0, 180.0, 10)
    ce[-1] = ce[0] + 360.0
    cc = np.mod(c - ce[0], 360.0) + ce[0]
    obs, _, _ = np.histogram2d(cc, g, bins=[ce, ge], weights=lm)
    sq, _, _ = np.histogram2d(cc, g, bins=[ce, ge], weights=lm ** 2)
    m = 48
    exp = np.zeros_like(obs)
    for a in range(len(ce) - 1):
        cs = ce[a] + (np.arange(m) + 0.5) * (ce[a + 1] - ce[a]) / m
        for b in range(len(ge) - 1):
            gs = ge[b] + (np.arange(m) + 0.5) * (ge[b + 1] - ge[b]) / m
            cg, gg = np.meshgrid(cs, gs, indexing="ij")
            da = np.radians(ce[a + 1] - ce[a]) / m * np.radians(ge[b + 1] - ge[b]) / m
            exp[a, b] = (p.intensity(cg, gg) * np.sin(np.radians(gg))).sum() * da
    assert obs.sum() == pytest.approx(p.flux(), rel=0.01)
    zero = exp <= 1e-9 * exp.max()
    assert np.all(obs[zero] == 0)
    sd = np.sqrt(sq)
    bad = np.abs(obs - exp) > 5 * sd + 2e-4 * exp
    assert not bad.any(), (f"{bad.sum()} bins off; worst: observed {obs[bad][:4]}, expected {exp[bad][:4]}, "
                           f"sd {sd[bad][:4]}")
    # the same in candela: the bin's mean intensity, flux / solid angle, is the table's mean there
    omega = np.radians(np.diff(ce))[:, None] * (np.cos(np.radians(ge[:-1])) - np.cos(np.radians(ge[1:])))[None, :]
    z = (obs - exp) / np.where(sd > 0, sd, 1.0)
    print(f"{name}: {len(obs.ravel())} bins, max |z| = {np.abs(z).max():.2f}, mean intensity "
          f"{obs.sum() / omega.sum():.2f} cd (table {exp.sum() / omega.sum():.2f} cd)")


def test_total_flux_in_a_closed_black_box_equals_the_tables_times_the_multipliers(device, tmp_path):
    """Every photon is stored once at its first (black) wall, so the stored luminous flux is what
    the lights emit: each luminaire's table flux (the exact integral of the bilinear table, from
    the file, read again here) times multiplier x maintenance factor (or the target flux times
    them), plus a photometric point light's flux. Tolerance: 4 standard deviations of the sum of
    the stored photons (from their own spread: the luminaire weights and the pick between lights)
    plus 1e-4 (float32 rounding on 200k summands)."""
    for f in ("downlight-oval.ies", "wall-washer.ldt"):
        shutil.copy(EXAMPLES / f, tmp_path / f)
    lights = (lum_block("downlight-oval.ies", (0.2, 0.3, -0.1), multiplier=1.5, maintenance_factor=0.8,
                        look_at=[1.0, -1.0, 0.0], roll=10.0)
              + lum_block("wall-washer.ldt", (-0.3, 0.5, 0.2), flux=900.0, multiplier=0.5, colour=[1.0, 0.8, 0.5])
              + '[[lights]]\ntype = "point"\nposition = [0.0, -0.5, 0.0]\nflux = 300.0\ncolour = [0.4, 0.6, 1.0]\n')
    n = 200_000
    scene, pos, pw = photon_pass(box_scene(tmp_path, lights), device, n)
    assert len(pw) == n
    want = (read_photometry(EXAMPLES / "downlight-oval.ies").flux() * 1.5 * 0.8 + 900.0 * 0.5 + 300.0)
    assert sum(x.flux() if isinstance(x, LuminaireLight) else lumens(x.power()) for x in scene.lights) \
        == pytest.approx(want, rel=1e-12)
    lm = lumens(pw)
    sd = lm.std() * math.sqrt(n)
    assert abs(lm.sum() - want) < 4 * sd + 1e-4 * want, (lm.sum(), want, sd)
    # per channel the same (RGB W: the radiometric power the lights report)
    power = scene.total_power()
    sdc = pw.std(axis=0) * math.sqrt(n)
    assert np.all(np.abs(pw.sum(axis=0) - power) < 4 * sdc + 1e-4 * power)


# --- photometric units in, photometric units out ---------------------------------------------

PHOTOMETRIC_LIGHTS = """
[[lights]]
type = "point"
position = [0.3, 0.2, -0.2]
candela = 120.0
colour = [1.0, 0.7, 0.4]
[[lights]]
type = "spot"
position = [-0.4, 0.8, 0.0]
direction = [0.2, -1.0, 0.1]
flux = 400.0
cone_angle = 35.0
falloff = 3.0
[[lights]]
type = "area"
corner = [-0.2, 0.99, -0.2]
u = [0.4, 0.0, 0.0]
v = [0.0, 0.0, 0.4]
luminance = 2000.0
colour = [0.8, 0.9, 1.0]
[[lights]]
type = "ies"
file = "downlight-oval.ies"
position = [0.5, 0.9, 0.4]
aim = [-0.3, -1.0, -0.2]
flux = 800.0
"""


def _photometric_render(folder: Path, device):
    shutil.copy(EXAMPLES / "downlight-oval.ies", folder / "downlight-oval.ies")
    scene = load_scene(box_scene(folder, PHOTOMETRIC_LIGHTS, albedo=0.6, resolution=(24, 24)))
    r = Renderer(scene, passes=2, photons_per_pass=20_000, radius=0.08, seed=5, device=device)
    loop(r)
    return r.image().astype(np.float64)


def test_photometric_in_and_out_does_not_depend_on_the_efficacy(device, tmp_path, monkeypatch):
    """Lights in cd, lm and cd/m^2 (point, spot, area, luminaire; coloured), the image read back
    as luminance K x Y in cd/m^2: the same for K = 179 and for K = 683, the one constant
    monkeypatched (every conversion reads it at call time). The radiometric image scales by
    179/683; the photometric one agrees to 1e-5 relative (float32 rounding of the scaled photon
    fluxes and sums: the photon paths, the radius and the grid are the same)."""
    assert photometry.LUMINOUS_EFFICACY == 179.0
    rgb_179 = _photometric_render(tmp_path, device)
    nits_179 = photometry.radiance_to_nits(rgb_179)
    monkeypatch.setattr(photometry, "LUMINOUS_EFFICACY", 683.0)
    rgb_683 = _photometric_render(tmp_path, device)
    nits_683 = photometry.radiance_to_nits(rgb_683)
    assert nits_179.mean() > 1.0
    assert np.mean(rgb_683) == pytest.approx(np.mean(rgb_179) * 179.0 / 683.0, rel=1e-5)
    np.testing.assert_allclose(nits_683, nits_179, rtol=1e-5, atol=1e-6 * nits_179.max())


def test_image_luminance_reads_in_cd_per_m2(device, tmp_path):
    """point-plane with its light given as 1500 cd (a coloured one): K x Y of the image is the
    closed-form luminance rho / pi x E = rho / pi x I h / (h^2 + r^2)^(3/2) cd/m^2. The image
    mean within 1 % (as tests/test_render.py's radiometric version: photon noise ~0.3 % at 8 x
    50k photons, kernel bias ~0.1 %; 1 % catches a factor error such as a wrong K or colour
    normalisation)."""
    text = (ROOT / "scenes/point-plane.toml").read_text().replace(
        "intensity = [10.0, 10.0, 10.0]   # W/sr", 'candela = 1500.0\ncolour = [1.0, 0.55, 0.2]')
    assert "candela" in text
    path = tmp_path / "pp.toml"
    path.write_text(text)
    r = Renderer(path, passes=8, photons_per_pass=50_000, resolution=(48, 48), seed=13, device=device)
    loop(r)
    W, H, cam = r.width, r.height, r.scene.camera
    f, rt, up = cam.frame()
    ty = np.tan(np.radians(cam.fov_y) / 2)
    px, py = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = f + (2 * px / W - 1)[..., None] * rt * ty * W / H + (1 - 2 * py / H)[..., None] * up * ty
    hit = cam.position + (-cam.position[1] / d[..., 1])[..., None] * d
    truth = point_plane_radiance(np.hypot(hit[..., 0], hit[..., 2]), intensity=1500.0)     # cd/m^2
    nits = photometry.radiance_to_nits(r.image().astype(np.float64))
    assert abs(nits.mean() / truth.mean() - 1.0) < 0.01


@pytest.mark.parametrize("direct_light", ["photons", "rays"])
def test_luminaire_over_a_plane_matches_the_direct_closed_form(device, tmp_path, direct_light):
    """point-plane with its point light replaced by the (asymmetric, tilted and rolled) wall-washer:
    the plane's radiance is direct light only, rho / pi x I(w) cos / d^2 with I the table's
    bilinear intensity towards each point (ppm_cl.validation.closed_form.direct_radiance, pixel
    averages on a 4 x 4 grid). The image mean within 1.5 % (photon noise ~0.3 % at 16 x 50k
    photons, kernel bias on the beam's edges ~0.5 %; measured 0.02 %, 0.13 %, 0.24 % for seeds 21,
    22, 23); per pixel where the beam is (reference > 5 % of its peak), the z-scores (error minus
    the estimated bias, over the estimated noise) have a spread in 0.7..1.4, as tests/test_render.py
    asks of the radiometric point-plane (measured 1.07..1.11). The beam's dark fringe, a few photons
    per disc in 16 passes, is left out: its per-pixel statistics are not yet normal (spread 1.8
    there). A wrong frame or weighting moves the beam and breaks both.

    With ``direct_light = "rays"`` (the default) the image is the shadow rays' exact direct light at
    the jittered hitpoints, nothing bounces, and no photon is stored: the mean within 0.5 % (the
    Sobol hitpoints average the pixel; measured 0.001 %), and every pixel within its bound, which is
    there the direct light's spread over the pixel plus the Poisson limit on the unseen photon part
    (conservative: z-spread ~0.02)."""
    from ppm_cl.validation.closed_form import reference_image
    shutil.copy(EXAMPLES / "wall-washer.ldt", tmp_path / "ww.ldt")
    text = (ROOT / "scenes/point-plane.toml").read_text().replace(
        '[[lights]]\ntype = "point"\nposition = [0.0, 1.0, 0.0]\nintensity = [10.0, 10.0, 10.0]   # W/sr',
        lum_block("ww.ldt", (0.3, 1.0, -0.2), aim=[0.2, -1.0, 0.1], roll=-40.0, colour=[1.0, 0.7, 0.5]))
    assert "ww.ldt" in text
    path = tmp_path / "lp.toml"
    path.write_text(text)
    r = Renderer(path, passes=16, photons_per_pass=50_000, resolution=(48, 48), seed=21, device=device,
                 direct_light=direct_light)
    loop(r)
    est = r.estimate()
    ref = reference_image(r.scene, ss=4, device=device).reshape(-1, 3)
    Yref = ref @ np.array(photometry.LUMINANCE_WEIGHTS)
    Y = est.radiance[:, 3]
    assert est.covered.all()
    if direct_light == "rays":
        assert r.state.s_count.sum() == 0
        assert abs(Y.mean() / Yref.mean() - 1.0) < 0.005, (Y.mean(), Yref.mean())
        assert np.all(np.abs(Y - Yref) <= est.bound[:, 3])
        return
    assert abs(Y.mean() / Yref.mean() - 1.0) < 0.015, (Y.mean(), Yref.mean())
    z = (Y - Yref - est.bias[:, 3]) / (est.noise[:, 3] / est.t_quantile)
    lit = Yref > 0.05 * Yref.max()                 # 54 % of the pixels: the beam, not its dark fringe
    assert 0.7 < np.std(z[lit]) < 1.4, np.std(z[lit])


# --- the parser against Radiance's ies2rad ------------------------------------------------------

def _ies2rad() -> str | None:
    from ppm_cl.scene.radiance import RadianceError, radiance_bin
    try:
        return radiance_bin("ies2rad")
    except RadianceError:
        return None


IES_FILES = sorted(DATA.glob("*.ies")) + sorted(EXAMPLES.glob("*.ies"))
IES2RAD = _ies2rad()


def radiance_candela(ies: Path, folder: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Run ``ies2rad -dm -t default`` on ``ies`` and read back the candela it tabulates:
    (horizontal angles, vertical angles, candela (nH, nV), the brightdata correction function).

    ies2rad writes a ``.dat`` (1 or 2 dimensions: ``start end count`` each, or ``0 0 count`` and
    the angles; then the values, the last dimension fastest) holding candela / 179 (its
    WHTEFFICACY) **before** the file's multipliers, and a ``.rad`` whose ``brightdata`` primitive
    has the multiplier as its first real argument: candela multiplier x ballast factor (x the
    1986/1991 ballast-lamp factor), for a ``flatcorr`` source also divided by the emitting area
    (so the radiance of the flat face comes out). So: candela = 179 x multiplier x dat for
    ``boxcorr``, x the area of the ``.d``/``.u`` polygon (or ring) in the ``.rad`` for ``flatcorr``."""
    name = ies.stem
    shutil.copy(ies, folder / ies.name)
    subprocess.run([IES2RAD, "-dm", "-t", "default", "-o", name, ies.name], cwd=folder, check=True,
                   capture_output=True, timeout=60)
    rad = (folder / f"{name}.rad").read_text()
    tok = rad.split()
    i = tok.index("brightdata")
    ns = int(tok[i + 2])
    sargs = tok[i + 3:i + 3 + ns]
    j = i + 3 + ns
    assert tok[j] == "0", "brightdata has integer arguments"
    mult = float(tok[j + 2])
    corr = sargs[0]
    if corr == "flatcorr":
        m = re.search(r"_light' (polygon|ring) '[^']*'\s+0\s+0\s+(\d+)\s+([^']*?)(?:\n\s*\n|$)", rad)
        assert m, "no emitting surface in the .rad"
        vals = np.array(m.group(3).split(), float)
        if m.group(1) == "polygon":
            v = vals.reshape(-1, 3)
            area = 0.5 * np.linalg.norm(np.cross(v - v[0], np.roll(v, -1, axis=0) - v[0]).sum(axis=0))
        else:                                           # ring: centre, normal, r0, r1
            area = math.pi * (vals[7] ** 2 - vals[6] ** 2)
        mult *= area
    elif corr != "boxcorr":
        raise AssertionError(f"{ies.name}: ies2rad used {corr!r}; this test reads flatcorr and boxcorr")
    dat = (folder / sargs[1].strip("'")).read_text().split()
    nd, pos, axes = int(dat[0]), 1, []
    for _ in range(nd):
        a, b, cnt = float(dat[pos]), float(dat[pos + 1]), int(dat[pos + 2])
        pos += 3
        if a == 0 and b == 0:                          # listed angles
            axes.append(np.array(dat[pos:pos + cnt], float))
            pos += cnt
        else:
            axes.append(np.linspace(a, b, cnt))
    values = np.array(dat[pos:], float)
    h, v = (np.array([0.0]), axes[0]) if nd == 1 else axes
    return h, v, 179.0 * mult * values.reshape(len(h), len(v)), corr


@pytest.mark.skipif(IES2RAD is None, reason="Radiance's ies2rad is not installed (pip install pyradiance, "
                                            "in the 'test' extra)")
@pytest.mark.parametrize("path", IES_FILES, ids=[p.name for p in IES_FILES])
def test_parser_agrees_with_radiance_ies2rad(path, tmp_path):
    """At every angle ies2rad tabulates (the file's own horizontal and vertical angles), our
    candela (Photometry.intensity there: the table value itself, multiplier, ballast factor and
    symmetry expansion applied) equals Radiance's 179 x multiplier x dat value. Tolerance 3e-5
    relative: ies2rad prints 6 significant digits (%g) of the value, of the multiplier and of
    the corner coordinates (the flat area), each <= 5e-6 relative; plus 1e-6 of the peak for the
    zeros."""
    try:
        h, v, cd, corr = radiance_candela(path, tmp_path)
    except (OSError, subprocess.CalledProcessError) as e:
        pytest.skip(f"ies2rad does not run here: {e}")
    ours = read_photometry(path).intensity(h[:, None], v[None, :])
    np.testing.assert_allclose(ours, cd, rtol=3e-5, atol=1e-6 * ours.max())


# --- fuzzed luminaire files: a PhotometryError (or SceneError), never anything else ---------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

FUZZ_SOURCES = [DATA / "v2002.ies", DATA / "sym_quadrant.ies", DATA / "ldt_isym0.ldt", DATA / "ldt_isym3.ldt",
                EXAMPLES / "downlight-oval.ies", EXAMPLES / "wall-washer.ldt", DATA / "v1986.ies"]
_TOKENS = st.sampled_from(["0", "-1", "1", "2", "3", "4", "90", "180", "360", "1e40", "-1e40", "nan", "inf",
                           "x", "", "1.5", "-0", "999999999", "0.0001", "1,5", "TILT=INCLUDE", "[MORE]", "\x00"])


@st.composite
def mutated_luminaire(draw):
    path = draw(st.sampled_from(FUZZ_SOURCES))
    lines = path.read_text().splitlines()
    for _ in range(draw(st.integers(1, 4))):
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        action = draw(st.sampled_from(["token", "token", "token", "delete", "duplicate", "truncate", "text"]))
        if action == "token":
            words = lines[i].split()
            if words:
                words[draw(st.integers(0, len(words) - 1))] = draw(_TOKENS)
            lines[i] = " ".join(words)
        elif action == "delete":
            del lines[i]
        elif action == "duplicate":
            lines.insert(i, lines[i])
        elif action == "truncate":
            lines = lines[:i]
        else:
            lines[i] = draw(st.text(max_size=12))
    return path.suffix, "\n".join(lines) + "\n"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(case=mutated_luminaire())
def test_mutated_luminaire_files_give_photometry_or_scene_errors_only(tmp_path, case):
    """Random damage to real files (a token replaced by a hostile one, lines deleted, duplicated,
    cut or replaced by random text): parsing, scaling, sampling and loading in a scene either
    work or raise PhotometryError / SceneError naming the file; nothing else, no numpy warning."""
    ext, text = case
    f = tmp_path / f"fuzz{ext}"
    f.write_text(text, encoding="utf-8", errors="surrogatepass")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        warnings.simplefilter("ignore", PhotometryWarning)
        try:
            p = photometry.load_luminaire(f, multiplier=2.0, maintenance_factor=0.9, target_flux=500.0)
            table = p.sampling_table()
            assert np.all(np.isfinite(table.cell_pdf)) and table.flux > 0
            assert np.all(np.isfinite(LuminaireLight(np.zeros(3), np.eye(3), p).table()))
        except PhotometryError as e:
            assert str(e).startswith(str(f)) or e.file is None
        try:
            load_scene(sphere_scene(tmp_path, lum_block(f.name)))
        except SceneError as e:
            assert str(e).startswith(str(tmp_path / "sphere.toml"))


# --- bad luminaire files: the message (docs/robustness.md) -------------------------------------

def _v2002(old: str, new: str):
    text = (DATA / "v2002.ies").read_text()
    assert old in text, old
    return text.replace(old, new, 1)


def _ldt_line(n: int, new: str):
    lines = (EXAMPLES / "wall-washer.ldt").read_text().splitlines()
    lines[n - 1] = new
    return "\n".join(lines) + "\n"


#: (case, file name, content, words in the message (alternatives split by " || ")): each a
#: luminaire light's `file` in a scene.
BAD_FILES = [
    ("IES: empty file", "empty.ies", "", "is empty: not an IES LM-63 file"),
    ("IES: no TILT line", "notilt.ies", _v2002("TILT=NONE\n", ""), "has no 'TILT=' line"),
    ("IES: TILT=INCLUDE", "tilt.ies", _v2002("TILT=NONE", "TILT=INCLUDE"), "TILT=INCLUDE is not supported"),
    ("IES: unknown header", "header.ies", _v2002("IESNA:LM-63-2002", "IESNA:LM-63-2031"),
     "is not a known LM-63 header"),
    ("IES: a word among the candela values", "word.ies", _v2002("70.0", "seventy"),
     ":15: field 'candela value 3 of 7' = 'seventy': is not a number"),
    ("IES: a negative candela value", "negative.ies", _v2002("70.0", "-70.0"), "is negative"),
    ("IES: nan among the candela values", "nan.ies", _v2002("70.0", "nan"), "is not a finite number"),
    ("IES: one candela value missing (truncated)", "short.ies", _v2002(" 5.0", ""),
     "the file ends before candela value 7 of 7"),
    ("IES: one value too many", "long.ies", _v2002(" 5.0", " 5.0 1.0"), "1 value(s) after the last candela value"),
    ("IES: angles not increasing", "order.ies", _v2002("0.0 30.0 60.0", "0.0 60.0 30.0"), "must increase strictly"),
    ("IES: type B photometry", "typeb.ies", _v2002("7 1 1 2", "7 1 2 2"), "type B photometry is not supported"),
    ("IES: vertical angles 0 to 170", "vrange.ies", _v2002("180.0\n", "170.0\n"),
     "type C vertical angles must run from 0 to 90, 90 to 180 or 0 to 180"),
    ("IES: ballast factor 0", "ballast.ies", _v2002("0.95 1.0 20", "0 1.0 20"), "field 'ballast factor' = 0.0"),
    ("EULUMDAT: Isym 7", "isym.ldt", _ldt_line(3, "7"), "field 'Isym (symmetry indicator)' = 7: must be from 0 to 4"),
    ("EULUMDAT: a word for the lamp flux", "flux.ldt", _ldt_line(29, "lots"),
     "field 'total luminous flux of lamps (set 1)' = 'lots': is not a number"),
    ("EULUMDAT: truncated after the header", "trunc.ldt", "\n".join(
        (EXAMPLES / "wall-washer.ldt").read_text().splitlines()[:20]) + "\n", "truncated EULUMDAT file"),
    ("all candela values 0", "dark.ies", _v2002("100.0 90.0 70.0 40.0 20.0 10.0 5.0", "0 0 0 0 0 0 0"),
     "the luminaire emits nothing"),
    ("a .txt file", "lamp.txt", "not photometry\n", "must be an IES LM-63 ('.ies') or EULUMDAT ('.ldt') file"),
    ("binary junk named .ies", "junk.ies", bytes(np.random.default_rng(1).integers(0, 256, 600, dtype=np.uint8)),
     "is not a known LM-63 header || has no 'TILT=' line"),
]


def _bad_file_message(folder: Path, name: str, content) -> str:
    f = folder / name
    (f.write_bytes if isinstance(content, bytes) else f.write_text)(content)
    scene = sphere_scene(folder, lum_block(name))
    try:
        load_scene(scene)
    except SceneError as e:
        return str(e)
    return "(loaded!)"


@pytest.mark.parametrize("case", BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_bad_luminaire_file_message_names_file_line_and_field(tmp_path, case):
    what, name, content, words = case
    msg = _bad_file_message(tmp_path, name, content)
    assert msg.startswith(f"{tmp_path / 'sphere.toml'}: [lights[0]] field 'file' = \"{name}\": "), msg
    assert any(w in msg for w in words.split(" || ")), msg
    if what.startswith(("IES", "EULUMDAT")) and "empty" not in what:       # the file and its line
        assert re.search(re.escape(str((tmp_path / name).resolve())) + r":\d+: ", msg), "no file:line"


def test_cli_bad_luminaire_file_exit_2(tmp_path):
    (tmp_path / "word.ies").write_text(_v2002("70.0", "seventy"))
    scene = sphere_scene(tmp_path, lum_block("word.ies"))
    p = subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", str(scene), "-o", str(tmp_path / "x.exr"),
                        "--passes", "1", "-q"], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ppm-cl: ") and "word.ies:15: field 'candela value 3 of 7'" \
        in lines[0], p.stderr


# --- the scene side ---------------------------------------------------------------------------

def test_luminaire_fields_frame_and_files(tmp_path):
    """aim and look_at give the same frame, roll turns C0 about the aim, the files are recorded
    once each, the flux is (target or table) x multiplier x maintenance factor, and the power is
    that flux / K in the light's normalised colour."""
    shutil.copy(EXAMPLES / "wall-washer.ldt", tmp_path / "ww.ldt")
    (tmp_path / "m.obj").write_text("v 0 -1 0\nv 1 -1 0\nv 0 -1 1\nf 1 3 2\n")
    lights = (lum_block("ww.ldt", (0.0, 0.5, 0.0), look_at=[0.0, 0.5, -2.0], roll=30.0, multiplier=2.0,
                        maintenance_factor=0.5, colour=[1.0, 0.5, 0.25])
              + lum_block("ww.ldt", (0.0, 0.5, 0.0), aim=[0.0, 0.0, -3.0], roll=30.0)
              + lum_block("ww.ldt", (0.0, 0.5, 0.0), flux=1000.0, multiplier=0.5))
    path = sphere_scene(tmp_path, lights + '[[shapes]]\ntype = "mesh"\nmaterial = "black"\nfile = "m.obj"\n')
    s = load_scene(path)
    a, b, c = s.lights
    np.testing.assert_allclose(a.frame, b.frame, atol=1e-15)
    np.testing.assert_allclose(-a.frame[:, 2], [0.0, 0.0, -1.0], atol=1e-15)           # gamma = 0: the aim
    x0 = photometry.luminaire_frame([0.0, 0.0, -1.0], 0.0)[:, 0]
    assert np.dot(a.frame[:, 0], x0) == pytest.approx(math.cos(math.radians(30.0)))
    table = read_photometry(EXAMPLES / "wall-washer.ldt").flux()
    assert a.flux() == pytest.approx(table * 2.0 * 0.5, rel=1e-12)
    assert c.flux() == pytest.approx(500.0, rel=1e-12)
    assert photometry.luminance(a.power()) * 179.0 == pytest.approx(a.flux(), rel=1e-12)
    np.testing.assert_allclose(a.power() / a.power()[0], [1.0, 0.5, 0.25], rtol=1e-12)
    assert s.files == [(tmp_path / "m.obj").resolve(), (tmp_path / "ww.ldt").resolve()]   # shapes load first
    assert a.intensity(-a.frame[:, 2]) == pytest.approx(a.photometry.intensity(0.0, 0.0))
    # emitter rows: position, the frame's x and y, the table offsets of Scene.luminaire_table
    rows, cdf, total = s.emitters()
    lum, offsets = s.luminaire_table()
    assert offsets == s.luminaire_offsets() and rows[:, 0, 3].tolist() == [3.0, 3.0, 3.0]
    assert rows[:, 1, 3].tolist() == offsets and lum.size == offsets[-1] + c.table().size
    np.testing.assert_allclose(rows[0, 1, :3], a.frame[:, 0], atol=1e-7)


def test_photometric_point_spot_and_area_lights(tmp_path):
    """candela, flux and luminance convert through K = 179 lm/W and the normalised colour."""
    lights = """
[[lights]]
type = "point"
position = [0.0, 0.0, 0.0]
candela = 179.0
colour = [2.0, 1.0, 0.0]
[[lights]]
type = "point"
position = [0.0, 0.1, 0.0]
flux = 1000.0
[[lights]]
type = "spot"
position = [0.0, 0.2, 0.0]
direction = [0.0, -1.0, 0.0]
flux = 1000.0
cone_angle = 20.0
falloff = 2.0
[[lights]]
type = "area"
corner = [-0.1, 0.5, -0.1]
u = [0.2, 0.0, 0.0]
v = [0.0, 0.0, 0.2]
flux = 1000.0
colour = [1.0, 0.2, 0.2]
[[lights]]
type = "area"
corner = [-0.1, -0.5, -0.1]
u = [0.0, 0.0, 0.2]
v = [0.2, 0.0, 0.0]
luminance = 179.0
"""
    s = load_scene(sphere_scene(tmp_path, lights))
    p0, p1, sp, a0, a1 = s.lights
    y = 2.0 * 0.2126 + 0.7152
    np.testing.assert_allclose(p0.intensity, [2.0 / y, 1.0 / y, 0.0], rtol=1e-12)        # 179 cd = 1 W/sr of Y
    for light in (p1, sp, a0):
        assert lumens(light.power()) == pytest.approx(1000.0, rel=1e-12)
    np.testing.assert_allclose(a1.radiance, 1.0, rtol=1e-12)
    assert isinstance(p0, PointLight) and isinstance(s, Scene)


def test_shipped_luminaire_scene_renders_both_distributions(device):
    """scenes/luminaires.toml (small: 2 passes at 64x48): finite, and on the back wall the two
    luminaires' patches are where they hang (left: the downlight's scallop; right: the
    wall-washer's wash), brighter than the wall between them."""
    s = load_scene(ROOT / "scenes/luminaires.toml")
    assert [type(x) for x in s.lights] == [LuminaireLight, LuminaireLight]
    assert all(f.is_file() for f in s.files) and len(s.files) == 2
    r = Renderer(s, passes=2, photons_per_pass=40_000, resolution=(64, 48), seed=2, device=device)
    loop(r)
    img = r.image()
    assert np.isfinite(img).all() and img.min() >= 0
    Y = photometry.radiance_to_nits(img.astype(np.float64))                      # cd/m^2
    band = Y[12:24]                                        # rows through the upper back wall
    left, middle, right = band[:, 18:26].mean(), band[:, 27:31].mean(), band[:, 38:47].mean()
    assert left > 1.3 * middle and right > 1.3 * middle, (left, middle, right)


if __name__ == "__main__":
    import tempfile
    rows = ["| luminaire `file` | message |", "|---|---|"]
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for what, name, content, _ in BAD_FILES:
            msg = _bad_file_message(d, name, content)
            msg = msg.replace(str(d.resolve()) + "/", "").replace(str(d) + "/", "")
            cell = msg.replace("|", "\\|")
            rows.append(f"| {what} (`{name}`) | `ppm-cl: {cell}` |")
    print("\n".join(rows))
