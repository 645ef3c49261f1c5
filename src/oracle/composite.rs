//! Oracle of `glsl/composite.comp` (forward) and `glsl/composite_backward.comp`
//! (fused loss and backward): volume rendering of packed per-ray samples with
//! early termination, in the kernels' order of operations.
//!
//! Forward, per ray: `T = 1`; for each sample, stop if `T < threshold`;
//! `alpha = 1 - exp(-sigma dt)`, `w = T alpha`, `C += w c`, `depth += w t`,
//! `opacity += w`, `T *= 1 - alpha`; finally `C += T background`.
//!
//! Backward, with `A_i = sum_{j <= i} w_j c_j` and `T_{i+1} = T_i (1 - alpha_i)`:
//! `C = sum_j w_j c_j + T_final bg`, and since `dT_j / dsigma_i = -dt_i T_j` for
//! `j > i` and `d alpha_i / dsigma_i = dt_i (1 - alpha_i)`,
//! `dC / dsigma_i = dt_i (T_{i+1} c_i - sum_{j > i} w_j c_j - T_final bg)
//!                = dt_i (T_{i+1} c_i - (C - A_i))`, and `dC / dc_i = w_i`.
//! The termination point is held fixed (taken from the forward's
//! `samples_used`); later samples get zero gradient.

/// The photometric loss, per colour channel of the residual `r = C - target`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum Loss {
    /// `r^2` (gradient `2 r`).
    L2,
    /// `0.5 r^2` if `|r| <= delta`, else `delta (|r| - 0.5 delta)`
    /// (gradient `clamp(r, -delta, delta)`), as instant-ngp uses.
    Huber {
        /// Where the loss turns from quadratic to linear (> 0).
        delta: f32,
    },
}

impl Loss {
    /// The loss of one channel's residual (unscaled).
    pub fn value(self, r: f32) -> f32 {
        match self {
            Loss::L2 => r * r,
            Loss::Huber { delta } => {
                if r.abs() <= delta {
                    0.5 * r * r
                } else {
                    delta * (r.abs() - 0.5 * delta)
                }
            }
        }
    }

    /// `d value / d r` (unscaled).
    pub fn grad(self, r: f32) -> f32 {
        match self {
            Loss::L2 => 2.0 * r,
            Loss::Huber { delta } => r.clamp(-delta, delta),
        }
    }
}

/// Default early-termination threshold on the transmittance.
pub const DEFAULT_THRESHOLD: f32 = 1e-4;

/// `alpha = 1 - exp(-sigma dt)`.
pub fn sample_alpha(sigma: f32, dt: f32) -> f32 {
    1.0 - (-(sigma * dt)).exp()
}

/// The per-sample inputs, flattened as the kernels read them.
#[derive(Debug, Clone, Copy)]
pub struct RaySamples<'a> {
    /// `[n_rays]` (offset, count) into the sample arrays.
    pub rays: &'a [[u32; 2]],
    /// `[S]` activated density, >= 0.
    pub sigma: &'a [f32],
    /// `[S, 3]` colour.
    pub rgb: &'a [f32],
    /// `[S]` step length.
    pub dt: &'a [f32],
    /// `[S]` distance along the ray.
    pub t: &'a [f32],
}

/// What the forward pass produces.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CompositeOutput {
    /// `[n_rays, 3]` colour, background included.
    pub color: Vec<f32>,
    /// `[n_rays]` sum of the weights (`1 - T_final` up to rounding).
    pub opacity: Vec<f32>,
    /// `[n_rays]` expected depth `sum w t` (not normalised by the opacity).
    pub depth: Vec<f32>,
    /// `[n_rays]` samples composited before early termination.
    pub samples_used: Vec<u32>,
}

