#version 460
// composite: volume rendering of packed per-ray samples, forward.
// Bindings: 0 rays [n_rays] uvec2 (offset, count) into the sample arrays,
//           1 sigma [S] f32 (activated density, >= 0), 2 rgb [S, 3] f32,
//           3 dt [S] f32 (step length), 4 t [S] f32 (distance along the ray),
//           5 background [n_rays, 3] f32,
//           6 color [n_rays, 3] f32 (written), 7 opacity [n_rays] f32 (written),
//           8 depth [n_rays] f32 (written: sum w t, not normalised),
//           9 samples_used [n_rays] u32 (written: samples composited before
//             early termination).
// Push: n_rays, n_samples (= S; ranges are clipped to it), threshold.
// Mapping: one invocation per ray; it marches its samples in order:
//   T = 1; for each sample: if T < threshold stop;
//   alpha = 1 - exp(-sigma dt); w = T alpha; C += w c; depth += w t;
//   opacity += w; T *= 1 - alpha.   Then C += T background.
// Per-ray state lives in named scalars.
// Oracle: src/oracle/composite.rs (composite_forward).
#include "composite.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 1) readonly buffer Sigma { float sigma[]; };
layout(std430, set = 0, binding = 2) readonly buffer Rgb { float rgb[]; };
layout(std430, set = 0, binding = 3) readonly buffer Dt { float dt[]; };
layout(std430, set = 0, binding = 4) readonly buffer Ts { float ts[]; };
layout(std430, set = 0, binding = 5) readonly buffer Background { float background[]; };
layout(std430, set = 0, binding = 6) writeonly buffer Color { float color[]; };
layout(std430, set = 0, binding = 7) writeonly buffer Opacity { float opacity[]; };
layout(std430, set = 0, binding = 8) writeonly buffer Depth { float depth[]; };
layout(std430, set = 0, binding = 9) writeonly buffer Used { uint samples_used[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    uint n_samples;
    float threshold;
} pc;

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray >= pc.n_rays) {
        return;
    }
    uvec2 range = rays[ray];
    uint begin = min(range.x, pc.n_samples);
    uint end = begin + min(range.y, pc.n_samples - begin);

    float T = 1.0;
    float cr = 0.0, cg = 0.0, cb = 0.0;
    float d = 0.0;
    float acc = 0.0;
    uint s = begin;
    for (; s < end; ++s) {
        if (T < pc.threshold) {
            break;
        }
        float alpha = sample_alpha(sigma[s], dt[s]);
        float w = T * alpha;
        cr += w * rgb[3u * s + 0u];
        cg += w * rgb[3u * s + 1u];
        cb += w * rgb[3u * s + 2u];
        d += w * ts[s];
        acc += w;
        T *= 1.0 - alpha;
    }
    color[3u * ray + 0u] = cr + T * background[3u * ray + 0u];
    color[3u * ray + 1u] = cg + T * background[3u * ray + 1u];
    color[3u * ray + 2u] = cb + T * background[3u * ray + 2u];
    opacity[ray] = acc;
    depth[ray] = d;
    samples_used[ray] = s - begin;
}
