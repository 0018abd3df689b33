"""Run the round-two robustness cases and print docs/robustness.md's table of them (markdown).

    python scripts/robustness_cases.py > /tmp/cases.md

Each case is a real ``ppm-cl`` command in a scratch folder; the table shows its exit status and
the last line it printed (paths shortened to file names).
"""
from __future__ import annotations

import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--passes", "2", "--photons-per-pass", "2000", "--resolution", "16x16", "-q"]


def main() -> None:
    with tempfile.TemporaryDirectory() as d:
        t = Path(d)
        (t / "folder.exr").mkdir()
        (t / "file").write_text("x")
        scene = ROOT / "scenes/point-plane.toml"
        bad_table = t / "typo.toml"
        bad_table.write_text(scene.read_text() + "\n[render]\nphoton_per_pass = 1000\n")
        away = t / "away.toml"
        away.write_text(scene.read_text().replace("look_at = [0.0, 0.0, 0.0]", "look_at = [0.0, 100.0, 0.0]"))
        ck = t / "c.ckpt.npz"
        subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", str(scene), "-o", str(t / "c.exr"), *FAST,
                        "--checkpoint", str(ck)], cwd=ROOT, capture_output=True)
        edited = t / "edited.toml"
        edited.write_text(scene.read_text())
        changed_ck = t / "s.ckpt.npz"
        subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", str(edited), "-o", str(t / "s.exr"), *FAST],
                       cwd=ROOT, capture_output=True)
        edited.write_text(scene.read_text().replace("albedo = 0.5", "albedo = 0.6"))
        cases = [
            ("`-o x.hdr`", [str(scene), "-o", str(t / "x.hdr"), *FAST]),
            ("`-o folder.exr` (a folder)", [str(scene), "-o", str(t / "folder.exr"), *FAST]),
            ("`-o file/x.exr` (folder cannot be created)", [str(scene), "-o", str(t / "file/x.exr"), *FAST]),
            ("`--checkpoint file/c.npz`", [str(scene), "-o", str(t / "ok.exr"), "--checkpoint", str(t / "file/c.npz"), *FAST]),
            ("`--exposure 1e308`", [str(scene), "-o", str(t / "e.exr"), "--exposure", "1e308", *FAST]),
            ("`[render]` with `photon_per_pass`", [str(bad_table), "-o", str(t / "y.exr"), *FAST]),
            ("`--resume` with a different `--kernel`", ["--resume", str(ck), "-o", str(t / "c.exr"), "--kernel", "box", "-q"]),
            ("`--resume` with a different `--resolution`", ["--resume", str(ck), "-o", str(t / "c.exr"), "--resolution", "8x8", "-q"]),
            ("`--resume` after the scene file changed", ["--resume", str(changed_ck), "-o", str(t / "s.exr"), "-q"]),
            ("`--resume` with a scene argument", [str(scene), "--resume", str(ck), "-o", str(t / "c.exr"), "-q"]),
            ("`--reference` a PNG", [str(scene), "-o", str(t / "r.exr"), "--reference", str(t / "c.png"), *FAST]),
            ("`--reference` of the wrong size", [str(scene), "-o", str(t / "r.exr"), "--reference", str(t / "c.exr"),
                                                 "--passes", "2", "--photons-per-pass", "2000", "--resolution", "8x8", "-q"]),
            ("`--probe 99,99` (outside a 16x16 image)", [str(scene), "-o", str(t / "p.exr"), "--probe", "99,99", *FAST]),
            ("`--probe=-1,-1`", [str(scene), "-o", str(t / "p.exr"), "--probe=-1,-1", *FAST]),
            ("camera sees no light, `--error 0.01`", [str(away), "-o", str(t / "a.exr"), "--error", "0.01",
                                                    "--photons-per-pass", "2000", "--resolution", "16x16", "-q"]),
        ]
        options = [[], ["--passes", "0"], ["--photons-per-pass", "0"], ["--resolution", "0x10"], ["--resolution", "abc"],
                   ["--confidence", "1.5"], ["--error", "-1"], ["--radius", "0"], ["--radius", "nan"],
                   ["--kernel", "gaussian"], ["--laplacian-kernel", "box"], ["--alpha", "1.5"],
                   ["--alpha-laplacian", "0"], ["--max-time", "0"], ["--mode", "x"], ["--radius-schedule", "pppn"],
                   ["--seed", "-1"], ["--seed", "4294967296"], ["--min-passes", "-1"], ["--checkpoint-every", "-1"],
                   ["--max-flagged", "2"], ["--target", "actual"], ["--radius", "1e-12"], ["--radius", "1e19"]]
        cases = [(f"`{' '.join(o)}`", [str(scene), "-o", str(t / "o.exr"), *FAST, *o]) for o in options[1:]] + cases
        print("| input | exit | message |\n|---|---|---|")
        for name, args in cases:
            p = subprocess.run([sys.executable, "-m", "ppm_cl.cli", "render", *args], cwd=ROOT, capture_output=True,
                               text=True, timeout=300)
            last = (p.stderr.strip().splitlines() or [""])[-1]
            last = re.sub(re.escape(str(t)) + r"/", "", last).replace(str(ROOT) + "/", "").replace("|", "\\|")
            print(f"| {name} | {p.returncode} | `{last[:400]}` |")


if __name__ == "__main__":
    main()
