#version 460
// mlp_backward_partials: fused MLP backward pass without float atomics: each
// workgroup writes its partial weight gradient to its own row of a scratch
// buffer; glsl/mlp_sum_partials.comp adds the rows into d_weights (deterministic).
// Bindings: 0 input [n, n_in] f32, 1 weights [n_params] f32,
//           2 activations [n_hidden, n, H] f32 (from mlp_forward),
//           3 output [n, n_out] f32 (from mlp_forward), 4 d_output [n, n_out] f32,
//           5 d_input [n, n_in] f32 (overwritten),
//           6 partials [n_groups, n_params] f32 (row g: workgroup g's sum).
// Mapping: one invocation per sample; subgroupAdd, then shared memory across
// subgroups, then one write per weight per workgroup tile
// (see common/mlp_backward_body.glsl).
// Oracle: mlp_backward in src/oracle/mlp.rs.
#define MLP_FLOAT_ATOMICS 0
#include "mlp_backward_body.glsl"
