// pcg.glsl: counter-based random numbers, shared by ray_batch.comp and
// deform_probe.comp. H is the PCG-RXS-M-XS 32-bit hash (Jarzynski and
// Olano, "Hash Functions for GPU Rendering", 2020), a bijection of uint;
// a key's k-th draw is H(key + k * 0x9E3779B9); below(r, n) =
// floor(r n / 2^32) maps a draw into 0..n.
// Oracle: src/oracle/ray_batch.rs (pcg_hash, ray_key, draw, below).
#ifndef VKNERF_PCG_GLSL
#define VKNERF_PCG_GLSL

uint pcg_hash(uint v) {
    uint state = v * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

uint draw(uint key, uint k) {
    return pcg_hash(key + k * 0x9E3779B9u);
}

uint below(uint r, uint n) {
    uint hi, lo;
    umulExtended(r, n, hi, lo);
    return hi;
}

#endif
