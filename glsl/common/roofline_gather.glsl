// Body of the random-gather microkernels: each invocation gathers 16 vec2
// (8-byte) entries at pseudo-random indices of a table of TABLE_ENTRIES entries
// and writes their sum. GATHER(idx) is defined by the including kernel for its
// access form. Straight-line (REP16), no bounds branch. A kernel whose table
// declaration needs TABLE_ENTRIES (a uniform block's array) declares it itself,
// as constant 3, and defines TABLE_ENTRIES_DECLARED before including this.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
#ifndef TABLE_ENTRIES_DECLARED
layout(constant_id = 3) const uint TABLE_ENTRIES = 524288; // a power of two
#endif

void gather_main(out vec2 acc) {
    uint h = roofline_hash(gl_GlobalInvocationID.x);
    acc = vec2(0.0);
#define STEP h = h * 1664525u + 1013904223u; acc += GATHER((h >> 7) & (TABLE_ENTRIES - 1u));
    REP16(STEP)
}
