#version 460
// march_count: pass 1 of the ray marcher: samples per ray.
// Bindings: 0 origins [n_rays, 3] f32, 1 dirs [n_rays, 3] f32 (unit),
//           2 bitfield [cells / 32] u32,
//           3 counts [n_rays + 1] u32 (written; counts[n_rays] = 0, so an
//             exclusive scan in place leaves the total there).
// Push: see march.glsl (capacity unused here).
// Mapping: one invocation per ray (plus one), the march of march.glsl.
// Oracle: src/oracle/march.rs (march_ray).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Origins { float origins[]; };
layout(std430, set = 0, binding = 1) readonly buffer Dirs { float dirs[]; };
layout(std430, set = 0, binding = 2) readonly buffer Bitfield { uint bitfield[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Counts { uint counts[]; };

#include "march.glsl"

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray > pc.n_rays) {
        return;
    }
    counts[ray] = ray < pc.n_rays ? march(ray, pc.max_samples, 0u) : 0u;
}
