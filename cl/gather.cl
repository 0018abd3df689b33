/* The photon grid build (on the device) and the per-hitpoint gather.
 *
 * Grid build, deterministic (a seed reproduces the image bit for bit on one device): a stable
 * least-significant-digit radix sort of the photons' bucket keys (cl/grid.h), in passes of at most
 * RADIX_MAX_BINS digit values (ppm_cl.constants.RADIX_MAX_BITS bits). Each pass splits its input
 * into `chunks` contiguous ranges, one work-item each:
 *   radix_hist     per-chunk digit histograms (hist[digit * chunks + chunk]);
 *   radix_scan     one work-item: the exclusive prefix sum of hist in (digit, chunk) order, which is
 *                  every (digit, chunk)'s first output position; also writes the element count;
 *   radix_scatter  each work-item moves its chunk's elements in order to those positions.
 * Ranks are sequential within a chunk and chunks are ordered, so the sort is stable and involves no
 * atomics and no timing. The first pass reads the photon pass's keys -- only each photon's stored
 * ones, given its count, in (path, k) order through the pool's table, or every key skipping
 * PPM_EMPTY_KEY -- and makes (key, entry) pairs; the count of stored photons is on the device after
 * the first scan (the host reads it there, to size the grid before anything is scattered).
 *   grid_starts    cell_start[h] = first sorted position with key >= h (T + 1 entries);
 *   permute_photons copies the photons (by entry, any interleaving) into sorted order as
 *                  structure-of-arrays planes, PPM_PLANE_PAD zeros after the last in each:
 *                  pos = x, y, z, cell tag (grid_cell_tag, as uint bits); dir = x, y, z;
 *                  flux = r, g, b; plane p of a buffer starts at p * stride.
 *
 * gather: for each hitpoint, the photons that arrived from the front side,
 *   flux.xyz = sum K(|x - x_p| / R) * Phi_p                  flux.w = count within R  (radiance grid)
 *   lap.xyz  = s * sum dK(|x - x_p| / R_lap) * Phi_p         (Laplacian grid)
 *   lap.w    = s * sum K(|x - x_p| / R_lap) * Y(Phi_p)       (the radiance kernel at the Laplacian
 *              radius, luminance: the two-radius check of ppm_cl/estimate.py)
 * (built with GATHER_NO_LAP_K, as the image's gather is, lap.w is 0: only the sensors use it),
 * where K is the radiance kernel, dK the Laplacian of the Laplacian kernel (smoothing.h), and the
 * Laplacian grid holds one photon path in s (lap_scale), so s * Phi_p keeps the sum unbiased.
 * The search box [x - R, x + R] covers rows of cells (y, z); a row's cells are consecutive buckets,
 * so each row is one contiguous run of photons, tested eight at a time (float8): distance, front
 * side, and the cell tag (the photon's row is this row and its x cell is in the box; other rows'
 * photons that share the buckets are skipped, so nothing is counted twice). Sums run per lane in
 * photon order and the lanes are added in a fixed order: deterministic, no atomics.
 * Boxes too large for the tag (>= 1024 cells per axis) or for the table (a row longer than the
 * table) take a per-cell path that checks grid_cell exactly. Built with GATHER_TILE_W/H (the image
 * size), work-items walk the image in 8 x 8 tiles instead of rows (PassKernels does).
 *
 * No OpenCL library calls in the hot loops: PoCL 3.0 does not inline its builtin library into
 * kernels on some CPUs (docs/performance.md), so loads are plain vector dereferences and floor/sqrt
 * are clang builtins where available.
 */
#include "types.h"
#include "grid.h"
#include "pool.h"
#ifdef KA0
#include "smoothing.h"
#endif

