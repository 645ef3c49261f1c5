// roofline_fma_body.glsl: body of the multiply-add ceiling microkernels
// (glsl/roofline_fma*.comp). The including file defines ACC (8, 12 or 16
// independent accumulators) and ROUNDS(X) (X repeated 4096 / ACC times), so
// every variant does 8192 flop per invocation: enough that the fixed cost of
// an invocation (index, final sum, the store's lane loop, lavapipe's loop over
// the workgroup) stays under 5% of its time; at 2048 flop it was ~20% and the
// ceiling read 148 instead of ~180 GFLOP/s on a Zen 2. How many accumulators keep the
// multiply and add units busy without spilling depends on the CPU's vector
// registers (16 ymm on AVX2, 32 with AVX-512), so the roofline times them all
// and reports the best.
// Bindings: 0 out [invocations] f32 (one value per invocation, so nothing is dead code).
// Mapping: one invocation per element; straight-line code: no loop, no branch,
// no bounds check (the host dispatches exact multiples).
// Oracle: none (a microbenchmark); the host checks the result is finite.
#include "roofline.glsl"
#include "opaque.glsl"
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(std430, set = 0, binding = 0) writeonly buffer Out { float y[]; };
layout(push_constant) uniform Push { float m; float c; uint zero; } pc;

void main() {
    uint i = gl_GlobalInvocationID.x;
    float x = float(i & 1023u) * 1e-3;
    float m = pc.m, c = pc.c;
    float a0 = x, a1 = x + 0.1, a2 = x + 0.2, a3 = x + 0.3, a4 = x + 0.4, a5 = x + 0.5,
          a6 = x + 0.6, a7 = x + 0.7;
#if ACC >= 12
    float a8 = x + 0.8, a9 = x + 0.9, a10 = x + 1.0, a11 = x + 1.1;
#endif
#if ACC >= 16
    float a12 = x + 1.2, a13 = x + 1.3, a14 = x + 1.4, a15 = x + 1.5;
#endif
#define ROUND8 a0 = a0 * m + c; a1 = a1 * m + c; a2 = a2 * m + c; a3 = a3 * m + c; \
    a4 = a4 * m + c; a5 = a5 * m + c; a6 = a6 * m + c; a7 = a7 * m + c;
#if ACC == 8
#define ROUND ROUND8
#elif ACC == 12
#define ROUND ROUND8 a8 = a8 * m + c; a9 = a9 * m + c; a10 = a10 * m + c; a11 = a11 * m + c;
#else
#define ROUND ROUND8 a8 = a8 * m + c; a9 = a9 * m + c; a10 = a10 * m + c; a11 = a11 * m + c; \
    a12 = a12 * m + c; a13 = a13 * m + c; a14 = a14 * m + c; a15 = a15 * m + c;
#endif
    ROUNDS(ROUND)
    float sum = ((a0 + a1) + (a2 + a3)) + ((a4 + a5) + (a6 + a7));
#if ACC >= 12
    sum += (a8 + a9) + (a10 + a11);
#endif
#if ACC >= 16
    sum += (a12 + a13) + (a14 + a15);
#endif
    y[i] = opaque_store_value(sum, pc.zero);
}
