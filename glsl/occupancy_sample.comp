#version 460
// occupancy_sample: the cells a density-grid update evaluates, and where.
// Bindings: 0 positions [n, 3] f32 (written; normalised to the march domain,
//             the outermost cascade, in [0, 1]^3),
//           1 indices [n] u32 (written; linear cell indices).
// Push: n; random = 0: cells first + i; random = 1: cell hash3(select_seed,
//   i, 0) % cells (repeats possible); jitter = 0: cell centres; 1: the point
//   (xyz + j) / res of the cell's cascade, j_k = unit_float(hash3(jitter_seed,
//   i, 1 + k)); res, cascades: the grid.
// Mapping: one invocation per item, grid-stride loop (n may exceed one
// dispatch's invocations).
// Oracle: src/oracle/occupancy.rs (sample_cells).
#include "occupancy.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) writeonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Indices { uint indices[]; };

layout(push_constant) uniform Push {
    uint n;
    uint first;
    uint random;
    uint select_seed;
    uint jitter;
    uint jitter_seed;
    uint res;
    uint cascades;
} pc;

void main() {
    uint cells = pc.cascades * pc.res * pc.res * pc.res;
    float inv_res = 1.0 / float(pc.res);
    uint stride = gl_NumWorkGroups.x * gl_WorkGroupSize.x;
    for (uint i = gl_GlobalInvocationID.x; i < pc.n; i += stride) {
        uint index = pc.random != 0u ? hash3(pc.select_seed, i, 0u) % cells : pc.first + i;
        uint c = index / (pc.res * pc.res * pc.res);
        uvec3 xyz = cell_xyz(index, pc.res);
        float scale = pow2(int(c) - int(pc.cascades - 1u));
        for (uint k = 0u; k < 3u; ++k) {
            float j = pc.jitter != 0u ? unit_float(hash3(pc.jitter_seed, i, 1u + k)) : 0.5;
            precise float in_cascade = (float(xyz[k]) + j) * inv_res;
            precise float v = (in_cascade - 0.5) * scale + 0.5;
            positions[3u * i + k] = v;
        }
        indices[i] = index;
    }
}
