"""Memory: the photon pool and the grids hold only what a pass stores, grow (never drop photons) when
a pass needs more, and stay within the stated device memory; the host's in-place arithmetic and
copy-free outputs give the same bits as the plain formulas (docs/performance.md, "Memory")."""
from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ppm_cl import constants
from ppm_cl.render import Renderer

ROOT = Path(__file__).resolve().parent.parent
SMALLPPM = ROOT / "scenes" / "smallppm.toml"


def _render(monkeypatch, per_path, scene=SMALLPPM, passes=3, grid_cap=None, **kw):
    """A few passes with the photon pool starting at ``per_path`` entries per path (and, with
    ``grid_cap``, both grids starting at that many photons); the radius given, so no pilot pass."""
    monkeypatch.setattr(constants, "POOL_INITIAL_PER_PATH", per_path)
    kw = {"resolution": (48, 36), "photons_per_pass": 20_000, "seed": 11, "radius": 4.0, **kw}
    r = Renderer(scene, passes=passes, **kw)
    k = r.pass_kernels
    if grid_cap is not None:
        k.grid._alloc(grid_cap)
        k.lgrid._alloc(grid_cap)
    for _ in range(passes):
        r.step()
    return r, r.estimate()


def test_pool_overflow_grows_and_keeps_every_photon(monkeypatch):
    """A pool far too small for the first pass (0.3 entries per path, smallppm stores 2.9 per path):
    the pass is traced again into a pool grown to CAPACITY_MARGIN times what it needed, once, and
    the render is bit for bit the one with a pool that never overflows (12 entries per path: every
    slot a path may use). A pass that dropped the photons that did not fit, or kept the first,
    incomplete trace, would differ."""
    small, est_s = _render(monkeypatch, 0.3)
    big, est_b = _render(monkeypatch, 12)
    ks, kb = small.pass_kernels, big.pass_kernels
    assert ks.times.retraced == 1 and kb.times.retraced == 0
    assert ks.pool_region > constants.pool_region(0.3 * 20_000)      # it grew, once, and then sufficed
    assert ks.times.stored == kb.times.stored > 0
    stored = ks.read_photons()                                       # every stored photon is in the pool
    assert len(stored["k"]) == ks.grid.n and len(np.unique(stored["entry"])) == len(stored["entry"])
    for name in ("radiance", "bound", "laplacian", "noise"):
        assert np.array_equal(getattr(est_s, name), getattr(est_b, name), equal_nan=True), name
    assert np.array_equal(small.state.s_count, big.state.s_count)


def test_grid_growth_before_the_scatter_keeps_every_photon(monkeypatch):
    """Grids that start with room for 64 photons grow in their first build, before the sort writes
    anything (the first scan's count is read first), and then hold every photon: the same grid
    contents and the same image as grids sized for the pool."""
    tiny, est_t = _render(monkeypatch, 4, passes=2, grid_cap=64)
    norm, est_n = _render(monkeypatch, 4, passes=2)
    kt, kn = tiny.pass_kernels, norm.pass_kernels
    for a, b in ((kt.grid.read(), kn.grid.read()), (kt.lgrid.read(), kn.lgrid.read())):
        for name in a:
            assert np.array_equal(a[name], b[name]), name
    assert np.array_equal(est_t.radiance, est_n.radiance) and np.array_equal(est_t.bound, est_n.bound, equal_nan=True)
    assert kt.grid.grown == 1 and kt.lgrid.grown == 1 and kn.grid.grown == 0 and kn.lgrid.grown == 0
    assert kt.grid.capacity >= kt.grid.n > 64 and kt.lgrid.capacity >= kt.lgrid.n > 64


def test_device_bytes_at_one_million_photons():
    """smallppm at 512x384 and 1M photons per pass: the device buffers (PassKernels.device_bytes)
    stay under 0.5 GiB (1339 MiB with 12 fixed slots per path) and do not change from pass to pass;
    at 200k under 160 MiB (285 MiB before the photon pool; 109 MiB before the image's device sums,
    which hold 47 floats a pixel, 37 MiB here, to spare the host ~30 ms a pass: ppm_cl/device_sums.py)."""
    for n, limit in ((1_000_000, 512 << 20), (200_000, 160 << 20)):
        r = Renderer(SMALLPPM, resolution=(512, 384), photons_per_pass=n, radius=1.0, passes=2)
        k = r.pass_kernels
        r.step()
        first = k.device_bytes
        r.step()
        assert k.times.retraced == 0 and k.grid.grown == 0
        assert k.device_bytes == first, (n, first, k.device_bytes)
        assert first < limit, (n, first / 2**20)
        assert sum(k.buffer_bytes().values()) == first          # buffer_bytes lists every buffer
        del r, k


