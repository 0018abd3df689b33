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
 * direct_point, direct_area: the direct irradiance at hitpoints from one point-like light (a
 *                 point or spot light, a measured luminaire) or one area light, behind shadow rays
 *                 as in visible_from_point (ppm_cl/direct.py: the image's hitpoints, the sensors'
 *                 area part); see each kernel.
 * shade_rays:     intersect_rays, and sh_out = the shading normal at the hit (prim_shading_normal),
 *                 w = 1 where the triangle has shading normals; the geometric normal, w = 0, where
 *                 not; zero on a miss.
 */
#include "intersect.h"
#include "rng.h"
#include "sampling.h"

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

/* Whether nothing lies on the segment from x to x + d (length r) but within eps of its ends: one
 * shadow ray (visible_from_point, direct_point, direct_area). */
inline int segment_clear(SCENE_PARAMS, const float3 x, const float3 d, const float r, const float eps) {
    const float rel = eps / r;
    return !trace_any(SCENE_ARGS, x, d, rel, 1.0f - rel);
}

__kernel void visible_from_point(const int n, SCENE_PARAMS,
                                 __global const float4* pos, __global const float4* nrm,
                                 const float4 target, const float eps, __global char* vis_out) {
    int i = get_global_id(0);
    if (i >= n) return;
    const float4 nw = nrm[i];
    const float3 p = pos[i].xyz, d = target.xyz - p;
    const float r = sqrt(dot(d, d));
    vis_out[i] = (char)(nw.w > 0.0f && dot(d, nw.xyz) > 0.0f && r > eps && segment_clear(SCENE_ARGS, p, d, r, eps));
}

/* A point or spot light's intensity towards the unit direction w leaving it, over its rgb: a spot's
 * cos^n of the angle to `axis` (w: n) inside the cone whose cosine is cos_cone, 0 outside; 1 for
 * a point light (cos_cone < -1). */
inline float spot_factor(const float3 w, const float4 axis, const float cos_cone) {
    if (cos_cone < -1.0f) return 1.0f;
    const float ca = dot(w, axis.xyz);
    return ca < cos_cone ? 0.0f : (axis.w > 0.0f ? ppm_pow(ca, axis.w) : 1.0f);
}

/* The cell j in 0 .. n - 2 of the increasing a[0 .. n-1] that holds v: the last j with a[j] <= v,
 * clipped to the table (numpy's clip(searchsorted(a, v, "right") - 1, 0, n - 2)). */
inline int table_cell(__global const float* a, const int n, const float v) {
    int lo = 0, hi = n - 1;                           /* the first index with a[idx] > v, in [0, n - 1] */
    while (lo < hi) {
        const int mid = (lo + hi) >> 1;
        if (a[mid] > v) hi = mid; else lo = mid + 1;
    }
    if (a[lo] <= v) lo += 1;                          /* v >= a[n - 1]: past the end */
    return clamp(lo - 1, 0, n - 2);
}

/* A measured luminaire's candela towards the unit direction w leaving it, whose local +X, +Y, +Z
 * (zenith; gamma = 0 is -Z) are the world directions fx, fy, fz: bilinear in (C, gamma) degrees
 * over table = [C angles (nc, 0..360), gamma angles (ng), candela (nc x ng, by C)], periodic in C,
 * 0 outside the gamma range (as ppm_cl.photometry.Photometry.intensity). */
inline float luminaire_candela(const float3 w, const float4 fx, const float4 fy, const float4 fz,
                               const int nc, const int ng, __global const float* table) {
    const float lx = dot(w, fx.xyz), ly = dot(w, fy.xyz), lz = dot(w, fz.xyz);
    const float g = ppm_atan2(sqrt(lx * lx + ly * ly), -lz) * 57.29577951308232f;   /* degrees */
    float cd = ppm_atan2(ly, lx) * 57.29577951308232f;
    if (cd < 0.0f) cd += 360.0f;
    if (cd >= 360.0f) cd = 0.0f;
    __global const float* C = table;
    __global const float* G = table + nc;
    __global const float* T = table + nc + ng;
    if (!(g >= G[0] && g <= G[ng - 1])) return 0.0f;
    const int j = table_cell(C, nc, cd), k = table_cell(G, ng, g);
    const float t = (cd - C[j]) / (C[j + 1] - C[j]), s = (g - G[k]) / (G[k + 1] - G[k]);
    return (1.0f - t) * ((1.0f - s) * T[j * ng + k] + s * T[j * ng + k + 1])
           + t * ((1.0f - s) * T[(j + 1) * ng + k] + s * T[(j + 1) * ng + k + 1]);
}

