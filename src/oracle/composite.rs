//! Oracle of `glsl/composite.comp` (forward) and `glsl/composite_backward.comp`
//! (fused loss and backward): volume rendering of packed per-ray samples with
//! early termination, in the kernels' order of operations.
//!
//! Forward, per ray: `T = 1`; for each sample, stop if `T < threshold`;
//! `alpha = 1 - exp(-sigma dt)`, `w = T alpha`, `C += w c`, `depth += w t`,
//! `opacity += w`, `T *= 1 - alpha`; finally `C += T background`. The median
//! depth is the `t` of the first sample at which the accumulated weight
//! reaches 0.5 (0 where the ray's opacity stays below it).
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

/// One step of the median depth: the accumulated weight went from
/// `acc_before` to `acc` over a sample at `t`; the first sample where it
/// reaches 0.5 sets the median (it can happen once: weights are >= 0).
pub fn median_step(median: f32, acc_before: f32, acc: f32, t: f32) -> f32 {
    if acc_before < 0.5 && acc >= 0.5 {
        t
    } else {
        median
    }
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
    /// `[n_rays]` median depth: `t` of the first sample at which the
    /// accumulated weight reaches 0.5, 0 where it never does.
    pub median_depth: Vec<f32>,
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
        median_depth: vec![0.0; n_rays],
    };
    for (ray, &[offset, count]) in samples.rays.iter().enumerate() {
        let mut st = RayState::default();
        let used = st.composite(samples, offset..offset + count, threshold);
        for k in 0..3 {
            out.color[3 * ray + k] = st.color[k] + st.transmittance * background[3 * ray + k];
        }
        out.opacity[ray] = st.opacity;
        out.depth[ray] = st.depth;
        out.samples_used[ray] = used;
        out.median_depth[ray] = st.median;
    }
    out
}

/// A ray's compositing state between samples (`composite_sample` in
/// `glsl/common/composite.glsl`; `composite_round.comp` keeps it in memory
/// between rounds in this order: T, r, g, b, depth, opacity, median,
/// samples composited).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayState {
    /// Transmittance T.
    pub transmittance: f32,
    /// Colour so far, `sum w c`.
    pub color: [f32; 3],
    /// `sum w t`.
    pub depth: f32,
    /// `sum w`.
    pub opacity: f32,
    /// Median depth so far (0 until the opacity reaches 0.5).
    pub median: f32,
    /// Samples composited so far.
    pub samples: u32,
}

impl Default for RayState {
    fn default() -> Self {
        RayState {
            transmittance: 1.0,
            color: [0.0; 3],
            depth: 0.0,
            opacity: 0.0,
            median: 0.0,
            samples: 0,
        }
    }
}

impl RayState {
    /// Composites one sample: `alpha = 1 - exp(-sigma dt)`, `w = T alpha`,
    /// colour, depth, opacity and median updated, `T *= 1 - alpha`.
    pub fn composite_sample(&mut self, sigma: f32, rgb: &[f32], dt: f32, t: f32) {
        let alpha = sample_alpha(sigma, dt);
        let w = self.transmittance * alpha;
        for (ck, &c) in self.color.iter_mut().zip(rgb) {
            *ck += w * c;
        }
        self.depth += w * t;
        let before = self.opacity;
        self.opacity += w;
        self.median = median_step(self.median, before, self.opacity, t);
        self.transmittance *= 1.0 - alpha;
    }

    /// Composites samples `range` in order while `T >= threshold`; returns
    /// how many it composited.
    pub fn composite(
        &mut self,
        samples: &RaySamples,
        range: std::ops::Range<u32>,
        threshold: f32,
    ) -> u32 {
        let mut used = 0;
        for s in range.start as usize..range.end as usize {
            if self.transmittance < threshold {
                break;
            }
            let rgb = &samples.rgb[3 * s..3 * s + 3];
            self.composite_sample(samples.sigma[s], rgb, samples.dt[s], samples.t[s]);
            used += 1;
        }
        self.samples += used;
        used
    }

    /// The state as `composite_round.comp` stores it (8 floats; the sample
    /// count as a float, exact below 2^24).
    pub fn to_floats(&self) -> [f32; 8] {
        let c = self.color;
        let n = self.samples as f32;
        [
            self.transmittance,
            c[0],
            c[1],
            c[2],
            self.depth,
            self.opacity,
            self.median,
            n,
        ]
    }

    /// The state from its 8 stored floats.
    pub fn from_floats(v: &[f32]) -> Self {
        RayState {
            transmittance: v[0],
            color: [v[1], v[2], v[3]],
            depth: v[4],
            opacity: v[5],
            median: v[6],
            samples: v[7] as u32,
        }
    }
}

/// One round of `composite_round`: each ray with samples composites them
/// onto its state (`[n_rays, 8]`, see [`RayState::to_floats`]) while
/// `T >= threshold`; where T ends below it, the ray's march ends
/// (`t_state[ray] = -1`).
pub fn composite_round(
    samples: &RaySamples,
    state: &mut [f32],
    t_state: &mut [f32],
    threshold: f32,
) {
    for (ray, &[offset, count]) in samples.rays.iter().enumerate() {
        if count == 0 {
            continue;
        }
        let v = &mut state[8 * ray..8 * ray + 8];
        let mut st = RayState::from_floats(v);
        st.composite(samples, offset..offset + count, threshold);
        v.copy_from_slice(&st.to_floats());
        if st.transmittance < threshold {
            t_state[ray] = -1.0;
        }
    }
}

