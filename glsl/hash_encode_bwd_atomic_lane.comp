#version 460
// hash_encode_bwd_atomic_lane: hash encoding backward to the table, lane per
// sample (CPU drivers), float atomics. Body: glsl/common/hash_encode_bwd_table_lane.glsl.
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_shader_atomic_float : require
#define D_TABLE_TYPE float
#define ACCUMULATE(index, value) atomicAdd(d_table[(index)], (value))
#include "hash_encode_bwd_table_lane.glsl"
