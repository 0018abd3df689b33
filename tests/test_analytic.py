"""ppm_cl.validation.closed_form against independent numerical evaluations, and ppm-cl renders of sphere-point
(direct + indirect light) against its closed form in both eye modes.

Every render is seeded and small (64x64 or less); the file runs in about 15 s on 2 cores.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy import integrate

from ppm_cl.validation import closed_form as A
from ppm_cl.render import Renderer
from ppm_cl.scene.format import load_scene

SPHERE = "scenes/sphere-point.toml"


# --- the closed forms against numerics -------------------------------------------------------
def test_point_plane_flux_through_a_disc():
    """The irradiance pi L / rho integrated over a disc of radius s under the light equals the
    intensity times the disc's solid angle, 2 pi I (1 - h / sqrt(h^2 + s^2))."""
    h, I, rho = 1.3, 7.0, 0.4
    for s in (0.2, 1.0, 3.0):
        flux, _ = integrate.quad(lambda r: np.pi / rho * A.point_plane_radiance(r, h, I, rho) * 2 * np.pi * r, 0, s)
        assert flux == pytest.approx(2 * np.pi * I * (1 - h / np.hypot(h, s)), rel=1e-9)


def test_point_plane_laplacian_finite_differences():
    """The closed-form Laplacian against a 5-point finite-difference stencil on the plane."""
    h, I, rho, e = 1.0, 10.0, 0.5, 1e-3
    f = lambda x, y: A.point_plane_radiance(np.hypot(x, y), h, I, rho)  # noqa: E731
    for x, y in [(0.0, 0.0), (0.3, 0.1), (0.8, -0.5), (1.5, 1.0)]:
        fd = (f(x + e, y) + f(x - e, y) + f(x, y + e) + f(x, y - e) - 4 * f(x, y)) / e ** 2
        assert A.point_plane_laplacian(np.hypot(x, y), h, I, rho) == pytest.approx(fd, rel=1e-4, abs=1e-6)


def test_sphere_point_against_a_radiosity_solve():
    """Discretise the sphere into patches, compute the patch-to-patch form factors numerically
    from the geometry (cos_i cos_j A_j / (pi d^2), midpoint rule, the self term from the exact
    cap form factor), solve the radiosity system and compare: the closed form's 'each bounce adds
    the same uniform fraction rho' is then a numerical fact, not an assumption. Also the
    truncated series (bounces=k) against k Jacobi steps of the same system."""
    a, rho, I = 1.0, 0.6, 2.0
    nt, nph = 24, 48
    th = (np.arange(nt) + 0.5) * np.pi / nt
    ph = (np.arange(nph) + 0.5) * 2 * np.pi / nph
    T, Ph = np.meshgrid(th, ph, indexing="ij")
    n = np.stack([np.sin(T) * np.cos(Ph), np.sin(T) * np.sin(Ph), np.cos(T)], -1).reshape(-1, 3)
    x = a * n
    area = (a * a * (np.cos(T - np.pi / (2 * nt)) - np.cos(T + np.pi / (2 * nt))) * 2 * np.pi / nph).reshape(-1)
    assert area.sum() == pytest.approx(4 * np.pi * a * a, rel=1e-12)
    d = x[None, :, :] - x[:, None, :]
    d2 = np.einsum("ijk,ijk->ij", d, d)
    np.fill_diagonal(d2, 1.0)
    ci = np.einsum("ijk,ik->ij", d, -n) / np.sqrt(d2)       # inward normals
    cj = np.einsum("ijk,jk->ij", -d, -n) / np.sqrt(d2)
    F = ci * cj * area[None, :] / (np.pi * d2)
    np.fill_diagonal(F, area / (4 * np.pi * a * a))
    E = np.full(len(x), I / a ** 2)
    L = np.linalg.solve(np.eye(len(x)) - rho * F, rho / np.pi * E)
    assert np.allclose(L, A.sphere_point_radiance(rho, I, a), rtol=2e-3)
    Lk = rho / np.pi * E
    for k in range(2, 6):
        Lk = rho / np.pi * E + rho * F @ Lk
        assert np.allclose(Lk, A.sphere_point_radiance(rho, I, a, bounces=k), rtol=2e-3)
    assert A.sphere_point_radiance(rho, I, a, direct_only=True) == pytest.approx(rho * I / (np.pi * a * a))


