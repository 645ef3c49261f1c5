// hash_encode_bwd_table_lane.glsl: body of the lane-per-sample backward pass to
// the table (glsl/hash_encode_bwd_{atomic,cas}_lane.comp), F = 2. The including
// file defines D_TABLE_TYPE and ACCUMULATE(index, value) (an atomic add).
// Bindings: 0 positions [n, 3] f32 and 1 d_encoded [n, L] vec2 as R32G32_SFLOAT
// texel buffers (on lavapipe plain vector loads, where storage-buffer loads are
// lane loops with a bounds check each), 2 d_table [entries * 2] (f32 or its
// bits), accumulated (+=).
// Mapping: one invocation per sample over all levels, straight-line; surplus
// lanes redo the last sample with a zero gradient (a select, not a branch), so
// they add nothing. Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
#include "hash_grid_lane.glsl"

layout(set = 0, binding = 0) uniform samplerBuffer positions;
layout(set = 0, binding = 1) uniform samplerBuffer d_encoded;
layout(std430, set = 0, binding = 2) buffer DTable { D_TABLE_TYPE d_table[]; };

layout(push_constant) uniform Push {
    uint base;
    uint n;
    uint zero;
} pc;

#define SCATTER_CORNER(k, cx, cy, cz) { \
    uint e = CORNER_ENTRY(k, cx, cy, cz); \
    float weight = CORNER_WEIGHT(k, cx, cy, cz); \
    ACCUMULATE(2u * e, weight * d.x); \
    ACCUMULATE(2u * e + 1u, weight * d.y); }
#define BACKWARD_LEVEL(k) { \
    LEVEL_CELL(k) \
    vec2 d = texelFetch(d_encoded, int(ENCODED_ROW(i, k))).xy * live; \
    FOR_CORNERS(SCATTER_CORNER, k) }

void main() {
    uint raw = pc.base + gl_GlobalInvocationID.x;
    uint i = min(raw, pc.n - 1);
    float live = raw < pc.n ? 1.0 : 0.0;
    vec3 p = lane_position(positions, i);
    FOR_LEVELS(BACKWARD_LEVEL)
}
