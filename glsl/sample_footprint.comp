#version 460
// sample_footprint: each marched sample's footprint for the anti-aliased
// hash grid (Zip-NeRF's level weighting, HashGridConfig::footprint_weighting):
// the standard deviation of the sample's isotropic Gaussian in the grid's
// [0, 1] units, footprint[s] = radius[r] * t[s] * scale, the cone's radius at
// the sample (Mip-NeRF's base radius per unit distance times the distance)
// converted from world units by `scale` (src/oracle/sample_footprint.rs,
// grid_units_per_world).
// Bindings: 0 rays [R] uvec2 (offset, count: the marcher's per-ray ranges),
//           1 t [S] f32 (the marcher's distances along the unit ray),
//           2 radius [R] f32 (the ray batch's cone radii),
//           3 footprint [S] f32 (written at each ray's samples only).
// Push: n_rays (= R), n_samples (samples at or past it are not written), scale.
// Mapping: one invocation per ray and one loop over its samples (at most the
// marcher's max_samples, far below llvmpipe's 65535-iteration limit; no loop
// nested in it, see ../shared/LAVAPIPE.md). Surplus invocations of the last
// workgroup get an empty range.
// Oracle: src/oracle/sample_footprint.rs (sample_footprint).

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 1) readonly buffer T { float sample_t[]; };
layout(std430, set = 0, binding = 2) readonly buffer Radius { float radius[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Footprint { float footprint[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    uint n_samples;
    float scale; // grid units per world unit
} pc;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint r = min(gid, pc.n_rays - 1u);
    uvec2 range = rays[r];
    float per_t = radius[r] * pc.scale;
    uint start = min(range.x, pc.n_samples);
    uint end = gid < pc.n_rays ? min(range.x + range.y, pc.n_samples) : start;
    for (uint s = start; s < end; ++s) {
        footprint[s] = per_t * sample_t[s];
    }
}
