// fixed_point.glsl: the 64-bit fixed-point numbers of the deterministic
// reductions (glsl/hash_encode_bwd_fixed*.comp, reproducible training):
// integer addition is associative, so an atomicAdd of int64 values gives the
// same sum in whatever order the invocations run, where float atomics round
// differently in each order.
// A value v is stored as roundEven(v * 2^FIXED_BITS): a float of magnitude at
// least 2^(23 - FIXED_BITS) (2^-25) scales to an integer exactly, so only
// smaller values are rounded, by at most 2^-(FIXED_BITS + 1) (1.8e-15) each.
// The sum is exact after that, and rounded once when read back
// (from_fixed: float(int64) * 2^-FIXED_BITS, a relative 2^-24).
// Range: |sum| < 2^(63 - FIXED_BITS) = 32768; each added value is clamped to
// +-FIXED_MAX (2^14) so its conversion stays defined. A sum beyond the range
// wraps (gradients that large are a diverged run anyway).
// Oracle: src/oracle/hash_encode.rs (hash_encode_backward_table_fixed).
#ifndef FIXED_POINT_GLSL
#define FIXED_POINT_GLSL
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require

const uint FIXED_BITS = 48u;
const float FIXED_ONE = 281474976710656.0;        // 2^48
const float FIXED_INV = 1.0 / 281474976710656.0;  // 2^-48, exact
const float FIXED_MAX = 16384.0;                  // 2^14

int64_t to_fixed(float v) {
    return int64_t(roundEven(clamp(v, -FIXED_MAX, FIXED_MAX) * FIXED_ONE));
}

float from_fixed(int64_t x) {
    return float(x) * FIXED_INV;
}
#endif