#if defined(__clang__)
typedef float ppm_float8u __attribute__((ext_vector_type(8), aligned(4)));
typedef uint ppm_uint8u __attribute__((ext_vector_type(8), aligned(4)));
#define LOADF8(p) (*(__global const ppm_float8u*)(p))
#define LOADU8(p) (*(__global const ppm_uint8u*)(p))
#define PPM_SQRT(x) __builtin_sqrtf(x)
#else
#define LOADF8(p) vload8(0, p)
#define LOADU8(p) vload8(0, p)
#define PPM_SQRT(x) sqrt(x)
#endif

#define PERMUTE_PREFETCH 32u

#if PPM_PLANE_PAD < 8
#error "the gather reads eight photons at a time past a run's end: planes need PPM_PLANE_PAD >= 8"
#endif

/* ---- grid build ------------------------------------------------------------------------------ */

inline uint chunk_lo(uint n, int c, int chunks) { return (uint)(((ulong)n * (ulong)c) / (ulong)chunks); }

/* The input of a radix pass, by `mode`:
 *   0  a later pass: n_dev[0] dense keys, values alongside;
 *   1  a first pass over n_first keys, skipping PPM_EMPTY_KEY; the value is the key's index;
 *   2  a first pass over n_first photons in fixed slots (the sensor crossings' slot-major layout):
 *      photon j is path g = j * count_every + count_base of the launch, its k-th key is
 *      keys[k * key_stride + j] for k < counts[g] >> PPM_COUNT_SHIFT (the stored count; nothing else
 *      is read), and the value is its slot, k * slot_stride + g;
 *   3  the same over photons in the photon pool (pool.h): the value is photon k's pool entry
 *      pool_entry(pool_chunk, slot_stride, g, k), and its key keys[entry] (the radiance grid);
 *   4  as 3, but the key is keys[k * key_stride + j] (the Laplacian subset's fixed key slots).
 * Chunks are contiguous ranges of keys (modes 0, 1) or of photons (modes 2-4); photon j's keys come
 * in order k, so the sort's order is (key, photon, k) in every mode, wherever the pool put them. */
#define RADIX_FOR_EACH(BODY)                                                                     \
    const uint n = mode ? n_first : n_dev[0];                                                    \
    const uint lo = chunk_lo(n, c, chunks), hi = chunk_lo(n, c + 1, chunks);                     \
    if (mode >= 2) {                                                                             \
        for (uint j = lo; j < hi; ++j) {                                                         \
            const uint g = j * count_every + count_base;                                         \
            const uint m = counts[g] >> PPM_COUNT_SHIFT;                                         \
            for (uint s = 0; s < m; ++s) {                                                       \
                const uint i = mode == 2 ? s * slot_stride + g : pool_entry(pool_chunk, slot_stride, g, s); \
                if (i == PPM_NO_SLOT) continue;     /* (never: the host traces a pass that overflowed again) */ \
                const uint k = keys[mode == 3 ? i : s * key_stride + j];                         \
                BODY                                                                             \
            }                                                                                    \
        }                                                                                        \
    } else {                                                                                     \
        for (uint i = lo; i < hi; ++i) {                                                         \
            const uint k = keys[i];                                                              \
            if (mode == 1 && k == PPM_EMPTY_KEY) continue;                                       \
            BODY                                                                                 \
        }                                                                                        \
    }

__kernel void radix_hist(const int chunks, __global const uint* keys, const int mode, const uint n_first,
                         __global const uint* n_dev, __global const uint* counts, __global const uint* pool_chunk,
                         const uint key_stride,
                         const uint slot_stride, const uint count_every, const uint count_base,
                         const uint shift, const uint digit_mask, __global uint* hist)
{
    const int c = get_global_id(0);
    if (c >= chunks) return;
    uint h[RADIX_MAX_BINS];
    for (uint b = 0; b <= digit_mask; ++b) h[b] = 0u;
    RADIX_FOR_EACH(h[(k >> shift) & digit_mask] += 1u;)
    for (uint b = 0; b <= digit_mask; ++b) hist[b * (uint)chunks + (uint)c] = h[b];
}

