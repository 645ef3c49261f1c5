#version 460
// reduce_sum: one pass of a deterministic sum reduction.
// Bindings: 0 input [n] f32, 1 output [ceil(n / (wg * ITEMS))] f32, or [2] (sum, mean) on the last pass.
// Mapping: each invocation adds ITEMS strided inputs; the workgroup reduces with
// subgroupAdd, then the first subgroup adds the per-subgroup partials from shared
// memory; invocation 0 writes one partial per workgroup. The host runs passes
// until one workgroup remains.
// Oracle: src/oracle/reduce.rs
#extension GL_KHR_shader_subgroup_arithmetic : require
#extension GL_KHR_shader_subgroup_basic : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint ITEMS = 4;
// Upper bound on subgroups per workgroup (local size / smallest subgroup size).
layout(constant_id = 4) const uint MAX_SUBGROUPS = 128;

layout(std430, set = 0, binding = 0) readonly buffer Input { float x[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Output { float y[]; };

layout(push_constant) uniform Push {
    uint n;
    // 1 on the last pass: write (sum, sum * mean_scale) instead of a partial.
    uint last;
    float mean_scale;
} pc;

shared float partials[MAX_SUBGROUPS];

void main() {
    uint wg = gl_WorkGroupSize.x;
    uint base = gl_WorkGroupID.x * wg * ITEMS + gl_LocalInvocationID.x;
    float acc = 0.0;
    for (uint k = 0; k < ITEMS; ++k) {
        uint i = base + k * wg;
        acc += i < pc.n ? x[i] : 0.0;
    }
    float s = subgroupAdd(acc);
    if (subgroupElect()) {
        partials[gl_SubgroupID] = s;
    }
    barrier();
    if (gl_SubgroupID == 0) {
        float t = 0.0;
        for (uint j = gl_SubgroupInvocationID; j < gl_NumSubgroups; j += gl_SubgroupSize) {
            t += partials[j];
        }
        t = subgroupAdd(t);
        if (subgroupElect()) {
            if (pc.last != 0) {
                y[0] = t;
                y[1] = t * pc.mean_scale;
            } else {
                y[gl_WorkGroupID.x] = t;
            }
        }
    }
}
