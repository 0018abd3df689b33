"""The bound must not say "done" when it does not know: the radius comes from what is seen, a
render whose pixels are mostly flagged is not converged, and a camera that sees no light stops
with that message instead of running forever."""
from __future__ import annotations

import numpy as np

from conftest import PHOTON_DIRECT

from ppm_cl.passes import PassKernels
from ppm_cl.render import Renderer
from ppm_cl.run import loop, verdict

BIG = "scenes/fail-big-ground.toml"


def test_default_radius_follows_what_is_seen(device):
    """A 1000 m ground around a 1 m set-up: the whole-area rule gives a radius of ~7 m (measured
    7.04); the seen photon density gives ~4 cm, the scale of the small shipped scenes."""
    r = Renderer(BIG, device=device, resolution=(48, 36), photons_per_pass=100_000, passes=1, **PHOTON_DIRECT)
    whole = np.sqrt(r.options.radius_photons * r.scene.diffuse_area() / (np.pi * r.group.photons(1, 0)))
    seen = float(np.sqrt(r.state.r1_sq[0]))
    assert whole > 3.0 and seen < 0.15, (whole, seen)


def test_mostly_flagged_render_is_not_done(device):
    """Forced to the whole-area radius, the image is a smear and most pixels are flagged: the
    target must not count as met, and the verdict says why."""
    r = Renderer(BIG, device=device, resolution=(48, 36), photons_per_pass=50_000, passes=8, radius=7.0,
                 error=0.5, relative=True, **PHOTON_DIRECT)
    reason = loop(r)
    assert reason == "passes" and r.log[-1]["flagged"] > r.options.max_flagged
    assert verdict(r, reason).startswith("not converged:") and "flagged" in verdict(r, reason)


def test_camera_that_sees_no_light_stops(device, tmp_path):
    """Looking straight up from above the plane: no hitpoint, no photon, no emitter in view."""
    text = open("scenes/point-plane.toml").read()
    p = tmp_path / "away.toml"
    p.write_text(text.replace("[camera]", "[camera]\n# looking away").replace(
        "look_at = [0.0, 0.0, 0.0]", "look_at = [0.0, 100.0, 0.0]"))
    r = Renderer(p, device=device, resolution=(16, 16), photons_per_pass=5_000, error=0.01)
    assert r.options.pass_cap == float("inf")
    reason = loop(r)
    assert reason == "no_light" and r.state.passes == r.options.min_passes
    assert "no light reaches" in verdict(r, reason)


def test_mean_error_target_is_wired_and_stops_before_the_bound(tmp_path):
    """The same threshold on the image's estimated actual mean error stops sooner than on the mean
    of the 90 % bounds (which is about twice the actual error); the log carries both numbers and
    the predicted stop."""
    import json

    from ppm_cl import run
    kw = dict(photons_per_pass=20_000, resolution=(32, 24), error=0.15, relative=True, passes=60, seed=2)
    a = run.render("scenes/cornell-diffuse.toml", tmp_path / "b.exr", target="bound", **kw)
    b = run.render("scenes/cornell-diffuse.toml", tmp_path / "m.exr", target="mean-error", **kw)
    assert b.stop_reason == "error" and b.passes < a.passes, (a.stop_reason, a.passes, b.passes)   # measured 60+ vs 15
    last = b.log[-1]
    assert last["mean_error"]["upper"] <= 0.15 and last["flagged"] <= b.info["options"]["max_flagged"]
    assert last["mean_error"]["value"] < last["error"]["mean"]
    recs = [json.loads(line) for line in (tmp_path / "m.jsonl").read_text().splitlines()[1:]]
    assert "prediction" in recs[-1] and recs[-1]["prediction"]["target"] == "mean-error"


def test_a_non_finite_pass_is_named_dropped_and_the_rest_written(tmp_path, monkeypatch):
    """A NaN from a kernel (simulated in the gather's output of pass 3) stops the render with a
    message naming the quantity and the pixel; passes 1-2 are kept and every output is finite."""
    from ppm_cl import run
    from ppm_cl.film import read_exr
    for sums in (False, True):           # the host's update, and the device's sums (their own check)
        monkeypatch.setattr(PassKernels, "gather", nan_in_gather(3, pixel=5, channel=1))
        res = run.render("scenes/point-plane.toml", tmp_path / f"x{sums}.exr", passes=6, photons_per_pass=2000,
                         resolution=(8, 8), radius=0.1, device_sums=sums)
        assert res.stop_reason == "non_finite" and res.passes == 2
        assert "gathered flux is not finite at 1 pixel(s), first at (x, y) = (5, 0)" in res.verdict
        layers, _ = read_exr(tmp_path / f"x{sums}.exr")
        assert all(np.isfinite(a).all() for a in layers.values())
        monkeypatch.undo()


