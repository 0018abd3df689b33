"""A finished render is never lost: every output path is checked before the first pass, one
output that cannot be written does not stop the others, and two renders cannot write the same
output set at once."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from ppm_cl import run
from ppm_cl.cli import main
from ppm_cl.outputs import OutputError, OutputSet

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--passes", "2", "--photons-per-pass", "2000", "--resolution", "8x8", "-q"]


def cli(tmp_path, *args):
    return main(["render", "scenes/point-plane.toml", *args, *FAST])


@pytest.mark.parametrize("name, files", [
    ("x", ["x.ckpt.npz", "x.exr", "x.json", "x.jsonl", "x.png"]),
    ("x.png", ["x.ckpt.npz", "x.exr", "x.json", "x.jsonl", "x.png"]),
    ("x.jsonl", ["x.ckpt.npz", "x.exr", "x.json", "x.jsonl", "x.png"]),
])
def test_output_name_rule(tmp_path, name, files):
    assert cli(tmp_path, "-o", str(tmp_path / name)) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == files


def test_bad_outputs_are_refused_before_the_first_pass(tmp_path, capsys, monkeypatch):
    from ppm_cl.render import Renderer
    monkeypatch.setattr(Renderer, "step", lambda self: pytest.fail("a pass ran before the outputs were checked"))
    (tmp_path / "folder.exr").mkdir()
    (tmp_path / "file").write_text("not a folder")
    cases = {
        "x.hdr": ["-o", str(tmp_path / "x.hdr")],
        "is a folder": ["-o", str(tmp_path / "folder.exr")],
        "cannot create the folder": ["-o", str(tmp_path / "file" / "sub" / "x.exr")],
        "checkpoint": ["-o", str(tmp_path / "ok.exr"), "--checkpoint", str(tmp_path / "file" / "c.npz")],
    }
    for needle, args in cases.items():
        assert cli(tmp_path, *args) == 2, needle
        err = capsys.readouterr().err
        assert needle in err and "Traceback" not in err, err
    assert not (tmp_path / "ok.exr").exists()


def test_one_failed_output_keeps_the_others(tmp_path, monkeypatch):
    def no_png(*a, **kw):
        raise OSError(28, "No space left on device (simulated)")
    monkeypatch.setattr(run, "write_png", no_png)
    res = run.render("scenes/point-plane.toml", tmp_path / "x.exr", passes=2, photons_per_pass=2000, resolution=(8, 8))
    assert set(res.failed) == {"png"} and "No space left" in res.failed["png"]
    assert {"exr", "checkpoint", "jsonl", "json"} <= set(res.files)
    assert all(Path(p).stat().st_size > 0 for p in res.files.values())


def test_second_render_to_the_same_output_is_refused(tmp_path):
    files = OutputSet.for_output(tmp_path / "x.exr")
    files.check()
    with run.OutputLock(files.lock):
        p = subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", "scenes/point-plane.toml", "-o",
                            str(tmp_path / "x.exr"), *FAST], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert p.returncode == 2 and "another render is writing this output set" in p.stderr, p.stderr
    assert cli(tmp_path, "-o", str(tmp_path / "x.exr")) == 0      # the lock went with its holder


def test_a_killed_render_leaves_no_lock_behind(tmp_path):
    """SIGKILL in the middle: the OS drops the flock, so the next render to the same output runs."""
    p = subprocess.Popen([sys.executable, "-m", "ppm_cl.cli", "render", "scenes/point-plane.toml", "-o",
                          str(tmp_path / "x.exr"), "--passes", "500", "--photons-per-pass", "2000",
                          "--resolution", "8x8", "-q"], cwd=ROOT)
    deadline = time.time() + 60
    while not (tmp_path / "x.jsonl").exists() and time.time() < deadline:
        time.sleep(0.1)
    p.kill()
    p.wait()
    assert cli(tmp_path, "-o", str(tmp_path / "x.exr")) == 0


def test_output_set_paths():
    s = OutputSet.for_output("out/a.b.exr")
    assert (s.exr.name, s.png.name, s.jsonl.name, s.checkpoint.name) == ("a.b.exr", "a.b.png", "a.b.jsonl", "a.b.ckpt.npz")
    with pytest.raises(OutputError, match="not '.tif'"):
        OutputSet.for_output("x.tif")


def test_blind_pixels_are_covered_and_photonless():
    """outputs.blind_pixels: covered and no photon in any pass, whatever their direct terms (emission
    seen, the shadow rays' light: those count by their own spread in the mean error). Fails if the
    direct terms still exclude pixels (the former rule) or uncovered pixels count."""
    import numpy as np

    from ppm_cl.outputs import blind_pixels
    from ppm_cl.progressive import ProgressiveState
    rng = np.random.default_rng(4)
    n = 5000
    st = ProgressiveState.new(np.ones(n), np.ones(n))
    st.n_valid = rng.integers(0, 3, n).astype(float)
    st.s_count = rng.integers(0, 3, n) * rng.random(n)
    st.direct_sum = rng.random((n, 3)) * (rng.random((n, 3)) < 0.2)

    class R:
        state = st
    want = (st.n_valid > 0) & (st.s_count == 0)
    assert want.any() and not want.all() and (want & np.any(st.direct_sum != 0, axis=1)).any()
    assert np.array_equal(blind_pixels(R), want)
    st.s_count = st.s_count + 1.0                  # every pixel has a photon: none is blind
    assert not blind_pixels(R).any()
