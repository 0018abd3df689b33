"""Guided emission (ppm_cl/guided.py): the learnt light selection keeps every pass unbiased.

* The selection probabilities respect the floor and sum to 1; the row tables give each row of a
  light its power share within the light and the weight P_g / Q_g.
* Unbiased: two point lights over the point-plane square, the selection deliberately skewed
  against power (Q = 0.1 / 0.9 for power shares 5/7 / 2/7); the mean over 24 passes of an 8 x 8
  region nearer the first light agrees with an unguided render's (same radii, so the same
  density-estimation bias: their difference is noise only) within 4 standard errors of the
  difference (both from the spread of the per-pass region means; passes are independent: 4, not
  2 or 3, so that the seeded test is not a coin flip against rounding changes), and with the
  closed form within 3 % + 4 standard errors (3 %: the density estimation's bias at R = 0.1; it
  measured -0.8 %). Seen to fail: without the 1/pdf weight (in the tables or in the kernel) the
  region's mean is 0.14 x light 1's + 3.15 x light 2's, 0.73 against 1.52: z = -70. (A region
  symmetric about the two lights would not see it: there the lights' parts are in proportion to
  their powers, and any Q gives the same mean.)
* Deterministic: the same seed gives bit-identical images and Q, and a resumed checkpoint
  continues bit-identically (the learnt state is saved).

Direction bins (``guided_bins``):

* The tables: the joint distribution keeps the floor f P_g / B in every cell and sums to 1; each
  cell's weight is (1/B) over the probability its float32 CDF gives, so sum p w = 1 per light.
  Seen to fail: without the floor in ``joint``, and with the weight missing its 1/B. The option
  checks: guided_bins outside 1..16, or without guided_emission, is refused naming it (seen to
  fail with the second check removed).
* The warp (kernel level, tests/cl/sampling_test.cl ``t_warp_cells``): 400 000 seeded draws through a
  skewed 4 x 4 CDF (cell probabilities 1..16 / 136); the returned cell is the warped pair's cell, and
  a chi-square over 8 x 8 sub-cells (each cell's probability split evenly over its 4: cell choice and
  in-cell uniformity at once; every expected count >= 700) has p > 1e-4 (for a correct warp a
  failure has probability 1e-4). The mean weight (1/B)/p_b is 1 within 5 standard errors. Seen to
  fail: swapping the cell's column and row in warp_cells, or dropping its "/ n" (the returned cell
  is not the warped pair's), and picking the cell uniformly instead of by the CDF (chi-square p = 0;
  the skewed-cells tests below fail then too, z = 21 and 12).
* Unbiased: one point light (and, separately, one area light: the warp acts on its direction's
  uniforms after its position's) over the point-plane square with the cells deliberately skewed
  (p_b proportional to b + 1, every cell weighed (1/16)/p_b): the mean over 24 passes of an 8 x 8
  region agrees with an unguided render's within 4 standard errors of the difference, and the
  point light's with the closed form within 3 % + 4 standard errors (the same rule as the light
  shares' test above). Seen to fail: without the kernel's ``flux *= bin_weight[...]`` the skew
  puts 1.47x the photons downward: z = 21 (point light), 9 (area light); with bin_tables' weight
  missing its 1/B, z = 138 and 125.
* Deterministic with bins: the doorway (two lights, 2 x 16 cells) twice gives bit-identical images,
  Q and q_gb, and a checkpoint mid-block resumes bit-identically. Seen to fail: with q_gb left out
  of ``GuidedEmission.arrays`` (the checkpoint) the resumed image differs.
* Learns the obvious: one point light over the square and nothing else, the camera looking down:
  every cell whose directions point up (u2 < 1/2: sin(phi) > 0, away from the floor) sends its
  photons nowhere, so keeps exactly the floor f / B; the downward cells share the rest, and those
  nearest straight down (the square the camera sees) get more than the grazing ones (1.2x; it
  measured 1.31x, in sqrt of the second moments). Seen to fail:
  with the learning's cell tag dropped (every photon in cell 0: ``(int)f.w`` replaced by 0 in
  guided_bin_planes) cell 0 gets everything and the up cells' test fails.

The cost-aware rule (``guided_cost``: sqrt(M / c), c = 1 + kappa stored / emitted):

* The rule: two lights of equal power and equal M with costs 1 and 4 get shares above the floor in
  ratio 2 : 1 (and two of one light's 2 x 2 cells likewise, the M = 0 cells exactly at the floor);
  equal costs give the old rule (bit-identical with c = 1); a cost of 0, nan or inf counts as 1;
  costs() is 1 + kappa stored / emitted, 1 where nothing was emitted and everywhere without the
  switch; learn() adds the stored counts and N pi_gb. The option is refused without guided_emission.
  Seen to fail: with the rule's ``m / c`` replaced by ``m`` (the old rule) the ratio is 1 and the
  learnt-cells test below finds the old q.
* The device counts: one point light over the square, camera down (as above): the up cells store
  nothing (s = 0 exactly, c = 1), the down ones 0.3-0.7 per photon emitted, most straight down; the
  counts add up to the learning passes' stored photons; the learnt q differs from the old rule's;
  same seed and a checkpoint mid-block (which carries the cost sums) bit-identical. Seen to fail:
  with ``guided_cell_counts`` dropping the cell (every photon counted in its light's cell 0) the
  up cells' s is not 0.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import PHOTON_DIRECT, TOP_VIEW_FLOOR, write_scene
from ppm_cl import checkpoint
from ppm_cl.guided import GuidedEmission
from ppm_cl.options import OptionError
from ppm_cl.render import Renderer
from ppm_cl.scene.format import load_scene
from ppm_cl.validation.closed_form import point_plane_radiance

TWO_LIGHTS = """
name = "two-point-plane"
""" + TOP_VIEW_FLOOR + """
[[lights]]
type = "point"
position = [-0.5, 1.0, 0.0]
intensity = [10.0, 10.0, 10.0]
[[lights]]
type = "point"
position = [0.5, 1.0, 0.0]
intensity = [4.0, 4.0, 4.0]
"""

AREA_AND_POINT = TWO_LIGHTS.replace("""[[lights]]
type = "point"
position = [0.5, 1.0, 0.0]""", """[[lights]]
type = "area"
corner = [0.25, 1.0, -0.25]
u = [0.5, 0.0, 0.0]
v = [0.0, 0.0, 0.5]
radiance = [6.0, 6.0, 6.0]
[[lights]]
type = "point"
position = [0.5, 1.0, 0.0]""")


ONE_LIGHT = TWO_LIGHTS.split("[[lights]]")[0] + """[[lights]]
type = "point"
position = [0.0, 1.0, 0.0]
intensity = [10.0, 10.0, 10.0]
"""

ONE_AREA = TWO_LIGHTS.split("[[lights]]")[0] + """[[lights]]
type = "area"
corner = [-0.25, 1.0, -0.25]
u = [0.5, 0.0, 0.0]
v = [0.0, 0.0, 0.5]
radiance = [6.0, 6.0, 6.0]
"""


@pytest.fixture(scope="module")
def two_lights(tmp_path_factory):
    return write_scene(tmp_path_factory.mktemp("guided"), "two-point-plane", TWO_LIGHTS)


def test_probabilities_keep_the_floor_and_sum_to_one(tmp_path):
    scene = load_scene(write_scene(tmp_path, "area-and-point", AREA_AND_POINT))
    g = GuidedEmission(scene, floor=0.25, block_passes=4)
    assert g.n_groups == 3 and list(g.row_group) == [0, 1, 1, 2]          # the quad light is two rows
    assert np.isclose(g.share.sum(), 1.0)
    for m in ([0.0, 0.0, 1.0], [1e12, 0.0, 1e-12], [1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [np.inf, 1.0, 1.0]):
        q = g.probabilities(np.array(m))
        assert np.isclose(q.sum(), 1.0, rtol=0, atol=1e-12), m
        assert (q >= 0.25 * g.share - 1e-15).all(), (m, q, g.share)
        cdf, w = g.tables(q)
        rows = np.diff(np.concatenate([[0.0], cdf.astype(np.float64)]))
        # each row: its light's probability times its power share within the light; weight P_g / Q_g
        expect = q[g.row_group] * g.row_share / g.share[g.row_group]
        assert np.allclose(rows, expect, rtol=1e-5, atol=1e-7) and cdf[-1] == 1.0
        assert np.allclose(w, g.share[g.row_group] / q[g.row_group], rtol=1e-6)
        assert w.max() <= 1.0 / 0.25 * (1 + 1e-6) and np.allclose((rows * w).sum(), 1.0, rtol=1e-5)
    # nothing learnt: by power; one light learnt useless: it keeps exactly the floor of its share
    assert np.allclose(g.probabilities(np.zeros(3)), g.share)
    q = g.probabilities(np.array([1.0, 1.0, 0.0]))
    assert np.isclose(q[2], 0.25 * g.share[2])


def _region_means(scene, passes: int, skew=None, **kw):
    """Per-pass mean luminance over 8 x 8 pixels nearer one light, the render and its hit positions."""
    r = Renderer(scene, photons_per_pass=40000, seed=11, radius=0.1, passes=passes, **kw)
    if callable(skew):
        skew(r)
    elif skew is not None:
        r.guided.q = np.asarray(skew, float)
        r.group.set_emission(*r.guided.tables())
    sel = np.zeros((32, 32), bool)
    sel[12:20, 4:12] = True              # off-centre: the lights contribute unlike their powers
    sel = sel.ravel()
    out, prev = [], np.zeros(sel.sum())
    for _ in range(passes):
        r.run_pass()
        s = r.state.s_l[sel, 3].copy()
        out.append((s - prev).mean())
        prev = s
    return np.array(out), r, sel


def test_skewed_selection_keeps_every_pass_unbiased(two_lights):
    passes = 24
    # block_passes > passes: the skewed Q is never relearnt
    g, rg, sel = _region_means(two_lights, passes, skew=[0.1, 0.9], guided_emission=True, block_passes=1000)
    assert np.allclose(rg.guided.q, [0.1, 0.9])
    u, _, _ = _region_means(two_lights, passes)
    se = np.sqrt(g.var(ddof=1) / passes + u.var(ddof=1) / passes)
    z = (g.mean() - u.mean()) / se
    assert abs(z) < 4.0, (g.mean(), u.mean(), se)
    # against the closed form at the pixel-centre hitpoints (both lights, albedo 0.5, h = 1)
    from ppm_cl.validation.closed_form import camera_rays, trace_camera
    o, d = camera_rays(rg.scene, 32, 32, centre=True)
    x = trace_camera(rg.scene, o.reshape(-1, 3), d.reshape(-1, 3)).pos[sel]
    ref = sum(point_plane_radiance(np.hypot(x[:, 0] - px, x[:, 2]), intensity=i)
              for px, i in ((-0.5, 10.0), (0.5, 4.0))).mean()
    assert abs(g.mean() - ref) < 0.03 * ref + 4.0 * g.std(ddof=1) / np.sqrt(passes), (g.mean(), ref)
    assert np.isfinite(rg.image()).all()


def two_doorway_renders(**kw):
    """Two 6-pass renders of doorway with the same options (guided, blocks of 2 passes): (a, b)."""
    kw = dict(resolution=(32, 24), photons_per_pass=8000, seed=4, guided_emission=True, block_passes=2, **kw)
    runs = []
    for _ in range(2):
        r = Renderer("scenes/doorway.toml", passes=6, **kw)
        for _ in range(6):
            r.step()
        runs.append(r)
    return runs


def test_same_seed_bit_identical_and_resume(tmp_path):
    kw = dict(resolution=(32, 24), photons_per_pass=8000, seed=4, guided_emission=True, block_passes=2)
    a, b = two_doorway_renders()
    assert np.array_equal(a.image(), b.image()) and np.array_equal(a.guided.q, b.guided.q)
    g = a.guided
    assert g.n_learn == 3 and g.q[0] > g.share[0]          # learnt: the seen room's light gains
    assert (g.q >= g.floor * g.share - 1e-12).all() and np.isclose(g.q.sum(), 1.0)
    # a checkpoint after pass 3 (mid-block) continues bit-identically, the learnt state with it
    r = Renderer("scenes/doorway.toml", passes=6, **kw)
    for _ in range(3):
        r.step()
    path = checkpoint.save(r, tmp_path / "g.ckpt.npz")
    r2 = checkpoint.load(path)
    for _ in range(3):
        r2.step()
    assert np.array_equal(r2.image(), a.image()) and np.array_equal(r2.guided.q, a.guided.q)


def test_refused_where_it_cannot_learn():
    with pytest.raises(OptionError, match="guided_emission"):
        Renderer("scenes/sensor-point.toml", guided_emission=True, image=False)
    from ppm_cl.cluster import refuse_unsplittable
    from ppm_cl.options import RenderOptions
    with pytest.raises(OptionError, match="guided_emission"):
        refuse_unsplittable(RenderOptions(guided_emission=True))


# --- direction bins (guided_bins) ------------------------------------------------------------------
def test_bin_tables_keep_the_floor_and_the_weights(tmp_path):
    scene = load_scene(write_scene(tmp_path, "area-and-point", AREA_AND_POINT))
    g = GuidedEmission(scene, floor=0.25, block_passes=4, bins=4)
    B = 16
    assert g.m_sum.shape == (3, B) and np.allclose(g.q_bins, 1.0 / B)
    rng = np.random.default_rng(3)
    for m in (rng.exponential(size=(3, B)), np.zeros((3, B)), np.eye(3, B) * 1e9, np.full((3, B), np.inf)):
        pi = g.joint(m)
        assert np.isclose(pi.sum(), 1.0, rtol=0, atol=1e-12)
        assert (pi >= 0.25 * g.share[:, None] / B * (1 - 1e-12)).all()
        g.set_joint(pi)
        assert np.allclose(g.q * g.q_bins.T, pi.T) and np.allclose(g.q_bins.sum(axis=1), 1.0)
        cdf, w = g.bin_tables()
        cdf = cdf.reshape(3, B).astype(np.float64)
        p = np.diff(np.concatenate([np.zeros((3, 1)), cdf], axis=1), axis=1)
        assert (cdf[:, -1] == 1.0).all() and np.allclose(p, g.q_bins, atol=1e-6)
        assert np.allclose((p * w.reshape(3, B)).sum(axis=1), 1.0, rtol=1e-6)
        # the photon weight P_g / (B pi_gb) never exceeds 1 / floor
        assert (g.share[:, None] / (B * pi) <= 1.0 / 0.25 * (1 + 1e-9)).all()
    assert np.allclose(g.joint(np.zeros((3, B))), g.share[:, None] / B)
    with pytest.raises(ValueError, match="shape"):
        GuidedEmission(scene, 0.25, 4, state={"m_sum": np.zeros(3), "n_learn": 0, "q": g.share}, bins=4)


def test_guided_bins_option_checks():
    from ppm_cl.options import RenderOptions
    with pytest.raises(OptionError, match="guided_bins = 4"):
        RenderOptions(guided_bins=4)                          # without guided_emission
    for bad in (0, 17):
        with pytest.raises(OptionError, match=f"guided_bins = {bad}"):
            RenderOptions(guided_emission=True, guided_bins=bad)
    assert RenderOptions(guided_emission=True, guided_bins=8).guided_bins == 8


def test_warp_follows_the_cell_distribution(device):
    from scipy import stats
    from test_sampling import F, SEED
    n, N = 4, 400_000
    q = np.arange(1, n * n + 1, dtype=np.float64)
    cdf = (np.cumsum(q) / q.sum()).astype(np.float32)
    cdf[-1] = 1.0
    p = np.diff(np.concatenate([[0.0], cdf.astype(np.float64)]))
    k = device.kernel(F, "t_warp_cells")
    buf = device.empty(16 * N)
    device.launch(k, N, np.uint32(SEED), np.uint32(0), np.int32(n), device.to_device(cdf), buf)
    out = device.read(buf, (N, 4), np.float32).astype(np.float64)
    u1, u2, b = out[:, 0], out[:, 1], out[:, 2].astype(int)
    assert (u1 >= 0).all() and (u1 < 1).all() and (u2 >= 0).all() and (u2 < 1).all()
    assert np.array_equal(b, np.floor(u2 * n).astype(int) * n + np.floor(u1 * n).astype(int))
    # 8 x 8 sub-cells: each cell's probability split evenly over its 2 x 2
    sub = np.floor(u2 * 2 * n).astype(int) * 2 * n + np.floor(u1 * 2 * n).astype(int)
    counts = np.bincount(sub, minlength=4 * n * n)
    iy, ix = np.divmod(np.arange(4 * n * n), 2 * n)
    expect = p[(iy // 2) * n + ix // 2] / 4 * N
    assert expect.min() > 700
    res = stats.chisquare(counts, expect)
    assert res.pvalue > 1e-4, (res.statistic, res.pvalue)
    w = (1.0 / (n * n)) / p[b]
    assert abs(w.mean() - 1.0) < 5 * w.std() / np.sqrt(N), w.mean()


SKEW = np.arange(1, 17, dtype=np.float64) / np.arange(1, 17).sum()       # p_b ~ b + 1 over 4 x 4 cells


@pytest.mark.parametrize("body", [ONE_LIGHT, ONE_AREA], ids=["point", "area"])
def test_skewed_cells_keep_every_pass_unbiased(tmp_path, body):
    scene = write_scene(tmp_path, "one-light", body)
    passes = 24

    def skewed(r):
        r.guided.set_joint(SKEW[None, :])
        r.group.set_emission(*r.guided.tables())
        r.group.set_bins(*r.guided.bin_tables())
    g, rg, sel = _region_means(scene, passes, skew=skewed, guided_emission=True, guided_bins=4, block_passes=1000)
    assert np.allclose(rg.guided.q_bins, SKEW[None, :]) and rg.guided.n_learn == 0
    u, _, _ = _region_means(scene, passes)
    se = np.sqrt(g.var(ddof=1) / passes + u.var(ddof=1) / passes)
    assert abs(g.mean() - u.mean()) < 4.0 * se, (g.mean(), u.mean(), se)
    if body is ONE_LIGHT:
        from ppm_cl.validation.closed_form import camera_rays, trace_camera
        o, d = camera_rays(rg.scene, 32, 32, centre=True)
        x = trace_camera(rg.scene, o.reshape(-1, 3), d.reshape(-1, 3)).pos[sel]
        ref = point_plane_radiance(np.hypot(x[:, 0], x[:, 2]), intensity=10.0).mean()
        assert abs(g.mean() - ref) < 0.03 * ref + 4.0 * g.std(ddof=1) / np.sqrt(passes), (g.mean(), ref)


def test_bins_deterministic_and_resume(tmp_path):
    kw = dict(resolution=(32, 24), photons_per_pass=8000, seed=4, guided_emission=True, guided_bins=4, block_passes=2)
    a, b = two_doorway_renders(guided_bins=4)
    assert np.array_equal(a.image(), b.image()) and np.array_equal(a.guided.q, b.guided.q)
    assert np.array_equal(a.guided.q_bins, b.guided.q_bins) and np.array_equal(a.guided.m_sum, b.guided.m_sum)
    assert a.guided.n_learn == 3 and not np.allclose(a.guided.q_bins, 1.0 / 16)      # learnt
    r = Renderer("scenes/doorway.toml", passes=6, **kw)
    for _ in range(3):
        r.step()
    path = checkpoint.save(r, tmp_path / "b.ckpt.npz")
    r2 = checkpoint.load(path)
    assert r2.guided.bins == 4
    for _ in range(3):
        r2.step()
    assert np.array_equal(r2.image(), a.image()) and np.array_equal(r2.guided.q_bins, a.guided.q_bins)


def test_bins_learn_the_cells_that_light_what_is_seen(tmp_path):
    # the photons carry the direct light here (PHOTON_DIRECT): with shadow rays this scene stores no
    # photon (nothing bounces onto what is seen) and there is nothing to learn
    scene = write_scene(tmp_path, "one-light", ONE_LIGHT)
    r = Renderer(scene, passes=8, photons_per_pass=20000, seed=5, radius=0.1, guided_emission=True, guided_bins=4,
                 block_passes=2, **PHOTON_DIRECT)
    for _ in range(8):
        r.step()
    g = r.guided
    assert g.n_groups == 1 and g.n_learn == 4 and np.isclose(g.q[0], 1.0)
    q = g.q_bins.reshape(4, 4)          # [row by (u2: phi), column bx (u1: z)]
    up, down = q[:2], q[2:]             # u2 < 1/2: sin(phi) > 0, the direction's y > 0: away from the floor
    assert np.allclose(up, g.floor / 16, rtol=1e-9, atol=0), up
    assert np.isclose(down.sum(), 1.0 - g.floor / 2)
    assert down[:, 1:3].mean() > 1.2 * down[:, [0, 3]].mean(), down     # |z| < 1/2: towards the square seen


# --- the cost-aware rule (guided_cost) -----------------------------------------------------------
def test_cost_aware_rule(tmp_path):
    # two cells (one light, bins = ... here the light shares: two lights of equal power) with the same
    # second moment and costs 1 and 4: above the floor their shares are in ratio sqrt(4) = 2 : 1
    scene = load_scene(write_scene(tmp_path, "equal-lights", TWO_LIGHTS.replace("[4.0, 4.0, 4.0]", "[10.0, 10.0, 10.0]")))
    f = 0.25
    g = GuidedEmission(scene, floor=f, block_passes=4, cost=True)
    assert np.allclose(g.share, 0.5)
    q = g.probabilities(np.array([1.0, 1.0]), np.array([1.0, 4.0]))
    above = q - f * g.share
    assert np.isclose(above[0] / above[1], 2.0, rtol=1e-12) and np.isclose(q.sum(), 1.0)
    assert np.allclose(q, [f / 2 + (1 - f) * 2 / 3, f / 2 + (1 - f) / 3])
    # equal costs: the old rule (costs 1, nothing stored anywhere: bit-identical); no cost
    # information (0, nan, inf): as cost 1
    old = GuidedEmission(scene, f, 4).probabilities(np.array([1.0, 3.0]))
    assert np.allclose(g.probabilities(np.array([1.0, 3.0]), np.array([2.0, 2.0])), old, rtol=1e-12, atol=0)
    assert np.array_equal(g.probabilities(np.array([1.0, 3.0]), np.array([1.0, 1.0])), old)
    for c in ([0.0, 1.0], [np.nan, 1.0], [np.inf, 1.0]):
        assert np.allclose(g.probabilities(np.array([1.0, 1.0]), np.array(c)), 0.5), c
    # costs() from the counts: 1 + kappa stored / emitted; nothing emitted there: 1; without cost: 1
    c = g.costs(np.array([30.0, 5.0]), np.array([10.0, 0.0]))
    assert np.allclose(c, [1.0 + g.kappa * 3.0, 1.0])
    assert np.array_equal(GuidedEmission(scene, f, 4).costs(np.array([30.0, 5.0]), np.array([10.0, 10.0])), [1.0, 1.0])
    # without cost the costs given are ignored (the old rule)
    assert np.allclose(GuidedEmission(scene, f, 4).probabilities(np.array([1.0, 1.0]), np.array([1.0, 4.0])), 0.5)
    # the joint rule with bins: two cells of one light, equal M, costs 1 and 4, the rest M = 0 (the floor)
    gb = GuidedEmission(load_scene(write_scene(tmp_path, "one-light", ONE_LIGHT)), f, 4, bins=2, cost=True)
    m, cc = np.zeros((1, 4)), np.ones((1, 4))
    m[0, :2], cc[0, :2] = 1.0, [1.0, 4.0]
    above = gb.joint(m, cc)[0] - f / 4
    assert np.isclose(above[0] / above[1], 2.0, rtol=1e-12) and np.allclose(above[2:], 0.0, atol=1e-15)
    # learn(): the stored counts over the expected emitted N pi_gb, summed over learning passes
    gb.learn(np.zeros((1, 4)), stored=np.array([0, 2000, 4000, 8000]), n_photons=8000)
    assert np.allclose(gb.emitted_sum, 2000.0) and np.allclose(gb.costs(), 1.0 + gb.kappa * np.array([0, 1, 2, 4]))


def test_guided_cost_option_checks():
    from ppm_cl.options import RenderOptions
    with pytest.raises(OptionError, match="guided_cost = true"):
        RenderOptions(guided_cost=True)                       # without guided_emission
    assert RenderOptions(guided_emission=True, guided_cost=True).guided_cost


def test_cost_counts_the_stored_photons_per_cell(tmp_path):
    # one point light over the square, camera looking down (as the learning test above): the up cells
    # store nothing (cost exactly 1), the down ones about a photon per photon emitted; the device's
    # counts add up to the pass's stored photons; the learnt pi with the cost differs from the old rule
    scene = write_scene(tmp_path, "one-light", ONE_LIGHT)
    kw = dict(passes=4, photons_per_pass=20000, seed=5, radius=0.1, guided_emission=True, guided_bins=4,
              block_passes=2, **PHOTON_DIRECT)
    r = Renderer(scene, guided_cost=True, **kw)
    stored = []
    for _ in range(4):
        s0 = r.group.kernels[0].times.stored
        r.step()
        stored.append(r.group.kernels[0].times.stored - s0)
    g = r.guided
    assert g.cost and g.n_learn == 2
    assert g.stored_sum.sum() == stored[1] + stored[3]             # passes 1 and 3 learnt
    assert np.isclose(g.emitted_sum.sum(), 2 * 20000)
    s = (g.stored_sum / g.emitted_sum).reshape(4, 4)
    assert (s[:2] == 0).all() and (s[2:] > 0.3).all(), s             # up cells: nothing stored
    assert s[2:, 1:3].min() > s[2:, [0, 3]].max(), s                 # straight down: the square, all of it
    assert np.allclose(g.costs().reshape(4, 4)[:2], 1.0)
    old = Renderer(scene, **kw)
    for _ in range(4):
        old.step()
    assert not np.allclose(old.guided.q_bins, g.q_bins)
    # deterministic, and a checkpoint carries the cost sums
    r2 = Renderer(scene, guided_cost=True, **{**kw, "passes": 4})
    for _ in range(3):
        r2.step()
    r3 = checkpoint.load(checkpoint.save(r2, tmp_path / "c.ckpt.npz"))
    assert r3.guided.cost and np.array_equal(r3.guided.stored_sum, r2.guided.stored_sum)
    r3.step()
    assert np.array_equal(r3.image(), r.image()) and np.array_equal(r3.guided.q_bins, g.q_bins)
