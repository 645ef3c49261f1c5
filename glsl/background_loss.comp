#version 460
// background_loss: Nerfies' background regulariser, static points stay
// put: per point, r2 = |x' - x|^2 (box units), loss = weight c^2 rho(r2)
// (glsl/common/geman_mcclure.glsl), d x' = d loss / d r2 * 2 (x' - x).
// Bindings: 0 points [rows, 3] f32 (the static points, unwarped), 1 warped
//           [rows, 3] f32 (their warps), both read at rows first ..
//           first + b, 2 loss [b] f32 (written), 3 d_warped [rows, 3] f32
//           (written at the same rows only).
// Push: first, b, c, weight.
// Mapping: one invocation per point, straight-line; surplus invocations of
// the last workgroup evaluate point b-1 and store nothing.
// Oracle: src/oracle/background_loss.rs (background_loss).
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Points { float points[]; };
layout(std430, set = 0, binding = 1) readonly buffer Warped { float warped[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Loss { float loss_out[]; };
layout(std430, set = 0, binding = 3) writeonly buffer DWarped { float d_warped[]; };

layout(push_constant) uniform Push {
    uint first;
    uint b;
    float c;
    float weight;
} pc;

#include "geman_mcclure.glsl"

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint k = min(gid, pc.b - 1u);
    uint o = 3u * (pc.first + k);
    vec3 x = vec3(points[o], points[o + 1u], points[o + 2u]);
    vec3 y = vec3(warped[o], warped[o + 1u], warped[o + 2u]);
    vec3 d = y - x;
    vec2 gm = geman_mcclure(dot(d, d), pc.c, pc.weight);
    vec3 g = (2.0 * gm.y) * d;
    if (gid < pc.b) {
        loss_out[k] = gm.x;
        d_warped[o] = g.x;
        d_warped[o + 1u] = g.y;
        d_warped[o + 2u] = g.z;
    }
}