def test_estimate_in_place_is_the_formula(monkeypatch):
    """estimate() computes in place; each operation is the formula's, in its order, so its arrays
    equal the plain expressions (below, as estimate.py's docstring writes them) bit for bit, for
    both kinds of samples."""
    from ppm_cl import lazy
    from ppm_cl.estimate import estimate
    from ppm_cl.progressive import Progressive, ProgressiveState
    rng = np.random.default_rng(5)
    P, i, k2, conf = 500, 7, 0.37, 0.9
    st = ProgressiveState.new(rng.uniform(0.5, 2, P), rng.uniform(2, 5, P))
    st.passes = i
    for name in ("s_l", "s_ll", "s_rl", "s_d", "s_dd", "s_q", "s_qq", "s_lq"):
        setattr(st, name, rng.normal(size=(P, 4)) * rng.uniform(0.1, 10))
    for name in ("s_r2", "s_r4", "s_wy", "s_count", "n_valid", "s_a", "s_aa", "s_b", "s_bb", "s_ab"):
        setattr(st, name, np.abs(rng.normal(size=P)) * 3)
    st.s_count[:20] = 0
    prog = Progressive(st)
    for samples in ("paired", "pooled"):
        e = estimate(prog, k2, conf, samples, photon_bound=0.5)
        s, h, L = st, 0.5 * k2, prog.radiance()
        DL = s.s_d / i
        if samples == "paired":
            bias = h * s.s_q / i
            sx = s.s_l - h * s.s_q
            sxx = s.s_ll - 2.0 * h * s.s_lq + h * h * s.s_qq
        else:
            bias = h * DL * prog.bias_radius_sq()[:, None]
            c = h * DL
            sx = s.s_l - c * s.s_r2[:, None]
            sxx = s.s_ll - 2.0 * c * s.s_rl + c * c * s.s_r4[:, None]
        var = np.maximum(sxx - sx * sx / i, 0.0) / (i - 1)
        tq = lazy.t_quantile(1.0 - (1.0 - conf) / 2.0, i - 1)
        noise = tq * np.sqrt(var / i)
        blind = (s.n_valid > 0) & (s.s_count == 0)
        up = s.s_wy[blind] / np.maximum(s.n_valid[blind], 1) * 0.5 * -np.log(1.0 - conf) / np.maximum(s.s_r2[blind], 1e-300)
        dark_noise = noise[blind].copy()
        noise[blind] = noise[blind] + up[:, None]       # the rest's spread plus the photon part's Poisson limit
        se_d = np.sqrt(np.maximum(s.s_dd - s.s_d * s.s_d / i, 0.0) / (i - 1) / i)
        lap_lo = np.maximum(np.abs(DL) - tq * se_d, 0.0)
        Lc = np.abs(L[s.n_valid > 0, -1]).mean()
        curvature = h * prog.radii()[1][:, None] * lap_lo / np.maximum(np.abs(L), 0.05 * Lc + 1e-300)
        want = {"radiance": L, "laplacian": DL, "bias": bias, "noise": noise, "bound": np.abs(bias) + noise,
                "bias_spread": h * prog.bias_radius_sq()[:, None] * tq * se_d, "curvature": curvature}
        for name, a in want.items():
            assert np.array_equal(getattr(e, name), a), (samples, name)
        assert np.array_equal(e.dark, blind) and np.array_equal(e.dark_noise, dark_noise) and np.array_equal(e.poisson, up)


@pytest.mark.parametrize("schedule", ["global", "per-pixel"])
def test_update_in_place_is_the_formula(schedule):
    """Progressive.update forms L_j and DL_j without the float64 temporaries w * flux and w * lap:
    the state after a pass equals the plain formula's bit for bit (with and without lap_k)."""
    from ppm_cl.progressive import LUMA, Progressive, ProgressiveState
    rng = np.random.default_rng(9)
    P = 300
    f32 = lambda *s: rng.uniform(0, 2, size=s).astype(np.float32)  # noqa: E731
    weight, direct, flux, lap = f32(P, 3), f32(P, 3), f32(P, 3), (f32(P, 3) - 1).astype(np.float32)
    count, lap_k, valid = f32(P), f32(P), rng.uniform(size=P) < 0.9
    for with_k in (False, True):
        a = Progressive(ProgressiveState.new(np.full(P, 0.7), np.full(P, 2.1)), schedule)
        a.update(weight, valid, direct, flux, count, lap, 1000, lap_k if with_k else None)
        b = ProgressiveState.new(np.full(P, 0.7), np.full(P, 2.1))
        r2, rl2 = Progressive(b, schedule).radii()
        w = np.asarray(weight, np.float64)
        phi = w * flux
        L = np.empty((P, 4))
        L[:, :3] = phi / r2[:, None] + direct
        L[:, 3] = L[:, :3] @ LUMA
        DL = np.empty((P, 4))
        DL[:, :3] = (w * lap) / (rl2 * rl2)[:, None]
        DL[:, 3] = DL[:, :3] @ LUMA
        q = DL * r2[:, None]
        want = {"s_l": L, "s_ll": L * L, "s_rl": L * r2[:, None], "s_d": DL, "s_dd": DL * DL, "s_q": q, "s_qq": q * q,
                "s_lq": L * q, "s_wy": w @ LUMA}
        if with_k:
            want["s_a"] = (phi @ LUMA) / r2 - (w @ LUMA) * np.asarray(lap_k, np.float64) / rl2
        if schedule == "per-pixel":
            M = np.asarray(count, np.float64)
            want["tau"] = phi * np.where(M > 0, (a.alpha * M) / np.maximum(M, 1e-300), 1.0)[:, None]
        for name, v in want.items():
            assert np.array_equal(getattr(a.state, name), 0.0 + v), (schedule, with_k, name)


