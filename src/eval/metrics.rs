//! PSNR and SSIM as NeRF papers report them.
//!
//! Both take two images of the same shape, row-major `[h, w, 3]` `f32`
//! (linear float RGB in `[0, 1]`, the ground truth composited on the
//! render's background), and compute in `f64`. Mismatched shapes are a
//! programming error and panic with a message saying which.
//!
//! **PSNR**: `10 log10(1 / MSE)`, the MSE over all pixels and channels
//! (peak value 1). Identical images give `f64::INFINITY`.
//!
//! **SSIM** (Wang, Bovik, Sheikh & Simoncelli 2004), with the conventions
//! of the common NeRF evaluation code (the JAX `compute_ssim` of
//! mip-NeRF / RegNeRF, which matches `skimage`'s `gaussian_weights=True,
//! use_sample_covariance=False`):
//! - an 11 x 11 Gaussian window, sigma 1.5, normalised to sum 1, applied
//!   separably;
//! - `K1 = 0.01`, `K2 = 0.03`, dynamic range `L = 1`, so
//!   `C1 = (K1 L)^2`, `C2 = (K2 L)^2`;
//! - local statistics are the window-weighted (population) moments:
//!   `mu = G * x`, `sigma_x^2 = G * x^2 - mu_x^2` (clamped at 0 against
//!   rounding), `sigma_xy = G * (x y) - mu_x mu_y` (clamped to
//!   `|sigma_xy| <= sigma_x sigma_y`);
//! - the SSIM map is computed over the **valid** region only (no padding:
//!   window centres at least 5 pixels from every border, an output of
//!   `(w - 10) x (h - 10)`), averaged over that region, per channel, and the
//!   three channel means are averaged.
//!
//! Images smaller than the window (under 11 pixels in width or height) use
//! the largest odd window that fits (same sigma, renormalised) instead of
//! failing; such numbers are not comparable with published ones.

use serde::{Serialize, Serializer};
use serde_json::Value;

/// SSIM window side (pixels).
pub const SSIM_WINDOW: usize = 11;
/// SSIM Gaussian sigma (pixels).
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM luminance constant `K1`.
pub const SSIM_K1: f64 = 0.01;
/// SSIM contrast constant `K2`.
pub const SSIM_K2: f64 = 0.03;

fn check_shapes(what: &str, pred: &[f32], target: &[f32]) {
    assert_eq!(
        pred.len(),
        target.len(),
        "{what}: prediction has {} values, target {}",
        pred.len(),
        target.len()
    );
    assert!(!pred.is_empty(), "{what}: empty images");
}

/// Mean squared error over all pixels and channels, in `f64`.
///
/// Panics when the lengths differ or the images are empty.
pub fn mse(pred: &[f32], target: &[f32]) -> f64 {
    check_shapes("mse", pred, target);
    let sum: f64 = pred
        .iter()
        .zip(target)
        .map(|(&p, &t)| {
            let d = p as f64 - t as f64;
            d * d
        })
        .sum();
    sum / pred.len() as f64
}

/// Peak signal-to-noise ratio in dB, peak value 1: `10 log10(1 / MSE)`,
/// the MSE over all pixels and channels. Identical images give
/// `f64::INFINITY` (JSON writers spell it `"inf"`, see [`json_f64`]).
///
/// Works on any two equally long buffers (the layout does not matter);
/// panics when the lengths differ or the images are empty.
pub fn psnr(pred: &[f32], target: &[f32]) -> f64 {
    let m = mse(pred, target);
    if m == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / m).log10()
    }
}

/// The normalised 1-D Gaussian of `size` taps (odd), centred.
pub fn gaussian_window(size: usize, sigma: f64) -> Vec<f64> {
    let half = (size / 2) as f64;
    let taps: Vec<f64> = (0..size)
        .map(|i| {
            let d = i as f64 - half;
            (-0.5 * d * d / (sigma * sigma)).exp()
        })
        .collect();
    let sum: f64 = taps.iter().sum();
    taps.iter().map(|t| t / sum).collect()
}

