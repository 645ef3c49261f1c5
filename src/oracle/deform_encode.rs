//! Oracle of `glsl/deform_encode.comp` and `glsl/deform_encode_backward*.comp`
//! (layout and window in `glsl/common/deform_encode.glsl`): the input of
//! Nerfies' deformation MLP, the windowed positional encoding of the point
//! concatenated with its image's warp code (Park et al. 2021, "Nerfies:
//! Deformable Neural Radiance Fields", section 3.5, eq. 7-8, and section 3.1
//! for the per-image deformation code).
//!
//! # Row layout
//! For a point `x` (box units, `[0, 1]^3`) of image `image[i]`, with
//! `u = 2 x - 1` (so the box maps onto `[-1, 1]^3`):
//!
//! `[u_x, u_y, u_z | for j in 0..L: w_j sin(2^j pi u_x), w_j sin(2^j pi u_y),
//! w_j sin(2^j pi u_z), w_j cos(2^j pi u_x), w_j cos(2^j pi u_y),
//! w_j cos(2^j pi u_z) | codes[image[i], 0..code_dims]]`
//!
//! so `sin(2^j pi u_a)` is column `3 + 6 j + a`, its `cos` column
//! `3 + 6 j + 3 + a`, and code column `k` is `3 + 6 L + k`. Nerfies stacks
//! all sines before all cosines; an MLP does not notice a fixed permutation
//! of its inputs, and this one keeps each frequency's columns together.
//!
//! # The window (coarse-to-fine)
//! `w_j(alpha) = (1 - cos(pi clamp(alpha - j, 0, 1))) / 2` (Nerfies eq. 8):
//! `alpha = 0` leaves only `u` and the code, `alpha = L` is the full
//! encoding, and the trainer grows `alpha` linearly from 0 to `L`. The
//! weight is exactly 0 and 1 at the clamp's ends (not `cos`'s rounding).
//!
//! # Codes and their gradient
//! `image[i]` indexes a row of `codes` (`[rows, code_dims]`); an index past
//! the table reads its last row, as the kernel does (device data cannot be
//! checked when recording). The backward scatters the code columns of
//! `d_out` into the table, `d_codes[image[i], k] += d_out[i, 3 + 6 L + k]`.
//!
//! Every forward value is computed in f32 in the kernel's order: `u = 2 x -
//! 1` (exact doubling, one rounding), phase `(2^j pi_f32) u` (one rounding),
//! `w sin(phase)`. The backward's sums run in f64 (the kernel's atomics add
//! in any order; the exact sum is the fair reference).

use crate::oracle::mlp::MAX_IO_DIMS;

/// The encoding's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct DeformEncodeConfig {
    /// Frequencies `L` (Nerfies: 8 for the deformation field).
    pub n_freqs: u32,
    /// Width of each image's warp code (Nerfies: 8).
    pub code_dims: u32,
}

impl DeformEncodeConfig {
    /// Nerfies' deformation input: `L = 8`, an 8-wide code (width 59).
    pub fn nerfies() -> Self {
        DeformEncodeConfig {
            n_freqs: 8,
            code_dims: 8,
        }
    }

    /// Row width: `3 + 6 L + code_dims`.
    pub fn width(&self) -> u32 {
        self.code_col() + self.code_dims
    }

    /// First code column: `3 + 6 L`.
    pub fn code_col(&self) -> u32 {
        3 + 6 * self.n_freqs
    }

    /// Column of `sin(2^j pi u_axis)` (its `cos` is 3 further).
    pub fn sin_column(&self, j: u32, axis: u32) -> u32 {
        3 + 6 * j + axis
    }

    /// Why the configuration is unusable, if it is: the row must fit the
    /// generated MLP's input ([`MAX_IO_DIMS`]) and hold a code.
    pub fn validate(&self) -> Result<(), String> {
        if self.code_dims == 0 {
            return Err(
                "deform_encode: code_dims is 0; the warp code needs at least 1 column".into(),
            );
        }
        if self.n_freqs > 16 || self.width() > MAX_IO_DIMS {
            return Err(format!(
                "deform_encode: L = {} frequencies and a {}-wide code make rows of {} columns; \
                 the deformation MLP takes at most {MAX_IO_DIMS} (3 + 6 L + code_dims): reduce \
                 n_freqs or code_dims",
                self.n_freqs,
                self.code_dims,
                3u64 + 6 * self.n_freqs as u64 + self.code_dims as u64
            ));
        }
        Ok(())
    }
}

/// Why `alpha` is unusable as the window's position, if it is: it must be
/// finite (values past `[0, L]` act as the nearer end).
pub fn check_alpha(alpha: f32) -> Result<(), String> {
    if !alpha.is_finite() {
        return Err(format!("deform_encode: window alpha {alpha} is not finite"));
    }
    Ok(())
}

