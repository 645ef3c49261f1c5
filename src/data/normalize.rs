//! Where a real capture goes in vknerf's world: the kind of scene, and the
//! similarity that centres, orients and scales its cameras.
//!
//! COLMAP and LLFF poses come in the capture's own frame: an arbitrary origin,
//! scale and orientation. [`fit`] reads every camera of the capture (all
//! splits, so that train and held-out views share one transform), its sparse
//! points and LLFF's per-view depth bounds, and decides:
//!
//! - **the kind** ([`SceneKind`]): *forward-facing* when every camera looks
//!   within [`FORWARD_MAX_ANGLE_DEG`] of the mean viewing direction (an LLFF
//!   rig), else *unbounded* (a walk around something with the world behind it,
//!   as the fox and Mip-NeRF 360 captures are). `--scene` overrides it.
//! - **unbounded** (Instant-NGP's `colmap2nerf` method, in vknerf's units):
//!   "up" is the mean of the cameras' up vectors, rotated onto world +Z; the
//!   centre is the point where the viewing rays pass closest (least squares
//!   over every camera's optical axis; the cameras' mean position where that
//!   point is ill-conditioned or behind the cameras); the scale puts the
//!   cameras at a mean distance of [`UNBOUNDED_CAMERA_DISTANCE`] = 4 from it,
//!   as the NeRF-synthetic cameras are, so the subject sits in the same
//!   `[-1.5, 1.5]^3` box ([`UNBOUNDED_BOX_HALF`]). The box is the occupancy
//!   grid's innermost cascade; the outer cascades double it until they hold
//!   the sparse points' robust extent (their 95th-percentile distance from
//!   the centre), at least [`MIN_UNBOUNDED_CASCADES`] and at most 8 (Instant-NGP's
//!   `aabb_scale` up to 128).
//! - **forward-facing** (NeRF's `load_llff` method): the scene is scaled so
//!   that the nearest depth bound becomes `1 / 0.75` (NeRF's `bd_factor`:
//!   the near plane at 1 leaves a margin), then expressed in the frame of the
//!   average camera (`recenter_poses`: centre the mean position, axes from
//!   the mean viewing and up directions), so cameras look down -Z. Rays are
//!   then sampled in normalised device coordinates ([`Ndc`]) with the near
//!   plane at 1. Depth bounds come from LLFF's `poses_bounds.npy`, else from
//!   the sparse points each camera sees in front of it (their 0.1 and 99.9
//!   percentile depths, as LLFF's `imgs2poses` computes them).

use glam::{DMat3, DVec3, Mat3, Mat4, Vec3};

use super::Aabb;

/// A capture whose every camera looks within this angle of the mean viewing
/// direction is forward-facing.
pub const FORWARD_MAX_ANGLE_DEG: f32 = 35.0;
/// Mean camera distance from the centre after normalising an unbounded
/// capture (the NeRF-synthetic cameras sit at about 4).
pub const UNBOUNDED_CAMERA_DISTANCE: f32 = 4.0;
/// Half the side of an unbounded capture's innermost box (NeRF-synthetic's
/// `[-1.5, 1.5]^3`).
pub const UNBOUNDED_BOX_HALF: f32 = 1.5;
/// Fewest cascades of an unbounded scene: the box and three doublings
/// (Instant-NGP's `aabb_scale` 8), so that a capture without sparse points
/// still holds its surroundings out to 12 units.
pub const MIN_UNBOUNDED_CASCADES: u32 = 4;
/// NeRF's `bd_factor`: the nearest depth bound becomes `1 / 0.75`.
pub const LLFF_BD_FACTOR: f32 = 0.75;
/// The scene box of a forward-facing scene, in NDC: x and y of the reference
/// frustum span `[-1, 1]` and the other cameras' rays reach a little past it;
/// z spans the near plane (-1) to infinity (+1).
pub const NDC_AABB: Aabb = Aabb::new(Vec3::new(-1.5, -1.5, -1.0), Vec3::new(1.5, 1.5, 1.0));

/// How a scene is laid out, which decides how its rays are sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SceneKind {
    /// An object inside the scene box, seen from around it, with an empty or
    /// transparent background (Blender, the generator's default).
    Object,
    /// Forward-facing (LLFF): every camera looks the same way at a scene
    /// that extends to infinity; rays are sampled in normalised device
    /// coordinates.
    Forward,
    /// Content beyond the box in every direction (a 360-degree walk with the
    /// world behind the subject): the occupancy grid's outer cascades and
    /// steps that grow with distance cover it.
    Unbounded,
}

