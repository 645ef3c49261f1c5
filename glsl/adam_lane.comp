#version 460
// adam_lane: one Adam step over whole workgroups of 4-parameter quads, in
// place, for CPU drivers such as lavapipe (see ../shared/LAVAPIPE.md): the
// inputs are read as 4-float texels (on lavapipe one plain vector load per
// lane, where a storage-buffer load is a loop over the lanes with a bounds
// check each), each output is one vec4 store per lane passed through the
// opaque shuffle, and there is no branch: the host dispatches only whole
// workgroups of quads below n / 4 and runs adam.comp on the rest.
// Bindings: 0-3 params, grads, m, v as R32G32B32A32_SFLOAT uniform texel
// buffers (read), 4-6 params, m, v as storage buffers (written). Each quad
// is read and written by its own invocation only.
// Spec: 3 SPARSE (as adam.comp: a parameter whose gradient is exactly zero
// keeps value and moments; here by selects).
// Mapping: quad q = pc.first + gl_GlobalInvocationID.x (pc.first counts quads).
// Oracle: src/oracle/adam.rs
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0) uniform samplerBuffer params_in;
layout(set = 0, binding = 1) uniform samplerBuffer grads_in;
layout(set = 0, binding = 2) uniform samplerBuffer m_in;
layout(set = 0, binding = 3) uniform samplerBuffer v_in;
layout(std430, set = 0, binding = 4) writeonly buffer Params { vec4 params[]; };
layout(std430, set = 0, binding = 5) writeonly buffer FirstMoment { vec4 m[]; };
layout(std430, set = 0, binding = 6) writeonly buffer SecondMoment { vec4 v[]; };

// adam.comp's push block (`first` counts quads here, `n` is unused); `zero`
// (0 at run time) is the opaque shuffle's index offset.
layout(push_constant) uniform Push {
    uint n;
    uint first;
    uint zero;
    float lr;
    float beta1;
    float beta2;
    float epsilon;
    float l2;
    float bias1;
    float bias2;
    float grad_scale;
} pc;

layout(constant_id = 3) const bool SPARSE = false;

#include "adam_step.glsl"
#include "opaque.glsl"

void main() {
    int q = int(pc.first + gl_GlobalInvocationID.x);
    vec4 raw = texelFetch(grads_in, q);
    vec4 p0 = texelFetch(params_in, q);
    vec4 m0 = texelFetch(m_in, q);
    vec4 v0 = texelFetch(v_in, q);
    vec4 p = p0, mi = m0, vi = v0;
    adam_step(raw, p, mi, vi);
    if (SPARSE) {
        bvec4 keep = equal(raw, vec4(0.0));
        p = mix(p, p0, keep);
        mi = mix(mi, m0, keep);
        vi = mix(vi, v0, keep);
    }
    m[q] = opaque_store_value(mi, pc.zero);
    v[q] = opaque_store_value(vi, pc.zero);
    params[q] = opaque_store_value(p, pc.zero);
}
