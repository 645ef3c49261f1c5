// opaque_store_value: pass a value through a run-time-identity subgroup shuffle
// before storing it. On llvmpipe a value that is only stored is extracted lane
// by lane in the store loop, and LLVM may then recompute its whole single-use
// expression tree once per lane (8x the arithmetic); the shuffle, whose index
// the compiler cannot prove constant (`zero` is 0 at run time, from a push
// constant), keeps the value computed once as a vector. On GPUs it costs one
// shuffle. See ../shared/LAVAPIPE.md.
#extension GL_KHR_shader_subgroup_shuffle : require
#extension GL_KHR_shader_subgroup_basic : require

float opaque_store_value(float v, uint zero) {
    return subgroupShuffle(v, gl_SubgroupInvocationID ^ zero);
}
vec2 opaque_store_value(vec2 v, uint zero) {
    return subgroupShuffle(v, gl_SubgroupInvocationID ^ zero);
}
vec3 opaque_store_value(vec3 v, uint zero) {
    return subgroupShuffle(v, gl_SubgroupInvocationID ^ zero);
}
vec4 opaque_store_value(vec4 v, uint zero) {
    return subgroupShuffle(v, gl_SubgroupInvocationID ^ zero);
}