impl SceneKind {
    /// `"object"`, `"forward"` or `"unbounded"`.
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Object => "object",
            SceneKind::Forward => "forward",
            SceneKind::Unbounded => "unbounded",
        }
    }
}

impl std::fmt::Display for SceneKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for SceneKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "object" => Ok(SceneKind::Object),
            "forward" => Ok(SceneKind::Forward),
            "unbounded" => Ok(SceneKind::Unbounded),
            _ => Err(format!(
                "unknown scene kind '{s}' (object, forward or unbounded)"
            )),
        }
    }
}

/// A similarity from the capture's own coordinates to vknerf's world:
/// `world = scale * rotation * capture + translation`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SceneTransform {
    /// Rotation, row-major.
    pub rotation: [[f32; 3]; 3],
    /// Translation, after scaling (world units).
    pub translation: [f32; 3],
    /// Uniform scale.
    pub scale: f32,
}

impl Default for SceneTransform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl SceneTransform {
    /// The identity.
    pub const IDENTITY: SceneTransform = SceneTransform {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
        scale: 1.0,
    };

    /// From a rotation, a scale and a translation.
    pub fn new(rotation: Mat3, scale: f32, translation: Vec3) -> Self {
        let r = rotation.transpose(); // columns of the transpose are rows
        SceneTransform {
            rotation: [
                r.x_axis.to_array(),
                r.y_axis.to_array(),
                r.z_axis.to_array(),
            ],
            translation: translation.to_array(),
            scale,
        }
    }

    /// True for the identity.
    pub fn is_identity(&self) -> bool {
        *self == Self::IDENTITY
    }

    /// The rotation as a matrix.
    pub fn rotation_matrix(&self) -> Mat3 {
        Mat3::from_cols_array_2d(&self.rotation).transpose()
    }

    /// The rotation in f64.
    fn rotation_f64(&self) -> DMat3 {
        self.rotation_matrix().as_dmat3()
    }

    /// A capture point in world coordinates.
    pub fn to_world(&self, p: Vec3) -> Vec3 {
        let r = self.rotation_f64();
        (r * p.as_dvec3() * self.scale as f64 + Vec3::from(self.translation).as_dvec3()).as_vec3()
    }

    /// A world point in capture coordinates.
    pub fn to_capture(&self, p: Vec3) -> Vec3 {
        let r = self.rotation_f64();
        (r.transpose() * (p.as_dvec3() - Vec3::from(self.translation).as_dvec3())
            / self.scale as f64)
            .as_vec3()
    }

    /// A capture camera-to-world in world coordinates: the rotation turns the
    /// camera's axes, the position maps as a point (the camera's own axes stay
    /// unit length).
    pub fn c2w_to_world(&self, c2w: &Mat4) -> Mat4 {
        let r = self.rotation_matrix();
        let axes = r * Mat3::from_mat4(*c2w);
        let o = self.to_world(c2w.w_axis.truncate());
        super::camera::pose(axes, o)
    }

    /// A world camera-to-world back in capture coordinates.
    pub fn c2w_to_capture(&self, c2w: &Mat4) -> Mat4 {
        let r = self.rotation_matrix().transpose();
        let axes = r * Mat3::from_mat4(*c2w);
        let o = self.to_capture(c2w.w_axis.truncate());
        super::camera::pose(axes, o)
    }
}

/// One sparse point of a capture (COLMAP's `points3D`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SparsePoint {
    /// Position (the dataset's world once loaded).
    pub position: Vec3,
    /// Colour.
    pub color: [u8; 3],
    /// Mean reprojection error in pixels (COLMAP's `error`; 0 if unknown).
    pub error: f32,
}

/// Normalised device coordinates of a forward-facing scene (NeRF's
/// `ndc_rays`), in the world of the average camera (looking down -Z): a
/// point `(x, y, z)` with `z < 0` maps to `(-fx_ndc x / z, -fy_ndc y / z,
/// 1 + 2 near / z)`, so the near plane `z = -near` goes to `-1` and infinity
/// to `+1`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Ndc {
    /// The near plane's distance (1 after NeRF's rescaling).
    pub near: f32,
    /// `fx / (W / 2)` of the reference camera (independent of downscaling).
    pub fx_ndc: f32,
    /// `fy / (H / 2)`.
    pub fy_ndc: f32,
}

