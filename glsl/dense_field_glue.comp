#version 460
// dense_field_glue: the glue between a dense field's trunk and its colour
// network (NeRF: the trunk's linear output layer gives the raw density and a
// feature vector). Per sample s:
//   sigma[s] = act(trunk[s, 0]),  color_in[s] = [trunk[s, 1..1+F] | dir[s, 0..D]].
// Bindings: 0 trunk [n, 1+F] (read), 1 dir [n, D] (read), 2 sigma [n]
//           (written), 3 color_in [n, F+D] (written).
// Push: n, F, D, activation (glsl/common/sigma_activation.glsl).
// Mapping: one invocation per element of color_in; column 0's also writes sigma.
// Oracle: src/oracle/dense_field_glue.rs (dense_field_glue_forward).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Trunk { float trunk[]; };
layout(std430, set = 0, binding = 1) readonly buffer Dir { float dir_enc[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Sigma { float sigma[]; };
layout(std430, set = 0, binding = 3) writeonly buffer ColorIn { float color_in[]; };

#include "sigma_activation.glsl"

layout(push_constant) uniform Push {
    uint n;
    uint n_feature;
    uint n_dir;
    uint activation;
} pc;

void main() {
    uint w = pc.n_feature + pc.n_dir;
    // A 2-D grid of workgroups when one row of them would exceed the device's limit.
    uint k = (gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x) * gl_WorkGroupSize.x
        + gl_LocalInvocationID.x;
    if (k >= pc.n * w) {
        return;
    }
    uint s = k / w;
    uint c = k - s * w;
    uint t = s * (1u + pc.n_feature);
    if (c < pc.n_feature) {
        color_in[k] = trunk[t + 1u + c];
    } else {
        color_in[k] = dir_enc[s * pc.n_dir + (c - pc.n_feature)];
    }
    if (c == 0u) {
        sigma[s] = sigma_activation(pc.activation, trunk[t]);
    }
}
