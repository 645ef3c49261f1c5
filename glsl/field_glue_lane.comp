#version 460
// field_glue_lane: field_glue.comp's forward for CPU drivers such as lavapipe
// (see ../shared/LAVAPIPE.md): the rows are read as 4-float texels (one plain
// vector load per lane, where a storage-buffer load is a loop over the lanes
// with a bounds check each) and color_in is written one vec4 per quad
// through the opaque shuffle, in straight-line code (the quad loops below
// have specialization-constant bounds and fold away). NS, ND and NA are
// multiples of 4, at most 32.
// Bindings: 0 density_out [S, ND] f32 (R32G32B32A32_SFLOAT texels), 1 sh
//           [S, NS] f32 (the same), 2 sigma [S] f32 (written), 3 color_in
//           [S, NC] f32 (written), 4 sample_image [S] u32 (R32_UINT texels;
//           read when NA > 0), 5 codes [rows, NA] f32 (R32G32B32A32_SFLOAT
//           texels; read when NA > 0).
// Spec: as field_glue.comp (3 NS, 4 ND, 5 DENSITY_FIRST, 6 ACTIVATION,
//       8 NA): the code quads color_in[s, NS + ND + 4q ..] are the texels
//       sample_image[s] * NA / 4 + q of codes, one gather each.
// Mapping: one invocation per sample; surplus invocations of the last
// workgroup redo sample S-1 and store the same values (no branch).
// Oracle: src/oracle/field_glue.rs (field_glue_forward).
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint NS = 16;
layout(constant_id = 4) const uint ND = 16;
layout(constant_id = 5) const bool DENSITY_FIRST = false;
layout(constant_id = 6) const uint ACTIVATION = 0;
layout(constant_id = 8) const uint NA = 0;
const uint NC = NS + ND + NA;
const uint CODE_QUAD = (NS + ND) / 4u;
const uint SH_QUAD = DENSITY_FIRST ? ND / 4u : 0u;
const uint DENSITY_QUAD = DENSITY_FIRST ? 0u : NS / 4u;
const float CLAMP = 15.0;

#include "opaque.glsl"

layout(set = 0, binding = 0) uniform samplerBuffer density_out;
layout(set = 0, binding = 1) uniform samplerBuffer sh;
layout(std430, set = 0, binding = 2) writeonly buffer Sigma { float sigma[]; };
layout(std430, set = 0, binding = 3) writeonly buffer ColorIn { vec4 color_in[]; };
layout(set = 0, binding = 4) uniform usamplerBuffer sample_image;
layout(set = 0, binding = 5) uniform samplerBuffer codes;

layout(push_constant) uniform Push {
    uint n;
    uint zero; // 0 at run time: the opaque shuffle's index offset
} pc;

#define COPY_QUAD(src, width, dst_quad, k) \
    if ((k) < (width) / 4u) { \
        color_in[s * (NC / 4u) + (dst_quad) + (k)] = \
            opaque_store_value(texelFetch(src, int(s * ((width) / 4u) + (k))), pc.zero); \
    }
#define COPY_ROW(src, width, dst_quad) \
    COPY_QUAD(src, width, dst_quad, 0u) COPY_QUAD(src, width, dst_quad, 1u) \
    COPY_QUAD(src, width, dst_quad, 2u) COPY_QUAD(src, width, dst_quad, 3u) \
    COPY_QUAD(src, width, dst_quad, 4u) COPY_QUAD(src, width, dst_quad, 5u) \
    COPY_QUAD(src, width, dst_quad, 6u) COPY_QUAD(src, width, dst_quad, 7u)
// Quad k of the sample's code (row `code_row` of codes, in quads).
#define CODE_QUAD_COPY(k) \
    if ((k) < NA / 4u) { \
        color_in[s * (NC / 4u) + CODE_QUAD + (k)] = \
            opaque_store_value(texelFetch(codes, int(code_row + (k))), pc.zero); \
    }

void main() {
    uint s = min(gl_GlobalInvocationID.x, pc.n - 1u);
    float x = texelFetch(density_out, int(s * (ND / 4u))).x;
    float xa = ACTIVATION == 1u ? clamp(x, -CLAMP, CLAMP) : x;
    sigma[s] = opaque_store_value(exp(xa), pc.zero);
    COPY_ROW(sh, NS, SH_QUAD)
    COPY_ROW(density_out, ND, DENSITY_QUAD)
    uint code_row = NA > 0u ? texelFetch(sample_image, int(s)).x * (NA / 4u) : 0u;
    CODE_QUAD_COPY(0u) CODE_QUAD_COPY(1u) CODE_QUAD_COPY(2u) CODE_QUAD_COPY(3u)
    CODE_QUAD_COPY(4u) CODE_QUAD_COPY(5u) CODE_QUAD_COPY(6u) CODE_QUAD_COPY(7u)
}
