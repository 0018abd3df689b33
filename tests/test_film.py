"""Tests of ppm_cl.film: EXR layers and metadata, atomic writes, sRGB preview, JSON-lines log."""
from __future__ import annotations

import json
import math

import numpy as np
import OpenImageIO as oiio
import pytest

from ppm_cl import film
from ppm_cl.film import FilmError, JsonlLog, read_exr, read_jsonl, srgb_encode, write_exr, write_png

H, W = 5, 7


def _layers(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "rgb": rng.random((H, W, 3), dtype=np.float32) * 10,
        "radius": rng.random((H, W), dtype=np.float32) * 1e-3,
        "bias": rng.random((H, W, 3), dtype=np.float32) * 1e-6,  # below HALF's resolution
    }


META = {"scene": "cornell", "passes": 12, "target": 0.05, "device": {"name": "pocl", "units": 2},
        "probes": [[1, 2], [3, 4]], "done": True}


def _channels(path) -> list[str]:
    inp = oiio.ImageInput.open(str(path))
    try:
        spec = inp.spec()
        assert spec.format == oiio.FLOAT
        return list(spec.channelnames)
    finally:
        inp.close()


def test_exr_round_trip(tmp_path):
    path = tmp_path / "img.exr"
    layers = _layers()
    write_exr(path, layers, META)

    assert sorted(_channels(path)) == sorted(["R", "G", "B", "radius", "bias.R", "bias.G", "bias.B"])
    back, meta = read_exr(path)
    assert set(back) == {"rgb", "radius", "bias"}
    for name, array in layers.items():
        assert back[name].shape == array.shape
        assert back[name].dtype == np.float32
        np.testing.assert_array_equal(back[name], array)  # FLOAT: exact
    assert meta == META

    inp = oiio.ImageInput.open(str(path))
    assert inp.spec().getattribute("ppmcl:scene") == "cornell"
    assert json.loads(inp.spec().getattribute("ppmcl:device")) == META["device"]
    inp.close()

    sidecar = json.loads((tmp_path / "img.json").read_text())
    assert sorted(sidecar.pop("channels")) == sorted(_channels(path))
    assert sidecar == META


def test_single_channel_hw1_and_no_metadata(tmp_path):
    path = tmp_path / "one.exr"
    write_exr(path, {"count": np.ones((H, W, 1))})
    back, meta = read_exr(path)
    assert _channels(path) == ["count"]
    assert back["count"].shape == (H, W)
    assert meta == {}


def test_read_by_name_not_position(tmp_path):
    """A file whose channels are in an unusual order (and with a foreign name) is regrouped by name."""
    path = tmp_path / "shuffled.exr"
    names = ["bias.B", "radius", "G", "bias.R", "B", "extra", "bias.G", "R"]
    pixels = np.zeros((H, W, len(names)), np.float32)
    for i, name in enumerate(names):
        pixels[:, :, i] = i + 1
    spec = oiio.ImageSpec(W, H, len(names), oiio.FLOAT)
    spec.channelnames = tuple(names)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(pixels)
    out.close()

    layers, _ = read_exr(path)
    value = {name: i + 1 for i, name in enumerate(names)}
    np.testing.assert_array_equal(layers["rgb"][0, 0], [value["R"], value["G"], value["B"]])
    np.testing.assert_array_equal(layers["bias"][2, 3], [value["bias.R"], value["bias.G"], value["bias.B"]])
    assert layers["radius"][1, 1] == value["radius"]
    assert layers["extra"][4, 6] == value["extra"]


def test_missing_channel_and_required_layer(tmp_path):
    path = tmp_path / "partial.exr"
    spec = oiio.ImageSpec(W, H, 2, oiio.FLOAT)
    spec.channelnames = ("noise.R", "noise.G")
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_image(np.zeros((H, W, 2), np.float32))
    out.close()
    with pytest.raises(FilmError, match=r"partial\.exr.*'noise'.*noise\.B"):
        read_exr(path)

    write_exr(path, {"radius": np.zeros((H, W))})
    with pytest.raises(FilmError, match=r"missing layer\(s\) rgb"):
        read_exr(path, required=["rgb"])


