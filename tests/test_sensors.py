"""Illuminance sensors against closed forms, and their set-up, outputs and resume.

Closed forms (ppm_cl/validation/sensor_closed_form.py, checked against Lambert's polygon formula):
direct light on a virtual plane from a point, a spot and a Lambertian rectangle; indirect light
inside a diffuse sphere; energy through a closed box of sensors. Statistical checks are small
(a few seeds x 64 points, seconds each) and allow for the correlation of neighbouring points
(they share photons): the per-seed coverages' spread gives the standard error. The full coverage
table (60 seeds per case) is scripts/sensor_coverage.py's, quoted in docs/sensors.md.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import write_scene

from ppm_cl.render import Renderer
from ppm_cl.scene.format import SceneError, load_scene
from ppm_cl.scene.sensors import en12464_grid
from ppm_cl.sensors import simultaneous_level
from ppm_cl.validation import sensor_closed_form as C
from ppm_cl.validation.closed_form import _lambert_polygon

ROOT = Path(__file__).resolve().parents[1]
POINT, SPOT, AREA = "scenes/sensor-point.toml", "scenes/sensor-spot.toml", "scenes/sensor-area.toml"
SPHERE, BOX = "scenes/sensor-sphere.toml", "scenes/sensor-box.toml"
LUMINAIRE = "scenes/sensor-luminaire.toml"


def run(scene, passes, **kw):
    kw.setdefault("photons_per_pass", 20000)
    r = Renderer(scene, image=False, passes=passes, **kw)
    for _ in range(passes):
        r.step()
    return r


def truth(r) -> np.ndarray:
    ss, light = r.sensor_set, r.scene.lights[0]
    x, n = ss.world, ss.normals
    name = r.scene.name
    if name == "sensor-point":
        return C.point_irradiance(x, n, light.position, light.intensity[0])
    if name == "sensor-spot":
        return C.spot_irradiance(x, n, light.position, light.direction, light.intensity[0], light.cos_cone(),
                                 light.falloff)
    if name == "sensor-area":
        t = light.triangles
        return C.parallel_rectangle_irradiance(x, t[0][0], t[0][1] - t[0][0], t[1][2] - t[1][0], light.radiance[0])
    if name == "sensor-luminaire":            # the file's candela towards each point (bilinear), x W/lm
        return C.luminaire_irradiance(x, n, light)
    if name == "sensor-sphere":
        return (C.point_irradiance(x, n, light.position, light.intensity[0])
                + C.sphere_indirect_irradiance(light.intensity[0], 1.0, 0.5, bounces=r.options.photon_slots - 1))
    raise KeyError(name)


def coverage(scene, seeds, passes, level, **kw):
    """(mean coverage of the unflagged points over seeds, its standard error from the seeds)."""
    cov = []
    for seed in seeds:
        r = run(scene, passes, seed=seed, **kw)
        pt = r.sensors.points(confidence=level)
        ok = (np.abs(pt.E - truth(r)) <= pt.bound)[~pt.flagged]
        cov.append(ok.mean())
    cov = np.array(cov)
    return cov.mean(), cov.std(ddof=1) / np.sqrt(len(cov))


# --- the closed forms themselves ---------------------------------------------------------------
def test_rectangle_configuration_factor_against_lambert_polygon():
    """pi L F (corner formula, four signed rectangles) equals Lambert's polygon formula, for feet
    under, beside and far from the rectangle; and F -> 1/4 under the corner of a huge rectangle."""
    rng = np.random.default_rng(1)
    c0, u, v = np.array([-0.3, 1.2, 0.1]), np.array([0.8, 0.0, 0.0]), np.array([0.0, 0.0, 0.5])
    x = np.c_[rng.uniform(-2, 2, 200), np.zeros(200), rng.uniform(-2, 2, 200)]
    n = np.tile([0.0, 1.0, 0.0], (200, 1))
    poly = np.array([c0, c0 + u, c0 + u + v, c0 + v])
    np.testing.assert_allclose(C.parallel_rectangle_irradiance(x, c0, u, v, 1.0), _lambert_polygon(x, n, poly),
                               rtol=1e-12, atol=1e-15)
    assert C.corner_factor(1e6, 1e6, 1.0) == pytest.approx(0.25, rel=1e-5)


def test_en12464_grid_rule():
    """p = 0.2 * 5^log10(d), n = the next whole number >= d / p, the other side at the same p."""
    assert en12464_grid(4.0, 3.0) == (8, 6)            # p = 0.527 -> 8 points of 0.5 m
    assert en12464_grid(1.6, 0.8) == (10, 5)           # ratio 2: d is the shorter side
    assert en12464_grid(5.0, 4.0) == (9, 8)
    assert en12464_grid(100.0, 60.0) == (20, 12)       # p = 5 m


def test_simultaneous_levels():
    assert simultaneous_level(0.95, 1) == pytest.approx(0.95)
    assert simultaneous_level(0.95, 100) == pytest.approx(0.95 ** 0.01)
    assert simultaneous_level(0.95, 100, "bonferroni") == pytest.approx(1 - 0.0005)
    assert simultaneous_level(0.95, 100, "bonferroni") > simultaneous_level(0.95, 100)   # wider


# --- direct light by shadow rays: exact -----------------------------------------------------------
@pytest.mark.parametrize("scene", [POINT, SPOT, LUMINAIRE])
def test_direct_light_by_shadow_rays_is_exact(scene):
    """Point, spot and luminaire light on a virtual plane: E = I(w) cos(eps) / d^2 to float64
    precision, with no bias (the photons carry no direct light, and there is nothing to bounce off)."""
    r = run(scene, 2, photons_per_pass=2000)
    pt = r.sensors.points()
    E = truth(r)
    assert np.abs(pt.E - E).max() <= 1e-13 * E.max()
    np.testing.assert_array_equal(pt.E, pt.direct)
    assert not pt.bias.any() and r.log[-1]["sensors"]["crossings"] == 0
    if scene == SPOT:
        assert (E == 0).sum() > 10 and (E > 0).sum() > 10      # the cone's edge is on the plane


def test_intensity_at_test_points(tmp_path):
    """A screen at distance d: I = E d^2 at named points; under a point light, I exactly."""
    body = (ROOT / POINT).read_text().replace('quantity = "irradiance"', 'quantity = "illuminance"\n'
                                             'distance = 1.0\ntest_points = { HV = [1.0, 1.0], R = [1.5, 1.0] }')
    r = run(write_scene(tmp_path, "screen", body), 2, photons_per_pass=2000)
    tp = r.sensors.summary(0)["test_points"]
    assert tp["HV"]["I"] == pytest.approx(179.0 * 10.0, rel=1e-13) and tp["HV"]["unit"] == "cd"
    assert tp["R"]["I"] == pytest.approx(179.0 * 10.0 / 1.25 ** 1.5, rel=1e-13)


# --- with photons only, within the bound -----------------------------------------------------------
def test_luminaire_nadir_from_the_file(tmp_path):
    """Independently of the interpolation: straight below the luminaire (gamma = 0, where every C
    plane has the same value) E = I_nadir / h^2 lux, I_nadir the table's nadir candela."""
    ies = (ROOT / "scenes/luminaires/downlight-oval.ies").resolve()
    body = (ROOT / LUMINAIRE).read_text().replace("points = [10, 10]", "points = [1, 1]").replace(
        "corner = [-1.5, 0.0, -1.5]", "corner = [-0.5, 0.0, -0.5]").replace("u = [3.0, 0.0, 0.0]", "u = [1.0, 0.0, 0.0]") \
        .replace("v = [0.0, 0.0, 3.0]", "v = [0.0, 0.0, 1.0]").replace('"luminaires/downlight-oval.ies"', f'"{ies}"')
    r = run(write_scene(tmp_path, "nadir", body), 2, photons_per_pass=2000)
    cd = np.asarray(r.scene.lights[0].photometry.candela)
    assert np.allclose(cd[:, 0], cd[0, 0])                         # gamma = 0 is one direction
    assert r.sensors.points().E[0] == pytest.approx(cd[0, 0] / 2.0 ** 2, rel=1e-12)