/// What [`fit`] decides for a capture.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalization {
    /// Capture -> world.
    pub transform: SceneTransform,
    /// The kind of scene.
    pub kind: SceneKind,
    /// The scene box (world; the innermost cascade).
    pub aabb: Aabb,
    /// Occupancy-grid cascades.
    pub cascades: u32,
    /// NDC parameters, for forward-facing scenes.
    pub ndc: Option<Ndc>,
    /// How it was decided, in words (printed by the loaders).
    pub summary: String,
}

/// What [`fit`] reads: every camera of the capture, in its own frame.
#[derive(Debug, Clone, Copy)]
pub struct CaptureGeometry<'a> {
    /// Camera-to-world of every view (OpenGL camera axes), all splits.
    pub c2w: &'a [Mat4],
    /// `(fx / (W / 2), fy / (H / 2))` of the first view.
    pub ndc_focal: (f32, f32),
    /// Sparse points, capture frame.
    pub points: &'a [Vec3],
    /// Per-view near / far depth bounds, capture units (LLFF), if any.
    pub bounds: Option<&'a [[f32; 2]]>,
    /// A kind chosen by the user, or `None` to decide from the cameras.
    pub kind: Option<SceneKind>,
}

/// Decides kind, transform, box and cascades for a capture; see the module
/// documentation for the method. `c2w` must hold at least one camera.
pub fn fit(g: &CaptureGeometry<'_>) -> Normalization {
    let n = g.c2w.len().max(1) as f64;
    let origins: Vec<DVec3> = g
        .c2w
        .iter()
        .map(|m| m.w_axis.truncate().as_dvec3())
        .collect();
    let forwards: Vec<DVec3> = g
        .c2w
        .iter()
        .map(|m| (-m.z_axis.truncate().as_dvec3()).normalize_or_zero())
        .collect();
    let ups: Vec<DVec3> = g
        .c2w
        .iter()
        .map(|m| m.y_axis.truncate().as_dvec3().normalize_or_zero())
        .collect();
    let mean_forward = forwards.iter().sum::<DVec3>().normalize_or_zero();
    let max_angle = forwards
        .iter()
        .map(|f| f.dot(mean_forward).clamp(-1.0, 1.0).acos().to_degrees())
        .fold(0.0f64, f64::max);
    let auto = if mean_forward != DVec3::ZERO && max_angle <= FORWARD_MAX_ANGLE_DEG as f64 {
        SceneKind::Forward
    } else {
        SceneKind::Unbounded
    };
    let kind = g.kind.unwrap_or(auto);
    let why = match g.kind {
        Some(k) => format!("{k} (as asked)"),
        None => format!(
            "{kind} (the cameras look within {max_angle:.0} degrees of their mean direction; \
             forward-facing below {FORWARD_MAX_ANGLE_DEG:.0})"
        ),
    };
    let mean_origin = origins.iter().sum::<DVec3>() / n;
    let mean_up = ups.iter().sum::<DVec3>().normalize_or_zero();
    match kind {
        SceneKind::Forward => fit_forward(g, &origins, mean_origin, mean_forward, mean_up, why),
        _ => fit_around(g, kind, &origins, &forwards, mean_origin, mean_up, why),
    }
}

/// The rotation taking `from` (unit) onto `to` (unit), Rodrigues' formula.
fn rotation_between(from: DVec3, to: DVec3) -> DMat3 {
    let v = from.cross(to);
    let c = from.dot(to);
    if c < -1.0 + 1e-12 {
        // Opposite: half a turn about any axis perpendicular to `from`.
        let axis = from.any_orthonormal_vector();
        return DMat3::from_axis_angle(axis, std::f64::consts::PI);
    }
    let k = DMat3::from_cols(
        DVec3::new(0.0, v.z, -v.y),
        DVec3::new(-v.z, 0.0, v.x),
        DVec3::new(v.y, -v.x, 0.0),
    );
    DMat3::IDENTITY + k + k * k * (1.0 / (1.0 + c))
}

/// The point closest, in the least-squares sense, to every optical axis
/// (`sum (I - f f^T) (x - o) = 0`), or `None` when the axes are (nearly)
/// parallel.
fn focus_point(origins: &[DVec3], forwards: &[DVec3]) -> Option<DVec3> {
    let mut a = DMat3::ZERO;
    let mut b = DVec3::ZERO;
    for (o, f) in origins.iter().zip(forwards) {
        let p = DMat3::IDENTITY - DMat3::from_cols(*f * f.x, *f * f.y, *f * f.z);
        a += p;
        b += p * *o;
    }
    let det = a.determinant();
    let scale = (origins.len() as f64).powi(3);
    if det.is_nan() || det.abs() <= 1e-6 * scale {
        return None;
    }
    let x = a.inverse() * b;
    x.is_finite().then_some(x)
}