def nan_in_gather(at_call: int, pixel: int, channel: int):
    """A ``PassKernels.gather`` that writes a NaN into the device's gather output (``out_flux``) at
    its ``at_call``-th call, as a kernel's 0/0 would: both the host's check and the device sums'
    see it."""
    import pyopencl as cl
    real, calls = PassKernels.gather, {"n": 0}

    def gather(self, r2, rl2, read=True):
        real(self, r2, rl2, read=False)
        calls["n"] += 1
        if calls["n"] == at_call:
            cl.enqueue_copy(self.device.queue, self.out_flux, np.array([np.nan], np.float32),
                            dst_offset=16 * pixel + 4 * channel)
        return self.read_gather() if read else None
    return gather


def test_a_radius_too_small_for_any_photon_is_not_darkness(device):
    """Point-plane is lit; at R = 1e-3 no photon lands in a disc, but the pilot at the scene-average
    radius sees light, so the render is not stopped as no_light (its zero-count bound stays)."""
    r = Renderer("scenes/point-plane.toml", device=device, resolution=(16, 16), photons_per_pass=2000, radius=1e-3,
                 error=0.05, passes=6)
    assert loop(r) == "passes" and not r.state.s_count.any()


SCHED = dict(photons_per_pass=20_000, resolution=(32, 24), relative=True, target="mean-error", seed=2)
VALUES = ("error", "bias", "noise", "mean_error", "flagged", "probes", "mean_radius", "laplacian_radius")


def _values(rec):
    """A full record's estimate fields as text (NaN equal to NaN), without the target's value."""
    import json
    out = {k: rec[k] for k in VALUES}
    out["error"] = {k: v for k, v in out["error"].items() if k != "target"}
    return json.dumps(out, sort_keys=True)


def _every_pass(n):
    """cornell-diffuse, ``n`` passes, every pass recorded (record_spacing = 0), no target."""
    r = Renderer("scenes/cornell-diffuse.toml", passes=n, record_spacing=0, **SCHED)
    assert loop(r) == "passes" and all("error" in rec for rec in r.log)
    return r.log


def test_a_scheduled_stop_is_the_first_recorded_pass_that_meets_the_target():
    """With record_spacing = 0.25 (records at 1-8, 10, 12, 15, 18, 22, ...) and a threshold first met
    at a pass it skips, the loop stops at the first *recorded* pass that meets the target: what a
    replay of the every-pass log over the schedule gives, less than 25 % of the passes later; its
    full records are the every-pass run's at the same passes, its skipped ones are short."""
    from ppm_cl import outputs
    from ppm_cl.termination import RecordSchedule
    n, f = 30, 0.25
    full = _every_pass(n)
    o = Renderer("scenes/cornell-diffuse.toml", passes=1, error=1.0, **SCHED).options
    sched = RecordSchedule(f)
    first = max(o.min_passes, 2)

    def met(rec, T):
        return outputs.target_value(rec, o) <= T and outputs.target_flagged(rec, o) <= o.max_flagged

    def stops(T):            # (every pass, on the schedule), from the every-pass log
        ok = [rec["pass"] for rec in full if rec["pass"] >= first and met(rec, T)]
        return (ok[0], next((j for j in ok if sched.due(j)), None)) if ok else (None, None)
    # a threshold whose every-pass stop falls on a skipped pass and is still met at the next recorded one
    T, (t_all, t_s) = next((T, st) for T in sorted({outputs.target_value(rec, o) for rec in full[first:]}, reverse=True)
                           if (st := stops(T))[0] is not None and not sched.due(st[0])
                           and st[1] == sched.first_at_or_after(st[0]))
    r = Renderer("scenes/cornell-diffuse.toml", passes=n, error=T, record_spacing=f, **SCHED)
    assert loop(r) == "error" and r.state.passes == t_s, (t_all, t_s, r.state.passes)
    assert t_all < t_s < t_all + f * t_all                        # the overshoot bound
    assert [rec["pass"] for rec in r.log] == list(range(1, t_s + 1))
    for rec, ref in zip(r.log, full):
        if sched.due(rec["pass"]):
            assert _values(rec) == _values(ref), rec["pass"]
        else:
            assert rec.get("estimate_skipped") and "error" not in rec and rec["photons"] == ref["photons"]


