"""The Radiance exporter (ppm_cl/scene/radiance.py) against closed forms, through Radiance itself.

Each test exports a scene, runs Radiance's own ``rtrace -I`` at the sensor points and compares the
lux with a closed form (ppm_cl/validation/sensor_closed_form.py), which is independent of both
programs. The tolerance is the issue's 1 %. Measured on the shipped scenes: point, spot and
luminaire 2e-4 at most; the area light 0.6 % (Radiance's default source subdivision); the closed
diffuse sphere 0.1 %. Radiance comes from the ``pyradiance`` wheel in the ``test`` extra. Where it
is not installed these tests skip and say so.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import write_scene
from ppm_cl.scene.format import load_scene
from ppm_cl.scene.radiance import RadianceError, _euler_xyz, _polygons, radiance_bin, run_radiance, to_radiance
from ppm_cl.validation import sensor_closed_form as cf
from ppm_cl.validation.radiance import RtraceSettings, radiance_lux, rtrace_irradiance

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"

try:
    radiance_bin("rtrace")
    NO_RADIANCE = None
except RadianceError as e:
    NO_RADIANCE = str(e)
needs_radiance = pytest.mark.skipif(NO_RADIANCE is not None, reason=f"{NO_RADIANCE}")

DIRECT = RtraceSettings(ab=0, ad=0)          # direct light only: these scenes have no surfaces


def _points(sensor):
    x = sensor.world()
    return x, np.broadcast_to(np.asarray(sensor.normal, float), x.shape)


@needs_radiance
@pytest.mark.parametrize("name", ["sensor-point", "sensor-spot", "sensor-luminaire", "sensor-area"])
def test_shipped_closed_form_scenes_give_the_same_lux_in_radiance(name, tmp_path):
    scene = load_scene(SCENES / f"{name}.toml")
    ex = to_radiance(scene, tmp_path)
    for s in scene.sensors:
        lux = radiance_lux(rtrace_irradiance(ex, s.name, DIRECT).rgb, maintenance_factor=s.maintenance_factor)
        ref = cf.scene_sensor_lux(scene, s)
        lit = ref > 1e-3 * ref.max()
        assert lit.sum() >= 10, "the scene lights too few of its points to test anything"
        np.testing.assert_allclose(lux[lit], ref[lit], rtol=0.01)
        assert np.all(np.abs(lux[~lit]) <= 1e-3 * ref.max() + 1e-12)


@needs_radiance
@pytest.mark.parametrize("file", ["downlight-oval.ies", "wall-washer.ldt"])
def test_aimed_rolled_coloured_luminaire(file, tmp_path):
    """Frame, roll, scaling fields and colour survive the export. The oval downlight's beam is
    tilted 8 degrees towards its C0 plane, so a wrong roll or a mirrored frame moves it; the
    EULUMDAT file goes through the IES file the exporter writes from ppm-cl's table."""
    path = write_scene(tmp_path, "lum", f"""
        name = "lum"
        [camera]
        position = [0.0, 5.0, 0.0]
        look_at = [0.0, 0.0, 0.0]
        up = [0.0, 0.0, -1.0]
        fov = 50.0
        resolution = [8, 8]
        [[lights]]
        type = "luminaire"
        file = "{(SCENES / 'luminaires' / file).as_posix()}"
        position = [0.3, 2.2, -0.2]
        aim = [0.35, -1.0, 0.2]
        roll = 63.0
        flux = 2500.0
        multiplier = 1.3
        maintenance_factor = 0.9
        colour = [1.0, 0.8, 0.5]
        [[sensors]]
        name = "floor"
        corner = [-2.0, 0.0, -2.0]
        u = [4.0, 0.0, 0.0]
        v = [0.0, 0.0, 4.0]
        normal = [0.0, 1.0, 0.0]
        points = [16, 16]
        quantity = "illuminance"
        [[sensors]]
        name = "wall"
        corner = [2.0, 0.0, -2.0]
        u = [0.0, 0.0, 4.0]
        v = [0.0, 2.5, 0.0]
        normal = [-1.0, 0.0, 0.0]
        points = [12, 8]
        quantity = "illuminance"
        """)
    scene = load_scene(path)
    ex = to_radiance(scene, tmp_path / "rad")
    if file.endswith(".ldt"):
        assert any("not IES" in n for n in ex.notes), ex.notes
    for s in scene.sensors:
        lux = radiance_lux(rtrace_irradiance(ex, s.name, DIRECT).rgb)
        ref = cf.scene_sensor_lux(scene, s)
        lit = ref > 1e-2 * ref.max()
        assert lit.sum() >= 10
        np.testing.assert_allclose(lux[lit], ref[lit], rtol=0.01)