/// Percentile `q` in `[0, 1]` of `v` (sorted in place), or `None` if empty.
pub(super) fn percentile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    Some(v[i])
}

fn fit_around(
    g: &CaptureGeometry<'_>,
    kind: SceneKind,
    origins: &[DVec3],
    forwards: &[DVec3],
    mean_origin: DVec3,
    mean_up: DVec3,
    why: String,
) -> Normalization {
    let rot = if mean_up == DVec3::ZERO {
        DMat3::IDENTITY
    } else {
        rotation_between(mean_up, DVec3::Z)
    };
    // The focus counts only when it lies in front of most cameras.
    let centre = focus_point(origins, forwards)
        .filter(|c| {
            let in_front = origins
                .iter()
                .zip(forwards)
                .filter(|(o, f)| (*c - **o).dot(**f) > 0.0)
                .count();
            2 * in_front > origins.len()
        })
        .unwrap_or(mean_origin);
    let mean_dist =
        origins.iter().map(|o| (*o - centre).length()).sum::<f64>() / origins.len().max(1) as f64;
    let scale = if mean_dist > 1e-12 {
        UNBOUNDED_CAMERA_DISTANCE as f64 / mean_dist
    } else {
        1.0
    };
    let translation = -(rot * centre) * scale;
    let transform = SceneTransform::new(rot.as_mat3(), scale as f32, translation.as_vec3());
    let aabb = Aabb::cube(Vec3::ZERO, 2.0 * UNBOUNDED_BOX_HALF);
    let cascades = match kind {
        SceneKind::Object => 1,
        _ => {
            let mut dist: Vec<f64> = g
                .points
                .iter()
                .map(|p| (p.as_dvec3() - centre).length() * scale)
                .collect();
            let reach = percentile(&mut dist, 0.95).unwrap_or(0.0);
            let mut c = MIN_UNBOUNDED_CASCADES;
            while c < 8 && (UNBOUNDED_BOX_HALF as f64) * ((1u32 << (c - 1)) as f64) < reach {
                c += 1;
            }
            c
        }
    };
    let summary = format!(
        "{why}; centred on {}, up from the cameras' mean, scaled by {scale:.4} (cameras at a mean \
         distance of {UNBOUNDED_CAMERA_DISTANCE}), box [-{UNBOUNDED_BOX_HALF}, \
         {UNBOUNDED_BOX_HALF}]^3 with {cascades} cascade(s) (out to {:.0} units)",
        if centre == mean_origin {
            "the cameras' mean position"
        } else {
            "the point their optical axes pass closest"
        },
        UNBOUNDED_BOX_HALF * (1u32 << (cascades - 1)) as f32
    );
    Normalization {
        transform,
        kind,
        aabb,
        cascades,
        ndc: None,
        summary,
    }
}

