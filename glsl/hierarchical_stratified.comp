#version 460
// hierarchical_stratified: NeRF's stratified (coarse) samples between the
// ray's entry into and exit from the box, or Mip-NeRF's intervals between
// N + 1 stratified edges (push constant `intervals`).
// Bindings: 0 origins [R, 3] f32, 1 dirs [R, 3] f32 (unit, world units),
//           2 rays [R] uvec2 (written: (r N, N)),
//           3 positions [R N, 3] f32 (normalised to the box, [0,1]^3),
//           4 sample_dirs [R N, 3] f32, 5 t [R N] f32, 6 dt [R N] f32
//             (written; dt = t_{i+1} - t_i, far - t_i for the last sample).
// Push: see Push; inv_n = 1 / N (computed on the host).
// Sample i: t_i = near + ((i + u_i) inv_n) (far - near), clamped to
//   [near, far]; u_i = 0.5, or unit_float(hash3(seed, ray, i)) with jitter.
//   A ray missing the box gets N samples at t = near_min with dt = 0.
// Intervals (Mip-NeRF): edge i of 0..N at x_i = i inv_n (x_N = 1) of
//   [near, far], or with jitter uniform in [max(i - 0.5, 0), min(i + 0.5,
//   N)] inv_n; sample i is t = 0.5 (e_i + e_{i+1}), dt = e_{i+1} - e_i.
// Mapping: one invocation per ray, a loop over its N samples; surplus
// invocations of the last workgroup compute ray R-1 and store nothing.
// Oracle: src/oracle/hierarchical.rs (stratified).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Origins { float origins[]; };
layout(std430, set = 0, binding = 1) readonly buffer Dirs { float dirs[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 4) writeonly buffer SampleDirs { float sample_dirs[]; };
layout(std430, set = 0, binding = 5) writeonly buffer SampleT { float sample_t[]; };
layout(std430, set = 0, binding = 6) writeonly buffer SampleDt { float sample_dt[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    // N, samples per ray.
    uint n_samples;
    // 1: jitter the samples from seed.
    uint jitter;
    uint seed;
    // 0 at run time (opaque_store_value).
    uint zero;
    // 1: Mip-NeRF's intervals (t the midpoint, dt the width).
    uint intervals;
    float box_min_x;
    float box_min_y;
    float box_min_z;
    float inv_size_x;
    float inv_size_y;
    float inv_size_z;
    float near_min;
    float inv_n;
} pc;

#include "hierarchical.glsl"

float stratified_t(uint ray, uint i, float near, float far) {
    float u = pc.jitter != 0u ? unit_float(hash3(pc.seed, ray, i)) : 0.5;
    precise float x = (float(i) + u) * pc.inv_n;
    precise float t = near + x * (far - near);
    return min(max(t, near), far);
}

// Mip-NeRF's edge i (0..N) of [near, far]: linspace, or jittered in its cell.
float stratified_edge(uint ray, uint i, float near, float far) {
    float fi = float(i);
    float u = unit_float(hash3(pc.seed, ray, i));
    precise float lo = max((fi - 0.5) * pc.inv_n, 0.0);
    precise float hi = min((fi + 0.5) * pc.inv_n, 1.0);
    precise float xj = lo + u * (hi - lo);
    xj = min(max(xj, lo), hi);
    precise float xl = fi * pc.inv_n;
    float x = pc.jitter != 0u ? xj : (i >= pc.n_samples ? 1.0 : xl);
    precise float t = near + x * (far - near);
    return min(max(t, near), far);
}

void main() {
    uint gid = gl_GlobalInvocationID.x;
    bool live = gid < pc.n_rays;
    uint ray = min(gid, pc.n_rays - 1u);
    vec3 o = vec3(origins[3u * ray], origins[3u * ray + 1u], origins[3u * ray + 2u]);
    vec3 d = vec3(dirs[3u * ray], dirs[3u * ray + 1u], dirs[3u * ray + 2u]);
    vec3 box_min = vec3(pc.box_min_x, pc.box_min_y, pc.box_min_z);
    vec3 inv_size = vec3(pc.inv_size_x, pc.inv_size_y, pc.inv_size_z);
    vec3 o_n, d_n;
    float near, far;
    ray_bounds(o, d, box_min, inv_size, pc.near_min, o_n, d_n, near, far);
    uint base = ray * pc.n_samples;
    if (live) {
        rays[ray] = uvec2(base, pc.n_samples);
    }
    bool intervals = pc.intervals != 0u;
    // NeRF: a = t_i, b = t_{i+1} (far after the last); Mip-NeRF: a = e_i,
    // b = e_{i+1}.
    float a = intervals ? stratified_edge(ray, 0u, near, far) : stratified_t(ray, 0u, near, far);
    for (uint i = 0u; i < pc.n_samples; ++i) {
        float b;
        if (intervals) {
            b = stratified_edge(ray, i + 1u, near, far);
        } else {
            b = i + 1u < pc.n_samples ? stratified_t(ray, i + 1u, near, far) : far;
        }
        precise float dt = b - a;
        precise float mid = 0.5 * (a + b);
        float t = intervals ? mid : a;
        vec3 p = opaque_store_value(sample_position(o_n, d_n, t), pc.zero);
        float t_out = opaque_store_value(t, pc.zero);
        float dt_out = opaque_store_value(dt, pc.zero);
        if (live) {
            uint s = base + i;
            positions[3u * s] = p.x;
            positions[3u * s + 1u] = p.y;
            positions[3u * s + 2u] = p.z;
            sample_dirs[3u * s] = d.x;
            sample_dirs[3u * s + 1u] = d.y;
            sample_dirs[3u * s + 2u] = d.z;
            sample_t[s] = t_out;
            sample_dt[s] = dt_out;
        }
        a = b;
    }
}
