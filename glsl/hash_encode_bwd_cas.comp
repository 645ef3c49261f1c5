#version 460
// hash_encode_bwd_cas: hash encoding, backward to the table, for devices
// without float atomics: each add is a compare-and-swap loop on the float's bits.
// Bindings: 0 levels [L] Level, 1 positions [n, 3] f32, 2 d_encoded [n, L * F] f32,
//           3 d_table [entries, F] f32 (declared as its u32 bits), accumulated (+=;
//           the caller zero-fills it).
// Mapping: one invocation per (sample, level); see glsl/common/hash_encode_bwd_table.glsl.
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table.
#extension GL_GOOGLE_include_directive : require

#define D_TABLE_TYPE uint
#define ACCUMULATE(index, value) atomic_add_cas((index), (value))

// Declared before the buffer exists: the macro body resolves at its use in main.
void atomic_add_cas(uint index, float value);

#include "hash_encode_bwd_table.glsl"

// Adds value to the float whose bits are d_table[index]. A plain read gives the
// first guess; each failed swap returns the current bits, the next guess.
void atomic_add_cas(uint index, float value) {
    uint expected = d_table[index];
    while (true) {
        uint desired = floatBitsToUint(uintBitsToFloat(expected) + value);
        uint found = atomicCompSwap(d_table[index], expected, desired);
        if (found == expected) {
            break;
        }
        expected = found;
    }
}