def test_write_errors(tmp_path):
    with pytest.raises(FilmError, match="shape mismatch.*'radius'"):
        write_exr(tmp_path / "a.exr", {"rgb": np.zeros((H, W, 3)), "radius": np.zeros((H + 1, W))})
    with pytest.raises(FilmError, match="does not exist"):
        write_exr(tmp_path / "nowhere" / "a.exr", {"rgb": np.zeros((H, W, 3))})
    with pytest.raises(FilmError, match=r"\(H, W\) or \(H, W, 3\)"):
        write_exr(tmp_path / "a.exr", {"bias": np.zeros((H, W, 4))})
    with pytest.raises(FilmError, match="must be \\(H, W, 3\\)"):
        write_exr(tmp_path / "a.exr", {"rgb": np.zeros((H, W))})
    with pytest.raises(FilmError, match="reserved"):
        write_exr(tmp_path / "a.exr", {"bias.R": np.zeros((H, W))})
    with pytest.raises(FilmError, match="no layers"):
        write_exr(tmp_path / "a.exr", {})
    with pytest.raises(FilmError, match="does not exist"):
        read_exr(tmp_path / "absent.exr")
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_keeps_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "img.exr"
    first = _layers(1)
    write_exr(path, first, {"pass": 1})

    def broken_writer(target, *args, **kwargs):
        target.write_bytes(b"half an EXR")  # a partial temp file, then the failure
        raise OSError("disk full")

    monkeypatch.setattr(film, "_oiio_write", broken_writer)
    with pytest.raises(OSError, match="disk full"):
        write_exr(path, _layers(2), {"pass": 2})
    with pytest.raises(OSError, match="disk full"):
        write_png(tmp_path / "img.png", np.zeros((H, W, 3)))
    monkeypatch.undo()

    back, meta = read_exr(path)
    np.testing.assert_array_equal(back["rgb"], first["rgb"])
    assert meta == {"pass": 1}
    assert json.loads((tmp_path / "img.json").read_text())["pass"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["img.exr", "img.json"]  # no temp left


def test_srgb_encode_matches_formula():
    x = np.array([0.0, 0.001, 0.0031308, 0.01, 0.18, 0.5, 1.0])
    expected = [12.92 * v if v <= 0.0031308 else 1.055 * v ** (1 / 2.4) - 0.055 for v in x]
    np.testing.assert_allclose(srgb_encode(x), expected, rtol=1e-12)
    assert srgb_encode(1.0) == pytest.approx(1.0)
    assert srgb_encode(0.18) == pytest.approx(0.4613561, abs=1e-6)
    # continuous at the knee
    assert srgb_encode(0.0031308) == pytest.approx(srgb_encode(0.0031308 + 1e-12), abs=1e-6)


def test_write_png_values(tmp_path):
    linear = np.array([[[0.0, 0.0031308, 0.18], [0.5, 1.0, 4.0]],
                       [[-1.0, np.nan, 0.045], [0.25, 0.25, 0.25]]])
    path = write_png(tmp_path / "p.png", linear, exposure=1.0)
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    assert (spec.width, spec.height, spec.nchannels, spec.format) == (2, 2, 3, oiio.UINT8)
    got = inp.read_image(0, 0, 0, 3, oiio.UINT8)
    inp.close()
    scaled = np.nan_to_num(linear * 2.0)
    enc = np.where(scaled <= 0.0031308, 12.92 * scaled, 1.055 * np.abs(scaled) ** (1 / 2.4) - 0.055)
    expected = np.round(np.clip(enc, 0, 1) * 255).astype(np.uint8)
    np.testing.assert_array_equal(got, expected)
    assert got[0, 1, 2] == 255 and got[1, 0, 0] == 0 and got[1, 0, 1] == 0  # clamp, NaN -> black

    write_png(tmp_path / "grey.png", np.full((3, 4), 0.5))
    with pytest.raises(FilmError, match="grey2"):
        write_png(tmp_path / "grey2.png", np.zeros((3, 4, 2)))


def test_jsonl_nan_to_null_round_trip(tmp_path):
    path = tmp_path / "log.jsonl"
    with JsonlLog(path) as log:
        log.write({"header": {"scene": "box"}})
        log.write({"pass": 1, "error": {"mean": float("nan"), "max": float("inf")},
                   "photons": np.int64(1000), "L": np.array([1.0, np.nan, -np.inf], np.float32)})
        assert path.read_text().count("\n") == 2  # flushed line by line
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    records = read_jsonl(path)
    assert records == [{"header": {"scene": "box"}},
                       {"pass": 1, "error": {"mean": None, "max": None}, "photons": 1000,
                        "L": [1.0, None, None]}]


def test_jsonl_append_resume_and_truncated_line(tmp_path):
    path = tmp_path / "log.jsonl"
    with JsonlLog(path, fsync=True) as log:
        log.write({"pass": 1})
        log.write({"pass": 2})
    with open(path, "a") as f:
        f.write('{"pass": 3, "err')  # a crash mid-line
    assert [r["pass"] for r in read_jsonl(path)] == [1, 2]

    with JsonlLog(path, append=True) as log:
        log.write({"pass": 3})
    assert [r["pass"] for r in read_jsonl(path)] == [1, 2, 3]

    with JsonlLog(path) as log:  # append=False starts over
        log.write({"pass": 1})
    assert read_jsonl(path) == [{"pass": 1}]

    log = JsonlLog(path, append=True)
    log.close()
    with pytest.raises(FilmError, match="closed"):
        log.write({"pass": 9})


def test_jsonl_errors(tmp_path):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"pass": 1}\nnot json\n{"pass": 3}\n')
    with pytest.raises(FilmError, match=r"bad\.jsonl: line 2"):
        read_jsonl(bad)
    with pytest.raises(FilmError, match="does not exist"):
        read_jsonl(tmp_path / "missing.jsonl")
    with pytest.raises(FilmError, match="does not exist"):
        JsonlLog(tmp_path / "no" / "log.jsonl")
    with pytest.raises(FilmError, match="not JSON-able"):
        with JsonlLog(tmp_path / "x.jsonl") as log:
            log.write({"obj": object()})


def test_to_jsonable():
    assert film.to_jsonable({1: (np.float32(2.5), np.bool_(True), math.nan)}) == {"1": [2.5, True, None]}
