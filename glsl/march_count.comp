#version 460
// march_count: pass 1 of the ray marcher: samples per ray.
// Bindings: 0 origins [n_rays, 3] f32, 1 dirs [n_rays, 3] f32 (unit),
//           2 bitfield [cells / 32] u32,
//           3 counts [n_rays + 1] u32 (written; counts[n_rays] = 0, so an
//             exclusive scan in place leaves the total there).
// Push: see march.glsl (capacity unused here).
// Mapping: one invocation per ray (plus one), the march of march.glsl.
// Oracle: src/oracle/march.rs (march_ray).
#include "march_count.glsl"
