//! Oracle of `glsl/adam.comp`: one Adam step, in the kernel's order of operations.

/// Adam's hyper-parameters (Kingma & Ba), with optional L2 regularisation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamConfig {
    /// Learning rate.
    pub learning_rate: f32,
    /// First-moment decay.
    pub beta1: f32,
    /// Second-moment decay.
    pub beta2: f32,
    /// Added to the denominator.
    pub epsilon: f32,
    /// L2 regularisation: `l2 * param` is added to the gradient.
    pub l2_reg: f32,
}

impl Default for AdamConfig {
    /// Instant-NGP's settings: lr 1e-2, betas 0.9 / 0.99, epsilon 1e-15.
    fn default() -> Self {
        AdamConfig {
            learning_rate: 1e-2,
            beta1: 0.9,
            beta2: 0.99,
            epsilon: 1e-15,
            l2_reg: 0.0,
        }
    }
}

/// Bias corrections `(1 - beta1^t, 1 - beta2^t)` for step `t >= 1`, in f64.
pub fn bias_corrections(cfg: &AdamConfig, step: u32) -> (f32, f32) {
    let t = step.max(1) as i32;
    (
        (1.0 - (cfg.beta1 as f64).powi(t)) as f32,
        (1.0 - (cfg.beta2 as f64).powi(t)) as f32,
    )
}

/// Updates `params`, `m` and `v` in place for step `step` (1-based).
/// `grads` is scaled by `grad_scale` first.
pub fn adam(
    cfg: &AdamConfig,
    step: u32,
    grad_scale: f32,
    params: &mut [f32],
    grads: &[f32],
    m: &mut [f32],
    v: &mut [f32],
) {
    adam_step(cfg, step, grad_scale, false, params, grads, m, v);
}

/// [`adam`] for sparse gradients (the kernel with `SPARSE`): a parameter
/// whose gradient is exactly zero keeps its value, `m` and `v` (tiny-cuda-nn
/// skips its non-matrix parameters, the hash table, the same way).
pub fn adam_sparse(
    cfg: &AdamConfig,
    step: u32,
    grad_scale: f32,
    params: &mut [f32],
    grads: &[f32],
    m: &mut [f32],
    v: &mut [f32],
) {
    adam_step(cfg, step, grad_scale, true, params, grads, m, v);
}

#[allow(clippy::too_many_arguments)]
fn adam_step(
    cfg: &AdamConfig,
    step: u32,
    grad_scale: f32,
    sparse: bool,
    params: &mut [f32],
    grads: &[f32],
    m: &mut [f32],
    v: &mut [f32],
) {
    let (bias1, bias2) = bias_corrections(cfg, step);
    for i in 0..params.len() {
        if sparse && grads[i] == 0.0 {
            continue;
        }
        let p = params[i];
        let g = grads[i] * grad_scale + cfg.l2_reg * p;
        m[i] = cfg.beta1 * m[i] + (1.0 - cfg.beta1) * g;
        v[i] = cfg.beta2 * v[i] + (1.0 - cfg.beta2) * (g * g);
        let m_hat = m[i] / bias1;
        let v_hat = v[i] / bias2;
        params[i] = p - cfg.learning_rate * m_hat / (v_hat.sqrt() + cfg.epsilon);
    }
}
