/* Photon pass: photons leave the lights in proportion to power, bounce through diffuse (cosine,
 * Russian roulette on the albedo), mirror and glass surfaces, and are stored at every diffuse hit
 * (but a first hit straight from a light whose direct part shadow rays compute: em_shadow below).
 *
 * Photon i stores at most `slots` photons, in the photon pool (pool.h): its k-th stored photon is
 * pool entry s = pool_slot(...) (reserved PPM_POOL_CHUNK at a time; the entries' order depends on
 * thread timing, the table pool_chunk that the grid build reads them through does not, so a seed
 * reproduces a pass exactly). Entry s is three float4 at ph[3 s ...]: position, flux (rgb),
 * direction (towards where the photon came from), interleaved so that the grid build's gather of a
 * photon touches one or two cache lines, and its radiance-grid key is ph_key[s]; ph_info[i] >>
 * PPM_COUNT_SHIFT says how many photons path i stored: the radiance grid holds every photon. The
 * Laplacian grid holds only the photons of the paths in_laplacian_subset (grid.h: every
 * lap_every-th path by global index, so the subset does not depend on the device split; the
 * gather scales their flux by lap_every); the c-th such path of this launch (laplacian_column)
 * puts its k-th key at ph_lkey[k * lap_stride + c].
 * Every photon of a pass carries total_power / n_total (for emitters picked by power this is the
 * unbiased flux) times em_weight[e] (its row's power share over its selection probability in `cdf`:
 * 1 when `cdf` is the power CDF; guided emission, ppm_cl/guided.py, learns another CDF per block
 * of passes), a luminaire's photon that times I / (Phi pdf) (expectation 1); index_offset lets
 * several devices share one pass. em_shadow[e] (bits PPM_SHADOW_*): shadow rays compute row e's
 * direct light, so the first segment's sensor crossings (PPM_SHADOW_SENSORS) or its first diffuse
 * hit's photon (PPM_SHADOW_SURFACES) are not recorded; the path is traced on as before. A stored photon's position w is its emitter row e (exact in
 * float32; the grid build does not read it; guided emission's learning pass does). `lum` holds every luminaire's sampling table (Scene.luminaire_table).
 * The low PPM_COUNT_SHIFT bits of ph_info[i]: the ray segments (closest-hit queries) photon i
 * traced, for throughput figures (one uint per photon with the stored count, no atomics). Built
 * with PPM_EMIT_BINS = n (guided emission's direction bins, ppm_cl/guided.py, guided_bins), the two
 * uniforms of each light's direction sampler (a point, spot or luminaire's (u1, u2); an area light's
 * third and fourth, after its position's) are warped through its group's cell distribution (sampling.h
 * warp_cells, bin_cdf row em_group[e]) and the photon weighs bin_weight[cell] more ((1/n^2) / p_cell);
 * the stored photon's flux w is its cell (the learning pass reads it). Built with PPM_DUMP_RAYS, the kernel also writes every segment's origin and direction (benchmarks: the
 * same rays for another intersector). Built with PPM_SENSORS, every segment's crossings of the
 * sensor planes are recorded as well, the path unchanged (cl/sensors.h, ppm_cl/sensors.py).
 */
#include "types.h"
#include "rng.h"
#include "intersect.h"
#include "bsdf.h"
#include "sampling.h"
#include "grid.h"
#include "pool.h"
#ifdef PPM_SENSORS
#include "sensors.h"
#endif

inline int pick_emitter(__global const float* cdf, int n_emitters, float u) {
    int lo = 0, hi = n_emitters - 1;
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (u < cdf[mid]) hi = mid; else lo = mid + 1;
    }
    return lo;
}

/* Emission: origin, direction and RGB flux of one photon from emitter e. A row whose scalar power
 * is 0 gives flux 0, never 0/0 (the host floors it anyway: Scene.emitters). A luminaire (rows:
 * position, its local +x and the offset of its table in lum, its local +y) emits from its centre
 * with sample_luminaire_local's weight I / (Phi pdf). */