def test_camera_rays_match_the_plane_formula():
    """reference_image (mode='ppm': pixel centres) on point-plane against an independent
    ray-plane intersection and the closed form: checks the camera convention of cl/eye.cl."""
    s = load_scene("scenes/point-plane.toml", resolution=(40, 30))
    cam = s.camera
    f, rt, u = cam.frame()
    ty = np.tan(np.radians(cam.fov_y) / 2)
    tx = ty * 40 / 30
    px, py = np.meshgrid(np.arange(40) + 0.5, np.arange(30) + 0.5)
    d = f + (2 * px / 40 - 1)[..., None] * rt * tx + (1 - 2 * py / 30)[..., None] * u * ty
    p = cam.position + (-cam.position[1] / d[..., 1])[..., None] * d
    L = A.point_plane_radiance(np.hypot(p[..., 0], p[..., 2]))
    ref = A.reference_image(s, mode="ppm")
    np.testing.assert_allclose(ref[..., 0], L, rtol=1e-4)
    # the pixel average (sppm) of a smooth field is close to the centre value, and converges in ss
    avg8, avg16 = A.reference_image(s, ss=8), A.reference_image(s, ss=16)
    assert np.abs(avg16 - ref).max() < 0.01 * L.max()
    assert np.abs(avg16 - avg8).max() < 0.25 * np.abs(avg16 - ref).max() + 1e-6


def test_emitter_coverage_is_exact():
    """The exact pixel coverage of the tiny light against brute-force supersampling (128 x 128
    rays per pixel, in the window around the light: the midpoint rule's error is at most 1/128 of
    the light's edge length per edge crossing, < 2e-3 of a pixel here)."""
    s = load_scene("scenes/fail-tiny-light.toml")
    c = A.emitter_coverage(s, 64, 48)[..., 0] / 12500.0
    ys, xs = np.nonzero(c)
    win = (xs.min() - 1, xs.max() + 2, ys.min() - 1, ys.max() + 2)
    o, d = A.camera_rays(s, 64, 48, ss=128, window=win)
    h = A.trace_camera(s, o.reshape(-1, 3), d.reshape(-1, 3))
    bf = h.emitted[:, 0].reshape(win[3] - win[2], win[1] - win[0], -1).mean(axis=2) / 12500.0
    assert c.sum() > 0.05                     # the light is seen, in a few pixels
    assert np.abs(bf - c[win[2]:win[3], win[0]:win[1]]).max() < 2e-3
    assert np.isclose(bf.sum(), c.sum(), rtol=5e-3)
    # its projected area: 4e-4 m^2 * cos(view angle) / (distance^2 * pixel solid angle), roughly
    assert 0.05 < c.sum() < 0.5


def test_mirror_caustic_at_a_point():
    """fail-caustic: a floor point lit directly and through the mirror: the evaluator's value
    against the two terms written out by hand."""
    s = load_scene("scenes/fail-caustic.toml")
    x = np.array([[0.0, 0.0, 0.3]])
    hits = A.Hits(np.array([True]), x, np.array([[0.0, 1.0, 0.0]]), np.full((1, 3), 0.5), np.ones((1, 3)),
                  np.zeros((1, 3)), np.array([0]))
    L = A.direct_radiance(s, hits)[0, 0]
    d_direct = np.array([0.0, 1.0, 0.0]) - x[0]
    Pm = np.array([0.8, 1.0, 0.0])           # the light mirrored in x = 0.4
    d_mirror = Pm - x[0]
    # the mirrored path crosses x = 0.4 at t = 0.5: height 0.5 < 0.8, z = 0.15 inside [-0.6, 0.6]
    E = 10 * d_direct[1] / np.linalg.norm(d_direct) ** 3 + 0.95 * 10 * d_mirror[1] / np.linalg.norm(d_mirror) ** 3
    assert L == pytest.approx(0.5 / np.pi * E, rel=1e-6)
    # behind the mirror (x = 0.6, z = 0): in its shadow, and the mirror does not light it
    hits.pos = np.array([[0.6, 0.0, 0.0]])
    assert A.direct_radiance(s, hits)[0, 0] == 0.0


