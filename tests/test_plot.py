"""Tests of ppm_cl.plot on synthetic render logs."""
from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

from ppm_cl.film import JsonlLog, write_exr
from ppm_cl.plot import LUMINANCE, PlotError, fit_slope, load_log, luminance, plot_log

REF_VALUE = np.array([0.5, 0.4, 0.3])
PROBES = [(1, 2), (5, 3), (7, 0)]


def _summary(scale: float, target: float | None = 0.05) -> dict:
    return {"mean": scale, "median": 0.8 * scale, "p95": 3 * scale, "max": 10 * scale,
            "target": target, "metric": "mean", "relative": True}


def _write_log(path, passes: int = 12, with_actual: bool = True, header: bool = True):
    with JsonlLog(path) as log:
        if header:
            log.write({"header": {"scene": "scenes/cornell.json", "device": {"name": "pocl cpu"}}})
        for k in range(1, passes + 1):
            photons = 100_000 * k
            err = 2.0 * (photons / 1e5) ** (-1 / 3)
            record = {"pass": k, "photons": photons, "time": 0.3 * k, "mean_radius": 0.01 * k ** -0.1,
                      "laplacian_radius": None,
                      "error": _summary(err), "bias": _summary(0.3 * err), "noise": _summary(0.9 * err),
                      "probes": []}
            if with_actual:
                record["actual"] = {"mean": 0.6 * err, "rmse": 0.9 * err}
            for i, (x, y) in enumerate(PROBES):
                offset = err * (0.2 + 0.1 * i)
                probe = {"x": x, "y": y, "L": list(REF_VALUE + offset), "bound": [err] * 3,
                         "bias": [0.3 * err] * 3, "noise": [0.9 * err] * 3}
                if k == 1 and i == 2:
                    probe["L"] = None  # nulls are gaps
                record["probes"].append(probe)
            if k == 3:
                record["error"]["mean"] = float("nan")  # written as null
            log.write(record)
    return path


def _png_size(path) -> tuple[int, int]:
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    inp.close()
    return spec.width, spec.height


def test_plot_without_reference(tmp_path):
    log = _write_log(tmp_path / "render.jsonl")
    out = plot_log(log, tmp_path / "plot.png")
    assert out == tmp_path / "plot.png"
    assert out.stat().st_size > 5000
    width, height = _png_size(out)
    assert 600 <= width <= 1600 and 300 <= height <= 900


def test_plot_with_reference_and_default_output(tmp_path):
    log = _write_log(tmp_path / "render.jsonl")
    reference = tmp_path / "ref.exr"
    write_exr(reference, {"rgb": np.broadcast_to(REF_VALUE, (4, 8, 3)).copy()}, {"spp": 1024})
    out = plot_log(log, reference=reference, probes=[(5, 3)])
    assert out == tmp_path / "render-error.png" and out.stat().st_size > 5000   # not the preview render.png


def test_plot_minimal_log(tmp_path):
    """No header, no probes, no actual error, no target: still a plot (left panel only)."""
    log = tmp_path / "min.jsonl"
    with JsonlLog(log) as f:
        for k in range(1, 4):
            f.write({"pass": k, "photons": 1000 * k, "error": {"mean": 1.0 / k, "target": None}})
    out = plot_log(log, tmp_path / "min.png")
    assert out.stat().st_size > 2000


def test_no_data_lines_is_a_clear_error(tmp_path):
    log = tmp_path / "empty.jsonl"
    with JsonlLog(log) as f:
        f.write({"header": {"scene": "box"}})
    with pytest.raises(PlotError, match=r"empty\.jsonl: no data lines"):
        plot_log(log, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()

    log.write_text("")
    with pytest.raises(PlotError, match="no data lines"):
        plot_log(log)
    with pytest.raises(PlotError, match="does not exist"):
        plot_log(tmp_path / "missing.jsonl")


def test_bad_probe_or_reference(tmp_path):
    log = _write_log(tmp_path / "render.jsonl")
    with pytest.raises(PlotError, match=r"probe pixel \(9, 9\) is not in the log"):
        plot_log(log, probes=[(9, 9)])
    small = tmp_path / "small.exr"
    write_exr(small, {"rgb": np.zeros((2, 2, 3))})
    with pytest.raises(PlotError, match="outside the 2x2 reference"):
        plot_log(log, reference=small)
    no_rgb = tmp_path / "norgb.exr"
    write_exr(no_rgb, {"radius": np.zeros((8, 8))})
    with pytest.raises(PlotError, match=r"norgb\.exr.*missing layer\(s\) rgb"):
        plot_log(log, reference=no_rgb)


def test_load_log_and_slope(tmp_path):
    header, records = load_log(_write_log(tmp_path / "render.jsonl"))
    assert header["scene"] == "scenes/cornell.json" and len(records) == 12
    assert records[2]["error"]["mean"] is None

    photons = np.array([1e5 * k for k in range(1, 13)])
    values = 2.0 * (photons / 1e5) ** (-1 / 3)
    values[0] = 100.0  # first half is ignored
    values[8] = np.nan  # as are missing values
    assert fit_slope(photons, values) == pytest.approx(-1 / 3)
    assert fit_slope(photons[:2], values[:2]) is None


def test_luminance():
    assert luminance([1.0, 1.0, 1.0]) == pytest.approx(1.0)
    assert luminance([0.0, 1.0, 0.0]) == pytest.approx(0.7152)
    assert np.isnan(luminance(None)) and np.isnan(luminance([1.0, None, 0.0]))
    assert LUMINANCE.sum() == pytest.approx(1.0)


def test_skipped_records_leave_no_gaps(tmp_path):
    """Passes whose record skipped the estimate (record_spacing: pass, photons, time only) are left
    out of the curves, which join the recorded passes instead of breaking at every skipped one."""
    from matplotlib.figure import Figure

    from ppm_cl.plot import _draw_error_panel
    path = tmp_path / "sparse.jsonl"
    with JsonlLog(path) as log:
        for k in range(1, 31):
            rec = {"pass": k, "photons": 1000 * k, "time": 0.1 * k}
            if k <= 8 or k % 3 == 0:
                rec.update(error=_summary(k ** -0.3), bias=_summary(0.3 * k ** -0.3), noise=_summary(0.9 * k ** -0.3))
            else:
                rec["estimate_skipped"] = True
            log.write(rec)
    _, records = load_log(path)
    ax = Figure().add_subplot(1, 1, 1)
    _draw_error_panel(ax, records)
    line = ax.get_lines()[0]                     # the estimated mean
    full = [r["pass"] for r in records if "error" in r]
    assert list(np.asarray(line.get_xdata()) / 1000) == full and np.isfinite(line.get_ydata()).all()
    assert plot_log(path, tmp_path / "sparse.png").stat().st_size > 5000