def test_layer_stack_writes_the_same_exr(tmp_path):
    """write_exr of a LayerStack (one array, no concatenated copy) writes the same bytes as of the
    same layers in a plain dict."""
    from ppm_cl.film import LayerStack, read_exr, write_exr
    from ppm_cl.outputs import LAYERS
    rng = np.random.default_rng(2)
    H, W = 37, 53
    plain = {name: rng.normal(size=(H, W, c) if c == 3 else (H, W)).astype(np.float32) for name, c in LAYERS}
    stack = LayerStack(H, W, list(LAYERS))
    for name in reversed(list(plain)):                         # any order of assignment
        stack[name] = plain[name]
    meta = {"passes": 3, "note": "same"}
    a, b = write_exr(tmp_path / "a.exr", plain, meta), write_exr(tmp_path / "b.exr", stack, meta)
    assert a.read_bytes() == b.read_bytes()
    got = read_exr(b)[0]
    assert all(np.array_equal(np.squeeze(got[n]), plain[n]) for n in plain)


def test_png_in_strips_is_the_whole_image(tmp_path):
    """write_png converts PNG_ROWS rows at a time: the same pixels as the whole-image formula,
    across strip edges (150 rows), for NaN, infinities, negatives and values above 1, and for a
    one-channel image."""
    import OpenImageIO as oiio

    from ppm_cl.film import srgb_encode, write_png
    rng = np.random.default_rng(4)
    img = rng.uniform(-0.2, 1.5, size=(150, 40, 3)).astype(np.float32)
    img[3, 3] = [np.nan, np.inf, -np.inf]
    for rgb, exposure in ((img, 0.7), (img[:, :, 1], -1.0)):
        data = np.asarray(rgb, np.float64)
        data = np.repeat(data[:, :, None], 3, axis=2) if data.ndim == 2 else data
        x = np.nan_to_num(data * 2.0 ** exposure, nan=0.0, posinf=1.0, neginf=0.0)
        want = np.round(np.clip(np.where(x <= 0.0031308, 12.92 * x,
                                         1.055 * np.power(np.maximum(x, 0.0031308), 1.0 / 2.4) - 0.055), 0, 1) * 255)
        assert np.array_equal(srgb_encode(x), np.where(x <= 0.0031308, 12.92 * x,
                                                       1.055 * np.power(np.maximum(x, 0.0031308), 1.0 / 2.4) - 0.055))
        p = write_png(tmp_path / "p.png", rgb, exposure=exposure)
        got = oiio.ImageInput.open(str(p)).read_image(oiio.UINT8)
        assert np.array_equal(got, want.astype(np.uint8))


def test_checkpoint_members_are_what_write_array_writes():
    """checkpoint.write_npz writes contiguous numeric arrays without a full-size copy: each member
    holds the bytes np.lib.format.write_array writes (so np.load, and older readers, read them)."""
    from ppm_cl.checkpoint import write_npz
    rng = np.random.default_rng(1)
    arrays = {"sums": rng.normal(size=(3000, 4)), "zeros": np.zeros(5000), "counts": np.arange(7, dtype=np.int64),
              "flags": rng.uniform(size=99) < 0.5, "meta": np.array('{"a": 1}'), "empty": np.zeros((0, 4)),
              "strided": rng.normal(size=(50, 8))[:, ::2]}
    for compress in (False, True):
        f = io.BytesIO()
        write_npz(f, arrays, compress)
        z = zipfile.ZipFile(f)
        for name, a in arrays.items():
            want = io.BytesIO()
            np.lib.format.write_array(want, np.asanyarray(a), allow_pickle=False)
            assert z.read(name + ".npy") == want.getvalue(), (compress, name)
