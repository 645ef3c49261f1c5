// march_count.glsl: the body of march_count.comp and march_count_resume.comp
// (which defines MARCH_RESUME: binding 4 t_state [n_rays] f32, read and
// written: left at the ray's first sample, -1 if it has none). See
// those files for the bindings.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Origins { float origins[]; };
layout(std430, set = 0, binding = 1) readonly buffer Dirs { float dirs[]; };
layout(std430, set = 0, binding = 2) readonly buffer Bitfield { uint bitfield[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Counts { uint counts[]; };

#ifdef MARCH_RESUME
layout(std430, set = 0, binding = 4) buffer TState { float t_state[]; };
#endif

#include "march.glsl"

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray > pc.n_rays) {
        return;
    }
    counts[ray] = ray < pc.n_rays ? march(ray, pc.max_samples, 0u) : 0u;
}
