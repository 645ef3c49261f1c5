#version 460
// fourier_encode: Fourier-feature encoding (NeRF's positional encoding,
// Gaussian random Fourier features), forward.
// Bindings: 0 positions [n, D] f32 (read), 1 matrix [M, D] f32 (read),
//           2 out [n, W] f32 (written): [p (IDENTITY) | sin(B p) | cos(B p)].
// Push: n. Spec: 3 D, 4 M, 5 IDENTITY (glsl/common/fourier.glsl).
// Mapping: one invocation per point, a loop over the M features; surplus
// invocations of the last workgroup evaluate point n-1 and store nothing.
// Oracle: src/oracle/fourier_encode.rs (fourier_encode_forward).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 1) readonly buffer Matrix { float matrix[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Out { float enc_out[]; };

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
    if (gid >= pc.n) {
        return;
    }
    uint o = i * W;
    if (IDENTITY) {
        for (uint j = 0u; j < D; ++j) {
            enc_out[o + j] = p[j];
        }
    }
    for (uint r = 0u; r < M; ++r) {
        float phase = fourier_phase(r, p);
        enc_out[o + SIN_COL + r] = sin(phase);
        enc_out[o + SIN_COL + M + r] = cos(phase);
    }
}
