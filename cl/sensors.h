/* Sensor planes in the photon pass (built with PPM_SENSORS; ppm_cl/sensors.py sets it up).
 *
 * A sensor is a virtual rectangle: photons are not stopped or changed by it, but every ray segment
 * o + t d, t in (0, t_hit + eps], that crosses a sensor's plane *from its measuring side*
 * (d . n < 0, n the unit normal towards the light) inside the rectangle grown by a guard band m
 * on every side is recorded: the crossing's position in the plane's own frame, its flux, and a
 * direction (0, 0, 1) that passes the gather's front-side test. The guard band (at least the
 * largest kernel radius used) means that no point's disc is cut by the rectangle's own edges.
 *
 * Sensor k is four float4 at sensors[4k ..]: (corner, z), (e1, |u|), (e2, |v|), (n, m), with e1, e2
 * unit vectors along u, v. A crossing at world p is stored at (s, t, z) = ((p - c) . e1,
 * (p - c) . e2, z): planar coordinates, and a z that differs between sensors by far more than any
 * radius, so one grid holds every sensor and a point gathers only its own sensor's crossings, with
 * the exact in-plane distance.
 *
 * Slots: path i's k-th crossing goes to slot k * slot_stride + i (three float4 at sph[3 s ..], keys
 * at sph_key[s] and sph_lkey[s] for the sensor radiance and Laplacian grids), like the surface
 * photons: no atomics. sph_info[i] = stored << PPM_COUNT_SHIFT | crossings (also those past the
 * slots, capped at the mask), so the host can count what was lost.
 */
#ifndef PPM_SENSORS_H
#define PPM_SENSORS_H
#include "types.h"
#include "grid.h"

#define SENSOR_PARAMS __global const float4* sensors, const int n_sensors, const int sensor_slots, \
                      const float4 sgrid, const float4 slgrid, const uint smask, \
                      __global float4* sph, __global uint* sph_key, __global uint* sph_lkey, __global uint* sph_info

inline void sensor_crossings(__global const float4* sensors, const int n_sensors, const float3 o, const float3 d,
                             const float t_hit, const float eps, const float3 flux, const int slots,
                             const uint slot_stride, const uint gid, int* stored, int* crossed,
                             const float4 sgrid, const float4 slgrid, const uint smask,
                             __global float4* sph, __global uint* sph_key, __global uint* sph_lkey)
{
    for (int k = 0; k < n_sensors; ++k) {
        const float4 c = sensors[4 * k], a = sensors[4 * k + 1], b = sensors[4 * k + 2], nm = sensors[4 * k + 3];
        const float dn = dot(d, nm.xyz);
        if (!(dn < 0.0f)) continue;                      /* parallel, or from the back side */
        const float t = dot(c.xyz - o, nm.xyz) / dn;
        if (!(t > 0.0f && t <= t_hit + eps)) continue;
        const float3 p = o + t * d - c.xyz;
        const float s = dot(p, a.xyz), q = dot(p, b.xyz);
        if (s < -nm.w || s > a.w + nm.w || q < -nm.w || q > b.w + nm.w) continue;
        *crossed += 1;
        if (*stored >= slots) continue;
        const float3 x = (float3)(s, q, c.w);
        const uint i = (uint)(*stored) * slot_stride + gid;
        sph[3 * i] = (float4)(x, 0.0f);
        sph[3 * i + 1] = (float4)(flux, 0.0f);
        sph[3 * i + 2] = (float4)(0.0f, 0.0f, 1.0f, 0.0f);
        sph_key[i] = grid_hash(grid_cell(x, sgrid), smask);
        sph_lkey[i] = grid_hash(grid_cell(x, slgrid), smask);
        *stored += 1;
    }
}
#endif