inline void emit(__global const float4* emitters, __global const float* lum, int e, float total_scalar,
                 float inv_n, Rng* rng, float eps, float3* o, float3* d, float3* flux
#ifdef PPM_EMIT_BINS
                 , __global const float* bcdf, int* bin       /* the light's cell CDF; the cell picked */
#endif
                 )
{
    const float4 a = emitters[4 * e], b = emitters[4 * e + 1], c = emitters[4 * e + 2], pw = emitters[4 * e + 3];
    const int type = (int)a.w;
#ifdef PPM_EMIT_BINS
    float u1 = rng_next(rng), u2 = rng_next(rng);
    if (type != EMITTER_AREA) *bin = warp_cells(bcdf, PPM_EMIT_BINS, rng_next(rng), &u1, &u2);
#else
    const float u1 = rng_next(rng), u2 = rng_next(rng);
#endif
    *flux = pw.w > 0.0f ? pw.xyz * (total_scalar / pw.w) * inv_n : (float3)(0.0f);
    if (type == EMITTER_LUMINAIRE) {
        float w;
        const float3 l = sample_luminaire_local(lum, (uint)b.w, u1, u2, &w);
        *o = a.xyz;
        *d = l.x * b.xyz + l.y * c.xyz + l.z * cross(b.xyz, c.xyz);
        *flux *= w;
    } else if (type == EMITTER_POINT) {
        *o = a.xyz;
        *d = sample_sphere(u1, u2);
    } else if (type == EMITTER_SPOT) {
        *o = a.xyz;
        *d = to_world(sample_cone_pow_local(u1, u2, b.w, c.w), b.xyz);
    } else {
        const float2 bc = sample_triangle(u1, u2);
        const float3 n = normalize(cross(b.xyz, c.xyz));
        *o = a.xyz + bc.x * b.xyz + bc.y * c.xyz + eps * n;
#ifdef PPM_EMIT_BINS
        float u3 = rng_next(rng), u4 = rng_next(rng);
        *bin = warp_cells(bcdf, PPM_EMIT_BINS, rng_next(rng), &u3, &u4);
        *d = to_world(sample_cosine_local(u3, u4), n);
#else
        *d = to_world(sample_cosine_local(rng_next(rng), rng_next(rng)), n);
#endif
    }
}

__kernel void trace_photons(const int n, SCENE_PARAMS,
                            __global const Material* mats, __global const int* prim_mat,
                            __global const float4* emitters, __global const float* cdf, const int n_emitters,
                            __global const float* em_weight, __global const int* em_shadow,
                            __global const float* lum,
                            const float total_scalar, const float inv_n_total,
                            const uint seed, const uint pass, const uint index_offset,
                            const int max_depth, const int slots, const uint slot_stride, const uint lap_stride,
                            const float eps,
                            const float4 grid, const float4 lgrid, const uint mask, const int lap_every,
                            __global float4* ph,
                            __global uint* ph_key, __global uint* ph_lkey, __global uint* ph_info, POOL_PARAMS
#ifdef PPM_EMIT_BINS
                            , __global const int* em_group, __global const float* bin_cdf,
                            __global const float* bin_weight     /* per light group: n^2 floats each */
#endif
#ifdef PPM_SENSORS
                            , SENSOR_PARAMS                /* cl/sensors.h */
#endif
#ifdef PPM_DUMP_RAYS
                            , __global float4* ray_o, __global float4* ray_d   /* max_depth per photon */
#endif
                            )
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    Rng rng = rng_init(seed, pass, STREAM_PHOTON, index_offset + (uint)gid);
    float3 o, d, flux;
    const int e = pick_emitter(cdf, n_emitters, rng_next(&rng));
#ifdef PPM_EMIT_BINS
    const int cells0 = em_group[e] * (PPM_EMIT_BINS * PPM_EMIT_BINS);
    int bin = 0;
    emit(emitters, lum, e, total_scalar, inv_n_total, &rng, eps, &o, &d, &flux, bin_cdf + cells0, &bin);
    flux *= em_weight[e];                       /* power share / selection probability (1: by power) */
    flux *= bin_weight[cells0 + bin];           /* (1 / n^2) / the cell's probability */
    const float bin_tag = (float)bin;