/// What the backward pass produces.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CompositeGradients {
    /// `[S]` dL/dsigma (zero after termination and outside every ray).
    pub d_sigma: Vec<f32>,
    /// `[S, 3]` dL/drgb.
    pub d_rgb: Vec<f32>,
    /// `[n_rays]` per-ray loss, times `loss_scale`.
    pub loss: Vec<f32>,
}

/// Forward pass. `background`: `[n_rays, 3]`.
pub fn composite_forward(
    samples: &RaySamples,
    background: &[f32],
    threshold: f32,
) -> CompositeOutput {
    let n_rays = samples.rays.len();
    let mut out = CompositeOutput {
        color: vec![0.0; 3 * n_rays],
        opacity: vec![0.0; n_rays],
        depth: vec![0.0; n_rays],
        samples_used: vec![0; n_rays],
    };
    for (ray, &[offset, count]) in samples.rays.iter().enumerate() {
        let mut transmittance = 1.0f32;
        let mut c = [0.0f32; 3];
        let mut depth = 0.0f32;
        let mut opacity = 0.0f32;
        let mut used = 0;
        for s in offset as usize..(offset + count) as usize {
            if transmittance < threshold {
                break;
            }
            let alpha = sample_alpha(samples.sigma[s], samples.dt[s]);
            let w = transmittance * alpha;
            for (ck, &rgb) in c.iter_mut().zip(&samples.rgb[3 * s..3 * s + 3]) {
                *ck += w * rgb;
            }
            depth += w * samples.t[s];
            opacity += w;
            transmittance *= 1.0 - alpha;
            used += 1;
        }
        for k in 0..3 {
            out.color[3 * ray + k] = c[k] + transmittance * background[3 * ray + k];
        }
        out.opacity[ray] = opacity;
        out.depth[ray] = depth;
        out.samples_used[ray] = used;
    }
    out
}

/// Fused loss and backward pass. `forward` is the forward's output for the
/// same inputs (its `color` and `samples_used` are read); `target`:
/// `[n_rays, 3]`. The loss is `loss_scale * sum_channels loss(C - target)`.
pub fn composite_backward(
    samples: &RaySamples,
    target: &[f32],
    forward: &CompositeOutput,
    loss: Loss,
    loss_scale: f32,
) -> CompositeGradients {
    let n_rays = samples.rays.len();
    let n_samples = samples.sigma.len();
    let mut out = CompositeGradients {
        d_sigma: vec![0.0; n_samples],
        d_rgb: vec![0.0; 3 * n_samples],
        loss: vec![0.0; n_rays],
    };
    for (ray, &[offset, count]) in samples.rays.iter().enumerate() {
        let color = &forward.color[3 * ray..3 * ray + 3];
        let mut g = [0.0f32; 3];
        let mut total = 0.0f32;
        for k in 0..3 {
            let r = color[k] - target[3 * ray + k];
            total += loss.value(r);
            g[k] = loss_scale * loss.grad(r);
        }
        out.loss[ray] = loss_scale * total;

        let begin = offset as usize;
        let used = forward.samples_used[ray].min(count) as usize;
        let mut transmittance = 1.0f32;
        let mut acc = [0.0f32; 3];
        for s in begin..begin + used {
            let dt = samples.dt[s];
            let alpha = sample_alpha(samples.sigma[s], dt);
            let w = transmittance * alpha;
            let c = &samples.rgb[3 * s..3 * s + 3];
            for k in 0..3 {
                acc[k] += w * c[k];
            }
            transmittance *= 1.0 - alpha;
            // dot(g, T_{i+1} c_i - suffix_i), suffix_i = C - A_i.
            let mut dot = 0.0f32;
            for k in 0..3 {
                dot += g[k] * (transmittance * c[k] - (color[k] - acc[k]));
            }
            out.d_sigma[s] = dt * dot;
            for (d, &gk) in out.d_rgb[3 * s..3 * s + 3].iter_mut().zip(&g) {
                *d = w * gk;
            }
        }
        // Samples after termination keep their zero gradient.
    }
    out
}
