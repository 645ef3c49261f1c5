#version 460
// dense_delta: a dense layer's pre-activation gradient, delta = dy * act'(z),
// elementwise over [n, out] (one invocation per element).
// Bindings: 0 dy (read), 1 y = act(z) (read), 2 z (read; sine only, else any
//           buffer), 3 delta (written); all [count] f32.
// Push: count, w0 (the sine's frequency). Spec: 3 ACTIVATION (0 identity,
// 1 ReLU, 2 sine, 3 sigmoid; DenseActivation::code).
// Oracle: src/oracle/dense.rs (DenseActivation::derivative, dense_backward).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint ACTIVATION = 1u;

layout(std430, set = 0, binding = 0) readonly buffer Dy { float dy[]; };
layout(std430, set = 0, binding = 1) readonly buffer Y { float y[]; };
layout(std430, set = 0, binding = 2) readonly buffer Z { float z[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Delta { float delta[]; };

layout(push_constant) uniform Push {
    uint count;
    float w0;
} pc;

void main() {
    // A 2-D grid of workgroups when one row of them would exceed the device's limit.
    uint k = (gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x) * gl_WorkGroupSize.x
        + gl_LocalInvocationID.x;
    if (k >= pc.count) {
        return;
    }
    float g = dy[k];
    if (ACTIVATION == 1u) {
        g = y[k] > 0.0 ? g : 0.0;
    } else if (ACTIVATION == 2u) {
        g *= pc.w0 * cos(pc.w0 * z[k]);
    } else if (ACTIVATION == 3u) {
        float v = y[k];
        g *= v * (1.0 - v);
    }
    delta[k] = g;
}
