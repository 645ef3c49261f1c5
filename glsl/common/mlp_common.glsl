// mlp_common.glsl: what every fused-MLP kernel shares (glsl/mlp_*.comp).
// Network: tiny-cuda-nn's FullyFusedMLP without biases; ReLU after each hidden
// layer. Weights: one flat f32 buffer of row-major matrices W[o * cols + i]:
// layer 0 [H, n_in], layers 1..n_hidden-1 [H, H], output layer [n_out, H].
// Oracle: src/oracle/mlp.rs.
//
// Loop budget: llvmpipe (lavapipe) silently ends every loop of an invocation
// once all its loops together have run 65535 iterations
// (LP_MAX_TGSI_LOOP_ITERATIONS, shared by all loops of a shader). So each
// invocation handles one sample (the host splits big batches over several
// dispatches instead of looping over tiles), and the inner loops handle 8
// (forward) or 16 (backward) elements per iteration: the largest network
// (64 -> 128 x 8 -> 64) then needs about 20k loop iterations per invocation
// forward and 30k backward. Keep this in mind when adding loops.
#extension GL_EXT_control_flow_attributes : require

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
// Hidden width (16, 32, 64 or 128: a multiple of 8).
layout(constant_id = 3) const uint H = 64;
// Length of the per-invocation arrays: max(H, largest input/output width).
layout(constant_id = 4) const uint ARRAY_W = 64;

// Mirrors MlpPush in src/kernels/mlp.rs.
layout(push_constant) uniform Push {
    uint n;           // samples in the whole batch
    uint n_in;        // input width
    uint n_out;       // output width
    uint n_hidden;    // hidden layers (weight matrices: n_hidden + 1)
    uint out_act;     // 0 none, 1 sigmoid, 2 exponential
    uint n_params;    // floats of weights
    uint first_tile;  // workgroup g covers samples (first_tile + g) * WG ..
} pc;

// Offset of weight matrix l (0..n_hidden) in the flat buffer.
uint layer_offset(uint l) {
    return l == 0u ? 0u : pc.n_in * H + (l - 1u) * H * H;
}

float output_activation(float x) {
    if (pc.out_act == 1u) {
        return 1.0 / (1.0 + exp(-x));
    } else if (pc.out_act == 2u) {
        return exp(x);
    }
    return x;
}

// d activation / d pre-activation, from the activation's output y.
float output_activation_derivative(float y) {
    if (pc.out_act == 1u) {
        return y * (1.0 - y);
    } else if (pc.out_act == 2u) {
        return y;
    }
    return 1.0;
}

// acc += sum over i < COLS of w[WBASE + i] * ARR[i], added in order of i,
// 8 per loop iteration then the remainder.
#define MLP_DOT_ROW(acc, WBASE, ARR, COLS)                                   \
    {                                                                        \
        uint i_ = 0u;                                                        \
        [[dont_unroll]] for (; i_ + 8u <= (COLS); i_ += 8u) {                \
            uint k_ = (WBASE) + i_;                                          \
            acc += w[k_] * ARR[i_];                                          \
            acc += w[k_ + 1u] * ARR[i_ + 1u];                                \
            acc += w[k_ + 2u] * ARR[i_ + 2u];                                \
            acc += w[k_ + 3u] * ARR[i_ + 3u];                                \
            acc += w[k_ + 4u] * ARR[i_ + 4u];                                \
            acc += w[k_ + 5u] * ARR[i_ + 5u];                                \
            acc += w[k_ + 6u] * ARR[i_ + 6u];                                \
            acc += w[k_ + 7u] * ARR[i_ + 7u];                                \
        }                                                                    \
        [[dont_unroll]] for (; i_ < (COLS); ++i_) {                          \
            acc += w[(WBASE) + i_] * ARR[i_];                                \
        }                                                                    \
    }
