#version 460
// deform_encode_backward: the warp codes' gradient, added with float
// atomics (VK_EXT_shader_atomic_float shaderBufferFloat32AtomicAdd; a
// device without it rejects this module: use deform_encode_backward_cas).
// Bindings, mapping and spec constants:
// glsl/common/deform_encode_backward.glsl.
// Oracle: src/oracle/deform_encode.rs (deform_encode_backward_codes).
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_shader_atomic_float : require

#define D_CODES_TYPE float
#define ACCUMULATE(index, value) atomicAdd(d_codes[index], (value))

#include "deform_encode_backward.glsl"
