#version 460
// roofline_fma8: the multiply-add ceiling with 8 independent accumulators x 512
// rounds (fits 16 vector registers). Body and contract: glsl/common/roofline_fma_body.glsl.
#extension GL_GOOGLE_include_directive : require
#define ACC 8
#define ROUNDS(X) REP256(X) REP256(X)
#include "roofline_fma_body.glsl"
