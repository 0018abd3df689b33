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

/* The specular bounce of an eye or photon path at p, on a mirror (kind MAT_MIRROR) or glass
 * (anything else) material m: ng the geometric normal, nf the normal facing the incoming
 * direction *d. Updates *d, the offset origin *o and the path's weight *w: a mirror multiplies it
 * by the reflectance and draws no random number; glass draws one (rng_next) to choose reflection
 * (weight unchanged) or refraction, which multiplies it by the tint and, for radiance
 * (scale_radiance = 1: eye paths), by (eta_i/eta_t)^2; flux (scale_radiance = 0: photons) is not
 * scaled by eta^2. */
inline void specular_bounce(const Material* m, int kind, float3 p, float3 ng, float3 nf, float eps,
                            int scale_radiance, Rng* rng, float3* o, float3* d, float3* w) {
    if (kind == MAT_MIRROR) {
        *w *= m->color.xyz;
        *d = reflect_dir(*d, nf);
        *o = p + eps * nf;
    } else {
        float3 noff;
        const float ratio = glass_scatter(d, ng, m->emission.w, rng_next(rng), &noff);
        if (ratio != 1.0f) *w *= scale_radiance ? m->color.xyz * (ratio * ratio) : m->color.xyz;
        *o = p + eps * noff;
    }
}
#endif
