// hash_encode_bwd_table.glsl: body of the hash encoding's backward pass to the
// table, shared by glsl/hash_encode_bwd_atomic.comp (float atomics) and
// glsl/hash_encode_bwd_cas.comp (compare-and-swap on the float's bits). The
// including file defines D_TABLE_TYPE (float or uint) and
// ACCUMULATE(index, value), which adds value to d_table[index] atomically.
// Bindings: 0 levels [L] Level, 1 positions [n, 3] f32, 2 d_encoded [n, L * F] f32,
//           3 d_table [entries, F] (f32, or its bits as u32), accumulated (+=),
//           4 footprint [n] f32 (sigma in the grid's units; read only with FOOTPRINT).
// Mapping: one invocation per (sample, level), as in hash_encode_fwd.comp:
// sample = pc.base + gl_GlobalInvocationID.x, level = gl_GlobalInvocationID.y.
// d_table[entry, f] += weight * d_encoded[i, l*F + f] for each of the 8 corners,
// d_encoded times the level's footprint_weight with FOOTPRINT (no gradient
// flows to the footprint).
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
// Features per level F: 1, 2, 4 or 8.
layout(constant_id = 3) const uint N_FEATURES = 2;
// Whether each level is weighted by the sample's footprint (off: the plain grid).
layout(constant_id = 8) const bool FOOTPRINT = false;

#include "hash_grid.glsl"

layout(std430, set = 0, binding = 0) readonly buffer Levels { Level levels[]; };
layout(std430, set = 0, binding = 1) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 2) readonly buffer DEncoded { float d_encoded[]; };
layout(std430, set = 0, binding = 3) buffer DTable { D_TABLE_TYPE d_table[]; };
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

    uint in_base = (i * pc.n_levels + l) * N_FEATURES;
    float d_out[N_FEATURES];
    for (uint f = 0; f < N_FEATURES; ++f) {
        d_out[f] = d_encoded[in_base + f];
    }
    if (FOOTPRINT) {
        float w = footprint_weight(footprint[i], lv.scale);
        for (uint f = 0; f < N_FEATURES; ++f) {
            d_out[f] *= w;
        }
    }
    for (uint c = 0; c < 8; ++c) {
        uvec3 g;
        float weight;
        vec3 dweight;
        corner(grid, frac, c, g, weight, dweight);
        uint row = grid_entry(lv, dense, g) * N_FEATURES;
        for (uint f = 0; f < N_FEATURES; ++f) {
            ACCUMULATE(row + f, weight * d_out[f]);
        }
    }
}
