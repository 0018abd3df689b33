"""The image's per-pass sums added on the device (ppm_cl/device_sums.py, cl/sums.cl)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ppm_cl import checkpoint, device_sums
from ppm_cl.options import OptionError, RenderOptions
from ppm_cl.render import Renderer

ROOT = Path(__file__).resolve().parents[1]
#: adaptive radius and edge rays off: they act on the sums, so two renders whose sums differ in the
#: last bits would soon choose different scales and marks, and the comparison would measure that
PLAIN = dict(resolution=(40, 30), photons_per_pass=4000, seed=5, adaptive_radius=False, edge_rays=0)


def _render(scene, passes, device, **kw):
    r = Renderer(ROOT / "scenes" / scene, device=device, **{**PLAIN, **kw})
    for _ in range(passes):
        r.step(record=False)
    return r


def _rel(a, b) -> float:
    return float(np.abs(a - b).max() / (np.abs(a).max() or 1.0))


@pytest.mark.parametrize("scene, kw", [("cornell-caustics.toml", {}), ("smallppm.toml", {}),
                                       ("fail-caustic.toml", {"estimate_error": False}),
                                       ("cornell-diffuse.toml", {"radius": 5e-4, "photons_per_pass": 40000}),
                                       ("cornell-caustics.toml", {"mode": "ppm"}),
                                       ("smallppm.toml", {"direct_light": "photons"})])
def test_device_sums_equal_the_host_update(device, scene, kw):
    """19 passes (two flushes and 3 passes pending) on the device against the host's float64
    update of the same passes: every sum within 2e-6 of its largest value (measured 1e-7 to
    1.2e-7: the terms are float32 on the device, and a partial sum holds at most 8 of them; the
    inputs are the same float32 buffers). The direct term three ways: composed on the device from
    the shadow rays' irradiance (area and point lights), the host's uploaded (ppm mode's fixed
    hitpoints keep it on the host), and the emission alone (photons for all light). A sum in the wrong plane, a missing power of the radius
    unit or the luminance of the wrong term is off by O(1). With the tiny radius (R^2 = 2.5e-7) the unit
    is 2^-22, the sums are scaled at the flush, and that path is checked too."""
    host = _render(scene, 19, device, device_sums=False, **kw)
    dev = _render(scene, 19, device, device_sums=True, **kw)
    assert host.progressive.device_sums is None and dev.progressive.device_sums.pending == 3
    assert (dev.progressive.device_sums.u == 1.0) == ("radius" not in kw)
    assert dev._device_direct == ("mode" not in kw)
    a, b = host.state, dev.state
    for name in device_sums.FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if "radius" in kw and name in ("s_d", "s_dd", "s_q", "s_qq", "s_lq"):
            assert np.abs(x).max() > 0, name                 # the scaled terms are really there
        assert _rel(x, y) <= 2e-6, (name, _rel(x, y))
    assert np.array_equal(a.r_sq, b.r_sq) and a.passes == b.passes and a.emitted == b.emitted
    if kw.get("estimate_error", True):
        ea, eb = host.estimate(), dev.estimate()
        # the bound to float32 rounding of the pixel's own numbers: at a lamp seen in every pass
        # (L = 50, noise 0.057) the variance's cancellation makes it 3e-6 of L (ppm mode); 2e-7 of
        # the larger of L and the bound elsewhere (a dark pixel's Poisson bound, 68 at L = 0.12)
        scale = np.maximum(np.maximum(np.abs(ea.radiance), ea.bound), 1e-3 * np.abs(ea.radiance).max())
        assert np.max(np.abs(ea.bound - eb.bound) / scale) <= 2e-5 and _rel(ea.radiance, eb.radiance) <= 2e-6


def test_reads_never_change_the_sums(device):
    """Reading the state (previews, estimates, a checkpoint's parts) adds the partial sums into new
    arrays and leaves them alone, so the sums are the same bit for bit as a render that reads
    nothing: the flushes come at pass numbers only. Seen failing with the read flushing (`state`
    calling `flush`): s_ll then differed in the last bits at pass 13. So do full records: a
    render recording every pass has the same sums as one recording none."""
    quiet = _render("cornell-caustics.toml", 13, device)
    loud = Renderer(ROOT / "scenes" / "cornell-caustics.toml", device=device, **PLAIN)
    for _ in range(13):
        loud.step(record=False)
        _ = loud.state.s_l, loud.estimate(), loud.progressive.pending_arrays()
    assert quiet.progressive.device_sums.pending == loud.progressive.device_sums.pending == 5
    for name, v in quiet.state.arrays().items():
        assert np.array_equal(v, loud.state.arrays()[name]), name
    # the committed float64 sums hold exactly the passes up to the last flush (pass 8)
    eight = _render("cornell-caustics.toml", 8, device)
    assert eight.progressive.device_sums.pending == 0
    assert np.array_equal(quiet.progressive.committed.s_l, eight.state.s_l)
    every = Renderer(ROOT / "scenes" / "cornell-caustics.toml", device=device, **PLAIN)
    for _ in range(13):
        every.step(record=True)
    for name, v in quiet.state.arrays().items():
        assert np.array_equal(v, every.state.arrays()[name]), name
    # a state read before a pass and filled after it would mix two passes: it refuses
    quiet.step(record=False)
    st = quiet.state
    quiet.step(record=False)
    with pytest.raises(RuntimeError, match="read Progressive.state again"):
        _ = st.s_l


def test_flush_points_are_pass_numbers():
    assert [j for j in range(1, 40) if device_sums.flush_due(j, 8)] == [8, 16, 24, 32]
    assert [j for j in range(1, 14) if device_sums.flush_due(j, 3)] == [3, 6, 8, 9, 12]
    assert device_sums.unit(np.full(5, 3e-4)) == 1.0 and device_sums.unit(np.zeros(3)) == 1.0
    assert device_sums.unit(np.full(5, 4e-8)) == 2.0 ** -25 and device_sums.unit(np.full(5, 3e7)) == 2.0 ** 25


def test_float64_totals_keep_a_million_passes(device):
    """Safe for 10^6 passes: with the sums preloaded to a million passes' worth, 8 more passes
    through the device add what the host's float64 update adds, to 1e-6 of the 8 passes' own sums
    (measured ~1e-7): the float32 partial sums hold 8 passes, never the total. A float32 running
    total would not: at a million passes' magnitude its spacing is ~0.06 of a pass's terms, and
    adding this render's 8 passes to it in float32 is off by 0.26 % in the median (below)."""
    eight = _render("cornell-caustics.toml", 8, device, device_sums=False).state
    big = {n: getattr(eight, n) * (1e6 / 8) for n in ("s_l", "s_ll", "s_q", "s_qq")}
    added = {}
    for on in (False, True):
        r = Renderer(ROOT / "scenes" / "cornell-caustics.toml", device=device, **{**PLAIN, "device_sums": on})
        for n, v in big.items():
            getattr(r.state, n)[...] = v            # before pass 1: nothing pending, this is the state
        for _ in range(8):
            r.step(record=False)
        assert not on or r.progressive.device_sums.pending == 0
        added[on] = {n: getattr(r.state, n) - v for n, v in big.items()}
    for n in big:
        assert _rel(added[False][n], added[True][n]) <= 1e-6, n
        assert _rel(added[False][n], getattr(eight, n)) <= 1e-6, n
    lit = eight.s_l[:, 3] > 0
    t32 = (big["s_l"][lit, 3].astype(np.float32) + eight.s_l[lit, 3].astype(np.float32)) \
        - big["s_l"][lit, 3].astype(np.float32)
    assert np.median(np.abs(t32 - eight.s_l[lit, 3]) / eight.s_l[lit, 3]) > 1e-3     # measured 2.6e-3


def test_checkpoint_between_flushes_resumes_bit_for_bit(device, tmp_path):
    """A checkpoint at pass 11 holds the float64 sums of passes 1-8 and the 3 passes still on the
    device, apart (the reader sees their sum); resumed on the device it continues bit for bit, and
    resumed with the sums on the host it folds them in and agrees to float32
    rounding. Seen failing with the pending arrays left out of the checkpoint (s_l off by 3 passes)."""
    straight = _render("cornell-caustics.toml", 14, device)
    b = _render("cornell-caustics.toml", 11, device)
    path = checkpoint.save(b, tmp_path / "c.ckpt.npz")
    meta, st = checkpoint.read(path)
    assert int(meta["pending_sums"]["passes"]) == 3
    for name, v in b.state.arrays().items():
        assert np.array_equal(v, st.arrays()[name]), name
    c = checkpoint.load(path, device=device)
    # a resume whose sums stay on the host (on several devices, say) adds the partial sums in
    host = Renderer(ROOT / "scenes" / "cornell-caustics.toml", device=device, **{**PLAIN, "device_sums": False},
                    state=meta["committed_state"], pending_sums=meta["pending_sums"])
    assert c.progressive.device_sums.pending == 3 and host.progressive.device_sums is None
    for r in (c, host):
        for _ in range(3):
            r.step(record=False)
    for name, v in straight.state.arrays().items():
        assert np.array_equal(v, c.state.arrays()[name]), name
        assert _rel(v, host.state.arrays()[name]) <= 2e-6, name


def test_device_sums_option_resolution():
    assert RenderOptions().resolved().device_sums is True
    assert RenderOptions(radius_schedule="per-pixel").resolved().device_sums is False
    assert RenderOptions(device_sums=False).resolved().device_sums is False
    # 'auto' leaves short renders, which record nearly every pass, on the host
    assert RenderOptions(passes=15).resolved().device_sums is False
    assert RenderOptions(passes=16).resolved().device_sums is True
    assert RenderOptions(passes=1, device_sums=True).resolved().device_sums is True
    with pytest.raises(OptionError, match="device_sums = true: radius_schedule = 'per-pixel'"):
        RenderOptions(device_sums=True, radius_schedule="per-pixel")


def test_the_final_outputs_read_the_sums_once_flushed(device, tmp_path):
    """A render that ends between flushes (pass 13) writes its checkpoint with the 5 passes still
    on the device apart, then flushes them, and writes the image and the bound from the float64
    sums: the same bits as the same passes read back without a flush (in process), and its
    checkpoint resumes as before. Seen failing with the partial sums dropped instead of flushed (the
    EXR's rgb then missed passes 9-13) and with the flush before the checkpoint (no pending arrays:
    a resume would continue from other sums)."""
    from ppm_cl import run
    from ppm_cl.film import read_exr
    res = run.render(ROOT / "scenes" / "cornell-caustics.toml", tmp_path / "x.exr", device=device, passes=13,
                     device_sums=True, **PLAIN)           # (13 passes: 'auto' would keep the host's update)
    assert res.passes == 13
    layers, _ = read_exr(tmp_path / "x.exr")
    meta, _ = checkpoint.read(tmp_path / "x.ckpt.npz")
    assert int(meta["pending_sums"]["passes"]) == 5
    r = Renderer(ROOT / "scenes" / "cornell-caustics.toml", device=device, passes=13, device_sums=True, **PLAIN)
    for _ in range(13):
        r.step()
    assert r.progressive.device_sums.pending == 5          # read back, not flushed
    est = r.estimate()
    assert np.array_equal(layers["rgb"], r.image(est))
    assert np.array_equal(layers["error_Y"][..., 0] if layers["error_Y"].ndim == 3 else layers["error_Y"],
                          est.bound[:, 3].reshape(r.height, r.width).astype(np.float32))


def test_selected_reads_equal_the_whole_state(device):
    """Between flushes a record's luminance view and the probes add up only what they select (a
    few pixels are read from the device one by one): the same bits as the whole state read back.
    Seen failing with the row read's offset in floats instead of bytes."""
    r = _render("cornell-caustics.toml", 11, device)
    assert r.progressive.device_sums.pending == 3
    px = [5, 700, 1199]
    probes, lum = r.estimate(pixels=px), r.estimate(luminance_only=True)
    _ = r.state.s_l                                     # now the whole state is added up
    whole = r.estimate()
    for name in ("radiance", "bound", "noise", "bias"):
        assert np.array_equal(getattr(probes, name), getattr(whole, name)[px]), name
        assert np.array_equal(getattr(lum, name)[:, 0], getattr(whole, name)[:, 3]), name
