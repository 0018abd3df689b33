"""Interruption and resume lose nothing.

(a) ``ppm-cl render`` in a subprocess is interrupted with SIGINT / SIGTERM at a seeded random
    moment after it has started passing (the .jsonl has >= k data lines, k random, plus a random
    sub-pass delay). It must exit 130 / 143 and leave the EXR, PNG, JSONL and checkpoint; then
    ``--resume CKPT -o OUT.exr`` runs to completion, and the EXR's ``rgb`` and error layers (every
    layer, in fact) must be bit-identical to an uninterrupted run of the same command, and the
    JSONL must hold passes 1..N exactly once each.
(b) Checkpoint atomicity: a save that dies mid-write leaves the previous checkpoint intact and
    loadable.
(c) A missing, truncated or garbage checkpoint gives a clear error naming the file (from Python
    and from the CLI, exit status 2, no traceback).
"""
from __future__ import annotations

import io
import json
import os
import random
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ppm_cl import checkpoint
from ppm_cl.film import read_exr, read_jsonl
from ppm_cl.outputs import layers

ROOT = Path(__file__).resolve().parents[1]
SCENE = "scenes/point-plane.toml"
PASSES = 40
ARGS = [SCENE, "--passes", str(PASSES), "--photons-per-pass", "20000", "--resolution", "64x64",
        "--seed", "3", "--checkpoint-every", "1", "-q"]


