/* Test-only kernel: one specular bounce of each ray at its closest hit, done exactly as the eye
 * and photon passes do it (prim_normal, prim_shading_normal, specular_bounce), for
 * tests/test_shading_normals.py, which builds it with Device.kernel (not part of the package).
 *
 * org[i] = ray origin, dir[i] = direction (unit). Outputs per ray:
 *   out_d = (new direction, ratio): ratio = the weight's first channel after / before (mirror: the
 *           reflectance; glass: 1 on reflection, tint (* eta^2 with scale_radiance) on refraction)
 *   out_o = (offset origin, prim hit, -1 on a miss)
 *   out_n = (geometric normal, smooth: 1 where the triangle has shading normals)
 *   out_s = (shading normal as prim_shading_normal gives it (the geometric one where flat), kind)
 * Rays that miss or hit a diffuse surface leave the direction as it was. */
#include "types.h"
#include "rng.h"
#include "intersect.h"
#include "bsdf.h"

__kernel void t_bounce(const int n, SCENE_PARAMS,
                       __global const Material* mats, __global const int* prim_mat,
                       __global const float4* org, __global const float4* dir,
                       const uint seed, const int scale_radiance, const float eps,
                       __global float4* out_d, __global float4* out_o, __global float4* out_n,
                       __global float4* out_s)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    Rng rng = rng_init(seed, 0u, STREAM_TEST, (uint)gid);
    float3 o = org[gid].xyz, d = dir[gid].xyz;
    Hit hit;
    if (!trace_closest(SCENE_ARGS, o, d, 0.0f, INFINITY, &hit)) {
        out_d[gid] = (float4)(d, 0.0f);
        out_o[gid] = (float4)(o, -1.0f);
        out_n[gid] = (float4)(0.0f);
        out_s[gid] = (float4)(0.0f);
        return;
    }
    const float3 p = o + hit.t * d;
    const float3 ng = prim_normal(SCENE_ARGS, hit.prim, p);
    const Material m = mats[prim_mat[hit.prim]];
    const int kind = (int)m.color.w;
    const float3 nf = dot(ng, d) < 0.0f ? ng : -ng;
    float3 ns = ng;
    const int smooth = prim_shading_normal(SCENE_ARGS, hit.prim, o, d, &ns);
    float3 w = (float3)(1.0f);
    if (kind != MAT_DIFFUSE) specular_bounce(&m, kind, p, ng, nf, ns, smooth, eps, scale_radiance, &rng, &o, &d, &w);
    out_d[gid] = (float4)(d, w.x);
    out_o[gid] = (float4)(o, (float)hit.prim);
    out_n[gid] = (float4)(ng, (float)smooth);
    out_s[gid] = (float4)(ns, (float)kind);
}
