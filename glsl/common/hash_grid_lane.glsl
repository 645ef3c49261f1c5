// hash_grid_lane.glsl: the hash grid's level math as straight-line code for the
// lane-per-sample kernels (glsl/hash_encode_*_lane.comp), mapped to CPU drivers
// such as lavapipe (see ../shared/LAVAPIPE.md): one invocation per sample walks
// every level, and each level's scale, resolution, size, offset and dense flag
// are specialization constants, so after specialization there is no loop, no
// branch and no level table to load: LEVEL(k) below expands to literal
// arithmetic and 8 gathers per level. Levels k >= N_LEVELS fold away.
// The math is hash_grid.glsl's (pos_fract, corner weights, grid_hash, the
// dense index), written per level; the oracle is src/oracle/hash_encode.rs.
#ifndef HASH_GRID_LANE_GLSL
#define HASH_GRID_LANE_GLSL

#include "batch_layout.glsl"
#include "hash_grid.glsl"
#include "opaque.glsl"

// A pipeline handles a block of N_LEVELS consecutive levels (at most 16),
// starting at level LEVEL_BASE of the grid's N_LEVELS_TOTAL: level slot k of
// this pipeline is grid level LEVEL_BASE + k. Blocks of a few levels keep the
// tables a dispatch touches small enough to stay in the CPU's caches; the host
// picks the block size (src/kernels/hash_encode.rs).
layout(constant_id = 4) const uint N_LEVELS = 16;
layout(constant_id = 5) const uint LEVEL_BASE = 0;
layout(constant_id = 6) const uint N_LEVELS_TOTAL = 16;
// Row of (sample i, slot k) in the [n, L] vec2 encoding.
#define ENCODED_ROW(i, k) ((i) * N_LEVELS_TOTAL + LEVEL_BASE + (k))
// Whether the forward writes its encoding in quads (BatchLayout::Quads: two
// levels' features per 4-float quad) rather than rows.
layout(constant_id = 7) const bool ENCODED_QUADS = false;
// vec2 index of (sample i of n, slot k) in the forward's output layout.
#define ENCODED_OUT(i, k, n) \
    (batch_index(ENCODED_QUADS, i, 2u * (LEVEL_BASE + (k)), n, 2u * N_LEVELS_TOTAL) >> 1)
// Whether each level is weighted by the sample's footprint (Zip-NeRF's
// feature weighting, footprint_weight in hash_grid.glsl); off, the plain grid,
// and the weight below folds to 1 at specialization.
layout(constant_id = 8) const bool FOOTPRINT = false;
// Level k's weight for a sample whose footprint is `footprint_sigma` (a float
// in scope).
#define LEVEL_WEIGHT(k) (FOOTPRINT ? footprint_weight(footprint_sigma, SCALE_##k) : 1.0)

#define LEVEL_SPEC(k, base) \
    layout(constant_id = base + 0) const float SCALE_##k = 1.0; \
    layout(constant_id = base + 1) const uint RES_##k = 2; \
    layout(constant_id = base + 2) const uint SIZE_##k = 8; \
    layout(constant_id = base + 3) const uint OFFSET_##k = 0; \
    layout(constant_id = base + 4) const bool DENSE_##k = true; \
    uint entry_##k(uvec3 g) { \
        uint index = DENSE_##k ? g.x + g.y * RES_##k + g.z * (RES_##k * RES_##k) : grid_hash(g); \
        return OFFSET_##k + index % SIZE_##k; \
    }

LEVEL_SPEC(0, 16) LEVEL_SPEC(1, 21) LEVEL_SPEC(2, 26) LEVEL_SPEC(3, 31)
LEVEL_SPEC(4, 36) LEVEL_SPEC(5, 41) LEVEL_SPEC(6, 46) LEVEL_SPEC(7, 51)
LEVEL_SPEC(8, 56) LEVEL_SPEC(9, 61) LEVEL_SPEC(10, 66) LEVEL_SPEC(11, 71)
LEVEL_SPEC(12, 76) LEVEL_SPEC(13, 81) LEVEL_SPEC(14, 86) LEVEL_SPEC(15, 91)

// Position i of a [n, 3] f32 buffer read through an R32G32_SFLOAT texel view:
// floats 3i..3i+3 are two 2-float texels from texel 3i / 2, the first float
// chosen by the parity of 3i. A 1-float view costs 3 fetches, each an 8-lane
// hardware gather on lavapipe (slow on x86); 2-float fetches are 8 plain
// loads each. The second texel of the last sample may start past 3n floats:
// it stays inside the buffer, whose size is padded to 16 bytes
// (src/vk/buffer.rs BUFFER_PAD).
vec3 lane_position(samplerBuffer positions, uint i) {
    uint w = 3u * i;
    vec2 t0 = texelFetch(positions, int(w >> 1)).xy;
    vec2 t1 = texelFetch(positions, int((w >> 1) + 1u)).xy;
    return mix(vec3(t0.x, t0.y, t1.x), vec3(t0.y, t1.x, t1.y), bvec3((w & 1u) != 0u));
}

// Cell of level k: grid vertex g##k, fraction f##k and its complement w##k
// (pos_fract of hash_grid.glsl, with the same `precise` multiply-add).
#define LEVEL_CELL(k) \
    uvec3 g##k; vec3 f##k; pos_fract(p, SCALE_##k, g##k, f##k); vec3 w##k = 1.0 - f##k;

// Trilinear weight of corner (cx, cy, cz) of level k: exactly frac or 1 - frac per axis.
#define CORNER_WEIGHT(k, cx, cy, cz) \
    (((cx) != 0 ? f##k.x : w##k.x) * ((cy) != 0 ? f##k.y : w##k.y) * ((cz) != 0 ? f##k.z : w##k.z))
#define CORNER_ENTRY(k, cx, cy, cz) entry_##k(g##k + uvec3(cx, cy, cz))

// Applies X(k, cx, cy, cz) to the 8 corners of level k, in the oracle's corner order (bit d = axis d).
#define FOR_CORNERS(X, k) \
    X(k, 0, 0, 0) X(k, 1, 0, 0) X(k, 0, 1, 0) X(k, 1, 1, 0) \
    X(k, 0, 0, 1) X(k, 1, 0, 1) X(k, 0, 1, 1) X(k, 1, 1, 1)

// Applies L(k) to every level that exists (k < N_LEVELS is a specialization
// constant, so the condition folds away).
#define FOR_LEVELS(L) \
    if (0 < N_LEVELS) { L(0) } if (1 < N_LEVELS) { L(1) } if (2 < N_LEVELS) { L(2) } \
    if (3 < N_LEVELS) { L(3) } if (4 < N_LEVELS) { L(4) } if (5 < N_LEVELS) { L(5) } \
    if (6 < N_LEVELS) { L(6) } if (7 < N_LEVELS) { L(7) } if (8 < N_LEVELS) { L(8) } \
    if (9 < N_LEVELS) { L(9) } if (10 < N_LEVELS) { L(10) } if (11 < N_LEVELS) { L(11) } \
    if (12 < N_LEVELS) { L(12) } if (13 < N_LEVELS) { L(13) } if (14 < N_LEVELS) { L(14) } \
    if (15 < N_LEVELS) { L(15) }

#endif