@pytest.mark.parametrize("scene", [LUMINAIRE])
def test_luminaire_photons_only_within_bound(scene):
    """The luminaire's photons (its sampling table) crossing the plane against its candela table."""
    cov, se = coverage(scene, range(1, 4), 12, 0.9, sensor_direct="photons")
    assert abs(cov - 0.9) <= 0.07, (cov, se)


@pytest.mark.parametrize("level", [0.9, 0.95])
def test_point_light_photons_only_within_bound(level):
    """The kernel estimate of the photons crossing the plane (no shadow rays) against I h / d^3:
    coverage of the per-point bound within 6 points of nominal over 4 seeds x 64 points (the
    script's 60 seeds resolve +-3 points). Seen failing: with the photons' flux halved in
    cl/sensors.h (and the other mutations listed in docs/sensors.md)."""
    cov, se = coverage(POINT, range(1, 5), 12, level, sensor_direct="photons")
    assert abs(cov - level) <= 0.06, (cov, se)


def test_bias_estimate_matches_the_actual_error():
    """With photons only at a large fixed radius (0.3 m under a light 1 m up) the kernel estimate is
    biased low where E peaks: over 4 seeds the mean actual error of the 12 central points
    (-0.117 +- 0.019 W/m^2, measured) equals the mean estimated bias 1/2 k2 R^2 Delta E (-0.116)
    within 3 standard errors, and is itself non-zero. Seen failing: with k2 = 0 (no bias) the
    estimate is 0 and the test fails by 5.4 standard errors."""
    errs, bias = [], []
    for seed in (1, 2, 3, 4):
        r = run(POINT, 8, seed=seed, sensor_direct="photons", sensor_radius=0.3, photons_per_pass=200000,
                laplacian_radius_scale=2.0)
        pt = r.sensors.points()
        x = r.sensor_set.world
        sel = np.hypot(x[:, 0], x[:, 2]) < 0.45
        errs.append(np.mean((pt.E - truth(r))[sel]))
        bias.append(np.mean(pt.bias[sel]))
    se = np.std(errs, ddof=1) / 2
    assert abs(np.mean(errs) - np.mean(bias)) <= 3 * se and abs(np.mean(errs)) > 3 * se, (errs, bias, se)


