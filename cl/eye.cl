/* Eye pass: one camera ray per pixel, followed through mirror and glass to the first diffuse
 * surface, where it leaves a hitpoint. Emission seen on the way (area lights) goes to `direct`.
 *
 * Camera: dir = normalize(fwd + sx * right + sy * up) with sx, sy in [-1, 1] over the image
 * (right and up are pre-scaled by the host by tan(fov/2) and the aspect ratio).
 * jitter = 0: pixel centres (classic PPM); 1: a new uniform position in the pixel every pass (SPPM);
 * 2: the pixel's scrambled Sobol point of this pass (rng.h, pixel_sobol: stratified across passes).
 */
#include "types.h"
#include "rng.h"
#include "intersect.h"
#include "bsdf.h"

__kernel void eye_pass(const int n, SCENE_PARAMS,
                       __global const Material* mats, __global const int* prim_mat,
                       const float4 cam_pos, const float4 cam_fwd, const float4 cam_right, const float4 cam_up,
                       const int width, const int height, const uint seed, const uint pass,
                       const int jitter, const int max_depth, const float eps,
                       __global float4* hp_pos, __global float4* hp_nrm, __global float4* hp_wgt,
                       __global float4* direct)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    const int px = gid % width, py = gid / width;
    Rng rng = rng_init(seed, pass, STREAM_EYE, (uint)gid);
    float jx = 0.5f, jy = 0.5f;
    if (jitter == 1) { jx = rng_next(&rng); jy = rng_next(&rng); }
    else if (jitter == 2) { const float2 u = pixel_sobol(seed, pass, (uint)gid); jx = u.x; jy = u.y; }
    const float sx = 2.0f * ((float)px + jx) / (float)width - 1.0f;
    const float sy = 1.0f - 2.0f * ((float)py + jy) / (float)height;
    float3 o = cam_pos.xyz;
    float3 d = normalize(cam_fwd.xyz + sx * cam_right.xyz + sy * cam_up.xyz);
    float3 thr = (float3)(1.0f);
    float3 emitted = (float3)(0.0f);
    float4 pos = (float4)(0.0f), nrm = (float4)(0.0f), wgt = (float4)(0.0f);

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
            pos = (float4)(p, 0.0f);
            nrm = (float4)(nf, 1.0f);
            wgt = (float4)(thr * m.color.xyz * PPM_INV_PI, 0.0f);
            break;
        } else {
            float3 ns = ng;
            const int smooth = prim_shading_normal(SCENE_ARGS, hit.prim, o, d, &ns);   /* before o, d move */
            specular_bounce(&m, kind, p, ng, nf, ns, smooth, eps, 1, &rng, &o, &d, &thr);   /* radiance: eta^2 scaling */
        }
        if (max3(thr) <= 0.0f) break;
    }
    hp_pos[gid] = pos;
    hp_nrm[gid] = nrm;
    hp_wgt[gid] = wgt;
    direct[gid] = (float4)(emitted, 0.0f);
}
