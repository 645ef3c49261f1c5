// ipe.glsl: Mip-NeRF's integrated positional encoding (Barron et al. 2021,
// eq. 13-14), shared by ipe_encode.comp and ipe_encode_backward.comp: the
// Fourier encoding's rows B (fourier.glsl, IDENTITY false) read with a
// diagonal variance. Row r: phase x_r = B[r] . mu, phase variance
// v_r = sum_j B[r, j]^2 var_j, features sin(x_r) e_r and cos(x_r) e_r with
// e_r = exp(-v_r / 2), in fourier_encode's columns (sin at r, cos at M + r).
// Oracle: src/oracle/ipe_encode.rs (phase_variance, attenuation).
// Needs: buffer `matrix[]` (float), fourier.glsl's specialization constants.
#ifndef VKNERF_IPE_GLSL
#define VKNERF_IPE_GLSL

#include "fourier.glsl"

// sum_j B[r, j]^2 var[j], in order of j (`precise`, as the oracle rounds).
float ipe_phase_variance(uint r, vec4 var) {
    precise float v = 0.0;
    for (uint j = 0u; j < D; ++j) {
        float b = matrix[r * D + j];
        v += (b * b) * var[j];
    }
    return v;
}

// exp(-v_r / 2).
float ipe_attenuation(uint r, vec4 var) {
    precise float x = -0.5 * ipe_phase_variance(r, var);
    return exp(x);
}

#endif
