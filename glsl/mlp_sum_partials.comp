#version 460
// mlp_sum_partials: adds the per-workgroup partial weight gradients of one
// mlp_backward_partials dispatch into d_weights, in a fixed order (deterministic).
// Bindings: 0 partials [n_groups, n_params] f32, 1 d_weights [n_params] f32
//           (accumulated: d_weights[k] += sum over g in order of partials[g, k]).
// Mapping: one invocation per weight (grid-stride), looping over the groups.
// Oracle: the sum over samples in mlp_backward, src/oracle/mlp.rs.
#extension GL_EXT_control_flow_attributes : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 1) buffer DWeights { float dw[]; };

// Mirrors SumPartialsPush in src/kernels/mlp.rs.
layout(push_constant) uniform Push {
    uint n_params;
    uint n_groups;
} pc;

void main() {
    uint stride = gl_NumWorkGroups.x * gl_WorkGroupSize.x;
    [[dont_unroll]] for (uint k = gl_GlobalInvocationID.x; k < pc.n_params; k += stride) {
        float sum = 0.0;
        [[dont_unroll]] for (uint g = 0u; g < pc.n_groups; ++g) {
            sum += partials[g * pc.n_params + k];
        }
        dw[k] += sum;
    }
}
