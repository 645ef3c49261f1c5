#version 460
// mlp_forward: fused MLP forward pass for training, saving the context.
// Bindings: 0 input [n, n_in] f32, 1 weights [n_params] f32,
//           2 output [n, n_out] f32 (after the output activation),
//           3 activations [n_hidden, n, H] f32 (after each hidden ReLU).
// Mapping: one invocation per sample (grid-stride), hidden state in private
// arrays, loops over layers (see common/mlp_forward_body.glsl).
// Oracle: mlp_forward in src/oracle/mlp.rs.
#define MLP_SAVE_ACTIVATIONS 1
#include "mlp_forward_body.glsl"
