// erf.glsl: the error function, which GLSL lacks, by Abramowitz and Stegun's
// rational approximation 7.1.26 (Handbook of Mathematical Functions, 1964):
// for x >= 0, erf(x) = 1 - (a1 t + a2 t^2 + a3 t^3 + a4 t^4 + a5 t^5) exp(-x^2)
// with t = 1 / (1 + p x), |error| <= 1.5e-7 (in exact arithmetic; in f32 the
// rounding of 1 - ... adds about 6e-8). Used by the hash grid's footprint
// weighting (hash_grid.glsl, footprint_weight).
// Oracle: src/oracle/hash_encode.rs, erf (the same coefficients and order).
#ifndef ERF_GLSL
#define ERF_GLSL

// erf(x) for x >= 0 (the callers' arguments are never negative).
float erf_as(float x) {
    float t = 1.0 / (1.0 + 0.3275911 * x);
    float poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 +
                 t * (-1.453152027 + t * 1.061405429))));
    return 1.0 - poly * exp(-(x * x));
}

#endif