def test_sphere_indirect_light_within_bound():
    """Indirect light by photons + exact direct light by shadow rays, inside the diffuse sphere:
    the uniform indirect irradiance of the closed form; coverage at 90 % and the average's interval."""
    cov, se = coverage(SPHERE, range(1, 4), 12, 0.9)
    assert abs(cov - 0.9) <= 0.07, (cov, se)
    r = run(SPHERE, 16, seed=9)
    s = r.sensors.summary(0)
    E = truth(r)
    assert s["E_avg"]["low"] <= E.mean() <= s["E_avg"]["high"]
    assert s["E_min"]["low"] <= E.min() <= s["E_min"]["high"]


def test_area_light_sampled_within_bound():
    """Area light by shadow-ray sampling (the only noise): coverage at 90 % within 7 points; the
    average converges to the configuration-factor closed form."""
    cov, se = coverage(AREA, range(1, 4), 12, 0.9, photons_per_pass=2000, sensor_area_samples=4)
    assert abs(cov - 0.9) <= 0.07, (cov, se)
    r = run(AREA, 16, photons_per_pass=2000, sensor_area_samples=64)
    pt = r.sensors.points()
    E = truth(r)
    assert np.abs(pt.E / E - 1).max() < 0.03 and abs(pt.E.mean() / E.mean() - 1) < 0.005
    assert not pt.bias.any()


def test_spot_edge_is_flagged_with_photons_only():
    """The cone's edge with photons only: every point whose true value lies outside its bound is
    flagged (curvature) or next to a flagged point on the grid (on a grid coarser than the
    Laplacian's disc, a point right on the edge can escape the flag: the Laplacian of a smoothed
    step crosses zero on the edge), and no point far from the edge is flagged."""
    r = run(SPOT, 12, seed=2, sensor_direct="photons")
    pt = r.sensors.points(confidence=0.999)              # so that noise alone misses ~0.1 of 96 points
    E = truth(r)
    miss = np.abs(pt.E - E) > pt.bound
    assert pt.curvature.any()
    ss = r.sensor_set
    light = r.scene.lights[0]
    w = ss.world - light.position
    ang = np.degrees(np.arccos((w @ light.direction) / np.linalg.norm(w, axis=1)))
    far = np.abs(ang - light.cone_angle) > 15
    assert not pt.curvature[far].any()
    s = r.sensor_set.sensors[0]
    f = pt.flagged.reshape(s.ny, s.nx)
    near = f.copy()
    near[1:] |= f[:-1]
    near[:-1] |= f[1:]
    near[:, 1:] |= f[:, :-1]
    near[:, :-1] |= f[:, 1:]
    assert not (miss & ~near.ravel()).any()


