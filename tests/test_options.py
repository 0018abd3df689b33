"""The option table: one definition for the CLI, Python and a scene's [render] table; the run
layer writes the same files from Python as from the CLI; resume refuses what would change the
estimate."""
from __future__ import annotations

from dataclasses import MISSING, fields

import pytest

from ppm_cl import checkpoint, options
from ppm_cl.cli import build_parser, main
from ppm_cl.options import OptionError, RenderOptions
from ppm_cl.render import Renderer


def render_parser():
    return build_parser()._subparsers._group_actions[0].choices["render"]


def test_every_option_has_a_flag_with_its_default_and_unit():
    parser = render_parser()
    actions = {a.dest: a for a in parser._actions}
    text = parser.format_help()
    for f in fields(RenderOptions):
        a = actions[f.name]
        assert options.flag_of(f.name) in a.option_strings and options.flag_of(f.name) in text, f.name
        assert "(default: " in a.help, f.name
        if f.metadata["unit"]:
            assert f"[{f.metadata['unit']}]" in a.help, f.name
        for choice in f.metadata["choices"] or ():
            assert choice in a.help or choice in str(a.metavar), (f.name, choice)
    assert "--laplacian-radius-scale" in text                    # the calibrated option, reachable


def test_no_lower_layer_keeps_defaults_of_its_own():
    from ppm_cl.passes import PassKernels
    for name in ("photon_slots", "photon_depth", "eye_depth", "laplacian_every"):
        assert {f.name: f for f in fields(PassKernels)}[name].default is MISSING, name


def test_values_are_coerced_checked_and_aliased():
    o = RenderOptions(radius_schedule="pppm", passes="3", alpha_laplacian=1)
    assert o.radius_schedule == "global" and o.passes == 3 and isinstance(o.alpha_laplacian, float)
    assert RenderOptions(radius_schedule="ppm").radius_schedule == "per-pixel"
    for bad, match in [(dict(mode="sppn"), "did you mean 'sppm'"), (dict(passes=0), "passes = 0: must be >= 1"),
                       (dict(confidence="0.9x"), "confidence"), (dict(exposure=1e308), "exposure"),
                       (dict(laplacian_kernel="box"), "not C\\^1"), (dict(seed=2**32), "seed"),
                       (dict(relative="maybe"), "true or false")]:
        with pytest.raises(OptionError, match=match):
            RenderOptions(**bad)
    with pytest.raises(OptionError, match="did you mean 'photons_per_pass'"):
        options.from_sources(photon_per_pass=10)
    assert options.from_sources(kernel="triweight").radiance_kernel == "triweight"     # the old keyword


SCENE_HEAD = open("scenes/point-plane.toml").read()


def test_render_table_in_a_scene_file(tmp_path, device):
    p = tmp_path / "s.toml"
    p.write_text(SCENE_HEAD + '\n[render]\nphotons_per_pass = 3000\nresolution = [12, 8]\nseed = 5\n'
                 'radius_schedule = "ppm"\n')
    r = Renderer(p, device=device)
    assert (r.options.photons_per_pass, r.width, r.height, r.options.seed) == (3000, 12, 8, 5)
    assert r.options.radius_schedule == "per-pixel"
    r2 = Renderer(p, device=device, seed=7)                      # keywords beat the [render] table
    assert r2.options.seed == 7 and r2.options.photons_per_pass == 3000


@pytest.mark.parametrize("body, match", [
    ("photon_per_pass = 3000", r"s\.toml: \[render\]: unknown option 'photon_per_pass' \(did you mean 'photons_per_pass'"),
    ('mode = "fast"', r"s\.toml: \[render\] field mode = 'fast': choose one of"),
    ("passes = 2.5", r"s\.toml: \[render\] field passes = 2.5: expected a whole number"),
])
def test_render_table_errors_name_file_table_and_key(tmp_path, device, body, match):
    p = tmp_path / "s.toml"
    p.write_text(SCENE_HEAD + f"\n[render]\n{body}\n")
    with pytest.raises(OptionError, match=match):
        Renderer(p, device=device)
    assert main(["render", str(p), "-o", str(tmp_path / "x.exr"), "-q"]) == 2


