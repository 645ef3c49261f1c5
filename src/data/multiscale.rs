//! Mip-NeRF's multiscale datasets (Barron et al. 2021, section 5, "multiscale
//! Blender"): every image of a split at full, 1/2, 1/4 and 1/8 resolution,
//! so that a model is trained and scored on views at several distances'
//! worth of footprint.
//!
//! Each smaller copy is the loaded image box-filtered by `2^k` in
//! premultiplied alpha ([`crate::data::Image::downscale`]: a `2^k x 2^k`
//! block's colour weighted by alpha, so transparent pixels' colours do not
//! bleed in), and its camera the loaded one with focal lengths and principal
//! point divided by `2^k` ([`crate::data::Camera::downscaled`]): pixel `i` of
//! the copy covers the loaded image's pixels `2^k i .. 2^k (i + 1)`. Sizes
//! round down as Mip-NeRF's halving does (`w // 2` each time): an 800-pixel
//! image gives 400, 200 and 100, a 200-pixel one 100, 50 and 25.
//!
//! # The loss weighting
//! Mip-NeRF draws training pixels uniformly over every pixel of every scale
//! and weights each one's loss by its area in the full-resolution image
//! (`lossmult`: 1, 4, 16, 64), normalising by the batch's total weight, so
//! that the few low-resolution pixels count as much in all as the many
//! full-resolution ones: the expected loss is the mean over scales of each
//! scale's mean pixel loss. vknerf's ray batches (`glsl/ray_batch.comp`)
//! draw an image uniformly and then a pixel of it uniformly: every scale
//! gets a quarter of the rays and each scale's pixels are drawn evenly, so
//! the unweighted mean loss of a batch has that same expectation, the
//! mean over scales of each scale's mean pixel loss, with less variance
//! than reweighting a uniform pixel draw. The per-pixel weight that gives
//! Mip-NeRF's objective under this draw is therefore 1, and none is
//! applied; `tests/suite/datasets.rs` checks that each scale gets its share.

use super::{Dataset, DatasetError, Frame};

/// Mip-NeRF's number of scales: full, 1/2, 1/4, 1/8.
pub const MULTISCALE_LEVELS: u32 = 4;

/// `dataset` with every frame at `levels` scales: the frames as loaded
/// (`scale` 1), then all of them at 1/2 (`scale` 2), then at 1/4, and so on
/// (scale-major, as Mip-NeRF's converter lists them). Depth files apply to
/// the full-resolution frames only (the copies get none). Fails, naming the
/// frame's file, when a copy would have no pixels.
pub fn multiscale(dataset: &Dataset, levels: u32) -> Result<Dataset, DatasetError> {
    if !(1..=8).contains(&levels) {
        return Err(DatasetError::InvalidValue {
            path: dataset.source.clone(),
            field: "multiscale".into(),
            message: format!("{levels} scales; use 1 to 8 (Mip-NeRF uses {MULTISCALE_LEVELS})"),
        });
    }
    let mut frames = Vec::with_capacity(dataset.frames.len() * levels as usize);
    for k in 0..levels {
        let n = 1u32 << k;
        for f in &dataset.frames {
            if k == 0 {
                frames.push(f.clone());
                continue;
            }
            let (w, h) = (f.image.width / n, f.image.height / n);
            if w == 0 || h == 0 {
                return Err(DatasetError::InvalidValue {
                    path: f.file.clone(),
                    field: "multiscale".into(),
                    message: format!(
                        "the {}x{} image has no pixels at 1/{n} scale; use fewer scales or a \
                         smaller --downscale",
                        f.image.width, f.image.height
                    ),
                });
            }
            frames.push(Frame {
                camera: f.camera.downscaled(n),
                image: f.image.downscale(n),
                file: f.file.clone(),
                depth_file: None,
                bounds: f.bounds,
                scale: f.scale * n,
                time: f.time,
                warp_id: f.warp_id,
                appearance_id: f.appearance_id,
            });
        }
    }
    let mut out = dataset.clone();
    out.frames = frames;
    out.description = format!(
        "{}; multiscale: {levels} scales (1 to 1/{})",
        dataset.description,
        1u32 << (levels - 1)
    );
    Ok(out)
}

/// The distinct scales of `frames`, ascending.
pub fn scales_of(frames: &[Frame]) -> Vec<u32> {
    let mut s: Vec<u32> = frames.iter().map(|f| f.scale).collect();
    s.sort_unstable();
    s.dedup();
    s
}
