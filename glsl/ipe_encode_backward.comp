#version 460
// ipe_encode_backward: integrated positional encoding, gradients with respect
// to the Gaussian's mean and variance. With e_r = exp(-v_r / 2) and g_s, g_c
// the gradients of row r's sin and cos features:
//   d_mean_j = sum_r B[r,j] e_r (cos(x_r) g_s - sin(x_r) g_c),
//   d_var_j  = sum_r B[r,j]^2 (-e_r / 2) (sin(x_r) g_s + cos(x_r) g_c).
// Bindings: 0 mean [n, D], 1 var [n, D], 2 matrix [M, D], 3 d_out [n, 2M]
//           (read), 4 d_mean [n, D], 5 d_var [n, D] (written), all f32.
// Push: n. Spec: 3 D, 4 M, 5 IDENTITY (false; glsl/common/fourier.glsl).
// Mapping: one invocation per Gaussian, a loop over the M rows.
// Oracle: src/oracle/ipe_encode.rs (ipe_encode_backward).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Mean { float mean_in[]; };
layout(std430, set = 0, binding = 1) readonly buffer Var { float var_in[]; };
layout(std430, set = 0, binding = 2) readonly buffer Matrix { float matrix[]; };
layout(std430, set = 0, binding = 3) readonly buffer DOut { float d_out[]; };
layout(std430, set = 0, binding = 4) writeonly buffer DMean { float d_mean[]; };
layout(std430, set = 0, binding = 5) writeonly buffer DVar { float d_var[]; };

#include "ipe.glsl"

layout(push_constant) uniform Push {
    uint n;
} pc;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint i = min(gid, pc.n - 1u);
    vec4 mu = vec4(0.0);
    vec4 var = vec4(0.0);
    for (uint j = 0u; j < D; ++j) {
        mu[j] = mean_in[i * D + j];
        var[j] = var_in[i * D + j];
    }
    uint o = i * W;
    vec4 dm = vec4(0.0);
    vec4 dv = vec4(0.0);
    for (uint r = 0u; r < M; ++r) {
        float phase = fourier_phase(r, mu);
        float e = ipe_attenuation(r, var);
        float sn = sin(phase);
        float cs = cos(phase);
        float gs = d_out[o + SIN_COL + r];
        float gc = d_out[o + SIN_COL + M + r];
        precise float a = e * (cs * gs - sn * gc);
        precise float b = -0.5 * e * (sn * gs + cs * gc);
        for (uint j = 0u; j < D; ++j) {
            float bj = matrix[r * D + j];
            precise float tm = dm[j] + a * bj;
            precise float tv = dv[j] + b * (bj * bj);
            dm[j] = tm;
            dv[j] = tv;
        }
    }
    if (gid < pc.n) {
        for (uint j = 0u; j < D; ++j) {
            d_mean[i * D + j] = dm[j];
            d_var[i * D + j] = dv[j];
        }
    }
}
