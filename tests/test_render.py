"""End-to-end renders against closed forms and conservation laws.

Every render is seeded; tolerances are derived in the comments. Scenes are small (<= 64x64) so
the file runs in well under a minute on 2 cores.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import PHOTON_DIRECT, closed_box_walls
from ppm_cl.validation.closed_form import point_plane_radiance
from ppm_cl.render import Renderer
from ppm_cl.run import loop
from ppm_cl.scene.format import load_scene

SCENE = "scenes/point-plane.toml"


def point_plane_truth(r: Renderer) -> np.ndarray:
    """Closed-form radiance at each pixel centre's hit on the plane y = 0 (h = 1, I = 10, rho = 0.5)."""
    W, H, cam = r.width, r.height, r.scene.camera
    f, rt, u = cam.frame()
    ty = np.tan(np.radians(cam.fov_y) / 2)
    tx = ty * W / H
    px, py = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = f + (2 * px / W - 1)[..., None] * rt * tx + (1 - 2 * py / H)[..., None] * u * ty
    p = cam.position + (-cam.position[1] / d[..., 1])[..., None] * d
    return point_plane_radiance(np.hypot(p[..., 0], p[..., 2]).ravel())


def run(scene=SCENE, passes=16, **kw):
    """A render of ``passes`` passes, its photons carrying the direct light (PHOTON_DIRECT: these
    tests check the photons' density estimate) unless ``direct_light`` says otherwise."""
    kw.setdefault("photons_per_pass", 50_000)
    for k, v in PHOTON_DIRECT.items():
        kw.setdefault(k, v)
    kw.setdefault("resolution", (64, 64))
    r = Renderer(scene, passes=passes, **kw)
    loop(r)
    return r, r.estimate()


@pytest.mark.parametrize("mode", ["ppm", "sppm"])
@pytest.mark.parametrize("schedule", ["ppm", "pppm"])
def test_point_plane_radiometry(mode, schedule):
    r, est = run(mode=mode, radius_schedule=schedule, seed=11)
    L = point_plane_truth(r)
    Y = est.radiance[:, 3]
    assert est.covered.all()
    # The image mean: its photon noise is ~1/sqrt(stored photons) ~ 1/sqrt(16 * 20k) = 0.2 %, the
    # kernel bias on this smooth field ~0.1 %; 1 % is about 5 sigma and catches a factor error.
    assert abs(Y.mean() / L.mean() - 1.0) < 0.01
    # Per pixel: the errors must be the size the noise estimate says (a mis-scaled estimator or
    # a wrong kernel normalisation shows up as z-scores far from 1). Correlated pixels make the
    # z-distribution's spread itself noisy: 0.7..1.4 is a wide but decisive band.
    z = (Y - L - est.bias[:, 3]) / (est.noise[:, 3] / est.t_quantile)
    assert 0.7 < np.std(z) < 1.4


def test_point_plane_coverage_at_90_percent():
    """Issue 4: after enough passes the 90 % bound covers at least 85 % of the pixels."""
    r, est = run(passes=32, seed=3, confidence=0.9)
    L = point_plane_truth(r)
    inside = np.abs(est.radiance[:, 3] - L) <= est.bound[:, 3]
    assert inside.mean() >= 0.85


def test_bias_sign_and_magnitude_where_smooth():
    """A large radius on point-plane: the kernel estimate under the peak is too low (Delta L < 0)
    and the estimated bias must say so. At R = 0.5 the true bias at the centre is about -3 % of L
    and the noise of the mean over the central pixels ~0.3 %; we require the right sign and the
    magnitude within a factor of two. The Laplacian's radius is set to 1.5 R here: at the default
    3 R (calibrated for the default, small radius) it smooths this peak to 0.43 of the true bias."""
    r, est = run(passes=64, mode="ppm", radius=0.5, photons_per_pass=100_000, seed=5, laplacian_radius_scale=1.5)
    L = point_plane_truth(r)
    W = r.width
    rr = np.hypot(*(np.indices((W, W)) - W / 2 + 0.5)).ravel() * (2 * 3 * np.tan(np.radians(25)) / W)
    c = rr < 0.3
    actual = (est.radiance[c, 3] - L[c]).mean()
    bias = est.bias[c, 3].mean()
    assert actual < 0 and bias < 0
    assert 0.5 < bias / actual < 2.0
    # and where the radiance is convex (far from the light's foot, Delta L > 0) the sign flips
    ring = (rr > 1.2) & (rr < 1.35)
    assert est.bias[ring, 3].mean() > 0


