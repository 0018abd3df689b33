"""``direct_light = "rays"``: direct light by shadow rays at the image's hitpoints.

With it, each pass's direct term holds ``W E`` at the pass's diffuse hitpoints (``ppm_cl/direct.py``,
``Renderer.direct_term``) and the photon pass does not store a photon's first diffuse hit straight
from a light whose direct part the rays compute (``em_shadow``'s ``PPM_SHADOW_SURFACES`` bit in
``cl/photons.cl``); caustic photons (mirror or glass first) are still stored.

Every render is seeded. Statistical tolerances are 4 standard errors, each from the spread of
independent per-pass values (passes are independent; a pixel's sppm samples and an area light's
samples are too), so neighbouring pixels' shared photons are accounted for where they matter: for
a seeded render a failure is a bug, and at 4 se a correct estimator fails by chance about 1 time
in 10^3 to 10^4 (t with 15-31 degrees of freedom), so a reseed would not hide one.
"""
from __future__ import annotations

import numpy as np
import pytest
from conftest import GREY_FLOOR, TOP_VIEW_FLOOR, write_scene

from ppm_cl.options import OptionError, RenderOptions
from ppm_cl.render import Renderer
from ppm_cl.scene.format import load_scene
from ppm_cl.validation import closed_form as cf

POINT_PLANE, FAIL_CAUSTIC = "scenes/point-plane.toml", "scenes/fail-caustic.toml"
CORNELL = "scenes/cornell-diffuse.toml"
LUMA = np.array(cf.LUMA)


def passes_of(r: Renderer, n: int) -> np.ndarray:
    """Run ``n`` passes; (n, P) float64: each pass's own per-pixel luminance sample L_j."""
    out, prev = [], r.state.s_l[:, 3].copy()
    for _ in range(n):
        r.step()
        now = r.state.s_l[:, 3].copy()
        out.append(now - prev)
        prev = now
    return np.array(out)


def mean_se(samples: np.ndarray) -> tuple[float, float]:
    """The mean of per-pass values and its standard error (the passes are independent)."""
    return float(samples.mean()), float(samples.std(ddof=1) / np.sqrt(len(samples)))


def mean_z2(L: np.ndarray, ref: np.ndarray) -> float:
    """The mean over pixels of z^2, z = (pixel mean - truth) / its own standard error (n passes):
    for unbiased independent pixels z is Student-t with n - 1 degrees of freedom, E[z^2] =
    (n - 1) / (n - 3), about 1.07 at n = 32, and over P pixels the mean's sd is ~sqrt(2.5 / P):
    0.07 at P = 500. A bias of one se per pixel makes it 2."""
    n = len(L)
    z = (L.mean(axis=0) - ref) / np.maximum(L.std(axis=0, ddof=1) / np.sqrt(n), 1e-300)
    return float(np.mean(z * z))


# --- (a) a closed form: point-plane ---------------------------------------------------------------

def test_direct_term_equals_the_closed_form_at_every_hitpoint():
    """W E at the pass's own (jittered, float32) hitpoints against (rho/pi) I h / (h^2 + r^2)^(3/2)
    evaluated at the same points: only float32 rounding separates them (the eye weight rho *
    (1/pi)f, the normal, and the kernel's float32 I cos / d^2: about 10 roundings of 6e-8 each),
    so 2e-6 relative is the tolerance. Every pixel of point-plane sees the lit, unshadowed plane."""
    r = Renderer(POINT_PLANE, resolution=(32, 32), photons_per_pass=2000, direct_light="rays", seed=5)
    r.pass_kernels.read_hitpoints = True            # the test's closed form needs the points
    eye = r.group.eye(5, 3, jitter=True)
    assert eye.valid.all()
    got = r.direct_term(eye, 3)
    p = eye.position.astype(np.float64)
    want = 0.5 / np.pi * 10.0 * (1.0 - p[:, 1]) / ((1.0 - p[:, 1]) ** 2 + p[:, 0] ** 2 + p[:, 2] ** 2) ** 1.5
    np.testing.assert_allclose(got, np.repeat(want[:, None], 3, axis=1), rtol=2e-6, atol=0)
    assert r.direct_term(r.group.eye(5, 4, jitter=True), 4)[0, 0] != got[0, 0]     # hitpoints move per pass


@pytest.mark.parametrize("scene", ["scenes/luminaires.toml", "scenes/headlamp.toml", "scenes/fail-big-ground.toml",
                                   "scenes/smallppm.toml"])
