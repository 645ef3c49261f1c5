// The body of glsl/deform_encode_backward.comp (float atomics) and
// glsl/deform_encode_backward_cas.comp (compare-and-swap): the warp codes'
// gradient, the code columns of d_out scattered into the code table.
// Bindings: 0 d_out [n, W] f32 (read), 1 image [n] u32 (clamped to
//           rows - 1), 2 d_codes [rows, CD] f32 (D_CODES_TYPE; accumulated
//           +=, the caller zero-fills it).
// Push: n, rows. Spec: 3 L, 4 CD (glsl/common/deform_encode.glsl).
// Mapping: one invocation per point, one ACCUMULATE per code column into
// d_codes[image * CD + k]; surplus invocations add nothing.
// Oracle: src/oracle/deform_encode.rs (deform_encode_backward_codes).

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer DOut { float d_out[]; };
layout(std430, set = 0, binding = 1) readonly buffer Image { uint image[]; };
layout(std430, set = 0, binding = 2) buffer DCodes { D_CODES_TYPE d_codes[]; };

layout(push_constant) uniform Push {
    uint n;
    uint rows;
} pc;

#include "deform_encode.glsl"

void main() {
    uint gid = gl_GlobalInvocationID.x;
    if (gid >= pc.n) {
        return;
    }
    uint row = min(image[gid], pc.rows - 1u) * CD;
    uint o = gid * W + CODE_COL;
    for (uint k = 0u; k < CD; ++k) {
        ACCUMULATE(row + k, d_out[o + k]);
    }
}