# --- energy ---------------------------------------------------------------------------------------
AREA_BOX = """
name = "area-box"
[camera]
position = [0.0, 0.0, 2.5]
look_at = [0.0, 0.0, 0.0]
fov = 50.0
resolution = [16, 16]
[[lights]]
type = "area"
radiance = 20.0
corner = [-0.1, 0.3, -0.1]
u = [0.2, 0.0, 0.0]
v = [0.0, 0.0, 0.2]
"""


@pytest.mark.parametrize("direct", ["shadow-rays", "photons"])
def test_closed_box_of_sensors_receives_the_flux(tmp_path, direct):
    """All surfaces black: six inward sensor faces around a point and a spot light (and, in a
    box of its own, an area light) receive the lights' flux. The midpoint rule of the 24 x 24 grid
    is the closed form at the points, so the shadow rays match it to 1e-12; both the shadow rays
    and the photons must be within 3 x the faces' combined E_avg bounds of the total flux (the
    midpoint rule itself is 0.2 % off the exact integral here: allowed for)."""
    body = (ROOT / BOX).read_text()
    area = AREA_BOX + body[body.index("[[sensors]]"):]
    for scene in (BOX, write_scene(tmp_path, "area-box", area)):
        r = run(scene, 8, photons_per_pass=20000, sensor_direct=direct)
        st = r.sensors
        flux = sum(st.summary(k)["E_avg"]["value"] for k in range(6))          # 1 m^2 faces
        half = sum(st.summary(k)["E_avg"]["bound"] for k in range(6))
        total = float(np.mean(r.scene.total_power()))
        assert abs(flux - total) <= 3 * half + 0.004 * total, (flux, total, half)


# --- set-up, flags, outputs -----------------------------------------------------------------------
def test_plane_edges_do_not_cut_the_disc(tmp_path):
    """Crossings are recorded over the rectangle grown by a guard band (the largest radius), so a
    point on the sensor's edge or corner is estimated like any other: within its 99 % bound, not
    at half or a quarter of the value. Seen failing: with no guard band the corner reads ~1/4."""
    body = (ROOT / POINT).read_text().replace(
        'quantity = "irradiance"', 'quantity = "irradiance"\ndistance = 1.0\n'
                                   'test_points = { corner = [0.0, 0.0], edge = [1.0, 0.0], side = [2.0, 0.7] }')
    scene = write_scene(tmp_path, "edges", body)
    for seed in (1, 2):
        r = run(scene, 8, seed=seed, sensor_direct="photons", sensor_radius=0.15)
        pt = r.sensors.points(confidence=0.99)
        tp = slice(64, 67)
        assert np.all(np.abs(pt.E[tp] - truth(r)[tp]) <= pt.bound[tp]), (pt.E[tp], truth(r)[tp], pt.bound[tp])


def test_cut_disc_is_flagged(tmp_path):
    """A wall through the sensor plane: the points whose Laplacian disc it cuts are flagged 'cut',
    the others are not, and the flag follows the shrinking radius."""
    body = (ROOT / POINT).read_text().replace("[[lights]]", """[materials.black]
type = "diffuse"
albedo = 0.0

[[shapes]]
type = "quad"
material = "black"
corner = [0.6, -0.5, -1.5]
u = [0.0, 0.0, 3.0]
v = [0.0, 1.0, 0.0]

[[lights]]""")
    r = run(write_scene(tmp_path, "wall", body), 2, sensor_radius=0.1, photons_per_pass=2000)
    pt = r.sensors.points()
    x = r.sensor_set.world[:, 0]
    rl = np.sqrt(r.sensors.progressive.radii()[1])
    np.testing.assert_array_equal(pt.cut, np.abs(x - 0.6) < rl)
    assert pt.cut.any() and not pt.cut.all()


