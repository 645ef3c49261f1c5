#version 460
// march_write_resume: march_write for a march in rounds. Each ray that fits
// marches again from t_state[ray], writes its samples and leaves in
// t_state[ray] where the next round goes on (negative: the march is over).
// Rays that do not fit keep their t_state, so the next round retries them.
// Bindings: 0-9 as march_write.comp, 10 t_state [n_rays] f32 (read, written).
// Oracle: src/oracle/march.rs (march_ray_from).
#define MARCH_RESUME
#include "march_write.glsl"
