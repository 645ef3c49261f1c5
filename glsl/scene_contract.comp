#version 460
// scene_contract: Mip-NeRF 360's scene contraction (with the L-infinity norm,
// as nerfstudio's nerfacto uses it with a hash grid) of sample positions, so
// a hash grid over a cube holds an unbounded scene: the scene box keeps its
// resolution, everything beyond it is squeezed into a shell around it.
// Bindings: 0 positions [S, 3] f32 (the march domain's [0,1]^3, read),
//           1 contracted [S, 3] f32 (the field's [0,1]^3, written).
// Push: n (= S), scale (2^cascades / inner: march-domain units to
//       half-sizes of the uncontracted box, `inner` scene boxes wide).
// Per sample (glsl/common/contract.glsl): y = scale (v - 0.5), the position
//   in half-sizes of the uncontracted box from its centre; m = max |y_k|;
//   c = y where m <= 1, else (2 - 1 / m) y / m (so |c|_inf < 2); the field
//   reads u = (c + 2) / 4.
// Mapping: one invocation per sample; surplus invocations of the last
// workgroup redo sample S-1 and store nothing. Oracle:
// src/oracle/scene_contract.rs.
#include "contract.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Contracted { float contracted[]; };

layout(push_constant) uniform Push {
    uint n;
    float scale;
} pc;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint s = min(gid, pc.n - 1u);
    vec3 v = vec3(positions[3u * s], positions[3u * s + 1u], positions[3u * s + 2u]);
    vec3 u = contract_to_field(v, pc.scale);
    if (gid < pc.n) {
        contracted[3u * s] = u.x;
        contracted[3u * s + 1u] = u.y;
        contracted[3u * s + 2u] = u.z;
    }
}
