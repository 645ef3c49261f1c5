#version 460
// se3_warp_backward: the warp's gradient with respect to the deformation
// MLP's output rows.
// Bindings: 0 positions [n, 3] f32, 1 params [n, stride] f32,
//           2 d_warped [n, 3] f32 (read), 3 d_params [n, stride] f32
//           (written: every column, zero past the 6 (SE3) or 3 used ones).
// Push: n, stride. Spec: 3 SE3.
// SE3: d_r, d_v from glsl/common/se3.glsl (se3_apply_backward) at
// u = x - 0.5. Translation: d_t = d_warped.
// Mapping: one invocation per point; surplus invocations of the last
// workgroup evaluate point n-1 and store nothing.
// Oracle: src/oracle/se3_warp.rs (se3_warp_backward).
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const bool SE3 = true;

layout(std430, set = 0, binding = 0) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 1) readonly buffer Params { float params[]; };
layout(std430, set = 0, binding = 2) readonly buffer DWarped { float d_warped[]; };
layout(std430, set = 0, binding = 3) writeonly buffer DParams { float d_params[]; };

layout(push_constant) uniform Push {
    uint n;
    uint stride;
} pc;

#include "se3.glsl"

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint i = min(gid, pc.n - 1u);
    vec3 g = vec3(d_warped[3u * i], d_warped[3u * i + 1u], d_warped[3u * i + 2u]);
    uint o = i * pc.stride;
    vec3 d_a = g;
    vec3 d_v = vec3(0.0);
    const uint used = SE3 ? 6u : 3u;
    if (SE3) {
        vec3 x = vec3(positions[3u * i], positions[3u * i + 1u], positions[3u * i + 2u]);
        vec3 r = vec3(params[o], params[o + 1u], params[o + 2u]);
        vec3 v = vec3(params[o + 3u], params[o + 4u], params[o + 5u]);
        se3_apply_backward(r, v, x - 0.5, g, d_a, d_v);
    }
    if (gid < pc.n) {
        d_params[o] = d_a.x;
        d_params[o + 1u] = d_a.y;
        d_params[o + 2u] = d_a.z;
        if (SE3) {
            d_params[o + 3u] = d_v.x;
            d_params[o + 4u] = d_v.y;
            d_params[o + 5u] = d_v.z;
        }
        for (uint k = used; k < pc.stride; ++k) {
            d_params[o + k] = 0.0;
        }
    }
}
