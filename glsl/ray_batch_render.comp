#version 460
// ray_batch_render: the rays of all pixels of one camera, for rendering and
// evaluation: pixel centres (x + 0.5, y + 0.5), no jitter, row-major.
// Bindings: 0 cameras [..] CameraParams (glsl/common/camera.glsl, read),
//           1 origin [R, 3] f32, 2 direction [R, 3] f32 (unit, world space),
//           3 radius [R] f32 (the pixel's cone, camera_radius) (all written).
// Push: camera (index into cameras), width, first_pixel, n_rays: ray r is
//       pixel p = first_pixel + r, x = p % width, y = p / width (so a large
//       image can be produced in slices).
// Mapping: one invocation per ray. Oracle: src/oracle/ray_batch.rs (render_rays).
#include "camera.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Cameras { CameraParams cameras[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Origin { float origin[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Direction { float direction[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Radius { float radius[]; };

layout(push_constant) uniform Push {
    uint camera;
    uint width;
    uint first_pixel;
    uint n_rays;
} pc;

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray >= pc.n_rays) {
        return;
    }
    uint p = pc.first_pixel + ray;
    uint x = p % pc.width;
    uint y = p / pc.width;
    vec3 o;
    vec3 d;
    CameraParams cam = cameras[pc.camera];
    camera_ray(cam, float(x) + 0.5, float(y) + 0.5, o, d);
    uint o3 = 3u * ray;
    origin[o3 + 0u] = o.x;
    origin[o3 + 1u] = o.y;
    origin[o3 + 2u] = o.z;
    direction[o3 + 0u] = d.x;
    direction[o3 + 1u] = d.y;
    direction[o3 + 2u] = d.z;
    radius[ray] = camera_radius(cam, float(x) + 0.5, float(y) + 0.5, d);
}
