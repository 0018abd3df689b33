"""The command line, end to end: devices, render (all outputs), plot, and clear errors."""
from __future__ import annotations

import json

import numpy as np

from ppm_cl.cli import main
from ppm_cl.film import read_exr, read_jsonl

LAYERS = {"rgb", "bias", "noise", "error", "error_Y", "bias_Y", "noise_Y", "noise_bias_ratio", "laplacian",
          "radius", "laplacian_radius", "photons", "flagged"}


def test_devices_lists_pocl(capsys):
    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    assert "Portable Computing Language" in out and "(default)" in out


def test_render_writes_image_layers_log_and_metadata(tmp_path, capsys):
    out = tmp_path / "pp.exr"
    rc = main(["render", "scenes/point-plane.toml", "-o", str(out), "--passes", "5", "--photons-per-pass", "20000",
               "--resolution", "32x32", "--seed", "4", "-q"])
    assert rc == 0
    layers, meta = read_exr(out)
    assert LAYERS <= set(layers)
    assert layers["rgb"].shape == (32, 32, 3) and np.isfinite(layers["rgb"]).all()
    assert np.isfinite(layers["error"]).all() and (layers["error"] > 0).any()
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["device"]["pocl_version"] and side["passes"] == 5 and side["options"]["seed"] == 4
    assert meta["stop_reason"] == "passes"
    log = read_jsonl(out.with_suffix(".jsonl"))
    assert "header" in log[0] and [r["pass"] for r in log[1:]] == [1, 2, 3, 4, 5]
    assert all(k in log[-1]["error"] for k in ("mean", "median", "p95", "max"))
    assert out.with_suffix(".png").stat().st_size > 0 and out.with_suffix(".ckpt.npz").exists()
    png = tmp_path / "plot.png"
    assert main(["plot", str(out.with_suffix(".jsonl")), "-o", str(png)]) == 0
    assert png.stat().st_size > 1000


def test_render_stops_at_error_target(tmp_path, capsys):
    out = tmp_path / "new-folder" / "t.exr"          # the output folder is created
    rc = main(["render", "scenes/point-plane.toml", "-o", str(out), "--passes", "100", "--photons-per-pass", "20000",
               "--resolution", "24x24", "--error", "0.1", "--relative", "--confidence", "0.9", "-q"])
    assert rc == 0
    _, meta = read_exr(out)
    assert meta["stop_reason"] == "error" and meta["passes"] < 100


def test_bad_inputs_exit_2_with_a_message(tmp_path, capsys):
    assert main(["render", str(tmp_path / "missing.toml"), "-o", str(tmp_path / "x.exr")]) == 2
    assert "missing.toml" in capsys.readouterr().err
    assert main(["render", "scenes/point-plane.toml", "-o", str(tmp_path / "x.exr"), "--kernel", "box",
                 "--laplacian-kernel", "box"]) == 2
    assert "box" in capsys.readouterr().err
    assert main(["render", "scenes/point-plane.toml", "-o", str(tmp_path / "x.exr"), "--device", "no-such-device"]) == 2
    assert "no-such-device" in capsys.readouterr().err
