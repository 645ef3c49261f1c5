#version 460
// hash_encode_bwd_pos: hash encoding, backward to the positions.
// Bindings: 0 levels [L] Level, 1 positions [n, 3] f32, 2 table [entries, F] f32,
//           3 d_encoded [n, L * F] f32, 4 d_pos [n, 3] f32 (written, not accumulated),
//           5 footprint [n] f32 (sigma in the grid's units; read only with FOOTPRINT).
// Mapping: one invocation per sample (sample = pc.base + gl_GlobalInvocationID.x),
// looping over the levels, so no atomics are needed. Per level and corner:
// dot = sum_f d_encoded[i, l*F + f] * table[entry, f]; grad += dot * d weight / d frac;
// then d_pos += scale_l * grad (d frac / d p = scale_l), times the level's
// footprint_weight with FOOTPRINT (the weight does not depend on p).
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_position.
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
// Features per level F: 1, 2, 4 or 8.
layout(constant_id = 3) const uint N_FEATURES = 2;
// Whether each level is weighted by the sample's footprint (off: the plain grid).
layout(constant_id = 8) const bool FOOTPRINT = false;

#include "hash_grid.glsl"

layout(std430, set = 0, binding = 0) readonly buffer Levels { Level levels[]; };
layout(std430, set = 0, binding = 1) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 2) readonly buffer Table { float table[]; };
layout(std430, set = 0, binding = 3) readonly buffer DEncoded { float d_encoded[]; };
layout(std430, set = 0, binding = 4) writeonly buffer DPos { float d_pos[]; };
layout(std430, set = 0, binding = 5) readonly buffer Footprint { float footprint[]; };

layout(push_constant) uniform Push {
    uint base;     // first sample of this dispatch
    uint n;        // samples in total
    uint n_levels; // L
} pc;

void main() {
    uint i = pc.base + gl_GlobalInvocationID.x;
    if (i >= pc.n) {
        return;
    }
    vec3 p = vec3(positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]);
    vec3 acc = vec3(0.0);
    float sigma = 0.0;
    if (FOOTPRINT) {
        sigma = footprint[i];
    }
    for (uint l = 0; l < pc.n_levels; ++l) {
        Level lv = levels[l];
        bool dense = level_is_dense(lv);
        uvec3 grid;
        vec3 frac;
        pos_fract(p, lv.scale, grid, frac);
        uint in_base = (i * pc.n_levels + l) * N_FEATURES;
        vec3 grad = vec3(0.0);
        for (uint c = 0; c < 8; ++c) {
            uvec3 g;
            float weight;
            vec3 dweight;
            corner(grid, frac, c, g, weight, dweight);
            uint row = grid_entry(lv, dense, g) * N_FEATURES;
            float dot_c = 0.0;
            for (uint f = 0; f < N_FEATURES; ++f) {
                dot_c += d_encoded[in_base + f] * table[row + f];
            }
            grad += dot_c * dweight;
        }
        if (FOOTPRINT) {
            grad *= footprint_weight(sigma, lv.scale);
        }
        acc += lv.scale * grad;
    }
    d_pos[3 * i] = acc.x;
    d_pos[3 * i + 1] = acc.y;
    d_pos[3 * i + 2] = acc.z;
}
