#version 460
// vk_uniform_texel_read: a test kernel for the framework's uniform-buffer and
// uniform-texel-buffer bindings (tests/vk_framework.rs).
// Bindings: 0 u [N_UNIFORM] vec4 (uniform buffer, std140), 1 t [n] vec2
// (uniform texel buffer, R32G32_SFLOAT), 2 out [n] vec4.
// Mapping: one invocation per element i < n:
//   out[i] = vec4(u[i % N_UNIFORM].xy + t[i], 2 u[i % N_UNIFORM].zw).
// Oracle: the test computes the same on the CPU.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint N_UNIFORM = 64;
layout(push_constant) uniform Push { uint n; } pc;
layout(std140, set = 0, binding = 0) uniform U { vec4 u[N_UNIFORM]; };
layout(set = 0, binding = 1) uniform samplerBuffer t;
layout(std430, set = 0, binding = 2) writeonly buffer Out { vec4 y[]; };
void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= pc.n) {
        return;
    }
    vec4 a = u[i % N_UNIFORM];
    vec2 b = texelFetch(t, int(i)).xy;
    y[i] = vec4(a.xy + b, 2.0 * a.zw);
}
