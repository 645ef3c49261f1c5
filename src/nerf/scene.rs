//! What a trained model knows of its scene beyond its parameters, stored in
//! every checkpoint (`__metadata__.scene`): the kind of scene, the box and
//! its cascades, the NDC map of a forward-facing scene, the capture-to-world
//! transform, the background and the training cameras. With it `render
//! --split orbit` and `export` need no dataset, and exports can go back to
//! the capture's own coordinates.
//!
//! Also here: the camera paths for videos (an orbit for objects and
//! unbounded scenes, NeRF's spiral for forward-facing ones) and the map of a
//! forward-facing scene's NDC depths back to world distances.

use std::collections::BTreeMap;

use glam::{Mat4, Vec3};
use serde::{Deserialize, Serialize};

use crate::data::{Aabb, Camera, Dataset, Distortion, Intrinsics, Ndc, SceneKind, SceneTransform};
use crate::error::{Error, Result};
use crate::nerf::trainer::Rendered;

/// A camera as a checkpoint stores it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredCamera {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Focal lengths and principal point, pixels.
    pub fx: f32,
    /// See `fx`.
    pub fy: f32,
    /// See `fx`.
    pub cx: f32,
    /// See `fx`.
    pub cy: f32,
    /// OpenCV `k1 k2 p1 p2`, if distorted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<[f32; 4]>,
    /// Camera-to-world, column-major (OpenGL camera axes).
    pub c2w: [f32; 16],
}

impl StoredCamera {
    /// From a camera.
    pub fn of(c: &Camera) -> Self {
        let k = &c.intrinsics;
        StoredCamera {
            width: k.width,
            height: k.height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            distortion: k.distortion.map(|d| [d.k1, d.k2, d.p1, d.p2]),
            c2w: c.c2w.to_cols_array(),
        }
    }

    /// The camera.
    pub fn camera(&self) -> Camera {
        let distortion = self
            .distortion
            .map(|[k1, k2, p1, p2]| Distortion { k1, k2, p1, p2 });
        Camera::new(
            Intrinsics {
                width: self.width,
                height: self.height,
                fx: self.fx,
                fy: self.fy,
                cx: self.cx,
                cy: self.cy,
                distortion,
            },
            Mat4::from_cols_array(&self.c2w),
        )
    }
}

/// The scene of a model (see the module documentation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneInfo {
    /// The kind of scene.
    pub kind: SceneKind,
    /// The scene box (the innermost cascade).
    pub aabb: [[f32; 3]; 2],
    /// Occupancy cascades.
    pub cascades: u32,
    /// NDC, for forward-facing scenes.
    pub ndc: Option<Ndc>,
    /// Capture -> world.
    pub transform: SceneTransform,
    /// The background renders are composited on.
    pub background: [f32; 3],
    /// The training cameras.
    #[serde(default)]
    pub cameras: Vec<StoredCamera>,
    /// Per training view, the near / far depth bounds, where the data has them.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bounds: Vec<[f32; 2]>,
    /// Per training view, its capture time in `[0, 1]` (moving scenes;
    /// empty for a static one).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub times: Vec<f32>,
    /// Per training view, its warp id (moving scenes: Nerfies' `warp_id`;
    /// empty for a static one). A view elsewhere with the same warp id was
    /// taken at the same instant.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub warp_ids: Vec<u32>,
}

impl SceneInfo {
    /// A dataset's (its frames' cameras included).
    pub fn of(dataset: &Dataset) -> Self {
        SceneInfo {
            kind: dataset.kind,
            aabb: [dataset.aabb.min.to_array(), dataset.aabb.max.to_array()],
            cascades: dataset.cascades,
            ndc: dataset.ndc,
            transform: dataset.transform,
            background: dataset.background,
            cameras: dataset
                .frames
                .iter()
                .map(|f| StoredCamera::of(&f.camera))
                .collect(),
            bounds: dataset.frames.iter().filter_map(|f| f.bounds).collect(),
            times: dataset.frames.iter().filter_map(|f| f.time).collect(),
            warp_ids: dataset.frames.iter().filter_map(|f| f.warp_id).collect(),
        }
    }

