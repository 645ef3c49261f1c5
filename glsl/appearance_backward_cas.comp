#version 460
// appearance_backward_cas: appearance_backward.comp for devices without
// float atomics: each add is a compare-and-swap loop on the float's bits
// (after the sample loop, not inside it; glsl/common/atomic_add_cas.glsl).
// Bindings, mapping and spec constants: glsl/common/appearance_backward.glsl.
// Oracle: src/oracle/appearance.rs (appearance_backward).
#extension GL_GOOGLE_include_directive : require

#define D_CODES_TYPE uint
#define ACCUMULATE(index, value) atomic_add_cas((index), (value))

// Declared before the buffer exists: the macro body resolves at its use in main.
void atomic_add_cas(uint index, float value);

#include "appearance_backward.glsl"
#include "atomic_add_cas.glsl"
