#version 460
// pose_refine: each training ray corrected by its camera's learned pose
// (glsl/common/pose_refine.glsl: o' = o + tau, d' = exp(omega) d).
// Bindings: 0 poses [C, 6] f32 (omega, tau per camera, read),
//           1 pixel [R, 2] u32 (image index, pixel: the ray batch's, read),
//           2 origin [R, 3] f32, 3 direction [R, 3] f32 (the ray batch's,
//             read), 4 origin_out [R, 3] f32, 5 direction_out [R, 3] f32
//             (written).
// Push: n_rays (= R), n_cameras (= C; an image index at or past it leaves
//       the ray as it is).
// Mapping: one invocation per ray. Oracle: src/oracle/pose_refine.rs
// (pose_refine).
#extension GL_GOOGLE_include_directive : require
#include "pose_refine.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Poses { float poses[]; };
layout(std430, set = 0, binding = 1) readonly buffer Pixel { uint pixel[]; };
layout(std430, set = 0, binding = 2) readonly buffer Origin { float origin[]; };
layout(std430, set = 0, binding = 3) readonly buffer Direction { float direction[]; };
layout(std430, set = 0, binding = 4) writeonly buffer OriginOut { float origin_out[]; };
layout(std430, set = 0, binding = 5) writeonly buffer DirectionOut { float direction_out[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    uint n_cameras;
} pc;

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray >= pc.n_rays) {
        return;
    }
    uint r3 = 3u * ray;
    vec3 o = vec3(origin[r3], origin[r3 + 1u], origin[r3 + 2u]);
    vec3 d = vec3(direction[r3], direction[r3 + 1u], direction[r3 + 2u]);
    uint cam = pixel[2u * ray];
    if (cam < pc.n_cameras) {
        uint p = 6u * cam;
        vec3 omega = vec3(poses[p], poses[p + 1u], poses[p + 2u]);
        vec3 tau = vec3(poses[p + 3u], poses[p + 4u], poses[p + 5u]);
        pose_refine_ray(omega, tau, o, d);
    }
    origin_out[r3] = o.x;
    origin_out[r3 + 1u] = o.y;
    origin_out[r3 + 2u] = o.z;
    direction_out[r3] = d.x;
    direction_out[r3 + 1u] = d.y;
    direction_out[r3 + 2u] = d.z;
}
