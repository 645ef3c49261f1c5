// se3.glsl: Nerfies' SE(3) warp of a point (Park et al. 2021, "Nerfies:
// Deformable Neural Radiance Fields", section 3.2, eq. 4-6), forward and
// gradient, shared by se3_warp.comp and se3_warp_backward.comp.
//
// The deformation MLP outputs r, v (3 each); theta = |r|, s = theta^2,
// [r]x the cross-product matrix. With
//   A = sin(theta) / theta, B = (1 - cos(theta)) / theta^2,
//   C = (theta - sin(theta)) / theta^3,
// the exponential map of the screw axis (r / theta, v / theta) by angle
// theta is R = I + A [r]x + B [r]x^2, p = v + B [r]x v + C [r]x^2 v
// (Nerfies' eq. 5-6: p = G(theta) v / theta), and the warp of the centred
// point u is R u + p.
//
// Taylor branch: s < SE3_TAYLOR_S (theta < 0.5) evaluates A, B, C and
// their s-derivatives as polynomials in s through s^3 (A, B, C) and s^3
// (dA/ds, dB/ds, dC/ds); the first omitted terms, s^4 / 9! in A, s^4 / 10!
// in B, s^4 / 11! in C, 5 s^4 / 11!, 5 s^4 / 12!, 5 s^4 / 13! in the
// derivatives, are at most 1.1e-8 relative at theta = 0.5, below f32's
// 2^-24. Above it: A = sin / theta, B = 2 sin^2(theta / 2) / s (no
// cancellation), C = (1 - A) / s, dA/ds = (C - B) / 2,
// dB/ds = (A - 2 B) / (2 s), dC/ds = (B - 3 C) / (2 s).
// Oracle: src/oracle/se3_warp.rs (the same formulas in f64).
#ifndef VKNERF_SE3_GLSL
#define VKNERF_SE3_GLSL

const float SE3_TAYLOR_S = 0.25;

// The coefficients A, B, C (xyz) and their derivatives with respect to
// s = theta^2 (returned in d).
vec3 se3_coefficients(float s, out vec3 d) {
    float theta = sqrt(s);
    float sn = sin(theta);
    float sh = sin(0.5 * theta);
    float a_direct = sn / theta;
    float b_direct = 2.0 * sh * sh / s;
    float c_direct = (1.0 - a_direct) / s;
    vec3 direct = vec3(a_direct, b_direct, c_direct);
    vec3 d_direct = vec3(0.5 * (c_direct - b_direct), (a_direct - 2.0 * b_direct) / (2.0 * s),
                         (b_direct - 3.0 * c_direct) / (2.0 * s));
    vec3 series = vec3(
        1.0 + s * (-1.0 / 6.0 + s * (1.0 / 120.0 + s * (-1.0 / 5040.0))),
        0.5 + s * (-1.0 / 24.0 + s * (1.0 / 720.0 + s * (-1.0 / 40320.0))),
        1.0 / 6.0 + s * (-1.0 / 120.0 + s * (1.0 / 5040.0 + s * (-1.0 / 362880.0))));
    vec3 d_series = vec3(
        -1.0 / 6.0 + s * (1.0 / 60.0 + s * (-1.0 / 1680.0 + s * (1.0 / 90720.0))),
        -1.0 / 24.0 + s * (1.0 / 360.0 + s * (-1.0 / 13440.0 + s * (1.0 / 907200.0))),
        -1.0 / 120.0 + s * (1.0 / 2520.0 + s * (-1.0 / 120960.0 + s * (1.0 / 9979200.0))));
    bool taylor = s < SE3_TAYLOR_S;
    d = taylor ? d_series : d_direct;
    return taylor ? series : direct;
}

// R u + p for the screw (r, v).
vec3 se3_apply(vec3 r, vec3 v, vec3 u) {
    vec3 d;
    vec3 k = se3_coefficients(dot(r, r), d);
    vec3 ru = cross(r, u);
    vec3 rv = cross(r, v);
    return u + k.x * ru + k.y * cross(r, ru) + v + k.y * rv + k.z * cross(r, rv);
}

// The gradient of g . se3_apply(r, v, u) with respect to r (d_r) and v (d_v).
void se3_apply_backward(vec3 r, vec3 v, vec3 u, vec3 g, out vec3 d_r, out vec3 d_v) {
    float s = dot(r, r);
    vec3 d;
    vec3 k = se3_coefficients(s, d);
    vec3 ru = cross(r, u);
    vec3 rv = cross(r, v);
    vec3 rg = cross(r, g);
    d_v = g - k.y * rg + k.z * cross(r, rg);
    float gr = dot(g, r);
    float gu = dot(g, u);
    float gv = dot(g, v);
    float ru_dot = dot(r, u);
    float rv_dot = dot(r, v);
    // g . [r]x^2 w = (g . r)(r . w) - s (g . w).
    float g_rru = gr * ru_dot - s * gu;
    float g_rrv = gr * rv_dot - s * gv;
    float chain = d.x * dot(g, ru) + d.y * (g_rru + dot(g, rv)) + d.z * g_rrv;
    d_r = 2.0 * chain * r + k.x * cross(u, g)
        + k.y * (g * ru_dot + u * gr - 2.0 * gu * r) + k.y * cross(v, g)
        + k.z * (g * rv_dot + v * gr - 2.0 * gv * r);
}

#endif
