#version 460
// adam: one Adam step over a flat parameter buffer, in place.
// Bindings: 0 params [n] f32 (read-write), 1 grads [n] f32, 2 m [n] f32 (rw), 3 v [n] f32 (rw).
// Spec: 3 SPARSE (true: a parameter whose gradient is exactly zero is left
//   alone, value, m and v, no L2, as tiny-cuda-nn's Adam treats its
//   non-matrix parameters, the hash table: an entry no sample touched this
//   step is not moved by stale momentum or by the L2 term alone).
// Mapping: one invocation per parameter, from parameter `first` (the GPU
// mapping, and the tail of adam_lane.comp's on CPU drivers).
// Oracle: src/oracle/adam.rs
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) buffer Params { float params[]; };
layout(std430, set = 0, binding = 1) readonly buffer Grads { float grads[]; };
layout(std430, set = 0, binding = 2) buffer FirstMoment { float m[]; };
layout(std430, set = 0, binding = 3) buffer SecondMoment { float v[]; };

layout(push_constant) uniform Push {
    uint n;     // parameters in total
    uint first; // first parameter of this dispatch
    uint zero;  // 0 (adam_lane.comp's shuffle offset; unused here)
    float lr;
    float beta1;
    float beta2;
    float epsilon;
    float l2;
    // 1 - beta1^t and 1 - beta2^t, computed on the host in f64.
    float bias1;
    float bias2;
    // Gradients are multiplied by this first (e.g. 1 / loss scale).
    float grad_scale;
} pc;

layout(constant_id = 3) const bool SPARSE = false;

#extension GL_GOOGLE_include_directive : require
#include "adam_step.glsl"

void main() {
    uint i = pc.first + gl_GlobalInvocationID.x;
    if (i >= pc.n) {
        return;
    }
    float raw = grads[i];
    if (SPARSE && raw == 0.0) {
        return;
    }
    float p = params[i];
    float mi = m[i];
    float vi = v[i];
    adam_step(raw, p, mi, vi);
    m[i] = mi;
    v[i] = vi;
    params[i] = p;
}