def test_the_image_direct_light_equals_the_host_float64_one(scene):
    """The image's direct light (``DirectLight.image``: the kernel ``direct_point`` in float32 for
    point, spot and luminaire lights, shadow rays from the eye pass's device buffers) against the
    sensors' path (``exact_at``: float64 on the host, shadow rays crossing over from the host), at
    the same hitpoints: luminaires, point lights behind glass and mirrors, and a spot light, with
    their shadows. Lit values agree to 2e-4 relative: the kernels' float32 angles in degrees have
    an ulp of up to 3e-5 degrees (at C near 360), which moves a bilinear weight by ~1e-5 of a 2.5-5
    degree cell, ~1e-4 of the value where the candela changes tenfold across the cell (measured:
    7e-5 at most on luminaires.toml, 1e-6 for point lights); a missing cosine or 1/d^2 is off by
    far more. Lit and shadowed pixels are the same ones but for at most 0.2 % of them (a float32
    shadow ray through a silhouette edge may go either way)."""
    r = Renderer(scene, resolution=(48, 36), photons_per_pass=2000, direct_light="rays", radius=0.05)
    r.pass_kernels.read_hitpoints = True
    eye = r.group.eye(1, 2, jitter=True)
    pts, nrm = eye.position.astype(np.float64), eye.normal.astype(np.float64)
    host = r.direct_light.exact_at(pts, nrm)
    dev = r.direct_light.image((r.pass_kernels.hp_pos, r.pass_kernels.hp_nrm), len(pts), 1, 2,
                               host_points=(pts, nrm))
    assert (host > 0).any() and (host == 0).any()
    lit = (host > 0).any(axis=1) & (dev > 0).any(axis=1)
    assert np.mean((host > 0).any(axis=1) != (dev > 0).any(axis=1)) <= 0.002
    np.testing.assert_allclose(dev[lit], host[lit], rtol=2e-4, atol=0)


@pytest.mark.parametrize("pixel_sampling", ["independent", "sobol"])
def test_point_plane_render_is_the_closed_form_within_its_noise(pixel_sampling):
    """Every photon's first hit on point-plane comes straight from the point light and there is
    nothing else to hit, so with rays no photon is stored and the image is the mean of the passes'
    exact direct term at jittered hitpoints: its only noise is the pixel jitter. Its mean over the
    image is within 4 se (from the per-pass image means) of the closed form's pixel average (16x16
    midpoints per pixel: quadrature error ~1e-6 on this smooth image, far below the se); and with
    independent pixel samples the pixels' mean z^2 (:func:`mean_z2`; 1024 pixels, 16 passes: 1.14
    expected, sd ~0.06) is within [0.7, 1.6], which a missing cosine or a doubled light would break
    by orders of magnitude. With the Sobol samples the passes stratify the pixel, so the mean is
    far closer than the per-pass spread says: mean z^2 below 0.1 (measured 0.002)."""
    n = 16
    r = Renderer(POINT_PLANE, resolution=(32, 32), photons_per_pass=20000, direct_light="rays", seed=2, passes=n,
                 pixel_sampling=pixel_sampling)
    L = passes_of(r, n)
    assert r.group.stored == 0
    ref = cf.reference_luminance(load_scene(POINT_PLANE), 32, 32, "sppm")
    m, se = mean_se(L.mean(axis=1) - ref.mean())
    assert abs(m) < 4 * se, (m, se)
    if pixel_sampling == "independent":
        assert 0.7 < mean_z2(L, ref) < 1.6
    else:
        assert mean_z2(L, ref) < 0.1
    # the error bound there: no photon was stored, so the noise part is the zero-count Poisson limit
    # on the photon part (estimate.photon_bound), which keeps it conservative, never 0
    est = r.estimate()
    assert np.all(est.bound[:, 3] > 0) and np.all(np.isfinite(est.bound))
    assert np.mean(np.abs(est.radiance[:, 3] - ref) <= est.bound[:, 3]) > 0.9


def test_a_light_on_the_surface_gives_no_nan(tmp_path):
    """A point light lying on the plane (cos = 0) and one within the rays' offset of it: direct
    light 0 there, never inf or NaN (check_finite would refuse the pass)."""
    body = TOP_VIEW_FLOOR + """
        [[lights]]
        type = "point"
        position = [0.0, 0.0, 0.0]
        intensity = 5.0

        [[lights]]
        type = "point"
        position = [0.3, 1e-9, 0.2]
        intensity = 5.0
        """
    r = Renderer(write_scene(tmp_path, "on-plane", body), resolution=(16, 16), photons_per_pass=2000,
                 direct_light="rays", passes=2)
    for _ in range(2):
        r.step()
    assert np.all(np.isfinite(r.image()))




# --- (b) rays and photons agree where light bounces ---------------------------------------------

