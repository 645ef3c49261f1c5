//! Evaluation: image metrics ([`metrics`]: PSNR and SSIM, as NeRF papers
//! report them) and the files an evaluation writes ([`output`]: PNG, depth
//! EXR, colourised depth preview, animated GIF, metrics JSON) or streams
//! ([`video`]: MP4 / WebM through the system's ffmpeg).
//!
//! Metrics take linear float RGB images, row-major `[h, w, 3]` `f32` in
//! `[0, 1]`, with the ground truth composited on the same background as the
//! render ([`crate::data::Image::rgb_f32`]). Every file is encoded in memory
//! and written through [`crate::io::write_atomic`] (temporary file + rename,
//! parent folders created), or, for a video, encoded by ffmpeg into the same
//! temporary file and renamed when it has finished, so a reader never sees
//! half a file.

pub mod metrics;
pub mod output;
pub mod video;

pub use metrics::{json_f64, psnr, ssim, PerView, ScaleSummary, Summary};
pub use output::{
    depth_preview_range, to_rgb8, unpremultiply, viridis, write_depth_exr, write_depth_preview,
    write_gif, write_metrics_json, write_png_rgb, write_png_rgba, DEPTH_BACKGROUND,
};
pub use video::{Ffmpeg, VideoChoice, VideoEncoder, VideoFormat, FFMPEG_ENV};
