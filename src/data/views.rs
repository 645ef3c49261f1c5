//! Training-view edits for stability studies, behind `vknerf train
//! --perturb-poses DEG,PCT` and `--train-views N`: noise on the training
//! cameras' poses (as BARF's synthetic experiments) and an evenly spread
//! subset of the views (RegNeRF's few-view setting), both seeded.
//!
//! # The pose noise
//! Each camera's orientation is turned by exactly `degrees` about an axis
//! drawn uniformly on the sphere (its centre stays where it is: the rotation
//! is of the camera-to-world's rotation part, `R' = Q R`), and its centre is
//! moved by exactly `percent`% of its distance to the scene centre in a
//! direction drawn uniformly on the sphere. So the stated figures are each
//! camera's error, not a spread: a camera's rotation error is `degrees` and
//! its translation error `percent`% of its distance. The scene centre is the
//! scene box's centre (for forward-facing scenes, whose box is in NDC, the
//! point at the mean of the views' bounds along the mean viewing direction
//! from the mean camera centre; at 1 unit without bounds).
//!
//! # The subset
//! `n` views of the split's `m`, in its order: view `floor((i + u) m / n)`
//! for `i = 0 .. n`, with one offset `u` in `[0, 1)` drawn from the seed, so
//! the views are spread evenly over the order (consecutive picks are
//! `floor(m / n)` or `ceil(m / n)` apart) and one seed always picks the same.
//!
//! # Image noise and exposure (`--image-noise SIGMA`, `--exposure-spread LO,HI`)
//! Edits of the training photos' colour channels (alpha is kept), in 8
//! bits as a camera writes them: [`add_image_noise`] adds Gaussian noise of
//! standard deviation `sigma` (in units of the full range, 1 = 255) to every
//! colour value, independently, rounded and clamped to [0, 1];
//! [`spread_exposures`] scales each photo's colour by one factor drawn
//! **log-uniformly** in `[lo, hi]` (`exp(U(ln lo, ln hi))`: equal odds for
//! each stop of exposure), rounded and clipped at 255 as an overexposed
//! photo is ([`scale_exposures`] with given factors). Where a pixel's alpha
//! is 0 its colour is never seen, so the edits show on the object only.

use glam::{Mat3, Vec3};

use super::camera::Camera;
use super::{Dataset, DatasetError};
use crate::rng::Rng;

/// Mixed into the seed so the noise does not share a stream with the
/// model's initialisation from the same `--seed`.
const POSE_NOISE_STREAM: u64 = 0x706f_7365_6e6f_6973;
/// See [`POSE_NOISE_STREAM`].
const SUBSET_STREAM: u64 = 0x7375_6273_6574_7669;
/// See [`POSE_NOISE_STREAM`].
const IMAGE_NOISE_STREAM: u64 = 0x696d_676e_6f69_7365;
/// See [`POSE_NOISE_STREAM`].
const EXPOSURE_STREAM: u64 = 0x6578_706f_7375_7265;

fn invalid(ds: &Dataset, field: &str, message: String) -> DatasetError {
    DatasetError::InvalidValue {
        path: ds.source.clone(),
        field: field.into(),
        message,
    }
}

/// The point the pose noise measures camera distances from (see the module
/// documentation).
pub fn scene_centre(ds: &Dataset) -> Vec3 {
    if ds.ndc.is_none() {
        return 0.5 * (ds.aabb.min + ds.aabb.max);
    }
    let n = ds.frames.len().max(1) as f32;
    let centre: Vec3 = ds
        .frames
        .iter()
        .map(|f| f.camera.c2w.w_axis.truncate())
        .sum::<Vec3>()
        / n;
    let forward: Vec3 = ds
        .frames
        .iter()
        .map(|f| -f.camera.c2w.z_axis.truncate())
        .sum::<Vec3>()
        .normalize_or_zero();
    let bounds: Vec<f32> = ds
        .frames
        .iter()
        .filter_map(|f| f.bounds.map(|[a, b]| 0.5 * (a + b)))
        .collect();
    let depth = if bounds.is_empty() {
        1.0
    } else {
        bounds.iter().sum::<f32>() / bounds.len() as f32
    };
    centre + depth * forward
}

/// Perturbs every camera of `ds` (use it on the training split only): its
/// orientation turned by exactly `degrees` about a uniformly random axis
/// and its centre moved by `percent`% of its distance to
/// [`scene_centre`] in a uniformly random direction, drawn from `seed`.
/// `degrees` in `[0, 180]`, `percent` finite and at least 0.
pub fn perturb_poses(
    ds: &mut Dataset,
    degrees: f32,
    percent: f32,
    seed: u64,
) -> Result<(), DatasetError> {
    if !(0.0..=180.0).contains(&degrees) {
        return Err(invalid(
            ds,
            "perturb-poses",
            format!("rotation noise {degrees} degrees; give 0 to 180"),
        ));
    }
    if !(percent.is_finite() && percent >= 0.0) {
        return Err(invalid(
            ds,
            "perturb-poses",
            format!("translation noise {percent}%; give a finite percentage, at least 0"),
        ));
    }
    let centre = scene_centre(ds);
    let mut cameras: Vec<Camera> = ds.frames.iter().map(|f| f.camera).collect();
    perturb_cameras(&mut cameras, degrees, percent, centre, seed);
    for (f, c) in ds.frames.iter_mut().zip(cameras) {
        f.camera = c;
    }
    ds.description.push_str(&format!(
        "; poses perturbed by {degrees} degrees and {percent}% of the camera distance \
         (seed {seed})"
    ));
    Ok(())
}

