#version 460
// roofline_gather_texel: random 8-byte gathers through a uniform texel buffer
// (`samplerBuffer` over an R32G32_SFLOAT buffer view, `texelFetch`).
// Bindings: 0 table [TABLE_ENTRIES] R32G32_SFLOAT texels (uniform texel
// buffer), 1 out [invocations] vec2.
// Mapping: one invocation per 16 gathers. Oracle: none (a microbenchmark; the
// bench checks sampled sums on the CPU).
#include "roofline.glsl"
#include "opaque.glsl"
layout(push_constant) uniform Push { uint zero; } pc;
layout(set = 0, binding = 0) uniform samplerBuffer table;
layout(std430, set = 0, binding = 1) writeonly buffer Out { vec2 y[]; };
#define GATHER(i) texelFetch(table, int(i)).xy
#include "roofline_gather.glsl"
void main() {
    vec2 acc;
    gather_main(acc);
    y[gl_GlobalInvocationID.x] = opaque_store_value(acc, pc.zero);
}