    /// The training view taken at the instant of warp id `warp_id` (the
    /// first with it): the row of a deformable model's warp codes a view
    /// with that id renders with. `None` where no training view has it, or
    /// the scene is static.
    pub fn training_frame_of(&self, warp_id: u32) -> Option<u32> {
        self.warp_ids
            .iter()
            .position(|&w| w == warp_id)
            .map(|i| i as u32)
    }

    /// The training view whose time is nearest `time` (`None` for a static
    /// scene).
    pub fn training_frame_at(&self, time: f32) -> Option<u32> {
        self.times
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1 - time).abs().total_cmp(&(b.1 - time).abs()))
            .map(|(i, _)| i as u32)
    }

    /// The scene box.
    pub fn aabb(&self) -> Aabb {
        Aabb::new(Vec3::from(self.aabb[0]), Vec3::from(self.aabb[1]))
    }

    /// The box the field spans (the outermost cascade).
    pub fn domain(&self) -> Aabb {
        crate::data::domain_of(&self.aabb(), self.cascades)
    }

    /// The training cameras.
    pub fn cameras(&self) -> Vec<Camera> {
        self.cameras.iter().map(StoredCamera::camera).collect()
    }

    /// As JSON text.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("plain data")
    }

    /// From a checkpoint's metadata; `None` for checkpoints written before
    /// scenes were stored.
    pub fn from_metadata(metadata: &BTreeMap<String, String>) -> Result<Option<Self>> {
        match metadata.get("scene") {
            None => Ok(None),
            Some(text) => serde_json::from_str(text)
                .map(Some)
                .map_err(|e| Error::Invalid(format!("checkpoint: field __metadata__.scene: {e}"))),
        }
    }

    /// Checks that a dataset is the scene a model was trained on: the same
    /// kind, box, cascades and NDC map (its cameras may be any views).
    pub fn check_matches(&self, dataset: &Dataset) -> Result<()> {
        let other = SceneInfo::of(dataset);
        let same = self.kind == other.kind
            && self.aabb == other.aabb
            && self.cascades == other.cascades
            && self.ndc == other.ndc;
        if same {
            return Ok(());
        }
        Err(Error::Invalid(format!(
            "the checkpoint's scene ({} scene, box {:?}, {} cascade(s), NDC {:?}) differs from \
             the dataset's ({} scene, box {:?}, {} cascade(s), NDC {:?}); load the data the model \
             was trained on, with the same --scene and --format",
            self.kind,
            self.aabb,
            self.cascades,
            self.ndc,
            other.kind,
            other.aabb,
            other.cascades,
            other.ndc
        )))
    }

    /// `n` cameras for a video of the scene, with the first training
    /// camera's intrinsics: NeRF's spiral for forward-facing scenes
    /// ([`spiral_path`]), else an orbit ([`orbit_path`]).
    pub fn video_path(&self, n: usize) -> Result<Vec<Camera>> {
        let cameras = self.cameras();
        if cameras.is_empty() {
            return Err(Error::Invalid(
                "video path: the scene has no cameras".into(),
            ));
        }
        Ok(match self.kind {
            SceneKind::Forward => spiral_path(&cameras, &self.bounds, n),
            _ => orbit_path(&self.aabb().center(), &cameras, self.kind, n),
        })
    }
}

/// `n` cameras on a circle around `center`, looking at it with world +Z up:
/// for objects at the first camera's distance, 25 degrees above the horizon;
/// for unbounded scenes at the training cameras' mean distance and mean
/// elevation (a walk around the subject, as the capture was).
pub fn orbit_path(center: &Vec3, cameras: &[Camera], kind: SceneKind, n: usize) -> Vec<Camera> {
    let first = &cameras[0];
    let (radius, elevation) = match kind {
        SceneKind::Object => ((first.origin() - *center).length(), 25f32.to_radians()),
        _ => {
            let k = cameras.len() as f32;
            let radius = cameras
                .iter()
                .map(|c| (c.origin() - *center).length())
                .sum::<f32>()
                / k;
            let elevation = cameras
                .iter()
                .map(|c| {
                    let v = c.origin() - *center;
                    (v.z / v.length().max(1e-12)).clamp(-1.0, 1.0).asin()
                })
                .sum::<f32>()
                / k;
            (radius, elevation)
        }
    };
    (0..n)
        .map(|i| {
            let a = i as f32 / n as f32 * std::f32::consts::TAU;
            let eye = *center
                + radius
                    * Vec3::new(
                        elevation.cos() * a.cos(),
                        elevation.cos() * a.sin(),
                        elevation.sin(),
                    );
            Camera::look_at(first.intrinsics, eye, *center, Vec3::Z)
        })
        .collect()
}

