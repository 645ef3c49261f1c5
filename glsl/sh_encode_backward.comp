#version 460
// sh_encode_backward: gradient of the spherical-harmonics encoding with respect
// to the direction, x, y, z treated as independent variables (the partial
// derivatives of the polynomials; no projection onto the sphere's tangent).
// Bindings: 0 dirs [n, 3] f32 (read), 1 d_out [n, DEGREE*DEGREE] f32 (read),
//           2 d_dir [n, 3] f32 (written, overwritten):
//           d_dir[i] = sum_k d_out[i, k] * d SH_k / d(x, y, z), k in ascending order.
// Push: n (directions).
// Mapping: one invocation per direction; surplus invocations of the last
// workgroup evaluate direction n-1 and store nothing.
// Polynomials: glsl/common/sh.glsl. Oracle: src/oracle/sh_encode.rs
// (sh_encode_backward).
#include "sh.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
// SH degree 1..4: DEGREE*DEGREE coefficients per direction.
layout(constant_id = 3) const uint DEGREE = 4;
const uint NC = DEGREE * DEGREE;

layout(std430, set = 0, binding = 0) readonly buffer Dirs { float dirs[]; };
layout(std430, set = 0, binding = 1) readonly buffer DOut { float d_out[]; };
layout(std430, set = 0, binding = 2) writeonly buffer DDir { float d_dir[]; };

layout(push_constant) uniform Push {
    uint n;
} pc;

// Adds coefficient k's contribution (literal k only).
#define SH_ACC(k)                        \
    {                                    \
        float g = d_out[o + (k)];        \
        dx += g * gx[k];                 \
        dy += g * gy[k];                 \
        dz += g * gz[k];                 \
    }

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint i = min(gid, pc.n - 1u);
    float x = dirs[3u * i + 0u];
    float y = dirs[3u * i + 1u];
    float z = dirs[3u * i + 2u];
    float gx[16], gy[16], gz[16];
    sh_basis_grad(x, y, z, gx, gy, gz);
    uint o = i * NC;
    // Coefficient 0 is a constant: no gradient.
    float dx = 0.0, dy = 0.0, dz = 0.0;
    if (DEGREE >= 2u) {
        SH_ACC(1) SH_ACC(2) SH_ACC(3)
    }
    if (DEGREE >= 3u) {
        SH_ACC(4) SH_ACC(5) SH_ACC(6) SH_ACC(7) SH_ACC(8)
    }
    if (DEGREE >= 4u) {
        SH_ACC(9) SH_ACC(10) SH_ACC(11) SH_ACC(12) SH_ACC(13) SH_ACC(14) SH_ACC(15)
    }
    if (gid < pc.n) {
        d_dir[3u * i + 0u] = dx;
        d_dir[3u * i + 1u] = dy;
        d_dir[3u * i + 2u] = dz;
    }
}
