// sh.glsl: real spherical harmonics of a unit direction, degrees 1..4 (1, 4, 9
// or 16 coefficients), with tiny-cuda-nn's constants and sign conventions but
// taking the unit direction (x, y, z) directly (no [0,1] -> [-1,1] remapping).
// Shared by sh_encode.comp and sh_encode_backward.comp; oracle:
// src/oracle/sh_encode.rs (sh_basis, sh_basis_grad).
//
// Arrays are only ever indexed by literal constants, so after inlining they
// are named scalars (no per-lane memory traffic).

#ifndef VKNERF_SH_GLSL
#define VKNERF_SH_GLSL

// The 16 basis functions of degree <= 4 at (x, y, z). Index k = l*l + l + m.
void sh_basis(float x, float y, float z, out float b[16]) {
    float xy = x * y, xz = x * z, yz = y * z;
    float x2 = x * x, y2 = y * y, z2 = z * z;
    b[0] = 0.28209479177387814;                          // 1/(2 sqrt(pi))
    b[1] = -0.48860251190291987 * y;                     // -sqrt(3) y/(2 sqrt(pi))
    b[2] = 0.48860251190291987 * z;
    b[3] = -0.48860251190291987 * x;
    b[4] = 1.0925484305920792 * xy;                      // sqrt(15) xy/(2 sqrt(pi))
    b[5] = -1.0925484305920792 * yz;
    b[6] = 0.94617469575755997 * z2 - 0.31539156525251999; // sqrt(5)(3z^2-1)/(4 sqrt(pi))
    b[7] = -1.0925484305920792 * xz;
    b[8] = 0.54627421529603959 * x2 - 0.54627421529603959 * y2; // sqrt(15)(x^2-y^2)/(4 sqrt(pi))
    b[9] = 0.59004358992664352 * y * (-3.0 * x2 + y2);   // sqrt(70) y(-3x^2+y^2)/(8 sqrt(pi))
    b[10] = 2.8906114426405538 * xy * z;                 // sqrt(105) xyz/(2 sqrt(pi))
    b[11] = 0.45704579946446572 * y * (1.0 - 5.0 * z2);  // sqrt(42) y(1-5z^2)/(8 sqrt(pi))
    b[12] = 0.3731763325901154 * z * (5.0 * z2 - 3.0);   // sqrt(7) z(5z^2-3)/(4 sqrt(pi))
    b[13] = 0.45704579946446572 * x * (1.0 - 5.0 * z2);
    b[14] = 1.4453057213202769 * z * (x2 - y2);          // sqrt(105) z(x^2-y^2)/(4 sqrt(pi))
    b[15] = 0.59004358992664352 * x * (-x2 + 3.0 * y2);  // sqrt(70) x(-x^2+3y^2)/(8 sqrt(pi))
}

// Partial derivatives of sh_basis with x, y, z treated as independent
// variables: gx[k] = d b[k] / dx, and so on.
void sh_basis_grad(float x, float y, float z, out float gx[16], out float gy[16], out float gz[16]) {
    float xy = x * y, xz = x * z, yz = y * z;
    float x2 = x * x, y2 = y * y, z2 = z * z;
    gx[0] = 0.0; gy[0] = 0.0; gz[0] = 0.0;
    gx[1] = 0.0; gy[1] = -0.48860251190291987; gz[1] = 0.0;
    gx[2] = 0.0; gy[2] = 0.0; gz[2] = 0.48860251190291987;
    gx[3] = -0.48860251190291987; gy[3] = 0.0; gz[3] = 0.0;
    gx[4] = 1.0925484305920792 * y; gy[4] = 1.0925484305920792 * x; gz[4] = 0.0;
    gx[5] = 0.0; gy[5] = -1.0925484305920792 * z; gz[5] = -1.0925484305920792 * y;
    gx[6] = 0.0; gy[6] = 0.0; gz[6] = 2.0 * 0.94617469575755997 * z;
    gx[7] = -1.0925484305920792 * z; gy[7] = 0.0; gz[7] = -1.0925484305920792 * x;
    gx[8] = 2.0 * 0.54627421529603959 * x; gy[8] = -2.0 * 0.54627421529603959 * y; gz[8] = 0.0;
    gx[9] = -6.0 * 0.59004358992664352 * xy;
    gy[9] = 3.0 * 0.59004358992664352 * (y2 - x2);
    gz[9] = 0.0;
    gx[10] = 2.8906114426405538 * yz;
    gy[10] = 2.8906114426405538 * xz;
    gz[10] = 2.8906114426405538 * xy;
    gx[11] = 0.0;
    gy[11] = 0.45704579946446572 * (1.0 - 5.0 * z2);
    gz[11] = -10.0 * 0.45704579946446572 * yz;
    gx[12] = 0.0;
    gy[12] = 0.0;
    gz[12] = 0.3731763325901154 * (15.0 * z2 - 3.0);
    gx[13] = 0.45704579946446572 * (1.0 - 5.0 * z2);
    gy[13] = 0.0;
    gz[13] = -10.0 * 0.45704579946446572 * xz;
    gx[14] = 2.0 * 1.4453057213202769 * xz;
    gy[14] = -2.0 * 1.4453057213202769 * yz;
    gz[14] = 1.4453057213202769 * (x2 - y2);
    gx[15] = 3.0 * 0.59004358992664352 * (y2 - x2);
    gy[15] = 6.0 * 0.59004358992664352 * xy;
    gz[15] = 0.0;
}

#endif