/// Filters a `w x h` plane with the separable window `taps` (x then y),
/// keeping only the valid region: `(w - k + 1) x (h - k + 1)`.
fn filter_valid(plane: &[f64], w: usize, h: usize, taps: &[f64]) -> Vec<f64> {
    let k = taps.len();
    let (ow, oh) = (w + 1 - k, h + 1 - k);
    let mut rows = vec![0.0; h * ow];
    for y in 0..h {
        for x in 0..ow {
            let src = &plane[y * w + x..y * w + x + k];
            rows[y * ow + x] = taps.iter().zip(src).map(|(t, v)| t * v).sum();
        }
    }
    let mut out = vec![0.0; oh * ow];
    for y in 0..oh {
        for x in 0..ow {
            out[y * ow + x] = taps
                .iter()
                .enumerate()
                .map(|(i, t)| t * rows[(y + i) * ow + x])
                .sum();
        }
    }
    out
}

/// The mean SSIM of one channel (`w x h` planes).
fn ssim_plane(x: &[f64], y: &[f64], w: usize, h: usize, taps: &[f64]) -> f64 {
    let c1 = (SSIM_K1 * 1.0) * (SSIM_K1 * 1.0);
    let c2 = (SSIM_K2 * 1.0) * (SSIM_K2 * 1.0);
    let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f64> = x.iter().zip(y).map(|(a, b)| a * b).collect();
    let mu_x = filter_valid(x, w, h, taps);
    let mu_y = filter_valid(y, w, h, taps);
    let e_xx = filter_valid(&xx, w, h, taps);
    let e_yy = filter_valid(&yy, w, h, taps);
    let e_xy = filter_valid(&xy, w, h, taps);
    let mut sum = 0.0;
    for i in 0..mu_x.len() {
        let (mx, my) = (mu_x[i], mu_y[i]);
        let var_x = (e_xx[i] - mx * mx).max(0.0);
        let var_y = (e_yy[i] - my * my).max(0.0);
        let cov = e_xy[i] - mx * my;
        // |cov| <= sigma_x sigma_y holds exactly; enforce it against rounding.
        let cov = cov.signum() * cov.abs().min((var_x * var_y).sqrt());
        // Written so that swapping x and y gives bit-identical results.
        let num = (2.0 * (mx * my) + c1) * (2.0 * cov + c2);
        let den = (mx * mx + my * my + c1) * (var_x + var_y + c2);
        sum += num / den;
    }
    sum / mu_x.len() as f64
}

/// Structural similarity of two `[h, w, 3]` images, in `(-1, 1]` (1 for
/// identical images), with the conventions in the [module docs](self):
/// 11 x 11 Gaussian window (sigma 1.5), `K1 = 0.01`, `K2 = 0.03`, `L = 1`,
/// valid region only, channels averaged. Symmetric in its arguments.
///
/// Panics when a buffer is not `width * height * 3` long or the image is
/// empty.
pub fn ssim(pred: &[f32], target: &[f32], width: u32, height: u32) -> f64 {
    let (w, h) = (width as usize, height as usize);
    check_shapes("ssim", pred, target);
    assert_eq!(
        pred.len(),
        w * h * 3,
        "ssim: {} values for a {width}x{height} RGB image",
        pred.len()
    );
    // The largest odd window that fits, 11 for any image of 11 x 11 or more.
    let mut k = SSIM_WINDOW.min(w).min(h);
    if k % 2 == 0 {
        k -= 1;
    }
    let taps = gaussian_window(k, SSIM_SIGMA);
    let mut total = 0.0;
    for c in 0..3 {
        let x: Vec<f64> = pred.iter().skip(c).step_by(3).map(|&v| v as f64).collect();
        let y: Vec<f64> = target
            .iter()
            .skip(c)
            .step_by(3)
            .map(|&v| v as f64)
            .collect();
        total += ssim_plane(&x, &y, w, h, &taps);
    }
    total / 3.0
}

/// `x` as a JSON value that is always valid JSON: a number when finite,
/// else the string `"inf"`, `"-inf"` or `"nan"` (`serde_json` would write
/// `null`, losing the distinction). PSNR of identical images is `"inf"`.
pub fn json_f64(x: f64) -> Value {
    match serde_json::Number::from_f64(x) {
        Some(n) => Value::Number(n),
        None => Value::String(non_finite_name(x).to_string()),
    }
}