def test_image_is_unchanged_by_sensors():
    """The photon kernel built with sensors traces the same photons: the image of sensor-sphere
    equals sphere-point's (the same scene without sensors) bit for bit."""
    kw = dict(resolution=(24, 24), photons_per_pass=5000, seed=4)
    a, b = Renderer("scenes/sphere-point.toml", **kw), Renderer(SPHERE, **kw)
    for _ in range(2):
        a.step(), b.step()
    np.testing.assert_array_equal(a.image(), b.image())
    assert b.log[-1]["sensors"]["points"] == 64


@pytest.mark.parametrize("field,value,words", [
    ("normal", "[1.0, 0.0, 0.0]", "perpendicular to the sensor's plane"),
    ("v", "[1.0, 0.0, 2.0]", "perpendicular to u"),
    ("points", "[0, 4]", "two whole numbers >= 1"),
    ("quantity", '"lumens"', "unknown sensor quantity"),
    ("name", '"a b"', "letters, digits"),
    ("maintenance_factor", "1.5", "<= 1"),
    ("colour", "1", "unknown field for a sensor"),
])
def test_bad_sensor_tables_name_the_field(tmp_path, field, value, words):
    body = (ROOT / POINT).read_text()
    if field == "name":
        body = body.replace('name = "plane"', f"name = {value}")
    else:
        lines = [ln for ln in body.splitlines() if not ln.startswith(f"{field} =")]
        body = "\n".join(lines).replace('name = "plane"', f'name = "plane"\n{field} = {value}')
    with pytest.raises(SceneError) as e:
        load_scene(write_scene(tmp_path, "bad", body))
    assert "[sensors[0]]" in str(e.value) and f"'{field}'" in str(e.value) and words in str(e.value)


def test_sensor_options_need_sensors():
    from ppm_cl.options import OptionError
    with pytest.raises(OptionError, match="no \\[\\[sensors\\]\\]"):
        Renderer("scenes/point-plane.toml", image=False)
    with pytest.raises(OptionError, match="simultaneous"):
        Renderer(POINT, metric="simultaneous")


def test_no_image_cli_stops_and_writes_sensor_files(tmp_path):
    """`--no-image --error` stops by itself and writes the JSON, log, checkpoint and per sensor a
    CSV, JSON and PNG -- no EXR; then --resume continues bit-identically."""
    out = tmp_path / "sp"
    args = [sys.executable, "-m", "ppm_cl.cli", "render", POINT, "-o", str(out), "--no-image", "--error", "0.2",
            "--relative", "--sensor-direct", "photons", "--photons-per-pass", "10000", "-q", "--metric", "max"]
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert p.stderr.startswith("error:")
    names = {f.name for f in tmp_path.iterdir()}
    assert {"sp.json", "sp.jsonl", "sp.ckpt.npz", "sp.plane.csv", "sp.plane.json", "sp.plane.png"} <= names
    assert "sp.exr" not in names and "sp.png" not in names
    rows = (tmp_path / "sp.plane.csv").read_text().splitlines()
    assert rows[0].startswith("point,i,j,s_m,t_m,x,y,z,E_W/m^2,bias_W/m^2,noise_W/m^2,bound_W/m^2") and len(rows) == 65
    summary = json.loads((tmp_path / "sp.plane.json").read_text())
    assert summary["E_min"]["low"] <= summary["E_min"]["value"] <= summary["E_min"]["high"]
    log = [json.loads(x) for x in (tmp_path / "sp.jsonl").read_text().splitlines()]
    assert log[-1]["sensors"]["error"]["max"] <= 0.2
    # resume == an uninterrupted render of the same passes
    n = log[-1]["pass"]
    p = subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", "--resume", str(out) + ".ckpt.npz", "-o",
                        str(tmp_path / "resumed"), "--passes", str(n + 3), "-q"], cwd=ROOT, capture_output=True,
                       text=True)
    assert p.returncode == 0, p.stderr
    with np.load(tmp_path / "resumed.ckpt.npz") as z:
        m = int(z["passes"])                    # the error target stops the resumed render at once
        assert m > n
        r = run(POINT, m, sensor_direct="photons", photons_per_pass=10000)
        for name in ("s_l", "s_q", "s_count", "r1_sq"):
            np.testing.assert_array_equal(z[f"sensor__p_{name}"], getattr(r.sensors.state, name))
        np.testing.assert_array_equal(z["sensor__avg_xx"], r.sensors.avg_xx)
    assert len((tmp_path / "resumed.plane.csv").read_text().splitlines()) == 65
