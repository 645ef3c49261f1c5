#version 460
// roofline_fma: the device's multiply-add ceiling, 16 independent accumulators
// x 256 rounds. Body and contract: glsl/common/roofline_fma_body.glsl.
#extension GL_GOOGLE_include_directive : require
#define ACC 16
#define ROUNDS(X) REP256(X)
#include "roofline_fma_body.glsl"
