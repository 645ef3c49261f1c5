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

use glam::{Mat3, Vec3};

use super::camera::Camera;
use super::{Dataset, DatasetError};
use crate::rng::Rng;

/// Mixed into the seed so the noise does not share a stream with the
/// model's initialisation from the same `--seed`.
const POSE_NOISE_STREAM: u64 = 0x706f_7365_6e6f_6973;
/// See [`POSE_NOISE_STREAM`].
const SUBSET_STREAM: u64 = 0x7375_6273_6574_7669;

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
