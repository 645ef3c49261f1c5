#version 460
// ipe_encode: integrated positional encoding of Gaussians, forward.
// Bindings: 0 mean [n, D] f32 (read), 1 var [n, D] f32 (read; diagonal, >= 0),
//           2 matrix [M, D] f32 (read), 3 out [n, 2M] f32 (written):
//           [sin(B mu) e | cos(B mu) e], e_r = exp(-sum_j B[r,j]^2 var_j / 2).
// Push: n. Spec: 3 D, 4 M, 5 IDENTITY (false; glsl/common/fourier.glsl).
// Mapping: one invocation per Gaussian, a loop over the M rows; surplus
// invocations of the last workgroup evaluate Gaussian n-1 and store nothing.
// Oracle: src/oracle/ipe_encode.rs (ipe_encode_forward).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Mean { float mean_in[]; };
layout(std430, set = 0, binding = 1) readonly buffer Var { float var_in[]; };
layout(std430, set = 0, binding = 2) readonly buffer Matrix { float matrix[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Out { float enc_out[]; };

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
    if (gid >= pc.n) {
        return;
    }
    uint o = i * W;
    for (uint r = 0u; r < M; ++r) {
        float phase = fourier_phase(r, mu);
        float e = ipe_attenuation(r, var);
        precise float s = sin(phase) * e;
        precise float c = cos(phase) * e;
        enc_out[o + SIN_COL + r] = s;
        enc_out[o + SIN_COL + M + r] = c;
    }
}
