//! Oracle of `glsl/conical_frustum.comp` (shared math in
//! `glsl/common/conical_frustum.glsl`): each sample of a ray as a conical
//! frustum of the ray's cone, approximated by a Gaussian with a diagonal
//! covariance, as Mip-NeRF does (Barron et al. 2021, "Mip-NeRF: A Multiscale
//! Representation for Anti-Aliasing Neural Radiance Fields", section 3.1,
//! eq. 7 and its appendix; `conical_frustum_to_gaussian` with `diag=True`,
//! the stable form). Host side: [`crate::kernels::conical_frustum`].
//!
//! # The cone and its frustums
//! Ray `r` is `o + t d` (world units, `d` of unit length) with the cone of
//! base radius `radius` (per unit distance along `d`: the cone's radius at
//! `t` is `radius * t`; see [`crate::oracle::ray_batch`] for how a camera's
//! pixel footprint gives it). Its samples are the dense trainer's
//! (`rays [R]` (u32 offset, u32 count), per sample `t`, `dt`;
//! [`crate::oracle::hierarchical`]): **sample `s` is the interval `[t0, t1]
//! = [t_s - dt_s / 2, t_s + dt_s / 2]`** of the cone, so its midpoint is
//! `mu = t_s` and its half-width `hw = dt_s / 2` exactly (the mip resampling
//! writes interval midpoints and widths; the hierarchical sampler's `dt`,
//! the step to the next sample, makes the interval start half a step
//! before `t_s`). A frustum is the set of points `o + t d + rho`, `t in
//! [t0, t1]`, `rho` perpendicular to `d` with `|rho| <= radius * t`.
//!
//! # The Gaussian (Mip-NeRF's stable closed form)
//! With `mu`, `hw` as above and `q = hw^2 / (3 mu^2 + hw^2)`:
//! - `t_mean = mu + 2 mu hw^2 / (3 mu^2 + hw^2) = mu + 2 mu q`;
//! - `t_var = hw^2 / 3 - (4/15) hw^4 (12 mu^2 - hw^2) / (3 mu^2 + hw^2)^2 =
//!   hw^2 / 3 - (4/15) q^2 (12 mu^2 - hw^2)`;
//! - `r_var = radius^2 (mu^2 / 4 + (5/12) hw^2 - (4/15) hw^4 / (3 mu^2 +
//!   hw^2)) = radius^2 (mu^2 / 4 + (5/12) hw^2 - (4/15) hw^2 q)`;
//! - `mean = o + t_mean d`, `cov_diag = t_var d^2 + r_var (1 - d^2 / |d|^2)`
//!   per axis (`|d|^2` floored at `1e-10`, as Mip-NeRF does; for a unit
//!   `d` it is 1).
//!
//! These are the exact mean and per-axis variance of a point drawn
//! uniformly from the frustum's volume (`t` with density proportional to
//! `t^2` on `[t0, t1]`, uniform over the disc of radius `radius * t`);
//! `tests/suite/conical_frustum.rs` checks that by Monte Carlo. Written with `q`,
//! the form needs no `(3 mu^2 + hw^2)^2` (which underflows for tiny
//! intervals) and `q` lies in `[0, 1]`; the one division is guarded: `q =
//! hw^2 / max(3 mu^2 + hw^2, f32::MIN_POSITIVE)`, so a zero-width sample at
//! the origin (`mu = hw = 0`) gets `q = 0` and an all-zero Gaussian at `o`,
//! never a NaN.
//!
//! # Output: in the box's normalised coordinates
//! The dense trainer's positions live in `u = (p - box_min) * inv_size` (the
//! box given as [`crate::oracle::hierarchical::SamplerParams`] gives it), so
//! the Gaussian is written there: `mean_n = (mean - box_min) * inv_size`,
//! `var_n = cov_diag * inv_size^2` per axis (a diagonal covariance scales
//! exactly so). The mean is not clamped to the box.
//!
//! No backward pass: nothing upstream of the frustums (rays, `t`, `dt`) is
//! learned.
//!
//! Every operation is in f32, in the kernel's order.

use crate::data::Aabb;
use crate::oracle::hierarchical::SamplerParams;

/// Samples per ray at most: half of llvmpipe's 65535-iteration loop budget
/// per invocation (the kernel loops over a ray's samples), as
/// [`crate::oracle::hierarchical::MAX_STRATIFIED`]. The kernel writes at
/// most this many samples of a ray.
pub const MAX_SAMPLES_PER_RAY: u32 = 32768;

/// Floor of `|d|^2` (Mip-NeRF's `jnp.maximum(1e-10, ...)`).
pub const MIN_DIR_NORM_SQ: f32 = 1e-10;

/// `4 / 15`, as the literal the kernel uses.
#[allow(clippy::excessive_precision)]
const FOUR_FIFTEENTHS: f32 = 0.266_666_666_666_666_67;

/// `5 / 12`, as the literal the kernel uses.
#[allow(clippy::excessive_precision)]
const FIVE_TWELFTHS: f32 = 0.416_666_666_666_666_67;

/// The box whose normalised coordinates the Gaussians are written in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrustumParams {
    /// The box's minimum corner (world units).
    pub box_min: [f32; 3],
    /// `1 / (max - min)` per axis (1 / world units).
    pub inv_size: [f32; 3],
}

impl FrustumParams {
    /// The normalised coordinates of `aabb`.
    pub fn new(aabb: &Aabb) -> Self {
        FrustumParams {
            box_min: aabb.min.to_array(),
            inv_size: (1.0 / aabb.size()).to_array(),
        }
    }

