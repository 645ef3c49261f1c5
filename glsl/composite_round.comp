#version 460
// composite_round: one round of compositing in rounds (the renderer's, with
// the march in rounds of march_*_resume.comp): each ray composites its new
// samples onto its state, and a ray that terminates ends its march.
// Bindings: 0 rays [n_rays] uvec2 (offset, count) into the sample arrays,
//           1 sigma [S] f32, 2 rgb [S, 3] f32, 3 dt [S] f32, 4 t [S] f32,
//           5 state [n_rays, 8] f32 (read, written: T, r, g, b, depth,
//             opacity, median depth, samples composited; T = 1 and the rest
//             0 before the first round),
//           6 t_state [n_rays] f32 (written -1 where the ray terminates:
//             the marcher's resume state).
// Push: n_rays, n_samples (= S; ranges are clipped to it), threshold.
// Over the rounds a ray gets exactly composite.comp's result: the same
// samples in the same order through composite_sample (composite.glsl).
// Mapping: one invocation per ray. Oracle: src/oracle/composite.rs
// (composite_round).
#include "composite.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 1) readonly buffer Sigma { float sigma[]; };
layout(std430, set = 0, binding = 2) readonly buffer Rgb { float rgb[]; };
layout(std430, set = 0, binding = 3) readonly buffer Dt { float dt[]; };
layout(std430, set = 0, binding = 4) readonly buffer Ts { float ts[]; };
layout(std430, set = 0, binding = 5) buffer State { float state[]; };
layout(std430, set = 0, binding = 6) buffer TState { float t_state[]; };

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
    if (range.y == 0u) {
        return;
    }
    uint begin = min(range.x, pc.n_samples);
    uint end = begin + min(range.y, pc.n_samples - begin);
    uint o = 8u * ray;
    float T = state[o];
    vec3 c = vec3(state[o + 1u], state[o + 2u], state[o + 3u]);
    float d = state[o + 4u];
    float acc = state[o + 5u];
    float median = state[o + 6u];
    uint s = begin;
    for (; s < end; ++s) {
        if (T < pc.threshold) {
            break;
        }
        vec3 col = vec3(rgb[3u * s], rgb[3u * s + 1u], rgb[3u * s + 2u]);
        composite_sample(T, c, d, acc, median, sigma[s], col, dt[s], ts[s]);
    }
    state[o] = T;
    state[o + 1u] = c.r;
    state[o + 2u] = c.g;
    state[o + 3u] = c.b;
    state[o + 4u] = d;
    state[o + 5u] = acc;
    state[o + 6u] = median;
    state[o + 7u] += float(s - begin);
    if (T < pc.threshold) {
        t_state[ray] = -1.0;
    }
}
