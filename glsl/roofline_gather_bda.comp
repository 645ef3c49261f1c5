#version 460
// roofline_gather_bda: random 8-byte gathers through a buffer_reference pointer
// (buffer device address: no descriptor, no bounds-check branch on lavapipe).
// Bindings: 0 out [invocations] vec2; push: the table's device address.
// Mapping: one invocation per 16 gathers. Oracle: none (a microbenchmark).
#extension GL_EXT_buffer_reference : require
#include "roofline.glsl"
#include "opaque.glsl"
layout(buffer_reference, std430, buffer_reference_align = 8) readonly buffer TableRef { vec2 v[]; };
layout(std430, set = 0, binding = 0) writeonly buffer Out { vec2 y[]; };
layout(push_constant) uniform Push { TableRef table; uint zero; uint pad; } pc;
#define GATHER(i) pc.table.v[i]
#include "roofline_gather.glsl"
void main() {
    vec2 acc;
    gather_main(acc);
    y[gl_GlobalInvocationID.x] = opaque_store_value(acc, pc.zero);
}