/* n_dev[1] = the element count, n_dev[0] = the same but at most `capacity`: what every later kernel
 * reads. The host grows a grid before it is exceeded, so the two are equal where it matters; a
 * mistake could only truncate a grid, never make a kernel write or read past one. */
__kernel void radix_scan(const int one, __global uint* hist, const uint entries, __global uint* n_dev,
                         const uint capacity)
{
    if (get_global_id(0) != 0) return;
    uint s = 0u;
    for (uint i = 0; i < entries; ++i) {
        const uint v = hist[i];
        hist[i] = s;
        s += v;
    }
    n_dev[0] = min(s, capacity);
    n_dev[1] = s;
}

__kernel void radix_scatter(const int chunks, __global const uint* keys, __global const uint* vals, const int mode,
                            const uint n_first, __global const uint* n_dev, __global const uint* counts,
                            __global const uint* pool_chunk, const uint key_stride, const uint slot_stride, const uint count_every,
                            const uint count_base, const uint shift, const uint digit_mask,
                            __global const uint* hist, __global uint* keys_out, __global uint* vals_out,
                            const uint capacity)
{
    const int c = get_global_id(0);
    if (c >= chunks) return;
    uint off[RADIX_MAX_BINS];
    for (uint b = 0; b <= digit_mask; ++b) off[b] = hist[b * (uint)chunks + (uint)c];
    /* p < capacity always (the host grows the grid first); the test keeps a mistake from writing past it
     * (radix_scan) */
    RADIX_FOR_EACH({ const uint p = off[(k >> shift) & digit_mask]++;
                     if (p < capacity) { keys_out[p] = k; vals_out[p] = mode ? i : vals[i]; } })
}

/* over i in [0, n_max): only i <= n (the sorted count) does anything */
__kernel void grid_starts(const int n_max, __global const uint* n_dev, __global const uint* keys, const uint table,
                          __global uint* cell_start)
{
    const uint i = (uint)get_global_id(0);
    const uint n = n_dev[0];
    if ((int)i >= n_max || i > n) return;
    const uint from = i == 0u ? 0u : keys[i - 1u] + 1u;
    const uint to = i == n ? table : keys[i];
    for (uint h = from; h <= to; ++h) cell_start[h] = i;
}

/* slot s of the photon data: pos[s * src_stride + o_pos], pw[s * src_stride + o_pow], ... */
__kernel void permute_photons(const int n_max, __global const uint* n_dev, __global const uint* order,
                              __global const float4* pos, __global const float4* pw, __global const float4* dir,
                              const uint src_stride, const uint o_pos, const uint o_pow, const uint o_dir,
                              const float4 grid, const uint stride,
                              __global float* spos, __global float* sflux, __global float* sdir)
{
    const uint i = (uint)get_global_id(0);
    const uint n = n_dev[0];
    if ((int)i >= n_max || i >= n + PPM_PLANE_PAD || i >= stride) return;
    if (i >= n) {           /* the gather reads up to PPM_PLANE_PAD past the last run: finite zeros there */
        for (uint q = 0; q < 3u; ++q) spos[i + q * stride] = sflux[i + q * stride] = sdir[i + q * stride] = 0.0f;
        ((__global uint*)spos)[i + 3u * stride] = 0u;
        return;
    }
    const uint s = order[i] * src_stride;
#if defined(__clang__)
    if (i + PERMUTE_PREFETCH < n) {             /* the reads are random: start later ones early */
        const uint s2 = order[i + PERMUTE_PREFETCH] * src_stride;
        __builtin_prefetch(&pos[s2 + o_pos]);
        __builtin_prefetch(&pos[s2 + o_pos + 2u]);
    }
#endif
    const float4 p = pos[s + o_pos], f = pw[s + o_pow], d = dir[s + o_dir];
    spos[i] = p.x;
    spos[i + stride] = p.y;
    spos[i + 2u * stride] = p.z;
    ((__global uint*)spos)[i + 3u * stride] = grid_cell_tag(grid_cell(p.xyz, grid));
    sflux[i] = f.x;
    sflux[i + stride] = f.y;
    sflux[i + 2u * stride] = f.z;
    sdir[i] = d.x;
    sdir[i + stride] = d.y;
    sdir[i + 2u * stride] = d.z;
}

