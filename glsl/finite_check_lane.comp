#version 460
// finite_check_lane: finite_check over whole workgroups of 4-value quads, for
// CPU drivers such as lavapipe (see ../shared/LAVAPIPE.md): the values are
// read as 4-component texels (one plain vector load per lane, where a
// storage-buffer load is a loop over the lanes with a bounds check each) and
// the test has no branch; the host dispatches only whole workgroups of quads
// below n / 4 and runs finite_check.comp on the rest.
// Bindings: 0 values as an R32G32B32A32_UINT uniform texel buffer (read; the
// float bits), 1 flag [1] u32 (read-write, atomicOr).
// Mapping: quad q = pc.first + gl_GlobalInvocationID.x (pc.first counts quads);
// a subgroup with a non-finite value ORs `bit` into the flag once.
// Oracle: src/oracle/finite_check.rs
#extension GL_KHR_shader_subgroup_vote : require
#extension GL_KHR_shader_subgroup_basic : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0) uniform usamplerBuffer values;
layout(std430, set = 0, binding = 1) buffer Flag { uint flag[]; };

// finite_check.comp's push block (`first` counts quads here, `n` is unused).
layout(push_constant) uniform Push {
    uint n;
    uint first;
    uint bit;
} pc;

void main() {
    uvec4 e = texelFetch(values, int(pc.first + gl_GlobalInvocationID.x)) & 0x7f800000u;
    bool bad = any(equal(e, uvec4(0x7f800000u)));
    if (subgroupAny(bad) && subgroupElect()) {
        atomicOr(flag[0], pc.bit);
    }
}
