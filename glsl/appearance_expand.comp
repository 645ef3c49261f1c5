#version 460
// appearance_expand: each sample's training image, for the appearance codes
// (NeRF-W's per-image embeddings) that the field glue appends to the colour
// network's input.
// Bindings: 0 rays [R] uvec2 (offset, count: the marcher's per-ray ranges),
//           1 pixel [R] uvec2 (image, y * width + x: the ray batch's),
//           2 sample_image [S] u32 (written at each ray's samples only).
// Push: n_rays (= R), n_samples (samples at or past it are not written).
// Mapping: one invocation per ray and one loop over its samples (at most the
// marcher's max_samples_per_ray, far below llvmpipe's 65535-iteration limit;
// no loop nested in it, see ../shared/LAVAPIPE.md). Surplus invocations of
// the last workgroup get a count of 0; no other branch.
// Oracle: src/oracle/appearance.rs (appearance_expand).

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 1) readonly buffer Pixel { uvec2 pixel[]; };
layout(std430, set = 0, binding = 2) writeonly buffer SampleImage { uint sample_image[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    uint n_samples;
} pc;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint r = min(gid, pc.n_rays - 1u);
    uvec2 range = rays[r];
    uint image = pixel[r].x;
    uint start = min(range.x, pc.n_samples);
    uint end = gid < pc.n_rays ? min(range.x + range.y, pc.n_samples) : start;
    for (uint s = start; s < end; ++s) {
        sample_image[s] = image;
    }
}