/// The window's weight of frequency `j`:
/// `(1 - cos(pi clamp(alpha - j, 0, 1))) / 2`, exactly 0 and 1 at the ends.
pub fn deform_window(alpha: f32, j: u32) -> f32 {
    let t = (alpha - j as f32).clamp(0.0, 1.0);
    if t >= 1.0 {
        1.0
    } else if t <= 0.0 {
        0.0
    } else {
        0.5 * (1.0 - (std::f32::consts::PI * t).cos())
    }
}

/// `2^j pi` in f32 (exact scaling of the rounded pi).
fn frequency(j: u32) -> f32 {
    std::f32::consts::PI * 2f32.powi(j as i32)
}

/// The code row of `image` in a table of `rows` rows (clamped to the last).
fn code_row(image: u32, rows: usize) -> usize {
    (image as usize).min(rows.saturating_sub(1))
}

/// Forward over `n = positions.len() / 3` points: `[n, width]`.
/// `positions`: `[n, 3]` (box units); `image`: `[n]`; `codes`:
/// `[rows, code_dims]`.
pub fn deform_encode_forward(
    cfg: &DeformEncodeConfig,
    positions: &[f32],
    image: &[u32],
    codes: &[f32],
    alpha: f32,
) -> Vec<f32> {
    let (w, cd) = (cfg.width() as usize, cfg.code_dims as usize);
    let rows = codes.len() / cd;
    let n = positions.len() / 3;
    let mut out = vec![0.0f32; n * w];
    for i in 0..n {
        let row = &mut out[i * w..(i + 1) * w];
        let u: Vec<f32> = positions[3 * i..3 * i + 3]
            .iter()
            .map(|&x| 2.0 * x - 1.0)
            .collect();
        row[..3].copy_from_slice(&u);
        for j in 0..cfg.n_freqs {
            let wj = deform_window(alpha, j);
            for (a, &ua) in u.iter().enumerate() {
                let phase = frequency(j) * ua;
                let col = cfg.sin_column(j, a as u32) as usize;
                row[col] = wj * phase.sin();
                row[col + 3] = wj * phase.cos();
            }
        }
        let r = code_row(image[i], rows);
        row[cfg.code_col() as usize..].copy_from_slice(&codes[r * cd..(r + 1) * cd]);
    }
    out
}

/// Adds the codes' gradient into `d_codes` (`[rows, code_dims]`):
/// `d_codes[image[i], k] += sum over points i of d_out[i, code_col + k]`,
/// each entry's sum in f64, over `n = image.len()` points of `d_out`
/// (`[n, width]`).
pub fn deform_encode_backward_codes(
    cfg: &DeformEncodeConfig,
    d_out: &[f32],
    image: &[u32],
    d_codes: &mut [f32],
) {
    let (w, cd, col) = (
        cfg.width() as usize,
        cfg.code_dims as usize,
        cfg.code_col() as usize,
    );
    let rows = d_codes.len() / cd;
    let mut sums = vec![0.0f64; rows * cd];
    for (i, &img) in image.iter().enumerate() {
        let r = code_row(img, rows);
        for k in 0..cd {
            sums[r * cd + k] += d_out[i * w + col + k] as f64;
        }
    }
    for (d, s) in d_codes.iter_mut().zip(sums) {
        *d += s as f32;
    }
}

/// The gradient with respect to the positions, `[n, 3]`, from `d_out`
/// (`[n, width]`): `d x_a = 2 (d u_a + sum_j w_j 2^j pi (cos(phase) d sin -
/// sin(phase) d cos))`. Not a kernel (no trainer needs it: the sample
/// positions are not learned); for tests and analytic Jacobians.
pub fn deform_encode_backward_positions(
    cfg: &DeformEncodeConfig,
    positions: &[f32],
    alpha: f32,
    d_out: &[f32],
) -> Vec<f32> {
    let w = cfg.width() as usize;
    let n = positions.len() / 3;
    let mut out = vec![0.0f32; 3 * n];
    for i in 0..n {
        let g = &d_out[i * w..(i + 1) * w];
        for a in 0..3 {
            let u = 2.0 * positions[3 * i + a] as f64 - 1.0;
            let mut du = g[a] as f64;
            for j in 0..cfg.n_freqs {
                let f = frequency(j) as f64;
                let col = cfg.sin_column(j, a as u32) as usize;
                let phase = f * u;
                du += deform_window(alpha, j) as f64
                    * f
                    * (phase.cos() * g[col] as f64 - phase.sin() * g[col + 3] as f64);
            }
            out[3 * i + a] = (2.0 * du) as f32;
        }
    }
    out
}
