#version 460
// roofline_gather_ssbo: random 8-byte gathers through a storage buffer.
// Bindings: 0 table [TABLE_ENTRIES] vec2, 1 out [invocations] vec2.
// Mapping: one invocation per 16 gathers. Oracle: none (a microbenchmark).
#include "roofline.glsl"
#include "opaque.glsl"
layout(push_constant) uniform Push { uint zero; } pc;
layout(std430, set = 0, binding = 0) readonly buffer Table { vec2 table[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Out { vec2 y[]; };
#define GATHER(i) table[i]
#include "roofline_gather.glsl"
void main() {
    vec2 acc;
    gather_main(acc);
    y[gl_GlobalInvocationID.x] = opaque_store_value(acc, pc.zero);
}
