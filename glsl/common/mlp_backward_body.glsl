// mlp_backward_body.glsl: the fused MLP backward pass, included by
// glsl/mlp_backward_atomic.comp (MLP_FLOAT_ATOMICS 1) and
// glsl/mlp_backward_partials.comp (MLP_FLOAT_ATOMICS 0).
//
// Mapping: one invocation per sample s = (first_tile + workgroup) * WG +
// local id (the host splits big batches over several dispatches). From the
// output layer down:
//  - delta (d loss / d pre-activation of the layer's outputs) lives in a
//    private array, as does the layer's input a (network input or saved
//    hidden activation);
//  - weight gradient dW[o, i] = sum over the workgroup's samples of
//    delta[o] * a[i]: subgroupAdd across each subgroup, the subgroup's sum
//    stored in shared memory by one lane, then after a barrier one invocation
//    per weight sums the subgroups' values in order and makes ONE accumulation
//    into global memory per weight per workgroup (weights go through shared
//    memory in chunks of whole rows, at most CHUNK weights);
//  - delta of the layer's input = W^T delta, times the ReLU derivative (a > 0).
// Lanes past n compute sample n-1 with delta 0, so that every subgroup
// operation and barrier runs in uniform control flow.
// Global accumulation: MLP_FLOAT_ATOMICS 1: atomicAdd into d_weights;
// 0: row g (the workgroup's index in the dispatch) of a partials buffer
// [n_groups, n_params], summed afterwards by glsl/mlp_sum_partials.comp.
// Oracle: mlp_backward in src/oracle/mlp.rs.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#if MLP_FLOAT_ATOMICS
#extension GL_EXT_shader_atomic_float : require
#endif
#include "mlp_common.glsl"

// Upper bound on subgroups per workgroup (local size / smallest subgroup size).
layout(constant_id = 5) const uint MAX_SUBGROUPS = 16;
// Weights reduced per round through shared memory (>= the widest layer input).
layout(constant_id = 6) const uint CHUNK = 256;

layout(std430, set = 0, binding = 0) readonly buffer Input { float x[]; };
layout(std430, set = 0, binding = 1) readonly buffer Weights { float w[]; };
layout(std430, set = 0, binding = 2) readonly buffer Activations { float act[]; };
layout(std430, set = 0, binding = 3) readonly buffer Output { float y[]; };
layout(std430, set = 0, binding = 4) readonly buffer DOutput { float dy[]; };
layout(std430, set = 0, binding = 5) writeonly buffer DInput { float dx[]; };
#if MLP_FLOAT_ATOMICS
// [n_params], accumulated.
layout(std430, set = 0, binding = 6) buffer DWeights { float dw[]; };
#else
// [n_groups, n_params]: one row per workgroup of the dispatch.
layout(std430, set = 0, binding = 6) writeonly buffer Partials { float dw[]; };
#endif

shared float partial[MAX_SUBGROUPS * CHUNK];

void accumulate(uint idx, float v) {
#if MLP_FLOAT_ATOMICS
    atomicAdd(dw[idx], v);
#else
    dw[gl_WorkGroupID.x * pc.n_params + idx] = v;
#endif
}

// partial[P + k] = subgroupAdd(DR * a[I + k]) for k < 8.
#define MLP_REDUCE8(P, DR, I)                              \
    {                                                      \
        float t0 = subgroupAdd(DR * a[(I)]);               \
        float t1 = subgroupAdd(DR * a[(I) + 1u]);          \
        float t2 = subgroupAdd(DR * a[(I) + 2u]);          \
        float t3 = subgroupAdd(DR * a[(I) + 3u]);          \
        float t4 = subgroupAdd(DR * a[(I) + 4u]);          \
        float t5 = subgroupAdd(DR * a[(I) + 5u]);          \
        float t6 = subgroupAdd(DR * a[(I) + 6u]);          \
        float t7 = subgroupAdd(DR * a[(I) + 7u]);          \
        if (subgroupElect()) {                             \
            partial[(P)] = t0;                             \
            partial[(P) + 1u] = t1;                        \
            partial[(P) + 2u] = t2;                        \
            partial[(P) + 3u] = t3;                        \
            partial[(P) + 4u] = t4;                        \
            partial[(P) + 5u] = t5;                        \
            partial[(P) + 6u] = t6;                        \
            partial[(P) + 7u] = t7;                        \
        }                                                  \
    }

// acc += sum over k < 8 of w[K + k * COLS] * d[O + k], in order of k.
#define MLP_BACK8(acc, K, O, COLS)                         \
    {                                                      \
        acc += w[(K)] * d[(O)];                            \
        acc += w[(K) + (COLS)] * d[(O) + 1u];              \
        acc += w[(K) + 2u * (COLS)] * d[(O) + 2u];         \
        acc += w[(K) + 3u * (COLS)] * d[(O) + 3u];         \
        acc += w[(K) + 4u * (COLS)] * d[(O) + 4u];         \
        acc += w[(K) + 5u * (COLS)] * d[(O) + 5u];         \
        acc += w[(K) + 6u * (COLS)] * d[(O) + 6u];         \
        acc += w[(K) + 7u * (COLS)] * d[(O) + 7u];         \
    }