/* Guided emission's learning planes (ppm_cl/guided.py): for the sorted photon i (order[i] its slot in
 * the photon pass's ph, whose position w is its emitter row e), plane c of `out` (stride floats each,
 * c < 3) gets luminance(flux)^2 if row_group[e] == group0 + c, else 0; the gather, run on these planes
 * in place of the flux, sums K Phi^2 per light group (the second moment that sets the group's share). */
__kernel void guided_planes(const int n_max, __global const uint* n_dev, __global const uint* order,
                            __global const float4* ph, __global const int* row_group, const int group0,
                            const uint stride, __global float* out)
{
    const uint i = (uint)get_global_id(0);
    if ((int)i >= n_max || i >= n_dev[0]) return;
    const uint s = order[i];
    const int c = row_group[(int)ph[3u * s].w] - group0;
    const float y = luminance(ph[3u * s + 1u].xyz);
    const float v = y * y;
    out[i] = c == 0 ? v : 0.0f;
    out[i + stride] = c == 1 ? v : 0.0f;
    out[i + 2u * stride] = c == 2 ? v : 0.0f;
}

/* Guided emission's cost (ppm_cl/guided.py, guided_cost): counts[id] += 1 for every photon of the
 * radiance grid (the pass's stored photons), id = row_group[e] * cells + cell (the photon pass stored
 * its emitter row e in the position's w and its direction cell, 0 without bins, in the flux's w).
 * Integer atomics: the counts are exact whatever the order, so reproducible. */
__kernel void guided_cell_counts(const int n_max, __global const uint* n_dev, __global const uint* order,
                                 __global const float4* ph, __global const int* row_group, const int cells,
                                 __global uint* counts)
{
    const uint i = (uint)get_global_id(0);
    if ((int)i >= n_max || i >= n_dev[0]) return;
    const uint s = order[i];
    atomic_inc(&counts[row_group[(int)ph[3u * s].w] * cells + (int)ph[3u * s + 1u].w]);
}

/* Guided emission's direction bins (ppm_cl/guided.py, guided_bins): for the sorted photon i, ids[i] =
 * its (light group, cell) index row_group[e] * cells + cell (the photon pass stored its emitter row e
 * in the position's w and its cell in the flux's w) and vals[i] = (luminance(flux) * inv_phi0)^2, the
 * squared flux in units of a pass's nominal photon flux (kept near 1 in float32). */
__kernel void guided_bin_planes(const int n_max, __global const uint* n_dev, __global const uint* order,
                                __global const float4* ph, __global const int* row_group, const int cells,
                                const float inv_phi0, __global uint* ids, __global float* vals)
{
    const uint i = (uint)get_global_id(0);
    if ((int)i >= n_max || i >= n_dev[0]) return;
    const uint s = order[i];
    const float4 f = ph[3u * s + 1u];
    ids[i] = (uint)(row_group[(int)ph[3u * s].w] * cells + (int)f.w);
    const float y = luminance(f.xyz) * inv_phi0;
    vals[i] = y * y;
}

/* planes (n_planes of stride floats) -> float4 rows (unused components 0): for host read-back */
__kernel void planes_to_rows(const int n, __global const float* planes, const uint stride, const int n_planes,
                             __global float4* rows)
{
    const int i = get_global_id(0);
    if (i >= n) return;
    float4 r = (float4)(0.0f);
    r.x = planes[i];
    if (n_planes > 1) r.y = planes[i + stride];
    if (n_planes > 2) r.z = planes[i + 2u * stride];
    if (n_planes > 3) r.w = planes[i + 3u * stride];
    rows[i] = r;
}