/// Mip-NeRF 360's distortion loss on a ray's weights, against floaters and
/// the haze unbounded scenes grow between the cameras and the surfaces:
/// `weight * loss_scale * (sum_i sum_j w_i w_j |m_i - m_j| + 1/3 sum_i w_i^2
/// d_i)` over the samples up to the ray's termination, where sample `i`
/// spans `[s(t_i), s(t_i + dt_i)]` of the normalised distance
/// `s(t) = t / (t + scale)` (0 at the camera, 1 at infinity: Mip-NeRF 360's
/// disparity-like `s`, with the scene's size `scale` as its unit), `m_i` is
/// the interval's middle and `d_i` its length.
///
/// Gradient (no per-sample storage: three passes over the ray, the first for
/// the totals `W = sum w`, `MW = sum w m`):
/// `g_i = dL/dw_i = weight * loss_scale * (2 sum_j w_j |m_i - m_j| + 2/3 w_i d_i)`,
/// `sum_j w_j |m_i - m_j| = m_i W_<i - MW_<i + (MW - MW_<=i) - m_i (W - W_<=i)`;
/// `dL/dsigma_k = dt_k (T_{k+1} g_k - sum_{i>k} w_i g_i)` (as `dw_k/dsigma_k
/// = dt_k T_{k+1}`, `dw_i/dsigma_k = -dt_k w_i` for `i > k`), written as
/// `dt_k (T_{k+1} g_k + G_<=k) - dt_k G` with `G = sum w g`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistortionLoss {
    /// The loss's weight (Mip-NeRF 360: 0.01; nerfacto: 0.002).
    pub weight: f32,
    /// The distance at which `s(t) = 1/2` (world units).
    pub scale: f32,
}

impl DistortionLoss {
    /// `(m, d)`: the middle and length of a sample's interval in `s`.
    pub fn interval(&self, t: f32, dt: f32) -> (f32, f32) {
        let lo = t / (t + self.scale);
        let hi = (t + dt) / (t + dt + self.scale);
        (0.5 * (lo + hi), hi - lo)
    }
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
    composite_backward_with(samples, target, forward, loss, loss_scale, None)
}

/// Each ray's distortion loss ([`DistortionLoss`], `loss_scale` included),
/// over the samples up to the forward's termination.
pub fn distortion_loss(
    samples: &RaySamples,
    forward: &CompositeOutput,
    d: &DistortionLoss,
    loss_scale: f32,
) -> Vec<f32> {
    let mut out = Vec::with_capacity(samples.rays.len());
    for (ray, &[offset, count]) in samples.rays.iter().enumerate() {
        let begin = offset as usize;
        let used = forward.samples_used[ray].min(count) as usize;
        let mut transmittance = 1.0f32;
        let mut ws = Vec::new();
        for s in begin..begin + used {
            let alpha = sample_alpha(samples.sigma[s], samples.dt[s]);
            let (m, len) = d.interval(samples.t[s], samples.dt[s]);
            ws.push((transmittance * alpha, m, len));
            transmittance *= 1.0 - alpha;
        }
        let mut total = 0.0f32;
        for &(wi, mi, di) in &ws {
            for &(wj, mj, _) in &ws {
                total += wi * wj * (mi - mj).abs();
            }
            total += wi * wi * di / 3.0;
        }
        out.push(d.weight * loss_scale * total);
    }
    out
}

/// [`composite_backward`], plus the gradient of a distortion loss when
/// `distortion` is given (its value is not in `loss`: see
/// [`distortion_loss`]).
pub fn composite_backward_with(
    samples: &RaySamples,
    target: &[f32],
    forward: &CompositeOutput,
    loss: Loss,
    loss_scale: f32,
    distortion: Option<DistortionLoss>,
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
        // Distortion: the totals W and MW first (lam = 0: no distortion).
        let d = distortion.unwrap_or(DistortionLoss {
            weight: 0.0,
            scale: 1.0,
        });
        let lam = d.weight * loss_scale;
        let (mut w_all, mut mw_all) = (0.0f32, 0.0f32);
        if distortion.is_some() {
            let mut transmittance = 1.0f32;
            for s in begin..begin + used {
                let alpha = sample_alpha(samples.sigma[s], samples.dt[s]);
                let w = transmittance * alpha;
                let (m, _) = d.interval(samples.t[s], samples.dt[s]);
                w_all += w;
                mw_all += w * m;
                transmittance *= 1.0 - alpha;
            }
        }
        let mut transmittance = 1.0f32;
        let mut acc = [0.0f32; 3];
        let (mut w_before, mut mw_before, mut g_upto) = (0.0f32, 0.0f32, 0.0f32);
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
            // dL_dist / dw_i, then its part of dL_dist / dsigma_i known so far.
            let (m, len) = d.interval(samples.t[s], dt);
            let spread = m * w_before - mw_before + (mw_all - mw_before - w * m)
                - m * (w_all - w_before - w);
            let gd = lam * (2.0 * spread + (2.0 / 3.0) * w * len);
            w_before += w;
            mw_before += w * m;
            g_upto += w * gd;
            out.d_sigma[s] = dt * dot + dt * (transmittance * gd + g_upto);
            for (d, &gk) in out.d_rgb[3 * s..3 * s + 3].iter_mut().zip(&g) {
                *d = w * gk;
            }
        }
        if distortion.is_some() {
            for s in begin..begin + used {
                out.d_sigma[s] -= samples.dt[s] * g_upto;
            }
        }
        // Samples after termination keep their zero gradient.
    }
    out
}
