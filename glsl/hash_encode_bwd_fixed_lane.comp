#version 460
// hash_encode_bwd_fixed_lane: hash encoding backward to the table, lane per
// sample (CPU drivers), 64-bit fixed-point integer atomics: the order-free
// scatter of reproducible training (glsl/common/fixed_point.glsl).
// Body and bindings: glsl/common/hash_encode_bwd_table_lane.glsl, binding 2
// being the fixed-point accumulators [entries * 2] int64 (the host's, zero
// before the pass); glsl/hash_encode_bwd_fixed_sum.comp then adds them into
// d_table. Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table_fixed.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
#extension GL_EXT_shader_atomic_int64 : require
#include "fixed_point.glsl"
#define D_TABLE_TYPE int64_t
#define ACCUMULATE(index, value) atomicAdd(d_table[(index)], to_fixed(value))
#include "hash_encode_bwd_table_lane.glsl"
