/* Grid build helper and the per-hitpoint gather.
 *
 * permute_photons: copies the photons into the order of the sorted keys (the host sorts).
 * gather: for each hitpoint, the photons that arrived from the front side,
 *   flux.xyz = sum K(|x - x_p| / R) * Phi_p                  flux.w = count within R  (radiance grid)
 *   lap.xyz  = s * sum dK(|x - x_p| / R_lap) * Phi_p         lap.w  = count within R_lap (Laplacian grid)
 * where K is the radiance kernel, dK the Laplacian of the Laplacian kernel (smoothing.h), and the
 * Laplacian grid holds one photon path in s (lap_scale), so s * Phi_p keeps the sum unbiased.
 * Sums run in photon order within a cell and cells in a fixed order: deterministic, no atomics.
 */
#include "types.h"
#include "grid.h"
#include "smoothing.h"

__kernel void permute_photons(const int n, __global const uint* order,
                              __global const float4* pos, __global const float4* pw, __global const float4* dir,
                              __global float4* spos, __global float4* spw, __global float4* sdir)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    const uint i = order[gid];
    spos[gid] = pos[i];
    spw[gid] = pw[i];
    sdir[gid] = dir[i];
}

/* Sum over the photons of one grid within radius^2 S2 of x that arrived from the front side:
 * acc.xyz += w(|x - x_p| * inv_r) * Phi_p, acc.w += 1, with w the kernel (lap = 0) or its Laplacian. */
inline float4 gather_grid(float3 x, float3 n, float S2, float inv_r, int lap,
                          __global const float4* ph_pos, __global const float4* ph_pow, __global const float4* ph_dir,
                          __global const uint* cell_start, float4 grid, uint mask)
{
    float4 acc = (float4)(0.0f);
    const float S = sqrt(S2);
    const int4 lo = grid_cell(x - S, grid), hi = grid_cell(x + S, grid);
    for (int iz = lo.z; iz <= hi.z; ++iz)
    for (int iy = lo.y; iy <= hi.y; ++iy)
    for (int ix = lo.x; ix <= hi.x; ++ix) {
        const uint h = grid_hash((int4)(ix, iy, iz, 0), mask);
        const uint end = cell_start[h + 1];
        for (uint i = cell_start[h]; i < end; ++i) {
            const float3 p = ph_pos[i].xyz;
            const float3 v = p - x;
            const float d2 = dot(v, v);
            if (d2 >= S2) continue;
            const int4 pc = grid_cell(p, grid);
            if (pc.x != ix || pc.y != iy || pc.z != iz) continue;   /* another cell in this bucket */
            if (dot(ph_dir[i].xyz, n) <= 0.0f) continue;            /* arrived from behind */
            const float t = sqrt(d2) * inv_r;
            acc.xyz += (lap ? kernel_laplacian(t) : kernel_value(t)) * ph_pow[i].xyz;
            acc.w += 1.0f;
        }
    }
    return acc;
}

__kernel void gather(const int n, __global const float4* hp_pos, __global const float4* hp_nrm,
                     __global const float* r2, __global const float* rl2,
                     __global const float4* ph_pos, __global const float4* ph_pow, __global const float4* ph_dir,
                     __global const uint* cell_start, const float4 grid,
                     __global const float4* lp_pos, __global const float4* lp_pow, __global const float4* lp_dir,
                     __global const uint* lcell_start, const float4 lgrid, const float lap_scale,
                     const uint mask, __global float4* out_flux, __global float4* out_lap)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    const float4 nrm = hp_nrm[gid];
    float4 acc = (float4)(0.0f), lacc = (float4)(0.0f);
    if (nrm.w > 0.0f) {
        const float3 x = hp_pos[gid].xyz;
        acc = gather_grid(x, nrm.xyz, r2[gid], rsqrt(r2[gid]), 0, ph_pos, ph_pow, ph_dir, cell_start, grid, mask);
        if (lap_scale > 0.0f) {   /* 0: no error estimation, radiance only */
            lacc = gather_grid(x, nrm.xyz, rl2[gid], rsqrt(rl2[gid]), 1, lp_pos, lp_pow, lp_dir, lcell_start, lgrid, mask);
            lacc.xyz *= lap_scale;
        }
    }
    out_flux[gid] = acc;
    out_lap[gid] = lacc;
}
