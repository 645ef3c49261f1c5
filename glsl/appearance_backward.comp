#version 460
// appearance_backward: the appearance codes' gradient, summed per ray and
// added with float atomics (VK_EXT_shader_atomic_float
// shaderBufferFloat32AtomicAdd; a device without it rejects this module:
// use appearance_backward_cas). Bindings, mapping and spec constants:
// glsl/common/appearance_backward.glsl.
// Oracle: src/oracle/appearance.rs (appearance_backward).
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_shader_atomic_float : require

#define D_CODES_TYPE float
#define ACCUMULATE(index, value) atomicAdd(d_codes[index], (value))

#include "appearance_backward.glsl"
