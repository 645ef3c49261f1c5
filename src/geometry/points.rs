//! Depth maps and point clouds from rendered views: the expected depth
//! (`sum w t / opacity`) or the median depth (where the accumulated weight
//! reaches 0.5), both distances along the unit ray; z-depth for comparison
//! with the generator's depth files; back-projection of confident pixels;
//! voxel thinning; statistical outlier removal. The per-pixel depths
//! ([`ray_depth`]) are [`crate::nerf::depth`]'s, re-exported here.

use glam::Vec3;

use crate::data::Camera;
use crate::geometry::knn::statistical_inliers;
use crate::nerf::trainer::Rendered;

pub use crate::nerf::depth::{ray_depth, DepthKind};

/// Ray distance to z-depth (along the camera's -Z axis, the generator's
/// convention): `t * dot(dir, forward)` with the pixel-centre ray's unit
/// direction; infinity stays infinity.
pub fn ray_to_z_depth(camera: &Camera, depth: &[f32]) -> Vec<f32> {
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    let forward = camera.forward();
    let mut out = Vec::with_capacity(depth.len());
    for y in 0..h {
        for x in 0..w {
            let t = depth[(y * w + x) as usize];
            let (_, d) = camera.ray(x as f32 + 0.5, y as f32 + 0.5);
            out.push(if t.is_finite() { t * d.dot(forward) } else { t });
        }
    }
    out
}

/// A coloured point cloud.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// `[n]` positions.
    pub positions: Vec<Vec3>,
    /// `[n]` colours in `[0, 1]`.
    pub colors: Vec<[f32; 3]>,
}

impl PointCloud {
    /// Keeps the points whose flag is set.
    pub fn retain(&mut self, keep: &[bool]) {
        let mut k = keep.iter();
        self.positions.retain(|_| *k.next().unwrap_or(&false));
        let mut k = keep.iter();
        self.colors.retain(|_| *k.next().unwrap_or(&false));
    }

    /// Appends another cloud.
    pub fn extend(&mut self, other: PointCloud) {
        self.positions.extend(other.positions);
        self.colors.extend(other.colors);
    }
}

/// Back-projects the pixels of `r` (rendered from `camera` over
/// `background`) whose opacity is at least `min_opacity`: position
/// `origin + t dir` on the pixel-centre ray, colour the rendered colour with
/// the background's share removed (`(C - (1 - a) bg) / a`).
pub fn back_project(
    camera: &Camera,
    r: &Rendered,
    background: [f32; 3],
    kind: DepthKind,
    min_opacity: f32,
) -> PointCloud {
    let depth = ray_depth(r, kind, min_opacity);
    let mut cloud = PointCloud::default();
    for y in 0..r.height {
        for x in 0..r.width {
            let i = (y * r.width + x) as usize;
            let t = depth[i];
            if !t.is_finite() {
                continue;
            }
            let (o, d) = camera.ray(x as f32 + 0.5, y as f32 + 0.5);
            let a = r.opacity[i].clamp(1e-6, 1.0);
            let c: [f32; 3] = std::array::from_fn(|k| {
                ((r.rgb[3 * i + k] - (1.0 - a) * background[k]) / a).clamp(0.0, 1.0)
            });
            cloud.positions.push(o + d * t);
            cloud.colors.push(c);
        }
    }
    cloud
}

/// Thins a cloud to one point per cubic voxel of side `voxel` (the mean of
/// the points and colours that fall in it). Output order follows each
/// voxel's first point.
pub fn voxel_downsample(cloud: &PointCloud, voxel: f32) -> PointCloud {
    let mut index: std::collections::HashMap<[i64; 3], usize> = Default::default();
    let mut sums: Vec<(Vec3, Vec3, f32)> = Vec::new();
    for (p, c) in cloud.positions.iter().zip(&cloud.colors) {
        let key = (*p / voxel).floor().as_dvec3().to_array().map(|v| v as i64);
        let at = *index.entry(key).or_insert_with(|| {
            sums.push((Vec3::ZERO, Vec3::ZERO, 0.0));
            sums.len() - 1
        });
        let s = &mut sums[at];
        s.0 += *p;
        s.1 += Vec3::from(*c);
        s.2 += 1.0;
    }
    PointCloud {
        positions: sums.iter().map(|s| s.0 / s.2).collect(),
        colors: sums.iter().map(|s| (s.1 / s.2).to_array()).collect(),
    }
}

/// Drops floaters: statistical outlier removal over the `k` nearest
/// neighbours with `std_ratio` ([`statistical_inliers`]). Returns how many
/// points it removed.
pub fn remove_outliers(cloud: &mut PointCloud, k: usize, std_ratio: f32) -> usize {
    let keep = statistical_inliers(&cloud.positions, k, std_ratio);
    let before = cloud.positions.len();
    cloud.retain(&keep);
    before - cloud.positions.len()
}
