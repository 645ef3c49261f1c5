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
// (MARCH_PUSH_EXTRA: threshold, bg_r, bg_g, bg_b, footprint_scale, pad0, wd,
// wc), then `#include "march.glsl"`, then
//   void field_sample(vec3 p, vec3 d, float t, out float sigma, out vec3 rgb)
// (hash encoding, density MLP, density activation, SH, colour MLP as
// straight-line code). With RENDER_FOOTPRINT (a footprint-weighted hash
// grid) it also declares radius [n_rays] f32, the rays' cones, and the field
// reads each sample's footprint r_footprint_per_t * t (the cone's radius at
// the sample in the grid's units, as src/oracle/sample_footprint.rs); the
// generated part declares `float r_footprint_per_t` (the ray's cone in grid
// units per unit of t, 0 without RENDER_FOOTPRINT), which main sets. Compositing matches composite_forward.glsl sample for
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
    field_sample(v, d, t, sigma, c);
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
    r_footprint_per_t = 0.0;
#ifdef RENDER_FOOTPRINT
    r_footprint_per_t = radius[ray] * pc.footprint_scale;
#endif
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