@needs_radiance
def test_interreflection_in_a_closed_sphere(tmp_path):
    """A point light at the centre of a diffuse sphere (albedo 1/2): Radiance's indirect
    irradiance with -ab K equals the closed form truncated at K bounces. This checks the
    diffuse material's albedo, which the direct-only tests cannot see. Tolerance 1 %: -ad 512 has
    about 0.1 % noise per point here, and the test averages over 64 points."""
    scene = load_scene(SCENES / "sensor-sphere.toml")
    ex = to_radiance(scene, tmp_path)
    s, light = scene.sensors[0], scene.lights[0]
    x, n = _points(s)
    direct = cf.point_irradiance(x, n, light.position, float(np.mean(light.intensity)))
    K = 6
    r = rtrace_irradiance(ex, s.name, RtraceSettings(ab=K, ad=512, lw=1e-5), threads=2)
    indirect = r.rgb.mean(axis=1) - direct
    ref = cf.sphere_indirect_irradiance(float(np.mean(light.intensity)), 1.0, 0.5, bounces=K)
    assert abs(indirect.mean() / ref - 1.0) < 0.01, (indirect.mean(), ref)


def test_euler_angles_rebuild_the_frame():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    mats = list(Rotation.random(50, random_state=rng).as_matrix())
    mats += [Rotation.from_euler("xyz", [20, 90, -30], degrees=True).as_matrix(),
             Rotation.from_euler("xyz", [20, -90, 40], degrees=True).as_matrix()]   # gimbal lock
    for m in mats:
        a, b, c = _euler_xyz(m)
        back = Rotation.from_euler("xyz", [a, b, c], degrees=True).as_matrix()    # extrinsic: Rz Ry Rx
        np.testing.assert_allclose(back, m, atol=1e-9)


def test_quads_become_one_polygon_and_the_rest_stay_triangles():
    from ppm_cl.scene.geometry import box, quad

    tv = np.concatenate([box([0, 0, 0], [1, 2, 3]), quad([0, 0, 0], [1, 0, 0], [0, 0, 1]),
                         [[[0, 0, 0], [1, 0, 0], [0, 1, 0]]]])
    tm = np.array([0] * 12 + [1, 2] + [1])
    polys = list(_polygons(tv, tm, np.ones(len(tv), bool)))
    # the box's 6 faces and the quad whose halves share a material; the quad split over two
    # materials and the lone triangle stay triangles
    assert [len(p) for _, p in polys] == [4] * 6 + [3, 3, 3]
    for j, p in polys[:6]:
        n_tri = np.cross(tv[j][1] - tv[j][0], tv[j][2] - tv[j][0])
        n_poly = np.cross(p[1] - p[0], p[2] - p[0]) + np.cross(p[2] - p[0], p[3] - p[0])
        assert np.dot(n_tri, n_poly) > 0                   # the winding (normal) is kept


