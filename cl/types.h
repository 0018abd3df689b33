/* Types and small helpers shared by every OpenCL program (float32 only).
 *
 * Built only through ppm_cl.device.Device.program, which passes the shared constants of
 * ppm_cl/constants.py as -D defines (MAT_*, EMITTER_*, PPM_LUMA_R/G/B, PPM_EMPTY_KEY,
 * PPM_COUNT_SHIFT, RADIX_MAX_BINS, PPM_PLANE_PAD, PPM_LUMINAIRE_HEADER, PPM_POOL_*, PPM_NO_SLOT) and
 * starts every source with the struct declarations generated from the numpy dtypes of
 * ppm_cl/layouts.py (PPM_LAYOUTS): Material.
 *
 * Buffer layouts. The one struct:
 *   Material  (ppm_cl.layouts.MATERIAL, packed by Scene.material_table): color = [albedo/reflectance/
 *             tint rgb, kind (MAT_*)], emission = [emitted radiance rgb, ior]
 * Everything else is float4 (or uint, int) arrays, indexed by hand:
 *   emitters  4 float4 per emitter (Scene.emitters): [pos or v0, type (EMITTER_*)],
 *             [dir or edge1, cos cone], [edge2, falloff], [power rgb, scalar power]; emitter_cdf floats (the selection CDF),
 *             emitter_weight floats (power share / selection probability; ppm_cl/guided.py);
 *             a luminaire (EMITTER_LUMINAIRE): [pos, type], [local +x (C0), offset of its table in lum],
 *             [local +y (C90), 0], [power rgb, scalar power]
 *   lum       (photons.cl) every luminaire's sampling table, floats (Scene.luminaire_table): nC, nG
 *             (PPM_LUMINAIRE_HEADER floats), C edges, gamma edges, 1 - cos and 1 + cos of them, marginal
 *             CDF, conditional CDFs, candela / flux, cell pdf; read by sample_luminaire_local (sampling.h)
 *   scene     bvh_nodes, bvh_prims, tri_verts, spheres: see intersect.h (ppm_cl/scene/buffers.py)
 *   hitpoints (eye.cl) one float4 per pixel in each of hp_pos (position, w = 0), hp_nrm (normal facing
 *             the eye ray, w = 1 if there is a hitpoint, else 0), hp_wgt (throughput * diffuse BRDF,
 *             w = 0) and direct (emission seen on the way, w = 0)
 *   photons   (photons.cl) pool entry s is three float4 at ph[3 s .. 3 s + 2]: (position, emitter row),
 *             (flux rgb, 0), (direction towards where the photon came from, 0); the k-th stored photon
 *             of path i is entry pool_entry(pool_chunk, N, i, k) (pool.h); its grid keys are ph_key[s]
 *             and ph_lkey; per path, seg_count = stored << PPM_COUNT_SHIFT | ray segments
 *   grids     (gather.cl) the sorted photons as float planes of ppm_cl.constants.plane_stride floats:
 *             pos x, y, z, cell tag; flux r, g, b; dir x, y, z; and (table + 1) uint cell starts
 * No float3 in buffers: its alignment differs between host and devices.
 */
#ifndef PPM_TYPES_H
#define PPM_TYPES_H

#define PPM_PI 3.14159265358979323846f
#define PPM_INV_PI 0.31830988618379067154f

#if !defined(PPM_COUNT_SHIFT) || !defined(PPM_LAYOUTS)
#error "build with ppm_cl.device.Device.program (the defines of ppm_cl.constants, the ppm_cl.layouts structs)"
#endif

/* Rec. 709 luminance (ppm_cl.constants.LUMINANCE_WEIGHTS). */
inline float luminance(float3 c) { return PPM_LUMA_R * c.x + PPM_LUMA_G * c.y + PPM_LUMA_B * c.z; }
inline float max3(float3 c) { return fmax(c.x, fmax(c.y, c.z)); }

/* An orthonormal basis around unit n (Duff et al. 2017, branchless). */
inline void onb(float3 n, float3* t, float3* b) {
    float s = copysign(1.0f, n.z);
    float a = -1.0f / (s + n.z);
    float c = n.x * n.y * a;
    *t = (float3)(1.0f + s * n.x * n.x * a, s * c, -s * n.x);
    *b = (float3)(c, s + n.y * n.y * a, -n.y);
}

#endif
