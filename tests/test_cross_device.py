"""Cross-device agreement on the CPU: PoCL exposes two devices when ``POCL_DEVICES="pthread basic"``
is set before it loads (so every render runs in a subprocess with that environment).

* Different devices, different seeds: the images must agree within their own error bounds,
  not bitwise. Per pixel, with both renders at confidence 0.99,
  ``|Y_a - Y_b| <= sqrt(noise_a^2 + noise_b^2)`` (the two noise half-widths combined as for a
  difference of independent estimates; both renders use the same fixed radius, so they share the
  bias and the difference is pure noise). A pixel fails with probability about 1 % if the bounds
  hold (measured: 0.2-0.4 %, the bound is conservative); the test allows
  ``binom.ppf(1 - 1e-6, n, 0.01)`` failing pixels out of the n covered ones (29 of 1024, 2.8 %).
  Power, measured at these settings: a 25 % brighter light on one device fails 17-19 % of the
  pixels; a 5 % one is not detectable per pixel (0.6 %).
* Same seed, same device: bit-identical, on each device.
* Same seed, different devices: reported (bitwise equal on PoCL 3.0's pthread vs basic), not required.

Each render is tiny: 32x32, 8 passes x 20000 photons, ~1-3 s per device including start-up.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from ppm_cl.constants import LUMINANCE_WEIGHTS

ROOT = Path(__file__).resolve().parents[1]
ENV = {k: v for k, v in os.environ.items() if k != "PPM_CL_DEVICE"}
ENV["POCL_DEVICES"] = "pthread basic"
SPECS = ("pthread", "basic")
SEEDS = {"pthread": (11, 11, 5), "basic": (12, 12, 5)}      # (cross-device, its repeat, shared seed)
CONFIDENCE = 0.99
LUMA = np.array(LUMINANCE_WEIGHTS)

ENUMERATE = """
import json
from ppm_cl.device import list_devices
print(json.dumps([[p.name.strip(), d.name.strip()] for _, _, p, d in list_devices()]))
"""

RENDER = textwrap.dedent("""
    import json, sys
    import numpy as np
    from ppm_cl.outputs import layers
    from ppm_cl.render import Renderer
    from ppm_cl.run import loop
    spec, out, seeds = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
    res = {}
    for k, seed in enumerate(seeds):
        r = Renderer("scenes/point-plane.toml", device=spec, resolution=(32, 32), passes=8,
                     photons_per_pass=20000, seed=seed, radius=0.2, confidence=%r,
                     direct_light="photons")     # the photons carry the light the devices compare
        loop(r)
        for name, a in layers(r).items():
            res[f"{k}/{name}"] = a
        res[f"{k}/device"] = np.array(r.device.info["device"])
    np.savez(out, **res)
""" % CONFIDENCE)


def _devices():
    p = subprocess.run([sys.executable, "-c", ENUMERATE], cwd=ROOT, env=ENV, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.splitlines()[-1])


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    devs = _devices()
    names = [d for _, d in devs]
    missing = [s for s in SPECS if not any(s in n.lower() for n in names)]
    if missing:
        pytest.skip(f"POCL_DEVICES='pthread basic' exposes {names}: no {missing} device (not PoCL?)")
    d = tmp_path_factory.mktemp("xdev")
    out = {}
    for spec in SPECS:
        f = d / f"{spec}.npz"
        p = subprocess.run([sys.executable, "-c", RENDER, spec, str(f), json.dumps(SEEDS[spec])], cwd=ROOT,
                           env=ENV, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        with np.load(f) as z:
            runs = [{}, {}, {}]
            for key in z.files:
                k, name = key.split("/", 1)
                runs[int(k)][name] = z[key]
        out[spec] = runs
    return out


def test_two_pocl_devices_are_distinct(renders):
    used = {spec: str(renders[spec][0]["device"]) for spec in SPECS}
    for spec, name in used.items():
        assert name.lower().startswith(spec), used
    assert len(set(used.values())) == 2


def test_devices_agree_within_their_error_bounds(renders):
    a, b = renders["pthread"][0], renders["basic"][0]
    ya, yb = a["rgb"].astype(np.float64) @ LUMA, b["rgb"].astype(np.float64) @ LUMA
    na, nb = a["noise_Y"].astype(np.float64), b["noise_Y"].astype(np.float64)
    covered = (a["photons"] > 0) | (b["photons"] > 0)
    assert covered.sum() > 0.9 * covered.size
    assert np.all(np.isfinite(na[covered])) and np.all(np.isfinite(nb[covered]))
    assert not np.array_equal(a["rgb"], b["rgb"])                 # different seeds: not the same image
    fail = (np.abs(ya - yb) > np.sqrt(na * na + nb * nb)) & covered
    n = int(covered.sum())
    allowed = int(stats.binom.ppf(1 - 1e-6, n, 1 - CONFIDENCE))
    assert fail.sum() <= allowed, f"{fail.sum()} of {n} pixels outside the combined 99 % bound (allowed {allowed})"
    # per RGB channel too, with the RGB noise layers
    for c in range(3):
        d = np.abs(a["rgb"][..., c].astype(np.float64) - b["rgb"][..., c])
        tol = np.hypot(a["noise"][..., c].astype(np.float64), b["noise"][..., c])
        assert ((d > tol) & covered).sum() <= allowed, c


@pytest.mark.parametrize("spec", SPECS)
def test_same_seed_same_device_is_bit_identical(renders, spec):
    first, again = renders[spec][0], renders[spec][1]
    assert set(first) == set(again)
    for name in first:
        assert np.array_equal(first[name], again[name], equal_nan=name != "device"), (spec, name)


def test_same_seed_across_devices_is_close(renders, capsys):
    """Not required to be bitwise; reported. It must at least agree within the bounds."""
    a, b = renders["pthread"][2], renders["basic"][2]
    same = all(np.array_equal(a[n], b[n], equal_nan=True) for n in a if n != "device")
    with capsys.disabled():
        print(f"\n[cross-device] same seed on pthread and basic: {'bitwise identical' if same else 'not bitwise identical'}; "
              f"max |diff| {float(np.nanmax(np.abs(a['rgb'] - b['rgb']))):.3g}")
    tol = np.hypot(a["noise_Y"].astype(np.float64), b["noise_Y"])
    d = np.abs(a["rgb"].astype(np.float64) @ LUMA - b["rgb"].astype(np.float64) @ LUMA)
    assert np.all(d[np.isfinite(tol)] <= tol[np.isfinite(tol)] + 1e-6)
