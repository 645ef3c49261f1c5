#version 460
// ray_batch: a batch of training rays drawn over the training images (an
// image uniformly, then a pixel of it uniformly; images may differ in size),
// with their target colours.
// Bindings: 0 cameras [n_images] CameraParams (glsl/common/camera.glsl, read),
//           1..4 images: chunks of whole images, 8-bit RGBA packed one u32 per
//             pixel (r | g << 8 | b << 16 | a << 24), rows top to bottom;
//             image i is cameras[i].image = (w, h, chunk, first word): its
//             w h words start at that word of that chunk (unused chunk
//             bindings alias chunk 0 and are never read),
//           5 origin [R, 3] f32, 6 direction [R, 3] f32 (unit, world space),
//           7 target [R, 3] f32 (rgb a + bg (1 - a)), 8 background [R, 3] f32,
//           9 pixel [R, 2] u32 (image index, y * w + x),
//           10 radius [R] f32 (the pixel's cone, camera_radius) (all written).
// Push: n_rays, seed, step, n_images, flags (bit 0: jitter, bit 1: random
//       background), bg (fixed background).
// Random numbers: key = H(H(H(seed) ^ step) ^ ray), draw k = H(key + k *
//   0x9E3779B9) with H the PCG hash (glsl/common/pcg.glsl). Draw 0: image =
//   mulhi(draw, n_images); 1: pixel = mulhi(draw, w h) with that image's w
//   and h, x = pixel % w, y = pixel / w; 2, 3: jitter (draw >> 8) / 2^24 in [0, 1)
//   (0.5 without jitter); 4, 5, 6: background r, g, b likewise.
// Mapping: one invocation per ray. Oracle: src/oracle/ray_batch.rs (ray_batch).
#include "camera.glsl"
#include "pcg.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Cameras { CameraParams cameras[]; };
layout(std430, set = 0, binding = 1) readonly buffer Image0 { uint image0[]; };
layout(std430, set = 0, binding = 2) readonly buffer Image1 { uint image1[]; };
layout(std430, set = 0, binding = 3) readonly buffer Image2 { uint image2[]; };
layout(std430, set = 0, binding = 4) readonly buffer Image3 { uint image3[]; };
layout(std430, set = 0, binding = 5) writeonly buffer Origin { float origin[]; };
layout(std430, set = 0, binding = 6) writeonly buffer Direction { float direction[]; };
layout(std430, set = 0, binding = 7) writeonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 8) writeonly buffer Background { float background[]; };
layout(std430, set = 0, binding = 9) writeonly buffer Pixel { uint pixel[]; };
layout(std430, set = 0, binding = 10) writeonly buffer Radius { float radius[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    uint seed;
    uint step;
    uint n_images;
    uint flags;
    float bg_r;
    float bg_g;
    float bg_b;
} pc;

float unit_float(uint r) {
    return float(r >> 8u) * (1.0 / 16777216.0);
}

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray >= pc.n_rays) {
        return;
    }
    uint key = pcg_hash(pcg_hash(pcg_hash(pc.seed) ^ pc.step) ^ ray);
    uint image = below(draw(key, 0u), pc.n_images);
    CameraParams cam = cameras[image];
    uint width = cam.image.x;
    uint npix = width * cam.image.y;
    uint p = below(draw(key, 1u), npix);
    uint x = p % width;
    uint y = p / width;
    bool jitter = (pc.flags & 1u) != 0u;
    float jx = jitter ? unit_float(draw(key, 2u)) : 0.5;
    float jy = jitter ? unit_float(draw(key, 3u)) : 0.5;
    vec3 bg;
    if ((pc.flags & 2u) != 0u) {
        bg = vec3(unit_float(draw(key, 4u)), unit_float(draw(key, 5u)),
                  unit_float(draw(key, 6u)));
    } else {
        bg = vec3(pc.bg_r, pc.bg_g, pc.bg_b);
    }

    uint chunk = cam.image.z;
    uint word = cam.image.w + p;
    uint rgba;
    if (chunk == 0u) {
        rgba = image0[word];
    } else if (chunk == 1u) {
        rgba = image1[word];
    } else if (chunk == 2u) {
        rgba = image2[word];
    } else {
        rgba = image3[word];
    }
    float r = float(rgba & 255u) / 255.0;
    float g = float((rgba >> 8u) & 255u) / 255.0;
    float b = float((rgba >> 16u) & 255u) / 255.0;
    float a = float(rgba >> 24u) / 255.0;

    vec3 o;
    vec3 d;
    camera_ray(cam, float(x) + jx, float(y) + jy, o, d);

    uint o3 = 3u * ray;
    origin[o3 + 0u] = o.x;
    origin[o3 + 1u] = o.y;
    origin[o3 + 2u] = o.z;
    direction[o3 + 0u] = d.x;
    direction[o3 + 1u] = d.y;
    direction[o3 + 2u] = d.z;
    target[o3 + 0u] = r * a + bg.x * (1.0 - a);
    target[o3 + 1u] = g * a + bg.y * (1.0 - a);
    target[o3 + 2u] = b * a + bg.z * (1.0 - a);
    background[o3 + 0u] = bg.x;
    background[o3 + 1u] = bg.y;
    background[o3 + 2u] = bg.z;
    pixel[2u * ray + 0u] = image;
    pixel[2u * ray + 1u] = p;
    radius[ray] = camera_radius(cam, float(x) + jx, float(y) + jy, d);
}
