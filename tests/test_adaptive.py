"""The adaptive radius (issue 16, part 1; ppm_cl/adaptive.py, docs/error-framework.md "Adaptive radius").

Unit tests of the rule on synthetic per-pass data fed through the real Progressive.update (the
model of tests/test_estimate.py: L_j = L + 1/2 k2 R_j^2 DL + sigma_L eps, DL_j = DL + sigma_D eta),
and one seeded render of the closed-form point-plane scene with the rule on. Everything is seeded,
so each check is deterministic; the tolerances say what they allow for.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import PHOTON_DIRECT

from ppm_cl.adaptive import RadiusAdaptation, balance_scale, choose_scale, schedule_means
from ppm_cl.constants import ADAPTIVE_EDGE_SCALE, ADAPTIVE_SCALE_MAX
from ppm_cl.options import OptionError, RenderOptions
from ppm_cl.progressive import Progressive, ProgressiveState, block_last_pass, schedule_factor
from ppm_cl.smoothing import KERNELS

K2 = KERNELS["biweight"].k2
H = 0.5 * K2
R1_SQ = 0.01
RL1_SQ = 9 * R1_SQ          # the default Laplacian radius, 3 R


def test_balance_scale_minimises_the_model_mse():
    """s^6 = c H / (2 n b^2 A^2) is the minimum of (b s^2 A)^2 + c H / (s^2 n): against a grid search
    to 0.1 % (the grid's step)."""
    A, Hm, n = 0.01, 120.0, 40
    s_grid = np.exp(np.linspace(np.log(0.05), np.log(20), 20001))
    for b, c in ((3.0, 1e-4), (0.1, 1e-2), (30.0, 1e-5)):
        mse = (b * s_grid ** 2 * A) ** 2 + c * Hm / (s_grid ** 2 * n)
        best = s_grid[np.argmin(mse)]
        assert balance_scale(b, c, A, Hm, n) == pytest.approx(best, rel=1e-3)
    assert balance_scale(0.0, 1e-3, A, Hm, n) == np.inf


def test_choose_scale_dead_zone_and_clamps():
    grow = np.array([1.5, 0.8, 0.8, 5.0, 0.8, 0.8])
    shrink = np.array([np.inf, 0.6, 1.2, np.inf, 0.1, 0.1])
    lower = np.array([0.25, 0.25, 0.25, 0.25, 0.25, 0.7])
    s = choose_scale(grow, shrink, lower, 2.0)
    # grows when even the upper curvature says so; shrinks when even the lower one does; else 1;
    # clipped to [lower, 2]
    assert s.tolist() == [1.5, 0.6, 1.0, 2.0, 0.25, 0.7]


def test_schedule_means():
    n, a = 37, 2 / 3
    f = np.array([schedule_factor(j, a) for j in range(1, n + 1)])
    fa, fh = schedule_means(n, a)
    assert fa == pytest.approx(f.mean(), rel=1e-12) and fh == pytest.approx((1 / f).mean(), rel=1e-12)


def test_block_last_pass_is_the_cluster_block():
    from ppm_cl.cluster import block_ranges
    ranges = list(block_ranges(1, 20, 8))
    assert ranges == [(1, 8), (9, 16), (17, 20)]
    assert [block_last_pass(j, 8) for j in (1, 8, 9, 16, 17)] == [8, 8, 16, 16, 24]


class Pixels:
    """Synthetic pixels through Progressive.update with the adaptive rule on (luminance = RGB grey,
    so the rule's luminance channel sees exactly these numbers). ``L_j`` is drawn at the radius the
    state asks for, so the data follow the scale the rule chose."""

    def __init__(self, seed, L, DL, sigma_l, sigma_d, count, block=8, direct=0.0, **adapt):
        self.rng = np.random.default_rng(seed)
        self.L, self.DL = np.asarray(L, float), np.asarray(DL, float)
        self.sigma_l, self.sigma_d, self.count = np.asarray(sigma_l, float), float(sigma_d), np.asarray(count, float)
        P = len(self.L)
        self.state = ProgressiveState.new(np.full(P, R1_SQ), np.full(P, RL1_SQ))
        self.prog = Progressive(self.state, "global", 2 / 3, 0.8, RadiusAdaptation(K2, block, 2 / 3, **adapt))
        self.r2_used = np.zeros(P)
        self.direct = np.full((P, 3), float(direct))       # what does not go through the radius (shadow rays)

    def step(self):
        P, rng = len(self.L), self.rng
        r2, rl2 = self.prog.radii()
        self.r2_used += r2
        # variance per pass c / r^2 with c = sigma_l^2 R_1^2 (the density estimate's 1/r^2 law)
        sig = self.sigma_l * np.sqrt(R1_SQ / r2)
        Lj = self.L + H * r2 * self.DL + sig * rng.normal(size=P)
        DLj = self.DL + self.sigma_d * rng.normal(size=P)
        grey = lambda v: np.repeat(v[:, None], 3, axis=1)  # noqa: E731
        self.prog.update(np.ones((P, 3)), np.ones(P, bool), self.direct, grey(Lj * r2), self.count * r2 / R1_SQ,
                         grey(DLj * rl2 * rl2), 100_000)


def test_rule_moves_the_right_way_and_clamps():
    """Four kinds of pixel, 64 of each, 24 passes (three blocks of 8):

    0. noise-dominated: flat (DL = 0), noisy (sigma_L = 0.3): grows, to the 2x clamp;
    1. bias-dominated: DL = 10, sigma_L = 0.002: the image bias 1/2 k2 DL mean(R_j^2) = 3e-3 is ~5x
       the noise of the mean, and the curvature ratio 1/2 k2 R_lap^2 DL / L = 1.5 % < 3 % (not an
       edge): shrinks, to the balance s^6 = c H / (2 n b^2 A^2) = 0.5 after pass 24 (0.4 < s < 0.75);
    2. the same with 10 photons per disc per pass: the photon floor sqrt(8 / 10) = 0.89 holds it;
    3. a sharp feature (DL = 200: curvature ratio ~ 1.1 > 3 %, the bias model's flag): the fixed
       edge scale (ADAPTIVE_EDGE_SCALE).
    The Laplacian's noise (sigma_D = 0.05) keeps its t-statistic far from the dead zone for 1-3."""
    n = 64
    kinds = np.repeat(np.arange(4), n)
    L = np.full(4 * n, 2.0)
    DL = np.choose(kinds, [0.0, 10.0, 10.0, 200.0])
    sigma = np.choose(kinds, [0.3, 0.002, 0.002, 0.002])
    count = np.choose(kinds, [50.0, 50.0, 10.0, 50.0])
    px = Pixels(5, L, DL, sigma, 0.05, count)
    for j in range(1, 25):
        px.step()
        if j < 8:
            assert np.all(px.state.scale == 1.0), "the first block runs at the global radius"
    s = px.state.scale
    assert np.all(s[kinds == 0] == ADAPTIVE_SCALE_MAX)
    assert np.all((s[kinds == 1] > 0.4) & (s[kinds == 1] < 0.75))
    assert np.allclose(s[kinds == 2], np.sqrt(8 / 10), rtol=1e-6)
    assert np.allclose(s[kinds == 3], ADAPTIVE_EDGE_SCALE)
    # the sums carry the radii actually used (the bias, the paired samples and the bound read them)
    assert np.allclose(px.state.s_r2, px.r2_used, rtol=1e-12)


def test_edge_scale_is_the_first_order_balance_of_the_measured_edges():
    """At the flagged pixels the bias is first order in the radius (b ~ s) and the variance ~ 1/s^2,
    so over the pixels at the edge scale MSE(s) = B^2 s^2 + V / s^2, least at s = (V / B^2)^(1/4)
    (bias^2 = variance there), B^2 and V those pixels' squared bias and variance at s = 1. Measured
    on the non-adaptive renders (64 passes of 50k photons, seeds 1-3, the pixels the rule sets to the
    edge scale): B^2 / V = 10.5 on fail-caustic and 6.0 on ring, optima 0.55 and 0.64. The edge
    scale lies between them and is within 2 % of each scene's least model MSE (the 1/2 it replaced
    was 12 % over on ring: measured, ring's squared error 0.59 of the non-adaptive one at 1/2 and
    0.40 at 0.6, fail-caustic's 0.69 at both; docs/validation.md, section 10). A grid search
    checks the closed-form optimum."""
    s_grid = np.exp(np.linspace(np.log(0.1), np.log(2.0), 20001))
    optima = []
    for ratio in (10.5, 6.0):                                  # B^2 / V: fail-caustic, ring
        mse = lambda s: ratio * s ** 2 + 1.0 / s ** 2          # noqa: E731  (V = 1)
        best = s_grid[np.argmin(mse(s_grid))]
        assert best == pytest.approx(ratio ** -0.25, rel=1e-3)
        optima.append(best)
        assert mse(ADAPTIVE_EDGE_SCALE) <= 1.02 * mse(best)
    assert min(optima) <= ADAPTIVE_EDGE_SCALE <= max(optima)


def test_grown_discs_stay_clear_of_the_flagged_pixels():
    """An 8 x 24 image of noise-dominated flat pixels (they grow to the 2x clamp, as kind 0 above)
    crossed by a sharp feature in columns 4-5 (flagged; the flag's 1-pixel dilation makes columns 3-6),
    a pixel 0.05 across and R_1 = 0.1 (2 pixels): after 24 passes no pixel's grown disc, at the next
    block's first global radius, reaches a flagged pixel's centre -- s <= max(1, d 0.05 / R_25) at
    distance d pixels -- while those far enough still reach 2. Without the limit (footprint None)
    the columns next to the band grow to 2 as well (s R_25 = 2.3 pixels)."""
    Hh, W = 8, 24
    col = np.tile(np.arange(W), Hh)
    sharp = (col == 4) | (col == 5)
    P = Hh * W
    fp = 0.05
    px = Pixels(11, np.full(P, 2.0), np.where(sharp, 200.0, 0.0), np.where(sharp, 0.002, 0.3), 0.05,
                np.full(P, 50.0), shape=(Hh, W), footprint=np.full(P, fp))
    for _ in range(24):
        px.step()
    s = px.state.scale
    d = np.where(col < 3, 3 - col, np.where(col > 6, col - 6, 0))        # pixels to the flagged band 3-6
    r_next = np.sqrt(R1_SQ * schedule_factor(25, 2 / 3))
    room = np.maximum(d * fp / r_next, 1.0)
    assert np.allclose(s[d == 0], ADAPTIVE_EDGE_SCALE)
    assert np.all(s[d > 0] <= room[d > 0] * (1 + 1e-12))
    assert np.all(s[d * fp / r_next >= ADAPTIVE_SCALE_MAX] == ADAPTIVE_SCALE_MAX)
    assert np.all(s[(d > 0) & (d * fp / r_next < 1)] == 1.0)           # no growth next to the band


def test_edge_flag_reads_the_photon_part():
    """A sharp photon feature under bright direct light: photon part L = 2 with DL = 100 (curvature
    ratio 1/2 k2 R_lap^2 DL / L ~ 15 % of the photon part, an edge), plus 20 of direct light that
    does not go through the radius (against L + 20 the ratio is ~1.4 %, under the flag's 3 %). The
    rule flags it and sets the edge scale (0.6); read against the whole sample the flag misses it and
    the balance takes it to the photon floor sqrt(8 / 50) = 0.4 instead."""
    from ppm_cl.estimate import estimate
    P = 64
    px = Pixels(13, np.full(P, 2.0), np.full(P, 100.0), np.full(P, 0.002), 0.05, np.full(P, 50.0), direct=20.0)
    for _ in range(24):
        px.step()
    assert not estimate(px.prog.view(luminance_only=True), K2).flagged().any()    # the whole sample's flag
    assert np.allclose(px.state.scale, ADAPTIVE_EDGE_SCALE)


def test_pixel_footprint_and_flag_distance():
    """The footprint is the nearest 4-neighbour hitpoint's distance (a depth step takes the near
    side; inf without a valid neighbour); the distance is Euclidean in pixels to a flagged one."""
    from ppm_cl.adaptive import flag_distance, pixel_footprint
    y, x = np.mgrid[0:3, 0:4].astype(float)
    pos = np.stack([0.1 * x, np.zeros_like(x), 0.2 * y], axis=-1)
    pos[:, 3, 1] = 5.0                                  # column 3 lies far away: its own column is its footprint
    valid = np.ones((3, 4), bool)
    valid[0, 0] = False
    fp = pixel_footprint(pos.reshape(-1, 3), valid.ravel(), (3, 4)).reshape(3, 4)
    assert fp[0, 0] == np.inf
    assert np.allclose(fp[1:, :3], 0.1) and np.allclose(fp[0, 1:3], 0.1)
    assert np.allclose(fp[:, 3], 0.2)
    flagged = np.zeros((3, 4), bool)
    flagged[0, 0] = True
    dist = flag_distance(flagged.ravel(), (3, 4)).reshape(3, 4)
    assert np.allclose(dist, np.hypot(*np.mgrid[0:3, 0:4]))
    assert np.all(flag_distance(np.zeros(12, bool), (3, 4)) == np.inf)


def test_flag_distance_is_scipys_transform_within_its_limit():
    """``flag_distance`` (numpy) against ``scipy.ndimage.distance_transform_edt`` on seeded random
    masks, sparse and dense, non-square: the same float64 values bit for bit without a limit; with
    ``limit`` the same wherever scipy's distance is at most the limit and inf wherever it is above
    (the adaptive rule asks only for the distances that can bind, s R / w)."""
    from scipy import ndimage

    from ppm_cl.adaptive import flag_distance
    rng = np.random.default_rng(21)
    for shape, p in (((37, 53), 0.002), ((37, 53), 0.05), ((64, 48), 0.3), ((5, 90), 0.01)):
        m = rng.random(shape) < p
        m[rng.integers(shape[0]), rng.integers(shape[1])] = True
        want = ndimage.distance_transform_edt(~m).ravel()
        assert np.array_equal(flag_distance(m.ravel(), shape), want), shape
        for limit in (0.5, 3.0, 7.3):
            got = flag_distance(m.ravel(), shape, limit=limit)
            near = want <= np.ceil(limit)
            assert np.array_equal(got[near], want[near]) and np.all(got[~near] == np.inf), (shape, limit)


def test_rule_keeps_one_where_the_laplacian_is_noise():
    """A Laplacian whose sign the data cannot tell (|DL| < 2 se): neither limit of its interval
    agrees on a direction at a noise level where the point estimate alone would move s, so s stays 1."""
    P = 200
    # DL = 0.5, its standard error after 16 passes 20 / 4 = 5 (t ~ 0.1): the balance at the upper
    # limit |DL| + 2 se ~ 10.5 asks to shrink (s ~ 0.6), the lower limit (0) to grow: no agreement
    px = Pixels(9, np.full(P, 2.0), np.full(P, 0.5), np.full(P, 0.004), 20.0, np.full(P, 50.0))
    for _ in range(16):
        px.step()
    s = px.state.scale
    # ~5 % of the pixels draw |DL| > 2 se by chance and move
    assert np.mean(s == 1.0) > 0.9


def test_options_refuse_what_the_rule_cannot_do():
    with pytest.raises(OptionError, match="adaptive_radius"):
        RenderOptions(adaptive_radius=True, radius_schedule="ppm")
    with pytest.raises(OptionError, match="adaptive_radius"):
        RenderOptions(adaptive_radius=True, estimate_error=False)
    with pytest.raises(OptionError, match="adaptive_radius"):
        RenderOptions(adaptive_radius=True, image=False)
    from ppm_cl.cluster import refuse_unsplittable
    with pytest.raises(OptionError, match="adaptive_radius"):
        refuse_unsplittable(RenderOptions(adaptive_radius=True))


def test_auto_adaptive_radius_is_on_wherever_it_applies():
    """The default 'auto' (None) resolves on with an image, the global schedule and the error
    estimate, and off (not an error) wherever an explicit true is refused; the scene file's and the
    command line's spellings; a wrong value names the option. (Seen failing with the default back
    at False and with the no-image case left out of the conflicts.)"""
    import argparse

    from ppm_cl.options import add_arguments
    assert RenderOptions().adaptive_radius is None
    assert RenderOptions().resolved().adaptive_radius is True
    for off in (dict(radius_schedule="per-pixel"), dict(estimate_error=False), dict(image=False)):
        o = RenderOptions(**off)
        assert o.adaptive_radius_conflict is not None and o.resolved().adaptive_radius is False, off
    assert RenderOptions(adaptive_radius=False).resolved().adaptive_radius is False
    assert RenderOptions(adaptive_radius="auto").adaptive_radius is None
    assert RenderOptions(adaptive_radius="true").adaptive_radius is True
    with pytest.raises(OptionError, match="adaptive_radius = 'sometimes': expected true, false or 'auto'"):
        RenderOptions(adaptive_radius="sometimes")
    ap = argparse.ArgumentParser()
    add_arguments(ap)
    assert ap.parse_args(["--no-adaptive-radius"]).adaptive_radius is False
    assert not hasattr(ap.parse_args([]), "adaptive_radius")                  # not given: the table's auto
    assert "(default: auto)" in " ".join(ap.format_help().split())


def test_adaptive_render_bias_corrected_value_within_the_bound_at_the_nominal_rate():
    """point-plane (closed form), 64 x 64, 50k photons per pass, 48 passes, seed 2, the rule on:
    the radius scale moves (most pixels grow: the default radius is noise-dominated here), and the
    bias-corrected value L_i - B_i lies within its noise bound E_i at the nominal rate. Tolerance
    +-0.03: the 4096 pixels are correlated through shared photons (a disc spans ~3 pixels, so some
    ~500 independent trials: a binomial sigma of 0.013 at 90 %), and the non-adaptive render of the
    same seed covers 0.89-0.90 (docs/error-framework.md). The reported bound |B| + E covers at least
    that often. With the radius bookkeeping broken (sums at the global radius while the gather used
    the scaled one) the centred coverage falls to 0.001."""
    from ppm_cl.render import Renderer
    from test_render import point_plane_truth
    r = Renderer("scenes/point-plane.toml", passes=48, photons_per_pass=50_000, resolution=(64, 64), seed=2,
                 adaptive_radius=True, **PHOTON_DIRECT)
    for _ in range(48):
        r.step()
    L = point_plane_truth(r)
    s = r.state.scale
    assert np.median(s) > 1.3 and s.max() <= ADAPTIVE_SCALE_MAX
    from ppm_cl.estimate import estimate
    for c in (0.9, 0.95):
        est = estimate(r.progressive, r.radiance_kernel.k2, c)
        assert np.all(np.isfinite(est.bound))
        d = est.radiance[:, 3] - L
        centred = np.mean(np.abs(d - est.bias[:, 3]) <= est.noise[:, 3])
        assert abs(centred - c) <= 0.03, f"{c}: centred coverage {centred:.3f}"
        assert np.mean(np.abs(d) <= est.bound[:, 3]) >= centred - 1e-12


def test_the_footprint_is_traced_only_before_the_first_block_end(monkeypatch):
    """The grown discs' limit needs each pixel's footprint, an extra eye pass at the pixel centres
    (~50-150 ms at 512x384): a render is built without it (the 1-pass first image never pays it),
    and it is traced once, at the start of the first block's last pass, before that pass's own
    eye rays. (Seen failing with the footprint traced in the constructor again: 1 call before
    any pass.) Bit-identity with the constructor-time footprint was checked on ring,
    fail-caustic, cornell-caustics and ppm-mode cornell-diffuse (64x48, 24 passes)."""
    from ppm_cl.render import Renderer
    calls = []
    real = Renderer.centre_footprint
    monkeypatch.setattr(Renderer, "centre_footprint", lambda self: calls.append(self.state.passes) or real(self))
    r = Renderer("scenes/fail-caustic.toml", resolution=(32, 32), photons_per_pass=5000, passes=12, block_passes=4,
                 seed=2)
    assert r.progressive.adapt is not None and calls == []
    r.step(record=False)
    assert calls == []
    for _ in range(11):
        r.step(record=False)
    assert calls == [3]                        # before pass 4, the first block's last
    assert r.progressive.adapt.footprint is not None and np.any(r.state.scale != 1.0)


def test_auto_edge_rays_where_they_apply():
    """edge_rays 'auto' (None, the default) resolves to EDGE_RAYS_AUTO in sppm with an image and to 0
    in ppm mode and without an image; a number or 'auto' in a scene file, the flag's value on the
    command line, a wrong one names the option; a cluster render turns what 'auto' would turn on
    off (RenderOptions.splittable). (Seen failing with ppm mode left out of edge_rays_apply.)"""
    import argparse

    from ppm_cl.constants import EDGE_RAYS_AUTO
    from ppm_cl.options import add_arguments
    assert RenderOptions().edge_rays is None and RenderOptions().resolved().edge_rays == EDGE_RAYS_AUTO
    assert RenderOptions(mode="ppm").resolved().edge_rays == 0
    assert RenderOptions(image=False).resolved().edge_rays == 0
    assert RenderOptions(edge_rays="auto").edge_rays is None and RenderOptions(edge_rays=2).resolved().edge_rays == 2
    with pytest.raises(OptionError, match="edge_rays = 'many': expected a whole number or 'auto'"):
        RenderOptions(edge_rays="many")
    with pytest.raises(OptionError, match="edge_rays = -1: must be >= 0"):
        RenderOptions(edge_rays=-1)
    o = RenderOptions().splittable()
    assert (o.edge_rays, o.adaptive_radius) == (0, False)
    assert RenderOptions(edge_rays=2).splittable().edge_rays == 2            # asked for: the cluster refuses it
    ap = argparse.ArgumentParser()
    add_arguments(ap)
    assert ap.parse_args(["--edge-rays", "auto"]).edge_rays is None and ap.parse_args(["--edge-rays", "0"]).edge_rays == 0
