#version 460
// roofline_fma12: the multiply-add ceiling with 12 independent accumulators x
// 341 rounds (+ 4 accumulators' worth). Body and contract: glsl/common/roofline_fma_body.glsl.
#extension GL_GOOGLE_include_directive : require
#define ACC 12
#define ROUNDS(X) REP256(X) REP64(X) REP16(X) REP4(X) X
#include "roofline_fma_body.glsl"
