// fourier.glsl: the Fourier-feature encoding's layout and phase, shared by
// fourier_encode.comp and fourier_encode_backward.comp.
// gamma(p) = [p (IDENTITY) | sin(B p) | cos(B p)], B = matrix [M, D] row-major.
// Oracle: src/oracle/fourier_encode.rs (FourierConfig::phase, sin_column).
// Needs: buffer `matrix[]` (float), the specialization constants below.
#ifndef VKNERF_FOURIER_GLSL
#define VKNERF_FOURIER_GLSL

// Input dimensions (1..4).
layout(constant_id = 3) const uint D = 3;
// Features: rows of B.
layout(constant_id = 4) const uint M = 30;
// Whether the output starts with p itself.
layout(constant_id = 5) const bool IDENTITY = true;
const uint SIN_COL = IDENTITY ? D : 0u;
const uint W = SIN_COL + 2u * M;

// sum_j B[r, j] p[j], in order of j (`precise`: no contraction into an fma,
// as the oracle rounds each product and sum).
float fourier_phase(uint r, vec4 p) {
    precise float phase = 0.0;
    for (uint j = 0u; j < D; ++j) {
        phase += matrix[r * D + j] * p[j];
    }
    return phase;
}

#endif
