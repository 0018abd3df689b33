/* Ray-scene intersection: BVH traversal, watertight triangles, robust spheres (float32 only).
 *
 * Contract used by every pass (do not change without changing them):
 *   Hit {t, prim}; SCENE_PARAMS / SCENE_ARGS;
 *   int    trace_closest(SCENE_PARAMS, o, d, tmin, tmax, Hit*)  1 on a hit with t in (tmin, tmax)
 *   int    trace_any    (SCENE_PARAMS, o, d, tmin, tmax)        1 if anything is hit in (tmin, tmax)
 *   float3 prim_normal  (SCENE_PARAMS, prim, p)                 unit geometric normal, not flipped
 *   float3 hit_barycentrics   (SCENE_PARAMS, prim, o, d)        weights of v0, v1, v2 at the hit of a triangle
 *   int    prim_shading_normal(SCENE_PARAMS, prim, o, d, float3*) 1 and the interpolated unit shading
 *                                                                 normal where prim has one, else 0
 * t is parametric (hit = o + t d); d need not be unit length.
 *
 * Buffers (built in ppm_cl/scene/bvh.py and ppm_cl/scene/buffers.py):
 *   bvh_nodes  2 float4 per node: [bmin, as_float(right child | first prim)], [bmax, as_float(count)];
 *              count 0 = interior node, whose left child is the next node. Root at 0.
 *   bvh_prims  global prim ids in leaf order: triangles [0, n_tris), then spheres.
 *   tri_verts  3 float4 per triangle: v0, v1, v2. v0.w holds the bits of an int: 0 for a flat
 *              triangle (the bits of 0.0f), j + 1 for one with shading normals in row j of tri_nrm;
 *              the intersection tests never read w.
 *   tri_nrm    3 float4 per triangle with shading normals: its unit corner normals n0, n1, n2
 *              (w = 0), on the side of the winding normal (a 4-byte placeholder when there are none).
 *   spheres    1 float4 per sphere: centre, radius; sphere k is prim n_tris + k.
 *
 * Traversal: a private stack of node indices with their entry distances; both children's boxes
 * are tested at the parent, the nearer one is visited first and the farther one pushed; popped
 * nodes whose entry distance is beyond the closest hit so far are skipped. Slab test with a
 * per-ray inverse direction (zero components replaced by +-1e-30 keeping the sign of the zero, so
 * there is no 0 * inf NaN and a ray lying in a box face counts as leaving towards that sign) and
 * the near/far planes chosen by the direction's sign (so an inverted, empty box is always
 * missed); the exit distance is scaled by 1 + 2 gamma(3) (Ize 2013) so that rounding never culls
 * a box the ray touches.
 *
 * Triangles: Woop, Benthin, Wald 2013, "Watertight ray/triangle intersection": the vertices are
 * moved to ray space (translate, permute so that the ray's major axis is z, shear), and the
 * three edge functions are tested with the edges' zero included on both sides, so a ray through
 * a shared edge or vertex hits every triangle it touches and never slips between them. With FMA
 * contraction off (the pragma in isect_triangle; with it on, tests/test_intersect.py's watertight
 * tests fail on PoCL), the edge function of a shared edge is bit for bit the negation in the two
 * triangles. No double-precision fallback: an edge function that rounds to 0 counts as inside.
 *
 * Spheres: the numerically stable quadratic of Haines et al., Ray Tracing Gems ch. 7 (the
 * discriminant from the distance of the centre to the ray line, and the root without
 * cancellation).
 */
#ifndef PPM_INTERSECT_H
#define PPM_INTERSECT_H

#include "types.h"

typedef struct { float t; int prim; } Hit;

#define SCENE_PARAMS const int n_tris, __global const float4* bvh_nodes, __global const int* bvh_prims, \
                     __global const float4* tri_verts, __global const float4* spheres, \
                     __global const float4* tri_nrm
#define SCENE_ARGS n_tris, bvh_nodes, bvh_prims, tri_verts, spheres, tri_nrm

