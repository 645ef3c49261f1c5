// occupancy.glsl: the cascaded occupancy grid's layout and random streams,
// shared by occupancy_*.comp and march.comp. Oracle: src/oracle/occupancy.rs
// (the layout is documented there): C cascades of res^3 cells, cell
// (c, x, y, z) at index c res^3 + x + res (y + res z), bitfield bit i % 32 of
// word i / 32.

// 2^e for e in -126..127, exactly.
float pow2(int e) {
    return uintBitsToFloat(uint(127 + e) << 23);
}

// PCG hash (Jarzynski and Olano, "Hash Functions for GPU Rendering").
uint pcg_hash(uint v) {
    uint state = v * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// Random bits for stream k of item i under seed.
uint hash3(uint seed, uint i, uint k) {
    return pcg_hash(seed ^ pcg_hash(i ^ pcg_hash(k)));
}

// Uniform in [0, 1) from the top 24 bits (exact).
float unit_float(uint h) {
    return float(h >> 8u) * (1.0 / 16777216.0);
}

// (x, y, z) of a cell index within its cascade; the cascade is index / res^3.
uvec3 cell_xyz(uint index, uint res) {
    uint rem = index % (res * res * res);
    return uvec3(rem % res, (rem / res) % res, rem / (res * res));
}
