// pose_refine.glsl: the per-camera pose correction of the training rays
// (nerfstudio's camera optimiser, SO3xR3), shared by pose_refine.comp and
// pose_refine_backward.comp.
//
// Camera c has a 6-vector (omega, tau): its rays' origins move by tau and
// their directions turn by exp(omega) about the camera centre,
//   o' = o + tau,  d' = exp(omega) d,
// i.e. the corrected camera-to-world is [exp(omega) R | t + tau]. exp(omega)
// is the rotation of se3.glsl's exponential map (se3_apply with v = 0 is
// exp(omega) u), so the rotation's gradient is se3_apply_backward's d_r.
// Oracle: src/oracle/pose_refine.rs (the same formulas in f64).
#ifndef VKNERF_POSE_REFINE_GLSL
#define VKNERF_POSE_REFINE_GLSL

#include "se3.glsl"

// The corrected ray of (o, d) under (omega, tau).
void pose_refine_ray(vec3 omega, vec3 tau, inout vec3 o, inout vec3 d) {
    o = o + tau;
    d = se3_apply(omega, vec3(0.0), d);
}

#endif
