#version 460
// field_glue_backward_lane: field_glue_backward.comp for CPU drivers such as
// lavapipe, in the form of field_glue_lane.comp: rows read as 4-float texels,
// gradients written one vec4 per quad through the opaque shuffle, no branch
// (the quad loops have specialization-constant bounds and fold away). NS and
// ND are multiples of 4, at most 32.
// Bindings: 0 density_out [S, ND] f32 (R32G32B32A32_SFLOAT texels), 1 d_sigma
//           [S] f32 (R32_SFLOAT texels), 2 d_color_in [S, NC] f32
//           (R32G32B32A32_SFLOAT texels), 3 d_density_out [S, ND] f32 (written),
//           4 d_sh [S, NS] f32 (written when WRITE_SH).
// Spec: as field_glue_backward.comp (3 NS, 4 ND, 5 DENSITY_FIRST,
//       6 ACTIVATION, 7 WRITE_SH, 8 NA: NC = NS + ND + NA, NA a multiple of 4).
// Mapping: one invocation per sample; surplus invocations of the last
// workgroup redo sample S-1 and store the same values.
// Oracle: src/oracle/field_glue.rs (field_glue_backward).
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint NS = 16;
layout(constant_id = 4) const uint ND = 16;
layout(constant_id = 5) const bool DENSITY_FIRST = false;
layout(constant_id = 6) const uint ACTIVATION = 0;
layout(constant_id = 7) const bool WRITE_SH = false;
layout(constant_id = 8) const uint NA = 0;
const uint NC = NS + ND + NA;
const uint SH_QUAD = DENSITY_FIRST ? ND / 4u : 0u;
const uint DENSITY_QUAD = DENSITY_FIRST ? 0u : NS / 4u;
const float CLAMP = 15.0;

#include "opaque.glsl"

layout(set = 0, binding = 0) uniform samplerBuffer density_out;
layout(set = 0, binding = 1) uniform samplerBuffer d_sigma;
layout(set = 0, binding = 2) uniform samplerBuffer d_color_in;
layout(std430, set = 0, binding = 3) writeonly buffer DDensityOut { vec4 d_density_out[]; };
layout(std430, set = 0, binding = 4) writeonly buffer DSh { vec4 d_sh[]; };

layout(push_constant) uniform Push {
    uint n;
    uint zero; // 0 at run time: the opaque shuffle's index offset
} pc;

#define DCIN(quad) texelFetch(d_color_in, int(s * (NC / 4u) + (quad)))
// Quad k >= 1 of the density gradient and quad k of the SH gradient: copies.
#define DENSITY_QUAD_COPY(k) \
    if ((k) < ND / 4u) { \
        d_density_out[s * (ND / 4u) + (k)] = opaque_store_value(DCIN(DENSITY_QUAD + (k)), pc.zero); \
    }
#define SH_QUAD_COPY(k) \
    if (WRITE_SH && (k) < NS / 4u) { \
        d_sh[s * (NS / 4u) + (k)] = opaque_store_value(DCIN(SH_QUAD + (k)), pc.zero); \
    }

void main() {
    uint s = min(gl_GlobalInvocationID.x, pc.n - 1u);
    float x = texelFetch(density_out, int(s * (ND / 4u))).x;
    float deriv;
    if (ACTIVATION == 1u) {
        deriv = (x >= -CLAMP && x <= CLAMP) ? exp(x) : 0.0;
    } else {
        deriv = exp(clamp(x, -CLAMP, CLAMP));
    }
    vec4 q0 = DCIN(DENSITY_QUAD);
    q0.x = q0.x + texelFetch(d_sigma, int(s)).x * deriv;
    d_density_out[s * (ND / 4u)] = opaque_store_value(q0, pc.zero);
    DENSITY_QUAD_COPY(1u) DENSITY_QUAD_COPY(2u) DENSITY_QUAD_COPY(3u)
    DENSITY_QUAD_COPY(4u) DENSITY_QUAD_COPY(5u) DENSITY_QUAD_COPY(6u) DENSITY_QUAD_COPY(7u)
    SH_QUAD_COPY(0u) SH_QUAD_COPY(1u) SH_QUAD_COPY(2u) SH_QUAD_COPY(3u)
    SH_QUAD_COPY(4u) SH_QUAD_COPY(5u) SH_QUAD_COPY(6u) SH_QUAD_COPY(7u)
}
