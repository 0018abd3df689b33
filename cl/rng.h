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
#endif
