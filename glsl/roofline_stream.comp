#version 460
// roofline_stream: streaming bandwidth, y = a * x over storage buffers.
// Bindings: 0 x [n] f32, 1 y [n] f32. Mapping: one invocation per 4 floats (vec4),
// exact dispatch (no bounds branch). Bytes moved: 8 per float.
// Oracle: none (a microbenchmark); the host checks y = a x.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(std430, set = 0, binding = 0) readonly buffer X { vec4 x[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Y { vec4 y[]; };
layout(push_constant) uniform Push { float a; } pc;

void main() {
    uint i = gl_GlobalInvocationID.x;
    y[i] = pc.a * x[i];
}