/* The keys of photons already traced (ph, ph_info, the pool table as trace_photons left them,
 * cl/photons.cl) for other grid placements: what trace_photons would write into ph_key and ph_lkey
 * with `grid`, `lgrid`, from the same stored positions and the same functions (grid.h), so the same
 * bits -- without tracing the paths again. The pilot passes that choose the initial radius trace
 * pass 0 once and re-key it for each trial radius (Renderer.default_radius). */
__kernel void rekey_photons(const int n, const uint index_offset, const uint slot_stride, const uint lap_stride,
                            const float4 grid, const float4 lgrid, const uint mask, const int lap_every,
                            __global const float4* ph, __global const uint* ph_info, __global const uint* pool_chunk,
                            __global uint* ph_key, __global uint* ph_lkey)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    const uint g = index_offset + (uint)gid;
    const int in_lap = in_laplacian_subset(g, (uint)lap_every);
    const uint lap_c = laplacian_column(g, index_offset, (uint)lap_every);
    const int stored = (int)(ph_info[gid] >> PPM_COUNT_SHIFT);
    for (int k = 0; k < stored; ++k) {
        const uint s = pool_entry(pool_chunk, slot_stride, (uint)gid, (uint)k);
        if (s == PPM_NO_SLOT) continue;
        const float3 p = ph[3u * s].xyz;
        ph_key[s] = grid_hash(grid_cell(p, grid), mask);
        if (in_lap) ph_lkey[(uint)k * lap_stride + lap_c] = grid_hash(grid_cell(p, lgrid), mask);
    }
}

/* ---- gather ---------------------------------------------------------------------------------- */
#ifdef KA0

#define K_EVEN (KA1 == 0.0f && KA3 == 0.0f && KA5 == 0.0f)
#define L_EVEN (LA3 == 0.0f && LA5 == 0.0f)

inline float8 sqrt8(float8 u) {
    return (float8)(PPM_SQRT(u.s0), PPM_SQRT(u.s1), PPM_SQRT(u.s2), PPM_SQRT(u.s3),
                    PPM_SQRT(u.s4), PPM_SQRT(u.s5), PPM_SQRT(u.s6), PPM_SQRT(u.s7));
}

/* The kernel (lap = 0) or its Laplacian (lap = 1) at u = t^2, eight lanes. Even polynomials (every
 * shipped kernel but smoothstep) need no square root. */
inline float8 weight8(float8 u, int lap) {
    if (lap) {
        if (L_EVEN) return 4.0f * LA2 + u * (16.0f * LA4 + u * 36.0f * LA6);
        const float8 t = sqrt8(u);
        return 4.0f * LA2 + t * (9.0f * LA3 + t * (16.0f * LA4 + t * (25.0f * LA5 + t * 36.0f * LA6)));
    }
    if (K_EVEN) return KA0 + u * (KA2 + u * (KA4 + u * KA6));
    const float8 t = sqrt8(u);
    return KA0 + t * (KA1 + t * (KA2 + t * (KA3 + t * (KA4 + t * (KA5 + t * KA6)))));
}

/* r, g, b: the (Laplacian-)kernel-weighted flux; n: the count (radiance gather); m (Laplacian
 * gather only): the *radiance* kernel K at the Laplacian radius times the flux's luminance, the
 * plain estimate at R_lap that the two-radius check compares with the one at R (see gather). */
typedef struct { float8 r, g, b, m; int8 n; } Acc8;

/* Photons [i, end) of one row run: add those within S2 of x, from the front of n, whose tag says
 * row `row_tag` (y, z bits) with x cell in [lox, lox + span] (mod 2^11). */
