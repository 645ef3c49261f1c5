#version 460
// field_glue: the glue between Instant-NGP's density MLP and colour MLP
// (tiny-cuda-nn's NerfNetwork), forward.
// Bindings: 0 density_out [S, ND] f32 (the density MLP's output, read),
//           1 sh [S, NS] f32 (direction encoding, read),
//           2 sigma [S] f32 (written),
//           3 color_in [S, NC] f32 (written; the colour MLP's input),
//           4 sample_image [S] u32 (each sample's row of codes; read when NA > 0),
//           5 codes [rows, NA] f32 (the appearance codes; read when NA > 0).
// Push: n (= S).
// Spec: 3 NS (SH width), 4 ND (density output width), 5 DENSITY_FIRST
//       (false: color_in = [sh | density_out]; true: [density_out | sh], the
//       order of tiny-cuda-nn's NerfNetwork), 6 ACTIVATION (0: trunc_exp as
//       instant-ngp, sigma = exp(x); 1: clamped exp, sigma = exp(clamp(x,
//       -15, 15))), with x = density_out[s, 0]. Column 0 of density_out is
//       copied into color_in too, as NerfNetwork does (its density output is a
//       slice of the colour network's input). 8 NA (appearance code width; 0:
//       none, and bindings 4 and 5 are never read): NC = NS + ND + NA, and
//       color_in[s, NS + ND + k] = codes[sample_image[s] * NA + k].
// Mapping: one invocation per sample; surplus invocations of the last
// workgroup redo sample S-1 and store nothing.
// Oracle: src/oracle/field_glue.rs (field_glue_forward).

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint NS = 16;
layout(constant_id = 4) const uint ND = 16;
layout(constant_id = 5) const bool DENSITY_FIRST = false;
layout(constant_id = 6) const uint ACTIVATION = 0;
layout(constant_id = 8) const uint NA = 0;
const uint NC = NS + ND + NA;
const uint SH_COL = DENSITY_FIRST ? ND : 0u;
const uint DENSITY_COL = DENSITY_FIRST ? 0u : NS;
const float CLAMP = 15.0;

layout(std430, set = 0, binding = 0) readonly buffer DensityOut { float density_out[]; };
layout(std430, set = 0, binding = 1) readonly buffer Sh { float sh[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Sigma { float sigma[]; };
layout(std430, set = 0, binding = 3) writeonly buffer ColorIn { float color_in[]; };
layout(std430, set = 0, binding = 4) readonly buffer SampleImage { uint sample_image[]; };
layout(std430, set = 0, binding = 5) readonly buffer Codes { float codes[]; };

layout(push_constant) uniform Push {
    uint n;
} pc;

void main() {
    uint gid = gl_GlobalInvocationID.x;
    uint s = min(gid, pc.n - 1u);
    float x = density_out[s * ND];
    float xa = ACTIVATION == 1u ? clamp(x, -CLAMP, CLAMP) : x;
    float sg = exp(xa);
    if (gid < pc.n) {
        sigma[s] = sg;
        uint o = s * NC;
        for (uint k = 0u; k < NS; ++k) {
            color_in[o + SH_COL + k] = sh[s * NS + k];
        }
        for (uint k = 0u; k < ND; ++k) {
            color_in[o + DENSITY_COL + k] = density_out[s * ND + k];
        }
        if (NA > 0u) {
            uint row = sample_image[s] * NA;
            for (uint k = 0u; k < NA; ++k) {
                color_in[o + NS + ND + k] = codes[row + k];
            }
        }
    }
}
