#version 460
// hash_encode_bwd_partials_sum: second pass of the non-atomic backward to the
// table (glsl/hash_encode_bwd_partials_lane.comp): adds a level block's partial
// copies into d_table and zeroes them for the next use.
// Bindings: 0 partials [n_partials, stride] vec2 (read, then zeroed),
//           both read and written as 64-bit words (one float pair each),
//           1 d_table [entries] vec2, accumulated (+=).
// Mapping: one invocation per entry e of the block (pc.base + global x, below
// pc.count): d_table[offset + e] += ((p_0[e] + p_1[e]) + ...) + p_{G-1}[e], a
// fixed order, so the result does not depend on scheduling.
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table.
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

// Pairs of floats move as one 64-bit word (one lane loop on llvmpipe, not two).
layout(std430, set = 0, binding = 0) buffer Partials { uint64_t partials[]; };
layout(std430, set = 0, binding = 1) buffer DTable { uint64_t d_table[]; };

vec2 unpack_pair(uint64_t bits) { return uintBitsToFloat(unpackUint2x32(bits)); }
uint64_t pack_pair(vec2 v) { return packUint2x32(floatBitsToUint(v)); }

layout(push_constant) uniform Push {
    uint base;       // first entry of this dispatch, within the block
    uint count;      // entries in the block
    uint stride;     // vec2 per partial copy
    uint n_partials; // copies to add, at least 1
    uint offset;     // the block's first entry in d_table
} pc;

void main() {
    uint e = pc.base + gl_GlobalInvocationID.x;
    if (e >= pc.count) {
        return;
    }
    vec2 acc = unpack_pair(partials[e]);
    partials[e] = 0ul;
    for (uint g = 1u; g < pc.n_partials; ++g) {
        uint at = g * pc.stride + e;
        acc += unpack_pair(partials[at]);
        partials[at] = 0ul;
    }
    uint out_at = pc.offset + e;
    d_table[out_at] = pack_pair(unpack_pair(d_table[out_at]) + acc);
}
