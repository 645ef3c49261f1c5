//! Oracle of `glsl/background_loss.comp`: Nerfies' background regulariser
//! (Park et al. 2021, "Nerfies", section 3.4, eq. 11): points known to be
//! static (Nerfies: from structure from motion on the background) should
//! not move under the warp.
//!
//! Per point `k` at row `first + k` of `points` (unwarped) and `warped`
//! (their warps, box units): `r^2 = |x' - x|^2`, `loss = weight c^2
//! rho(r^2)` with the Geman-McClure `rho` of the elastic loss
//! ([`super::elastic_loss::geman_mcclure`]), and `d x' = (d loss / d r^2)
//! 2 (x' - x)`.
//!
//! The scale: Nerfies' code uses `scale=0.03` for the background loss
//! (`compute_background_loss` in its `train.py`, the elastic loss's
//! figure; the `0.001` in its configs is `background_noise_std`, the
//! jitter it adds to the static points before warping them). In Nerfies'
//! scene units `0.03` is a small displacement; in box units (`[0, 1]^3`)
//! [`NERFIES_BACKGROUND_SCALE`] keeps the figure and the caller scales it
//! with the box if it wants the same physical size. As for the elastic
//! loss, Nerfies multiplies `rho` by `c` rather than `c^2`.
//!
//! In f64; the kernel computes the same in f32.

use super::elastic_loss::geman_mcclure;

/// Nerfies' Geman-McClure scale for the background loss (box units here).
pub const NERFIES_BACKGROUND_SCALE: f32 = 0.03;

/// Why the arguments cannot make a loss, if they cannot.
pub fn check_background_args(c: f32, weight: f32) -> Result<(), String> {
    if !(c.is_finite() && c > 0.0) {
        return Err(format!(
            "background_loss: scale c = {c}, must be positive and finite"
        ));
    }
    if !weight.is_finite() {
        return Err(format!("background_loss: weight {weight} is not finite"));
    }
    Ok(())
}

/// The `b` points at rows `[first, first + b)`: returns the loss `[b]` and
/// writes `d_warped` (`[rows, 3]`) at the same rows only.
pub fn background_loss(
    points: &[f32],
    warped: &[f32],
    first: usize,
    b: usize,
    (c, weight): (f32, f32),
    d_warped: &mut [f32],
) -> Vec<f32> {
    (first..first + b)
        .map(|row| {
            let d: Vec<f64> = (0..3)
                .map(|i| warped[3 * row + i] as f64 - points[3 * row + i] as f64)
                .collect();
            let r2 = d.iter().map(|v| v * v).sum();
            let (loss, d_r2) = geman_mcclure(r2, c as f64, weight as f64);
            for (i, di) in d.iter().enumerate() {
                d_warped[3 * row + i] = (2.0 * d_r2 * di) as f32;
            }
            loss as f32
        })
        .collect()
}
