"""Tests of ppm_cl.progressive: the radius schedules and the running sums, against hand
computations in plain Python/numpy of the formulas of docs/error-framework.md section 2.

Convention (progressive.py's docstring): each photon's flux already carries the 1/N_e,j of its
pass, so L_j = W sum K Phi / R_j^2 + direct, DL_j = W sum dK Phi / R_lap,j^4, and the classic
ppm image tau / (R^2 N_e,total) is tau / (R^2 i) after i passes of equal size."""
from __future__ import annotations

from math import gamma

import numpy as np
import pytest

from ppm_cl.progressive import LUMA, Progressive, ProgressiveState, schedule_factor, with_luminance

P = 50
ALPHA = 2 / 3


def product(j, alpha):
    """R_j^2 / R_1^2 = prod_{k=1}^{j-1} (k + alpha)/(k + 1), as a plain loop."""
    out = 1.0
    for k in range(1, j):
        out *= (k + alpha) / (k + 1)
    return out


@pytest.mark.parametrize("alpha", [0.1, 2 / 3, 0.8, 0.999, 1.0])
def test_schedule_factor(alpha):
    for j in (1, 2, 3, 10, 100, 1000):
        assert schedule_factor(j, alpha) == pytest.approx(product(j, alpha), rel=1e-12)
    assert schedule_factor(1, alpha) == 1.0
    # asymptotics: prod (k + a)/(k + 1) ~ Gamma(2)/Gamma(1 + a) j^(a - 1)
    j = 10**6
    assert schedule_factor(j, alpha) == pytest.approx(j ** (alpha - 1) / gamma(1 + alpha), rel=1e-5)


def synthetic_pass(rng, P=P, zero_frac=0.2):
    """One pass of eye/gather outputs: weight, valid, direct, flux, count, lap; some pixels are
    invalid (weight 0) and some see no photons (count 0, flux 0)."""
    valid = rng.uniform(size=P) > 0.1
    weight = rng.uniform(0.1, 1.0, (P, 3)) * valid[:, None]
    direct = rng.uniform(0, 0.5, (P, 3)) * (rng.uniform(size=(P, 1)) < 0.3)
    count = rng.poisson(20, P).astype(np.float64)
    count[rng.uniform(size=P) < zero_frac] = 0
    flux = rng.uniform(0.5, 1.5, (P, 3)) * count[:, None] * 1e-3
    lap = rng.normal(0, 1.0, (P, 3)) * np.sqrt(count)[:, None] * 1e-3
    return weight.astype(np.float32), valid, direct.astype(np.float32), flux.astype(np.float32), count, lap.astype(np.float32)


def luma(rgb):
    return np.concatenate([rgb, (rgb @ LUMA)[:, None]], axis=1)


def test_with_luminance():
    rgb = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.25, 2]])
    out = with_luminance(rgb)
    np.testing.assert_array_equal(out[:, :3], rgb)
    np.testing.assert_allclose(out[:, 3], [0.2126, 0.7152, 0.0722, 0.5 * 0.2126 + 0.25 * 0.7152 + 2 * 0.0722])