void main() {
    uint wg = gl_WorkGroupSize.x;
    uint lid = gl_LocalInvocationID.x;
    uint s_raw = (pc.first_tile + gl_WorkGroupID.x) * wg + lid;
    bool valid = s_raw < pc.n;
    uint s = min(s_raw, pc.n - 1u);
    uint n_sub = gl_NumSubgroups;
    float d[ARRAY_W];  // delta of the current layer's outputs
    float a[ARRAY_W];  // the current layer's input
    float e[ARRAY_W];  // delta of the current layer's input
    [[dont_unroll]] for (uint j = 0u; j < pc.n_out; ++j) {
        uint k = s * pc.n_out + j;
        float g = valid ? dy[k] : 0.0;
        d[j] = g * output_activation_derivative(y[k]);
    }
    uint rows = pc.n_out;
    [[dont_unroll]] for (uint step = 0u; step <= pc.n_hidden; ++step) {
        uint l = pc.n_hidden - step;
        uint cols = l == 0u ? pc.n_in : H;
        uint off = layer_offset(l);
        if (l == 0u) {
            [[dont_unroll]] for (uint i = 0u; i < cols; ++i) {
                a[i] = x[s * pc.n_in + i];
            }
        } else {
            uint base = ((l - 1u) * pc.n + s) * H;
            // H is a multiple of 8.
            [[dont_unroll]] for (uint i = 0u; i < H; i += 8u) {
                [[unroll]] for (uint k = 0u; k < 8u; ++k) {
                    a[i + k] = act[base + i + k];
                }
            }
        }
        // Weight gradient, whole rows at a time through shared memory.
        uint rows_per_chunk = CHUNK / cols;
        [[dont_unroll]] for (uint o0 = 0u; o0 < rows; o0 += rows_per_chunk) {
            uint nr = min(rows_per_chunk, rows - o0);
            [[dont_unroll]] for (uint r = 0u; r < nr; ++r) {
                float dr = d[o0 + r];
                uint p = gl_SubgroupID * CHUNK + r * cols;
                uint i = 0u;
                [[dont_unroll]] for (; i + 16u <= cols; i += 16u) {
                    MLP_REDUCE8(p + i, dr, i)
                    MLP_REDUCE8(p + i + 8u, dr, i + 8u)
                }
                if (i + 8u <= cols) {
                    MLP_REDUCE8(p + i, dr, i)
                    i += 8u;
                }
                [[dont_unroll]] for (; i < cols; ++i) {
                    float t = subgroupAdd(dr * a[i]);
                    if (subgroupElect()) {
                        partial[p + i] = t;
                    }
                }
            }
            barrier();
            uint len = nr * cols;
            [[dont_unroll]] for (uint t = lid; t < len; t += wg) {
                float sum = 0.0;
                uint j = 0u;
                [[dont_unroll]] for (; j + 8u <= n_sub; j += 8u) {
                    [[unroll]] for (uint q = 0u; q < 8u; ++q) {
                        sum += partial[(j + q) * CHUNK + t];
                    }
                }
                [[dont_unroll]] for (; j < n_sub; ++j) {
                    sum += partial[j * CHUNK + t];
                }
                accumulate(off + o0 * cols + t, sum);
            }
            barrier();
        }
        // Back through the matrix (in order of o) and the ReLU that produced a.
        [[dont_unroll]] for (uint i = 0u; i < cols; ++i) {
            float acc = 0.0;
            uint o = 0u;
            [[dont_unroll]] for (; o + 16u <= rows; o += 16u) {
                uint k = off + o * cols + i;
                MLP_BACK8(acc, k, o, cols)
                MLP_BACK8(acc, k + 8u * cols, o + 8u, cols)
            }
            if (o + 8u <= rows) {
                MLP_BACK8(acc, off + o * cols + i, o, cols)
                o += 8u;
            }
            [[dont_unroll]] for (; o < rows; ++o) {
                acc += w[off + o * cols + i] * d[o];
            }
            e[i] = (l == 0u || a[i] > 0.0) ? acc : 0.0;
        }
        if (l > 0u) {
            // cols = H, a multiple of 8.
            [[dont_unroll]] for (uint i = 0u; i < H; i += 8u) {
                [[unroll]] for (uint k = 0u; k < 8u; ++k) {
                    d[i + k] = e[i + k];
                }
            }
        }
        rows = cols;
    }
    if (valid) {
        [[dont_unroll]] for (uint i = 0u; i < pc.n_in; ++i) {
            dx[s * pc.n_in + i] = e[i];
        }
    }
}