#define BVH_STACK_SIZE 64
/* 1 + 2 gamma(3), gamma(n) = n u / (1 - n u), u = 2^-24, rounded up to a float. */
#define BVH_TFAR_SCALE 1.0000004f

#define ISECT_MIN(a, b) ((a) < (b) ? (a) : (b))
#define ISECT_MAX(a, b) ((a) > (b) ? (a) : (b))

/* What a ray needs precomputed for the box and triangle tests. */
typedef struct {
    float3 o, d;
    float3 inv;     /* 1 / d, zero components replaced by +-1e-30 first */
    int3 neg;       /* -1 where inv < 0: the near plane is bmax there */
    float4 o4;      /* (o, 0) */
    int kz;         /* the direction's largest component: ray space z */
    int swapxy;     /* ray space x and y swapped, so that the shear keeps the winding */
    float sx, sy, sz;
} IsectRay;

static inline IsectRay isect_ray(float3 o, float3 d) {
    IsectRay r;
    r.o = o;
    r.d = d;
    const float tiny = 1e-30f;
    float3 dd = (float3)(fabs(d.x) < tiny ? copysign(tiny, d.x) : d.x,
                         fabs(d.y) < tiny ? copysign(tiny, d.y) : d.y,
                         fabs(d.z) < tiny ? copysign(tiny, d.z) : d.z);
    r.inv = 1.0f / dd;
    r.neg = isless(r.inv, (float3)(0.0f));
    r.o4 = (float4)(o, 0.0f);
    /* ray space axes (kx, ky, kz): a cyclic permutation with kz the major axis, then x <-> y
     * if d[kz] < 0 (isect_triangle applies the same permutation to the vertices) */
    float3 a = fabs(d);
    r.kz = (a.x >= a.y) ? (a.x >= a.z ? 0 : 2) : (a.y >= a.z ? 1 : 2);
    float3 dp = r.kz == 0 ? d.yzx : (r.kz == 1 ? d.zxy : d);
    r.swapxy = dp.z < 0.0f;
    if (r.swapxy) dp = dp.yxz;
    r.sz = 1.0f / dp.z;
    r.sx = dp.x * r.sz;
    r.sy = dp.y * r.sz;
    return r;
}

/* Entry distance of the ray into box [lo, hi] within [tmin, tmax], or INFINITY on a miss. */
static inline float isect_box(float4 lo, float4 hi, const IsectRay* r, float tmin, float tmax) {
    float3 pn = r->neg ? hi.xyz : lo.xyz;      /* component-wise (vector ?: is select) */
    float3 pf = r->neg ? lo.xyz : hi.xyz;
    float3 tn = (pn - r->o) * r->inv;
    float3 tf = (pf - r->o) * r->inv;
    float t0 = ISECT_MAX(ISECT_MAX(tn.x, tn.y), ISECT_MAX(tn.z, tmin));
    float t1 = ISECT_MIN(ISECT_MIN(tf.x, tf.y), ISECT_MIN(tf.z, tmax)) * BVH_TFAR_SCALE;
    return t0 <= t1 ? t0 : INFINITY;
}

/* Triangle k in the ray space of r: the edge functions u, v, w (the unnormalised barycentric
 * weights of v0, v1, v2) and the vertices' ray-space z before the shear. Shared by isect_triangle
 * and hit_barycentrics, so that both see the same bits. */
typedef struct { float u, v, w, az, bz, cz; } TriRaySpace;

static inline TriRaySpace tri_ray_space(__global const float4* tri_verts, int k, const IsectRay* r) {
#pragma OPENCL FP_CONTRACT OFF
    /* to ray space: translate to the origin, then permute so that z is the major axis */
    float4 A = tri_verts[3 * k + 0] - r->o4, B = tri_verts[3 * k + 1] - r->o4, C = tri_verts[3 * k + 2] - r->o4;
    if (r->kz == 0) { A = A.yzxw; B = B.yzxw; C = C.yzxw; }
    else if (r->kz == 1) { A = A.zxyw; B = B.zxyw; C = C.zxyw; }
    if (r->swapxy) { A = A.yxzw; B = B.yxzw; C = C.yxzw; }
    float ax = A.x - r->sx * A.z, ay = A.y - r->sy * A.z;
    float bx = B.x - r->sx * B.z, by = B.y - r->sy * B.z;
    float cx = C.x - r->sx * C.z, cy = C.y - r->sy * C.z;
    TriRaySpace s;
    s.u = cx * by - cy * bx;
    s.v = ax * cy - ay * cx;
    s.w = bx * ay - by * ax;
    s.az = A.z; s.bz = B.z; s.cz = C.z;
    return s;
}

