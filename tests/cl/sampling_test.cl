/* Test-only kernels: expose the device helpers of rng.h, sampling.h, bsdf.h, grid.h and
 * smoothing.h (in cl/) to the tests in tests/ (test_sampling.py, test_smoothing.py, test_gather.py),
 * which build this file with Device.kernel(TEST_CL, ...): it is not part of the package, and nothing
 * in the renderer uses it.
 *
 * The smoothing kernels need the KA<n>/LA<n> defines of ppm_cl.smoothing.defines(); the other
 * kernels build without defines. Every kernel takes `const int n` first (Device.launch). */
#include "types.h"
#include "rng.h"
#include "sampling.h"
#include "bsdf.h"
#include "grid.h"

/* k consecutive rng_next() numbers of stream (seed, pass, STREAM_TEST, gid). */
__kernel void t_rng(const int n, const uint seed, const uint pass, const int k, __global float* out)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    Rng r = rng_init(seed, pass, STREAM_TEST, (uint)gid);
    for (int j = 0; j < k; ++j) out[gid * k + j] = rng_next(&r);
}

/* which: 0 sample_sphere, 1 sample_cosine_local, 2 sample_cone_pow_local(cos_max, expo). */
__kernel void t_directions(const int n, const uint seed, const uint pass, const int which,
                           const float cos_max, const float expo, __global float4* out)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    Rng r = rng_init(seed, pass, STREAM_TEST, (uint)gid);
    const float u1 = rng_next(&r), u2 = rng_next(&r);
    float3 d;
    if (which == 0) d = sample_sphere(u1, u2);
    else if (which == 1) d = sample_cosine_local(u1, u2);
    else d = sample_cone_pow_local(u1, u2, cos_max, expo);
    out[gid] = (float4)(d, 0.0f);
}

__kernel void t_triangle(const int n, const uint seed, const uint pass, __global float2* out)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    Rng r = rng_init(seed, pass, STREAM_TEST, (uint)gid);
    const float u1 = rng_next(&r), u2 = rng_next(&r);
    out[gid] = sample_triangle(u1, u2);
}

/* A cosine lobe around normal[gid] (unit), through to_world. */
__kernel void t_to_world(const int n, const uint seed, const uint pass, __global const float4* normal,
                         __global float4* out)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    Rng r = rng_init(seed, pass, STREAM_TEST, (uint)gid);
    const float u1 = rng_next(&r), u2 = rng_next(&r);
    out[gid] = (float4)(to_world(sample_cosine_local(u1, u2), normal[gid].xyz), 0.0f);
}

/* The basis of types.h onb(): t and b for normal[gid]. */
__kernel void t_onb(const int n, __global const float4* normal, __global float4* t_out, __global float4* b_out)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    float3 t, b;
    onb(normal[gid].xyz, &t, &b);
    t_out[gid] = (float4)(t, 0.0f);
    b_out[gid] = (float4)(b, 0.0f);
}

/* out[gid] = (F, cos_t) of fresnel_dielectric(cos_i[gid], eta[gid]). */
__kernel void t_fresnel(const int n, __global const float* cos_i, __global const float* eta, __global float2* out)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    float ct;
    const float F = fresnel_dielectric(cos_i[gid], eta[gid], &ct);
    out[gid] = (float2)(F, ct);
}

/* Reflection and refraction of unit d[gid] at unit normal nrm[gid] (dot(d, n) < 0), eta[gid].
 * refr.w = 1 on total internal reflection (refr.xyz is then undefined). */
__kernel void t_reflect_refract(const int n, __global const float4* d, __global const float4* nrm,
                                __global const float* eta, __global float4* refl, __global float4* refr)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    const float3 dd = d[gid].xyz, nn = nrm[gid].xyz;
    refl[gid] = (float4)(reflect_dir(dd, nn), 0.0f);
    const float cos_i = -dot(dd, nn);
    float ct;
    const float F = fresnel_dielectric(cos_i, eta[gid], &ct);
    if (F >= 1.0f) { refr[gid] = (float4)(0.0f, 0.0f, 0.0f, 1.0f); return; }
    refr[gid] = (float4)(refract_dir(dd, nn, eta[gid], cos_i, ct), 0.0f);
}

