//! `vknerf-bench render`: milliseconds per frame of `Trainer::render` at fixed
//! sizes (the orbit camera, the dataset camera's intrinsics scaled), with the
//! samples per ray the renderer composites and the samples its field
//! evaluates (`Rendered::samples`, `Rendered::samples_evaluated`), and its
//! device time by stage.

use std::time::Instant;

use super::Spread;
use crate::data::Camera;
use crate::data::Dataset;
use crate::error::{Error, Result};
use crate::nerf::trainer::Trainer;

/// One size's figures.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RenderRow {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Wall milliseconds per frame over the repeats.
    pub ms: Spread,
    /// Rays (pixels) per frame.
    pub rays: u64,
    /// Samples composited per frame (up to early termination).
    pub samples: u64,
    /// Samples the field evaluated per frame.
    pub samples_evaluated: u64,
    /// `samples / rays`.
    pub samples_per_ray: f64,
    /// Evaluated samples per second at the median time.
    pub samples_per_second: f64,
    /// Rays per second at the median time.
    pub rays_per_second: f64,
    /// Device ms per frame by stage (the last repeat).
    pub stage_ms: Vec<(String, f64)>,
}

/// `camera` with its intrinsics scaled to `width` pixels across.
pub fn scaled(camera: &Camera, width: u32) -> Camera {
    let mut c = *camera;
    c.intrinsics = c.intrinsics.scaled_to_width(width);
    c
}

/// Times `trainer.render` at each width (`warmup` untimed frames first).
pub fn run(
    trainer: &Trainer<'_>,
    dataset: &Dataset,
    widths: &[u32],
    warmup: usize,
    repeats: usize,
) -> Result<Vec<RenderRow>> {
    let orbit = crate::nerf::run::orbit_cameras(dataset, 8)?;
    let base = orbit
        .first()
        .ok_or_else(|| Error::Invalid("render: no orbit camera".into()))?;
    // A deformable model renders an instant (the first training frame's),
    // warp included, as its views are rendered.
    let frame = trainer.field.deformation.is_some().then_some(0);
    let mut rows = Vec::new();
    for &w in widths {
        let camera = scaled(base, w);
        let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
        for _ in 0..warmup {
            trainer.render_at(&camera, dataset.background, frame)?;
        }
        let mut ms = Vec::new();
        let mut last = None;
        for _ in 0..repeats.max(1) {
            let start = Instant::now();
            let r = trainer.render_at(&camera, dataset.background, frame)?;
            ms.push(start.elapsed().as_secs_f64() * 1e3);
            last = Some(r);
        }
        let r = last.expect("at least one repeat");
        let ms = Spread::of(&ms);
        let rays = w as u64 * h as u64;
        let secs = ms.median.max(1e-9) * 1e-3;
        rows.push(RenderRow {
            width: w,
            height: h,
            ms,
            rays,
            samples: r.samples,
            samples_evaluated: r.samples_evaluated,
            samples_per_ray: r.samples as f64 / rays.max(1) as f64,
            samples_per_second: r.samples_evaluated as f64 / secs,
            rays_per_second: rays as f64 / secs,
            stage_ms: r.stage_ms,
        });
    }
    Ok(rows)
}

/// A human-readable table, then each size's device time by stage.
pub fn format_table(rows: &[RenderRow]) -> String {
    let mut s = format!(
        "{:>9} {:>10} {:>10} {:>10} {:>12} {:>14} {:>12} {:>12}\n",
        "size", "ms median", "min", "max", "samples/ray", "evaluated/ray", "samples/s", "rays/s"
    );
    for r in rows {
        s += &format!(
            "{:>9} {:>10.1} {:>10.1} {:>10.1} {:>12.2} {:>14.2} {:>12.3e} {:>12.3e}\n",
            format!("{}x{}", r.width, r.height),
            r.ms.median,
            r.ms.min,
            r.ms.max,
            r.samples_per_ray,
            r.samples_evaluated as f64 / r.rays.max(1) as f64,
            r.samples_per_second,
            r.rays_per_second
        );
    }
    for r in rows {
        s += &format!("{}x{} device ms by stage:", r.width, r.height);
        for (name, ms) in &r.stage_ms {
            s += &format!("  {name} {ms:.1}");
        }
        s += "\n";
    }
    s
}
