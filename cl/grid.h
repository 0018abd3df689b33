/* The photon hash grid: integer cells of size cell (grid.w) from origin grid.xyz, hashed into a
 * power-of-two table. The photon pass and the gather call the same functions, so a photon's cell
 * is computed bit-identically on both sides. */
#ifndef PPM_GRID_H
#define PPM_GRID_H

#define EMPTY_KEY 0xffffffffu

inline int4 grid_cell(float3 p, float4 grid) {
    float3 c = floor((p - grid.xyz) / grid.w);
    return (int4)((int)c.x, (int)c.y, (int)c.z, 0);
}

inline uint grid_hash(int4 c, uint mask) {
    uint h = ((uint)c.x * 73856093u) ^ ((uint)c.y * 19349663u) ^ ((uint)c.z * 83492791u);
    return h & mask;
}
#endif