inline void scan_run(uint i, const uint end, const float3 x, const float3 n, const float S2, const float inv_r2,
                     const int lap, const uint row_tag, const uint lox, const uint span,
                     __global const float* P, __global const float* F, __global const float* D, const uint stride,
                     Acc8* a)
{
    const int8 lane = (int8)(0, 1, 2, 3, 4, 5, 6, 7);
    for (; i < end; i += 8u) {
        const float8 vx = LOADF8(P + i) - x.x, vy = LOADF8(P + stride + i) - x.y, vz = LOADF8(P + 2u * stride + i) - x.z;
        const float8 d2 = vx * vx + vy * vy + vz * vz;
        const float8 c = LOADF8(D + i) * n.x + LOADF8(D + stride + i) * n.y + LOADF8(D + 2u * stride + i) * n.z;
        const uint8 tag = LOADU8((__global const uint*)P + 3u * stride + i);
        const int8 ok = (d2 < S2) & (c > 0.0f) & as_int8((tag >> GRID_TAG_YZ_SHIFT) == (row_tag >> GRID_TAG_YZ_SHIFT))
                        & as_int8(((tag - lox) & GRID_TAG_X_MASK) <= span) & ((int8)((int)(end - i)) > lane);
        const float8 u = d2 * inv_r2;
        const float8 w = ok ? weight8(u, lap) : (float8)(0.0f);
        const float8 fr = LOADF8(F + i), fg = LOADF8(F + stride + i), fb = LOADF8(F + 2u * stride + i);
        a->r += w * fr;
        a->g += w * fg;
        a->b += w * fb;
#ifndef GATHER_NO_LAP_K
        if (lap) a->m += (ok ? weight8(u, 0) : (float8)(0.0f)) * (PPM_LUMA_R * fr + PPM_LUMA_G * fg + PPM_LUMA_B * fb);
#endif
        a->n -= ok;
    }
}

/* The slow, exact path: cell by cell, each photon's cell recomputed (any box, any table). */
inline float4 gather_cells(float3 x, float3 n, float S2, int lap, int4 lo, int4 hi,
                           __global const float* P, __global const float* F, __global const float* D, uint stride,
                           __global const uint* cell_start, float4 grid, uint mask)
{
    float4 acc = (float4)(0.0f);
    const float inv_r2 = 1.0f / S2;
    for (int iz = lo.z; iz <= hi.z; ++iz)
    for (int iy = lo.y; iy <= hi.y; ++iy)
    for (int ix = lo.x; ix <= hi.x; ++ix) {
        const uint h = grid_hash((int4)(ix, iy, iz, 0), mask);
        const uint end = cell_start[h + 1];
        for (uint i = cell_start[h]; i < end; ++i) {
            const float3 p = (float3)(P[i], P[i + stride], P[i + 2u * stride]);
            const float3 v = p - x;
            const float d2 = v.x * v.x + v.y * v.y + v.z * v.z;
            if (d2 >= S2) continue;
            const int4 pc = grid_cell(p, grid);
            if (pc.x != ix || pc.y != iy || pc.z != iz) continue;   /* another cell in this bucket */
            if (D[i] * n.x + D[i + stride] * n.y + D[i + 2u * stride] * n.z <= 0.0f) continue;
            const float w = weight8((float8)(d2 * inv_r2), lap).s0;
            acc.x += w * F[i];
            acc.y += w * F[i + stride];
            acc.z += w * F[i + 2u * stride];
#ifdef GATHER_NO_LAP_K
            acc.w += lap ? 0.0f : 1.0f;
#else
            acc.w += lap ? weight8((float8)(d2 * inv_r2), 0).s0
                               * (PPM_LUMA_R * F[i] + PPM_LUMA_G * F[i + stride] + PPM_LUMA_B * F[i + 2u * stride])
                         : 1.0f;
#endif
        }
    }
    return acc;
}

