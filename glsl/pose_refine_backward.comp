#version 460
// pose_refine_backward: the gradient of the loss with respect to each
// camera's pose correction (glsl/common/pose_refine.glsl), from the sample
// positions' gradient, in two passes (push `pass`), neither with atomics:
//   pass 0, one invocation per ray: a sample at distance t_i has the world
//     position x_i = o' + t_i d', so with g_i = dL/dx_i (the hash grid's
//     position gradient in the march domain's [0, 1]^3, times inv_size per
//     axis), dL/do' = sum_i g_i and dL/dd' = sum_i t_i g_i; then
//     dL/dtau = dL/do' and dL/domega = se3_apply_backward(omega, 0, d,
//     dL/dd').d_r, written to ray_grads[ray] (zeros for a ray without
//     samples or whose image is at or past n_cameras);
//   pass 1, one invocation per camera: the sum of ray_grads over the rays
//     of its image, in ray order, written to d_poses[camera] (overwritten).
//     Its cost is C R reads of the image index: fine for the few thousand
//     rays and the hundred or so cameras of a batch.
// Bindings: 0 poses [C, 6] f32, 1 pixel [R, 2] u32 (the ray batch's),
//           2 direction [R, 3] f32 (the uncorrected directions),
//           3 rays [R] uvec2 (offset, count: the marcher's),
//           4 t [S] f32 (world units), 5 d_positions [S, 3] f32 (the hash
//           grid's position gradient; samples at or past n_samples are not
//           read), 6 ray_grads [R, 6] f32 (pass 0 writes, pass 1 reads),
//           7 d_poses [C, 6] f32 (pass 1 writes).
// Push: n_rays, n_cameras, n_samples, pass, inv_size (xyz: 1 / the march
//       domain's size per axis).
// Mapping: as above; each loop is a single loop (no nested loop with a
// per-lane trip count, see ../shared/LAVAPIPE.md).
// Oracle: src/oracle/pose_refine.rs (pose_refine_backward).
#extension GL_GOOGLE_include_directive : require
#include "pose_refine.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Poses { float poses[]; };
layout(std430, set = 0, binding = 1) readonly buffer Pixel { uint pixel[]; };
layout(std430, set = 0, binding = 2) readonly buffer Direction { float direction[]; };
layout(std430, set = 0, binding = 3) readonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 4) readonly buffer T { float t[]; };
layout(std430, set = 0, binding = 5) readonly buffer DPositions { float d_positions[]; };
layout(std430, set = 0, binding = 6) buffer RayGrads { float ray_grads[]; };
layout(std430, set = 0, binding = 7) writeonly buffer DPoses { float d_poses[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    uint n_cameras;
    uint n_samples;
    uint pass;
    float inv_x;
    float inv_y;
    float inv_z;
} pc;

void per_ray(uint ray) {
    vec3 g_o = vec3(0.0);
    vec3 g_d = vec3(0.0);
    uint cam = pixel[2u * ray];
    uvec2 range = rays[ray];
    uint end = min(range.x + range.y, pc.n_samples);
    vec3 inv = vec3(pc.inv_x, pc.inv_y, pc.inv_z);
    for (uint i = range.x; i < end; ++i) {
        vec3 g = vec3(d_positions[3u * i], d_positions[3u * i + 1u], d_positions[3u * i + 2u]) * inv;
        g_o += g;
        g_d += t[i] * g;
    }
    vec3 d_omega = vec3(0.0);
    if (cam < pc.n_cameras) {
        uint p = 6u * cam;
        vec3 omega = vec3(poses[p], poses[p + 1u], poses[p + 2u]);
        uint r3 = 3u * ray;
        vec3 d = vec3(direction[r3], direction[r3 + 1u], direction[r3 + 2u]);
        vec3 d_v;
        se3_apply_backward(omega, vec3(0.0), d, g_d, d_omega, d_v);
    } else {
        g_o = vec3(0.0);
    }
    uint q = 6u * ray;
    ray_grads[q] = d_omega.x;
    ray_grads[q + 1u] = d_omega.y;
    ray_grads[q + 2u] = d_omega.z;
    ray_grads[q + 3u] = g_o.x;
    ray_grads[q + 4u] = g_o.y;
    ray_grads[q + 5u] = g_o.z;
}

void per_camera(uint cam) {
    vec3 a = vec3(0.0);
    vec3 b = vec3(0.0);
    for (uint r = 0u; r < pc.n_rays; ++r) {
        if (pixel[2u * r] == cam) {
            uint q = 6u * r;
            a += vec3(ray_grads[q], ray_grads[q + 1u], ray_grads[q + 2u]);
            b += vec3(ray_grads[q + 3u], ray_grads[q + 4u], ray_grads[q + 5u]);
        }
    }
    uint p = 6u * cam;
    d_poses[p] = a.x;
    d_poses[p + 1u] = a.y;
    d_poses[p + 2u] = a.z;
    d_poses[p + 3u] = b.x;
    d_poses[p + 4u] = b.y;
    d_poses[p + 5u] = b.z;
}

void main() {
    uint id = gl_GlobalInvocationID.x;
    if (pc.pass == 0u) {
        if (id < pc.n_rays) {
            per_ray(id);
        }
    } else if (id < pc.n_cameras) {
        per_camera(id);
    }
}
