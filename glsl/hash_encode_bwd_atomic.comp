#version 460
// hash_encode_bwd_atomic: hash encoding, backward to the table, with float
// atomics (VK_EXT_shader_atomic_float shaderBufferFloat32AtomicAdd). A device
// without the feature rejects this module outright: use hash_encode_bwd_cas.
// Bindings: 0 levels [L] Level, 1 positions [n, 3] f32, 2 d_encoded [n, L * F] f32,
//           3 d_table [entries, F] f32, accumulated (+=; the caller zero-fills it).
// Mapping: one invocation per (sample, level); see glsl/common/hash_encode_bwd_table.glsl.
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_shader_atomic_float : require

#define D_TABLE_TYPE float
#define ACCUMULATE(index, value) atomicAdd(d_table[index], (value))

#include "hash_encode_bwd_table.glsl"