inline float4 gather_grid(float3 x, float3 n, float S2, int lap,
                          __global const float* P, __global const float* F, __global const float* D, uint stride,
                          __global const uint* cell_start, float4 grid, uint mask)
{
    const float S = PPM_SQRT(S2);
    const int4 lo = grid_cell(x - S, grid), hi = grid_cell(x + S, grid);
    const uint span = (uint)(hi.x - lo.x);
    if (span >= mask || hi.x - lo.x > GRID_TAG_MAX_SPAN || hi.y - lo.y > GRID_TAG_MAX_SPAN || hi.z - lo.z > GRID_TAG_MAX_SPAN)
        return gather_cells(x, n, S2, lap, lo, hi, P, F, D, stride, cell_start, grid, mask);
    const float inv_r2 = 1.0f / S2;
    const uint lox = (uint)lo.x & GRID_TAG_X_MASK;
    Acc8 a;
    a.r = a.g = a.b = (float8)(0.0f);
    a.m = (float8)(0.0f);
    a.n = (int8)(0);
    for (int iz = lo.z; iz <= hi.z; ++iz)
    for (int iy = lo.y; iy <= hi.y; ++iy) {
        const uint b0 = (grid_row_hash(iy, iz) + (uint)lo.x) & mask;
        const uint row_tag = grid_cell_tag((int4)(lo.x, iy, iz, 0));
        if (b0 + span <= mask) {
            scan_run(cell_start[b0], cell_start[b0 + span + 1u], x, n, S2, inv_r2, lap, row_tag, lox, span, P, F, D, stride, &a);
        } else {                                          /* the run wraps at the end of the table */
            scan_run(cell_start[b0], cell_start[mask + 1u], x, n, S2, inv_r2, lap, row_tag, lox, span, P, F, D, stride, &a);
            scan_run(cell_start[0], cell_start[b0 + span - mask], x, n, S2, inv_r2, lap, row_tag, lox, span, P, F, D, stride, &a);
        }
    }
    const float4 r4 = a.r.lo + a.r.hi, g4 = a.g.lo + a.g.hi, b4 = a.b.lo + a.b.hi;
    const int4 n4 = a.n.lo + a.n.hi;
    const float2 r2 = r4.lo + r4.hi, g2 = g4.lo + g4.hi, b2 = b4.lo + b4.hi;
    const int2 n2 = n4.lo + n4.hi;
    if (lap) {
        const float4 m4 = a.m.lo + a.m.hi;
        const float2 m2 = m4.lo + m4.hi;
        return (float4)(r2.x + r2.y, g2.x + g2.y, b2.x + b2.y, m2.x + m2.y);
    }
    return (float4)(r2.x + r2.y, g2.x + g2.y, b2.x + b2.y, (float)(n2.x + n2.y));
}

/* Guided emission's direction bins' learning gather: work-item t takes hitpoints [t * per_item, ..)
 * and sums, for each (light, cell) id in [id0, id0 + GUIDED_BIN_CHUNK), cw_p K^2 vals_i over the
 * radiance grid's photons i within R_p of hitpoint p from its front (the image gather's test, cell by
 * cell as gather_cells), where cw_p = w_p W_p^2 / R_p^4 (the host's pixel factor) and vals / ids come
 * from guided_bin_planes: out[t * GUIDED_BIN_CHUNK + k] is id0 + k's sum. A private array per
 * work-item and a fixed photon and hitpoint order: deterministic, no atomics; the host adds the items'
 * sums in float64. */
