#version 460
// conical_frustum: each sample of a ray as Mip-NeRF's Gaussian of a conical
// frustum (glsl/common/conical_frustum.glsl), in the box's normalised
// coordinates. No backward (nothing upstream is learned).
// Bindings: 0 origins [R, 3] f32, 1 dirs [R, 3] f32 (unit), 2 radius [R] f32
//           (cone radius per unit distance), 3 rays [R] uvec2 (offset, count),
//           4 t [S] f32, 5 dt [S] f32 (sample s is [t - dt/2, t + dt/2]),
//           6 mean [S, 3] f32, 7 var [S, 3] f32 (written; normalised to the
//           box; samples outside every ray are not written).
// Push: n_rays, n_samples (S), zero (0 at run time: opaque_store_value), the
//       box (min, 1 / size).
// Mapping: one invocation per ray, a loop over its samples, at most
// MAX_SAMPLES_PER_RAY of them and none at or past S (the host cannot check
// counts that live on the device; the oracle refuses them); surplus
// invocations of the last workgroup compute ray R-1 and store nothing.
// Oracle: src/oracle/conical_frustum.rs (conical_frustum).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Origins { float origins[]; };
layout(std430, set = 0, binding = 1) readonly buffer Dirs { float dirs[]; };
layout(std430, set = 0, binding = 2) readonly buffer Radius { float radius[]; };
layout(std430, set = 0, binding = 3) readonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 4) readonly buffer SampleT { float sample_t[]; };
layout(std430, set = 0, binding = 5) readonly buffer SampleDt { float sample_dt[]; };
layout(std430, set = 0, binding = 6) writeonly buffer Mean { float mean_out[]; };
layout(std430, set = 0, binding = 7) writeonly buffer Var { float var_out[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    // S: samples in t, dt, mean and var.
    uint n_samples;
    uint zero;
    float box_min_x;
    float box_min_y;
    float box_min_z;
    float inv_size_x;
    float inv_size_y;
    float inv_size_z;
} pc;

#include "conical_frustum.glsl"
#include "opaque.glsl"

// As src/oracle/conical_frustum.rs (MAX_SAMPLES_PER_RAY): half of llvmpipe's
// loop budget per invocation.
const uint MAX_SAMPLES_PER_RAY = 32768u;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    bool live = gid < pc.n_rays;
    uint ray = min(gid, pc.n_rays - 1u);
    vec3 o = vec3(origins[3u * ray], origins[3u * ray + 1u], origins[3u * ray + 2u]);
    vec3 d = vec3(dirs[3u * ray], dirs[3u * ray + 1u], dirs[3u * ray + 2u]);
    float r = radius[ray];
    uvec2 span = rays[ray];
    uint begin = min(span.x, pc.n_samples);
    uint end = live ? min(begin + min(span.y, MAX_SAMPLES_PER_RAY), pc.n_samples) : begin;
    vec3 box_min = vec3(pc.box_min_x, pc.box_min_y, pc.box_min_z);
    vec3 inv_size = vec3(pc.inv_size_x, pc.inv_size_y, pc.inv_size_z);
    for (uint s = begin; s < end; ++s) {
        vec3 mean_n, var_n;
        frustum_gaussian(o, d, r, sample_t[s], sample_dt[s], box_min, inv_size, mean_n, var_n);
        mean_n = opaque_store_value(mean_n, pc.zero);
        var_n = opaque_store_value(var_n, pc.zero);
        mean_out[3u * s] = mean_n.x;
        mean_out[3u * s + 1u] = mean_n.y;
        mean_out[3u * s + 2u] = mean_n.z;
        var_out[3u * s] = var_n.x;
        var_out[3u * s + 1u] = var_n.y;
        var_out[3u * s + 2u] = var_n.z;
    }
}
