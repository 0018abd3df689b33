/* Grid build helper and the per-hitpoint gather.
 *
 * permute_photons: copies the photons into the order of the sorted keys (the host sorts).
 * gather: for each hitpoint, every photon within max(R, R_lap) that arrived from the front side:
 *   flux.xyz = sum K(|x - x_p| / R) * Phi_p       flux.w = count within R
 *   lap.xyz  = sum dK(|x - x_p| / R_lap) * Phi_p  lap.w  = count within R_lap
 * where K is the radiance kernel and dK the Laplacian of the Laplacian kernel (smoothing.h).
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

__kernel void gather(const int n, __global const float4* hp_pos, __global const float4* hp_nrm,
                     __global const float* r2, __global const float* rl2,
                     __global const float4* ph_pos, __global const float4* ph_pow, __global const float4* ph_dir,
                     __global const uint* cell_start, const float4 grid, const uint mask,
                     __global float4* out_flux, __global float4* out_lap)
{
    const int gid = get_global_id(0);
    if (gid >= n) return;
    const float4 nrm = hp_nrm[gid];
    float4 acc = (float4)(0.0f), lacc = (float4)(0.0f);
    if (nrm.w > 0.0f) {
        const float3 x = hp_pos[gid].xyz;
        const float R2 = r2[gid], L2 = rl2[gid];
        const float S2 = fmax(R2, L2);
        const float S = sqrt(S2);
        const float invR = rsqrt(R2), invL = rsqrt(L2);
        const int4 lo = grid_cell(x - S, grid), hi = grid_cell(x + S, grid);
        for (int iz = lo.z; iz <= hi.z; ++iz)
        for (int iy = lo.y; iy <= hi.y; ++iy)
        for (int ix = lo.x; ix <= hi.x; ++ix) {
            const int4 c = (int4)(ix, iy, iz, 0);
            const uint h = grid_hash(c, mask);
            const uint end = cell_start[h + 1];
            for (uint i = cell_start[h]; i < end; ++i) {
                const float3 p = ph_pos[i].xyz;
                const float3 v = p - x;
                const float d2 = dot(v, v);
                if (d2 >= S2) continue;
                const int4 pc = grid_cell(p, grid);
                if (pc.x != ix || pc.y != iy || pc.z != iz) continue;   /* another cell in this bucket */
                if (dot(ph_dir[i].xyz, nrm.xyz) <= 0.0f) continue;      /* arrived from behind */
                const float3 phi = ph_pow[i].xyz;
                const float d = sqrt(d2);
                if (d2 < R2) { acc.xyz += kernel_value(d * invR) * phi; acc.w += 1.0f; }
                if (d2 < L2) { lacc.xyz += kernel_laplacian(d * invL) * phi; lacc.w += 1.0f; }
            }
        }
    }
    out_flux[gid] = acc;
    out_lap[gid] = lacc;
}
