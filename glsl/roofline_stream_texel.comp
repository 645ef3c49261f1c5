#version 460
// roofline_stream_texel: streaming bandwidth, y = a * x, in the form of the
// lane kernels for CPU drivers (adam_lane.comp): x read through a uniform
// texel buffer of 4-float texels (on lavapipe one vector load per lane), y
// stored as vec4 through the opaque shuffle.
// Bindings: 0 x [n] f32 (R32G32B32A32_SFLOAT texels), 1 y [n] f32.
// Mapping: one invocation per 4 floats, exact dispatch (no bounds branch).
// Bytes moved: 8 per float. Oracle: none (a microbenchmark); the host checks y = a x.
#extension GL_GOOGLE_include_directive : require
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
#include "opaque.glsl"
layout(set = 0, binding = 0) uniform samplerBuffer x;
layout(std430, set = 0, binding = 1) writeonly buffer Y { vec4 y[]; };
layout(push_constant) uniform Push { float a; uint zero; } pc;

void main() {
    uint i = gl_GlobalInvocationID.x;
    y[i] = opaque_store_value(pc.a * texelFetch(x, int(i)), pc.zero);
}
