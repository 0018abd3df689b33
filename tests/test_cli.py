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


def _command(args, cwd, code=None):
    """``python -m ppm_cl.cli ARGS`` (or ``python -c CODE``) as a user runs it: stdout a pipe, block
    buffered (PYTHONUNBUFFERED unset)."""
    import os
    import subprocess
    import sys
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    cmd = [sys.executable, "-c", code] if code is not None else [sys.executable, "-m", "ppm_cl.cli", *args]
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_the_command_exits_with_everything_out(tmp_path):
    """cli.exit_now (the command's exit, without the interpreter's teardown) loses nothing: the
    buffered stdout of ``devices`` and a render's files are all there, the output lock is gone, the
    status is main's; atexit handlers run; a non-daemon thread still working is waited for. An
    exit_now that skipped the flush, the atexit handlers or the thread check fails here."""
    from pathlib import Path
    from ppm_cl import checkpoint
    root = Path(__file__).resolve().parent.parent
    p = _command(["devices"], root)
    assert p.returncode == 0 and "Portable Computing Language" in p.stdout, p.stderr
    out = tmp_path / "x"
    p = _command(["render", "scenes/point-plane.toml", "-o", str(out), "--passes", "1", "--resolution", "16x12",
                  "--photons-per-pass", "5000", "-q"], root)
    assert p.returncode == 0 and "passes: 1 passes" in p.stderr, p.stderr
    for suffix in (".exr", ".png", ".json", ".jsonl"):
        assert out.with_suffix(suffix).stat().st_size > 0, suffix
    assert checkpoint.read(tmp_path / "x.ckpt.npz")[1].passes == 1
    assert not list(tmp_path.glob("*.lock")) and not list(tmp_path.glob(".*.tmp"))
    p = _command(["render", str(tmp_path / "none.toml"), "-o", str(out)], root)
    assert p.returncode == 2 and "none.toml" in p.stderr
    flag, late = tmp_path / "atexit.txt", tmp_path / "thread.txt"
    head = "import atexit, pathlib, threading, time\nfrom ppm_cl.cli import exit_now\n"
    p = _command(None, root, head + f"atexit.register(lambda: pathlib.Path({str(flag)!r}).write_text('ran'))\n"
                                    f"print('buffered')\nexit_now(3)\n")
    assert p.returncode == 3 and p.stdout == "buffered\n" and flag.read_text() == "ran", p.stderr
    p = _command(None, root, head + f"threading.Thread(target=lambda: (time.sleep(0.3), "
                                    f"pathlib.Path({str(late)!r}).write_text('done'))).start()\nexit_now(0)\n")
    assert p.returncode == 0 and late.read_text() == "done", p.stderr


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
