"""Bytes the periodic checkpoints of a cluster render write, for a few ``checkpoint_seconds``.

    python scripts/bench_checkpoints.py --resolution 128x96 --photons 20000 --passes 160 --block 8 \
        --seconds 0 5 120 --json ckpt.json

Each configuration renders ``scenes/smallppm.toml`` (or ``--scene``) on a fresh ``local:N``
cluster with ``checkpoint_every = block`` (every block crosses a multiple of it, as with the
defaults 8 and 8) and the given ``checkpoint_seconds``, writing the whole output set into a
temporary folder. It counts each checkpoint :func:`ppm_cl.checkpoint.save` writes (periodic: plain;
final: compressed) and the bytes of the file each wrote, and reads the host process's
``write_bytes`` from ``/proc/self/io`` before and after (every file the host writes, the outputs
included; the workers write nothing). ``checkpoint_seconds = 0`` is the cadence before the option
(a checkpoint per block).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ppm_cl import checkpoint as ckpt  # noqa: E402
from ppm_cl import run  # noqa: E402


def write_bytes() -> int | None:
    try:
        for line in Path("/proc/self/io").read_text().splitlines():
            if line.startswith("write_bytes:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def measure(scene, seconds, workers, **kw) -> dict:
    saves = []
    real = ckpt.save

    def counting(r, path, compress=True):
        out = real(r, path, compress)
        saves.append((compress, Path(out).stat().st_size))
        return out
    ckpt.save = counting
    try:
        with tempfile.TemporaryDirectory(dir=".") as d:
            w0, t0 = write_bytes(), time.perf_counter()
            res = run.render(scene, Path(d) / "c.exr", cluster=f"local:{workers}", checkpoint_seconds=seconds, **kw)
            wall, w1 = time.perf_counter() - t0, write_bytes()
    finally:
        ckpt.save = real
    periodic = [b for c, b in saves if not c]
    return {"checkpoint_seconds": seconds, "passes": res.passes, "blocks": len(res.log), "wall_s": wall,
            "periodic_checkpoints": len(periodic), "periodic_bytes": sum(periodic),
            "final_bytes": sum(b for c, b in saves if c),
            "host_write_bytes": None if w0 is None or w1 is None else w1 - w0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="scenes/smallppm.toml")
    ap.add_argument("--resolution", default="128x96")
    ap.add_argument("--photons", type=int, default=20000)
    ap.add_argument("--passes", type=int, default=160)
    ap.add_argument("--block", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seconds", type=float, nargs="+", default=[0.0, 5.0, 120.0])
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    w, h = (int(x) for x in a.resolution.split("x"))
    kw = dict(resolution=(w, h), photons_per_pass=a.photons, passes=a.passes, block_passes=a.block,
              checkpoint_every=a.block, seed=1)
    rows = [measure(a.scene, s, a.workers, **kw) for s in a.seconds]
    print("| checkpoint_seconds | blocks | wall (s) | periodic checkpoints | their bytes | final (compressed) | "
          "host write_bytes |\n|---|---|---|---|---|---|---|")
    for r in rows:
        hb = "-" if r["host_write_bytes"] is None else f"{r['host_write_bytes'] / 1e6:.1f} MB"
        print(f"| {r['checkpoint_seconds']:g} | {r['blocks']} | {r['wall_s']:.1f} | {r['periodic_checkpoints']} | "
              f"{r['periodic_bytes'] / 1e6:.1f} MB | {r['final_bytes'] / 1e6:.1f} MB | {hb} |")
    if a.json:
        a.json.write_text(json.dumps({"args": vars(a) | {"json": str(a.json)}, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
