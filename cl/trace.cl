/* Batch ray queries over the scene BVH (used by ppm_cl/intersect.py and the benchmarks).
 *
 * org[i] = (origin, tmin), dir[i] = (direction, tmax); t is parametric along dir.
 * intersect_rays: closest hit; t_out = INFINITY and prim_out = -1 on a miss, nrm_out = unit
 *                 geometric normal (not flipped toward the ray), w = 0; zero on a miss.
 * occluded_rays:  occ_out = 1 if anything is hit in (tmin, tmax), else 0.
 * visible_from_point: vis_out[i] = 1 if the point pos[i] (a hitpoint; nrm[i].w > 0 where there is
 *                 one) sees the point `target` from the side its normal nrm[i] faces: the target is
 *                 in front (dot(target - p, n) > 0), farther than eps, and nothing is hit on the
 *                 segment between them but within eps of its ends (ppm_cl/direct.py: a point
 *                 light's shadow rays at the eye pass's hitpoints, without a host round trip).
 * shade_rays:     intersect_rays, and sh_out = the shading normal at the hit (prim_shading_normal),
 *                 w = 1 where the triangle has shading normals; the geometric normal, w = 0, where
 *                 not; zero on a miss.
 */
#include "intersect.h"

__kernel void intersect_rays(const int n, SCENE_PARAMS,
                             __global const float4* org, __global const float4* dir,
                             __global float* t_out, __global int* prim_out, __global float4* nrm_out) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 o = org[i], d = dir[i];
    Hit h;
    float3 nrm = (float3)(0.0f);
    if (trace_closest(SCENE_ARGS, o.xyz, d.xyz, o.w, d.w, &h)) {
        nrm = prim_normal(SCENE_ARGS, h.prim, o.xyz + h.t * d.xyz);
    }
    t_out[i] = h.t;
    prim_out[i] = h.prim;
    nrm_out[i] = (float4)(nrm, 0.0f);
}

__kernel void occluded_rays(const int n, SCENE_PARAMS,
                            __global const float4* org, __global const float4* dir,
                            __global int* occ_out) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 o = org[i], d = dir[i];
    occ_out[i] = trace_any(SCENE_ARGS, o.xyz, d.xyz, o.w, d.w);
}

__kernel void visible_from_point(const int n, SCENE_PARAMS,
                                 __global const float4* pos, __global const float4* nrm,
                                 const float4 target, const float eps, __global char* vis_out) {
    int i = get_global_id(0);
    if (i >= n) return;
    const float4 nw = nrm[i];
    const float3 p = pos[i].xyz, d = target.xyz - p;
    const float r = sqrt(dot(d, d));
    int vis = 0;
    if (nw.w > 0.0f && dot(d, nw.xyz) > 0.0f && r > eps) {
        const float rel = eps / r;
        vis = !trace_any(SCENE_ARGS, p, d, rel, 1.0f - rel);
    }
    vis_out[i] = (char)vis;
}

__kernel void shade_rays(const int n, SCENE_PARAMS,
                         __global const float4* org, __global const float4* dir,
                         __global float* t_out, __global int* prim_out, __global float4* nrm_out,
                         __global float4* sh_out) {
    int i = get_global_id(0);
    if (i >= n) return;
    float4 o = org[i], d = dir[i];
    Hit h;
    float3 nrm = (float3)(0.0f), ns = (float3)(0.0f);
    int smooth = 0;
    if (trace_closest(SCENE_ARGS, o.xyz, d.xyz, o.w, d.w, &h)) {
        nrm = prim_normal(SCENE_ARGS, h.prim, o.xyz + h.t * d.xyz);
        ns = nrm;
        smooth = prim_shading_normal(SCENE_ARGS, h.prim, o.xyz, d.xyz, &ns);
    }
    t_out[i] = h.t;
    prim_out[i] = h.prim;
    nrm_out[i] = (float4)(nrm, 0.0f);
    sh_out[i] = (float4)(ns, (float)smooth);
}
