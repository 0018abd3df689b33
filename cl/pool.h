/* The photon pool: where the photon pass stores a pass's photons (ppm_cl/passes.py, PassKernels;
 * the constants are ppm_cl.constants' POOL_*).
 *
 * A path reserves PPM_POOL_CHUNK consecutive pool entries at a time, when it stores its first photon
 * and whenever its chunk is full, by an atomic increment of the counter of stripe r = its
 * work-group's index mod PPM_POOL_STRIPES (counters PPM_POOL_COUNTER_STRIDE uints apart, so the cores
 * rarely touch one cache line); stripe r's c-th chunk is entries r * region + c * PPM_POOL_CHUNK ...
 * The start of the path's chunk q goes to chunk[q * stride + i] (i the path's index in the launch),
 * so photon k of path i is entry chunk[(k / PPM_POOL_CHUNK) * stride + i] + k % PPM_POOL_CHUNK
 * (pool_entry). Which entries a path gets depends on thread timing; what is read through the table
 * does not: the grid build reads the photons in (path, k) order (gather.cl, RADIX_FOR_EACH), so the
 * sorted grids, and the image, are the same bit for bit.
 *
 * A chunk that does not fit in its stripe's region is PPM_NO_SLOT in the table and its photons go to
 * the stripe's spill entry (after the regions: PPM_POOL_STRIPES * region + stripe *
 * PPM_POOL_COUNTER_STRIDE, apart so that the cores do not share its cache lines; never read), but the
 * counter still counts it, so the host sees what the pass needed, grows the pool and traces the pass
 * again (the same random numbers, so the same photons): no photon is ever dropped. Without the image
 * (sensors only) the pool has no region at all and every photon goes there.
 */
#ifndef PPM_POOL_H
#define PPM_POOL_H

#define POOL_PARAMS __global uint* pool_chunk, __global volatile uint* pool_ctr, const uint pool_region
#define POOL_ARGS pool_chunk, pool_ctr, pool_region

/* The pool entry of photon k (0, 1, ...; called once for each k in order) of path i of the launch;
 * *chunk_start carries the path's current chunk between calls. The pool is full: the spill entry. */
inline uint pool_slot(POOL_PARAMS, const uint stride, const uint i, const int k, uint* chunk_start)
{
    const uint q = (uint)k / PPM_POOL_CHUNK, r = (uint)k % PPM_POOL_CHUNK;
    const uint stripe = (uint)get_group_id(0) % PPM_POOL_STRIPES;
    if (r == 0u) {
        const uint e = atomic_inc(pool_ctr + stripe * PPM_POOL_COUNTER_STRIDE) * PPM_POOL_CHUNK;
        *chunk_start = e < pool_region && pool_region - e >= PPM_POOL_CHUNK ? stripe * pool_region + e : PPM_NO_SLOT;
        pool_chunk[q * stride + i] = *chunk_start;
    }
    return *chunk_start != PPM_NO_SLOT ? *chunk_start + r
                                       : PPM_POOL_STRIPES * pool_region + stripe * PPM_POOL_COUNTER_STRIDE;
}

/* The pool entry of photon k of path i; PPM_NO_SLOT where its chunk did not fit (never in a pass
 * the host kept: it traces one that overflowed again). */
inline uint pool_entry(__global const uint* chunk, const uint stride, const uint i, const uint k)
{
    const uint c = chunk[(k / PPM_POOL_CHUNK) * stride + i];
    return c == PPM_NO_SLOT ? PPM_NO_SLOT : c + k % PPM_POOL_CHUNK;
}
#endif
