// composite.glsl: per-sample opacity and the photometric losses, shared by
// composite.comp and composite_backward.comp. Oracle: src/oracle/composite.rs
// (sample_alpha, median_step, loss_value, loss_grad).

#ifndef VKNERF_COMPOSITE_GLSL
#define VKNERF_COMPOSITE_GLSL

// Loss kinds (push constant `loss_kind`): per channel r = C - target,
// L2: r^2, Huber(delta): 0.5 r^2 if |r| <= delta else delta (|r| - 0.5 delta).
const uint LOSS_L2 = 0u;
const uint LOSS_HUBER = 1u;

// alpha = 1 - exp(-sigma dt): the opacity of a sample of density sigma >= 0
// over a step of length dt.
float sample_alpha(float sigma, float dt) {
    return 1.0 - exp(-(sigma * dt));
}

// Median depth, one sample at a time: the accumulated weight grows from
// `acc_before` to `acc` over this sample; the sample at which it first
// reaches 0.5 gives the median its t (the weights are >= 0, so that happens
// at most once per ray). Written as a select, no branch.
float median_step(float median, float acc_before, float acc, float t) {
    return (acc_before < 0.5 && acc >= 0.5) ? t : median;
}

// One sample of density sigma and colour rgb, over a step dt at distance t,
// composited onto a ray's state: transmittance T, colour c, depth (sum w t),
// opacity acc and median depth. The order of operations of the oracle's
// composite_forward; used by every kernel that composites (composite_round,
// render_fused).
void composite_sample(inout float T, inout vec3 c, inout float depth, inout float acc,
                      inout float median, float sigma, vec3 rgb, float dt, float t) {
    float alpha = sample_alpha(sigma, dt);
    float w = T * alpha;
    c.r += w * rgb.r;
    c.g += w * rgb.g;
    c.b += w * rgb.b;
    depth += w * t;
    float acc_before = acc;
    acc += w;
    median = median_step(median, acc_before, acc, t);
    T *= 1.0 - alpha;
}

// Loss of one channel's residual r (unscaled).
float loss_value(uint kind, float r, float delta) {
    if (kind == LOSS_HUBER) {
        float a = abs(r);
        return a <= delta ? 0.5 * r * r : delta * (a - 0.5 * delta);
    }
    return r * r;
}

// d loss_value / d r (unscaled).
float loss_grad(uint kind, float r, float delta) {
    if (kind == LOSS_HUBER) {
        return clamp(r, -delta, delta);
    }
    return 2.0 * r;
}

#endif
