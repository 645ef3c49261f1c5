// deform_encode.glsl: the layout and window of Nerfies' windowed positional
// encoding (Park et al. 2021, "Nerfies", section 3.5, eq. 7-8), shared by
// deform_encode.comp and deform_encode_backward*.comp.
// Row of a point x (box units) of image `image`, u = 2 x - 1:
//   [u (3) | for j < L: w_j sin(2^j pi u) (3), w_j cos(2^j pi u) (3) | code (CD)]
// with w_j(alpha) = (1 - cos(pi clamp(alpha - j, 0, 1))) / 2, exactly 0 and
// 1 at the clamp's ends. Column of sin(2^j pi u_a): 3 + 6 j + a; of the
// cos: 3 + 6 j + 3 + a; of code column k: CODE_COL + k.
// Oracle: src/oracle/deform_encode.rs (DeformEncodeConfig).
#ifndef VKNERF_DEFORM_ENCODE_GLSL
#define VKNERF_DEFORM_ENCODE_GLSL

// Frequencies L.
layout(constant_id = 3) const uint L = 8;
// Code width.
layout(constant_id = 4) const uint CD = 8;
const uint CODE_COL = 3u + 6u * L;
const uint W = CODE_COL + CD;
// pi rounded to f32 (as the oracle's std::f32::consts::PI).
const float DEFORM_PI = 3.14159265358979;

float deform_window(float alpha, uint j) {
    float t = clamp(alpha - float(j), 0.0, 1.0);
    float w = 0.5 * (1.0 - cos(DEFORM_PI * t));
    return t >= 1.0 ? 1.0 : (t <= 0.0 ? 0.0 : w);
}

#endif
