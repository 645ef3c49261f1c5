#version 460
// deform_encode_backward_cas: deform_encode_backward.comp for devices
// without float atomics: each add is a compare-and-swap loop on the float's
// bits (glsl/common/atomic_add_cas.glsl). Bindings, mapping and spec
// constants: glsl/common/deform_encode_backward.glsl.
// Oracle: src/oracle/deform_encode.rs (deform_encode_backward_codes).
#extension GL_GOOGLE_include_directive : require

#define D_CODES_TYPE uint
#define ACCUMULATE(index, value) atomic_add_cas((index), (value))

// Declared before the buffer exists: the macro body resolves at its use in main.
void atomic_add_cas(uint index, float value);

#include "deform_encode_backward.glsl"
#include "atomic_add_cas.glsl"
