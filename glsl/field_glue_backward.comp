#version 460
// field_glue_backward: backward of glsl/field_glue.comp.
// Bindings: 0 density_out [S, ND] f32 (the forward's input; column 0 read),
//           1 d_sigma [S] f32 (read), 2 d_color_in [S, NC] f32 (read),
//           3 d_density_out [S, ND] f32 (written),
//           4 d_sh [S, NS] f32 (written only when WRITE_SH; otherwise never
//             touched, and the host binds any buffer there).
// Push: n (= S).
// Spec: 3 NS, 4 ND, 5 DENSITY_FIRST, 6 ACTIVATION, 8 NA as in field_glue.comp
//       (NC = NS + ND + NA; the code columns' gradient is not read here:
//       glsl/appearance_backward.comp sums it per ray); 7 WRITE_SH.
// Math: d_density_out[s, k] = d_color_in[s, DENSITY_COL + k], plus in column 0
//   d_sigma[s] * dsigma/dx with x = density_out[s, 0] and
//   dsigma/dx = exp(clamp(x, -15, 15))            (ACTIVATION 0, trunc_exp:
//                 instant-ngp's network_to_density_derivative), or
//   dsigma/dx = exp(x) if -15 <= x <= 15, else 0  (ACTIVATION 1, the exact
//                 derivative of the clamped exp).
//   d_sh[s, k] = d_color_in[s, SH_COL + k].
// Mapping: one invocation per sample; surplus invocations redo sample S-1 and
// store nothing. Oracle: src/oracle/field_glue.rs (field_glue_backward).

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint NS = 16;
layout(constant_id = 4) const uint ND = 16;
layout(constant_id = 5) const bool DENSITY_FIRST = false;
layout(constant_id = 6) const uint ACTIVATION = 0;
layout(constant_id = 7) const bool WRITE_SH = false;
layout(constant_id = 8) const uint NA = 0;
const uint NC = NS + ND + NA;
const uint SH_COL = DENSITY_FIRST ? ND : 0u;
const uint DENSITY_COL = DENSITY_FIRST ? 0u : NS;
const float CLAMP = 15.0;

layout(std430, set = 0, binding = 0) readonly buffer DensityOut { float density_out[]; };
layout(std430, set = 0, binding = 1) readonly buffer DSigma { float d_sigma[]; };
layout(std430, set = 0, binding = 2) readonly buffer DColorIn { float d_color_in[]; };
layout(std430, set = 0, binding = 3) writeonly buffer DDensityOut { float d_density_out[]; };
layout(std430, set = 0, binding = 4) writeonly buffer DSh { float d_sh[]; };

layout(push_constant) uniform Push {
    uint n;
} pc;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint s = min(gid, pc.n - 1u);
    float x = density_out[s * ND];
    float deriv;
    if (ACTIVATION == 1u) {
        deriv = (x >= -CLAMP && x <= CLAMP) ? exp(x) : 0.0;
    } else {
        deriv = exp(clamp(x, -CLAMP, CLAMP));
    }
    float g0 = d_color_in[s * NC + DENSITY_COL] + d_sigma[s] * deriv;
    if (gid < pc.n) {
        uint o = s * NC;
        d_density_out[s * ND] = g0;
        for (uint k = 1u; k < ND; ++k) {
            d_density_out[s * ND + k] = d_color_in[o + DENSITY_COL + k];
        }
        if (WRITE_SH) {
            for (uint k = 0u; k < NS; ++k) {
                d_sh[s * NS + k] = d_color_in[o + SH_COL + k];
            }
        }
    }
}
