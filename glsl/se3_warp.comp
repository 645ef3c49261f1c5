#version 460
// se3_warp: the deformation field's output applied to each point (Nerfies'
// SE(3) field, or its translation ablation), forward.
// Bindings: 0 positions [n, 3] f32 (box units), 1 params [n, stride] f32
//           (the deformation MLP's output rows: r = 0..3, v = 3..6 for SE3,
//           t = 0..3 for the translation field), 2 warped [n, 3] f32
//           (written).
// Push: n, stride. Spec: 3 SE3 (true: SE(3), false: translation).
// SE3: x' = R (x - 0.5) + p + 0.5 (rotation about the box centre;
// glsl/common/se3.glsl). Translation: x' = x + t.
// Mapping: one invocation per point; surplus invocations of the last
// workgroup evaluate point n-1 and store nothing.
// Oracle: src/oracle/se3_warp.rs (se3_warp_forward).
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const bool SE3 = true;

layout(std430, set = 0, binding = 0) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 1) readonly buffer Params { float params[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Warped { float warped[]; };

layout(push_constant) uniform Push {
    uint n;
    uint stride;
} pc;

#include "se3.glsl"

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint i = min(gid, pc.n - 1u);
    vec3 x = vec3(positions[3u * i], positions[3u * i + 1u], positions[3u * i + 2u]);
    uint o = i * pc.stride;
    vec3 a = vec3(params[o], params[o + 1u], params[o + 2u]);
    vec3 y;
    if (SE3) {
        vec3 v = vec3(params[o + 3u], params[o + 4u], params[o + 5u]);
        y = se3_apply(a, v, x - 0.5) + 0.5;
    } else {
        y = x + a;
    }
    if (gid < pc.n) {
        warped[3u * i] = y.x;
        warped[3u * i + 1u] = y.y;
        warped[3u * i + 2u] = y.z;
    }
}