#else
    emit(emitters, lum, e, total_scalar, inv_n_total, &rng, eps, &o, &d, &flux);
    flux *= em_weight[e];                       /* power share / selection probability (1: by power) */
    const float bin_tag = 0.0f;
#endif

    int stored = 0, segments = 0;
    uint chunk_start = PPM_NO_SLOT;             /* the path's current pool chunk (pool_slot) */
    const uint g = index_offset + (uint)gid;
    const int in_lap = in_laplacian_subset(g, (uint)lap_every);
    const uint lap_c = laplacian_column(g, index_offset, (uint)lap_every);
#ifdef PPM_SENSORS
    int s_stored = 0, s_crossed = 0;
#endif
    for (int depth = 0; depth < max_depth && stored < slots; ++depth) {
        Hit hit;
#ifdef PPM_DUMP_RAYS
        ray_o[gid * max_depth + depth] = (float4)(o, 0.0f);
        ray_d[gid * max_depth + depth] = (float4)(d, 1.0f);
#endif
        ++segments;
        const int hit_any = trace_closest(SCENE_ARGS, o, d, 0.0f, INFINITY, &hit);
#ifdef PPM_SENSORS
        /* sensor planes (cl/sensors.h): record this segment's crossings, the path unchanged; the
         * first segment only for lights whose direct part shadow rays compute there (em_shadow) */
        if (depth > 0 || !(em_shadow[e] & PPM_SHADOW_SENSORS))
            sensor_crossings(sensors, n_sensors, o, d, hit_any ? hit.t : INFINITY, eps, flux, sensor_slots,
                             slot_stride, (uint)gid, &s_stored, &s_crossed, sgrid, slgrid, smask,
                             sph, sph_key, sph_lkey);
#endif
        if (!hit_any) break;
        const float3 p = o + hit.t * d;
        const float3 ng = prim_normal(SCENE_ARGS, hit.prim, p);
        const Material m = mats[prim_mat[hit.prim]];
        const int kind = (int)m.color.w;
        const float3 nf = dot(ng, d) < 0.0f ? ng : -ng;
        if (kind == MAT_DIFFUSE) {
            /* a first hit straight from a light whose direct part the eye's shadow rays compute
             * (em_shadow, direct_light = "rays") is not stored (no pool entry either); the path
             * goes on (indirect light) */
            if (depth > 0 || !(em_shadow[e] & PPM_SHADOW_SURFACES)) {
                const uint s = pool_slot(POOL_ARGS, slot_stride, (uint)gid, stored, &chunk_start);   /* pool.h */
                ph[3 * s] = (float4)(p, (float)e);
                ph[3 * s + 1] = (float4)(flux, bin_tag);
                ph[3 * s + 2] = (float4)(-d, 0.0f);
                ph_key[s] = grid_hash(grid_cell(p, grid), mask);
                if (in_lap) ph_lkey[(uint)stored * lap_stride + lap_c] = grid_hash(grid_cell(p, lgrid), mask);
                stored += 1;
            }
            const float q = fmin(1.0f, max3(m.color.xyz));
            if (rng_next(&rng) >= q) break;             /* Russian roulette */
            flux *= m.color.xyz / q;
            const float u1 = rng_next(&rng), u2 = rng_next(&rng);
            d = to_world(sample_cosine_local(u1, u2), nf);
            o = p + eps * nf;
        } else {
            float3 ns = ng;
            const int smooth = prim_shading_normal(SCENE_ARGS, hit.prim, o, d, &ns);   /* before o, d move */
            specular_bounce(&m, kind, p, ng, nf, ns, smooth, eps, 0, &rng, &o, &d, &flux);  /* flux: no eta^2 */
        }
        if (max3(flux) <= 0.0f) break;
    }
    ph_info[gid] = ((uint)stored << PPM_COUNT_SHIFT) | (uint)segments;
#ifdef PPM_SENSORS
    sph_info[gid] = ((uint)s_stored << PPM_COUNT_SHIFT) | (uint)min(s_crossed, (1 << PPM_COUNT_SHIFT) - 1);
#endif
}