fn fit_forward(
    g: &CaptureGeometry<'_>,
    origins: &[DVec3],
    mean_origin: DVec3,
    mean_forward: DVec3,
    mean_up: DVec3,
    why: String,
) -> Normalization {
    // The average camera: -Z along the mean viewing direction, +Y along the
    // mean up made perpendicular to it (NeRF's viewmatrix).
    let back = -mean_forward;
    let right = mean_up.cross(back).normalize_or(DVec3::X);
    let up = back.cross(right);
    let avg = DMat3::from_cols(right, up, back); // camera axes in capture frame
    let rot = avg.transpose(); // capture -> average-camera frame
                               // Near bound: LLFF's, else the sparse points' depths in front of each camera.
    let near = match g.bounds {
        Some(b) if !b.is_empty() => b.iter().map(|x| x[0] as f64).fold(f64::INFINITY, f64::min),
        _ => {
            let mut nears = Vec::new();
            for (o, m) in origins.iter().zip(g.c2w) {
                let f = (-m.z_axis.truncate().as_dvec3()).normalize_or_zero();
                let mut depths: Vec<f64> = g
                    .points
                    .iter()
                    .map(|p| (p.as_dvec3() - *o).dot(f))
                    .filter(|d| *d > 0.0)
                    .collect();
                if let Some(d) = percentile(&mut depths, 0.001) {
                    nears.push(d);
                }
            }
            nears.into_iter().fold(f64::INFINITY, f64::min)
        }
    };
    let near_ok = near.is_finite() && near > 0.0;
    let scale = if near_ok {
        1.0 / (near * LLFF_BD_FACTOR as f64)
    } else {
        // No bounds and no points: the cameras' spread sets the unit.
        let spread = origins
            .iter()
            .map(|o| (*o - mean_origin).length())
            .fold(0.0f64, f64::max);
        if spread > 1e-12 {
            0.1 / spread
        } else {
            1.0
        }
    };
    let translation = -(rot * mean_origin) * scale;
    let transform = SceneTransform::new(rot.as_mat3(), scale as f32, translation.as_vec3());
    let ndc = Ndc {
        near: 1.0,
        fx_ndc: g.ndc_focal.0,
        fy_ndc: g.ndc_focal.1,
    };
    let aabb = NDC_AABB;
    let summary = format!(
        "{why}; expressed in the average camera's frame, scaled by {scale:.4} (the nearest depth \
         {} becomes {:.3}), rays in normalised device coordinates (near plane 1)",
        if near_ok {
            format!("bound {near:.4}")
        } else {
            "(unknown: no bounds or points; the cameras' spread set the scale)".into()
        },
        1.0 / LLFF_BD_FACTOR
    );
    Normalization {
        transform,
        kind: SceneKind::Forward,
        aabb,
        cascades: 1,
        ndc: Some(ndc),
        summary,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn look(eye: Vec3, target: Vec3, up: Vec3) -> Mat4 {
        let k = crate::data::Intrinsics::from_fov_x(64, 48, 0.8);
        crate::data::Camera::look_at(k, eye, target, up).c2w
    }

    #[test]
    fn a_ring_of_cameras_is_unbounded_and_centred_on_its_focus() {
        // Cameras on a tilted ring around (3, -2, 7) in a frame whose up is -Y.
        let focus = Vec3::new(3.0, -2.0, 7.0);
        let up = -Vec3::Y;
        let c2w: Vec<Mat4> = (0..12)
            .map(|i| {
                let a = i as f32 * std::f32::consts::TAU / 12.0;
                let eye = focus + 10.0 * Vec3::new(a.cos(), -0.3, a.sin());
                look(eye, focus, up)
            })
            .collect();
        let n = fit(&CaptureGeometry {
            c2w: &c2w,
            ndc_focal: (1.0, 1.0),
            points: &[],
            bounds: None,
            kind: None,
        });
        assert_eq!(n.kind, SceneKind::Unbounded);
        assert!(
            n.transform.to_world(focus).length() < 1e-4,
            "{:?}",
            n.transform
        );
        for m in &c2w {
            let w = n.transform.c2w_to_world(m);
            let d = w.w_axis.truncate().length();
            assert!((d - UNBOUNDED_CAMERA_DISTANCE).abs() < 1e-3, "{d}");
            // Up in the image is world +Z-ish (the cameras' up was -Y).
            assert!(w.y_axis.z > 0.9, "{}", w.y_axis);
            let back = n.transform.c2w_to_capture(&w);
            assert!(back.abs_diff_eq(*m, 1e-4));
        }
        assert_eq!(n.cascades, MIN_UNBOUNDED_CASCADES);
    }

    #[test]
    fn parallel_cameras_are_forward_facing_in_the_average_frame() {
        let c2w: Vec<Mat4> = (0..9)
            .map(|i| {
                let eye = Vec3::new((i % 3) as f32 - 1.0, (i / 3) as f32 - 1.0, 0.0) * 0.2;
                look(eye, eye + Vec3::new(0.05, 0.0, -1.0), Vec3::Y)
            })
            .collect();
        let bounds = vec![[2.0, 20.0]; 9];
        let n = fit(&CaptureGeometry {
            c2w: &c2w,
            ndc_focal: (1.5, 2.0),
            points: &[],
            bounds: Some(&bounds),
            kind: None,
        });
        assert_eq!(n.kind, SceneKind::Forward);
        assert!((n.transform.scale - 1.0 / (2.0 * LLFF_BD_FACTOR)).abs() < 1e-6);
        let ndc = n.ndc.unwrap();
        assert_eq!((ndc.near, ndc.fx_ndc, ndc.fy_ndc), (1.0, 1.5, 2.0));
        let mut mean_fwd = Vec3::ZERO;
        for m in &c2w {
            mean_fwd += -n.transform.c2w_to_world(m).z_axis.truncate();
        }
        let mean_fwd = mean_fwd.normalize();
        assert!(mean_fwd.abs_diff_eq(-Vec3::Z, 1e-4), "{mean_fwd}");
    }
}
