#version 460
// composite_median: composite.comp plus the median depth per ray.
// Bindings 0-9 as composite.comp; 10 median_depth [n_rays] f32 (written: the
//   t of the first composited sample at which the accumulated weight reaches
//   0.5; 0 where the ray's opacity stays below 0.5).
// Push and mapping: as composite.comp (the body is shared:
//   glsl/common/composite_forward.glsl).
// Oracle: src/oracle/composite.rs (composite_forward, its median_depth).
#define COMPOSITE_MEDIAN 1
#include "composite_forward.glsl"
