#version 460
// mlp_inference: fused MLP forward pass without saving activations.
// Bindings: 0 input [n, n_in] f32, 1 weights [n_params] f32,
//           2 output [n, n_out] f32 (after the output activation).
// Mapping: one invocation per sample (grid-stride), hidden state in private
// arrays, loops over layers (see common/mlp_forward_body.glsl).
// Oracle: mlp_forward in src/oracle/mlp.rs (its output).
#define MLP_SAVE_ACTIVATIONS 0
#include "mlp_forward_body.glsl"
