#version 460
// march_write: pass 3 of the ray marcher: marches again and writes the
// samples at their offsets.
// Bindings: 0 origins [n_rays, 3] f32, 1 dirs [n_rays, 3] f32 (unit),
//           2 bitfield [cells / 32] u32,
//           3 offsets [n_rays + 1] u32 (exclusive scan of the counts; the
//             last one is the total),
//           4 rays [n_rays] uvec2 (written: (offset, count), count 0 for a
//             ray with offset + count > capacity),
//           5 positions [S, 3] f32 (normalised to the march domain, [0,1]^3),
//           6 sample_dirs [S, 3] f32, 7 dt [S] f32, 8 t [S] f32 (world units),
//           9 totals [2] u32 (written: samples written, samples wanted).
// Push: see march.glsl; capacity = S.
// Totals: the ray straddling the capacity (offset <= capacity < offset +
//   count) writes totals[0] = its offset; the last ray writes totals[1] =
//   the total, and totals[0] = the total when it fits. Exactly one writer each.
// Mapping: one invocation per ray.
// Oracle: src/oracle/march.rs (march).
#include "march_write.glsl"