/* direct_point: out[i] (+)= the irradiance at pos[i] (normal nrm[i], nrm[i].w > 0 where there is a
 * point) from one point-like light at `position`: rgb * f(w) cos / d^2, w the unit direction from
 * the light to the point, 0 where it is behind, within eps, where f is 0, or shadowed. With
 * nc = 0 a point or spot light: f = spot_factor(w, ax, rgb.w) (ax: the spot's axis, w its falloff
 * exponent; rgb.w: the cone's cosine, -2 for a point light), rgb the radiant intensity; with
 * nc > 0 a measured luminaire: f = luminaire_candela (ax, ay, az its local axes; table its nc C and
 * ng gamma angles and candela), rgb its W/sr per cd. One launch per light. `position.w` must be 0:
 * the float3 arithmetic of the traversal carries a vector's fourth lane along, and a -2 there made
 * a first version 13x slower on PoCL's CPU device (75 against 6 ms at 512x384, smallppm) through
 * denormal operands, which BUILD_OPTIONS' -cl-denorms-are-zero (ppm_cl/device.py) now also
 * flushes. `add` = 0 writes, 1 adds. */
__kernel void direct_point(const int n, SCENE_PARAMS,
                           __global const float4* pos, __global const float4* nrm,
                           const float4 position, const float4 ax, const float4 ay, const float4 az,
                           const float4 rgb, const int nc, const int ng, __global const float* table,
                           const float eps, const int add, __global float4* out) {
    int i = get_global_id(0);
    if (i >= n) return;
    const float4 nw = nrm[i];
    float3 E = (float3)(0.0f);
    if (nw.w > 0.0f) {
        const float3 x = pos[i].xyz;
        const float3 d = position.xyz - x;
        const float r2 = dot(d, d), r = sqrt(r2);
        const float c = dot(d, nw.xyz) / r;
        if (r > eps && c > PPM_GRAZING_COS) {
            const float3 w = -d / r;
            const float f = nc > 0 ? luminaire_candela(w, ax, ay, az, nc, ng, table) : spot_factor(w, ax, rgb.w);
            if (f > 0.0f && segment_clear(SCENE_ARGS, x, d, r, eps)) E = rgb.xyz * (f * c / r2);
        }
    }
    const float4 v = (float4)(E, 0.0f);
    out[i] = add ? out[i] + v : v;
}

/* The first of triangles t0 .. t0 + n - 1 whose area CDF (v0.w) exceeds u (the last if none). */
inline int area_triangle_at(__global const AreaTriangle* at, const int t0, const int n, const float u) {
    int lo = t0, hi = t0 + n - 1;
    while (lo < hi) {
        const int mid = (lo + hi) >> 1;
        if (at[mid].v0.w > u) hi = mid; else lo = mid + 1;
    }
    return lo;
}

/* direct_area: out[i] (+)= pass `pass`'s estimate of one area light's irradiance at pos[i]:
 * `samples` points y stratified over its area CDF (the triangles t0 .. t0 + nt - 1 of `at`),
 * uniform in the triangle picked, (A / m) sum L cos cos' / d^2 V (`radiance`: rgb L, w the total
 * area A); Philox keyed by (seed, pass), counted by (i, stream), 3 numbers per sample. */
__kernel void direct_area(const int n, SCENE_PARAMS,
                          __global const float4* pos, __global const float4* nrm,
                          const float4 radiance, const int t0, const int nt, __global const AreaTriangle* at,
                          const int samples, const float eps, const uint seed, const uint pass,
                          const uint stream, const int add, __global float4* out) {
    int i = get_global_id(0);
    if (i >= n) return;
    const float4 nw = nrm[i];
    float g = 0.0f;
    if (nw.w > 0.0f) {
        const float3 x = pos[i].xyz, nx = nw.xyz;
        Rng rng = rng_init(seed, pass, stream, (uint)i);
        const float inv_m = 1.0f / (float)samples;
        for (int s = 0; s < samples; s++) {
            const float u = ((float)s + rng_next(&rng)) * inv_m;       /* stratified over the area */
            const float u1 = rng_next(&rng), u2 = rng_next(&rng);
            const AreaTriangle T = at[area_triangle_at(at, t0, nt, u)];
            const float su = sqrt(u1);
            const float3 y = T.v0.xyz + (su * (1.0f - u2)) * T.e1.xyz + (su * u2) * T.e2.xyz;
            const float3 d = y - x;
            const float r2 = dot(d, d), r = sqrt(r2);
            if (!(r > eps)) continue;                     /* no ray to test, no finite 1/d^2 */
            const float cx = dot(d, nx) / r, cy = -dot(d, T.normal.xyz) / r;
            if (!(cx > PPM_GRAZING_COS && cy > PPM_GRAZING_COS)) continue;
            if (segment_clear(SCENE_ARGS, x, d, r, eps)) g += cx * cy / r2;
        }
    }
    const float4 v = (float4)(radiance.xyz * (radiance.w * g / (float)samples), 0.0f);
    out[i] = add ? out[i] + v : v;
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
