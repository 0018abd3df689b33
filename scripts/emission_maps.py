"""Maps of guided emission's learnt direction cells (issue 16 part 2, ``guided_bins``).

    python scripts/emission_maps.py docs/img/emission-cells.png

Per scene 32 passes of 50k photons, seed 1, ``guided_emission = true, guided_bins = 8``, the
default ``block_passes`` (8: learnt after passes 8, 16, 24, 32): for each light the learnt cell
density B q_gb over its direction sampler's primary square (u1 across, u2 down; 1 = uniform, the
floor is 1/4) beside the image. A point light's u1 is z = 1 - 2 u1 and u2 its azimuth (x = s cos,
y = s sin 2 pi u2); an area light's are its cosine lobe's (docs/error-framework.md, "Emission
direction bins"). It prints each light's Q and the range of the density (docs/validation.md
section 8).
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

BINS, PASSES = 8, 32
scenes = [("fail-caustic", (64, 64)), ("cornell-caustics", (64, 48)), ("doorway", (64, 48))]
renders = []
for name, (W, H) in scenes:
    r = Renderer(ROOT / "scenes" / f"{name}.toml", passes=PASSES, photons_per_pass=50_000, resolution=(W, H), seed=1,
                 guided_emission=True, guided_bins=BINS)
    for _ in range(PASSES):
        r.step()
    renders.append((name, W, H, r))
cols = sum(1 + r.guided.n_groups for _, _, _, r in renders)
fig, ax = plt.subplots(1, cols, figsize=(2.3 * cols, 2.7), squeeze=False)
k = 0
for name, W, H, r in renders:
    Y = r.progressive.radiance()[:, 3].reshape(H, W)
    ax[0, k].imshow(Y / max(np.percentile(Y, 99), 1e-30), cmap="gray", vmin=0, vmax=1)
    ax[0, k].set_title(f"{name}", fontsize=8)
    k += 1
    g = r.guided
    for light in range(g.n_groups):
        dens = g.q_bins[light].reshape(BINS, BINS) * BINS * BINS
        im = ax[0, k].imshow(dens, cmap="viridis", vmin=0, vmax=4, extent=(0, 1, 1, 0))
        ax[0, k].set_title(f"light {light}: Q {g.q[light]:.2f} (power {g.share[light]:.2f})", fontsize=7)
        ax[0, k].set_xlabel("u1", fontsize=7)
        ax[0, k].set_ylabel("u2", fontsize=7)
        print(f"{name} light {light}: Q {g.q[light]:.3f} (power share {g.share[light]:.3f}), cell density "
              f"{dens.min():.2f} .. {dens.max():.2f}")
        k += 1
for a in ax[0]:
    a.set_xticks([])
    a.set_yticks([])
fig.colorbar(im, ax=ax[0].tolist(), shrink=0.8, label="B q (1 = uniform)")
out = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "out" / "emission-cells.png"
out.parent.mkdir(parents=True, exist_ok=True)
fig.savefig(out, dpi=100, bbox_inches="tight")
print(f"wrote {out}")
