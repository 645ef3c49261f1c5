#version 460
// fourier_encode_backward: Fourier-feature encoding, gradient with respect to
// the positions:
//   d_p = d_identity + sum_r (cos(phase_r) d_sin_r - sin(phase_r) d_cos_r) B[r].
// Bindings: 0 positions [n, D] f32 (read), 1 matrix [M, D] f32 (read),
//           2 d_out [n, W] f32 (read), 3 d_positions [n, D] f32 (written).
// Push: n. Spec: 3 D, 4 M, 5 IDENTITY (glsl/common/fourier.glsl).
// Mapping: one invocation per point, a loop over the M features.
// Oracle: src/oracle/fourier_encode.rs (fourier_encode_backward).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 1) readonly buffer Matrix { float matrix[]; };
layout(std430, set = 0, binding = 2) readonly buffer DOut { float d_out[]; };
layout(std430, set = 0, binding = 3) writeonly buffer DPositions { float d_positions[]; };

#include "fourier.glsl"

layout(push_constant) uniform Push {
    uint n;
} pc;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint i = min(gid, pc.n - 1u);
    vec4 p = vec4(0.0);
    for (uint j = 0u; j < D; ++j) {
        p[j] = positions[i * D + j];
    }
    uint o = i * W;
    vec4 dp = vec4(0.0);
    if (IDENTITY) {
        for (uint j = 0u; j < D; ++j) {
            dp[j] = d_out[o + j];
        }
    }
    for (uint r = 0u; r < M; ++r) {
        float phase = fourier_phase(r, p);
        precise float s = cos(phase) * d_out[o + SIN_COL + r] - sin(phase) * d_out[o + SIN_COL + M + r];
        for (uint j = 0u; j < D; ++j) {
            precise float t = dp[j] + s * matrix[r * D + j];
            dp[j] = t;
        }
    }
    if (gid < pc.n) {
        for (uint j = 0u; j < D; ++j) {
            d_positions[i * D + j] = dp[j];
        }
    }
}
