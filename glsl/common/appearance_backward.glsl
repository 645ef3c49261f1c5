// The body of glsl/appearance_backward.comp (float atomics) and
// glsl/appearance_backward_cas.comp (compare-and-swap): the gradient of the
// appearance codes, summed per ray.
// Bindings: 0 rays [R] uvec2 (offset, count: the marcher's),
//           1 pixel [R] uvec2 (image, y * width + x: the ray batch's),
//           2 d_color_in [S, NC] f32 (the colour MLP's input gradient, read),
//           3 d_codes [rows, NA] f32 (D_CODES_TYPE; accumulated +=, the caller
//             zero-fills it).
// Push: n_rays (= R), n_samples (= S; samples at or past it are not read).
// Spec: 3 NC (colour input width NS + ND + NA), 4 CODE_COL (NS + ND, the
//       code's first column), 5 NA (code width).
// Mapping: invocation (x, y) = (ray r, code column k): one loop over the
// ray's samples summing d_color_in[s, CODE_COL + k] (no loop nested in it:
// nested loops in a divergent loop miscompile on Mesa 22.3, see
// ../shared/LAVAPIPE.md), then one ACCUMULATE of the sum into
// d_codes[image * NA + k], skipped for rays without samples (surplus
// invocations of the last workgroup among them).
// Oracle: src/oracle/appearance.rs (appearance_backward).

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint NC = 48;
layout(constant_id = 4) const uint CODE_COL = 32;
layout(constant_id = 5) const uint NA = 16;

layout(std430, set = 0, binding = 0) readonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 1) readonly buffer Pixel { uvec2 pixel[]; };
layout(std430, set = 0, binding = 2) readonly buffer DColorIn { float d_color_in[]; };
layout(std430, set = 0, binding = 3) buffer DCodes { D_CODES_TYPE d_codes[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    uint n_samples;
} pc;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint k = gl_GlobalInvocationID.y;
    uint r = min(gid, pc.n_rays - 1u);
    uvec2 range = rays[r];
    uint start = min(range.x, pc.n_samples);
    uint end = gid < pc.n_rays ? min(range.x + range.y, pc.n_samples) : start;
    float sum = 0.0;
    for (uint s = start; s < end; ++s) {
        sum += d_color_in[s * NC + CODE_COL + k];
    }
    if (end > start) {
        ACCUMULATE(pixel[r].x * NA + k, sum);
    }
}
