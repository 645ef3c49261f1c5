#version 460
// occupancy_update: one density-grid update, in two phases (two dispatches).
// Bindings: 0 indices [n] u32 (cells evaluated), 1 densities [n] f32 (the
//             network's activated densities there),
//           2 splat [cells] u32 (f32 bits; zeroed by the host before phase 0),
//           3 grid [cells] f32 (read-write in phase 1).
// Push: n, phase, res, cascades, decay, dt_min.
// Phase 0 (splat, per item): v = max(sigma, 0) * (dt_min 2^c) (the optical
//   thickness of one minimum step of the cell's cascade c; NaN counts as 0),
//   atomicMax on the bits (non-negative floats order as their bits), so
//   repeated cells keep their maximum whatever the order.
// Phase 1 (EMA, per cell): grid = max(grid * decay, splat).
// Mapping: one invocation per item or cell, grid-stride loop.
// Oracle: src/oracle/occupancy.rs (update).
#include "occupancy.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Indices { uint indices[]; };
layout(std430, set = 0, binding = 1) readonly buffer Densities { float densities[]; };
layout(std430, set = 0, binding = 2) buffer Splat { uint splat[]; };
layout(std430, set = 0, binding = 3) buffer Grid { float grid[]; };

layout(push_constant) uniform Push {
    uint n;
    uint phase;
    uint res;
    uint cascades;
    float decay;
    float dt_min;
} pc;

void main() {
    uint stride = gl_NumWorkGroups.x * gl_WorkGroupSize.x;
    if (pc.phase == 0u) {
        uint per_cascade = pc.res * pc.res * pc.res;
        for (uint i = gl_GlobalInvocationID.x; i < pc.n; i += stride) {
            uint index = indices[i];
            uint c = index / per_cascade;
            float sigma = densities[i];
            float s = sigma > 0.0 ? sigma : 0.0;
            precise float v = s * (pc.dt_min * pow2(int(c)));
            atomicMax(splat[index], floatBitsToUint(v));
        }
    } else {
        for (uint i = gl_GlobalInvocationID.x; i < pc.n; i += stride) {
            precise float decayed = grid[i] * pc.decay;
            grid[i] = max(decayed, uintBitsToFloat(splat[i]));
        }
    }
}
