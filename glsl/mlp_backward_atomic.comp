#version 460
// mlp_backward_atomic: fused MLP backward pass, weight gradients accumulated
// across workgroups with float atomics (needs shaderBufferFloat32AtomicAdd).
// Bindings: 0 input [n, n_in] f32, 1 weights [n_params] f32,
//           2 activations [n_hidden, n, H] f32 (from mlp_forward),
//           3 output [n, n_out] f32 (from mlp_forward), 4 d_output [n, n_out] f32,
//           5 d_input [n, n_in] f32 (overwritten),
//           6 d_weights [n_params] f32 (accumulated with atomicAdd).
// Mapping: one invocation per sample; subgroupAdd, then shared memory across
// subgroups, then one atomicAdd per weight per workgroup tile
// (see common/mlp_backward_body.glsl).
// Oracle: mlp_backward in src/oracle/mlp.rs.
#define MLP_FLOAT_ATOMICS 1
#include "mlp_backward_body.glsl"
