/* Types and small helpers shared by every OpenCL program (float32 only).
 *
 * Buffer layouts (the host builds them in ppm_cl/scene/types.py and ppm_cl/passes.py):
 *   material  (float4 x2): [albedo/reflectance/tint rgb, kind], [emission rgb, ior]
 *   emitter   (float4 x4): [pos or v0, type], [dir or edge1, cos cone], [edge2, falloff], [power rgb, scalar]
 *   hitpoint  structure of arrays: hp_pos (xyz, w = radius^2 unused), hp_nrm (xyz, w = valid flag),
 *             hp_wgt (rgb throughput * BRDF, w = pixel index as float bits)
 *   photon    structure of arrays: ph_pos (xyz, w = as_float(cell key)), ph_pow (rgb flux, w = 0),
 *             ph_dir (xyz = direction towards where the photon came from, w = 0)
 * No float3 in buffers: alignment differs between host and devices.
 */
#ifndef PPM_TYPES_H
#define PPM_TYPES_H

#define MAT_DIFFUSE 0
#define MAT_MIRROR 1
#define MAT_GLASS 2

#define EMITTER_POINT 0
#define EMITTER_SPOT 1
#define EMITTER_AREA 2

#define PPM_PI 3.14159265358979323846f
#define PPM_INV_PI 0.31830988618379067154f

typedef struct {
    float4 color;     /* rgb, w = kind */
    float4 emission;  /* rgb, w = ior */
} Material;

inline float luminance(float3 c) { return 0.2126f * c.x + 0.7152f * c.y + 0.0722f * c.z; }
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
