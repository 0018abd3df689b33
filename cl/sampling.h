/* Sampling routines: each maps uniform numbers in [0,1)^k to a direction or point whose density
 * is stated in the comment. tests/test_sampling.py checks every one with a chi-square test. */
#ifndef PPM_SAMPLING_H
#define PPM_SAMPLING_H
#include "types.h"

/* atan2(y, x) in radians, within 2.2 float32 ulps (the builtin: 0.9; measured over 10^6 angles
 * in [0, pi]): Cephes' atanf (range reduction to |z| <= tan(pi/8), then its degree-9 odd
 * polynomial) and the quadrant. Inline, because PoCL 3.0 calls its builtin atan2 out of line: two
 * of them (with hypot) cost 25 of a luminaire's 42 ms in direct_point at 512x384 (cl/trace.cl;
 * docs/performance.md, "Round four"). tests/test_sampling.py checks it against numpy. */
inline float ppm_atan2(const float y, const float x) {
    const float ax = fabs(x), ay = fabs(y);
    const float big = fmax(ax, ay), small = fmin(ax, ay);
    if (!(big > 0.0f)) return 0.0f;                   /* atan2(0, 0) = 0, as numpy's */
    /* the octant's constants (pi/4, pi/2, pi) as float32 head + tail, the tail added last, so that
     * the result is within an ulp of its own size, not of the constant's */
    float z = small / big, base = 0.0f, tail = 0.0f;  /* in [0, 1]: atan(z), then the octant */
    if (z > 0.4142135623730950f) {    /* atan z = pi/4 + atan((z - 1) / (z + 1)), from small and big */
        base = 0.78539818525314331f; tail = -2.1855695e-8f; z = (small - big) / (small + big);
    }
    const float zz = z * z;
    float a = ((((8.05374449538e-2f * zz - 1.38776856032e-1f) * zz + 1.99777106478e-1f) * zz
                - 3.33329491539e-1f) * zz * z + z) + tail;
    a = base + a;
    if (ay > ax) a = (1.57079637050628662f - a) - 4.371139e-8f;
    if (x < 0.0f) a = (3.14159274101257324f - a) - 8.742278e-8f;
    return y < 0.0f ? -a : a;
}

/* (sin x, cos x) within ~2 float32 ulps for |x| up to a few thousand (the samplers' phi is in
 * [0, 2 pi)): the quadrant j = round(x / (pi/2)), r = x - j pi/2 in three parts (Cody and Waite),
 * Cephes' sinf and cosf polynomials on |r| <= pi/4, and the quadrant's swap and signs. Inline for
 * the same reason as ppm_atan2: PoCL 3.0's builtin sin and cos cost 35 ns a pair here against 4.6
 * ns for this (2^22 pairs on 2 threads: 145 against 19 ms), and every photon's emission and
 * diffuse bounce draws one. tests/test_sampling.py checks it against numpy. */
inline float2 ppm_sincos(const float x) {
    const float j = rint(x * 0.63661977236758134f);
    const float r = ((x - j * 1.5703125f) - j * 4.837512969970703125e-4f) - j * 7.54978995489188216e-8f;
    const float z = r * r;
    const float s = r + r * z * ((-1.9515295891e-4f * z + 8.3321608736e-3f) * z - 1.6666654611e-1f);
    const float c = 1.0f - 0.5f * z + z * z * ((2.443315711809948e-5f * z - 1.388731625493765e-3f) * z
                                               + 4.166664568298827e-2f);
    const int q = (int)j & 3;
    return q == 0 ? (float2)(s, c) : (q == 1 ? (float2)(c, -s) : (q == 2 ? (float2)(-s, -c) : (float2)(-c, s)));
}

/* x^y for x >= 0, y > 0, as exp2(y log2 x) (0 at x = 0): relative error ~ln 2 |y log2 x| 6e-8 plus
 * an ulp, 4e-6 at |y log2 x| = 100. PoCL 3.0's builtin pow costs 48 ns here against 9 ns for this
 * (2^22 calls on 2 threads); spots draw two per photon (sample_cone_pow_local) and one per lit
 * hitpoint (cl/trace.cl, spot_factor). */
inline float ppm_pow(const float x, const float y) {
    return x > 0.0f ? exp2(y * log2(x)) : 0.0f;
}

/* Uniform on the unit sphere: pdf 1/(4 pi). */
inline float3 sample_sphere(float u1, float u2) {
    float z = 1.0f - 2.0f * u1;
    float s = sqrt(fmax(0.0f, 1.0f - z * z));
    const float2 sc = ppm_sincos(2.0f * PPM_PI * u2);
    return (float3)(s * sc.y, s * sc.x, z);
}

/* Cosine-weighted hemisphere around +z: pdf cos(theta)/pi. */
inline float3 sample_cosine_local(float u1, float u2) {
    float r = sqrt(u1);
    const float2 sc = ppm_sincos(2.0f * PPM_PI * u2);
    return (float3)(r * sc.y, r * sc.x, sqrt(fmax(0.0f, 1.0f - u1)));
}

/* Cone around +z with cos(theta) >= cos_max and density proportional to cos(theta)^n. */
inline float3 sample_cone_pow_local(float u1, float u2, float cos_max, float n) {
    float c0 = ppm_pow(cos_max, n + 1.0f);
    float mu = ppm_pow(c0 + u1 * (1.0f - c0), 1.0f / (n + 1.0f));
    float s = sqrt(fmax(0.0f, 1.0f - mu * mu));
    const float2 sc = ppm_sincos(2.0f * PPM_PI * u2);
    return (float3)(s * sc.y, s * sc.x, mu);
}

