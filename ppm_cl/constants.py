"""The constants that the host (``ppm_cl/*.py``) and the kernels (``cl/*``) share: one home each.

The kernels get them as ``-D`` build defines: :func:`defines`, which
:meth:`ppm_cl.device.Device.program` adds to every program build (``cl/types.h`` stops the build
if they are missing), so no number below is written a second time in ``cl/``. Struct layouts
live in :mod:`ppm_cl.layouts`.

This module imports neither pyopencl nor numpy: :mod:`ppm_cl.limits` uses it without a device.
"""
from __future__ import annotations

#: Luminance Y = w . (R, G, B), with the Rec. 709 / sRGB weights because scene colours are linear
#: Rec. 709 RGB. The error bound's luminance channel, plots and references all use these.
LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)

#: Material kinds (``Material.color.w`` in the kernels: MAT_DIFFUSE, MAT_MIRROR, MAT_GLASS).
MATERIAL_KINDS = {"diffuse": 0, "mirror": 1, "glass": 2}
#: Emitter types (row 0, w of an emitter in the kernels: EMITTER_POINT, ...).
EMITTER_POINT, EMITTER_SPOT, EMITTER_AREA, EMITTER_LUMINAIRE = 0, 1, 2, 3
#: Per emitter row, the bits of ``DeviceScene.emitter_shadow`` (``em_shadow`` in cl/photons.cl):
#: shadow rays compute that light's direct part (``ppm_cl.direct.DirectLight.shadowed_rows``), so
#: its photons' first segment is not recorded where the direct part is computed instead:
#: SHADOW_SENSORS, the sensor-plane crossings of the first segment (``sensor_direct =
#: "shadow-rays"``); SHADOW_SURFACES, the photon stored at a first diffuse hit straight from the
#: light (``direct_light = "rays"``; photons that went through mirrors or glass first are kept).
SHADOW_SENSORS, SHADOW_SURFACES = 1, 2
#: Floats before a luminaire's arrays in the luminaire table buffer (nC, nG); see
#: ``ppm_cl.scene.types.luminaire_table``.
LUMINAIRE_HEADER = 2

#: A hash-grid key that stands for "no photon" (the grid build's key-list input skips it).
EMPTY_KEY = 0xFFFFFFFF

#: Per photon path the photon pass writes one uint, ``seg_count``:
#: ``stored photons << COUNT_SHIFT | ray segments traced`` (segments are at most SEGMENT_MASK).
COUNT_SHIFT = 16
SEGMENT_MASK = (1 << COUNT_SHIFT) - 1

#: The photon pool (``PassKernels``; cl/pool.h): the photon pass stores a pass's photons densely
#: instead of in ``photon_slots`` fixed slots per path. A path reserves POOL_CHUNK entries at a time
#: with an atomic increment of one of POOL_STRIPES counters (chosen by work-group, so that the cores
#: rarely contend for one); stripe r owns the entries [r * region, (r + 1) * region). The entries'
#: order is not deterministic, only the count: each path's chunk starts are kept in a per-path table,
#: and the grid build reads photons in (path, k) order through it, so the sort, the grids and the
#: image are the same bit for bit.
POOL_CHUNK = 2
POOL_STRIPES = 8
#: uints between two stripe counters (one 64-byte cache line each).
POOL_COUNTER_STRIDE = 16
#: Pool entries per photon path before the first pass (smallppm needs 3.45 with POOL_CHUNK 2,
#: cornell-caustics 2.4); a pass that needs more grows it (PassKernels.photons).
POOL_INITIAL_PER_PATH = 4
#: A pool or grid that overflows grows to this times what the pass needed.
CAPACITY_MARGIN = 1.25
#: "No pool entry": a chunk that did not fit (the pass is traced again into a larger pool).
NO_SLOT = 0xFFFFFFFF
#: Entries after the pool's stripes where the photons of chunks that did not fit go (one per stripe,
#: POOL_COUNTER_STRIDE apart; never read).
POOL_SPILL = POOL_STRIPES * POOL_COUNTER_STRIDE

#: Work-items of the radix sort's histogram and scatter kernels (each sorts one chunk).
RADIX_CHUNKS = 64
#: Bits per radix pass; the kernels keep a RADIX_MAX_BINS-entry histogram per work-item.
RADIX_MAX_BITS = 11
RADIX_MAX_BINS = 1 << RADIX_MAX_BITS

#: Floats of padding after a photon plane: the gather reads eight photons at a time past a run's end.
PLANE_PAD = 8
#: Photon planes start at multiples of this many floats (64 bytes).
PLANE_ALIGN = 16

#: Bytes of an OpenCL float4 (and of a uint4, int4).
F4 = 16

#: The smallest hash table (log2 of the bucket count).
MIN_TABLE_BITS = 10


def next_pow2(n: int) -> int:
    """The hash-table size for ``n`` entries: the smallest power of two >= n, at least 2^10."""
    return 1 << max(MIN_TABLE_BITS, (max(int(n), 1) - 1).bit_length())


