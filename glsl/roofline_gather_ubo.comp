#version 460
// roofline_gather_ubo: random 8-byte gathers through a uniform buffer. The
// table is the largest power of two of vec2 that fits maxUniformBufferRange
// (8192 entries = 64 KiB on lavapipe), not a whole hash level.
// Bindings: 0 table [TABLE_ENTRIES] vec2 (uniform buffer, scalar layout),
// 1 out [invocations] vec2.
// Mapping: one invocation per 16 gathers. Oracle: none (a microbenchmark; the
// bench checks sampled sums on the CPU).
#extension GL_EXT_scalar_block_layout : require
#include "roofline.glsl"
#include "opaque.glsl"
layout(push_constant) uniform Push { uint zero; } pc;
layout(constant_id = 3) const uint TABLE_ENTRIES = 8192; // a power of two
#define TABLE_ENTRIES_DECLARED
layout(scalar, set = 0, binding = 0) uniform Table { vec2 table[TABLE_ENTRIES]; };
layout(std430, set = 0, binding = 1) writeonly buffer Out { vec2 y[]; };
#define GATHER(i) table[i]
#include "roofline_gather.glsl"
void main() {
    vec2 acc;
    gather_main(acc);
    y[gl_GlobalInvocationID.x] = opaque_store_value(acc, pc.zero);
}