@needs_radiance
def test_export_notes_what_does_not_map_and_writes_meshes(tmp_path):
    """Cornell box with a lamp (Radiance lights do not reflect: noted), a tinted glass (noted),
    and the headlamp's reflector with its file normals (a Radiance mesh, via obj2mesh)."""
    path = write_scene(tmp_path, "g", f"""
        name = "g"
        [camera]
        position = [0.0, 0.0, 3.0]
        look_at = [0.0, 0.0, 0.0]
        fov = 50.0
        resolution = [8, 8]
        [materials.g]
        type = "glass"
        tint = [0.9, 0.9, 1.0]
        [materials.chrome]
        type = "mirror"
        reflectance = 0.9
        [materials.white]
        type = "diffuse"
        albedo = 0.7
        [[shapes]]
        type = "sphere"
        material = "g"
        center = [0.0, 0.0, 0.0]
        radius = 0.5
        [[shapes]]
        type = "mesh"
        material = "chrome"
        file = "{(SCENES / 'meshes' / 'paraboloid.obj').as_posix()}"
        normals = "file"
        [[lights]]
        type = "area"
        radiance = 5.0
        material = "white"
        corner = [-0.2, 1.0, -0.2]
        u = [0.4, 0.0, 0.0]
        v = [0.0, 0.0, 0.4]
        """)
    scene = load_scene(path)
    ex = to_radiance(scene, tmp_path / "rad")
    text = " ".join(ex.notes)
    assert "glass tint" in text and "does not reflect" in text, ex.notes
    rad = ex.rad.read_text()
    k = [m.name for m in scene.materials].index("chrome")
    assert f"m{k} mesh mesh{k}" in rad and (ex.folder / f"mesh{k}.rtm").is_file()
    # a ray down onto the reflector (z = r^2 / 4f, f = 0.05) hits the mesh with the mirror's
    # material (a mesh whose faces resolve to no material reads "void" here)
    hit = run_radiance(["rtrace", "-h", "-ab", "0", "-oLm", ex.octree.name], cwd=ex.folder,
                       stdin=b"0.05 0 0.1 0 0 -1\n").split()
    assert float(hit[0]) == pytest.approx(0.1 - 0.05 ** 2 / 0.2, abs=1e-3) and hit[1].decode() == f"m{k}", hit
    assert "dielectric" in rad and "metal" in rad
    assert ex.octree.stat().st_size > 0
    vf = ex.view.read_text().split()
    assert vf[0] == "rview" and float(vf[vf.index("-vv") + 1]) == pytest.approx(scene.camera.fov_y)


def test_missing_binary_is_a_clear_error(monkeypatch):
    import shutil
    import sys

    monkeypatch.setitem(sys.modules, "pyradiance", None)          # import fails
    monkeypatch.setattr(shutil, "which", lambda name: None)
    with pytest.raises(RadianceError, match="'rtrace' is not installed: pip install pyradiance"):
        radiance_bin("rtrace")


@needs_radiance
def test_irradiance_read_off_the_wall_behind_the_points(tmp_path):
    """The caustic scenes' measurement (rtrace_surface_irradiance: E = pi L / rho of the diffuse
    surface behind each point) equals the closed form for a point light over a grey floor, and
    refuses a point with nothing diffuse behind it."""
    from ppm_cl.photometry import LUMINOUS_EFFICACY
    from ppm_cl.validation.radiance import rtrace_surface_irradiance

    path = write_scene(tmp_path, "floor", """
        name = "floor"
        [camera]
        position = [0.0, 3.0, 0.0]
        look_at = [0.0, 0.0, 0.0]
        up = [0.0, 0.0, -1.0]
        fov = 50.0
        resolution = [8, 8]
        [materials.grey]
        type = "diffuse"
        albedo = [0.5, 0.4, 0.3]
        [[shapes]]
        type = "quad"
        material = "grey"
        corner = [-2.0, 0.0, -2.0]
        u = [0.0, 0.0, 4.0]
        v = [4.0, 0.0, 0.0]
        [[lights]]
        type = "point"
        position = [0.3, 1.5, 0.1]
        intensity = 2.0
        [[sensors]]
        name = "on"
        corner = [-1.0, 0.01, -1.0]
        u = [2.0, 0.0, 0.0]
        v = [0.0, 0.0, 2.0]
        normal = [0.0, 1.0, 0.0]
        points = [6, 6]
        quantity = "illuminance"
        [[sensors]]
        name = "air"
        corner = [-1.0, 1.0, -1.0]
        u = [2.0, 0.0, 0.0]
        v = [0.0, 0.0, 2.0]
        normal = [0.0, 1.0, 0.0]
        points = [2, 2]
        quantity = "illuminance"
        """)
    scene = load_scene(path)
    ex = to_radiance(scene, tmp_path / "rad")
    s = scene.sensors[0]
    lux = radiance_lux(rtrace_surface_irradiance(ex, "on", DIRECT).rgb)
    floor = s.world() * [1.0, 0.0, 1.0]                       # the floor points behind the sensor's
    ref = LUMINOUS_EFFICACY * cf.point_irradiance(floor, np.broadcast_to([0.0, 1.0, 0.0], floor.shape),
                                                  scene.lights[0].position, 2.0)
    np.testing.assert_allclose(lux, ref, rtol=0.01)
    with pytest.raises(RadianceError, match="sensor 'air' point 0: behind it"):
        rtrace_surface_irradiance(ex, "air", DIRECT)
