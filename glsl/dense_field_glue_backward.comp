#version 460
// dense_field_glue_backward: gradient of dense_field_glue with respect to the
// trunk's output (the direction encoding has no parameters):
//   d_trunk[s, 0] = d_sigma[s] act'(trunk[s, 0]),  d_trunk[s, 1 + c] = d_color_in[s, c].
// Bindings: 0 trunk [n, 1+F] (read), 1 d_sigma [n] (read), 2 d_color_in
//           [n, F+D] (read), 3 d_trunk [n, 1+F] (written).
// Push: as dense_field_glue.comp. One invocation per element of d_trunk.
// Oracle: src/oracle/dense_field_glue.rs (dense_field_glue_backward).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Trunk { float trunk[]; };
layout(std430, set = 0, binding = 1) readonly buffer DSigma { float d_sigma[]; };
layout(std430, set = 0, binding = 2) readonly buffer DColorIn { float d_color_in[]; };
layout(std430, set = 0, binding = 3) writeonly buffer DTrunk { float d_trunk[]; };

#include "sigma_activation.glsl"

layout(push_constant) uniform Push {
    uint n;
    uint n_feature;
    uint n_dir;
    uint activation;
} pc;

void main() {
    uint w = 1u + pc.n_feature;
    // A 2-D grid of workgroups when one row of them would exceed the device's limit.
    uint k = (gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x) * gl_WorkGroupSize.x
        + gl_LocalInvocationID.x;
    if (k >= pc.n * w) {
        return;
    }
    uint s = k / w;
    uint c = k - s * w;
    if (c == 0u) {
        d_trunk[k] = d_sigma[s] * sigma_activation_derivative(pc.activation, trunk[k]);
    } else {
        d_trunk[k] = d_color_in[s * (pc.n_feature + pc.n_dir) + (c - 1u)];
    }
}
