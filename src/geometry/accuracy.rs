//! Geometric accuracy against known geometry: depth errors against exact
//! depth maps, Chamfer distance and F-score against points sampled on the
//! true surfaces.

use glam::Vec3;
use serde::Serialize;

use crate::data::Camera;
use crate::geometry::knn::nearest_distances;
use crate::geometry::marching::Mesh;
use crate::rng::Rng;
use crate::scene::{Ray, Scene};

/// Depth errors over the pixels where both maps are finite (foreground).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct DepthErrors {
    /// Pixels where both are foreground.
    pub pixels: usize,
    /// Pixels foreground in the truth only (missed).
    pub missed: usize,
    /// Pixels foreground in the prediction only.
    pub spurious: usize,
    /// `sqrt(mean (pred - truth)^2)`, scene units.
    pub rmse: f64,
    /// `mean |pred - truth| / truth`.
    pub abs_rel: f64,
}

impl DepthErrors {
    /// Errors of `pred` against `truth` (same layout; `+inf` = background).
    pub fn of(pred: &[f32], truth: &[f32]) -> DepthErrors {
        let mut e = DepthErrors::default();
        let (mut sq, mut rel) = (0.0f64, 0.0f64);
        for (&p, &t) in pred.iter().zip(truth) {
            match (p.is_finite(), t.is_finite()) {
                (true, true) => {
                    let d = (p - t) as f64;
                    sq += d * d;
                    rel += d.abs() / (t as f64).abs().max(1e-9);
                    e.pixels += 1;
                }
                (false, true) => e.missed += 1,
                (true, false) => e.spurious += 1,
                (false, false) => {}
            }
        }
        if e.pixels > 0 {
            e.rmse = (sq / e.pixels as f64).sqrt();
            e.abs_rel = rel / e.pixels as f64;
        }
        e
    }

    /// Pools several views' errors (weighted by their pixel counts).
    pub fn pool(views: &[DepthErrors]) -> DepthErrors {
        let mut e = DepthErrors::default();
        let (mut sq, mut rel) = (0.0, 0.0);
        for v in views {
            e.pixels += v.pixels;
            e.missed += v.missed;
            e.spurious += v.spurious;
            sq += v.rmse * v.rmse * v.pixels as f64;
            rel += v.abs_rel * v.pixels as f64;
        }
        if e.pixels > 0 {
            e.rmse = (sq / e.pixels as f64).sqrt();
            e.abs_rel = rel / e.pixels as f64;
        }
        e
    }
}

/// Chamfer distance and F-score of a predicted point set against a true one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SurfaceErrors {
    /// Predicted points.
    pub predicted: usize,
    /// True points.
    pub reference: usize,
    /// Mean distance from predicted to true points ("accuracy").
    pub accuracy: f64,
    /// Mean distance from true to predicted points ("completeness").
    pub completeness: f64,
    /// `(accuracy + completeness) / 2`.
    pub chamfer: f64,
    /// The F-score's distance threshold.
    pub threshold: f64,
    /// Share of predicted points within `threshold` of the truth.
    pub precision: f64,
    /// Share of true points within `threshold` of the prediction.
    pub recall: f64,
    /// `2 P R / (P + R)`.
    pub fscore: f64,
}

impl SurfaceErrors {
    /// Errors of `predicted` against `reference` with F-score threshold `tau`.
    pub fn of(predicted: &[Vec3], reference: &[Vec3], tau: f32) -> SurfaceErrors {
        let mut e = SurfaceErrors {
            predicted: predicted.len(),
            reference: reference.len(),
            threshold: tau as f64,
            ..Default::default()
        };
        if predicted.is_empty() || reference.is_empty() {
            e.accuracy = f64::INFINITY;
            e.completeness = f64::INFINITY;
            e.chamfer = f64::INFINITY;
            return e;
        }
        let to_truth = nearest_distances(predicted, reference);
        let to_pred = nearest_distances(reference, predicted);
        let mean = |d: &[f32]| d.iter().map(|&x| x as f64).sum::<f64>() / d.len() as f64;
        let within = |d: &[f32]| d.iter().filter(|&&x| x <= tau).count() as f64 / d.len() as f64;
        e.accuracy = mean(&to_truth);
        e.completeness = mean(&to_pred);
        e.chamfer = 0.5 * (e.accuracy + e.completeness);
        e.precision = within(&to_truth);
        e.recall = within(&to_pred);
        if e.precision + e.recall > 0.0 {
            e.fscore = 2.0 * e.precision * e.recall / (e.precision + e.recall);
        }
        e
    }
}

/// `n` points on the true surfaces of `scene` that at least one of
/// `cameras` sees (inside its image, and the first hit along the ray
/// towards the point lies within `1e-4` relative of it): the observable
/// geometry, which is all a reconstruction from those views can recover.
pub fn visible_surface_points(
    scene: &Scene,
    cameras: &[Camera],
    n: usize,
    rng: &mut Rng,
) -> Vec<Vec3> {
    let sees = |cam: &Camera, p: Vec3| -> bool {
        let Some(px) = cam.project(p) else {
            return false;
        };
        let k = &cam.intrinsics;
        if px.x < 0.0 || px.y < 0.0 || px.x >= k.width as f32 || px.y >= k.height as f32 {
            return false;
        }
        let o = cam.origin();
        let to = p - o;
        let dist = to.length();
        match scene.intersect(&Ray {
            origin: o,
            dir: to / dist,
        }) {
            Some(hit) => (hit.t - dist).abs() <= 1e-4 * dist.max(1.0),
            None => false,
        }
    };
    let mut out = Vec::with_capacity(n);
    // Draw in batches until enough visible points are found (bounded).
    for _ in 0..64 {
        if out.len() >= n {
            break;
        }
        for p in scene.sample_surface(n, rng) {
            if out.len() < n && cameras.iter().any(|c| sees(c, p)) {
                out.push(p);
            }
        }
    }
    out
}

/// `n` points uniformly distributed (by area) on `mesh`'s triangles.
pub fn sample_mesh(mesh: &Mesh, n: usize, rng: &mut Rng) -> Vec<Vec3> {
    let mut cdf = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0f64;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize].as_dvec3());
        total += 0.5 * (b - a).cross(c - a).length();
        cdf.push(total);
    }
    if total <= 0.0 {
        return Vec::new();
    }
    (0..n)
        .map(|_| {
            let pick = rng.f32() as f64 * total;
            let k = cdf.partition_point(|&c| c < pick).min(cdf.len() - 1);
            let [a, b, c] = mesh.triangles[k].map(|i| mesh.vertices[i as usize]);
            let (mut u, mut v) = (rng.f32(), rng.f32());
            if u + v > 1.0 {
                u = 1.0 - u;
                v = 1.0 - v;
            }
            a + (b - a) * u + (c - a) * v
        })
        .collect()
}
