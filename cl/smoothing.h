/* The smoothing kernels K(t) on the unit disc and their 2D Laplacians, as polynomials in t.
 *
 * The coefficients come from ppm_cl/smoothing.py (the one definition) as build-time defines:
 * K(t) = sum_n KA<n> t^n (already normalised so that its integral over the disc is 1) and, for the
 * Laplacian kernel, LA<n>. For a radially symmetric polynomial, K'' + K'/t = sum_n n^2 a_n t^(n-2),
 * so the Laplacian needs a_1 = 0 (true of every kernel we ship).
 */
#ifndef PPM_SMOOTHING_H
#define PPM_SMOOTHING_H

inline float kernel_value(float t) {
    return KA0 + t * (KA1 + t * (KA2 + t * (KA3 + t * (KA4 + t * (KA5 + t * KA6)))));
}

inline float kernel_laplacian(float t) {
    return 4.0f * LA2 + t * (9.0f * LA3 + t * (16.0f * LA4 + t * (25.0f * LA5 + t * 36.0f * LA6)));
}
#endif
