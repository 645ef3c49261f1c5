//! Oracle of `glsl/ipe_encode.comp` and `glsl/ipe_encode_backward.comp`
//! (shared math in `glsl/common/ipe.glsl`): Mip-NeRF's integrated positional
//! encoding (Barron et al. 2021, section 3.1, eq. 13-14) of a Gaussian with
//! mean `mu` (`[n, d]`) and diagonal variance `var` (`[n, d]`), both in the
//! coordinates the encoding reads (the box's normalised ones for the dense
//! trainer; [`crate::oracle::conical_frustum`] writes them).
//!
//! # The encoding: a Fourier configuration read with a variance
//! For a frequency matrix `B` (`[m, d]`, a [`FourierConfig`] without the
//! identity) each row `b_r` gives the phase `x_r = b_r . mu` (in order of
//! `j`, exactly as [`FourierConfig::phase`]) and the phase's variance under
//! the Gaussian `v_r = sum_j b_rj^2 var_j` (in order of `j`); the features
//! are the expectations of `sin` and `cos` of the phase,
//!
//! `E[sin(x)] = sin(x_r) exp(-v_r / 2)`, `E[cos(x)] = cos(x_r) exp(-v_r / 2)`,
//!
//! in `fourier_encode`'s column layout (`sin` of row `r` at column `r`,
//! `cos` at `m + r`), so a network that reads NeRF's encoding reads this one.
//! With [`FourierConfig::positional`] (rows `2^l pi e_j`, `l < L`, the
//! project's positional encoding of normalised positions) `v_r = (2^l pi)^2
//! var_j`, Mip-NeRF's `exp(-s^2 var_j / 2)` with `s = 2^l pi`; with `var = 0`
//! the features are exactly the positional encoding's (`exp(-0) = 1`). The
//! identity is refused ([`validate`]): Mip-NeRF's IPE has none.
//!
//! # Backward
//! With `e_r = exp(-v_r / 2)`, `g_s`, `g_c` the gradients of row `r`'s two
//! features:
//! - `d_mu_j = sum_r b_rj e_r (cos(x_r) g_s - sin(x_r) g_c)`;
//! - `d_var_j = sum_r (-b_rj^2 / 2) e_r (sin(x_r) g_s + cos(x_r) g_c)`
//!   (`d/dvar` of a feature is `-b^2 / 2` times it).
//!
//! `var` must be finite and `>= 0`: a large variance sends the features and
//! both gradients to 0 (never NaN); an infinite one times a zero coefficient
//! is NaN.

pub use crate::oracle::fourier_encode::FourierConfig;

/// Why `cfg` cannot be an integrated positional encoding, if it cannot:
/// [`FourierConfig::validate`]'s reasons, or an identity (which has no
/// expectation under the Gaussian here; Mip-NeRF's IPE has none).
pub fn validate(cfg: &FourierConfig) -> Result<(), String> {
    cfg.validate()?;
    if cfg.include_identity {
        return Err(
            "integrated positional encoding: include_identity must be false (Mip-NeRF's IPE \
             encodes only sin and cos features)"
                .into(),
        );
    }
    Ok(())
}

/// The variance of row `r`'s phase under the diagonal variance `var`:
/// `sum_j B[r, j]^2 var[j]`, in order of `j`.
pub fn phase_variance(cfg: &FourierConfig, r: usize, var: &[f32]) -> f32 {
    let d = cfg.n_dims as usize;
    let row = &cfg.matrix[r * d..(r + 1) * d];
    row.iter()
        .zip(var)
        .fold(0.0f32, |acc, (&b, &v)| acc + (b * b) * v)
}

/// Row `r`'s attenuation `exp(-v_r / 2)`.
pub fn attenuation(cfg: &FourierConfig, r: usize, var: &[f32]) -> f32 {
    (-0.5 * phase_variance(cfg, r, var)).exp()
}

/// Forward over `n = mean.len() / d` Gaussians: `[n, 2 m]`.
pub fn ipe_encode_forward(cfg: &FourierConfig, mean: &[f32], var: &[f32]) -> Vec<f32> {
    let d = cfg.n_dims as usize;
    let (m, w) = (cfg.n_features(), cfg.n_output_dims());
    let n = mean.len() / d;
    let mut out = vec![0.0f32; n * w];
    for i in 0..n {
        let mu = &mean[i * d..(i + 1) * d];
        let v = &var[i * d..(i + 1) * d];
        let row = &mut out[i * w..(i + 1) * w];
        for r in 0..m {
            let phase = cfg.phase(r, mu);
            let e = attenuation(cfg, r, v);
            row[cfg.sin_column(r)] = phase.sin() * e;
            row[cfg.sin_column(r) + m] = phase.cos() * e;
        }
    }
    out
}

/// Backward: `(d_mean [n, d], d_var [n, d])` from `d_out [n, 2 m]` (see the
/// module doc).
pub fn ipe_encode_backward(
    cfg: &FourierConfig,
    mean: &[f32],
    var: &[f32],
    d_out: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let d = cfg.n_dims as usize;
    let (m, w) = (cfg.n_features(), cfg.n_output_dims());
    let n = mean.len() / d;
    let mut d_mean = vec![0.0f32; n * d];
    let mut d_var = vec![0.0f32; n * d];
    for i in 0..n {
        let mu = &mean[i * d..(i + 1) * d];
        let v = &var[i * d..(i + 1) * d];
        let g = &d_out[i * w..(i + 1) * w];
        for r in 0..m {
            let phase = cfg.phase(r, mu);
            let e = attenuation(cfg, r, v);
            let (sn, cs) = (phase.sin(), phase.cos());
            let c = cfg.sin_column(r);
            let (gs, gc) = (g[c], g[c + m]);
            let dm = e * (cs * gs - sn * gc);
            let dv = -0.5 * e * (sn * gs + cs * gc);
            for j in 0..d {
                let b = cfg.matrix[r * d + j];
                d_mean[i * d + j] += dm * b;
                d_var[i * d + j] += dv * (b * b);
            }
        }
    }
    (d_mean, d_var)
}