/// NeRF's `render_path_spiral` for a forward-facing rig in the average
/// camera's frame (cameras near the origin looking down -Z): two turns of a
/// spiral whose radii are the 90th percentile of the cameras' |x|, |y|, |z|,
/// looking at the focus depth `1 / (0.25 / near + 0.75 / far)` (NeRF's
/// `dt = 0.75` mix of the nearest and farthest bounds; without bounds, near
/// 1.33 and far 10x that), the z radius moving at half the rate.
pub fn spiral_path(cameras: &[Camera], bounds: &[[f32; 2]], n: usize) -> Vec<Camera> {
    let pct90 = |axis: usize| {
        let mut v: Vec<f32> = cameras.iter().map(|c| c.origin()[axis].abs()).collect();
        v.sort_by(f32::total_cmp);
        v[((v.len() - 1) as f32 * 0.9).round() as usize]
    };
    let rads = Vec3::new(pct90(0), pct90(1), pct90(2));
    let near = bounds
        .iter()
        .map(|b| b[0])
        .fold(f32::INFINITY, f32::min)
        .min(1e30);
    let far = bounds.iter().map(|b| b[1]).fold(0.0f32, f32::max);
    let (near, far) = if near.is_finite() && near < 1e30 && far > near {
        (0.9 * near, 5.0 * far)
    } else {
        (1.0 / crate::data::normalize::LLFF_BD_FACTOR, 13.3)
    };
    let focal = 1.0 / (0.25 / near + 0.75 / far);
    let first = &cameras[0];
    (0..n)
        .map(|i| {
            let theta = i as f32 / n as f32 * 2.0 * std::f32::consts::TAU;
            let eye = Vec3::new(theta.cos(), -theta.sin(), -(0.5 * theta).sin()) * rads;
            Camera::look_at(first.intrinsics, eye, Vec3::new(0.0, 0.0, -focal), Vec3::Y)
        })
        .collect()
}

/// The world point of an NDC point of a forward-facing scene (the inverse of
/// the map in [`Ndc`]): `z = 2 near / (z' - 1)`, `x = -x' z / fx_ndc`,
/// `y = -y' z / fy_ndc`. Points at `z' >= 1` (infinity) are held at
/// `z' = 1 - 1e-4`, 20000 near-plane distances away.
pub fn ndc_to_world(ndc: &Ndc, p: Vec3) -> Vec3 {
    let zn = p.z.min(1.0 - 1e-4);
    let z = 2.0 * ndc.near / (zn - 1.0);
    Vec3::new(-p.x * z / ndc.fx_ndc, -p.y * z / ndc.fy_ndc, z)
}

/// Which coordinates exports are written in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExportFrame {
    /// vknerf's normalised world (what the model and its cameras use).
    #[default]
    World,
    /// The capture's own coordinates (COLMAP's or LLFF's), through the
    /// inverse of the dataset's normalisation.
    Capture,
}

impl std::str::FromStr for ExportFrame {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "world" => Ok(ExportFrame::World),
            "capture" => Ok(ExportFrame::Capture),
            _ => Err(format!("unknown frame '{s}' (world or capture)")),
        }
    }
}

impl SceneInfo {
    /// A world point (not NDC) in `frame`.
    pub fn point_to(&self, p: Vec3, frame: ExportFrame) -> Vec3 {
        match frame {
            ExportFrame::World => p,
            ExportFrame::Capture => self.transform.to_capture(p),
        }
    }

    /// A camera in `frame`.
    pub fn camera_to(&self, c: &Camera, frame: ExportFrame) -> Camera {
        match frame {
            ExportFrame::World => *c,
            ExportFrame::Capture => {
                Camera::new(c.intrinsics, self.transform.c2w_to_capture(&c.c2w))
            }
        }
    }

    /// World distances in `frame`'s units.
    pub fn distance_to(&self, d: f32, frame: ExportFrame) -> f32 {
        match frame {
            ExportFrame::World => d,
            ExportFrame::Capture => d / self.transform.scale,
        }
    }
}