    /// Why the parameters are unusable, if they are.
    pub fn validate(&self) -> Result<(), String> {
        if self.inv_size.iter().any(|&v| !(v.is_finite() && v > 0.0))
            || self.box_min.iter().any(|v| !v.is_finite())
        {
            return Err(format!(
                "conical frustum: the box (min {:?}, 1 / size {:?}) must be finite with a \
                 positive size on every axis",
                self.box_min, self.inv_size
            ));
        }
        Ok(())
    }
}

impl From<&SamplerParams> for FrustumParams {
    /// The same box as the hierarchical sampler's (its `near_min` plays no
    /// part here).
    fn from(p: &SamplerParams) -> Self {
        FrustumParams {
            box_min: p.box_min,
            inv_size: p.inv_size,
        }
    }
}

/// The moments along the cone of the interval with midpoint `mu` and
/// half-width `hw` (world units) of a cone of base radius `radius`:
/// `(t_mean, t_var, r_var)` (see the module doc).
pub fn frustum_moments(mu: f32, hw: f32, radius: f32) -> (f32, f32, f32) {
    let mu2 = mu * mu;
    let hw2 = hw * hw;
    let denom = 3.0 * mu2 + hw2;
    let q = hw2 / denom.max(f32::MIN_POSITIVE);
    let t_mean = mu + (2.0 * mu) * q;
    let t_var = hw2 / 3.0 - FOUR_FIFTEENTHS * (q * q) * (12.0 * mu2 - hw2);
    let r_var = (radius * radius) * (mu2 * 0.25 + FIVE_TWELFTHS * hw2 - FOUR_FIFTEENTHS * hw2 * q);
    (t_mean, t_var, r_var)
}

/// The Gaussian of one sample, in the box's normalised coordinates:
/// `(mean_n, var_n)`, for the ray `origin + t dir` of cone `radius` and the
/// interval `[t - dt/2, t + dt/2]`.
pub fn frustum_gaussian(
    params: &FrustumParams,
    origin: [f32; 3],
    dir: [f32; 3],
    radius: f32,
    t: f32,
    dt: f32,
) -> ([f32; 3], [f32; 3]) {
    let (t_mean, t_var, r_var) = frustum_moments(t, 0.5 * dt, radius);
    let d2: [f32; 3] = std::array::from_fn(|k| dir[k] * dir[k]);
    let norm2 = (d2[0] + d2[1] + d2[2]).max(MIN_DIR_NORM_SQ);
    let mean = std::array::from_fn(|k| {
        ((origin[k] + t_mean * dir[k]) - params.box_min[k]) * params.inv_size[k]
    });
    let var = std::array::from_fn(|k| {
        let cov = t_var * d2[k] + r_var * (1.0 - d2[k] / norm2);
        cov * (params.inv_size[k] * params.inv_size[k])
    });
    (mean, var)
}

/// Means and variances of every sample: `(mean [S, 3], var [S, 3])`, both
/// normalised to the box, `S = t.len()`.
///
/// `origins`, `dirs`: `[R, 3]` (world units, `dirs` unit); `radius`: `[R]`;
/// `rays`: `[R]` (offset, count) into `t`, `dt` (`[S]`, world units).
/// Samples outside every ray stay 0 (the kernel leaves them unwritten).
/// Errs on a ray of more than [`MAX_SAMPLES_PER_RAY`] samples or one that
/// runs past `S`, which the kernel cannot report (it clamps both).
pub fn conical_frustum(
    params: &FrustumParams,
    origins: &[f32],
    dirs: &[f32],
    radius: &[f32],
    rays: &[[u32; 2]],
    t: &[f32],
    dt: &[f32],
) -> Result<(Vec<f32>, Vec<f32>), String> {
    params.validate()?;
    let n_rays = rays.len();
    if origins.len() < 3 * n_rays || dirs.len() < 3 * n_rays || radius.len() < n_rays {
        return Err(format!(
            "conical frustum: {n_rays} rays need {} origin and direction values and {n_rays} \
             radii, got {}, {} and {}",
            3 * n_rays,
            origins.len(),
            dirs.len(),
            radius.len()
        ));
    }
    if dt.len() != t.len() {
        return Err(format!(
            "conical frustum: {} t but {} dt",
            t.len(),
            dt.len()
        ));
    }
    let s = t.len();
    let mut mean = vec![0.0f32; 3 * s];
    let mut var = vec![0.0f32; 3 * s];
    for (r, &[offset, count]) in rays.iter().enumerate() {
        if count > MAX_SAMPLES_PER_RAY {
            return Err(format!(
                "conical frustum: ray {r} has {count} samples, at most {MAX_SAMPLES_PER_RAY} \
                 are supported"
            ));
        }
        if offset as u64 + count as u64 > s as u64 {
            return Err(format!(
                "conical frustum: ray {r}'s samples {offset} + {count} run past the {s} samples"
            ));
        }
        let o = [origins[3 * r], origins[3 * r + 1], origins[3 * r + 2]];
        let d = [dirs[3 * r], dirs[3 * r + 1], dirs[3 * r + 2]];
        for i in offset as usize..(offset + count) as usize {
            let (m, v) = frustum_gaussian(params, o, d, radius[r], t[i], dt[i]);
            mean[3 * i..3 * i + 3].copy_from_slice(&m);
            var[3 * i..3 * i + 3].copy_from_slice(&v);
        }
    }
    Ok((mean, var))
}
