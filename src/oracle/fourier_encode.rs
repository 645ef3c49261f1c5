//! Oracle of `fourier_encode`: Fourier-feature encodings of a point `p` in
//! `d <= 4` dimensions,
//!
//! `gamma(p) = [p (optional) | sin(B p) | cos(B p)]`
//!
//! for a frequency matrix `B` (`[m, d]`, row-major). Two members of the
//! family, one concept:
//!
//! - NeRF's frequency positional encoding (Mildenhall et al. 2020): rows
//!   `2^k pi e_j` for `k < L` (frequency-major, then axis), the identity
//!   optionally in front. The paper interleaves `sin` and `cos` per frequency;
//!   this layout is a fixed permutation of it, which an MLP does not notice.
//! - Gaussian random Fourier features (Tancik et al. 2020): rows
//!   `2 pi b` with `b ~ N(0, sigma^2 I)`, seeded.
//!
//! Each phase is `sum_j B[r, j] p[j]` in order of `j`, in f32, as the kernel
//! computes it.

use crate::rng::Rng;

/// Most input dimensions.
pub const MAX_DIMS: u32 = 4;

/// The encoding: input width, the frequency matrix, whether `p` is kept.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FourierConfig {
    /// Input dimensions `d` (1 to [`MAX_DIMS`]).
    pub n_dims: u32,
    /// `[m, d]` row-major frequency matrix (phases are `B p`).
    pub matrix: Vec<f32>,
    /// Whether the output starts with `p` itself.
    pub include_identity: bool,
}

impl FourierConfig {
    /// NeRF's positional encoding with `n_frequencies` octaves (`L`; NeRF uses
    /// 10 for positions and 4 for directions).
    pub fn positional(n_dims: u32, n_frequencies: u32, include_identity: bool) -> Self {
        let d = n_dims as usize;
        let mut matrix = vec![0.0f32; n_frequencies as usize * d * d];
        for k in 0..n_frequencies as usize {
            let f = (2f64.powi(k as i32) * std::f64::consts::PI) as f32;
            for j in 0..d {
                matrix[(k * d + j) * d + j] = f;
            }
        }
        FourierConfig {
            n_dims,
            matrix,
            include_identity,
        }
    }

    /// `n_features` Gaussian random features of scale `sigma`, from `seed`.
    pub fn gaussian(n_dims: u32, n_features: u32, sigma: f32, seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let two_pi = 2.0 * std::f32::consts::PI;
        let matrix = (0..n_features * n_dims)
            .map(|_| two_pi * sigma * rng.normal())
            .collect();
        FourierConfig {
            n_dims,
            matrix,
            include_identity: false,
        }
    }

    /// Rows of `B` (`m`).
    pub fn n_features(&self) -> usize {
        self.matrix.len() / self.n_dims.max(1) as usize
    }

    /// Output width: `2 m`, plus `d` with the identity.
    pub fn n_output_dims(&self) -> usize {
        2 * self.n_features()
            + if self.include_identity {
                self.n_dims as usize
            } else {
                0
            }
    }

    /// Why the configuration is unusable, if it is.
    pub fn validate(&self) -> Result<(), String> {
        if !(1..=MAX_DIMS).contains(&self.n_dims) {
            return Err(format!(
                "fourier encoding: {} input dimensions, must be 1 to {MAX_DIMS}",
                self.n_dims
            ));
        }
        if self.matrix.is_empty() || !self.matrix.len().is_multiple_of(self.n_dims as usize) {
            return Err(format!(
                "fourier encoding: the frequency matrix holds {} values, not a positive \
                 multiple of {} dimensions",
                self.matrix.len(),
                self.n_dims
            ));
        }
        if self.matrix.iter().any(|v| !v.is_finite()) {
            return Err("fourier encoding: the frequency matrix is not finite".into());
        }
        Ok(())
    }

    /// Column of `sin` of feature `r` in the output (`cos` is `m` further).
    pub fn sin_column(&self, r: usize) -> usize {
        r + if self.include_identity {
            self.n_dims as usize
        } else {
            0
        }
    }

    /// Phase of feature `r` at `p`: `sum_j B[r, j] p[j]`, in order of `j`.
    pub fn phase(&self, r: usize, p: &[f32]) -> f32 {
        let d = self.n_dims as usize;
        let row = &self.matrix[r * d..(r + 1) * d];
        row.iter().zip(p).fold(0.0f32, |acc, (&b, &x)| acc + b * x)
    }
}

/// Forward over `n = positions.len() / d` points: `[n, n_output_dims]`.
pub fn fourier_encode_forward(cfg: &FourierConfig, positions: &[f32]) -> Vec<f32> {
    let d = cfg.n_dims as usize;
    let (m, w) = (cfg.n_features(), cfg.n_output_dims());
    let n = positions.len() / d;
    let mut out = vec![0.0f32; n * w];
    for i in 0..n {
        let p = &positions[i * d..(i + 1) * d];
        let row = &mut out[i * w..(i + 1) * w];
        if cfg.include_identity {
            row[..d].copy_from_slice(p);
        }
        for r in 0..m {
            let phase = cfg.phase(r, p);
            row[cfg.sin_column(r)] = phase.sin();
            row[cfg.sin_column(r) + m] = phase.cos();
        }
    }
    out
}

/// Backward: `d_positions [n, d]` from `d_out [n, n_output_dims]`:
/// `d_p = d_identity + sum_r (cos(phase_r) d_sin_r - sin(phase_r) d_cos_r) B[r]`.
pub fn fourier_encode_backward(cfg: &FourierConfig, positions: &[f32], d_out: &[f32]) -> Vec<f32> {
    let d = cfg.n_dims as usize;
    let (m, w) = (cfg.n_features(), cfg.n_output_dims());
    let n = positions.len() / d;
    let mut d_pos = vec![0.0f32; n * d];
    for i in 0..n {
        let p = &positions[i * d..(i + 1) * d];
        let g = &d_out[i * w..(i + 1) * w];
        let dp = &mut d_pos[i * d..(i + 1) * d];
        if cfg.include_identity {
            dp.copy_from_slice(&g[..d]);
        }
        for r in 0..m {
            let phase = cfg.phase(r, p);
            let c = cfg.sin_column(r);
            let s = phase.cos() * g[c] - phase.sin() * g[c + m];
            for (j, dpj) in dp.iter_mut().enumerate() {
                *dpj += s * cfg.matrix[r * d + j];
            }
        }
    }
    d_pos
}
