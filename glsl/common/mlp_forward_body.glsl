// mlp_forward_body.glsl: the fused MLP forward pass, included by
// glsl/mlp_forward.comp (MLP_SAVE_ACTIVATIONS 1) and glsl/mlp_inference.comp (0).
// Mapping: one invocation per sample s = (first_tile + workgroup) * WG + local
// id; the hidden state lives in two private arrays; loops over layers, outputs
// and inputs (8 inputs per iteration), weights read from a storage buffer.
// Oracle: mlp_forward in src/oracle/mlp.rs.
#include "mlp_common.glsl"

layout(std430, set = 0, binding = 0) readonly buffer Input { float x[]; };
layout(std430, set = 0, binding = 1) readonly buffer Weights { float w[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Output { float y[]; };
#if MLP_SAVE_ACTIVATIONS
layout(std430, set = 0, binding = 3) writeonly buffer Activations { float act[]; };
#endif

void main() {
    uint s = (pc.first_tile + gl_WorkGroupID.x) * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (s >= pc.n) {
        return;
    }
    float a[ARRAY_W];  // the current layer's input
    float b[ARRAY_W];  // its output
    [[dont_unroll]] for (uint i = 0u; i < pc.n_in; ++i) {
        a[i] = x[s * pc.n_in + i];
    }
    uint cols = pc.n_in;
    uint off = 0u;
    [[dont_unroll]] for (uint l = 0u; l < pc.n_hidden; ++l) {
        [[dont_unroll]] for (uint o = 0u; o < H; ++o) {
            float acc = 0.0;
            MLP_DOT_ROW(acc, off + o * cols, a, cols)
            b[o] = max(acc, 0.0);
        }
        // H is a multiple of 8.
        [[dont_unroll]] for (uint o = 0u; o < H; o += 8u) {
            [[unroll]] for (uint k = 0u; k < 8u; ++k) {
                a[o + k] = b[o + k];
#if MLP_SAVE_ACTIVATIONS
                act[(l * pc.n + s) * H + o + k] = b[o + k];
#endif
            }
        }
        off += H * cols;
        cols = H;
    }
    [[dont_unroll]] for (uint j = 0u; j < pc.n_out; ++j) {
        float acc = 0.0;
        MLP_DOT_ROW(acc, off + j * H, a, H)
        y[s * pc.n_out + j] = output_activation(acc);
    }
}
