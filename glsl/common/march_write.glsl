// march_write.glsl: the body of march_write.comp and march_write_resume.comp
// (which defines MARCH_RESUME: binding 10 t_state [n_rays] f32, read and
// written). See those files for the bindings.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Origins { float origins[]; };
layout(std430, set = 0, binding = 1) readonly buffer Dirs { float dirs[]; };
layout(std430, set = 0, binding = 2) readonly buffer Bitfield { uint bitfield[]; };
layout(std430, set = 0, binding = 3) readonly buffer Offsets { uint offsets[]; };
layout(std430, set = 0, binding = 4) writeonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 5) writeonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 6) writeonly buffer SampleDirs { float sample_dirs[]; };
layout(std430, set = 0, binding = 7) writeonly buffer SampleDt { float sample_dt[]; };
layout(std430, set = 0, binding = 8) writeonly buffer SampleT { float sample_t[]; };
layout(std430, set = 0, binding = 9) writeonly buffer Totals { uint totals[]; };

#ifdef MARCH_RESUME
layout(std430, set = 0, binding = 10) buffer TState { float t_state[]; };
#endif

#define MARCH_WRITE
#include "march.glsl"

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray >= pc.n_rays) {
        return;
    }
    uint begin = offsets[ray];
    uint end = offsets[ray + 1u];
    bool fits = end <= pc.capacity;
    rays[ray] = uvec2(begin, fits ? end - begin : 0u);
    if (begin <= pc.capacity && pc.capacity < end) {
        totals[0] = begin;
    }
    if (ray == pc.n_rays - 1u) {
        totals[1] = end;
        if (fits) {
            totals[0] = end;
        }
    }
#ifdef MARCH_RESUME
    if (fits && end > begin) {
        // From the ray's first sample (the count pass left t_state there),
        // the count pass's samples: the same samples with fewer iterations,
        // and march() judges whether the march is over by the round's
        // max_samples.
        march(ray, end - begin, begin);
    }
#else
    if (fits && end > begin) {
        march(ray, end - begin, begin);
    }
#endif
}