fn non_finite_name(x: f64) -> &'static str {
    if x.is_nan() {
        "nan"
    } else if x > 0.0 {
        "inf"
    } else {
        "-inf"
    }
}

/// Serialises an `f64` as [`json_f64`] does: non-finite values as strings.
fn serialize_f64<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    if x.is_finite() {
        s.serialize_f64(*x)
    } else {
        s.serialize_str(non_finite_name(*x))
    }
}

/// The metrics of one evaluated view.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PerView {
    /// The view's index in its split.
    pub index: usize,
    /// The ground-truth image file (as the dataset names it).
    pub file: String,
    /// PSNR in dB; `"inf"` in JSON for a perfect match.
    #[serde(serialize_with = "serialize_f64")]
    pub psnr: f64,
    /// SSIM.
    #[serde(serialize_with = "serialize_f64")]
    pub ssim: f64,
    /// The view's scale (`Frame::scale`: 1 as loaded; 2, 4, 8 for a
    /// multiscale split's smaller copies).
    pub scale: u32,
}

/// The means over one scale's views (multiscale evaluation, Mip-NeRF's
/// protocol: each scale's mean PSNR and SSIM, and their average).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScaleSummary {
    /// The scale (1 full resolution, 2 half, ...).
    pub scale: u32,
    /// Views at this scale.
    pub views: usize,
    /// Mean PSNR of those views.
    #[serde(serialize_with = "serialize_f64")]
    pub mean_psnr: f64,
    /// Mean SSIM of those views.
    #[serde(serialize_with = "serialize_f64")]
    pub mean_ssim: f64,
}

/// The metrics of a split: per-view values and their means.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Mean of the per-view PSNRs (the NeRF convention; not the PSNR of
    /// the mean MSE). `"inf"` in JSON if any view is a perfect match,
    /// `"nan"` when there are no views.
    #[serde(serialize_with = "serialize_f64")]
    pub mean_psnr: f64,
    /// Mean of the per-view SSIMs (`"nan"` in JSON when there are no views).
    #[serde(serialize_with = "serialize_f64")]
    pub mean_ssim: f64,
    /// Every view, in the order given.
    pub views: Vec<PerView>,
    /// With views at more than one scale, each scale's means, ascending
    /// (empty, and absent from JSON, otherwise). `mean_psnr` and
    /// `mean_ssim` are then the average over scales of these (Mip-NeRF's
    /// "average" column), which equals the mean over views when every scale
    /// has the same views.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub per_scale: Vec<ScaleSummary>,
}

impl Summary {
    /// The summary of `views`: their means (NaN for no views).
    pub fn from_views(views: Vec<PerView>) -> Summary {
        let mean = |vs: &[&PerView], f: fn(&PerView) -> f64| {
            vs.iter().map(|v| f(v)).sum::<f64>() / vs.len() as f64
        };
        let all: Vec<&PerView> = views.iter().collect();
        let mut scales: Vec<u32> = views.iter().map(|v| v.scale).collect();
        scales.sort_unstable();
        scales.dedup();
        let per_scale: Vec<ScaleSummary> = if scales.len() > 1 {
            scales
                .iter()
                .map(|&scale| {
                    let vs: Vec<&PerView> = views.iter().filter(|v| v.scale == scale).collect();
                    ScaleSummary {
                        scale,
                        views: vs.len(),
                        mean_psnr: mean(&vs, |v| v.psnr),
                        mean_ssim: mean(&vs, |v| v.ssim),
                    }
                })
                .collect()
        } else {
            Vec::new()
        };
        let (mean_psnr, mean_ssim) = if per_scale.is_empty() {
            (mean(&all, |v| v.psnr), mean(&all, |v| v.ssim))
        } else {
            let k = per_scale.len() as f64;
            (
                per_scale.iter().map(|s| s.mean_psnr).sum::<f64>() / k,
                per_scale.iter().map(|s| s.mean_ssim).sum::<f64>() / k,
            )
        };
        Summary {
            mean_psnr,
            mean_ssim,
            views,
            per_scale,
        }
    }

    /// The summary as a JSON value (always valid JSON, see [`json_f64`]).
    pub fn to_json(&self) -> Value {
        serde_json::to_value(self).expect("a Summary always serialises")
    }
}
