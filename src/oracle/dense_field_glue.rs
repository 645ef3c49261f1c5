//! Oracle of `glsl/dense_field_glue.comp` and
//! `glsl/dense_field_glue_backward.comp`: the glue between a dense field's
//! trunk and its colour network, as NeRF wires them. The trunk's last
//! (linear) layer outputs `1 + F` values per sample: the raw density and a
//! feature vector.
//!
//! Forward: `sigma[s] = act(trunk[s, 0])`,
//! `color_in[s] = [trunk[s, 1..1+F] | dir[s, 0..D]]`.
//! Backward: `d_trunk[s, 0] = d_sigma[s] act'(trunk[s, 0])`,
//! `d_trunk[s, 1 + c] = d_color_in[s, c]` (the direction encoding has no
//! parameters, so its share of `d_color_in` is dropped).

/// How the raw density becomes a density.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum SigmaActivation {
    /// `log(1 + exp(x))`, Mip-NeRF's choice: never stuck at zero gradient.
    #[default]
    Softplus,
    /// `max(x, 0)`, the original NeRF's.
    ReLU,
    /// `exp(x)` with the gradient clamped at |x| = 15, Instant-NGP's.
    TruncExp,
}

impl SigmaActivation {
    /// The code the kernels take (`glsl/common/sigma_activation.glsl`).
    pub fn code(self) -> u32 {
        match self {
            SigmaActivation::Softplus => 0,
            SigmaActivation::ReLU => 1,
            SigmaActivation::TruncExp => 2,
        }
    }

    /// `sigma(x)`, written as the kernel computes it.
    pub fn apply(self, x: f32) -> f32 {
        match self {
            SigmaActivation::Softplus => x.max(0.0) + (1.0 + (-x.abs()).exp()).ln(),
            SigmaActivation::ReLU => x.max(0.0),
            SigmaActivation::TruncExp => x.exp(),
        }
    }

    /// The `dsigma/dx` the backward uses.
    pub fn derivative(self, x: f32) -> f32 {
        match self {
            SigmaActivation::Softplus => 1.0 / (1.0 + (-x).exp()),
            SigmaActivation::ReLU => {
                if x > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            SigmaActivation::TruncExp => x.clamp(-15.0, 15.0).exp(),
        }
    }
}

/// Widths of the glue.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DenseGlueConfig {
    /// Feature width `F` (the trunk outputs `1 + F`).
    pub n_feature: u32,
    /// Direction-encoding width `D`.
    pub n_dir: u32,
    /// The density activation.
    pub activation: SigmaActivation,
}

/// Forward over `n` samples: `trunk` `[n, 1+F]`, `dir` `[n, D]` ->
/// `(sigma [n], color_in [n, F+D])`.
pub fn dense_field_glue_forward(
    cfg: &DenseGlueConfig,
    trunk: &[f32],
    dir: &[f32],
    n: usize,
) -> (Vec<f32>, Vec<f32>) {
    let (f, d) = (cfg.n_feature as usize, cfg.n_dir as usize);
    let mut sigma = Vec::with_capacity(n);
    let mut color_in = Vec::with_capacity(n * (f + d));
    for s in 0..n {
        let t = &trunk[s * (1 + f)..(s + 1) * (1 + f)];
        sigma.push(cfg.activation.apply(t[0]));
        color_in.extend_from_slice(&t[1..]);
        color_in.extend_from_slice(&dir[s * d..(s + 1) * d]);
    }
    (sigma, color_in)
}

/// Backward over `n` samples -> `d_trunk [n, 1+F]`.
pub fn dense_field_glue_backward(
    cfg: &DenseGlueConfig,
    trunk: &[f32],
    d_sigma: &[f32],
    d_color_in: &[f32],
    n: usize,
) -> Vec<f32> {
    let (f, d) = (cfg.n_feature as usize, cfg.n_dir as usize);
    let mut out = Vec::with_capacity(n * (1 + f));
    for s in 0..n {
        out.push(d_sigma[s] * cfg.activation.derivative(trunk[s * (1 + f)]));
        out.extend_from_slice(&d_color_in[s * (f + d)..s * (f + d) + f]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivatives_match_finite_differences() {
        for act in [
            SigmaActivation::Softplus,
            SigmaActivation::ReLU,
            SigmaActivation::TruncExp,
        ] {
            for x in [-3.0f32, -0.4, 0.3, 2.5] {
                let h = 1e-3;
                let num = (act.apply(x + h) as f64 - act.apply(x - h) as f64) / (2.0 * h as f64);
                let ana = act.derivative(x) as f64;
                assert!(
                    (num - ana).abs() < 1e-3 * ana.abs().max(1.0),
                    "{act:?} at {x}: {num} vs {ana}"
                );
            }
        }
        // Softplus never overflows and stays positive far out.
        assert!(SigmaActivation::Softplus.apply(100.0) == 100.0);
        assert!(SigmaActivation::Softplus.apply(-100.0) >= 0.0);
    }
}
