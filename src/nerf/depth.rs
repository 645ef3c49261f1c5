//! Per-pixel depth of a rendered view ([`Rendered`]): the expected depth
//! (`sum w t / opacity`) or the median depth (where the accumulated weight
//! reaches 0.5), both distances along the unit ray. The render job writes them
//! as depth maps; [`crate::geometry`] builds point clouds and meshes on them.

use crate::nerf::trainer::Rendered;

/// Which per-pixel depth to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum DepthKind {
    /// `sum w t / opacity`: smooth, but mixes surfaces at silhouettes.
    Expected,
    /// Where the accumulated weight reaches 0.5: one surface, quantised to
    /// the march step.
    Median,
}

impl std::str::FromStr for DepthKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "expected" => Ok(DepthKind::Expected),
            "median" => Ok(DepthKind::Median),
            other => Err(format!("depth kind '{other}': use expected or median")),
        }
    }
}

/// The least opacity [`expected_depth`] divides by.
pub const EXPECTED_DEPTH_MIN_OPACITY: f32 = 1e-3;

/// The expected depth of each pixel (`sum w t / opacity`), `+inf` where the
/// opacity is below [`EXPECTED_DEPTH_MIN_OPACITY`] (nothing to divide by):
/// what the render job writes as `NAME_depth.exr` and previews, and what
/// the viewer's depth toggle shows.
pub fn expected_depth(r: &Rendered) -> Vec<f32> {
    ray_depth(r, DepthKind::Expected, EXPECTED_DEPTH_MIN_OPACITY)
}

/// Distance along each pixel's unit ray, `+inf` where the pixel is background
/// (opacity below `min_opacity`, or below 0.5 for the median, which exists
/// only there).
pub fn ray_depth(r: &Rendered, kind: DepthKind, min_opacity: f32) -> Vec<f32> {
    (0..r.opacity.len())
        .map(|i| {
            let a = r.opacity[i];
            if a < min_opacity || a <= 0.0 {
                return f32::INFINITY;
            }
            match kind {
                DepthKind::Expected => r.depth[i] / a,
                DepthKind::Median => match r.median_depth.get(i) {
                    Some(&m) if a >= 0.5 && m > 0.0 => m,
                    _ => f32::INFINITY,
                },
            }
        })
        .collect()
}
