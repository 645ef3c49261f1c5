// render_fused.glsl: the fixed part of the fused per-ray renderer
// (render_fused): one invocation marches its ray through the occupancy
// bitfield (march.glsl), evaluates the field at every sample it keeps and
// composites it at once, stopping when the transmittance falls below the
// threshold. Nothing per sample touches memory but the hash-table gathers and
// the weights.
//
// The generated part (src/kernels/render_fused.rs) comes first: the buffers
// march.glsl reads (origins, dirs, bitfield), the hash table, the outputs
// color [n_rays, 3], opacity, depth, median_depth [n_rays] f32 and
// samples_used [n_rays] u32, `#define MARCH_VISIT`, the push-constant extras
// (MARCH_PUSH_EXTRA: threshold, bg_r, bg_g, bg_b, zero, wd, wc), then
// `#include "march.glsl"`, then
//   void field_sample(vec3 p, vec3 d, out float sigma, out vec3 rgb)
// (hash encoding, density MLP, density activation, SH, colour MLP as
// straight-line code). Compositing matches composite_forward.glsl sample for
// sample: a sample is composited while T >= threshold before it.
// Oracle: src/oracle/render_fused.rs (render_fused).

#ifndef VKNERF_RENDER_FUSED_GLSL
#define VKNERF_RENDER_FUSED_GLSL

#include "composite.glsl"

// The ray's compositing state, in named scalars.
float r_T;
vec3 r_c;
float r_depth;
float r_acc;
float r_median;

bool march_visit(vec3 v, vec3 d, float dt, float t) {
    float sigma;
    vec3 c;
    field_sample(v, d, sigma, c);
    composite_sample(r_T, r_c, r_depth, r_acc, r_median, sigma, c, dt, t);
    return r_T >= pc.threshold;
}

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray >= pc.n_rays) {
        return;
    }
    r_T = 1.0;
    r_c = vec3(0.0);
    r_depth = 0.0;
    r_acc = 0.0;
    r_median = 0.0;
    uint used = march(ray, pc.max_samples, 0u);
    color[3u * ray + 0u] = r_c.r + r_T * pc.bg_r;
    color[3u * ray + 1u] = r_c.g + r_T * pc.bg_g;
    color[3u * ray + 2u] = r_c.b + r_T * pc.bg_b;
    opacity[ray] = r_acc;
    depth[ray] = r_depth;
    median_depth[ray] = r_median;
    samples_used[ray] = used;
}

#endif
