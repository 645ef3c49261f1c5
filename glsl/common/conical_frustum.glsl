// conical_frustum.glsl: Mip-NeRF's conical frustum as a Gaussian (Barron et
// al. 2021, eq. 7 and its appendix, the stable form; conical_frustum_to_gaussian
// with diag=True), shared by conical_frustum.comp and any fused path.
// The interval [t - dt/2, t + dt/2] of the cone o + t d, radius `radius * t`:
//   mu = t, hw = dt/2, q = hw^2 / max(3 mu^2 + hw^2, FLT_MIN)  (in [0, 1]),
//   t_mean = mu + 2 mu q,
//   t_var  = hw^2 / 3 - (4/15) q^2 (12 mu^2 - hw^2),
//   r_var  = radius^2 (mu^2 / 4 + (5/12) hw^2 - (4/15) hw^2 q),
//   mean = o + t_mean d, cov = t_var d^2 + r_var (1 - d^2 / max(|d|^2, 1e-10)),
// then normalised to the box: (mean - box_min) * inv_size, cov * inv_size^2.
// The guard makes a zero-width sample at the origin an all-zero Gaussian at o.
// Every expression is `precise` (no fma contraction), in the oracle's order.
// Oracle: src/oracle/conical_frustum.rs (frustum_moments, frustum_gaussian).
#ifndef VKNERF_CONICAL_FRUSTUM_GLSL
#define VKNERF_CONICAL_FRUSTUM_GLSL

// 4/15 and 5/12, the literals the oracle uses.
const float FRUSTUM_FOUR_FIFTEENTHS = 0.26666666666666667;
const float FRUSTUM_FIVE_TWELFTHS = 0.41666666666666667;
// Smallest normal float (the guard of q's denominator).
const float FRUSTUM_FLT_MIN = 1.17549435e-38;
// Floor of |d|^2 (Mip-NeRF's).
const float FRUSTUM_MIN_DIR_NORM_SQ = 1e-10;

// (t_mean, t_var, r_var) of the interval with midpoint mu and half-width hw.
vec3 frustum_moments(float mu, float hw, float radius) {
    precise float mu2 = mu * mu;
    precise float hw2 = hw * hw;
    precise float denom = 3.0 * mu2 + hw2;
    precise float q = hw2 / max(denom, FRUSTUM_FLT_MIN);
    precise float t_mean = mu + (2.0 * mu) * q;
    precise float t_var = hw2 / 3.0 - FRUSTUM_FOUR_FIFTEENTHS * (q * q) * (12.0 * mu2 - hw2);
    precise float r_var = (radius * radius)
        * (mu2 * 0.25 + FRUSTUM_FIVE_TWELFTHS * hw2 - FRUSTUM_FOUR_FIFTEENTHS * hw2 * q);
    return vec3(t_mean, t_var, r_var);
}

// The Gaussian of sample (t, dt) on ray (o, d) of cone `radius`, normalised to
// the box: mean_n and var_n.
void frustum_gaussian(vec3 o, vec3 d, float radius, float t, float dt, vec3 box_min,
                      vec3 inv_size, out vec3 mean_n, out vec3 var_n) {
    vec3 m = frustum_moments(t, 0.5 * dt, radius);
    precise vec3 d2 = d * d;
    precise float norm2 = max(d2.x + d2.y + d2.z, FRUSTUM_MIN_DIR_NORM_SQ);
    precise vec3 mean = ((o + m.x * d) - box_min) * inv_size;
    precise vec3 cov = m.y * d2 + m.z * (vec3(1.0) - d2 / norm2);
    precise vec3 var = cov * (inv_size * inv_size);
    mean_n = mean;
    var_n = var;
}

#endif