/* Watertight triangle test; the hit distance in (tmin, tmax) or INFINITY. */
static inline float isect_triangle(__global const float4* tri_verts, int k, const IsectRay* r,
                                   float tmin, float tmax) {
#pragma OPENCL FP_CONTRACT OFF
    const TriRaySpace s = tri_ray_space(tri_verts, k, r);
    float u = s.u, v = s.v, w = s.w;
    if ((u < 0.0f || v < 0.0f || w < 0.0f) && (u > 0.0f || v > 0.0f || w > 0.0f)) return INFINITY;
    float det = u + v + w;
    if (det == 0.0f) return INFINITY;
    float T = r->sz * (u * s.az + v * s.bz + w * s.cz);
    /* compare t = T / det against (tmin, tmax) without dividing: flip both by det's sign */
    int sgn = as_int(det) & 0x80000000;
    float Ts = as_float(as_int(T) ^ sgn);
    float ad = fabs(det);
    if (!(Ts > tmin * ad && Ts < tmax * ad)) return INFINITY;
    return Ts / ad;
}

/* Sphere test (Ray Tracing Gems ch. 7); the nearest root in (tmin, tmax) or INFINITY. */
static inline float isect_sphere(__global const float4* spheres, int k, const IsectRay* r,
                                 float tmin, float tmax) {
    float4 s = spheres[k];
    float3 f = r->o - s.xyz;
    float a = dot(r->d, r->d);
    float b = dot(f, r->d);                  /* half of the usual b */
    float3 l = f - (b / a) * r->d;           /* centre to the closest point of the ray line */
    float rr = s.w * s.w;
    float disc = rr - dot(l, l);             /* discriminant / a */
    if (disc < 0.0f) return INFINITY;
    float c = dot(f, f) - rr;
    float q = -b - copysign(sqrt(a * disc), b);
    float t0 = c / q, t1 = q / a;
    float tn = ISECT_MIN(t0, t1), tf = ISECT_MAX(t0, t1);
    if (tn > tmin && tn < tmax) return tn;
    if (tf > tmin && tf < tmax) return tf;
    return INFINITY;
}

static inline float isect_prim(SCENE_PARAMS, int p, const IsectRay* r, float tmin, float tmax) {
    return p < n_tris ? isect_triangle(tri_verts, p, r, tmin, tmax)
                      : isect_sphere(spheres, p - n_tris, r, tmin, tmax);
}

/* The traversal loop shared by trace_closest and trace_any (any_hit is a compile-time constant
 * at both call sites, so each gets its own specialised copy). Returns the prim hit or -1. */
