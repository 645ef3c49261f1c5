#version 460
// march_count_resume: march_count for a march in rounds: each ray goes on
// from t_state[ray] (glsl/common/march.glsl, MARCH_RESUME) for at most
// max_samples samples; a negative t_state means its march is over. Leaves
// t_state[ray] at the ray's first sample (where march_write_resume starts),
// or -1 if it found none (the march is over).
// Bindings: 0-3 as march_count.comp, 4 t_state [n_rays] f32 (read, written).
// Oracle: src/oracle/march.rs (march_ray_from).
#define MARCH_RESUME
#include "march_count.glsl"
