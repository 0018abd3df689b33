#include "sampling.h"
__kernel void a(const int n, __global const float2* yx, __global float* o) { int i = get_global_id(0); if (i >= n) return; o[i] = ppm_atan2(yx[i].x, yx[i].y); }
__kernel void b(const int n, __global const float2* yx, __global float* o) { int i = get_global_id(0); if (i >= n) return; o[i] = atan2(yx[i].x, yx[i].y); }
