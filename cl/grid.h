/* The photon hash grid: integer cells of size cell (grid.w) from origin grid.xyz, hashed into a
 * power-of-two table. The photon pass, the grid build and the gather call the same functions, so
 * a photon's cell is computed bit-identically everywhere.
 *
 * Row-contiguous hash: grid_hash(x, y, z) = (grid_row_hash(y, z) + x) & mask, so the cells of one
 * row (fixed y, z; consecutive x) land in consecutive buckets and the gather reads a row of cells
 * as one contiguous run of photons (wrapping at most once at the end of the table).
 *
 * Cell tag: the cell packed into 32 bits, x and z modulo 2^11 and y modulo 2^10. The grid build
 * stores it with every photon; the gather uses it to skip photons of other rows that share a
 * bucket run. Two different cells inside one search box of fewer than 1024 cells per axis always
 * have different tags (the gather falls back to grid_cell for larger boxes).
 *
 * A key of PPM_EMPTY_KEY (ppm_cl.constants.EMPTY_KEY) stands for no photon. The Laplacian grid
 * holds the photons of a subset of the paths: in_laplacian_subset and laplacian_column are the
 * kernel's copies of ppm_cl.constants.in_laplacian_subset and laplacian_subset (their one home).
 */
#ifndef PPM_GRID_H
#define PPM_GRID_H

#if defined(__clang__)
#define PPM_FLOOR(x) __builtin_floorf(x)   /* inlined: PoCL's builtin library is not (see passes.py) */
#else
#define PPM_FLOOR(x) floor(x)
#endif

#define GRID_TAG_X_MASK 0x7ffu
#define GRID_TAG_YZ_SHIFT 11
#define GRID_TAG_MAX_SPAN 1023

inline int4 grid_cell(float3 p, float4 grid) {
    return (int4)((int)PPM_FLOOR((p.x - grid.x) / grid.w), (int)PPM_FLOOR((p.y - grid.y) / grid.w),
                  (int)PPM_FLOOR((p.z - grid.z) / grid.w), 0);
}

inline uint grid_row_hash(int y, int z) {
    return ((uint)y * 73856093u) ^ ((uint)z * 19349663u);
}

inline uint grid_hash(int4 c, uint mask) {
    return (grid_row_hash(c.y, c.z) + (uint)c.x) & mask;
}

/* Path g (its index in the whole pass) is in the Laplacian subset iff g % every == 0. */
inline int in_laplacian_subset(uint g, uint every) { return (g % every) == 0u; }

/* The column of subset path g among the subset paths of a launch that starts at path index_offset
 * (the launch's first subset path has global index ceil(index_offset / every) * every). */
inline uint laplacian_column(uint g, uint index_offset, uint every) {
    return (g / every) - (index_offset + every - 1u) / every;
}

inline uint grid_cell_tag(int4 c) {
    return ((uint)c.x & 0x7ffu) | (((uint)c.y & 0x3ffu) << 11) | (((uint)c.z & 0x7ffu) << 21);
}
#endif