@pytest.mark.parametrize("schedule", ["ppm", "pppm"])
def test_update_against_hand_computation(schedule):
    rng = np.random.default_rng(42)
    r1 = rng.uniform(0.01, 0.04, P)
    rl1 = r1 * 2.0
    alpha_l = 0.8
    st = ProgressiveState.new(r1, rl1)
    prog = Progressive(st, schedule, ALPHA, alpha_l)
    # the hand-kept state, in plain Python floats per pixel
    N = [0.0] * P
    R2 = list(r1)
    tau = [np.zeros(3) for _ in range(P)]
    Ls, DLs, R2s, counts, valids, directs, emitted = [], [], [], [], [], [], 0
    for j in range(1, 13):
        w, valid, direct, flux, count, lap = synthetic_pass(rng)
        Ne = int(rng.integers(1000, 5000))
        r2, rl2 = prog.radii()
        # the radii this pass uses
        for p in range(P):
            want = r1[p] * product(j, ALPHA) if schedule == "pppm" else R2[p]
            assert r2[p] == pytest.approx(want, rel=1e-12)
            assert rl2[p] == pytest.approx(rl1[p] * product(j, alpha_l), rel=1e-12)
        # per-pass estimates by hand
        w64, f64, l64, d64 = (np.asarray(a, np.float64) for a in (w, flux, lap, direct))
        L = luma(w64 * f64 / r2[:, None] + d64)
        DL = luma(w64 * l64 / rl2[:, None] ** 2)
        Ls.append(L), DLs.append(DL), R2s.append(r2.copy()), counts.append(count), valids.append(valid)
        directs.append(d64)
        emitted += Ne
        # the ppm recursion, pixel by pixel
        for p in range(P):
            M = count[p]
            phi = w64[p] * f64[p]
            if N[p] + M > 0:
                Nn = N[p] + ALPHA * M
                R2n = R2[p] * Nn / (N[p] + M)
                tau[p] = (tau[p] + phi) * R2n / R2[p]
                N[p], R2[p] = Nn, R2n
            else:
                tau[p] = tau[p] + phi
        prog.update(w, valid, direct, flux, count, lap, Ne)
        assert st.passes == j and st.emitted == emitted
        if schedule == "ppm":
            np.testing.assert_allclose(st.n_acc, N, rtol=1e-12)
            np.testing.assert_allclose(st.r_sq, R2, rtol=1e-12)
            np.testing.assert_allclose(st.tau, np.array(tau), rtol=1e-12, atol=1e-300)
            rad = luma(np.array(tau) / (np.array(R2)[:, None] * j) + np.mean(directs, axis=0))
            np.testing.assert_allclose(prog.radiance(), rad, rtol=1e-12)
            # the R'^2/R^2 rescaling telescopes: classic PPM is the mean of the per-pass estimates
            # at their own radii, so its bias radius is the mean of the R_j^2 (not the current R)
            np.testing.assert_allclose(prog.radiance(), np.mean(Ls, axis=0), rtol=1e-9)
            np.testing.assert_allclose(prog.bias_radius_sq(), np.mean(R2s, axis=0), rtol=1e-12)
        else:
            np.testing.assert_allclose(st.r_sq, r1 * product(j, ALPHA), rtol=1e-12)
            np.testing.assert_allclose(prog.radiance(), np.mean(Ls, axis=0), rtol=1e-12)
            np.testing.assert_allclose(prog.bias_radius_sq(), np.mean(R2s, axis=0), rtol=1e-12)
        # the running sums equal direct sums over the stored per-pass values
        Ls_, DLs_, R2s_ = np.array(Ls), np.array(DLs), np.array(R2s)
        np.testing.assert_allclose(st.s_l, Ls_.sum(0), rtol=1e-12)
        np.testing.assert_allclose(st.s_ll, (Ls_**2).sum(0), rtol=1e-12)
        np.testing.assert_allclose(st.s_rl, (R2s_[:, :, None] * Ls_).sum(0), rtol=1e-12)
        np.testing.assert_allclose(st.s_r2, R2s_.sum(0), rtol=1e-12)
        np.testing.assert_allclose(st.s_r4, (R2s_**2).sum(0), rtol=1e-12)
        np.testing.assert_allclose(st.s_d, DLs_.sum(0), rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(st.s_dd, (DLs_**2).sum(0), rtol=1e-12)
        Q = R2s_[:, :, None] * DLs_      # q_j = R_j^2 DL_j
        np.testing.assert_allclose(st.s_q, Q.sum(0), rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(st.s_qq, (Q**2).sum(0), rtol=1e-12)
        np.testing.assert_allclose(st.s_lq, (Ls_ * Q).sum(0), rtol=1e-12, atol=1e-300)
        np.testing.assert_array_equal(st.s_count, np.sum(counts, axis=0))
        np.testing.assert_array_equal(st.n_valid, np.sum(valids, axis=0))
        np.testing.assert_allclose(st.direct_sum, np.sum(directs, axis=0), rtol=1e-12)
    # ppm radii only ever shrink, and stay put where no photon ever arrived
    if schedule == "ppm":
        assert np.all(st.r_sq <= r1 * (1 + 1e-15))
        never = np.sum(counts, axis=0) == 0
        np.testing.assert_array_equal(st.r_sq[never], r1[never])


def test_ppm_single_pixel_numbers():
    """One pixel, three passes, numbers worked out on paper (alpha = 1/2, R_1^2 = 1, W = 1)."""
    st = ProgressiveState.new(np.array([1.0]), np.array([1.0]))
    prog = Progressive(st, "ppm", 0.5)
    one = np.ones((1, 3))
    # pass 1: M = 10, Phi = 2: N = 5, R^2 = 5/10 = 0.5, tau = 2 * 0.5 = 1
    prog.update(one, [True], 0 * one, 2 * one, np.array([10.0]), 0 * one, 100)
    assert st.n_acc[0] == 5 and st.r_sq[0] == 0.5 and st.tau[0, 0] == 1.0
    # pass 2: M = 10, Phi = 1: N = 10, R^2 = 0.5 * 10/15 = 1/3, tau = (1 + 1) * (2/3) = 4/3
    prog.update(one, [True], 0 * one, one, np.array([10.0]), 0 * one, 100)
    assert st.n_acc[0] == pytest.approx(10) and st.r_sq[0] == pytest.approx(1 / 3)
    assert st.tau[0, 0] == pytest.approx(4 / 3)
    # pass 3: M = 0: nothing changes but tau += 0
    prog.update(one, [True], 0 * one, 0 * one, np.array([0.0]), 0 * one, 100)
    assert st.r_sq[0] == pytest.approx(1 / 3) and st.tau[0, 0] == pytest.approx(4 / 3)
    # L = tau / (R^2 i) = (4/3) / (1/3 * 3) (the photons' flux carries 1/N_e already)
    assert prog.radiance()[0, 0] == pytest.approx(4 / 3)
    assert st.emitted == 300


def test_pppm_radii_sequence():
    r1 = np.array([0.04, 1.0])
    st = ProgressiveState.new(r1, 3 * r1)
    prog = Progressive(st, "pppm", 0.7, 0.85)
    rng = np.random.default_rng(0)
    for j in range(1, 40):
        r2, rl2 = prog.radii()
        np.testing.assert_allclose(r2, r1 * product(j, 0.7), rtol=1e-12)
        np.testing.assert_allclose(rl2, 3 * r1 * product(j, 0.85), rtol=1e-12)
        w, valid, direct, flux, count, lap = synthetic_pass(rng, P=2, zero_frac=0)
        prog.update(w, valid, direct, flux, count, lap, 1000)
    # the radii do not depend on the data: a second run with other data has the same ones
    st2 = ProgressiveState.new(r1, 3 * r1)
    prog2 = Progressive(st2, "pppm", 0.7, 0.85)
    for j in range(1, 40):
        prog2.update(*synthetic_pass(rng, P=2, zero_frac=0.5), 10)
    np.testing.assert_allclose(st2.s_r2, st.s_r2, rtol=1e-12)


@pytest.mark.parametrize("schedule", ["ppm", "pppm"])
def test_state_round_trip(tmp_path, schedule):
    """arrays() -> npz -> from_arrays() continues exactly as an uninterrupted run."""
    rng = np.random.default_rng(3)
    passes = [synthetic_pass(rng) for _ in range(8)]
    r1 = rng.uniform(0.01, 0.02, P)
    a = Progressive(ProgressiveState.new(r1, 2 * r1), schedule)
    for ps in passes[:4]:
        a.update(*ps, 1234)
    np.savez(tmp_path / "ck.npz", **a.state.arrays())
    with np.load(tmp_path / "ck.npz") as z:
        st = ProgressiveState.from_arrays(dict(z))
    assert isinstance(st.passes, int) and st.passes == 4 and st.emitted == 4 * 1234
    b = Progressive(st, schedule)
    for ps in passes[4:]:
        a.update(*ps, 1234)
        b.update(*ps, 1234)
    for k, v in a.state.arrays().items():
        np.testing.assert_array_equal(getattr(b.state, k), v, err_msg=k)
    np.testing.assert_array_equal(a.radiance(), b.radiance())


def test_from_arrays_copies():
    st = ProgressiveState.new(np.ones(3), np.ones(3))
    d = st.arrays()
    st2 = ProgressiveState.from_arrays(d)
    st2.s_l += 1
    assert np.all(st.s_l == 0)
    assert {"passes", "emitted", "r1_sq", "rl1_sq", "r_sq", "n_acc", "tau", "direct_sum", "s_l", "s_ll",
            "s_rl", "s_r2", "s_r4", "s_d", "s_dd", "s_count", "n_valid"} <= set(d)
    for k, v in d.items():   # every field is saved, and copied on load
        assert k in ("passes", "emitted") or getattr(st2, k) is not v


def test_new_copies_radii():
    r1 = np.ones(4)
    st = ProgressiveState.new(r1, r1)
    prog = Progressive(st, "ppm")
    prog.update(np.ones((4, 3)), np.ones(4, bool), np.zeros((4, 3)), np.ones((4, 3)), np.full(4, 5.0),
                np.zeros((4, 3)), 10)
    assert np.all(r1 == 1) and np.all(st.r1_sq == 1) and np.all(st.r_sq < 1)


def test_validation():
    st = ProgressiveState.new(np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="schedule"):
        Progressive(st, "sppm")
    for a in (0.0, 1.0, -0.1):
        with pytest.raises(ValueError, match="alpha"):
            Progressive(st, "pppm", alpha=a)
    with pytest.raises(ValueError, match="alpha_laplacian"):
        Progressive(st, "pppm", alpha_laplacian=0.0)
    Progressive(st, "pppm", alpha_laplacian=1.0)  # a constant Laplacian radius is allowed


def test_radiance_before_any_pass():
    st = ProgressiveState.new(np.ones(3), np.ones(3))
    for s in ("ppm", "pppm"):
        r = Progressive(st, s).radiance()
        assert r.shape == (3, 4) and np.all(r == 0)


def whole_array_update(p: Progressive, weight, valid, direct, flux, count, lap, n_emitted, lap_k=None):
    """Progressive.update as it was before the blocked form (commit 42fecf9): every term over the
    whole image at once. The blocked update must give the same sums bit for bit."""
    s = p.state
    r2, rl2 = p.radii()
    w = np.asarray(weight, np.float64)
    phi = w * flux

    def per_pass(num, denom, d):
        out = np.empty((len(num), 4))
        np.divide(num, denom[:, None], out=out[:, :3])
        if d is not None:
            out[:, :3] += d
        out[:, 3] = out[:, :3] @ LUMA
        return out
    L = per_pass(phi, r2, direct)
    DL = per_pass(w * lap, rl2 * rl2, None)
    t = np.empty_like(L)
    r2c = r2[:, None]
    s.s_l += L
    s.s_ll += np.multiply(L, L, out=t)
    s.s_rl += np.multiply(L, r2c, out=t)
    s.s_r2 += r2
    s.s_r4 += r2 * r2
    s.s_d += DL
    s.s_dd += np.multiply(DL, DL, out=t)
    q = np.multiply(DL, r2c, out=DL)
    s.s_q += q
    s.s_qq += np.multiply(q, q, out=t)
    s.s_lq += np.multiply(L, q, out=t)
    s.s_wy += w @ LUMA
    s.s_ir2 += 1.0 / r2
    if lap_k is not None:
        wy = w @ LUMA
        a = (phi @ LUMA) / r2 - wy * np.asarray(lap_k, np.float64) / rl2
        b = (r2 - rl2) * DL[:, 3] / r2
        s.s_a += a
        s.s_aa += a * a
        s.s_b += b
        s.s_bb += b * b
        s.s_ab += a * b
    s.s_count += count
    s.n_valid += valid
    s.direct_sum += direct
    e = np.asarray(direct, np.float64) @ LUMA
    s.s_e += e
    s.s_ee += e * e
    if p.schedule == "per-pixel":
        M = np.asarray(count, np.float64)
        n_new = s.n_acc + p.alpha * M
        ratio = np.where(s.n_acc + M > 0, n_new / np.maximum(s.n_acc + M, 1e-300), 1.0)
        s.tau = (s.tau + phi) * ratio[:, None]
        s.r_sq = s.r_sq * ratio
        s.n_acc = n_new
    else:
        s.r_sq = r2
    s.passes += 1
    s.emitted += int(n_emitted)


def float32_pass(rng, P):
    """What the kernels return: float32 weights, direct terms, fluxes, counts, Laplacians (signed)."""
    f32 = np.float32
    w = (rng.random((P, 3)) * (rng.random((P, 1)) > 0.1)).astype(f32)
    direct = (rng.random((P, 3)) * (rng.random((P, 1)) > 0.8)).astype(f32)
    flux = (rng.random((P, 3)) * 10 * (rng.random((P, 1)) > 0.2)).astype(f32)
    lap = (rng.standard_normal((P, 3)) * 5).astype(f32)
    return w, w[:, 0] > 0, direct, flux, rng.integers(0, 50, P).astype(f32), lap, rng.random(P).astype(f32)


@pytest.mark.parametrize("schedule", ["global", "per-pixel"])
@pytest.mark.parametrize("two_radius", [False, True])
@pytest.mark.parametrize("threads", [1, 2, 3])
def test_blocked_update_equals_the_whole_array_update(schedule, two_radius, threads, monkeypatch):
    """The blocked update (UPDATE_ROWS pixels at a time) is the same, bit for bit, as the whole-array
    one for any image size: 1 pixel, a block and a row over (whose last block would be a single
    row, which numpy's matmul sums as a dot product with another rounding, so it joins the block
    before), several blocks, and sizes that are not multiples of anything; and with the blocks split
    over 1, 2 or 3 threads (UPDATE_THREADS; sizes of 4 to 9 blocks split). Fails if two threads
    share a buffer or a row, a split drops or repeats a block, or a helper thread outlives the update."""
    from ppm_cl import progressive
    from ppm_cl.progressive import UPDATE_ROWS, block_bounds, split_blocks
    monkeypatch.setattr(progressive, "UPDATE_THREADS", threads)
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, UPDATE_ROWS - 1, UPDATE_ROWS, UPDATE_ROWS + 1, 2 * UPDATE_ROWS + 1, 3 * UPDATE_ROWS + 2,
              4 * UPDATE_ROWS + 3, 9 * UPDATE_ROWS + 1, int(rng.integers(10_000, 40_000))):
        blocks = block_bounds(n, UPDATE_ROWS)
        runs = split_blocks(blocks, threads)
        assert [x for run in runs for x in run] == blocks
        assert len(runs) == (threads if len(blocks) >= 2 * threads else 1)
        r1 = rng.random(n) * 1e-2 + 1e-4
        a = Progressive(ProgressiveState.new(r1, 9 * r1), schedule)
        b = Progressive(ProgressiveState.new(r1, 9 * r1), schedule)
        for _ in range(3):
            w, valid, direct, flux, count, lap, lap_k = float32_pass(rng, n)
            k = lap_k if two_radius else None
            whole_array_update(a, w, valid, direct, flux, count, lap, 1000, lap_k=k)
            b.update(w, valid, direct, flux, count, lap, 1000, lap_k=k)
        for name, x in a.state.arrays().items():
            y = getattr(b.state, name)
            assert (np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y), (n, name)
        bounds = block_bounds(n, UPDATE_ROWS)
        assert bounds[0][0] == 0 and bounds[-1][1] == n and all(q[0] == p[1] for p, q in zip(bounds, bounds[1:]))
        assert n == 1 or all(hi - lo >= 2 for lo, hi in bounds)
    # the update's helper threads end with it: a live one would send cli.exit_now to the slow exit
    import threading
    assert not [t.name for t in threading.enumerate() if t.name.startswith("ppm-cl-update")]


def test_update_without_a_laplacian_leaves_its_sums_as_a_zero_one_would():
    """estimate_error = false: the renderer passes no Laplacian (lap=None) and the update skips its
    five sums; the state is the same as with a Laplacian of zeros (what the gather returns then)."""
    rng = np.random.default_rng(3)
    n = 5000
    r1 = np.full(n, 1e-3)
    a = Progressive(ProgressiveState.new(r1, 9 * r1))
    b = Progressive(ProgressiveState.new(r1, 9 * r1))
    for _ in range(3):
        w, valid, direct, flux, count, lap, _ = float32_pass(rng, n)
        a.update(w, valid, direct, flux, count, np.zeros_like(lap), 1000)
        b.update(w, valid, direct, flux, count, None, 1000)
    for name, x in a.state.arrays().items():
        assert (np.array_equal(x, getattr(b.state, name)) if isinstance(x, np.ndarray)
                else x == getattr(b.state, name)), name
    with pytest.raises(ValueError, match="needs the Laplacian"):
        b.update(w, valid, direct, flux, count, None, 1000, lap_k=np.zeros(n))
