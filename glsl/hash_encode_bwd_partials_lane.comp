#version 460
// hash_encode_bwd_partials_lane: hash encoding backward to the table without
// atomics, lane per sample (CPU drivers), F = 2. Each workgroup is exactly one
// subgroup (the host sets the local size to the device's subgroup size, and
// requires that size where it is selectable) and owns one partial copy of the
// level block's gradient table,
// which it updates with plain loads and stores; hash_encode_bwd_partials_sum.comp
// then adds the copies into d_table in a fixed order.
// Bindings: 0 positions [n, 3] f32, 1 d_encoded [n, L] vec2 (read as 64-bit words),
//           2 partials [groups, stride] vec2 (likewise), accumulated (+=); the
//           host keeps them zero between uses (the sum kernel zeroes what it reads),
//           3 footprint [n] f32 (sigma in the grid's units, read only with
//           FOOTPRINT: each level's d_encoded times LEVEL_WEIGHT).
// Mapping: workgroup g walks samples [g chunk, (g + 1) chunk) in steps of one
// subgroup (lane = sample); surplus lanes of the last step redo the last sample
// with a zero gradient. Per corner, lanes that hit the same entry are merged
// first (a loop of SG - 1 subgroupShuffle steps, lane ^ d for every d, cheap on
// llvmpipe; the lowest such lane, the leader, gets their sum, in the order of
// d) so each entry has one read-modify-write per step;
// the other lanes add 0 to a dummy slot of their own (entries block_entries +
// lane of the copy), a select rather than a branch. A subgroup barrier orders
// one corner's stores before the next corner's loads across lanes.
// Partial copy row: entry - OFFSET_0 (the block's first entry).
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table.
#extension GL_GOOGLE_include_directive : require
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_shuffle : require
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
#include "hash_grid_lane.glsl"

layout(std430, set = 0, binding = 0) readonly buffer Positions { float positions[]; };
// Pairs of floats move as one 64-bit word: llvmpipe loops over the 8 lanes
// once per component of a lane-dependent load or store, so a vec2 costs two
// such loops and a uint64_t one (the loop over samples is bound by them).
layout(std430, set = 0, binding = 1) readonly buffer DEncoded { uint64_t d_encoded[]; };
layout(std430, set = 0, binding = 2) buffer Partials { uint64_t partials[]; };
layout(std430, set = 0, binding = 3) readonly buffer Footprint { float footprint[]; };

vec2 unpack_pair(uint64_t bits) { return uintBitsToFloat(unpackUint2x32(bits)); }
uint64_t pack_pair(vec2 v) { return packUint2x32(floatBitsToUint(v)); }

layout(push_constant) uniform Push {
    uint n;      // samples in total
    uint chunk;  // samples per workgroup, a multiple of the subgroup size
    uint stride; // vec2 per partial copy: the block's entries, then one dummy slot per lane
    uint zero;   // 0 at run time: the opaque shuffle's index offset
} pc;

// The workgroup is one subgroup (a power of two lanes, so lane ^ d < SG).
const uint SG = gl_WorkGroupSize.x;

// Adds lane ^ d's value to this lane's when it hits the same entry, for every
// other lane; a lower lane with the same entry makes this lane a follower. A
// loop rather than SG - 1 unrolled steps: unrolled for up to 64 lanes and
// guarded by `d < SG`, it made lavapipe's pipeline creation 20x slower (about
// 2.4 s per pipeline) for no measurable gain.
#define MERGE_LANES \
    for (uint d = 1u; d < SG; ++d) { \
        uint peer = lane ^ d; \
        bool same = subgroupShuffle(e, peer) == e; \
        vec2 pv = subgroupShuffle(v, peer); \
        acc += same ? pv : vec2(0.0); \
        leader = leader && !(same && peer < lane); }

#define SCATTER_CORNER(k, cx, cy, cz) { \
    uint e = CORNER_ENTRY(k, cx, cy, cz) - OFFSET_0; \
    vec2 v = CORNER_WEIGHT(k, cx, cy, cz) * d; \
    vec2 acc = v; \
    bool leader = true; \
    MERGE_LANES \
    uint slot = row + (leader ? e : dummy); \
    vec2 old = unpack_pair(partials[slot]); \
    partials[slot] = pack_pair(opaque_store_value(old + (leader ? acc : vec2(0.0)), pc.zero)); \
    subgroupMemoryBarrierBuffer(); \
    subgroupBarrier(); }
#define BACKWARD_LEVEL(k) { \
    LEVEL_CELL(k) \
    vec2 d = unpack_pair(d_encoded[ENCODED_ROW(i, k)]) * (live * LEVEL_WEIGHT(k)); \
    FOR_CORNERS(SCATTER_CORNER, k) }

void main() {
    uint lane = gl_SubgroupInvocationID;
    uint start = gl_WorkGroupID.x * pc.chunk;
    uint avail = pc.n > start ? pc.n - start : 0u;
    uint steps = (min(avail, pc.chunk) + SG - 1u) / SG;
    uint row = gl_WorkGroupID.x * pc.stride;
    uint dummy = pc.stride - SG + lane;
    for (uint t = 0u; t < steps; ++t) {
        uint raw = start + t * SG + lane;
        uint i = min(raw, pc.n - 1u);
        float live = raw < pc.n ? 1.0 : 0.0;
        vec3 p = vec3(positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]);
        float footprint_sigma = 0.0;
        if (FOOTPRINT) {
            footprint_sigma = footprint[i];
        }
        FOR_LEVELS(BACKWARD_LEVEL)
    }
}
