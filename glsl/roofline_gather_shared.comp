#version 460
// roofline_gather_shared: random 8-byte gathers from shared memory. The table
// is the first TABLE_ENTRIES entries of binding 0, copied into shared memory
// once per workgroup (so TABLE_ENTRIES is bounded by the shared-memory size,
// not a hash level). Bindings: 0 table vec2, 1 out [invocations] vec2.
// Mapping: one invocation per 16 gathers. Oracle: none (a microbenchmark).
#include "roofline.glsl"
#include "opaque.glsl"
layout(push_constant) uniform Push { uint zero; } pc;
layout(std430, set = 0, binding = 0) readonly buffer Table { vec2 table[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Out { vec2 y[]; };
layout(constant_id = 3) const uint TABLE_ENTRIES_SHARED = 2048;
shared vec2 tile[TABLE_ENTRIES_SHARED];
#define TABLE_ENTRIES TABLE_ENTRIES_SHARED
#define GATHER(i) tile[i]
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
void main() {
    for (uint j = gl_LocalInvocationID.x; j < TABLE_ENTRIES; j += gl_WorkGroupSize.x) {
        tile[j] = table[j];
    }
    barrier();
    uint h = roofline_hash(gl_GlobalInvocationID.x);
    vec2 acc = vec2(0.0);
#define STEP h = h * 1664525u + 1013904223u; acc += GATHER((h >> 7) & (TABLE_ENTRIES - 1u));
    REP16(STEP)
    y[gl_GlobalInvocationID.x] = opaque_store_value(acc, pc.zero);
}
