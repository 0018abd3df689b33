"""Start-up (issue 15, docs/performance.md): what a render imports. A 1-pass render imports no
scipy at all (the bound needs two passes) and no numpy.ma; a longer one only scipy.special, at start-up, before the
first pass (so that no pass's time includes it); none imports matplotlib without sensors. A top-level
``from scipy import stats`` creeping back into a module on the render's path fails here."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

PROBE = """
import importlib, json, sys
import ppm_cl.cli
R = importlib.import_module("ppm_cl.render").Renderer
seen = {}
real = R.step
def step(self):
    seen.setdefault("before_first_pass", sorted(m for m in sys.modules if m.startswith("scipy.")))
    return real(self)
R.step = step
rc = ppm_cl.cli.main(sys.argv[1:])
mods = sorted(m for m in sys.modules if m.split(".")[0] in ("scipy", "matplotlib") or m == "numpy.ma")
print(json.dumps({"rc": rc, "mods": mods, **seen}))
"""


def probe(tmp_path, *args) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, "render", str(ROOT / "scenes" / "cornell-caustics.toml"),
                          "-o", str(tmp_path / "x"), "-q", "--resolution", "16x12", "--photons-per-pass", "2000",
                          *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_one_pass_render_imports_no_scipy(tmp_path):
    """... nor numpy.ma (20-25 ms), which np.percentile imports through np.unique: the summaries
    use estimate.percentiles."""
    r = probe(tmp_path, "--passes", "1")
    assert r["rc"] == 0 and r["mods"] == [], r["mods"]


@pytest.mark.parametrize("stop", [["--passes", "3"], ["--max-time", "0.5"]])
def test_a_longer_render_imports_scipy_special_before_its_first_pass(tmp_path, stop):
    r = probe(tmp_path, *stop)
    tops = {m for m in r["mods"] if m.count(".") == 1}
    assert r["rc"] == 0 and "scipy.special" in tops and not tops & {"scipy.stats", "scipy.ndimage", "scipy.optimize"}, tops
    assert not any(m.startswith("matplotlib") for m in r["mods"])
    assert "scipy.special" in r["before_first_pass"]
