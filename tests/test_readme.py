"""The README says what the code does: its Python snippet runs as written (only made smaller), and
its step table names modules that exist."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_python_snippet_runs(tmp_path, monkeypatch):
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    small = code.replace("passes=32, photons_per_pass=100_000", "passes=3, photons_per_pass=5_000, resolution=(16, 12)")
    assert small != code                                   # the snippet still has the call this shrinks
    monkeypatch.chdir(ROOT)
    small = small.replace('output="out/pp.exr"', f'output={str(tmp_path / "pp.exr")!r}')
    env: dict = {}
    exec(compile(small, "README.md", "exec"), env)        # a NameError or a wrong keyword fails here
    assert env["res"].image.shape == (12, 16, 3) and (tmp_path / "pp.png").exists()


def test_step_table_names_real_files():
    cells = re.findall(r"`((?:ppm_cl|cl)/[\w/.]+)`", README)
    assert len(cells) > 15
    for path in cells:
        assert (ROOT / path).exists(), path
