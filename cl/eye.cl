/* Eye pass: one camera ray per pixel, followed through mirror and glass to the first diffuse
 * surface, where it leaves a hitpoint. Emission seen on the way (area lights) goes to `direct`.
 *
 * Camera: dir = normalize(fwd + sx * right + sy * up) with sx, sy in [-1, 1] over the image
 * (right and up are pre-scaled by the host by tan(fov/2) and the aspect ratio).
 * jitter = 0: pixel centres (classic PPM); 1: a new uniform position in the pixel every pass (SPPM);
 * 2: the pixel's scrambled Sobol point of this pass (rng.h, pixel_sobol: stratified across passes).
 *
 * Edge rays (ppm_cl/footprint.py): in the pixels the host marks in `edge_px`, `edge_rays` more eye
 * rays per pass, from other points of the pixel, gather only the emission they see; `direct` is
 * then the mean over all 1 + edge_rays rays (each an unbiased sample of the pixel's emission), while
 * the hitpoint, and so the photon part, stays the first ray's.
 */
#include "types.h"
#include "rng.h"
#include "intersect.h"
#include "bsdf.h"

#define STREAM_EDGE 5u

/* The pixel position (jx, jy) in [0, 1)^2 of eye ray `k` of pass `pass`: k = 0 the pass's main
 * sample, k >= 1 the edge rays (their own Sobol sequence, points (pass - 1) edge_rays + k - 1). */
inline float2 eye_sample(const int jitter, const uint seed, const uint pass, const uint gid, const int k,
                         const int edge_rays, Rng* rng) {
    if (jitter == 0) return (float2)(0.5f);
    if (jitter == 1) { const float a = rng_next(rng); return (float2)(a, rng_next(rng)); }
    if (k == 0) return pixel_sobol(seed, pass, gid);
    return pixel_sobol(seed ^ 0x9e3779b9u, (pass - 1u) * (uint)edge_rays + (uint)k, gid);
}

/* Follows the ray through mirror and glass; returns the emission seen and, at the first diffuse
 * surface, writes the hitpoint (pos.w unused, nrm.w = 1 marks it valid, wgt = throughput x albedo / pi). */
inline float3 eye_path(SCENE_PARAMS, __global const Material* mats, __global const int* prim_mat,
                       float3 o, float3 d, const int max_depth, const float eps, Rng* rng,
                       float4* pos, float4* nrm, float4* wgt) {
    float3 thr = (float3)(1.0f);
    float3 emitted = (float3)(0.0f);
    for (int depth = 0; depth < max_depth; ++depth) {
        Hit hit;
        if (!trace_closest(SCENE_ARGS, o, d, 0.0f, INFINITY, &hit)) break;
        const float3 p = o + hit.t * d;
        const float3 ng = prim_normal(SCENE_ARGS, hit.prim, p);
        const Material m = mats[prim_mat[hit.prim]];
        const int kind = (int)m.color.w;
        const float cosd = dot(ng, d);
        const float3 nf = cosd < 0.0f ? ng : -ng;   /* faces the incoming ray */
        if (cosd < 0.0f) emitted += thr * m.emission.xyz;   /* one-sided emitters */
        if (kind == MAT_DIFFUSE) {
            *pos = (float4)(p, 0.0f);
            *nrm = (float4)(nf, 1.0f);
            *wgt = (float4)(thr * m.color.xyz * PPM_INV_PI, 0.0f);
            break;
        } else {
            float3 ns = ng;
            const int smooth = prim_shading_normal(SCENE_ARGS, hit.prim, o, d, &ns);   /* before o, d move */
            specular_bounce(&m, kind, p, ng, nf, ns, smooth, eps, 1, rng, &o, &d, &thr);   /* radiance: eta^2 scaling */
        }
        if (max3(thr) <= 0.0f) break;
    }
    return emitted;
}

__kernel void eye_pass(const int n, SCENE_PARAMS,
                       __global const Material* mats, __global const int* prim_mat,
                       const float4 cam_pos, const float4 cam_fwd, const float4 cam_right, const float4 cam_up,
                       const int width, const int height, const uint seed, const uint pass,
                       const int jitter, const int max_depth, const float eps,
                       const int edge_rays, __global const uchar* edge_px,
                       __global float4* hp_pos, __global float4* hp_nrm, __global float4* hp_wgt,
                       __global float4* direct)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    const int px = gid % width, py = gid / width;
    Rng rng = rng_init(seed, pass, STREAM_EYE, (uint)gid);
    const int rays = 1 + ((edge_rays > 0 && jitter != 0 && edge_px[gid]) ? edge_rays : 0);
    float4 pos = (float4)(0.0f), nrm = (float4)(0.0f), wgt = (float4)(0.0f);
    float3 emitted = (float3)(0.0f);
    for (int k = 0; k < rays; ++k) {
        if (k == 1) rng = rng_init(seed, pass, STREAM_EDGE, (uint)gid);   /* the main ray's numbers do not depend on edge rays */
        const float2 j = eye_sample(jitter, seed, pass, (uint)gid, k, edge_rays, &rng);
        const float sx = 2.0f * ((float)px + j.x) / (float)width - 1.0f;
        const float sy = 1.0f - 2.0f * ((float)py + j.y) / (float)height;
        const float3 d = normalize(cam_fwd.xyz + sx * cam_right.xyz + sy * cam_up.xyz);
        float4 p4, n4, w4;
        emitted += eye_path(SCENE_ARGS, mats, prim_mat, cam_pos.xyz, d, max_depth, eps, &rng,
                            k == 0 ? &pos : &p4, k == 0 ? &nrm : &n4, k == 0 ? &wgt : &w4);
    }
    hp_pos[gid] = pos;
    hp_nrm[gid] = nrm;
    hp_wgt[gid] = wgt;
    direct[gid] = (float4)(emitted / (float)rays, 0.0f);
}
