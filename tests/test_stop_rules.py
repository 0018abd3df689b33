"""The bound must not say "done" when it does not know: the radius comes from what is seen, a
render whose pixels are mostly flagged is not converged, and a camera that sees no light stops
with that message instead of running forever."""
from __future__ import annotations

import numpy as np

from ppm_cl.render import Renderer
from ppm_cl.run import loop, verdict

BIG = "scenes/fail-big-ground.toml"


def test_default_radius_follows_what_is_seen(device):
    """A 1000 m ground around a 1 m set-up: the whole-area rule gives a radius of ~7 m (measured
    7.04); the seen photon density gives ~4 cm, the scale of the small shipped scenes."""
    r = Renderer(BIG, device=device, resolution=(48, 36), photons_per_pass=100_000, passes=1)
    whole = np.sqrt(r.options.radius_photons * r.scene.diffuse_area() / (np.pi * r.group.photons(1, 0)))
    seen = float(np.sqrt(r.state.r1_sq[0]))
    assert whole > 3.0 and seen < 0.15, (whole, seen)


def test_mostly_flagged_render_is_not_done(device):
    """Forced to the whole-area radius, the image is a smear and most pixels are flagged: the
    target must not count as met, and the verdict says why."""
    r = Renderer(BIG, device=device, resolution=(48, 36), photons_per_pass=50_000, passes=8, radius=7.0,
                 error=0.5, relative=True)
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
    from ppm_cl.render import PassGroup
    real = PassGroup.gather
    calls = {"n": 0}

    def gather(self, r2, rl2):
        g = real(self, r2, rl2)
        calls["n"] += 1
        if calls["n"] == 3:
            g.flux[5, 1] = np.nan
        return g
    monkeypatch.setattr(PassGroup, "gather", gather)
    res = run.render("scenes/point-plane.toml", tmp_path / "x.exr", passes=6, photons_per_pass=2000,
                     resolution=(8, 8), radius=0.1)
    assert res.stop_reason == "non_finite" and res.passes == 2
    assert "gathered flux is not finite at 1 pixel(s), first at (x, y) = (5, 0)" in res.verdict
    layers, _ = read_exr(tmp_path / "x.exr")
    assert all(np.isfinite(a).all() for a in layers.values())


def test_a_radius_too_small_for_any_photon_is_not_darkness(device):
    """Point-plane is lit; at R = 1e-3 no photon lands in a disc, but the pilot at the scene-average
    radius sees light, so the render is not stopped as no_light (its zero-count bound stays)."""
    r = Renderer("scenes/point-plane.toml", device=device, resolution=(16, 16), photons_per_pass=2000, radius=1e-3,
                 error=0.05, passes=6)
    assert loop(r) == "passes" and not r.state.s_count.any()
