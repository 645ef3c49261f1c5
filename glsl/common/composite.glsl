// composite.glsl: per-sample opacity and the photometric losses, shared by
// composite.comp and composite_backward.comp. Oracle: src/oracle/composite.rs
// (sample_alpha, loss_value, loss_grad).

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