def test_same_seed_same_image_and_different_seed_differs():
    a = run(passes=3, seed=7, resolution=(32, 32), photons_per_pass=20_000)[0].image()
    b = run(passes=3, seed=7, resolution=(32, 32), photons_per_pass=20_000)[0].image()
    c = run(passes=3, seed=8, resolution=(32, 32), photons_per_pass=20_000)[0].image()
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_termination_at_target():
    r = Renderer(SCENE, passes=200, photons_per_pass=20_000, resolution=(32, 32), error=0.08,
                 relative=True, seed=2, target="bound")      # the mean-error target: test_stop_rules.py
    reason = loop(r)
    assert reason == "error"
    assert r.log[-1]["error"]["mean"] <= 0.08
    full = [rec for rec in r.log[:-1] if "error" in rec]       # the recorded passes before (record_spacing)
    assert full[-1]["error"]["mean"] > 0.08 or r.state.passes == r.options.min_passes


def _closed_box(tmp_path, inside: str, albedo: float = 0.0) -> str:
    """A closed black box [-1, 1]^3 (every photon's first diffuse hit is stored, then absorbed)."""
    walls = closed_box_walls("black")
    text = f"""
[camera]
position = [0.0, 0.0, 0.9]
look_at = [0.0, 0.0, 0.0]
fov = 60.0
resolution = [16, 16]
[materials.black]
type = "diffuse"
albedo = {albedo}
[materials.glass]
type = "glass"
ior = 1.5
{walls}
{inside}
"""
    p = tmp_path / "box.toml"
    p.write_text(text)
    return str(p)


def _stored_flux(scene_path, n=50_000):
    r = Renderer(scene_path, passes=1, photons_per_pass=n, radius=0.1, **PHOTON_DIRECT)     # every first hit stored
    k = r.pass_kernels
    stored = k.photons(1, 1)
    pw = k.device.read(k.grid.pow, (max(k.grid.capacity, 1), 4), np.float32)[:stored, :3]
    return r.scene.total_power(), pw.astype(np.float64).sum(axis=0), stored


def test_energy_bookkeeping_emitted_flux_equals_light_power(tmp_path):
    """Every photon is stored exactly once at its first (black, absorbing) wall. Each photon
    carries 1/N of the total scalar (mean RGB) power whichever light emitted it, so the stored
    scalar flux equals the lights' scalar power up to float32 rounding (1e-4 on 50k summands);
    per channel the sum also depends on how many photons each light drew (multinomial), so it
    must match within 4 standard deviations of that draw."""
    lights = """
[[lights]]
type = "point"
position = [0.2, 0.1, 0.0]
intensity = [1.0, 2.0, 3.0]
[[lights]]
type = "spot"
position = [0.0, 0.5, 0.0]
direction = [0.0, -1.0, 0.0]
intensity = [5.0, 5.0, 5.0]
cone_angle = 30.0
falloff = 2.0
[[lights]]
type = "area"
corner = [-0.2, 0.99, -0.2]
u = [0.4, 0.0, 0.0]
v = [0.0, 0.0, 0.4]
radiance = [4.0, 4.0, 1.0]
"""
    path = _closed_box(tmp_path, lights)
    power, flux, stored = _stored_flux(path)
    assert stored == 50_000
    assert flux.mean() == pytest.approx(power.mean(), rel=1e-4)
    table, cdf, total = load_scene(path).emitters()
    p = np.diff(np.concatenate([[0.0], cdf.astype(float)]))
    per_photon = table[:, 3, :3].astype(float) / table[:, 3, 3:4] * total.mean()   # flux x N of one photon
    sd = np.sqrt(50_000 * (p[:, None] * per_photon ** 2).sum(0) - 50_000 * ((p[:, None] * per_photon).sum(0)) ** 2) / 50_000
    assert np.all(np.abs(flux - power) < 4 * sd)


def test_glass_conserves_flux(tmp_path):
    """A point light inside a glass sphere inside a black box: Fresnel splits but never absorbs,
    so everything reaches the walls (up to the photon depth cap: at most a few 1e-4)."""
    inside = """
[[shapes]]
type = "sphere"
material = "glass"
center = [0.0, 0.0, 0.0]
radius = 0.5
[[lights]]
type = "point"
position = [0.1, 0.05, 0.0]
intensity = [1.0, 1.0, 1.0]
"""
    power, flux, stored = _stored_flux(_closed_box(tmp_path, inside))
    np.testing.assert_allclose(flux, power, rtol=2e-3)
    assert stored >= 49_900


