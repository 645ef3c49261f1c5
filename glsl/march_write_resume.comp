#version 460
// march_write_resume: march_write for a march in rounds. Each ray that fits
// marches again from t_state[ray] (where march_count_resume left it: at the
// ray's first sample, so the empty space before it is walked once), writes
// its samples and leaves in t_state[ray] where the next round goes on
// (negative: the march is over). Rays that do not fit keep the count pass's
// t_state, so the next round retries them from their first sample.
// Bindings: 0-9 as march_write.comp, 10 t_state [n_rays] f32 (read, written).
// Oracle: src/oracle/march.rs (march_ray_from).
#define MARCH_RESUME
#include "march_write.glsl"
