/* Scattering at the three materials: diffuse (Lambert), mirror, glass (smooth dielectric); the
 * specular bounce that the eye pass and the photon pass share. */
#ifndef PPM_BSDF_H
#define PPM_BSDF_H
#include "types.h"
#include "rng.h"

inline float3 reflect_dir(float3 d, float3 n) { return d - 2.0f * dot(d, n) * n; }

/* Unpolarised Fresnel reflectance for a ray with cos_i = |cos| to the normal, relative index
 * eta = eta_t / eta_i. Returns 1 on total internal reflection; *cos_t gets the refracted cosine. */
inline float fresnel_dielectric(float cos_i, float eta, float* cos_t) {
    float sin2_t = (1.0f - cos_i * cos_i) / (eta * eta);
    if (sin2_t >= 1.0f) { *cos_t = 0.0f; return 1.0f; }
    float ct = sqrt(1.0f - sin2_t);
    float rs = (cos_i - eta * ct) / (cos_i + eta * ct);
    float rp = (eta * cos_i - ct) / (eta * cos_i + ct);
    *cos_t = ct;
    return 0.5f * (rs * rs + rp * rp);
}

/* Refraction of unit d through a surface with unit normal n facing against d (dot(d,n) < 0). */
inline float3 refract_dir(float3 d, float3 n, float eta, float cos_i, float cos_t) {
    return normalize(d / eta + (cos_i / eta - cos_t) * n);
}

/* One glass interaction: picks reflection with probability F (so the weight is unchanged),
 * else refraction; updates the direction, the oriented normal for the offset and returns
 * eta_i/eta_t of the crossing (1 on reflection) for radiance scaling. */
inline float glass_scatter(float3* d, float3 n_geom, float ior, float u, float3* n_off) {
    float c = dot(*d, n_geom);
    int entering = c < 0.0f;
    float3 n = entering ? n_geom : -n_geom;
    float eta = entering ? ior : 1.0f / ior;
    float cos_i = fabs(c), cos_t;
    float F = fresnel_dielectric(cos_i, eta, &cos_t);
    if (u < F) {
        *d = reflect_dir(*d, n);
        *n_off = n;
        return 1.0f;
    }
    *d = refract_dir(*d, n, eta, cos_i, cos_t);
    *n_off = -n;
    return 1.0f / eta;
}

/* v, or v mirrored about the plane with unit normal n when it lies below it: dot(result, n) >= 0.
 * A unit v stays unit, and the result is continuous where the mirroring starts (dot(v, n) = 0). */
inline float3 to_side(float3 v, float3 n) {
    const float c = dot(v, n);
    return c < 0.0f ? v - 2.0f * c * n : v;
}

/* glass_scatter with a shading normal ns (unit, either orientation) for the reflection, the
 * refraction and Fresnel, while the geometric normal n_geom decides entering or leaving and the
 * offset side. The caller ensures that the ray arrives in front of ns (specular_bounce). An
 * outgoing direction on the wrong side of the geometric surface (a reflection into it, a
 * refraction back out of it) is mirrored about the geometric tangent plane (to_side). */
inline float glass_scatter_shading(float3* d, float3 n_geom, float3 ns, float ior, float u, float3* n_off) {
    float c = dot(*d, n_geom);
    int entering = c < 0.0f;
    float3 n = entering ? n_geom : -n_geom;
    float3 s = dot(ns, n) < 0.0f ? -ns : ns;
    float eta = entering ? ior : 1.0f / ior;
    float cos_i = -dot(*d, s), cos_t;
    float F = fresnel_dielectric(cos_i, eta, &cos_t);
    if (u < F) {
        *d = to_side(reflect_dir(*d, s), n);
        *n_off = n;
        return 1.0f;
    }
    *d = to_side(refract_dir(*d, s, eta, cos_i, cos_t), -n);
    *n_off = -n;
    return 1.0f / eta;
}

/* The specular bounce of an eye or photon path at p, on a mirror (kind MAT_MIRROR) or glass
 * (anything else) material m: ng the geometric normal, nf the normal facing the incoming
 * direction *d. Updates *d, the offset origin *o and the path's weight *w: a mirror multiplies it
 * by the reflectance and draws no random number; glass draws one (rng_next) to choose reflection
 * (weight unchanged) or refraction, which multiplies it by the tint and, for radiance
 * (scale_radiance = 1: eye paths), by (eta_i/eta_t)^2; flux (scale_radiance = 0: photons) is not
 * scaled by eta^2.
 *
 * Shading normals (smooth = 1, ns the interpolated unit normal of prim_shading_normal): the mirror
 * reflection, the glass reflection and refraction and the Fresnel cosine use ns; the geometric
 * normal still decides inside and outside (glass) and the offset side. Two rules keep every ray
 * on the right side of the real surface:
 *  - a ray that arrives from behind ns (dot(d, ns) >= 0 with ns turned toward nf: only at grazing
 *    incidence, where ns tilts away from the ray) bounces as on a flat facet, about ng;
 *  - an outgoing direction that ns sends below the geometric surface (a reflection with
 *    dot(d', nf) < 0, a refraction with dot(d', nf) > 0) is mirrored about the geometric tangent
 *    plane (to_side): it stays a unit vector on the correct side, the weight is unchanged (no
 *    energy is lost or made) and it is continuous where the rule starts to apply.
 * smooth = 0 runs exactly the flat code (every flat scene renders bit for bit as before). */
inline void specular_bounce(const Material* m, int kind, float3 p, float3 ng, float3 nf, float3 ns, int smooth,
                            float eps, int scale_radiance, Rng* rng, float3* o, float3* d, float3* w) {
    if (smooth) smooth = dot(*d, dot(ns, nf) < 0.0f ? -ns : ns) < 0.0f;   /* in front of ns */
    if (kind == MAT_MIRROR) {
        *w *= m->color.xyz;
        *d = smooth ? to_side(reflect_dir(*d, ns), nf) : reflect_dir(*d, nf);
        *o = p + eps * nf;
    } else {
        float3 noff;
        const float u = rng_next(rng);
        const float ratio = smooth ? glass_scatter_shading(d, ng, ns, m->emission.w, u, &noff)
                                   : glass_scatter(d, ng, m->emission.w, u, &noff);
        if (ratio != 1.0f) *w *= scale_radiance ? m->color.xyz * (ratio * ratio) : m->color.xyz;
        *o = p + eps * noff;
    }
}
#endif