def test_the_last_pass_is_always_recorded(tmp_path):
    """Whatever ends a render at a pass the schedule skips (record_spacing = 0.25 skips 9, 11, 13, 14):
    the pass cap, the time cap, a signal during the pass, a signal while the short line of the pass
    before is written, a non-finite pass after it, the last record is full, every pass reaches
    on_pass (the log file) once, in order, and the last record's numbers are the final state's."""
    import os
    import signal as sig

    from ppm_cl import run
    from ppm_cl.film import read_jsonl

    def check(r, seen, reason, want, last_pass):
        assert reason == want and r.state.passes == last_pass, (reason, r.state.passes)
        assert "error" in r.log[-1] and r.log[-1]["pass"] == last_pass and not r.log[-1].get("estimate_skipped")
        assert seen[-1] is r.log[-1] and [rec["pass"] for rec in seen] == list(range(1, last_pass + 1))
        est = r.estimate(luminance_only=True)
        assert r.log[-1]["error"] == est.summary("bound", "luminance", True) | {
            k: r.log[-1]["error"][k] for k in ("target", "metric", "relative", "channel", "target_kind")}
    kw = dict(record_spacing=0.25, **SCHED)
    # the pass cap
    r = Renderer("scenes/cornell-diffuse.toml", passes=11, **kw)
    seen = []
    check(r, seen, loop(r, on_pass=lambda rr, rec: seen.append(rec)), "passes", 11)
    assert r.log[8].get("estimate_skipped") and r.log[9]["pass"] == 10 and "error" in r.log[9]
    # the time cap (elapsed pushed past it during pass 9), a signal during pass 9, one while its short line is written
    for how, last in (("max_time", 9), ("signal", 9), ("signal in on_pass", 10)):
        r = Renderer("scenes/cornell-diffuse.toml", passes=40, max_time=1000.0, **kw)
        step, seen = r.step, []

        def late(record=None, step=step, r=r, how=how):
            rec = step(record)
            if r.state.passes == 9 and how == "max_time":
                r.elapsed = 1e9
            if r.state.passes == 9 and how == "signal":
                os.kill(os.getpid(), sig.SIGINT)
            return rec

        def on_pass(rr, rec, how=how):
            seen.append(rec)
            if rec["pass"] == 9 and how == "signal in on_pass":
                assert rec.get("estimate_skipped") and rr.state.passes == 10
                os.kill(os.getpid(), sig.SIGINT)
        r.step = late
        want = "max_time" if how == "max_time" else "interrupted:SIGINT"
        check(r, seen, loop(r, on_pass=on_pass, handle_signals=True), want, last)
    # a non-finite pass 10 after the skipped pass 9: through run.render, the log file ends full
    real = PassKernels.gather
    try:
        PassKernels.gather = nan_in_gather(10, pixel=3, channel=0)
        res = run.render("scenes/cornell-diffuse.toml", tmp_path / "nf.exr", passes=40, radius=0.05, **kw)   # no pilot
    finally:
        PassKernels.gather = real
    assert res.stop_reason == "non_finite" and res.passes == 9
    lines = read_jsonl(tmp_path / "nf.jsonl")[1:]
    assert [x["pass"] for x in lines] == list(range(1, 11))
    assert "error" in lines[8] and not lines[8].get("estimate_skipped") and "non_finite" in lines[9]
    # a pass with a periodic checkpoint (checkpoint_every = 8: pass 16, which the schedule skips) is full
    res = run.render("scenes/cornell-diffuse.toml", tmp_path / "ck.exr", passes=17, radius=0.05, **kw)
    lines = read_jsonl(tmp_path / "ck.jsonl")[1:]
    assert [x["pass"] for x in lines] == list(range(1, 18))
    assert [x["pass"] for x in lines if x.get("estimate_skipped")] == [9, 11, 13, 14]
