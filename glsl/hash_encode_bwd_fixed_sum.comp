#version 460
// hash_encode_bwd_fixed_sum: second pass of the fixed-point backward to the
// table (glsl/hash_encode_bwd_fixed{,_lane}.comp): converts the accumulators
// to floats, adds them into d_table and zeroes them for the next use.
// Bindings: 0 accumulators [count] int64 (read, then zeroed),
//           1 d_table [count] f32, accumulated (+=).
// Mapping: one invocation per value, pc.base + global x, below pc.count.
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table_fixed.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
#include "fixed_point.glsl"
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) buffer Accumulators { int64_t acc[]; };
layout(std430, set = 0, binding = 1) buffer DTable { float d_table[]; };

layout(push_constant) uniform Push {
    uint base;  // first value of this dispatch
    uint count; // values in total
} pc;

void main() {
    uint i = pc.base + gl_GlobalInvocationID.x;
    if (i >= pc.count) {
        return;
    }
    int64_t x = acc[i];
    if (x != 0l) {
        d_table[i] += from_fixed(x);
        acc[i] = 0l;
    }
}
