#version 460
// hash_encode_bwd_cas_lane: hash encoding backward to the table, lane per
// sample (CPU drivers), compare-and-swap on the float's bits for devices
// without float atomics. Body: glsl/common/hash_encode_bwd_table_lane.glsl.
// Oracle: src/oracle/hash_encode.rs, hash_encode_backward_table.
#extension GL_GOOGLE_include_directive : require
#define D_TABLE_TYPE uint
#define ACCUMULATE(index, value) atomic_add_cas((index), (value))
void atomic_add_cas(uint index, float value);
#include "hash_encode_bwd_table_lane.glsl"
// Adds value to the float whose bits are d_table[index] (see hash_encode_bwd_cas.comp).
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
