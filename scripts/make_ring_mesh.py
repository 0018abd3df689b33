"""Write scenes/meshes/ring.obj: an open cylinder band (a napkin ring) for the cardioid caustic.

The band has radius 1 and height 0.3, stands on y = 0 around the y axis and has no caps. Its
triangles wind outward (the renderer treats mirrors the same from both sides). Usage::

    python scripts/make_ring_mesh.py [--segments 128] [--out scenes/meshes/ring.obj]
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path


def ring_obj(segments: int = 128, radius: float = 1.0, height: float = 0.3) -> str:
    lines = [f"# open cylinder band: radius {radius}, height {height}, {segments} segments",
             "# written by scripts/make_ring_mesh.py"]
    for i in range(segments):
        a = 2.0 * math.pi * i / segments
        x, z = radius * math.cos(a), radius * math.sin(a)
        lines.append(f"v {x:.6f} 0 {z:.6f}")          # bottom vertex: 2i + 1 (OBJ counts from 1)
        lines.append(f"v {x:.6f} {height:g} {z:.6f}")  # top vertex:    2i + 2
    for i in range(segments):
        b0, t0 = 2 * i + 1, 2 * i + 2
        j = (i + 1) % segments
        b1, t1 = 2 * j + 1, 2 * j + 2
        # (b0, t1, b1) and (b0, t0, t1): normal up x tangent = outward
        lines.append(f"f {b0} {t1} {b1}")
        lines.append(f"f {b0} {t0} {t1}")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segments", type=int, default=128)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "scenes/meshes/ring.obj")
    args = ap.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(ring_obj(args.segments))
    print(f"wrote {args.out} ({2 * args.segments} triangles)")


if __name__ == "__main__":
    main()
