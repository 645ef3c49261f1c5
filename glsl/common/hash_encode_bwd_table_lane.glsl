// hash_encode_bwd_table_lane.glsl: body of the lane-per-sample backward pass to
// the table (glsl/hash_encode_bwd_{atomic,cas}_lane.comp), F = 2. The including
// file defines D_TABLE_TYPE and ACCUMULATE(index, value) (an atomic add).
// Bindings: 0 positions [n, 3] f32 and 1 d_encoded [n, L] vec2 as R32G32_SFLOAT
// texel buffers (on lavapipe plain vector loads, where storage-buffer loads are
// lane loops with a bounds check each), 2 d_table [entries * 2] (f32 or its
// bits), accumulated (+=), 3 footprint [n] f32 (sigma in the grid's units,
// read only with FOOTPRINT: each level's d_encoded times LEVEL_WEIGHT; no
// gradient flows to the footprint).
// Mapping: one invocation per sample over all levels, straight-line but for
// one branch per level: lanes whose sample shares a cell with a lower lane's
// hand it their contributions (MERGE_STEP) and skip their atomics. Surplus
// lanes redo the last sample with a zero gradient (a select), so they add
// nothing. Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
#include "hash_grid_lane.glsl"

layout(set = 0, binding = 0) uniform samplerBuffer positions;
layout(set = 0, binding = 1) uniform samplerBuffer d_encoded;
layout(std430, set = 0, binding = 2) buffer DTable { D_TABLE_TYPE d_table[]; };
layout(std430, set = 0, binding = 3) readonly buffer Footprint { float footprint[]; };

layout(push_constant) uniform Push {
    uint base;
    uint n;
    uint zero;
} pc;

// Corner (cx, cy, cz)'s gradient contribution of level k: its weight times d.
#define CORNER_CONTRIB(k, cx, cy, cz) vec2 c##cx##cy##cz = CORNER_WEIGHT(k, cx, cy, cz) * d;
// Takes the partner's contribution to corner (cx, cy, cz) where `take`.
#define MERGE_CORNER(k, cx, cy, cz) { \
    vec2 q = subgroupShuffle(c##cx##cy##cz, src); \
    c##cx##cy##cz += mix(vec2(0.0), q, bvec2(take)); }
// One butterfly step at distance s: two live lanes s apart whose samples lie
// in the same cell of level k (all 8 corners shared) merge into the lower lane,
// and the upper one adds nothing. Samples come in ray order, so at the coarse
// levels a cell holds many consecutive samples: 3 steps merge up to 8 lanes
// and cut the atomics by up to 8x. The shuffles run in uniform control flow
// (s < gl_SubgroupSize is the same for every lane).
#define MERGE_STEP(k, s) if ((s) < gl_SubgroupSize) { \
    uint src = gl_SubgroupInvocationID ^ (s); \
    uvec3 gq = subgroupShuffle(g##k, src); \
    bool aq = subgroupShuffle(alive, src); \
    bool same = alive && aq && all(equal(gq, g##k)); \
    bool take = same && (gl_SubgroupInvocationID & (s)) == 0u; \
    FOR_CORNERS(MERGE_CORNER, k) \
    alive = alive && !(same && !take); }
#define SCATTER_CORNER(k, cx, cy, cz) { \
    uint e = CORNER_ENTRY(k, cx, cy, cz); \
    ACCUMULATE(2u * e, c##cx##cy##cz.x); \
    ACCUMULATE(2u * e + 1u, c##cx##cy##cz.y); }
#define BACKWARD_LEVEL(k) { \
    LEVEL_CELL(k) \
    vec2 d = texelFetch(d_encoded, int(ENCODED_ROW(i, k))).xy * (live * LEVEL_WEIGHT(k)); \
    FOR_CORNERS(CORNER_CONTRIB, k) \
    bool alive = true; \
    MERGE_STEP(k, 1u) MERGE_STEP(k, 2u) MERGE_STEP(k, 4u) \
    if (alive) { FOR_CORNERS(SCATTER_CORNER, k) } }

void main() {
    uint raw = pc.base + gl_GlobalInvocationID.x;
    uint i = min(raw, pc.n - 1);
    float live = raw < pc.n ? 1.0 : 0.0;
    vec3 p = lane_position(positions, i);
    float footprint_sigma = 0.0;
    if (FOOTPRINT) {
        footprint_sigma = footprint[i];
    }
    FOR_LEVELS(BACKWARD_LEVEL)
}
