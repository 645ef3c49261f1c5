#version 460
// occupancy_bitfield: the occupancy bits of a density grid.
// Bindings: 0 grid [cells] f32, 1 mean [2] f32 (reduce_sum's (sum, mean) of
//             cascade 0's cells), 2 bitfield [cells / 32] u32.
// Push: n (invocations), phase, level, res, threshold (the user's).
// Phase 0, one invocation per word (bitfield written; instant-ngp's
//   grid_to_bitfield): thr = min(threshold, mean[1]); bit j of word w is
//   grid[32 w + j] > thr.
// Phase 1, one dispatch per level = 1 .. C-1 in order, one invocation per cell
//   of level's central (res/2)^3 region, the part cascade level-1 covers
//   (instant-ngp's bitfield_max_pool): the cell's bit |= the OR of the 2^3
//   cells of cascade level-1 inside it (atomicOr: several cells share a word;
//   OR is order-independent).
// Oracle: src/oracle/occupancy.rs (threshold, bitfield, max_pool).
#include "occupancy.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Grid { float grid[]; };
layout(std430, set = 0, binding = 1) readonly buffer Mean { float mean[]; };
layout(std430, set = 0, binding = 2) buffer Bitfield { uint bitfield[]; };

layout(push_constant) uniform Push {
    uint n;
    uint phase;
    uint level;
    uint res;
    float threshold;
} pc;

bool bit(uint cell) {
    return ((bitfield[cell >> 5u] >> (cell & 31u)) & 1u) != 0u;
}

void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= pc.n) {
        return;
    }
    if (pc.phase == 0u) {
        float thr = min(pc.threshold, mean[1]);
        uint bits = 0u;
        for (uint j = 0u; j < 32u; ++j) {
            bits |= uint(grid[32u * i + j] > thr) << j;
        }
        bitfield[i] = bits;
        return;
    }
    uint r = pc.res;
    uint h = r / 2u;
    uvec3 q = uvec3(i % h, (i / h) % h, i / (h * h));
    uint fine_base = (pc.level - 1u) * r * r * r;
    bool any = false;
    for (uint k = 0u; k < 8u; ++k) {
        uvec3 f = 2u * q + uvec3(k & 1u, (k >> 1u) & 1u, k >> 2u);
        any = any || bit(fine_base + f.x + r * (f.y + r * f.z));
    }
    if (any) {
        uvec3 c = q + r / 4u;
        uint cell = pc.level * r * r * r + c.x + r * (c.y + r * c.z);
        atomicOr(bitfield[cell >> 5u], 1u << (cell & 31u));
    }
}
