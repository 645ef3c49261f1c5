#version 460
// hash_encode_bwd_pos_lane: hash encoding backward to the positions, one
// invocation per sample over all levels in straight-line code, F = 2.
// Bindings (texel buffers: 0 R32_SFLOAT, 1 and 2 R32G32_SFLOAT): 0 positions [n, 3] f32, 1 table [entries] vec2, 2 d_encoded [n, L] vec2,
// 3 d_pos [n, 3] f32 (overwritten), 4 footprint [n] f32 (sigma in the grid's
// units, read only with FOOTPRINT: each level's term times LEVEL_WEIGHT).
// Runs as one block of all levels.
// d_pos = sum_l scale_l sum_corners dot(d_encoded, table[corner]) d(weight)/d(frac).
// Mapping: sample = min(base + gl_GlobalInvocationID.x, n - 1) (no branch).
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_position.
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
#include "hash_grid_lane.glsl"

// Read-only inputs are texel buffers: on lavapipe a texelFetch at lane-dependent
// coordinates is one vector gather, a storage-buffer load a loop over the lanes
// with a bounds check each (the roofline's gather_texel against gather_ssbo).
layout(set = 0, binding = 0) uniform samplerBuffer positions; // R32_SFLOAT
layout(set = 0, binding = 1) uniform samplerBuffer table; // R32G32_SFLOAT
layout(set = 0, binding = 2) uniform samplerBuffer d_encoded; // R32G32_SFLOAT
layout(std430, set = 0, binding = 3) writeonly buffer DPos { float d_pos[]; };
layout(std430, set = 0, binding = 4) readonly buffer Footprint { float footprint[]; };

layout(push_constant) uniform Push {
    uint base;
    uint n;
    uint zero;
} pc;

#define AXIS_W(k, c, a) ((c) != 0 ? f##k.a : w##k.a)
#define AXIS_SIGN(c) ((c) != 0 ? 1.0 : -1.0)
#define POSITION_CORNER(k, cx, cy, cz) { \
    vec2 t = texelFetch(table, int(CORNER_ENTRY(k, cx, cy, cz))).xy; \
    float dot_c = d.x * t.x + d.y * t.y; \
    float wx = AXIS_W(k, cx, x), wy = AXIS_W(k, cy, y), wz = AXIS_W(k, cz, z); \
    grad += dot_c * vec3(AXIS_SIGN(cx) * (wy * wz), AXIS_SIGN(cy) * (wx * wz), AXIS_SIGN(cz) * (wx * wy)); }
#define POSITION_LEVEL(k) { \
    LEVEL_CELL(k) \
    vec2 d = texelFetch(d_encoded, int(ENCODED_ROW(i, k))).xy; \
    vec3 grad = vec3(0.0); \
    FOR_CORNERS(POSITION_CORNER, k) \
    acc += SCALE_##k * (grad * LEVEL_WEIGHT(k)); }

void main() {
    uint i = min(pc.base + gl_GlobalInvocationID.x, pc.n - 1);
    vec3 p = vec3(texelFetch(positions, int(3 * i)).x, texelFetch(positions, int(3 * i + 1)).x,
                  texelFetch(positions, int(3 * i + 2)).x);
    vec3 acc = vec3(0.0);
    float footprint_sigma = 0.0;
    if (FOOTPRINT) {
        footprint_sigma = footprint[i];
    }
    FOR_LEVELS(POSITION_LEVEL)
    acc = opaque_store_value(acc, pc.zero);
    d_pos[3 * i] = acc.x;
    d_pos[3 * i + 1] = acc.y;
    d_pos[3 * i + 2] = acc.z;
}
