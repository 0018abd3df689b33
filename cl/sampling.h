/* Sampling routines: each maps uniform numbers in [0,1)^k to a direction or point whose density
 * is stated in the comment. tests/test_sampling.py checks every one with a chi-square test. */
#ifndef PPM_SAMPLING_H
#define PPM_SAMPLING_H
#include "types.h"

/* Uniform on the unit sphere: pdf 1/(4 pi). */
inline float3 sample_sphere(float u1, float u2) {
    float z = 1.0f - 2.0f * u1;
    float s = sqrt(fmax(0.0f, 1.0f - z * z));
    float phi = 2.0f * PPM_PI * u2;
    return (float3)(s * cos(phi), s * sin(phi), z);
}

/* Cosine-weighted hemisphere around +z: pdf cos(theta)/pi. */
inline float3 sample_cosine_local(float u1, float u2) {
    float r = sqrt(u1);
    float phi = 2.0f * PPM_PI * u2;
    return (float3)(r * cos(phi), r * sin(phi), sqrt(fmax(0.0f, 1.0f - u1)));
}

/* Cone around +z with cos(theta) >= cos_max and density proportional to cos(theta)^n. */
inline float3 sample_cone_pow_local(float u1, float u2, float cos_max, float n) {
    float c0 = pow(cos_max, n + 1.0f);
    float mu = pow(c0 + u1 * (1.0f - c0), 1.0f / (n + 1.0f));
    float s = sqrt(fmax(0.0f, 1.0f - mu * mu));
    float phi = 2.0f * PPM_PI * u2;
    return (float3)(s * cos(phi), s * sin(phi), mu);
}

/* Uniform barycentrics (b1, b2) on a triangle: p = v0 + b1 e1 + b2 e2. */
inline float2 sample_triangle(float u1, float u2) {
    float s = sqrt(u1);
    return (float2)(s * (1.0f - u2), s * u2);
}

inline float3 to_world(float3 l, float3 n) {
    float3 t, b;
    onb(n, &t, &b);
    return l.x * t + l.y * b + l.z * n;
}
#endif