def cli(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "ppm_cl.cli", "render", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def run_cli(*args, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def outputs(exr: Path):
    return exr, exr.with_suffix(".png"), exr.with_suffix(".jsonl"), exr.with_suffix(".ckpt.npz")


def data_lines(jsonl: Path) -> int:
    try:
        text = jsonl.read_text()
    except FileNotFoundError:
        return 0
    return sum(1 for line in text.splitlines()[1:] if line.endswith("}"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run."""
    exr = tmp_path_factory.mktemp("ref") / "x.exr"
    p = run_cli(*ARGS, "-o", str(exr))
    assert p.returncode == 0, p.stderr
    layers, meta = read_exr(exr)
    assert meta["passes"] == PASSES
    return layers


@pytest.mark.parametrize("sig, code, seed", [(signal.SIGINT, 130, 11), (signal.SIGTERM, 143, 12)])
def test_interrupt_then_resume_is_bit_identical(tmp_path, reference, sig, code, seed):
    rng = random.Random(seed)
    wait_lines = rng.randint(1, 20)          # leaves >= 20 of the 40 passes to run after the signal
    delay = rng.uniform(0.0, 0.03)           # lands anywhere inside a pass (a pass takes ~25 ms)
    exr = tmp_path / "x.exr"
    exr_, png, jsonl, ckpt = outputs(exr)
    proc = cli(*ARGS, "-o", str(exr))
    try:
        t0 = time.monotonic()
        while data_lines(jsonl) < wait_lines:
            assert proc.poll() is None, f"render ended before the signal: {proc.communicate()}"
            assert time.monotonic() - t0 < 120, "render did not start passing"
            time.sleep(0.002)
        time.sleep(delay)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, err
    assert "Traceback" not in err, err
    assert f"interrupted by {sig.name}" in err and "--resume" in err, err
    for f in (exr, png, jsonl, ckpt):
        assert f.is_file() and f.stat().st_size > 0, f
    assert not ckpt.with_name(ckpt.name + ".tmp").exists()
    _, meta = read_exr(exr)
    done = meta["passes"]
    assert meta["stop_reason"] == f"interrupted:{sig.name}"
    assert wait_lines <= done < PASSES
    assert [r["pass"] for r in read_jsonl(jsonl)[1:]] == list(range(1, done + 1))

    p = run_cli("--resume", str(ckpt), "-o", str(exr), "-q")
    assert p.returncode == 0, p.stderr
    layers, meta = read_exr(exr)
    assert meta["passes"] == PASSES and meta["stop_reason"] == "passes"
    recs = read_jsonl(jsonl)
    assert "header" in recs[0] and all("header" not in r for r in recs[1:])
    assert [r["pass"] for r in recs[1:]] == list(range(1, PASSES + 1))       # nothing lost, nothing twice
    for name in ("rgb", "error", "error_Y", "bias", "noise"):
        assert np.array_equal(layers[name], reference[name], equal_nan=True), name
    assert set(layers) == set(reference)
    for name in layers:                                                      # and every other layer
        assert np.array_equal(layers[name], reference[name], equal_nan=True), name


# --- (b) atomicity -------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small_renderer():
    from ppm_cl.render import Renderer
    return Renderer(ROOT / SCENE, resolution=(16, 16), photons_per_pass=2000, passes=6, seed=4)


def test_checkpoint_crash_mid_write_keeps_previous(tmp_path, small_renderer, monkeypatch):
    r = small_renderer
    ck = tmp_path / "c.ckpt.npz"
    r.step(), r.step()
    checkpoint.save(r, ck)
    good = ck.read_bytes()
    saved = {k: np.copy(v) for k, v in r.state.arrays().items()}
    r.step()

    real = checkpoint.write_npz

    def dying_savez(f, *a, **kw):        # writes a real partial archive, then "crashes"
        buf = io.BytesIO()
        real(buf, *a, **kw)
        f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
        raise OSError(28, "No space left on device (simulated)")

    monkeypatch.setattr(checkpoint, "write_npz", dying_savez)
    with pytest.raises(OSError, match="simulated"):
        checkpoint.save(r, ck)
    monkeypatch.undo()
    assert ck.read_bytes() == good                       # the previous checkpoint is untouched
    back = checkpoint.load(ck, device=r.device)
    assert back.state.passes == 2
    for k, v in saved.items():
        assert np.array_equal(back.state.arrays()[k], v), k
    assert not list(tmp_path.glob(".*.tmp"))               # the half-written temporary is removed
    # and the next successful save replaces the checkpoint
    checkpoint.save(r, ck)
    assert checkpoint.load(ck, device=r.device).state.passes == 3


def test_checkpoint_killed_mid_write_keeps_previous(tmp_path):
    """A process killed (SIGKILL) inside the archive write: the real thing, not a monkeypatch."""
    ck = tmp_path / "c.ckpt.npz"
    script = f"""
import os, signal, numpy as np
from ppm_cl import checkpoint
from ppm_cl.render import Renderer
r = Renderer({str(ROOT / SCENE)!r}, resolution=(16, 16), photons_per_pass=2000, seed=4)
r.step()
checkpoint.save(r, {str(ck)!r})
def savez(f, *a, **kw):
    f.write(b"PK\\x03\\x04 partial")
    f.flush()
    os.kill(os.getpid(), signal.SIGKILL)
checkpoint.write_npz = savez
r.step()
checkpoint.save(r, {str(ck)!r})
"""
    p = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == -signal.SIGKILL, p.stderr
    assert checkpoint.load(ck).state.passes == 1


# --- (c) bad checkpoints -------------------------------------------------------------------

def _corrupt(tmp_path, good: Path) -> dict[str, Path]:
    data = good.read_bytes()
    cases = {"missing": tmp_path / "missing.ckpt.npz"}
    (cases.setdefault("truncated", tmp_path / "truncated.ckpt.npz")).write_bytes(data[: len(data) // 3])
    (cases.setdefault("garbage", tmp_path / "garbage.ckpt.npz")).write_bytes(b"this is not a checkpoint\n" * 10)
    (cases.setdefault("empty", tmp_path / "empty.ckpt.npz")).write_bytes(b"")
    (cases.setdefault("directory", tmp_path / "directory.ckpt.npz")).mkdir()
    with zipfile.ZipFile(good) as zin:                            # a valid archive with an array missing
        with zipfile.ZipFile(cases.setdefault("no_state", tmp_path / "no_state.ckpt.npz"), "w") as zout:
            for n in zin.namelist():
                if n != "s_ll.npy":
                    zout.writestr(n, zin.read(n))
    with zipfile.ZipFile(good) as zin:                            # meta that is not JSON
        with zipfile.ZipFile(cases.setdefault("bad_meta", tmp_path / "bad_meta.ckpt.npz"), "w") as zout:
            for n in zin.namelist():
                if n == "__meta__.npy":
                    buf = io.BytesIO()
                    np.save(buf, np.array("{not json"))
                    zout.writestr(n, buf.getvalue())
                else:
                    zout.writestr(n, zin.read(n))
    def rewrite_meta(name, change):                               # a valid archive, meta edited
        with zipfile.ZipFile(good) as zin, zipfile.ZipFile(cases.setdefault(name, tmp_path / f"{name}.ckpt.npz"), "w") as zout:
            for n in zin.namelist():
                b = zin.read(n)
                if n == "__meta__.npy":
                    meta = json.loads(str(np.load(io.BytesIO(b))))
                    change(meta)
                    buf = io.BytesIO()
                    np.save(buf, np.array(json.dumps(meta)))
                    b = buf.getvalue()
                zout.writestr(n, b)
    rewrite_meta("no_options", lambda m: m.pop("options"))
    rewrite_meta("wrong_resolution", lambda m: m["options"].__setitem__("resolution", [32, 32]))
    crc = bytearray(data)                                         # one flipped byte inside an array
    crc[data.find(b"s_ll.npy") + 400] ^= 0xFF
    (cases.setdefault("bad_crc", tmp_path / "bad_crc.ckpt.npz")).write_bytes(bytes(crc))
    plain = tmp_path / "plain.npz"                                # an npz that is no checkpoint at all
    np.savez(plain, a=np.zeros(3))
    cases["not_a_checkpoint"] = plain
    return cases


@pytest.fixture(scope="module")
def bad_checkpoints(tmp_path_factory, small_renderer):
    d = tmp_path_factory.mktemp("bad")
    good = d / "good.ckpt.npz"
    checkpoint.save(small_renderer, good)
    return _corrupt(d, good)


CASES = ["missing", "truncated", "garbage", "empty", "directory", "no_state", "bad_meta", "no_options",
         "wrong_resolution", "bad_crc", "not_a_checkpoint"]
@pytest.mark.parametrize("case", CASES)
def test_bad_checkpoint_python_error_names_file(bad_checkpoints, small_renderer, case):
    from ppm_cl import checkpoint
    path = bad_checkpoints[case]
    with pytest.raises(ValueError) as e:
        checkpoint.load(path, device=small_renderer.device)
    assert str(path) in str(e.value)


def test_bad_checkpoint_cli(bad_checkpoints, tmp_path):
    """Exit status 2 and one line naming the file, for every bad checkpoint (one process: fast)."""
    script = f"""
import json, sys, contextlib, io
from ppm_cl.cli import main
res = {{}}
for case, path in json.loads(sys.argv[1]).items():
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            rc = main(["render", "--resume", path, "-o", {str(tmp_path / 'o.exr')!r}, "-q"])
        except BaseException as e:
            rc = "raised " + type(e).__name__ + ": " + str(e)
    res[case] = [rc, err.getvalue()]
print(json.dumps(res))
"""
    cases = {c: str(bad_checkpoints[c]) for c in CASES}
    p = subprocess.run([sys.executable, "-c", script, json.dumps(cases)], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.splitlines()[-1])
    for case, (rc, err) in res.items():
        assert rc == 2, (case, rc, err)
        assert err.startswith("ppm-cl: ") and cases[case] in err and "Traceback" not in err, (case, err)


# --- resume in every mode, in process -------------------------------------------------------

@pytest.mark.parametrize("mode, schedule, extra", [
    ("sppm", "pppm", {}), ("ppm", "ppm", {}), ("sppm", "ppm", {}), ("ppm", "pppm", {}),
    ("sppm", "pppm", {"samples": "pooled", "relative": True, "metric": "p95", "channel": "rgb"}),
    ("sppm", "pppm", {"estimate_error": False}),
    # the adaptive radius: the checkpoint (pass 3) falls inside a block of 2, so the resumed
    # render must carry the frozen per-pixel scale and the sums it is recomputed from
    ("sppm", "pppm", {"adaptive_radius": True, "block_passes": 2}),
])
def test_resume_bit_identical_every_mode(tmp_path, device, mode, schedule, extra):
    """N passes straight == k passes, checkpoint, a new Renderer from it, N - k passes. ppm mode's
    fixed hitpoints are recomputed from pass 0's random numbers on resume."""
    from ppm_cl.render import Renderer
    extra = {k: v for k, v in extra.items() if k != "samples" or _has_option("samples")}
    kw = dict(resolution=(16, 16), photons_per_pass=2000, seed=9, mode=mode, radius_schedule=schedule, **extra)
    a = Renderer(ROOT / SCENE, device=device, **kw)
    for _ in range(6):
        a.step()
    b = Renderer(ROOT / SCENE, device=device, **kw)
    for _ in range(3):
        b.step()
    checkpoint.save(b, tmp_path / "c.ckpt.npz")
    c = checkpoint.load(tmp_path / "c.ckpt.npz", device=device)
    assert c.options == b.options
    for _ in range(3):
        c.step()
    for k, v in a.state.arrays().items():
        assert np.array_equal(v, c.state.arrays()[k]), k
    if kw.get("estimate_error", True):
        la, lc = layers(a), layers(c)
        for name in la:
            assert np.array_equal(la[name], lc[name], equal_nan=True), name


def _has_option(name):
    from dataclasses import fields
    from ppm_cl.render import RenderOptions
    return name in {f.name for f in fields(RenderOptions)}


# --- the log stays in step with the checkpoint ---------------------------------------------

def test_resume_after_crash_between_checkpoints_does_not_duplicate_log(tmp_path):
    """The state after a crash (SIGKILL, OOM, power) between two checkpoints: the log has passes
    1..6, the checkpoint only 1..4. Resuming must not log passes 5 and 6 twice."""
    exr = tmp_path / "x.exr"
    _, _, jsonl, ckpt = outputs(exr)
    common = [SCENE, "--photons-per-pass", "2000", "--resolution", "16x16", "--seed", "3", "-q", "-o", str(exr)]
    assert run_cli(*common, "--passes", "4").returncode == 0
    old = ckpt.read_bytes()
    assert run_cli("--resume", str(ckpt), "--passes", "6", "-o", str(exr), "-q").returncode == 0
    ckpt.write_bytes(old)                                        # the crash: the pass-6 checkpoint never landed
    p = run_cli("--resume", str(ckpt), "--passes", "8", "-o", str(exr), "-q")
    assert p.returncode == 0, p.stderr
    assert [r["pass"] for r in read_jsonl(jsonl)[1:]] == list(range(1, 9))


MULTI_ENV = {**{k: v for k, v in os.environ.items() if k != "PPM_CL_DEVICE"}, "POCL_DEVICES": "pthread basic"}
def test_resume_multi_device_render_without_device_flag(tmp_path):
    def cli_env(*args):
        return subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", *args], cwd=ROOT, env=MULTI_ENV,
                              capture_output=True, text=True, timeout=120)
    common = [SCENE, "--photons-per-pass", "20000", "--resolution", "32x32", "--seed", "3", "-q", "--device", "all"]
    full, part = tmp_path / "full.exr", tmp_path / "part.exr"
    assert cli_env(*common, "--passes", "6", "-o", str(full)).returncode == 0
    assert cli_env(*common, "--passes", "3", "-o", str(part)).returncode == 0
    p = cli_env("--resume", str(outputs(part)[3]), "--passes", "6", "-o", str(part), "-q")
    assert p.returncode == 0, p.stderr
    a, _ = read_exr(full)
    b, meta = read_exr(part)
    assert len(meta.get("devices", [None, None])) == 2
    for name in ("rgb", "error"):
        assert np.array_equal(a[name], b[name], equal_nan=True), name


def test_final_checkpoint_deflates_what_compresses(tmp_path):
    """checkpoint.write_npz: np.load reads back every array exactly; zeros and constants are
    deflated, noise (which deflate shrinks by a few per cent for most of the write time) is stored.
    A writer that deflates everything (the old np.savez_compressed) or nothing fails here."""
    rng = np.random.default_rng(2)
    arrays = {"__meta__": np.array(json.dumps({"a": 1})), "zeros": np.zeros((300, 4)), "radii": np.full(5000, 0.25),
              "noise": rng.normal(size=(40000, 4)), "counts": rng.integers(0, 30, 20000).astype(np.float64),
              "scalar": np.int64(7), "tiny": np.arange(3.0)}
    path = tmp_path / "c.npz"
    with open(path, "wb") as f:
        checkpoint.write_npz(f, arrays, compress=True)
    with np.load(path) as z:
        assert set(z.files) == set(arrays)
        for k, v in arrays.items():
            assert np.array_equal(z[k], v) and z[k].dtype == np.asarray(v).dtype, k
    with zipfile.ZipFile(path) as zf:
        how = {i.filename[:-4]: i.compress_type for i in zf.infolist()}
    assert how["noise"] == zipfile.ZIP_STORED
    assert all(how[k] == zipfile.ZIP_DEFLATED for k in ("zeros", "radii", "counts")), how
    with open(tmp_path / "plain.npz", "wb") as f:
        checkpoint.write_npz(f, arrays, compress=False)
    with zipfile.ZipFile(tmp_path / "plain.npz") as zf:
        assert {i.compress_type for i in zf.infolist()} == {zipfile.ZIP_STORED}
