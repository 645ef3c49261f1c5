#version 460
// composite: volume rendering of packed per-ray samples, forward.
// Bindings: 0 rays [n_rays] uvec2 (offset, count) into the sample arrays,
//           1 sigma [S] f32 (activated density, >= 0), 2 rgb [S, 3] f32,
//           3 dt [S] f32 (step length), 4 t [S] f32 (distance along the ray),
//           5 background [n_rays, 3] f32,
//           6 color [n_rays, 3] f32 (written), 7 opacity [n_rays] f32 (written),
//           8 depth [n_rays] f32 (written: sum w t, not normalised),
//           9 samples_used [n_rays] u32 (written: samples composited before
//             early termination),
//           10 median_depth [n_rays] f32 (written; only in the variant
//             composite_median.comp, which defines COMPOSITE_MEDIAN: the t of
//             the first sample at which the accumulated weight reaches 0.5,
//             0 where it never does).
// Push: n_rays, n_samples (= S; ranges are clipped to it), threshold.
// Mapping: one invocation per ray; it marches its samples in order:
//   T = 1; for each sample: if T < threshold stop;
//   alpha = 1 - exp(-sigma dt); w = T alpha; C += w c; depth += w t;
//   opacity += w; T *= 1 - alpha.   Then C += T background.
// Per-ray state lives in named scalars. The body is shared with
// composite_median.comp: glsl/common/composite_forward.glsl.
// Oracle: src/oracle/composite.rs (composite_forward).
#include "composite_forward.glsl"
