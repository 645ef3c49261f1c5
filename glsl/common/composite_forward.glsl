// composite_forward.glsl: the body of composite.comp and of its variant
// composite_median.comp (which defines COMPOSITE_MEDIAN and adds binding 10,
// the median depth). Bindings, push constants and mapping: see
// composite.comp. Oracle: src/oracle/composite.rs (composite_forward).

#ifndef VKNERF_COMPOSITE_FORWARD_GLSL
#define VKNERF_COMPOSITE_FORWARD_GLSL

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
#ifdef COMPOSITE_MEDIAN
layout(std430, set = 0, binding = 10) writeonly buffer Median { float median_depth[]; };
#endif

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
    vec3 c = vec3(0.0);
    float d = 0.0;
    float acc = 0.0;
    float median = 0.0;
    uint s = begin;
    for (; s < end; ++s) {
        if (T < pc.threshold) {
            break;
        }
        vec3 col = vec3(rgb[3u * s + 0u], rgb[3u * s + 1u], rgb[3u * s + 2u]);
        composite_sample(T, c, d, acc, median, sigma[s], col, dt[s], ts[s]);
    }
    color[3u * ray + 0u] = c.r + T * background[3u * ray + 0u];
    color[3u * ray + 1u] = c.g + T * background[3u * ray + 1u];
    color[3u * ray + 2u] = c.b + T * background[3u * ray + 2u];
    opacity[ray] = acc;
    depth[ray] = d;
    samples_used[ray] = s - begin;
#ifdef COMPOSITE_MEDIAN
    median_depth[ray] = median;
#endif
}

#endif