/* Uniform barycentrics (b1, b2) on a triangle: p = v0 + b1 e1 + b2 e2. */
inline float2 sample_triangle(float u1, float u2) {
    float s = sqrt(u1);
    return (float2)(s * (1.0f - u2), s * u2);
}

/* The last bin j in [0, n - 2] of a CDF cdf[0 .. n-1] (cdf[0] = 0, cdf[n-1] = 1) with cdf[j] <= u:
 * numpy's searchsorted(cdf, u, "right") - 1 clipped to the bins, so a bin of zero width (equal
 * bounds) is never chosen. Binary search. */
inline int cdf_bin(__global const float* cdf, int n, float u) {
    int lo = 0, hi = n - 2;
    while (lo < hi) {
        const int mid = (lo + hi + 1) / 2;
        if (cdf[mid] <= u) lo = mid; else hi = mid - 1;
    }
    return lo;
}

/* Guided emission's direction bins (ppm_cl/guided.py): the primary-sample warp. Cell b of an n x n grid
 * over the unit square of (u1, u2) (b = by * n + bx: u1's column bx, u2's row by) is picked by u0
 * through cdf[0 .. n*n) (cumulative, cdf[n*n - 1] = 1; a cell of probability 0 is never picked), then
 * (u1, u2) are moved uniformly into it: ((bx + u1) / n, (by + u2) / n), kept below 1 (float32 rounding
 * can reach it; a 2^-24 effect on the in-cell uniformity, nothing on the cell probabilities).
 * Returns b. The warped pair has density n*n * p_b on the square, so a sample weighs (1/(n n)) / p_b. */
inline int warp_cells(__global const float* cdf, int n, float u0, float* u1, float* u2) {
    int lo = 0, hi = n * n - 1;
    while (lo < hi) {
        const int mid = (lo + hi) / 2;
        if (u0 < cdf[mid]) hi = mid; else lo = mid + 1;
    }
    const float inv = 1.0f / (float)n;
    *u1 = fmin(((float)(lo % n) + *u1) * inv, 0x1.fffffep-1f);
    *u2 = fmin(((float)(lo / n) + *u2) * inv, 0x1.fffffep-1f);
    return lo;
}

/* A measured luminaire: a direction in its local frame (gamma = 0 is -z, C = 0 is +x, C = 90 is
 * +y) drawn from the piecewise-constant distribution of ppm_cl.photometry.SamplingTable, whose
 * arrays are at lum[off ..] (layout: ppm_cl.scene.types.Scene.luminaire_table): u1 picks the C
 * column j from the marginal CDF, u2 the gamma row k from column j's conditional CDF; each,
 * rescaled in its bin, places C linearly and cos(gamma) linearly in the cell (uniform in solid
 * angle), so pdf = cell_pdf[j, k] (1/sr). *w is I(w) / (Phi pdf(w)) with I bilinear in (C, gamma)
 * and Phi the table's flux: E[*w] = 1, so a photon's flux is the light's power times *w. */
inline float3 sample_luminaire_local(__global const float* lum, uint off, float u1, float u2, float* w) {
    __global const float* t = lum + off;
    const int nc = (int)t[0], ng = (int)t[1];
    __global const float* c_edges = t + PPM_LUMINAIRE_HEADER;
    __global const float* g_edges = c_edges + nc;
    __global const float* omc = g_edges + ng;           /* 1 - cos(gamma edge) */
    __global const float* opc = omc + ng;               /* 1 + cos(gamma edge) */
    __global const float* marg = opc + ng;
    __global const float* cond = marg + nc;
    __global const float* inorm = cond + (nc - 1) * ng;
    __global const float* pdf = inorm + nc * ng;
    const int j = cdf_bin(marg, nc, u1);
    const float tc = clamp((u1 - marg[j]) / (marg[j + 1] - marg[j]), 0.0f, 1.0f);
    __global const float* cj = cond + j * ng;
    const int k = cdf_bin(cj, ng, u2);
    const float sk = clamp((u2 - cj[k]) / (cj[k + 1] - cj[k]), 0.0f, 1.0f);
    const float c = c_edges[j] + tc * (c_edges[j + 1] - c_edges[j]);
    /* cos(gamma) linear in the cell, carried as 1 - cos and 1 + cos: sin = sqrt((1 - cos)(1 + cos))
     * and gamma = atan2(sin, cos) keep float32's relative precision at both poles */
    const float om = fmax(0.0f, omc[k] + sk * (omc[k + 1] - omc[k]));
    const float op = fmax(0.0f, opc[k] + sk * (opc[k + 1] - opc[k]));
    const float cg = 0.5f * (op - om);
    const float sg = sqrt(om * op);
    const float g = atan2(sg, cg);    /* the builtin (< 1 ulp): ppm_atan2's 2.2 ulps moved a weight near
                                        * a zero of I by 1.7e-4 (tests/test_luminaires.py) */
    const float s = clamp((g - g_edges[k]) / (g_edges[k + 1] - g_edges[k]), 0.0f, 1.0f);
    __global const float* i0 = inorm + j * ng;
    __global const float* i1 = i0 + ng;
    const float I = (1.0f - tc) * ((1.0f - s) * i0[k] + s * i0[k + 1]) + tc * ((1.0f - s) * i1[k] + s * i1[k + 1]);
    const float p = pdf[j * (ng - 1) + k];
    *w = p > 0.0f ? I / p : 0.0f;
    const float2 sc = ppm_sincos(c);
    return (float3)(sg * sc.y, sg * sc.x, -cg);
}

inline float3 to_world(float3 l, float3 n) {
    float3 t, b;
    onb(n, &t, &b);
    return l.x * t + l.y * b + l.z * n;
}
#endif
