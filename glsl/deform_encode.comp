#version 460
// deform_encode: the deformation MLP's input, Nerfies' windowed positional
// encoding of the point concatenated with its image's warp code
// (layout: glsl/common/deform_encode.glsl), forward.
// Bindings: 0 positions [n, 3] f32 (box units), 1 image [n] u32 (rows of
//           codes; clamped to rows - 1), 2 codes [rows, CD] f32,
//           3 out [n, W] f32 (written).
// Push: n, rows, alpha (the window, 0 to L). Spec: 3 L, 4 CD.
// Mapping: one invocation per point, loops over the L frequencies and the
// CD code columns (specialization-constant bounds); surplus invocations of
// the last workgroup evaluate point n-1 and store nothing.
// Oracle: src/oracle/deform_encode.rs (deform_encode_forward).
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 1) readonly buffer Image { uint image[]; };
layout(std430, set = 0, binding = 2) readonly buffer Codes { float codes[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Out { float enc_out[]; };

layout(push_constant) uniform Push {
    uint n;
    uint rows;
    float alpha;
} pc;

#include "deform_encode.glsl"

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint i = min(gid, pc.n - 1u);
    vec3 x = vec3(positions[3u * i], positions[3u * i + 1u], positions[3u * i + 2u]);
    uint row = min(image[i], pc.rows - 1u);
    if (gid >= pc.n) {
        return;
    }
    vec3 u = 2.0 * x - 1.0;
    uint o = i * W;
    enc_out[o] = u.x;
    enc_out[o + 1u] = u.y;
    enc_out[o + 2u] = u.z;
    for (uint j = 0u; j < L; ++j) {
        float w = deform_window(pc.alpha, j);
        // ldexp is exact: 2^j pi as the oracle rounds it.
        vec3 phase = ldexp(DEFORM_PI, int(j)) * u;
        vec3 s = w * sin(phase);
        vec3 c = w * cos(phase);
        uint col = o + 3u + 6u * j;
        enc_out[col] = s.x;
        enc_out[col + 1u] = s.y;
        enc_out[col + 2u] = s.z;
        enc_out[col + 3u] = c.x;
        enc_out[col + 4u] = c.y;
        enc_out[col + 5u] = c.z;
    }
    for (uint k = 0u; k < CD; ++k) {
        enc_out[o + CODE_COL + k] = codes[row * CD + k];
    }
}
