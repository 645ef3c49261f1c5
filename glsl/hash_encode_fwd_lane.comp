#version 460
// hash_encode_fwd_lane: hash encoding forward, one invocation per sample over
// all levels in straight-line code (glsl/common/hash_grid_lane.glsl), F = 2.
// The mapping for CPU drivers (lavapipe); GPUs use hash_encode_fwd.comp.
// Bindings (texel buffers of R32G32_SFLOAT): 0 positions [n, 3] f32 (read as
// 2-float texels: lane_position in hash_grid_lane.glsl), 1 table [entries] vec2, 2 encoded [n, L * 2] f32
// in rows or, with ENCODED_QUADS, in quads (glsl/common/batch_layout.glsl),
// 3 footprint [n] f32, each sample's sigma in the grid's units, read only with
// FOOTPRINT (each level's features then times LEVEL_WEIGHT).
// Mapping: sample = min(base + gl_GlobalInvocationID.x, n - 1): surplus lanes
// redo the last sample and store the same values (no branch).
// Oracle: src/oracle/hash_encode.rs, hash_encode_forward.
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
#include "hash_grid_lane.glsl"

// Read-only inputs are texel buffers: on lavapipe a texelFetch at lane-dependent
// coordinates is one vector gather, a storage-buffer load a loop over the lanes
// with a bounds check each (the roofline's gather_texel against gather_ssbo).
layout(set = 0, binding = 0) uniform samplerBuffer positions; // R32_SFLOAT
layout(set = 0, binding = 1) uniform samplerBuffer table; // R32G32_SFLOAT
layout(std430, set = 0, binding = 2) writeonly buffer Encoded { vec2 encoded[]; };
layout(std430, set = 0, binding = 3) readonly buffer Footprint { float footprint[]; };

layout(push_constant) uniform Push {
    uint base;
    uint n;
    uint zero; // 0 at run time: the opaque shuffle's index offset
} pc;

#define GATHER_CORNER(k, cx, cy, cz) acc += CORNER_WEIGHT(k, cx, cy, cz) * texelFetch(table, int(CORNER_ENTRY(k, cx, cy, cz))).xy;
#define FORWARD_LEVEL(k) { \
    LEVEL_CELL(k) \
    vec2 acc = vec2(0.0); \
    FOR_CORNERS(GATHER_CORNER, k) \
    encoded[ENCODED_OUT(i, k, pc.n)] = opaque_store_value(acc * LEVEL_WEIGHT(k), pc.zero); }

void main() {
    uint i = min(pc.base + gl_GlobalInvocationID.x, pc.n - 1);
    vec3 p = lane_position(positions, i);
    float footprint_sigma = 0.0;
    if (FOOTPRINT) {
        footprint_sigma = footprint[i];
    }
    FOR_LEVELS(FORWARD_LEVEL)
}