static inline int bvh_traverse(SCENE_PARAMS, const IsectRay* r, float tmin, float tmax,
                               const int any_hit, float* t_hit) {
    float4 lo = bvh_nodes[0], hi = bvh_nodes[1];
    if (isect_box(lo, hi, r, tmin, tmax) == INFINITY) return -1;
    int st_node[BVH_STACK_SIZE];
    float st_t[BVH_STACK_SIZE];
    int sp = 0;
    int node = 0;
    int found = -1;
    float tbest = tmax;
    for (;;) {
        int cnt = as_int(hi.w);
        int idx = as_int(lo.w);
        if (cnt > 0) {                                   /* leaf */
            for (int i = idx; i < idx + cnt; ++i) {
                int p = bvh_prims[i];
                float t = isect_prim(SCENE_ARGS, p, r, tmin, tbest);
                if (t < tbest) {
                    tbest = t;
                    found = p;
                    if (any_hit) { *t_hit = t; return p; }
                }
            }
        } else {                                         /* interior: test both children */
            int cl = node + 1, cr = idx;
            float4 llo = bvh_nodes[2 * cl], lhi = bvh_nodes[2 * cl + 1];
            float4 rlo = bvh_nodes[2 * cr], rhi = bvh_nodes[2 * cr + 1];
            float tl = isect_box(llo, lhi, r, tmin, tbest);
            float tr = isect_box(rlo, rhi, r, tmin, tbest);
            int hl = tl != INFINITY, hr = tr != INFINITY;
            if (hl && hr) {
                if (tr < tl) {                           /* right is nearer: go right, keep left */
                    st_node[sp] = cl; st_t[sp] = tl; ++sp;
                    node = cr; lo = rlo; hi = rhi;
                } else {
                    st_node[sp] = cr; st_t[sp] = tr; ++sp;
                    node = cl; lo = llo; hi = lhi;
                }
                continue;
            }
            if (hl) { node = cl; lo = llo; hi = lhi; continue; }
            if (hr) { node = cr; lo = rlo; hi = rhi; continue; }
        }
        /* pop the nearest pending node that can still hold a closer hit */
        for (;;) {
            if (sp == 0) { *t_hit = tbest; return found; }
            --sp;
            if (st_t[sp] <= tbest) break;
        }
        node = st_node[sp];
        lo = bvh_nodes[2 * node];
        hi = bvh_nodes[2 * node + 1];
    }
}

int trace_closest(SCENE_PARAMS, float3 o, float3 d, float tmin, float tmax, Hit* hit) {
    IsectRay r = isect_ray(o, d);
    float t = INFINITY;
    int p = bvh_traverse(SCENE_ARGS, &r, tmin, tmax, 0, &t);
    hit->t = p >= 0 ? t : INFINITY;
    hit->prim = p;
    return p >= 0;
}

int trace_any(SCENE_PARAMS, float3 o, float3 d, float tmin, float tmax) {
    IsectRay r = isect_ray(o, d);
    float t;
    return bvh_traverse(SCENE_ARGS, &r, tmin, tmax, 1, &t) >= 0;
}

float3 prim_normal(SCENE_PARAMS, int prim, float3 p) {
    if (prim < n_tris) {
        float3 v0 = tri_verts[3 * prim].xyz;
        float3 e1 = tri_verts[3 * prim + 1].xyz - v0;
        float3 e2 = tri_verts[3 * prim + 2].xyz - v0;
        return normalize(cross(e1, e2));
    }
    float4 s = spheres[prim - n_tris];
    return (p - s.xyz) / s.w;
}

/* Barycentric weights (b0, b1, b2) of v0, v1, v2 at the hit of the ray o + t d on triangle prim:
 * the watertight test's own edge functions (recomputed for this one triangle, bit for bit those
 * of the traversal, so nothing is added to the traversal) over their sum. Only for a triangle the
 * ray hits (the sum is not 0). */
float3 hit_barycentrics(SCENE_PARAMS, int prim, float3 o, float3 d) {
    const IsectRay r = isect_ray(o, d);
    const TriRaySpace s = tri_ray_space(tri_verts, prim, &r);
    return (float3)(s.u, s.v, s.w) / (s.u + s.v + s.w);
}

/* Shading normal at the hit of the ray o + t d on prim: 1 and *ns = the unit interpolation of its
 * corner normals where prim is a triangle with shading normals (on the side of its winding normal:
 * the loader turns every corner normal there, so the interpolation never vanishes), else 0 and
 * *ns untouched (flat triangles and spheres: the geometric normal is the shading normal). */
int prim_shading_normal(SCENE_PARAMS, int prim, float3 o, float3 d, float3* ns) {
    if (prim >= n_tris) return 0;
    const int slot = as_int(tri_verts[3 * prim].w);
    if (slot <= 0) return 0;
    const float3 b = hit_barycentrics(SCENE_ARGS, prim, o, d);
    const int j = 3 * (slot - 1);
    *ns = normalize(b.x * tri_nrm[j].xyz + b.y * tri_nrm[j + 1].xyz + b.z * tri_nrm[j + 2].xyz);
    return 1;
}

#endif
