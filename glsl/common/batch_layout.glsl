// batch_layout.glsl: where float c of sample i (of n, `width` floats each) of a
// per-sample buffer lives, in the two layouts of src/kernels/mod.rs BatchLayout:
// rows [n, width], or quads [width / 4, n, 4] (width a multiple of 4). With
// `quads` a specialization constant the choice folds away.
#ifndef BATCH_LAYOUT_GLSL
#define BATCH_LAYOUT_GLSL

uint batch_index(bool quads, uint i, uint c, uint n, uint width) {
    return quads ? ((c >> 2) * n + i) * 4u + (c & 3u) : i * width + c;
}

#endif