def test_python_render_writes_what_the_cli_writes(tmp_path):
    import ppm_cl
    kw = dict(passes=3, photons_per_pass=3000, resolution=(16, 12), seed=2)
    res = ppm_cl.render("scenes/point-plane.toml", output=tmp_path / "py" / "p.exr", **kw)
    assert main(["render", "scenes/point-plane.toml", "-o", str(tmp_path / "cli" / "p.exr"), "--passes", "3",
                 "--photons-per-pass", "3000", "--resolution", "16x12", "--seed", "2", "-q"]) == 0
    py = sorted(p.name for p in (tmp_path / "py").iterdir())
    cli = sorted(p.name for p in (tmp_path / "cli").iterdir())
    assert py == cli == ["p.ckpt.npz", "p.exr", "p.json", "p.jsonl", "p.png"]
    assert set(res.files) == {"exr", "json", "png", "checkpoint", "jsonl"} and not res.failed


def test_resume_refuses_what_shaped_the_estimate(tmp_path, device):
    r = Renderer("scenes/point-plane.toml", device=device, passes=2, photons_per_pass=2000, resolution=(8, 8))
    r.step()
    ck = checkpoint.save(r, tmp_path / "c.ckpt.npz")
    with pytest.raises(checkpoint.CheckpointError, match=r"radiance_kernel \(checkpoint: 'biweight', given: 'box'\)"):
        checkpoint.load(ck, device=device, kernel="box")
    with pytest.raises(checkpoint.CheckpointError, match="resolution"):
        checkpoint.load(ck, device=device, resolution=(16, 16))
    back = checkpoint.load(ck, device=device, passes=5, error=0.1, photons_per_pass=2000)   # same value: fine
    assert back.options.passes == 5 and back.options.error == 0.1


def test_probe_outside_the_image_is_refused_before_the_first_pass(device):
    with pytest.raises(OptionError, match=r"probes = \[\(99, 99\)\]: outside the 16x16 image"):
        Renderer("scenes/point-plane.toml", device=device, resolution=(16, 16), photons_per_pass=1000, probes=[(99, 99)])
    with pytest.raises(OptionError, match="pixel coordinates are >= 0"):
        RenderOptions(probes=[(-1, -1)])


def test_resume_refuses_a_changed_scene_file(tmp_path, device):
    scene = tmp_path / "s.toml"
    scene.write_text(SCENE_HEAD)
    r = Renderer(scene, device=device, passes=2, photons_per_pass=2000, resolution=(8, 8))
    r.step()
    ck = checkpoint.save(r, tmp_path / "c.ckpt.npz")
    assert checkpoint.load(ck, device=device).state.passes == 1             # unchanged: resumes
    scene.write_text(SCENE_HEAD.replace("albedo = 0.5", "albedo = 0.6"))
    with pytest.raises(checkpoint.CheckpointError, match=r"the scene changed since the checkpoint: .*s\.toml \(changed\)"):
        checkpoint.load(ck, device=device)
    assert checkpoint.load(ck, device=device, allow_changed_scene=True).state.passes == 1
    assert main(["render", "--resume", str(ck), "-o", str(tmp_path / "o.exr"), "-q"]) == 2


def test_default_target_is_the_mean_error_and_quantile_metrics_need_the_bound():
    """The default stop target is the image's mean error (docs/validation.md, "Termination"); a
    quantile metric aggregates per-pixel bounds, so with an error target it needs target = bound,
    and says so. Fails if the default changes back or the inconsistent pair is accepted silently."""
    assert options.default("target") == "mean-error"
    for metric in ("median", "p95", "max"):
        with pytest.raises(OptionError, match="target = 'bound'"):
            RenderOptions(error=0.1, metric=metric)
        assert RenderOptions(error=0.1, metric=metric, target="bound").metric == metric
        assert RenderOptions(metric=metric).metric == metric          # no target: nothing to compare
    assert RenderOptions(error=0.1).target == "mean-error"


def test_record_spacing_default_follows_the_target_and_may_change_on_resume():
    """record_spacing: in the table (termination group, may change on resume), 0..1, and its default
    0.05 with an error target (the stop's overshoot bound), 0.25 without (only the log's curve)."""
    from ppm_cl.options import OPTIONS, RenderOptions
    m = OPTIONS["record_spacing"].metadata
    assert m["resume"] and m["group"] == "termination" and m["unit"] == "share of the passes"
    assert RenderOptions().record_share == 0.25 and RenderOptions(error=0.1).record_share == 0.05
    assert RenderOptions(error=0.1, record_spacing=0).record_share == 0.0
    for bad in (-0.1, 1.5):
        with pytest.raises(OptionError, match="record_spacing"):
            RenderOptions(record_spacing=bad)
