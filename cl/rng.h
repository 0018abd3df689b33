/* Counter-based random numbers: Philox4x32-10 from pyopencl-random123.
 *
 * A stream is keyed by (seed, pass) and counted by (index, stream tag, 0, n): the same seed, pass
 * and photon (or pixel) index give the same numbers on any device, independent of launch order,
 * of the work-group size and of how photons are split between devices.
 */
#ifndef PPM_RNG_H
#define PPM_RNG_H
#include <pyopencl-random123/philox.cl>

#define STREAM_EYE 1u
#define STREAM_PHOTON 2u
#define STREAM_TEST 3u
#define STREAM_PIXEL 4u   /* the per-pixel scramble seeds of the Sobol pixel samples (not keyed by pass) */

typedef struct {
    philox4x32_key_t key;
    philox4x32_ctr_t ctr;
    philox4x32_ctr_t out;
    int used;
} Rng;

inline Rng rng_init(uint seed, uint pass, uint stream, uint index) {
    Rng r;
    r.key.v[0] = seed;
    r.key.v[1] = pass;
    r.ctr.v[0] = index;
    r.ctr.v[1] = stream;
    r.ctr.v[2] = 0u;
    r.ctr.v[3] = 0u;
    r.used = 4;
    return r;
}

/* Uniform in [0, 1) with 24 random bits (exactly representable in float32). */
inline float rng_next(Rng* r) {
    if (r->used == 4) {
        r->out = philox4x32(r->ctr, r->key);
        r->ctr.v[3] += 1u;
        r->used = 0;
    }
    uint x = r->out.v[r->used];
    r->used += 1;
    return (float)(x >> 8) * (1.0f / 16777216.0f);
}

/* --- Pixel samples across passes: a scrambled Sobol (0,2)-sequence per pixel ---------------------
 *
 * Pass j's sample in pixel p is point j - 1 of the first two Sobol dimensions (van der Corput and
 * the Pascal-matrix dimension, which together form a (0,2)-sequence in base 2: every aligned run of
 * 2^m points is a (0,m,2)-net, one point in each of the 2^m elementary intervals of any shape),
 * each dimension Owen-scrambled by a hash keyed by (seed, pixel, dimension) (Laine and Karras 2011,
 * Burley 2020: nested uniform scrambling as a hash of the bit-reversed value). Owen scrambling
 * keeps the net property and makes each point uniform in the pixel, so every pass's sample is an
 * unbiased sample of the pixel; the passes of one pixel are then negatively correlated (stratified)
 * instead of independent. The scramble does not depend on the pass, so a pass computes its sample
 * from (seed, pixel, pass) alone, on any device and in any order.
 */
inline uint reverse_bits32(uint x) {
    x = ((x >> 1) & 0x55555555u) | ((x & 0x55555555u) << 1);
    x = ((x >> 2) & 0x33333333u) | ((x & 0x33333333u) << 2);
    x = ((x >> 4) & 0x0F0F0F0Fu) | ((x & 0x0F0F0F0Fu) << 4);
    x = ((x >> 8) & 0x00FF00FFu) | ((x & 0x00FF00FFu) << 8);
    return (x >> 16) | (x << 16);
}

/* Sobol dimension 0 (the van der Corput radical inverse) and 1, as 32-bit fractions. */
inline uint sobol_dim0(uint i) { return reverse_bits32(i); }
inline uint sobol_dim1(uint i) {
    uint r = 0u;
    for (uint v = 1u << 31; i != 0u; i >>= 1, v ^= v >> 1)
        if (i & 1u) r ^= v;
    return r;
}

/* Owen (nested uniform) scrambling of a 32-bit fraction: each bit is flipped by a function of the
 * bits above it only. The hash acts on the bit-reversed value, in which "bits above" become "bits
 * below", and x * even-constant and x + seed only ever carry upwards. */
inline uint owen_scramble(uint x, uint seed) {
    x = reverse_bits32(x);
    x += seed;
    x ^= x * 0x6c50b47cu;
    x ^= x * 0xb82f1e52u;
    x ^= x * 0xc7afe638u;
    x ^= x * 0x8d22f6e6u;
    return reverse_bits32(x);
}

/* The sample of pass `pass` (1, 2, ...) in pixel `index`: two floats in [0, 1) with 24 bits. */
inline float2 pixel_sobol(uint seed, uint pass, uint index) {
    philox4x32_key_t k = {{seed, 0u}};
    philox4x32_ctr_t c = {{index, STREAM_PIXEL, 0u, 0u}};
    const philox4x32_ctr_t h = philox4x32(c, k);
    const uint i = pass - 1u;
    const uint u = owen_scramble(sobol_dim0(i), h.v[0]);
    const uint v = owen_scramble(sobol_dim1(i), h.v[1]);
    return (float2)((float)(u >> 8), (float)(v >> 8)) * (1.0f / 16777216.0f);
}
#endif
