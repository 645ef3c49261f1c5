// camera.glsl: the per-image camera of the ray kernels and its pixel-to-ray
// math, mirroring src/data/camera.rs (Camera::ray) in f32.
// Struct (std430, 112 bytes; built on the host by CameraParams::from_camera in
// src/oracle/ray_batch.rs):
//   row0, row1, row2: the first three rows of c2w (rotation | translation),
//   intr: (fx, fy, cx, cy) in pixels,
//   dist: (k1, k2, p1, p2), OpenCV radial-tangential; all zero = pinhole,
//   image: (width, height, chunk, first word): the image's size, and where
//     its packed pixels start among the training images (ray_batch.comp),
//   ndc: (near, fx_ndc, fy_ndc, unused): near > 0 turns every ray into
//     normalised device coordinates (forward-facing scenes; see camera_ray).
// Conventions (camera.rs): OpenGL camera looking down -Z; pixel (i, j) covers
// [i, i+1) x [j, j+1); u = (x - cx) / fx, v = (y - cy) / fy with v down;
// camera-space direction (u, -v, -1) after undistortion.
// Cones (Mip-NeRF): camera_radius, the pixel's footprint.
// Oracle: src/oracle/ray_batch.rs (camera_ray, undistort, camera_radius).

struct CameraParams {
    vec4 row0;
    vec4 row1;
    vec4 row2;
    vec4 intr;
    vec4 dist;
    uvec4 image;
    vec4 ndc;
};

// Distortion::distort: r2 = u^2 + v^2, radial = k1 r2 + k2 r2^2,
// u' = u + u radial + 2 p1 u v + p2 (r2 + 2 u^2),
// v' = v + v radial + 2 p2 u v + p1 (r2 + 2 v^2).
vec2 camera_distort(vec4 k, float u, float v) {
    float r2 = u * u + v * v;
    float radial = k.x * r2 + k.y * r2 * r2;
    return vec2(u + u * radial + 2.0 * k.z * u * v + k.w * (r2 + 2.0 * u * u),
                v + v * radial + 2.0 * k.w * u * v + k.z * (r2 + 2.0 * v * v));
}

// Distortion::undistort: Newton's method with the analytic Jacobian, at most
// 100 iterations from the distorted point, stopping on a singular Jacobian or
// a step below 1e-14 (the same iteration and stopping rules as camera.rs, in
// f32 instead of f64).
vec2 camera_undistort(vec4 k, float ud, float vd) {
    float u = ud;
    float v = vd;
    for (uint it = 0u; it < 100u; ++it) {
        vec2 f = camera_distort(k, u, v);
        float eu = f.x - ud;
        float ev = f.y - vd;
        float r2 = u * u + v * v;
        float radial = k.x * r2 + k.y * r2 * r2;
        float dr = k.x + 2.0 * k.y * r2;
        float j00 = 1.0 + radial + 2.0 * u * u * dr + 2.0 * k.z * v + 6.0 * k.w * u;
        float j01 = 2.0 * u * v * dr + 2.0 * k.z * u + 2.0 * k.w * v;
        float j10 = 2.0 * u * v * dr + 2.0 * k.w * v + 2.0 * k.z * u;
        float j11 = 1.0 + radial + 2.0 * v * v * dr + 2.0 * k.w * u + 6.0 * k.z * v;
        float det = j00 * j11 - j01 * j10;
        if (abs(det) < 1e-12 || isnan(det) || isinf(det)) {
            break;
        }
        float du = (j11 * eu - j01 * ev) / det;
        float dv = (-j10 * eu + j00 * ev) / det;
        u -= du;
        v -= dv;
        if (abs(du) < 1e-14 && abs(dv) < 1e-14) {
            break;
        }
    }
    return vec2(u, v);
}

// NeRF's ndc_rays (oracle: ndc_ray): the ray moved to the near plane
// z = -near, then o' = (-fx_ndc ox / oz, -fy_ndc oy / oz, 1 + 2 near / oz),
// d' = (-fx_ndc (dx / dz - ox / oz), -fy_ndc (dy / dz - oy / oz),
// -2 near / oz), and d' normalised (so steps along it are NDC lengths). A
// direction with dz > -1e-6 (not looking down -Z) counts as dz = -1e-6.
void ndc_ray(vec4 ndc, inout vec3 o, inout vec3 d) {
    float near = ndc.x;
    float dz = min(d.z, -1e-6);
    float t = -(near + o.z) / dz;
    float ox = o.x + t * d.x;
    float oy = o.y + t * d.y;
    float oz = -near;
    float rx = ox / oz;
    float ry = oy / oz;
    float ex = -ndc.y * (d.x / dz - rx);
    float ey = -ndc.z * (d.y / dz - ry);
    float ez = -2.0 * near / oz;
    o = vec3(-ndc.y * rx, -ndc.z * ry, 1.0 + 2.0 * near / oz);
    float len = sqrt(ex * ex + ey * ey + ez * ez);
    d = vec3(ex / len, ey / len, ez / len);
}

// Camera::ray at the continuous pixel position (x, y): origin = c2w
// translation, direction = normalize(R (u, -v, -1)); then NDC when the
// camera carries it.
void camera_ray(CameraParams c, float x, float y, out vec3 origin, out vec3 dir) {
    float u = (x - c.intr.z) / c.intr.x;
    float v = (y - c.intr.w) / c.intr.y;
    if (c.dist != vec4(0.0)) {
        vec2 uv = camera_undistort(c.dist, u, v);
        u = uv.x;
        v = uv.y;
    }
    float dx = u;
    float dy = -v;
    float dz = -1.0;
    float wx = c.row0.x * dx + c.row0.y * dy + c.row0.z * dz;
    float wy = c.row1.x * dx + c.row1.y * dy + c.row1.z * dz;
    float wz = c.row2.x * dx + c.row2.y * dy + c.row2.z * dz;
    float len = sqrt(wx * wx + wy * wy + wz * wz);
    origin = vec3(c.row0.w, c.row1.w, c.row2.w);
    dir = vec3(wx / len, wy / len, wz / len);
    if (c.ndc.x > 0.0) {
        ndc_ray(c.ndc, origin, dir);
    }
}

// Mip-NeRF's cone through a pixel (Barron et al. 2021, section 3.1): the base
// radius per unit distance along the unit direction `dir` (camera_ray's at
// (x, y)), 2 / sqrt(12) times the distance between `dir` and the unit
// direction one pixel to the right, at (x + 1, y): a disc of the pixel's
// footprint variance. The cone's radius at distance t is t times this. NDC
// rays (forward-facing scenes) get it between their NDC directions.
float camera_radius(CameraParams c, float x, float y, vec3 dir) {
    vec3 o1;
    vec3 d1;
    camera_ray(c, x + 1.0, y, o1, d1);
    float ex = d1.x - dir.x;
    float ey = d1.y - dir.y;
    float ez = d1.z - dir.z;
    return sqrt(ex * ex + ey * ey + ez * ez) * 0.57735026918962576;
}
