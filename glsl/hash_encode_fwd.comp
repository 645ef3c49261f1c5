#version 460
// hash_encode_fwd: multiresolution hash encoding (Instant-NGP), forward.
// Bindings: 0 levels [L] Level {offset, size, res, scale} (glsl/common/hash_grid.glsl),
//           1 positions [n, 3] f32 in [0, 1], 2 table [entries, F] f32,
//           3 encoded [n, L * F] f32 (written), in rows or, with
//           ENCODED_QUADS, in quads (glsl/common/batch_layout.glsl),
//           4 footprint [n] f32: each sample's sigma in the grid's units,
//           read only with FOOTPRINT (else any buffer may be bound).
// Mapping: one invocation per (sample, level): sample = pc.base + gl_GlobalInvocationID.x,
// level = gl_GlobalInvocationID.y (the host dispatches L workgroups along y and
// chunks samples along x by maxComputeWorkGroupCount). Each invocation gathers
// the 8 corners of its cell and writes its F outputs.
// encoded[i, l*F + f] = sum over corners of weight * table[entry, f], times
// footprint_weight(footprint[i], scale_l) with FOOTPRINT (Zip-NeRF's level
// weighting, glsl/common/hash_grid.glsl).
// Oracle: src/oracle/hash_encode.rs, hash_encode_forward.
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
// Features per level F: 1, 2, 4 or 8.
layout(constant_id = 3) const uint N_FEATURES = 2;
// Output layout: BatchLayout::Quads if true, else Rows.
layout(constant_id = 7) const bool ENCODED_QUADS = false;
// Whether each level is weighted by the sample's footprint (off: the plain grid).
layout(constant_id = 8) const bool FOOTPRINT = false;

#include "batch_layout.glsl"
#include "hash_grid.glsl"

layout(std430, set = 0, binding = 0) readonly buffer Levels { Level levels[]; };
layout(std430, set = 0, binding = 1) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 2) readonly buffer Table { float table[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Encoded { float encoded[]; };
layout(std430, set = 0, binding = 4) readonly buffer Footprint { float footprint[]; };

layout(push_constant) uniform Push {
    uint base;     // first sample of this dispatch
    uint n;        // samples in total
    uint n_levels; // L
} pc;

void main() {
    uint i = pc.base + gl_GlobalInvocationID.x;
    uint l = gl_GlobalInvocationID.y;
    if (i >= pc.n || l >= pc.n_levels) {
        return;
    }
    Level lv = levels[l];
    bool dense = level_is_dense(lv);
    vec3 p = vec3(positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]);
    uvec3 grid;
    vec3 frac;
    pos_fract(p, lv.scale, grid, frac);

    float acc[N_FEATURES];
    for (uint f = 0; f < N_FEATURES; ++f) {
        acc[f] = 0.0;
    }
    for (uint c = 0; c < 8; ++c) {
        uvec3 g;
        float weight;
        vec3 dweight;
        corner(grid, frac, c, g, weight, dweight);
        uint row = grid_entry(lv, dense, g) * N_FEATURES;
        for (uint f = 0; f < N_FEATURES; ++f) {
            acc[f] += weight * table[row + f];
        }
    }
    if (FOOTPRINT) {
        float w = footprint_weight(footprint[i], lv.scale);
        for (uint f = 0; f < N_FEATURES; ++f) {
            acc[f] *= w;
        }
    }
    uint width = pc.n_levels * N_FEATURES;
    for (uint f = 0; f < N_FEATURES; ++f) {
        encoded[batch_index(ENCODED_QUADS, i, l * N_FEATURES + f, pc.n, width)] = acc[f];
    }
}
