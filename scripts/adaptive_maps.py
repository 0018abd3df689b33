"""Maps of the adaptive radius' per-pixel scale (issue 16 part 1), beside each scene's image.

    python scripts/adaptive_maps.py docs/img/adaptive-radius-scale.png

Three scenes, 64 passes of 50k photons, seed 1, ``adaptive_radius = true``. It prints the median
scale and the shares at the clamp (2) and below 1, and writes the figure (docs/validation.md
section 7).
"""
import sys
from pathlib import Path

import numpy as np
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from ppm_cl.render import Renderer  # noqa: E402

scenes = [("point-plane", (64, 64)), ("cornell-caustics", (64, 48)), ("fail-caustic", (64, 64))]
fig, ax = plt.subplots(2, 3, figsize=(11, 6.2))
for k, (name, (W, H)) in enumerate(scenes):
    r = Renderer(ROOT / "scenes" / f"{name}.toml", passes=64, photons_per_pass=50_000, resolution=(W, H), seed=1,
                 adaptive_radius=True)
    for _ in range(64):
        r.step()
    s = r.progressive.state.scale.reshape(H, W)
    Y = r.progressive.radiance()[:, 3].reshape(H, W)
    ax[0, k].imshow(Y / max(np.percentile(Y, 99), 1e-30), cmap="gray", vmin=0, vmax=1)
    ax[0, k].set_title(f"{name}: luminance, 64 passes", fontsize=9)
    im = ax[1, k].imshow(s, cmap="viridis", vmin=0.25, vmax=2.0)
    ax[1, k].set_title(f"radius scale s (median {np.median(s):.2f}, at 2: {np.mean(s >= 1.999):.0%}, "
                       f"<1: {np.mean(s < 0.999):.0%})", fontsize=8)
    for a in ax[:, k]:
        a.set_xticks([])
        a.set_yticks([])
    print(f"{name}: median {np.median(s):.2f}, at 2: {np.mean(s >= 1.999):.1%}, below 1: {np.mean(s < 0.999):.1%}, "
          f"min {s.min():.2f}")
fig.colorbar(im, ax=ax[1, :].tolist(), shrink=0.8, label="s = R_pixel / R_global")
fig.savefig(sys.argv[1], dpi=100)
