// atomic_add_cas.glsl: a float add into a uint buffer `d_codes[]` (the
// float's bits) by a compare-and-swap loop, for devices without float
// atomics. Include it after the buffer's declaration. Used by
// appearance_backward_cas.comp and deform_encode_backward_cas.comp.
#ifndef VKNERF_ATOMIC_ADD_CAS_GLSL
#define VKNERF_ATOMIC_ADD_CAS_GLSL

// Adds value to the float whose bits are d_codes[index]. A plain read gives
// the first guess; each failed swap returns the current bits, the next guess.
void atomic_add_cas(uint index, float value) {
    uint expected = d_codes[index];
    while (true) {
        uint desired = floatBitsToUint(uintBitsToFloat(expected) + value);
        uint found = atomicCompSwap(d_codes[index], expected, desired);
        if (found == expected) {
            break;
        }
        expected = found;
    }
}

#endif