/// [`perturb_poses`] on bare cameras: each orientation turned by exactly
/// `degrees` about a uniformly random axis (about the camera's own centre)
/// and each centre moved by `percent`% of its distance to `centre` in a
/// uniformly random direction, drawn from `seed`. Unchecked magnitudes.
pub fn perturb_cameras(
    cameras: &mut [Camera],
    degrees: f32,
    percent: f32,
    centre: Vec3,
    seed: u64,
) {
    let mut rng = Rng::new(seed ^ POSE_NOISE_STREAM);
    for c in cameras {
        let axis = Vec3::from_slice(&rng.unit_vectors(1));
        let dir = Vec3::from_slice(&rng.unit_vectors(1));
        let c2w = c.c2w;
        let rot = Mat3::from_axis_angle(axis, degrees.to_radians()) * Mat3::from_mat4(c2w);
        let pos = c2w.w_axis.truncate();
        let pos = pos + (0.01 * percent * (pos - centre).length()) * dir;
        c.c2w = super::camera::pose(rot, pos);
    }
}

/// The indices [`subset_views`] keeps of `m` views for `n` and `seed`.
pub fn subset_indices(m: usize, n: usize, seed: u64) -> Vec<usize> {
    let u = Rng::new(seed ^ SUBSET_STREAM).f32() as f64;
    (0..n)
        .map(|i| (((i as f64 + u) * m as f64 / n as f64).floor() as usize).min(m - 1))
        .collect()
}

/// Keeps `n` of `ds`'s views (1 to all of them), evenly spread over its
/// order ([`subset_indices`]); returns the kept views' indices.
pub fn subset_views(ds: &mut Dataset, n: usize, seed: u64) -> Result<Vec<usize>, DatasetError> {
    let m = ds.frames.len();
    if n == 0 || n > m {
        return Err(invalid(
            ds,
            "train-views",
            format!("{n} training views; the split has {m}: give 1 to {m}"),
        ));
    }
    let keep = subset_indices(m, n, seed);
    let frames = std::mem::take(&mut ds.frames);
    ds.frames = keep.iter().map(|&i| frames[i].clone()).collect();
    ds.description
        .push_str(&format!("; {n} of its {m} views kept (seed {seed})"));
    Ok(keep)
}

/// Adds Gaussian noise of standard deviation `sigma` (fraction of the full
/// range) to every colour value of every frame of `ds` (use it on the
/// training split only), rounded and clamped to [0, 255]; alpha is kept.
/// Drawn from `seed`. `sigma` finite, 0 to 1.
pub fn add_image_noise(ds: &mut Dataset, sigma: f32, seed: u64) -> Result<(), DatasetError> {
    if !(sigma.is_finite() && (0.0..=1.0).contains(&sigma)) {
        return Err(invalid(
            ds,
            "image-noise",
            format!("noise sigma {sigma}; give a fraction of the full range, 0 to 1"),
        ));
    }
    let mut rng = Rng::new(seed ^ IMAGE_NOISE_STREAM);
    for f in &mut ds.frames {
        let c = f.image.channels as usize;
        for px in f.image.pixels.chunks_exact_mut(c) {
            for v in &mut px[..3] {
                let x = *v as f32 + 255.0 * sigma * rng.normal();
                *v = x.round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    ds.description.push_str(&format!(
        "; Gaussian noise of sigma {sigma} on the colours (seed {seed})"
    ));
    Ok(())
}

/// The factors [`spread_exposures`] scales `n` images by: log-uniform in
/// `[lo, hi]`, drawn from `seed`.
pub fn exposure_factors(n: usize, lo: f32, hi: f32, seed: u64) -> Vec<f32> {
    let mut rng = Rng::new(seed ^ EXPOSURE_STREAM);
    let (a, b) = (lo.ln(), hi.ln());
    (0..n).map(|_| rng.range(a, b).exp()).collect()
}

/// Scales frame `i`'s colour (not its alpha) by `factors[i]`, in 8 bits
/// (rounded, clipped at 255). One factor per frame of `ds`.
pub fn scale_exposures(ds: &mut Dataset, factors: &[f32]) -> Result<(), DatasetError> {
    if factors.len() != ds.frames.len() {
        return Err(invalid(
            ds,
            "exposure-spread",
            format!(
                "{} exposure factors for {} views",
                factors.len(),
                ds.frames.len()
            ),
        ));
    }
    for (f, &k) in ds.frames.iter_mut().zip(factors) {
        let c = f.image.channels as usize;
        for px in f.image.pixels.chunks_exact_mut(c) {
            for v in &mut px[..3] {
                *v = (*v as f32 * k).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    Ok(())
}

/// Scales each frame's colour of `ds` (use it on the training split only)
/// by its own factor, log-uniform in `[lo, hi]` ([`exposure_factors`] from
/// `seed`; [`scale_exposures`]); returns the factors. `0 < lo <= hi`,
/// both finite.
pub fn spread_exposures(
    ds: &mut Dataset,
    lo: f32,
    hi: f32,
    seed: u64,
) -> Result<Vec<f32>, DatasetError> {
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
        return Err(invalid(
            ds,
            "exposure-spread",
            format!("exposure factors {lo},{hi}; give LO,HI with 0 < LO <= HI"),
        ));
    }
    let factors = exposure_factors(ds.frames.len(), lo, hi, seed);
    scale_exposures(ds, &factors)?;
    ds.description.push_str(&format!(
        "; each view's exposure scaled by a factor log-uniform in [{lo}, {hi}] (seed {seed})"
    ));
    Ok(factors)
}
