// adam_step.glsl: one Adam update (src/oracle/adam.rs, adam) of parameter p
// with raw gradient `raw`, moments m and v, for scalars (adam.comp) and for 4
// parameters at a time (adam_lane.comp). The including kernel declares the
// push block `pc` of adam.comp's layout first.
#ifndef ADAM_STEP_GLSL
#define ADAM_STEP_GLSL

#define ADAM_STEP_DEF(T) \
    void adam_step(T raw, inout T p, inout T m, inout T v) { \
        T g = raw * pc.grad_scale + pc.l2 * p; \
        m = pc.beta1 * m + (1.0 - pc.beta1) * g; \
        v = pc.beta2 * v + (1.0 - pc.beta2) * (g * g); \
        T m_hat = m / pc.bias1; \
        T v_hat = v / pc.bias2; \
        p = p - pc.lr * m_hat / (sqrt(v_hat) + pc.epsilon); \
    }
ADAM_STEP_DEF(float)
ADAM_STEP_DEF(vec4)

#endif