/* glass_scatter of direction d at geometric normal ng with a fresh uniform number per item:
 * out.xyz = new direction, out.w = the returned eta ratio; noff = offset normal. */
__kernel void t_glass(const int n, const uint seed, const uint pass, const float4 d, const float4 ng,
                      const float ior, __global float4* out, __global float4* noff)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    Rng r = rng_init(seed, pass, STREAM_TEST, (uint)gid);
    float3 dd = d.xyz, no;
    const float ratio = glass_scatter(&dd, ng.xyz, ior, rng_next(&r), &no);
    out[gid] = (float4)(dd, ratio);
    noff[gid] = (float4)(no, 0.0f);
}

/* The photon pass's grid key of pos[gid] (grid.h), and its cell. */
__kernel void t_grid_key(const int n, __global const float4* pos, const float4 grid, const uint mask,
                         __global uint* key, __global int4* cell)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    const int4 c = grid_cell(pos[gid].xyz, grid);
    cell[gid] = c;
    key[gid] = grid_hash(c, mask);
}

#ifdef KA0
#include "smoothing.h"
/* kernel_value and kernel_laplacian of smoothing.h at t[gid]. */
__kernel void t_kernel_eval(const int n, __global const float* t, __global float* value, __global float* lap)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    value[gid] = kernel_value(t[gid]);
    lap[gid] = kernel_laplacian(t[gid]);
}
#endif

/* sample_luminaire_local (sampling.h) on the luminaire table `lum` at offset `off`, with the first two
 * numbers of stream (seed, pass, STREAM_TEST, gid) (t_rng's): direction xyz, weight I / (Phi pdf) in w. */
__kernel void t_luminaire(const int n, const uint seed, const uint pass, __global const float* lum,
                          const uint off, __global float4* out)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    Rng r = rng_init(seed, pass, STREAM_TEST, (uint)gid);
    const float u1 = rng_next(&r), u2 = rng_next(&r);
    float w;
    const float3 d = sample_luminaire_local(lum, off, u1, u2, &w);
    out[gid] = (float4)(d, w);
}

/* pixel_sobol(seed, pass, pixel) for passes 1..k of pixel `gid` (rng.h). */
__kernel void t_pixel_sobol(const int n, const uint seed, const int k, __global float2* out)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    for (int j = 0; j < k; ++j) out[gid * k + j] = pixel_sobol(seed, (uint)(j + 1), (uint)gid);
}

/* Guided emission's primary-sample warp (sampling.h warp_cells) over cells x cells cells of cdf:
 * out = (u1, u2 warped, the cell returned, 0). */
__kernel void t_warp_cells(const int n, const uint seed, const uint pass, const int cells,
                           __global const float* cdf, __global float4* out)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    Rng r = rng_init(seed, pass, STREAM_TEST, (uint)gid);
    float u1 = rng_next(&r), u2 = rng_next(&r);
    const float u0 = rng_next(&r);
    const int b = warp_cells(cdf, cells, u0, &u1, &u2);
    out[gid] = (float4)(u1, u2, (float)b, 0.0f);
}

__kernel void t_atan2(const int n, __global const float2* yx, __global float* out)
{
    int i = get_global_id(0);
    if (i >= n) return;
    out[i] = ppm_atan2(yx[i].x, yx[i].y);
}

__kernel void t_sincos(const int n, __global const float* x, __global float2* out)
{
    int i = get_global_id(0);
    if (i >= n) return;
    out[i] = ppm_sincos(x[i]);
}

__kernel void t_pow(const int n, __global const float2* xy, __global float* out)
{
    int i = get_global_id(0);
    if (i >= n) return;
    out[i] = ppm_pow(xy[i].x, xy[i].y);
}