def test_default_radius_follows_photon_density():
    """The default radius holds ~radius_photons photons per pass: quadrupling the photons halves it."""
    a = Renderer(SCENE, photons_per_pass=20_000, resolution=(16, 16), **PHOTON_DIRECT)
    b = Renderer(SCENE, photons_per_pass=80_000, resolution=(16, 16), **PHOTON_DIRECT)
    ra, rb = np.sqrt(a.state.r1_sq[0]), np.sqrt(b.state.r1_sq[0])
    assert rb / ra == pytest.approx(0.5, rel=0.03)
    assert 0.01 < ra < 0.5


def test_pilot_traces_at_most_pilot_photons(monkeypatch):
    """The pilot traces only the first PILOT_PHOTONS paths of pass 0 and scales its counts to the
    pass: the radius is a full pilot's to within the counts' noise (measured within 1 % here; with
    the gather's counts left unscaled it comes out 15 % larger). A capped pilot that
    sees no photon is checked again with the whole pass before the view counts as dark. With
    direct_light = "rays" the pilot is the whole pass 0."""
    import importlib
    render_module = importlib.import_module("ppm_cl.render")       # (ppm_cl.render is also a function)
    kw = dict(photons_per_pass=60_000, resolution=(32, 24), seed=2, **PHOTON_DIRECT)
    monkeypatch.setattr(render_module, "PILOT_PHOTONS", 10**9)
    full = Renderer(SCENE, **kw)
    monkeypatch.setattr(render_module, "PILOT_PHOTONS", 15_000)
    part = Renderer(SCENE, **kw)
    assert part.pilot_photons == 15_000 and part.pass_kernels._traced == (2, 0, 15_000, 0, 15_000)
    assert full.pass_kernels._traced == (2, 0, 60_000, 0, 60_000)
    rays = Renderer(SCENE, **{**kw, "direct_light": "rays"})      # its pilot's mean is not a scaled subset's
    assert rays.pilot_photons == 60_000 and rays.pass_kernels._traced[2] == 60_000
    assert np.sqrt(part.state.r1_sq[0] / full.state.r1_sq[0]) == pytest.approx(1.0, rel=0.03)
    real, asked = Renderer.pilot_count, []

    def blind(self, r2, n_photons=None):            # the capped pilot sees nothing, the whole pass does
        asked.append(n_photons)
        return 0.0 if n_photons is not None and n_photons < self.options.photons_per_pass else real(self, r2, n_photons)
    monkeypatch.setattr(Renderer, "pilot_count", blind)
    assert part.pilot_dark is False and asked == [15_000, 60_000]


def test_scene_loads_for_render_smoke():
    s = load_scene("scenes/cornell-caustics.toml", resolution=(32, 24))
    r = Renderer(s, passes=2, photons_per_pass=10_000)
    loop(r)
    img = r.image()
    assert img.shape == (24, 32, 3) and np.isfinite(img).all() and img.mean() > 0


def test_split_pass_across_two_devices_matches_one_device():
    """Photons split between two device contexts (the same PoCL device opened twice) are the same
    photons as one device's (global photon indices), so the merged gathers give the same image
    up to float32 summation order (1e-5 relative)."""
    kw = dict(passes=3, photons_per_pass=20_001, resolution=(32, 32), seed=9, radius=0.08)
    one, _ = run(device="pocl", **kw)
    two, _ = run(device="pocl,pocl", **kw)
    assert two.group.shares == [10_001, 10_000] and len(two.devices) == 2
    np.testing.assert_allclose(two.image(), one.image(), rtol=1e-5, atol=1e-7)
    assert two.group._pool is not None                     # two contexts: their shares run concurrently


def test_the_same_device_twice_runs_its_shares_in_turn(device):
    """One Device object named twice shares its queue and its cl.Kernel objects (Device.kernel
    caches them), and a kernel call sets the arguments, then enqueues: two threads would race
    (tests/test_gather.py's rekey test with [device] * 2 failed so, now and then, under load). Such
    a group runs its devices in turn, with the same image as two distinct contexts give. Fails if
    the group starts a thread pool for a repeated device."""
    kw = dict(passes=2, photons_per_pass=20_001, resolution=(32, 32), seed=9, radius=0.08)
    same = Renderer(SCENE, None, [device, device], **kw, **PHOTON_DIRECT)
    assert same.group._pool is None and len(same.group.kernels) == 2
    loop(same)
    two, _ = run(device="pocl,pocl", **kw)
    np.testing.assert_array_equal(same.image(), two.image())