def test_reference_refuses_scenes_without_a_closed_form():
    with pytest.raises(ValueError, match="no closed form"):
        A.reference_image(load_scene("scenes/cornell-caustics.toml", resolution=(8, 6)))


# --- sphere-point renders against the closed form -------------------------------------------------
def _render(mode, seed, passes=24, **kw):
    r = Renderer(SPHERE, passes=passes, photons_per_pass=40_000, resolution=(48, 48), mode=mode, seed=seed, **kw)
    means = []
    prev = None
    for _ in range(passes):
        r.step()
        s = r.state.s_l[:, 3].copy()
        means.append((s - (prev if prev is not None else 0.0)).mean())   # this pass's image mean
        prev = s
    return r, r.estimate(), np.array(means)


@pytest.mark.parametrize("mode", ["sppm", "ppm"])
def test_sphere_point_with_indirect_light(mode):
    """Direct + all indirect bounces against L = rho E / (pi (1 - rho)) = 0.3183.

    photon_slots = 16 (the default now; given explicitly) stores a photon at up to 16 diffuse
    hits: the light lost beyond that is rho^16 = 1.5e-5 of L. The radiance is uniform (Delta L = 0), so the kernel has no bias and the
    image mean must agree within its noise: passes are independent (pppm), so the spread of the
    per-pass image means gives that noise directly; we allow 4.5 standard errors (two-sided
    p = 7e-6) plus 0.1 % for the chord-vs-arc gather on the curved wall (R/a ~ 0.03)."""
    r, est, m = _render(mode, seed=21, photon_slots=16)
    L = A.sphere_point_radiance(0.5, 1.0, 1.0)
    Y = est.radiance[:, 3]
    se = m.std(ddof=1) / np.sqrt(len(m))
    assert abs(Y.mean() - L) <= 4.5 * se + 1e-3 * L, (Y.mean(), L, se)
    # the estimated bias is ~0 (Delta L = 0) and the 90 % bound covers most pixels
    assert np.abs(est.bias[:, 3]).mean() < 0.25 * est.noise[:, 3].mean()
    inside = np.abs(Y - L) <= est.bound[:, 3]
    assert inside.mean() > 0.8


def test_sphere_point_six_slots_truncate_the_series():
    """With photon_slots = 6 (the default before this was measured) a photon is stored at most 6
    times, so the image is the 6-bounce series, rho^6 = 1.6 % below the full closed form: a bias
    the error bound does not see. The test checks the renderer computes exactly that series and
    that it can tell the two apart (the difference is 0.005; 48 passes make 8 standard errors
    about 0.0045: the per-pass spread's standard error measured 0.00056-0.00076 over seeds at 24)."""
    r, est, m = _render("sppm", seed=22, passes=48, photon_slots=6)
    Y = est.radiance[:, 3].mean()
    se = m.std(ddof=1) / np.sqrt(len(m))
    L6 = A.sphere_point_radiance(0.5, 1.0, 1.0, bounces=6)
    assert abs(Y - L6) <= 4.5 * se + 1e-3 * L6, (Y, L6, se)
    assert A.sphere_point_radiance(0.5, 1.0, 1.0) - L6 > 8 * se     # the test can tell them apart
