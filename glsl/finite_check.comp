#version 460
// finite_check: sets a bit of a flag word when any value of a float buffer is
// infinite or NaN (the training step's guard: a step whose gradients are not
// all finite is not applied).
// Bindings: 0 values [n] f32 (read), 1 flag [1] u32 (read-write, atomicOr).
// Mapping: each invocation tests ITEMS values, strided by the workgroup size,
// from `first + gl_WorkGroupID.x * wg * ITEMS`; a subgroup with a non-finite
// value ORs `bit` into the flag once (no atomics on the common, finite path).
// The test is on the bits (exponent all ones), not isnan/isinf, so that no
// compiler's fast-math assumption can fold it away.
// Oracle: src/oracle/finite_check.rs
#extension GL_KHR_shader_subgroup_vote : require
#extension GL_KHR_shader_subgroup_basic : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint ITEMS = 4;

layout(std430, set = 0, binding = 0) readonly buffer Values { uint x[]; };
layout(std430, set = 0, binding = 1) buffer Flag { uint flag[]; };

layout(push_constant) uniform Push {
    uint n;     // values in the buffer
    uint first; // first value of this dispatch
    uint bit;   // the bit to set
} pc;

void main() {
    uint wg = gl_WorkGroupSize.x;
    uint base = pc.first + gl_WorkGroupID.x * wg * ITEMS + gl_LocalInvocationID.x;
    bool bad = false;
    for (uint k = 0; k < ITEMS; ++k) {
        uint i = base + k * wg;
        uint v = i < pc.n ? x[i] : 0u;
        bad = bad || (v & 0x7f800000u) == 0x7f800000u;
    }
    if (subgroupAny(bad) && subgroupElect()) {
        atomicOr(flag[0], pc.bit);
    }
}
