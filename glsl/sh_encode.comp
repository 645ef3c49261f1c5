#version 460
// sh_encode: real spherical-harmonics encoding of unit directions, forward.
// Bindings: 0 dirs [n, 3] f32 (unit vectors, read),
//           1 out [n, DEGREE*DEGREE] f32 (written).
// Push: n (directions).
// Mapping: one invocation per direction; invocation i writes row i of out.
// Surplus invocations of the last workgroup evaluate direction n-1 and store
// nothing, so the only control flow is the store guard (DEGREE folds away).
// Polynomials: glsl/common/sh.glsl. Oracle: src/oracle/sh_encode.rs
// (sh_encode_forward).
#include "sh.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
// SH degree 1..4: DEGREE*DEGREE coefficients per direction.
layout(constant_id = 3) const uint DEGREE = 4;
const uint NC = DEGREE * DEGREE;

layout(std430, set = 0, binding = 0) readonly buffer Dirs { float dirs[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Out { float sh_out[]; };

layout(push_constant) uniform Push {
    uint n;
} pc;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint i = min(gid, pc.n - 1u);
    float x = dirs[3u * i + 0u];
    float y = dirs[3u * i + 1u];
    float z = dirs[3u * i + 2u];
    float b[16];
    sh_basis(x, y, z, b);
    if (gid < pc.n) {
        uint o = i * NC;
        sh_out[o + 0u] = b[0];
        if (DEGREE >= 2u) {
            sh_out[o + 1u] = b[1];
            sh_out[o + 2u] = b[2];
            sh_out[o + 3u] = b[3];
        }
        if (DEGREE >= 3u) {
            sh_out[o + 4u] = b[4];
            sh_out[o + 5u] = b[5];
            sh_out[o + 6u] = b[6];
            sh_out[o + 7u] = b[7];
            sh_out[o + 8u] = b[8];
        }
        if (DEGREE >= 4u) {
            sh_out[o + 9u] = b[9];
            sh_out[o + 10u] = b[10];
            sh_out[o + 11u] = b[11];
            sh_out[o + 12u] = b[12];
            sh_out[o + 13u] = b[13];
            sh_out[o + 14u] = b[14];
            sh_out[o + 15u] = b[15];
        }
    }
}
