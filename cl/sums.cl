/* The image's per-pass statistics, added on the device (ppm_cl/device_sums.py).
 *
 * One work-item per pixel folds pass j into float32 partial sums that cover at most one flush
 * interval of passes (ppm_cl.device_sums.FLUSH_PASSES, and every block end); the host then adds
 * them into its float64 sums, so no float32 sum ever holds more than that many terms, whatever the
 * number of passes. The terms are those of ppm_cl.progressive.Progressive.update (its docstring
 * has the derivation):
 *
 *   L_j  = W phi / R^2 + direct            (RGB, and luminance in the 4th plane)
 *   DL_j = W lap / R_lap^4,   q_j = R^2 DL_j
 *
 * with every radius in units of u (1, or a power of two near the first pass's radius^2 where that
 * is far from 1: r2 = R^2 / u), so that R^4 and DL^2 stay far from float32's range limits at any
 * scene scale; the host multiplies the sums by the matching powers of u, which is exact.
 *
 * Inputs are this pass's own device buffers: the eye pass's weights (hp_wgt.xyz), validity
 * (hp_nrm.w > 0) and emission seen (eye_direct.xyz); the gather's flux (out_flux.xyz, count in .w)
 * and Laplacian sum (out_lap.xyz); the radii the gather used (r2_buf, rl2_buf); and the direct
 * term (pass_direct: the emission seen plus the shadow rays' direct light).
 */

inline float ppm_luma(float3 c) { return PPM_LUMA_R * c.x + PPM_LUMA_G * c.y + PPM_LUMA_B * c.z; }

/* One buffer per sum, in the order of ppm_cl.device_sums.PLANES (the host passes them so), each
 * laid out as the host's (P, c) float64 sum: float4 for the RGB + luminance sums, float for the
 * scalar ones, 3 floats a pixel for direct_sum. No buffer is over 16 bytes a pixel, as the
 * hitpoints' (a device's largest allocation may be a quarter of its memory). */
#define ACC4(buf, v3, vy) buf[i] += (float4)((v3), (vy))

/* The pass's direct term: the host's (DIRECT_HOST: uploaded into `direct`), or composed here as
 * the host composes it (Renderer.direct_term), the emission the eye rays saw plus W E, E the shadow
 * rays' irradiance that the direct kernels wrote into `direct` (DIRECT_LIGHT), or the emission
 * alone (DIRECT_EMISSION). */
#define DIRECT_HOST 0
#define DIRECT_LIGHT 1
#define DIRECT_EMISSION 2

inline float3 pass_direct(int i, int mode, float3 w, __global const float4 *eye_direct,
                          __global const float4 *direct)
{
    if (mode == DIRECT_HOST) return direct[i].xyz;
    float3 e = eye_direct[i].xyz;
    return mode == DIRECT_LIGHT ? e + w * direct[i].xyz : e;
}

/* flag[0] = 1 where any input of the pass is not finite (the host then names it: render.check_finite);
 * every work-item that finds one stores the same 1, so the result does not depend on the order */
__kernel void check_pass(int P, __global const float4 *hp_wgt, __global const float4 *eye_direct,
                         __global const float4 *out_flux, __global const float4 *out_lap,
                         __global const float4 *direct, int mode, __global int *flag)
{
    int i = get_global_id(0);
    if (i >= P) return;
    float3 w = hp_wgt[i].xyz;
    float3 d = pass_direct(i, mode, w, eye_direct, direct);
    if (any(!isfinite(w)) || any(!isfinite(d)) || any(!isfinite(out_flux[i])) || any(!isfinite(out_lap[i].xyz)))
        flag[0] = 1;
}

__kernel void add_pass(int P, __global const float4 *hp_wgt, __global const float4 *hp_nrm,
                       __global const float4 *eye_direct, __global const float4 *out_flux,
                       __global const float4 *out_lap, __global const float *r2_buf,
                       __global const float *rl2_buf, __global const float4 *direct, int mode,
                       float inv_u, int with_lap,
                       __global float4 *s_l, __global float4 *s_ll, __global float4 *s_rl, __global float4 *s_d,
                       __global float4 *s_dd, __global float4 *s_q, __global float4 *s_qq, __global float4 *s_lq,
                       __global float *s_wy, __global float *s_r2, __global float *s_r4, __global float *s_ir2,
                       __global float *s_count, __global float *n_valid, __global float *direct_sum,
                       __global float *s_e, __global float *s_ee)
{
    int i = get_global_id(0);
    if (i >= P) return;
    float3 w = hp_wgt[i].xyz;
    float4 fc = out_flux[i];
    float R2 = r2_buf[i];
    float r2 = R2 * inv_u;
    float3 d = pass_direct(i, mode, w, eye_direct, direct);
    float3 L = w * fc.xyz / R2 + d;
    float Ly = ppm_luma(L);
    ACC4(s_l, L, Ly);
    ACC4(s_ll, L * L, Ly * Ly);
    ACC4(s_rl, L * r2, Ly * r2);
    s_wy[i] += ppm_luma(w);
    if (with_lap) {
        float rl2 = rl2_buf[i] * inv_u;
        float3 D = w * out_lap[i].xyz / (rl2 * rl2);
        float Dy = ppm_luma(D);
        ACC4(s_d, D, Dy);
        ACC4(s_dd, D * D, Dy * Dy);
        float3 q = D * r2;
        float qy = Dy * r2;
        ACC4(s_q, q, qy);
        ACC4(s_qq, q * q, qy * qy);
        ACC4(s_lq, L * q, Ly * qy);
    }
    s_r2[i] += r2;
    s_r4[i] += r2 * r2;
    s_ir2[i] += 1.0f / r2;
    s_count[i] += fc.w;
    n_valid[i] += hp_nrm[i].w > 0.0f ? 1.0f : 0.0f;
    vstore3(vload3(i, direct_sum) + d, i, direct_sum);
    float e = ppm_luma(eye_direct[i].xyz);
    s_e[i] += e;
    s_ee[i] += e * e;
}
