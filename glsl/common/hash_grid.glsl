// hash_grid.glsl: the multiresolution hash grid's shared math (Instant-NGP,
// matching tiny-cuda-nn's grid.h for 3-D input and linear interpolation), used
// by every glsl/hash_encode*.comp kernel.
// Oracle: src/oracle/hash_encode.rs (the same functions under the same names:
// grid_hash, LevelInfo::is_dense / LevelInfo::entry, pos_fract, corner).
#ifndef HASH_GRID_GLSL
#define HASH_GRID_GLSL

#include "erf.glsl"

// One level, built on the host (src/oracle/hash_encode.rs, `levels`).
struct Level {
    uint offset; // first entry (row) of the level in the table
    uint size;   // entries: min(T, next multiple of 8 of res^3)
    uint res;    // grid vertices per axis: ceil(scale) + 1
    float scale; // exp2(l * log2(b)) * N_min - 1, in f32
};

// tcnn's coherent_prime_hash in 3-D, u32 wrapping arithmetic.
uint grid_hash(uvec3 g) {
    return (g.x * 1u) ^ (g.y * 2654435761u) ^ (g.z * 805459861u);
}

// res^3 <= size, written with divisions so res^3 never overflows u32
// (floor(floor(size / res) / res) = floor(size / res^2), and res is an integer).
bool level_is_dense(Level lv) {
    return lv.res <= lv.size / lv.res / lv.res;
}

// Table entry (row) of grid vertex g in level lv.
uint grid_entry(Level lv, bool dense, uvec3 g) {
    uint index = dense ? g.x + g.y * lv.res + g.z * lv.res * lv.res : grid_hash(g);
    return lv.offset + index % lv.size;
}

// Where p falls in a level: the grid vertex below and the fraction past it.
// pos = p * scale + 0.5: tcnn's pos_fract offset, which staggers the levels
// against each other so that their grid lines never align at integer scales
// (Instant-NGP, appendix A); it can wrap dense indices, harmlessly.
// `precise` forbids contracting the multiply-add into an fma, so the cell is
// the one the oracle computes (it rounds the multiply and the add separately).
void pos_fract(vec3 p, float scale, out uvec3 grid, out vec3 frac) {
    precise vec3 pos = p * scale + 0.5;
    vec3 fl = floor(pos);
    grid = uvec3(ivec3(fl));
    frac = pos - fl;
}

// Corner c (0..7; bit d set: the upper vertex along axis d) of the cell at
// `grid`: its vertex, its weight wx * wy * wz and the weight's derivatives with
// respect to the three fractions.
void corner(uvec3 grid, vec3 frac, uint c, out uvec3 g, out float weight, out vec3 dweight) {
    bvec3 up = notEqual(uvec3(c, c >> 1, c >> 2) & 1u, uvec3(0u));
    g = grid + uvec3(up);
    // mix with a bvec is a select: exactly frac or exactly 1 - frac.
    vec3 w = mix(1.0 - frac, frac, up);
    weight = w.x * w.y * w.z;
    vec3 dw = vec3(w.y * w.z, w.x * w.z, w.x * w.y);
    dweight = mix(-dw, dw, up);
}

// Zip-NeRF's feature weighting (Barron et al. 2023, section 2) of a level of
// `scale` cells per unit for a sample whose footprint is an isotropic Gaussian
// of standard deviation sigma (both in the grid's [0, 1] units):
// w = erf(1 / sqrt(8 sigma^2 n^2)) with n = scale, so a level whose cells are
// much smaller than the footprint fades to 0 and a coarse one keeps weight 1.
// The argument 1 / (sqrt(8) sigma n) is clamped to 8 (erf(8) is 1 in f32, and
// sigma = 0 then gives exactly 1, the unweighted grid, with no division by 0).
// Oracle: src/oracle/hash_encode.rs, footprint_weight.
float footprint_weight(float sigma, float scale) {
    float u = 2.82842712 * sigma * scale;
    return erf_as(1.0 / max(u, 0.125));
}

#endif
