// The body of glsl/appearance_backward.comp (float atomics) and
// glsl/appearance_backward_cas.comp (compare-and-swap): the gradient of the
// appearance codes, summed per ray.
// Bindings: 0 rays [R] uvec2 (offset, count: the marcher's),
//           1 pixel [R] uvec2 (image, y * width + x: the ray batch's),
//           2 d_color_in [S, NC] f32 (the colour MLP's input gradient, a
//             uniform texel buffer: R32G32B32A32_SFLOAT texels when QUADS,
//             else R32_SFLOAT),
//           3 d_codes [rows, NA] f32 (D_CODES_TYPE; accumulated +=, the caller
//             zero-fills it).
// Push: n_rays (= R), n_samples (= S; samples at or past it are not read).
// Spec: 3 NC (colour input width NS + ND + NA), 4 CODE_COL (NS + ND, the
//       code's first column), 5 NA (code width, at most 32), 6 QUADS (NC,
//       CODE_COL and NA multiples of 4: the code read as NA / 4 texels).
// Mapping: one invocation per ray, one loop over its samples adding each
// sample's code gradient into named vec4 accumulators in straight-line code
// (the column "loops" below have specialization-constant bounds and fold
// away: a loop nested in a loop whose trip count differs per lane
// miscompiles on Mesa 22.3, see ../shared/LAVAPIPE.md), then one
// ACCUMULATE per code column into d_codes[image * NA + k], skipped for rays
// without samples (surplus invocations of the last workgroup among them).
// Per ray the sums run in sample order, as the oracle's.
// Oracle: src/oracle/appearance.rs (appearance_backward).

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint NC = 48;
layout(constant_id = 4) const uint CODE_COL = 32;
layout(constant_id = 5) const uint NA = 16;
layout(constant_id = 6) const bool QUADS = true;

layout(std430, set = 0, binding = 0) readonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 1) readonly buffer Pixel { uvec2 pixel[]; };
layout(set = 0, binding = 2) uniform samplerBuffer d_color_in;
layout(std430, set = 0, binding = 3) buffer DCodes { D_CODES_TYPE d_codes[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    uint n_samples;
} pc;

// Quad q of the sample's code gradient (texel `base + q`).
#define QUAD(acc, q) \
    if ((q) < NA / 4u) { \
        acc += texelFetch(d_color_in, int(base + (q))); \
    }
// Column k of it, into component `c` of accumulator `acc` (1-float texels).
#define COLUMN(acc, c, k) \
    if ((k) < NA) { \
        acc.c += texelFetch(d_color_in, int(base + (k))).x; \
    }
#define COLUMNS(acc, q) \
    COLUMN(acc, x, 4u * (q)) COLUMN(acc, y, 4u * (q) + 1u) \
    COLUMN(acc, z, 4u * (q) + 2u) COLUMN(acc, w, 4u * (q) + 3u)
// Adds the sums of quad q into d_codes.
#define ADD(acc, c, k) \
    if ((k) < NA) { \
        ACCUMULATE(row + (k), acc.c); \
    }
#define ADD_QUAD(acc, q) \
    ADD(acc, x, 4u * (q)) ADD(acc, y, 4u * (q) + 1u) \
    ADD(acc, z, 4u * (q) + 2u) ADD(acc, w, 4u * (q) + 3u)

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint r = min(gid, pc.n_rays - 1u);
    uvec2 range = rays[r];
    uint start = min(range.x, pc.n_samples);
    uint end = gid < pc.n_rays ? min(range.x + range.y, pc.n_samples) : start;
    vec4 a0 = vec4(0.0), a1 = vec4(0.0), a2 = vec4(0.0), a3 = vec4(0.0);
    vec4 a4 = vec4(0.0), a5 = vec4(0.0), a6 = vec4(0.0), a7 = vec4(0.0);
    for (uint s = start; s < end; ++s) {
        if (QUADS) {
            uint base = s * (NC / 4u) + CODE_COL / 4u;
            QUAD(a0, 0u) QUAD(a1, 1u) QUAD(a2, 2u) QUAD(a3, 3u)
            QUAD(a4, 4u) QUAD(a5, 5u) QUAD(a6, 6u) QUAD(a7, 7u)
        } else {
            uint base = s * NC + CODE_COL;
            COLUMNS(a0, 0u) COLUMNS(a1, 1u) COLUMNS(a2, 2u) COLUMNS(a3, 3u)
            COLUMNS(a4, 4u) COLUMNS(a5, 5u) COLUMNS(a6, 6u) COLUMNS(a7, 7u)
        }
    }
    if (end > start) {
        uint row = pixel[r].x * NA;
        ADD_QUAD(a0, 0u) ADD_QUAD(a1, 1u) ADD_QUAD(a2, 2u) ADD_QUAD(a3, 3u)
        ADD_QUAD(a4, 4u) ADD_QUAD(a5, 5u) ADD_QUAD(a6, 6u) ADD_QUAD(a7, 7u)
    }
}