def pool_region(entries: int) -> int:
    """Entries per stripe of a pool of at least ``entries`` entries (a multiple of POOL_CHUNK)."""
    per = -(-max(int(entries), 0) // POOL_STRIPES)
    return -(-per // POOL_CHUNK) * POOL_CHUNK


def pool_region_max(n_paths: int, slots: int, local_size: int = 64) -> int:
    """Entries per stripe that no pass of ``n_paths`` paths storing up to ``slots`` photons each can
    exceed: the most paths one stripe gets (its work-groups of ``local_size``) times the chunks a
    path may reserve."""
    groups = -(-max(int(n_paths), 1) // int(local_size))
    paths = -(-groups // POOL_STRIPES) * int(local_size)
    return paths * -(-int(slots) // POOL_CHUNK) * POOL_CHUNK


def plane_stride(capacity: int) -> int:
    """Floats per plane of a photon grid holding ``capacity`` photons (padded, aligned)."""
    return -(-(int(capacity) + PLANE_PAD) // PLANE_ALIGN) * PLANE_ALIGN


def in_laplacian_subset(g, every: int):
    """The Laplacian subset: photon path ``g`` (its index in the whole pass, so the subset does not
    depend on how devices split a pass) belongs to it iff ``g % every == 0``. The gather scales the
    subset's photons by ``every``. Works on numpy arrays too. ``in_laplacian_subset`` of
    ``cl/grid.h`` is the photon kernel's copy of this rule."""
    return g % every == 0


def laplacian_subset(index_offset: int, n: int, every: int) -> tuple[int, int]:
    """The subset's paths among a launch of paths ``index_offset .. index_offset + n - 1``:
    ``(first, count)``, the launch's own indices ``first, first + every, ...`` (``count`` of them).
    The c-th of them is column c of the launch's Laplacian keys (``laplacian_column`` of
    ``cl/grid.h``)."""
    c0 = -(-int(index_offset) // every)                 # the first subset path has global index c0 * every
    count = max(0, (int(index_offset) + int(n) - 1) // every - c0 + 1)
    return c0 * every - int(index_offset), count


def defines() -> dict[str, str]:
    """The ``-D`` build defines every OpenCL program gets (``Device.program``)."""
    r, g, b = LUMINANCE_WEIGHTS
    return {
        **{f"MAT_{kind.upper()}": str(v) for kind, v in MATERIAL_KINDS.items()},
        "EMITTER_POINT": str(EMITTER_POINT), "EMITTER_SPOT": str(EMITTER_SPOT), "EMITTER_AREA": str(EMITTER_AREA),
        "EMITTER_LUMINAIRE": str(EMITTER_LUMINAIRE), "PPM_LUMINAIRE_HEADER": str(LUMINAIRE_HEADER),
        "PPM_LUMA_R": f"{r!r}f", "PPM_LUMA_G": f"{g!r}f", "PPM_LUMA_B": f"{b!r}f",
        "PPM_EMPTY_KEY": f"{EMPTY_KEY:#x}u",
        "PPM_COUNT_SHIFT": str(COUNT_SHIFT),
        "RADIX_MAX_BINS": str(RADIX_MAX_BINS),
        "PPM_PLANE_PAD": str(PLANE_PAD),
        "PPM_SHADOW_SENSORS": str(SHADOW_SENSORS), "PPM_SHADOW_SURFACES": str(SHADOW_SURFACES),
        "PPM_POOL_CHUNK": str(POOL_CHUNK), "PPM_POOL_STRIPES": str(POOL_STRIPES),
        "PPM_POOL_COUNTER_STRIDE": str(POOL_COUNTER_STRIDE), "PPM_NO_SLOT": f"{NO_SLOT:#x}u",
        "PPM_GRAZING_COS": f"{GRAZING_COS!r}f",
    }

#: The adaptive radius (``adaptive_radius``; ``ppm_cl.adaptive``, docs/error-framework.md, "Adaptive
#: radius"): each pixel's radius is ``s`` times the global schedule's, with ``s`` chosen per block
#: of passes to balance the estimated bias^2 and variance. Bounds: at most 2x (the radiance
#: gather's work grows as s^2, and the Laplacian radius stays global, so the bias estimate's own
#: noise in the paired samples grows as s^4 in variance: at s = 2 it adds ~30 % to the noise part
#: of the bound's variance); at least 1/4, and never so small that the disc at the first pass's
#: radius would hold fewer than ``ADAPTIVE_MIN_PHOTONS`` photons of one pass on average at the
#: pixel's photon density (a scale s is a schedule started with s^2 the photons per disc; the
#: default starts at 32, so a pixel of average density shrinks to 1/2 at most, a caustic 4x as
#: bright to 1/4).
ADAPTIVE_SCALE_MIN = 0.25
ADAPTIVE_SCALE_MAX = 2.0
ADAPTIVE_MIN_PHOTONS = 8.0
#: The scale moves away from 1 only when the Laplacian's own confidence limits (mean +- this many
#: standard errors) agree on the direction (the dead zone that keeps noise from steering it).
ADAPTIVE_LAPLACIAN_T = 2.0
#: Where the bias model fails (ErrorEstimate.flagged: edges, caustic outlines; the bias is first
#: order in R there and larger than the Laplacian says) the scale is this (or the photon floor).
#: With a first-order bias (b ~ s) and the variance ~ 1/s^2 the MSE is least where bias^2 =
#: variance, at s = (V / B^2)^(1/4) from the flagged pixels' variance V and squared bias B^2 at
#: s = 1: measured on the non-adaptive renders (64 x 64 / 64 x 48, 50k photons, 64 passes, seeds
#: 1-3) 0.55 on fail-caustic (B^2 / V = 10.5) and 0.64 on ring (6.0). The image's squared error,
#: as a fraction of the non-adaptive render's, with the edge scale 1 / 0.85 / 0.7 / 0.6 / 0.5 /
#: 0.35: fail-caustic 0.92 / 0.81 / 0.73 / 0.69 / 0.69 / 0.82, ring 1.00 / 0.59 / 0.38 / 0.40 /
#: 0.59 / 1.02, cornell-caustics 0.80 / 0.80 / 0.81 / 0.81 / 0.81 / 0.82 (docs/validation.md,
#: section 10). No per-pixel estimate of the first-order bias did better (same section).
ADAPTIVE_EDGE_SCALE = 0.6
#: ``edge_rays = auto``: this many extra emission-only eye rays per pass in the marked pixels
#: (ppm_cl/footprint.py), wherever they apply. cornell-caustics (64x48, 20k photons a pass, 128
#: passes) gained the same with 16 as with 4 (−23 % and −18 % RMSE over every pixel, seeds 1 and 2);
#: the marked pixels are under 1 % of the image, so their cost is not measurable per pass
#: (docs/validation.md section 9).
EDGE_RAYS_AUTO = 4

#: Guided emission (ppm_cl.guided, ``guided_emission``): this fraction of every block's photons is
#: emitted in proportion to power whatever was learnt (the defensive floor: a light the learning
#: rates useless keeps GUIDED_FLOOR of its power share, so its photon weight is at most
#: 1 / GUIDED_FLOOR and nothing it lights is starved).
GUIDED_FLOOR = 0.25
#: Guided emission's cost-aware rule (``guided_cost``, ppm_cl.guided): a photon of cell (g, b) costs
#: c = 1 + GUIDED_COST_KAPPA s_gb (s: photons stored per photon emitted there) in units of an emitted
#: photon's base cost (its emission and first segment). Measured (2 shared cores, CPU/2 clock, three
#: renders interleaved, median of the 20 passes 18-40 outside the learning ones) as the fit
#: t_pass = T0 + a N + b S (N emitted, S stored per pass) over headlamp 64x48 at 50k and 100k photons
#: without guiding (S = 5.1k, 10.1k) and 50k with guided_bins = 8 (S = 39.4k): a = 176 ns, b = 655 ns,
#: T0 ~ 0 (-0.9 ms), b / a = 3.7. On doorway and cornell-caustics the bins move S by < 16 % and the
#: same fit is ill-conditioned (a < 0); point-plane (nothing stored) gives a = 77 ns per photon.
GUIDED_COST_KAPPA = 3.7
#: Guided emission with ``relative``: a pixel's weight in the learnt error is 1 / max(L, floor)^2 with
#: the floor this fraction of the image's mean radiance (dark pixels would otherwise dominate).
GUIDED_RELATIVE_FLOOR = 0.05
#: Guided emission: light groups learnt per gather of the learning pass (the flux planes' channels).
GUIDED_GROUPS_PER_GATHER = 3
#: Shadow rays (ppm_cl/direct.py): a point-like light counts only where the receiving cosine
#: exceeds this, an area sample only where both cosines do. Hitpoints come from float32 kernels (positions good to ~1e-7 relative), so a light in the
#: receiving surface's own plane (a lamp set into a floor, facing away) gives cosines of ~1e-8 and
#: a direct term of ~1e-17 of rounding where the photons give exactly 0; what the cut drops is at
#: most ~GRAZING_COS^2 of a sample's value.
GRAZING_COS = 1e-6
#: Guided emission's direction bins (``guided_bins``, ppm_cl.guided): at most this many cells per axis
#: of a light's primary sample square (16 x 16 = 256 cells per light).
GUIDED_MAX_BINS = 16
#: ... and (light, cell) sums per launch of the bins' learning gather (cl/gather.cl
#: ``guided_bins_gather``: a private array of this many floats per work-item).
GUIDED_BIN_CHUNK = 64
#: ... hitpoints per work-item of that gather (its per-item sums are added on the host in float64).
GUIDED_BIN_HITPOINTS = 16