def test_rays_and_photons_agree_on_the_cornell_box():
    """cornell-diffuse (an area light, interreflection) at 48x36, 50k photons a pass: the two modes'
    image means differ by less than 4 se, the se from the 24 per-pass differences (each pass of each
    render is independent; pixels share photons, which this se includes; the lamp's own pixels are
    the same eye rays in both). The whole image, because a kernel's blur moves photons but keeps
    them, so the photon mode's density-estimation bias (high on the back wall's middle: +0.3 % there
    against the Mitsuba reference at 64x48, where rays are -0.1 %; 0.7 and 2.5 se of the difference
    over a 16x12-pixel patch with seeds 6 and 7) cancels in the mean. The se is ~0.1 % of the mean
    and the photon part ~30 % of it, so a doubled or a dropped direct part is off by hundreds of se."""
    n, W, H = 24, 48, 36
    means = {}
    for mode in ("photons", "rays"):
        r = Renderer(CORNELL, resolution=(W, H), photons_per_pass=50000, direct_light=mode, seed=6, passes=n)
        means[mode] = passes_of(r, n).mean(axis=1)
    m, se = mean_se(means["rays"] - means["photons"])
    assert abs(m) < 4 * se, (m, se, means["rays"].mean(), means["photons"].mean())
    assert se < 0.003 * means["photons"].mean()       # the test sees a 1 % error


# --- (c) an area light: unbiased against its closed form ----------------------------------------

AREA_PLANE = """
[camera]
position = [0.0, 3.0, 1.2]
look_at = [0.0, 0.0, 0.0]
up = [0.0, 1.0, 0.0]
fov = 40.0
resolution = [24, 24]
""" + GREY_FLOOR + """
# 0.6 x 0.4 at y = 0.5, emitting down (u x v = x x z = -y); its back is black
[[lights]]
type = "area"
radiance = 10.0
corner = [-0.3, 0.5, -0.2]
u = [0.6, 0.0, 0.0]
v = [0.0, 0.0, 0.4]
"""


def test_area_light_is_unbiased_against_lambert(tmp_path):
    """A small area light over a diffuse plane: the floor's photons escape or land on the light's
    black back, which no eye weight sees, so the image is direct light only. ``mode = "ppm"``
    (pixel-centre hitpoints) makes each pixel's truth Lambert's polygon formula at one point
    (``closed_form.direct_radiance``). With 1 and with 4 samples per hitpoint and pass, the image
    mean over the lit floor is within 4 se of it (se from the per-pass image means), and the
    pixels' mean z^2 (:func:`mean_z2`; ~480 pixels, 32 passes: 1.07 expected, sd ~0.07) within
    [0.7, 1.5]; 4 samples leave at most half the variance of 1 (stratified: about a quarter)."""
    scene = load_scene(write_scene(tmp_path, "area-plane", AREA_PLANE))
    o, d = cf.camera_rays(scene, 24, 24, centre=True)
    ref = cf.direct_radiance(scene, cf.trace_camera(scene, o.reshape(-1, 3), d.reshape(-1, 3))) @ LUMA
    lit = ref > 0.02
    assert lit.sum() > 300
    n, rel_var = 32, {}
    for samples in (1, 4):
        r = Renderer(scene, photons_per_pass=5000, direct_light="rays", direct_area_samples=samples, mode="ppm",
                     seed=8, passes=n)
        L = passes_of(r, n)[:, lit]
        m, se = mean_se(L.mean(axis=1) - ref[lit].mean())
        assert abs(m) < 4 * se, (samples, m, se)
        assert 0.7 < mean_z2(L, ref[lit]) < 1.5, samples
        rel_var[samples] = float(np.mean(L.var(axis=0, ddof=1) / ref[lit] ** 2))
    assert rel_var[4] < 0.5 * rel_var[1], rel_var


# --- (d) first hits are not stored, caustics are --------------------------------------------------

def test_first_hits_are_dropped_and_caustics_kept():
    """fail-caustic: a point light over a floor beside a vertical mirror. With rays, the photons
    that hit the floor straight from the light are not stored (far fewer stored photons), the ones
    the mirror sent there are (some are stored), and the caustic (the floor the mirror lights,
    eroded by 2 pixels from its sharp edges) has the same mean radiance in both modes, within 4 se
    of the per-pass differences, and within 5 % of its closed form in rays mode (the photon part
    there is the caustic alone, blurred over the kernel's disc at the edges; the photon mode's
    direct part adds its own kernel bias). A render that dropped the caustic photons too would
    lose about half the region's radiance."""
    from scipy import ndimage
    n, W = 16, 48
    scene = load_scene(FAIL_CAUSTIC)
    ref = cf.reference_luminance(scene, W, W, "sppm").reshape(W, W)
    renders, means = {}, {}
    for mode in ("photons", "rays"):
        r = renders[mode] = Renderer(FAIL_CAUSTIC, resolution=(W, W), photons_per_pass=20000, direct_light=mode,
                                     seed=4, passes=n)
        if mode == "rays":
            direct = (r.direct_term(r.group.eye(4, 1, jitter=False), 1) @ LUMA).reshape(W, W)
            caustic = ndimage.binary_erosion(ref > 1.3 * direct, iterations=2)
            assert caustic.sum() > 200
        means[mode] = passes_of(r, n)
    stored = {k: v.group.stored for k, v in renders.items()}
    assert 0 < stored["rays"] < 0.5 * stored["photons"], stored
    d = means["rays"] - means["photons"]
    m, se = mean_se(d[:, caustic.ravel()].mean(axis=1))
    assert abs(m) < 4 * se, (m, se)
    got = means["rays"].mean(axis=0).reshape(W, W)[caustic].mean()
    assert abs(got / ref[caustic].mean() - 1) < 0.05