/// Maps a rendered view of a forward-facing scene from NDC to the world:
/// each pixel's expected and median depth are distances along its NDC ray
/// (the marcher steps in NDC); they become distances along the camera's unit
/// world ray. An NDC point at `z' >= 1` lies at infinity. Expected depth is
/// opacity-weighted on both sides (`depth = opacity * distance`); the NDC
/// distance is mapped, not averaged again, so it is the world point of the
/// NDC-expected depth.
pub fn ndc_depth_to_world(ndc: &Ndc, camera: &Camera, r: &mut Rendered) {
    let params = crate::oracle::ray_batch::CameraParams::from_camera(camera).with_ndc(Some(*ndc));
    let plain = crate::oracle::ray_batch::CameraParams::from_camera(camera);
    let w = r.width;
    let to_world = |p: u32, t: f32| -> f32 {
        let (x, y) = ((p % w) as f32 + 0.5, (p / w) as f32 + 0.5);
        let (on, dn) = crate::oracle::ray_batch::camera_ray(&params, x, y);
        let (ow, dw) = crate::oracle::ray_batch::camera_ray(&plain, x, y);
        let zn = on[2] + t * dn[2];
        if zn >= 1.0 - 1e-7 {
            return f32::INFINITY;
        }
        let z = 2.0 * ndc.near / (zn - 1.0);
        let dz = dw[2].min(-1e-6);
        ((z - ow[2]) / dz).max(0.0)
    };
    for p in 0..r.depth.len() as u32 {
        let i = p as usize;
        let a = r.opacity[i];
        if a > 1e-6 {
            let d = to_world(p, r.depth[i] / a);
            r.depth[i] = if d.is_finite() { d * a } else { f32::INFINITY };
        }
        if r.median_depth[i] > 0.0 {
            r.median_depth[i] = to_world(p, r.median_depth[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stored_cameras_round_trip() {
        let k = Intrinsics {
            width: 30,
            height: 20,
            fx: 25.0,
            fy: 26.0,
            cx: 14.5,
            cy: 10.25,
            distortion: Some(Distortion {
                k1: 0.1,
                k2: -0.01,
                p1: 0.001,
                p2: 0.0,
            }),
        };
        let c = Camera::look_at(k, Vec3::new(1.0, 2.0, 3.0), Vec3::ZERO, Vec3::Z);
        let s = StoredCamera::of(&c);
        let text = serde_json::to_string(&s).unwrap();
        let back: StoredCamera = serde_json::from_str(&text).unwrap();
        assert_eq!(back.camera(), c);
    }

    #[test]
    fn ndc_depth_maps_back_to_the_world_point() {
        let k = Intrinsics::from_fov_x(16, 12, 1.0);
        let cam = Camera::look_at(
            k,
            Vec3::new(0.1, 0.0, 0.0),
            Vec3::new(0.1, 0.2, -5.0),
            Vec3::Y,
        );
        let ndc = Ndc {
            near: 1.0,
            fx_ndc: k.fx / 8.0,
            fy_ndc: k.fy / 6.0,
        };
        let params = crate::oracle::ray_batch::CameraParams::from_camera(&cam).with_ndc(Some(ndc));
        let n = 16 * 12;
        let mut r = Rendered::empty(16, 12);
        let mut want = Vec::new();
        for p in 0..n {
            let (x, y) = ((p % 16) as f32 + 0.5, (p / 16) as f32 + 0.5);
            let (ow, dw) = cam.ray(x, y);
            let s = 2.0 + p as f32 * 0.05; // world distance along the ray
            let q = ow + s * dw;
            // Its NDC point, and its NDC distance along the NDC ray.
            let qn = Vec3::new(
                -ndc.fx_ndc * q.x / q.z,
                -ndc.fy_ndc * q.y / q.z,
                1.0 + 2.0 / q.z,
            );
            let (on, _) = crate::oracle::ray_batch::camera_ray(&params, x, y);
            let t = (qn - Vec3::from(on)).length();
            r.depth.push(0.5 * t);
            r.opacity.push(0.5);
            r.median_depth.push(t);
            r.rgb.extend([0.0; 3]);
            want.push(s);
        }
        ndc_depth_to_world(&ndc, &cam, &mut r);
        for (i, w) in want.iter().enumerate() {
            assert!((r.median_depth[i] - w).abs() < 1e-2 * w, "{i}");
            assert!((r.depth[i] / 0.5 - w).abs() < 1e-2 * w, "{i}");
        }
    }
}
