#version 460
// march_write: pass 3 of the ray marcher: marches again and writes the
// samples at their offsets.
// Bindings: 0 origins [n_rays, 3] f32, 1 dirs [n_rays, 3] f32 (unit),
//           2 bitfield [cells / 32] u32,
//           3 offsets [n_rays + 1] u32 (exclusive scan of the counts; the
//             last one is the total),
//           4 rays [n_rays] uvec2 (written: (offset, count), count 0 for a
//             ray with offset + count > capacity),
//           5 positions [S, 3] f32 (normalised to the march domain, [0,1]^3),
//           6 sample_dirs [S, 3] f32, 7 dt [S] f32, 8 t [S] f32 (world units),
//           9 totals [2] u32 (written: samples written, samples wanted).
// Push: see march.glsl; capacity = S.
// Totals: the ray straddling the capacity (offset <= capacity < offset +
//   count) writes totals[0] = its offset; the last ray writes totals[1] =
//   the total, and totals[0] = the total when it fits. Exactly one writer each.
// Mapping: one invocation per ray.
// Oracle: src/oracle/march.rs (march).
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
    if (fits && end > begin) {
        march(ray, end - begin, begin);
    }
}