def test_a_light_the_rays_cannot_evaluate_keeps_its_photons(monkeypatch):
    """A light kind ppm_cl/direct.py does not know (here: the point light, made unknown) gets no
    direct term and keeps its first-hit photons: its light comes from photons, not twice, not lost."""
    import ppm_cl.direct as direct
    monkeypatch.setattr(direct, "point_source", lambda light: None)
    kw = dict(resolution=(16, 16), photons_per_pass=5000, seed=3, passes=2)
    r = Renderer(POINT_PLANE, direct_light="rays", **kw)
    assert not r.pass_kernels.dscene.shadow_bits.any()
    assert not r.direct_term(r.group.eye(3, 1, jitter=True), 1).any()
    p = Renderer(POINT_PLANE, direct_light="photons", **kw)
    for x in (r, p):
        x.step()
        x.step()
    assert r.group.stored == p.group.stored > 0
    np.testing.assert_array_equal(r.state.s_l, p.state.s_l)


def test_sensors_are_unchanged_by_the_image_direct_light():
    """The sensor bit and the surface bit of em_shadow are independent: the sensor planes record the
    same crossings (their first segments skipped by sensor_direct, whatever the image does), so the
    sensors' sums are bit-identical with direct_light photons or rays."""
    sums = {}
    for mode in ("photons", "rays"):
        r = Renderer("scenes/sensor-area.toml", resolution=(16, 16), photons_per_pass=4000, seed=5, direct_light=mode,
                     passes=2)
        r.step()
        r.step()
        sums[mode] = r.sensors.state.s_l.copy()
        assert r.pass_kernels.dscene.shadow_bits[0] == (3 if mode == "rays" else 1)
    np.testing.assert_array_equal(sums["photons"], sums["rays"])


# --- (e) determinism --------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["sppm", "ppm"])
def test_a_seed_reproduces_the_image_bit_for_bit(tmp_path, mode):
    """Two renders with the same seed (an area light: a sampled direct term; photons; the pilot
    radius) give identical images and sums, and so does one resumed from a checkpoint after pass
    2 (the area samples are keyed by the pass; ppm's fixed hitpoints and their exact part are
    recomputed); another seed does not."""
    from ppm_cl import checkpoint
    kw = dict(resolution=(24, 18), photons_per_pass=5000, direct_light="rays", mode=mode, passes=4)

    def render(seed, passes=4):
        r = Renderer(CORNELL, seed=seed, **kw)
        for _ in range(passes):
            r.step()
        return r
    a, b, c = render(11), render(11), render(12)
    np.testing.assert_array_equal(a.image(), b.image())
    np.testing.assert_array_equal(a.state.s_ll, b.state.s_ll)
    assert a.state.r1_sq[0] == b.state.r1_sq[0]
    assert not np.array_equal(a.image(), c.image())
    checkpoint.save(render(11, 2), tmp_path / "c.ckpt.npz")
    d = checkpoint.load(tmp_path / "c.ckpt.npz")
    for _ in range(2):
        d.step()
    for k, v in a.state.arrays().items():
        assert np.array_equal(v, d.state.arrays()[k]), k


# --- (f) the option -------------------------------------------------------------------------------

def test_the_option_validates_its_value(tmp_path):
    """A typo is an error naming the option and the value (and the choice meant); the area samples
    must be at least 1; the scene file's [render] table takes it too; it may not change on resume."""
    from ppm_cl.options import from_sources, resume_conflicts
    typo = r"direct_light = 'ray': choose one of photons, rays \(did you mean 'rays'\?\)"
    with pytest.raises(OptionError, match=typo):
        RenderOptions(direct_light="ray")
    with pytest.raises(OptionError, match=r"direct_area_samples = 0: must be >= 1"):
        RenderOptions(direct_area_samples=0)
    with pytest.raises(OptionError, match=r"\[render\] field direct_light = 'shadow-rays'"):
        from_sources({"direct_light": "shadow-rays"}, "x.toml")
    assert RenderOptions().direct_light == "rays"
    assert from_sources({"direct_light": "photons"}, "x.toml").direct_light == "photons"
    assert resume_conflicts({"direct_light": "photons"}, {"direct_light": "rays"})
