#version 460
// elastic_loss: Nerfies' elastic regulariser on finite-difference
// Jacobians of the warp, per probe, with its gradient to the warped points.
// Bindings: 0 warped [rows, 3] f32 (read: rows first .. first + 4 m, probe
//           j's four points w0..w3 at rows first + 4 j ..: the warps of
//           x, x + h e_x, x + h e_y, x + h e_z), 1 loss [m] f32 (written),
//           2 d_warped [rows, 3] f32 (written at the same rows only).
// Push: first, m, h (box units), c (Geman-McClure scale), weight.
// Per probe: J[:, k] = (w_{k+1} - w0) / h; the eigenvalues lambda_i of
// J^T J (glsl/common/sym3_eigen.glsl), clamped below at
// ELASTIC_LAMBDA_FLOOR; r2 = 1/4 sum_i log^2 lambda_i (the squared log
// singular values); loss = weight c^2 rho(r2) (glsl/common/geman_mcclure.glsl);
// d r2 / d J = J M, M = V diag(log lambda_i / lambda_i) V^T (0 for a
// clamped lambda); d w_{k+1} = d loss / d J[:, k] / h, d w0 = -sum of them.
// Mapping: one invocation per probe, straight-line; surplus invocations of
// the last workgroup evaluate probe m-1 and store nothing.
// Oracle: src/oracle/elastic_loss.rs (elastic_loss).
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Warped { float warped[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Loss { float loss_out[]; };
layout(std430, set = 0, binding = 2) writeonly buffer DWarped { float d_warped[]; };

layout(push_constant) uniform Push {
    uint first;
    uint m;
    float h;
    float c;
    float weight;
} pc;

#include "geman_mcclure.glsl"
#include "sym3_eigen.glsl"

// The floor on J^T J's eigenvalues (singular values >= 1e-3): above f32's
// eigenvalue noise for |J| of order 1 (src/oracle/elastic_loss.rs).
const float ELASTIC_LAMBDA_FLOOR = 1e-6;

vec3 load(uint row) {
    return vec3(warped[3u * row], warped[3u * row + 1u], warped[3u * row + 2u]);
}

void store(uint row, vec3 v) {
    d_warped[3u * row] = v.x;
    d_warped[3u * row + 1u] = v.y;
    d_warped[3u * row + 2u] = v.z;
}

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint j = min(gid, pc.m - 1u);
    uint base = pc.first + 4u * j;
    vec3 w0 = load(base);
    float inv_h = 1.0 / pc.h;
    mat3 jac = mat3((load(base + 1u) - w0) * inv_h, (load(base + 2u) - w0) * inv_h,
                    (load(base + 3u) - w0) * inv_h);
    vec3 diag = vec3(dot(jac[0], jac[0]), dot(jac[1], jac[1]), dot(jac[2], jac[2]));
    vec3 off = vec3(dot(jac[0], jac[1]), dot(jac[0], jac[2]), dot(jac[1], jac[2]));
    mat3 v;
    vec3 lambda = sym3_eigen(diag, off, v);
    vec3 clamped = max(lambda, vec3(ELASTIC_LAMBDA_FLOOR));
    vec3 lg = log(clamped);
    float r2 = 0.25 * dot(lg, lg);
    vec3 mdiag = mix(vec3(0.0), lg / clamped, greaterThanEqual(lambda, vec3(ELASTIC_LAMBDA_FLOOR)));
    mat3 big_m = v * mat3(mdiag.x, 0.0, 0.0, 0.0, mdiag.y, 0.0, 0.0, 0.0, mdiag.z) * transpose(v);
    vec2 gm = geman_mcclure(r2, pc.c, pc.weight);
    // Column k: d loss / d J[:, k], over h.
    mat3 g = (gm.y * inv_h) * (jac * big_m);
    if (gid < pc.m) {
        loss_out[j] = gm.x;
        store(base, -(g[0] + g[1] + g[2]));
        store(base + 1u, g[0]);
        store(base + 2u, g[1]);
        store(base + 3u, g[2]);
    }
}