#ifdef GUIDED_BIN_CHUNK
__kernel void guided_bins_gather(const int n_items, const int n_hp, const int per_item,
                                 __global const float4* hp_pos, __global const float4* hp_nrm,
                                 __global const float* r2, __global const float* cw,
                                 __global const float* P, __global const float* D, __global const uint* cell_start,
                                 const float4 grid, const uint stride, const uint mask,
                                 __global const uint* ids, __global const float* vals, const uint id0,
                                 __global float* out)
{
    const int t = get_global_id(0);
    if (t >= n_items) return;
    float acc[GUIDED_BIN_CHUNK];
    for (int k = 0; k < GUIDED_BIN_CHUNK; ++k) acc[k] = 0.0f;
    const int p1 = min(n_hp, (t + 1) * per_item);
    for (int p = t * per_item; p < p1; ++p) {
        const float4 nrm = hp_nrm[p];
        const float c = cw[p];
        if (!(nrm.w > 0.0f) || !(c > 0.0f)) continue;
        const float3 x = hp_pos[p].xyz, n = nrm.xyz;
        const float S2 = r2[p], inv_r2 = 1.0f / S2, S = PPM_SQRT(S2);
        const int4 lo = grid_cell(x - S, grid), hi = grid_cell(x + S, grid);
        for (int iz = lo.z; iz <= hi.z; ++iz)
        for (int iy = lo.y; iy <= hi.y; ++iy)
        for (int ix = lo.x; ix <= hi.x; ++ix) {
            const uint h = grid_hash((int4)(ix, iy, iz, 0), mask);
            const uint end = cell_start[h + 1];
            for (uint i = cell_start[h]; i < end; ++i) {
                const uint k = ids[i] - id0;
                if (k >= (uint)GUIDED_BIN_CHUNK) continue;
                const float3 v = (float3)(P[i], P[i + stride], P[i + 2u * stride]) - x;
                const float d2 = v.x * v.x + v.y * v.y + v.z * v.z;
                if (d2 >= S2) continue;
                const int4 pc = grid_cell((float3)(P[i], P[i + stride], P[i + 2u * stride]), grid);
                if (pc.x != ix || pc.y != iy || pc.z != iz) continue;   /* another cell in this bucket */
                if (D[i] * n.x + D[i + stride] * n.y + D[i + 2u * stride] * n.z <= 0.0f) continue;
                const float w = weight8((float8)(d2 * inv_r2), 0).s0;
                acc[k] += c * (w * w) * vals[i];
            }
        }
    }
    for (int k = 0; k < GUIDED_BIN_CHUNK; ++k) out[t * GUIDED_BIN_CHUNK + k] = acc[k];
}
#endif

__kernel void gather(const int n, __global const float4* hp_pos, __global const float4* hp_nrm,
                     __global const float* r2, __global const float* rl2,
                     __global const float* ph_pos, __global const float* ph_flux, __global const float* ph_dir,
                     __global const uint* cell_start, const float4 grid, const uint stride,
                     __global const float* lp_pos, __global const float* lp_flux, __global const float* lp_dir,
                     __global const uint* lcell_start, const float4 lgrid, const uint lstride, const float lap_scale,
                     const uint mask, __global float4* out_flux, __global float4* out_lap)
{
#ifdef GATHER_TILE_W
    /* Work-items in 8 x 8 pixel tiles of a GATHER_TILE_W x GATHER_TILE_H image (n: the padded count),
     * so that a work-group's hitpoints share photon runs in the cache; the sums do not change. */
    const int w = get_global_id(0);
    if (w >= n) return;
    const int tiles_x = (GATHER_TILE_W + 7) / 8;
    const int tile = w >> 6, t = w & 63;
    const int px = (tile % tiles_x) * 8 + (t & 7), py = (tile / tiles_x) * 8 + (t >> 3);
    if (px >= GATHER_TILE_W || py >= GATHER_TILE_H) return;
    const int gid = py * GATHER_TILE_W + px;
#else
    const int gid = get_global_id(0);
    if (gid >= n) return;
#endif
    const float4 nrm = hp_nrm[gid];
    float4 acc = (float4)(0.0f), lacc = (float4)(0.0f);
    if (nrm.w > 0.0f) {
        const float3 x = hp_pos[gid].xyz;
        acc = gather_grid(x, nrm.xyz, r2[gid], 0, ph_pos, ph_flux, ph_dir, stride, cell_start, grid, mask);
        if (lap_scale > 0.0f) {   /* 0: no error estimation, radiance only */
            lacc = gather_grid(x, nrm.xyz, rl2[gid], 1, lp_pos, lp_flux, lp_dir, lstride, lcell_start, lgrid, mask);
            lacc *= lap_scale;
        }
    }
    out_flux[gid] = acc;
    out_lap[gid] = lacc;
}
#endif
