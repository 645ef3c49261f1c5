#version 460
// deform_probe: the regularisers' batch of points for the deformation field:
// rows [0, 4 m) are m elastic probes, rows [4 m, 4 m + b) background points.
// Bindings: 0 sample_positions [n, 3] f32 (the training samples, box
//           units), 1 sample_image [n] u32, 2 pool [P, 3] f32 (static
//           points, box units), 3 points [4 m + b, 3] f32 (written),
//           4 image [4 m + b] u32 (written).
// Push: n, m, h, p (P), b, n_images, seed.
// Random numbers (glsl/common/pcg.glsl): the key of item i of stream t is
//   H(H(H(seed) ^ t) ^ i) (ray_batch's key with t as its step).
// Probe j (stream 0): sample s_j = lo_j + below(draw(key, 0), hi_j - lo_j)
//   with lo_j = floor(j n / m), hi_j = floor((j + 1) n / m) (one sample
//   from each of m equal strata of [0, n)); rows 4 j + k: x_s, then
//   x_s + h e_x, x_s + h e_y, x_s + h e_z, each with image sample_image[s_j].
// Background row k (stream 1): pool[below(draw(key, 0), P)], image
//   below(draw(key, 1), n_images).
// floor(j n / m) is computed in 32 bits as j (n / m) + j (n % m) / m, exact
// for m <= 65535 (the host checks).
// Mapping: one invocation per row; surplus invocations store nothing.
// Oracle: src/oracle/deform_probe.rs (deform_probe).
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer SamplePositions { float sample_positions[]; };
layout(std430, set = 0, binding = 1) readonly buffer SampleImage { uint sample_image[]; };
layout(std430, set = 0, binding = 2) readonly buffer Pool { float pool[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Points { float points[]; };
layout(std430, set = 0, binding = 4) writeonly buffer Image { uint image[]; };

layout(push_constant) uniform Push {
    uint n;
    uint m;
    float h;
    uint p;
    uint b;
    uint n_images;
    uint seed;
} pc;

#include "pcg.glsl"

uint stream_key(uint stream, uint i) {
    return pcg_hash(pcg_hash(pcg_hash(pc.seed) ^ stream) ^ i);
}

// floor(j n / m) for j <= m <= 65535.
uint stratum_start(uint j) {
    return j * (pc.n / pc.m) + (j * (pc.n % pc.m)) / pc.m;
}

void main() {
    uint row = gl_GlobalInvocationID.x;
    uint probe_rows = 4u * pc.m;
    if (row >= probe_rows + pc.b) {
        return;
    }
    vec3 x;
    uint img;
    if (row < probe_rows) {
        uint j = row / 4u;
        uint k = row % 4u;
        uint lo = stratum_start(j);
        uint s = lo + below(draw(stream_key(0u, j), 0u), stratum_start(j + 1u) - lo);
        x = vec3(sample_positions[3u * s], sample_positions[3u * s + 1u],
                 sample_positions[3u * s + 2u]);
        x.x += k == 1u ? pc.h : 0.0;
        x.y += k == 2u ? pc.h : 0.0;
        x.z += k == 3u ? pc.h : 0.0;
        img = sample_image[s];
    } else {
        uint key = stream_key(1u, row - probe_rows);
        uint q = below(draw(key, 0u), pc.p);
        x = vec3(pool[3u * q], pool[3u * q + 1u], pool[3u * q + 2u]);
        img = below(draw(key, 1u), pc.n_images);
    }
    points[3u * row] = x.x;
    points[3u * row + 1u] = x.y;
    points[3u * row + 2u] = x.z;
    image[row] = img;
}
