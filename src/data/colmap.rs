//! COLMAP sparse models: `cameras`, `images` and `points3D`, in COLMAP's text
//! (`.txt`) or binary (`.bin`) encoding, read into a raw [`ColmapModel`] and
//! loaded as a [`Dataset`].
//!
//! Files (COLMAP's `doc/format.rst`; binary is little-endian throughout):
//! - `cameras`: per camera `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`; binary:
//!   `u64` count, then per camera `u32` id, `i32` model id, `u64` width,
//!   `u64` height, the model's number of `f64` parameters.
//! - `images`: per image `IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME` and a
//!   second line of `POINTS2D[]` as `(X, Y, POINT3D_ID)` (`-1`: no point);
//!   binary: `u64` count, then `u32` id, 4 + 3 `f64`, `u32` camera id, the
//!   name NUL-terminated, `u64` point count, per point `f64 f64 i64`.
//!   `(QW, QX, QY, QZ)` is a unit Hamilton quaternion and `T` a translation:
//!   together the world-to-camera map `x_cam = R x_world + T`, so the camera
//!   centre is `-R^T T`.
//! - `points3D`: per point `POINT3D_ID X Y Z R G B ERROR TRACK[]` as
//!   `(IMAGE_ID, POINT2D_IDX)`; binary: `u64` count, then `u64` id, 3 `f64`,
//!   3 `u8`, `f64` error, `u64` track length, per element `u32 u32`.
//!
//! Text lines starting with `#` are comments. A folder holding both
//! encodings is read as binary, as COLMAP does. A missing `points3D` file
//! is a warning (no sparse points); every reference (an image's camera, an
//! observation's point, a track's image and keypoint index) must resolve.
//!
//! Conventions. COLMAP's camera looks down +Z with +Y down the image (the
//! OpenCV camera); vknerf's looks down -Z with +Y up, so the camera-to-world
//! is `[R^T | -R^T T]` with its Y and Z columns negated. Pixel coordinates
//! are the same in both: `(0, 0)` is the top-left corner of the top-left
//! pixel. Camera models: `SIMPLE_PINHOLE (f, cx, cy)`, `PINHOLE (fx, fy, cx,
//! cy)`, `SIMPLE_RADIAL (f, cx, cy, k)`, `RADIAL (f, cx, cy, k1, k2)`,
//! `OPENCV (fx, fy, cx, cy, k1, k2, p1, p2)`, all onto [`Intrinsics`] and
//! [`Distortion`]; the fisheye, FOV and 12-parameter models are refused.
//!
//! Loading ([`load_colmap`]). The model is `--colmap-model PATH` (relative
//! to the working directory, else to `DIR`), else the
//! first of `DIR/sparse/0`, `DIR/sparse` (what `colmap image_undistorter`
//! writes) and `DIR` that holds `cameras.{bin,txt}`. Images are named
//! relative to `images/`, looked for in `DIR`, then beside the model folder
//! and one level up. With `downscale = N > 1`, an `images_N/` folder beside
//! `images/` is used when it exists (its files may carry another extension,
//! as LLFF's `.png` copies do), each frame's intrinsics scaled to its actual
//! size; else the full images are area-downscaled at load. Every image keeps
//! its own camera and size (undistorted images differ by a few pixels); only
//! an image whose size contradicts its own camera's `WIDTH x HEIGHT` is an
//! error. Images are sorted by name; every
//! [`NGP_HOLDOUT_EVERY`](super::NGP_HOLDOUT_EVERY)-th (0, 8,
//! 16, ...) is held out as Val and Test, the rest is Train. The capture is
//! normalised by [`normalize::fit`] over every registered image and every
//! sparse point; the points go into `Dataset::points` in world coordinates.
//! The background is white.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use glam::{DMat3, DQuat, DVec3, Mat4, Vec3};

use super::normalize::{self, CaptureGeometry};
use super::{
    capture_dataset, decode_all, downscale_each, holdout, resize_intrinsics, warn, Camera, Capture,
    Dataset, DatasetError, Distortion, Format, Frame, Intrinsics, LoadOptions, PendingFrame,
    SparsePoint, Split,
};
use crate::io::write_atomic;

/// The file names of a COLMAP model, both encodings.
pub const MODEL_FILES: [&str; 6] = [
    "cameras.bin",
    "cameras.txt",
    "images.bin",
    "images.txt",
    "points3D.bin",
    "points3D.txt",
];

/// One of COLMAP's camera models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CameraModel {
    /// COLMAP's model id (binary files).
    pub id: i32,
    /// COLMAP's model name (text files).
    pub name: &'static str,
    /// Number of parameters.
    pub num_params: usize,
}

/// Every camera model COLMAP defines, by id.
pub const CAMERA_MODELS: [CameraModel; 11] = [
    CameraModel::new(0, "SIMPLE_PINHOLE", 3),
    CameraModel::new(1, "PINHOLE", 4),
    CameraModel::new(2, "SIMPLE_RADIAL", 4),
    CameraModel::new(3, "RADIAL", 5),
    CameraModel::new(4, "OPENCV", 8),
    CameraModel::new(5, "OPENCV_FISHEYE", 8),
    CameraModel::new(6, "FULL_OPENCV", 12),
    CameraModel::new(7, "FOV", 5),
    CameraModel::new(8, "SIMPLE_RADIAL_FISHEYE", 4),
    CameraModel::new(9, "RADIAL_FISHEYE", 5),
    CameraModel::new(10, "THIN_PRISM_FISHEYE", 12),
];

/// The models vknerf loads (pinhole with OpenCV radial-tangential terms).
pub const SUPPORTED_MODELS: [&str; 5] = [
    "SIMPLE_PINHOLE",
    "PINHOLE",
    "SIMPLE_RADIAL",
    "RADIAL",
    "OPENCV",
];

impl CameraModel {
    const fn new(id: i32, name: &'static str, num_params: usize) -> Self {
        CameraModel {
            id,
            name,
            num_params,
        }
    }

    /// `PINHOLE`: `fx, fy, cx, cy`.
    pub const PINHOLE: CameraModel = CAMERA_MODELS[1];
    /// `OPENCV`: `fx, fy, cx, cy, k1, k2, p1, p2`.
    pub const OPENCV: CameraModel = CAMERA_MODELS[4];

    /// The model with COLMAP id `id`.
    pub fn from_id(id: i32) -> Option<Self> {
        CAMERA_MODELS.iter().copied().find(|m| m.id == id)
    }

    /// The model named `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        CAMERA_MODELS.iter().copied().find(|m| m.name == name)
    }
}

/// One camera of `cameras.{txt,bin}`.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapCamera {
    /// `CAMERA_ID`.
    pub id: u32,
    /// `MODEL`.
    pub model: CameraModel,
    /// `WIDTH`, pixels.
    pub width: u64,
    /// `HEIGHT`, pixels.
    pub height: u64,
    /// `PARAMS[]`, in the model's order.
    pub params: Vec<f64>,
}

impl ColmapCamera {
    /// The camera as vknerf intrinsics, or why it cannot be one.
    pub fn intrinsics(&self) -> Result<Intrinsics, String> {
        self.intrinsics_or_field().map_err(|(_, m)| m)
    }

    /// [`ColmapCamera::intrinsics`], an error also naming the record's
    /// fields at fault (`MODEL`, `WIDTH HEIGHT` or `PARAMS`).
    pub(crate) fn intrinsics_or_field(&self) -> Result<Intrinsics, (&'static str, String)> {
        let p = &self.params;
        let params = |m: String| ("PARAMS", m);
        if p.len() != self.model.num_params {
            return Err(params(format!(
                "{} takes {} parameters, the camera has {}",
                self.model.name,
                self.model.num_params,
                p.len()
            )));
        }
        if let Some(x) = p.iter().find(|x| !x.is_finite()) {
            return Err(params(format!("parameter {x} is not finite")));
        }
        let (fx, fy, cx, cy, d) = match self.model.name {
            "SIMPLE_PINHOLE" => (p[0], p[0], p[1], p[2], [0.0; 4]),
            "PINHOLE" => (p[0], p[1], p[2], p[3], [0.0; 4]),
            "SIMPLE_RADIAL" => (p[0], p[0], p[1], p[2], [p[3], 0.0, 0.0, 0.0]),
            "RADIAL" => (p[0], p[0], p[1], p[2], [p[3], p[4], 0.0, 0.0]),
            "OPENCV" => (p[0], p[1], p[2], p[3], [p[4], p[5], p[6], p[7]]),
            other => {
                return Err((
                    "MODEL",
                    format!(
                        "camera {} uses the {other} model, which vknerf does not support; \
                         supported: {} (`colmap image_undistorter` turns any model into PINHOLE)",
                        self.id,
                        SUPPORTED_MODELS.join(", ")
                    ),
                ))
            }
        };
        if !(fx > 0.0 && fy > 0.0) {
            return Err(params(format!(
                "focal length ({fx}, {fy}) must be positive"
            )));
        }
        let size_ok = |s: u64| (1..=u32::MAX as u64).contains(&s);
        if !(size_ok(self.width) && size_ok(self.height)) {
            return Err((
                "WIDTH HEIGHT",
                format!(
                    "size {}x{} is not a positive pixel count",
                    self.width, self.height
                ),
            ));
        }
        let dist = Distortion {
            k1: d[0] as f32,
            k2: d[1] as f32,
            p1: d[2] as f32,
            p2: d[3] as f32,
        };
        Ok(Intrinsics {
            width: self.width as u32,
            height: self.height as u32,
            fx: fx as f32,
            fy: fy as f32,
            cx: cx as f32,
            cy: cy as f32,
            distortion: (!dist.is_zero()).then_some(dist),
        })
    }

    /// A `PINHOLE` camera of `k` (`OPENCV` when it has distortion).
    pub fn from_intrinsics(id: u32, k: &Intrinsics) -> Self {
        let f = |x: f32| x as f64;
        let mut params = vec![f(k.fx), f(k.fy), f(k.cx), f(k.cy)];
        let model = match k.distortion.filter(|d| !d.is_zero()) {
            None => CameraModel::PINHOLE,
            Some(d) => {
                params.extend([f(d.k1), f(d.k2), f(d.p1), f(d.p2)]);
                CameraModel::OPENCV
            }
        };
        ColmapCamera {
            id,
            model,
            width: k.width as u64,
            height: k.height as u64,
            params,
        }
    }
}

/// A view's near and far depth bounds (capture units, along the camera's
/// -Z axis): the 0.1 and 99.9 percentile depths of the sparse points it
/// observes in front of it, as LLFF's `imgs2poses` computes them; `None`
/// where it observes none.
fn view_bounds(img: &ColmapImage, c2w: &Mat4, points: &HashMap<u64, DVec3>) -> Option<[f32; 2]> {
    let origin = c2w.w_axis.truncate().as_dvec3();
    let forward = -c2w.z_axis.truncate().as_dvec3().normalize_or_zero();
    let mut depths: Vec<f64> = img
        .points2d
        .iter()
        .filter_map(|o| points.get(&o.point3d_id?))
        .map(|p| (*p - origin).dot(forward))
        .filter(|d| *d > 0.0)
        .collect();
    let near = normalize::percentile(&mut depths, 0.001)?;
    let far = normalize::percentile(&mut depths, 0.999)?;
    Some([near as f32, far as f32])
}

/// One keypoint of an image: `(X, Y, POINT3D_ID)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Pixel x (continuous; 0 is the left edge).
    pub x: f64,
    /// Pixel y (continuous; 0 is the top edge).
    pub y: f64,
    /// The 3D point it observes, if any (`-1` in the files: none).
    pub point3d_id: Option<u64>,
}

/// One registered image of `images.{txt,bin}`.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapImage {
    /// `IMAGE_ID`.
    pub id: u32,
    /// `QW, QX, QY, QZ`: world-to-camera rotation.
    pub qvec: [f64; 4],
    /// `TX, TY, TZ`: world-to-camera translation.
    pub tvec: [f64; 3],
    /// `CAMERA_ID`.
    pub camera_id: u32,
    /// `NAME`, relative to the images folder.
    pub name: String,
    /// `POINTS2D[]`.
    pub points2d: Vec<Observation>,
}

impl ColmapImage {
    /// The world-to-camera rotation (the quaternion normalised).
    pub fn rotation(&self) -> DMat3 {
        let [w, x, y, z] = self.qvec;
        DMat3::from_quat(DQuat::from_xyzw(x, y, z, w).normalize())
    }

    /// Camera-to-world in vknerf's camera convention (looks down -Z, +Y
    /// up), in the capture's coordinates.
    pub fn c2w(&self) -> Mat4 {
        let r = self.rotation();
        let centre = -(r.transpose() * DVec3::from(self.tvec));
        let axes = r.transpose(); // columns: OpenCV camera x, y, z in world
        Mat4::from_cols(
            axes.x_axis.as_vec3().extend(0.0),
            (-axes.y_axis).as_vec3().extend(0.0),
            (-axes.z_axis).as_vec3().extend(0.0),
            centre.as_vec3().extend(1.0),
        )
    }

    /// An image posed by the vknerf camera-to-world `c2w` (orthonormal
    /// rotation part), with no keypoints.
    pub fn from_c2w(id: u32, camera_id: u32, name: &str, c2w: &Mat4) -> Self {
        let m = c2w.as_dmat4();
        let axes = DMat3::from_cols(
            m.x_axis.truncate(),
            -m.y_axis.truncate(),
            -m.z_axis.truncate(),
        );
        let r = axes.transpose();
        let mut q = DQuat::from_mat3(&r).normalize();
        if q.w < 0.0 {
            q = -q;
        }
        let t = -(r * m.w_axis.truncate());
        ColmapImage {
            id,
            qvec: [q.w, q.x, q.y, q.z],
            tvec: t.to_array(),
            camera_id,
            name: name.to_string(),
            points2d: Vec::new(),
        }
    }
}

/// One element of a point's track: `(IMAGE_ID, POINT2D_IDX)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TrackElement {
    /// The image.
    pub image_id: u32,
    /// Index into that image's `points2d`.
    pub point2d_idx: u32,
}

/// One point of `points3D.{txt,bin}`.
#[derive(Debug, Clone, PartialEq)]
pub struct ColmapPoint {
    /// `POINT3D_ID`.
    pub id: u64,
    /// `X, Y, Z`, capture coordinates.
    pub xyz: [f64; 3],
    /// `R, G, B`.
    pub rgb: [u8; 3],
    /// `ERROR`: mean reprojection error, pixels.
    pub error: f64,
    /// `TRACK[]`.
    pub track: Vec<TrackElement>,
}

/// Which encoding a model was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelEncoding {
    /// `cameras.txt`, `images.txt`, `points3D.txt`.
    Text,
    /// `cameras.bin`, `images.bin`, `points3D.bin`.
    Binary,
}

impl ModelEncoding {
    /// `"txt"` or `"bin"`.
    pub fn extension(self) -> &'static str {
        match self {
            ModelEncoding::Text => "txt",
            ModelEncoding::Binary => "bin",
        }
    }

    /// `"text"` or `"binary"`.
    pub fn name(self) -> &'static str {
        match self {
            ModelEncoding::Text => "text",
            ModelEncoding::Binary => "binary",
        }
    }
}

/// A COLMAP sparse model as its files hold it (records in file order).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ColmapModel {
    /// The cameras.
    pub cameras: Vec<ColmapCamera>,
    /// The registered images.
    pub images: Vec<ColmapImage>,
    /// The sparse points (empty when `points3D` is absent).
    pub points3d: Vec<ColmapPoint>,
}

/// Where each record of a model was read from, for error messages.
pub(crate) struct Located {
    pub encoding: ModelEncoding,
    pub cameras_file: PathBuf,
    pub images_file: PathBuf,
    /// The `points3D` file, when present.
    pub points_file: Option<PathBuf>,
    /// `" (line 4)"` or `" (byte 120)"`, per camera / image in file order.
    camera_at: Vec<String>,
    image_at: Vec<String>,
}

impl Located {
    fn camera_field(&self, model: &ColmapModel, id: u32, field: &str) -> String {
        let at = model
            .cameras
            .iter()
            .position(|c| c.id == id)
            .map_or("", |i| self.camera_at[i].as_str());
        format!("cameras[CAMERA_ID={id}].{field}{at}")
    }

    fn image_field(&self, model: &ColmapModel, id: u32, field: &str) -> String {
        let at = model
            .images
            .iter()
            .position(|c| c.id == id)
            .map_or("", |i| self.image_at[i].as_str());
        format!("images[IMAGE_ID={id}].{field}{at}")
    }
}

impl ColmapModel {
    /// The encoding of the model in `dir`: binary when `cameras.bin` exists
    /// (COLMAP's preference), text when `cameras.txt` does.
    pub fn encoding_in(dir: &Path) -> Option<ModelEncoding> {
        if dir.join("cameras.bin").is_file() {
            Some(ModelEncoding::Binary)
        } else if dir.join("cameras.txt").is_file() {
            Some(ModelEncoding::Text)
        } else {
            None
        }
    }

    /// Reads the model in `dir` (binary if present, else text) and checks
    /// that every reference resolves.
    pub fn read(dir: &Path) -> Result<ColmapModel, DatasetError> {
        read_located(dir).map(|(m, _)| m)
    }

    /// Writes the model as `cameras.txt`, `images.txt`, `points3D.txt` into
    /// `dir` (created if needed), atomically; returns the files written.
    pub fn write_text(&self, dir: &Path) -> crate::Result<Vec<PathBuf>> {
        write_files(dir, "txt", self.text_bytes())
    }

    /// The contents of `cameras.txt`, `images.txt` and `points3D.txt`.
    pub fn text_bytes(&self) -> [Vec<u8>; 3] {
        let mut cams = String::from(
            "# Camera list with one line of data per camera:\n\
             #   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n",
        );
        let _ = writeln!(cams, "# Number of cameras: {}", self.cameras.len());
        for c in &self.cameras {
            let _ = write!(cams, "{} {} {} {}", c.id, c.model.name, c.width, c.height);
            for p in &c.params {
                let _ = write!(cams, " {p}");
            }
            cams.push('\n');
        }
        let n_obs: usize = self.images.iter().map(|i| i.points2d.len()).sum();
        let mut imgs = String::from(
            "# Image list with two lines of data per image:\n\
             #   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n\
             #   POINTS2D[] as (X, Y, POINT3D_ID)\n",
        );
        let _ = writeln!(
            imgs,
            "# Number of images: {}, mean observations per image: {}",
            self.images.len(),
            n_obs as f64 / self.images.len().max(1) as f64
        );
        for i in &self.images {
            let [qw, qx, qy, qz] = i.qvec;
            let [tx, ty, tz] = i.tvec;
            let _ = writeln!(
                imgs,
                "{} {qw} {qx} {qy} {qz} {tx} {ty} {tz} {} {}",
                i.id, i.camera_id, i.name
            );
            let obs: Vec<String> = i
                .points2d
                .iter()
                .map(|o| {
                    let id = o.point3d_id.map_or("-1".to_string(), |p| p.to_string());
                    format!("{} {} {id}", o.x, o.y)
                })
                .collect();
            imgs.push_str(&obs.join(" "));
            imgs.push('\n');
        }
        let track_len: usize = self.points3d.iter().map(|p| p.track.len()).sum();
        let mut pts = String::from(
            "# 3D point list with one line of data per point:\n\
             #   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
        );
        let _ = writeln!(
            pts,
            "# Number of points: {}, mean track length: {}",
            self.points3d.len(),
            track_len as f64 / self.points3d.len().max(1) as f64
        );
        for p in &self.points3d {
            let [x, y, z] = p.xyz;
            let [r, g, b] = p.rgb;
            let _ = write!(pts, "{} {x} {y} {z} {r} {g} {b} {}", p.id, p.error);
            for t in &p.track {
                let _ = write!(pts, " {} {}", t.image_id, t.point2d_idx);
            }
            pts.push('\n');
        }
        [cams.into_bytes(), imgs.into_bytes(), pts.into_bytes()]
    }

    /// Writes the model as `cameras.bin`, `images.bin`, `points3D.bin` into
    /// `dir` (created if needed), atomically; returns the files written.
    pub fn write_binary(&self, dir: &Path) -> crate::Result<Vec<PathBuf>> {
        write_files(dir, "bin", self.binary_bytes())
    }

    /// The contents of `cameras.bin`, `images.bin` and `points3D.bin`.
    pub fn binary_bytes(&self) -> [Vec<u8>; 3] {
        let mut cams = Vec::new();
        cams.extend((self.cameras.len() as u64).to_le_bytes());
        for c in &self.cameras {
            cams.extend(c.id.to_le_bytes());
            cams.extend(c.model.id.to_le_bytes());
            cams.extend(c.width.to_le_bytes());
            cams.extend(c.height.to_le_bytes());
            for p in &c.params {
                cams.extend(p.to_le_bytes());
            }
        }
        let mut imgs = Vec::new();
        imgs.extend((self.images.len() as u64).to_le_bytes());
        for i in &self.images {
            imgs.extend(i.id.to_le_bytes());
            for x in i.qvec.iter().chain(&i.tvec) {
                imgs.extend(x.to_le_bytes());
            }
            imgs.extend(i.camera_id.to_le_bytes());
            imgs.extend(i.name.as_bytes());
            imgs.push(0);
            imgs.extend((i.points2d.len() as u64).to_le_bytes());
            for o in &i.points2d {
                imgs.extend(o.x.to_le_bytes());
                imgs.extend(o.y.to_le_bytes());
                imgs.extend(o.point3d_id.unwrap_or(u64::MAX).to_le_bytes());
            }
        }
        let mut pts = Vec::new();
        pts.extend((self.points3d.len() as u64).to_le_bytes());
        for p in &self.points3d {
            pts.extend(p.id.to_le_bytes());
            for x in &p.xyz {
                pts.extend(x.to_le_bytes());
            }
            pts.extend(p.rgb);
            pts.extend(p.error.to_le_bytes());
            pts.extend((p.track.len() as u64).to_le_bytes());
            for t in &p.track {
                pts.extend(t.image_id.to_le_bytes());
                pts.extend(t.point2d_idx.to_le_bytes());
            }
        }
        [cams, imgs, pts]
    }
}

fn write_files(dir: &Path, ext: &str, contents: [Vec<u8>; 3]) -> crate::Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for (name, bytes) in ["cameras", "images", "points3D"].iter().zip(contents) {
        let path = dir.join(format!("{name}.{ext}"));
        write_atomic(&path, &bytes)?;
        out.push(path);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------
// Reading.

fn read_file(path: &Path, what: &str) -> Result<Vec<u8>, DatasetError> {
    super::read_bytes(path, what)
}

/// Reads and cross-checks the model in `dir`, keeping where each record was.
pub(crate) fn read_located(dir: &Path) -> Result<(ColmapModel, Located), DatasetError> {
    let encoding = ColmapModel::encoding_in(dir).ok_or_else(|| DatasetError::MissingFile {
        path: dir.join("cameras.bin"),
        what: format!(
            "a COLMAP model folder holds cameras.bin (or cameras.txt), images and points3D; {} has neither",
            dir.display()
        ),
    })?;
    let ext = encoding.extension();
    let file = |name: &str| dir.join(format!("{name}.{ext}"));
    let (cameras_file, images_file, points_file) =
        (file("cameras"), file("images"), file("points3D"));
    let sibling = format!(
        "the COLMAP model's {} file beside cameras.{ext}",
        encoding.name()
    );
    let cam_bytes = read_file(&cameras_file, &sibling)?;
    let img_bytes = read_file(&images_file, &sibling)?;
    let pts_bytes = if points_file.is_file() {
        Some(read_file(&points_file, &sibling)?)
    } else {
        None
    };
    let points = pts_bytes.as_deref().map(|b| (points_file.as_path(), b));
    parse_located(
        encoding,
        (&cameras_file, &cam_bytes),
        (&images_file, &img_bytes),
        points,
    )
}

/// Parses and cross-checks a model from the bytes of its files (each
/// `(path, bytes)`, the path named in errors only; `points3D` optional).
pub(crate) fn parse_located(
    encoding: ModelEncoding,
    cameras: (&Path, &[u8]),
    images: (&Path, &[u8]),
    points: Option<(&Path, &[u8])>,
) -> Result<(ColmapModel, Located), DatasetError> {
    let mut model = ColmapModel::default();
    let (camera_at, image_at, point_at);
    (model.cameras, camera_at) = records(encoding, cameras.0, cameras.1, CAMERAS, camera)?;
    (model.images, image_at) = records(encoding, images.0, images.1, IMAGES, image)?;
    (model.points3d, point_at) = match points {
        Some((path, b)) => records(encoding, path, b, POINTS, point)?,
        None => (Vec::new(), Vec::new()),
    };
    let located = Located {
        encoding,
        cameras_file: cameras.0.to_path_buf(),
        images_file: images.0.to_path_buf(),
        points_file: points.map(|p| p.0.to_path_buf()),
        camera_at,
        image_at,
    };
    validate(&model, &located, &point_at)?;
    Ok((model, located))
}

/// Parses one record file of a model alone (`which`: `"cameras"`,
/// `"images"` or `"points3D"`), without the cross-checks of
/// [`parse_located`]; returns the number of records. The fuzz targets use
/// it so that each file's parser sees bytes the others would refuse.
pub(crate) fn parse_records(
    encoding: ModelEncoding,
    which: &str,
    path: &Path,
    bytes: &[u8],
) -> Result<usize, DatasetError> {
    Ok(match which {
        "cameras" => records(encoding, path, bytes, CAMERAS, camera)?.0.len(),
        "images" => records(encoding, path, bytes, IMAGES, image)?.0.len(),
        _ => records(encoding, path, bytes, POINTS, point)?.0.len(),
    })
}

/// Every id unique, every reference resolving, every pose finite and every
/// quaternion unit.
fn validate(m: &ColmapModel, at: &Located, point_at: &[String]) -> Result<(), DatasetError> {
    let invalid = |path: &Path, field: String, message: String| DatasetError::InvalidValue {
        path: path.to_path_buf(),
        field,
        message,
    };
    let mut cameras = HashMap::new();
    for (i, c) in m.cameras.iter().enumerate() {
        if cameras.insert(c.id, i).is_some() {
            return Err(invalid(
                &at.cameras_file,
                format!("cameras[CAMERA_ID={}]{}", c.id, at.camera_at[i]),
                "the camera id appears twice".into(),
            ));
        }
    }
    let mut images = HashMap::new();
    let mut names = HashMap::new();
    for (i, img) in m.images.iter().enumerate() {
        if images.insert(img.id, i).is_some() {
            return Err(invalid(
                &at.images_file,
                format!("images[IMAGE_ID={}]{}", img.id, at.image_at[i]),
                "the image id appears twice".into(),
            ));
        }
        let field = format!("images[IMAGE_ID={}].NAME{}", img.id, at.image_at[i]);
        super::check_relative(&at.images_file, &field, &img.name)?;
        super::check_unique(&at.images_file, &mut names, &field, &img.name)?;
    }
    let mut points = HashMap::new();
    if let Some(pf) = &at.points_file {
        for (i, p) in m.points3d.iter().enumerate() {
            if points.insert(p.id, i).is_some() {
                return Err(invalid(
                    pf,
                    format!("points3D[POINT3D_ID={}]{}", p.id, point_at[i]),
                    "the point id appears twice".into(),
                ));
            }
        }
    }
    let cam_name = at
        .cameras_file
        .file_name()
        .map_or("".into(), |n| n.to_string_lossy());
    let pts_name = at
        .points_file
        .as_ref()
        .and_then(|p| p.file_name())
        .map_or("".into(), |n| n.to_string_lossy());
    for (i, img) in m.images.iter().enumerate() {
        let field = |f: &str| format!("images[IMAGE_ID={}].{f}{}", img.id, at.image_at[i]);
        if !cameras.contains_key(&img.camera_id) {
            return Err(invalid(
                &at.images_file,
                field("CAMERA_ID"),
                format!("camera {} is not in {cam_name}", img.camera_id),
            ));
        }
        let q = DQuat::from_xyzw(img.qvec[1], img.qvec[2], img.qvec[3], img.qvec[0]);
        let norm = q.length();
        if !(q.is_finite() && (norm - 1.0).abs() <= 1e-3) {
            return Err(invalid(
                &at.images_file,
                field("QW QX QY QZ"),
                format!(
                    "({}, {}, {}, {}) is not a unit quaternion (norm {norm}); COLMAP writes \
                     rotations as unit quaternions",
                    img.qvec[0], img.qvec[1], img.qvec[2], img.qvec[3]
                ),
            ));
        }
        if img.tvec.iter().any(|x| !x.is_finite()) {
            return Err(invalid(
                &at.images_file,
                field("TX TY TZ"),
                format!("{:?} is not finite", img.tvec),
            ));
        }
        for (k, o) in img.points2d.iter().enumerate() {
            if !(o.x.is_finite() && o.y.is_finite()) {
                return Err(invalid(
                    &at.images_file,
                    field(&format!("POINTS2D[{k}]")),
                    format!("({}, {}) is not finite", o.x, o.y),
                ));
            }
            if let (Some(p), Some(_)) = (o.point3d_id, &at.points_file) {
                if !points.contains_key(&p) {
                    return Err(invalid(
                        &at.images_file,
                        field(&format!("POINTS2D[{k}].POINT3D_ID")),
                        format!("point {p} is not in {pts_name}"),
                    ));
                }
            }
        }
    }
    if let Some(pf) = &at.points_file {
        let img_name = at
            .images_file
            .file_name()
            .map_or("".into(), |n| n.to_string_lossy());
        for (i, p) in m.points3d.iter().enumerate() {
            let field = |f: &str| format!("points3D[POINT3D_ID={}].{f}{}", p.id, point_at[i]);
            if p.xyz.iter().any(|x| !x.is_finite()) {
                return Err(invalid(
                    pf,
                    field("X Y Z"),
                    format!("{:?} is not finite", p.xyz),
                ));
            }
            for (k, t) in p.track.iter().enumerate() {
                let Some(&ii) = images.get(&t.image_id) else {
                    return Err(invalid(
                        pf,
                        field(&format!("TRACK[{k}].IMAGE_ID")),
                        format!("image {} is not in {img_name}", t.image_id),
                    ));
                };
                let n = m.images[ii].points2d.len();
                if t.point2d_idx as usize >= n {
                    return Err(invalid(
                        pf,
                        field(&format!("TRACK[{k}].POINT2D_IDX")),
                        format!(
                            "keypoint {} is past the end of image {}'s {n} POINTS2D",
                            t.point2d_idx, t.image_id
                        ),
                    ));
                }
            }
        }
    }
    Ok(())
}

/// What a record file holds: its records' name and the fewest bytes a binary
/// record takes (so that a corrupt count cannot ask for more memory than the
/// file could hold).
#[derive(Clone, Copy)]
struct RecordKind {
    what: &'static str,
    min_bytes: usize,
}

const CAMERAS: RecordKind = RecordKind {
    what: "camera",
    min_bytes: 24,
};
const IMAGES: RecordKind = RecordKind {
    what: "image",
    min_bytes: 73,
};
const POINTS: RecordKind = RecordKind {
    what: "point",
    min_bytes: 51,
};

/// A field's name, made only when an error needs it.
type Name<'a> = &'a dyn Fn() -> String;

/// How one encoding reads a record's fields: the text encoding's words
/// ([`text::Line`]) or the binary encoding's little-endian values
/// ([`binary::Reader`]). A record is parsed once, by [`camera`], [`image`]
/// and [`point`], over either.
trait Fields {
    fn u32(&mut self, name: Name) -> Result<u32, DatasetError>;
    fn u64(&mut self, name: Name) -> Result<u64, DatasetError>;
    fn u8(&mut self, name: Name) -> Result<u8, DatasetError>;
    fn f64(&mut self, name: Name) -> Result<f64, DatasetError>;
    /// A camera's `MODEL`: a name in text, an id in binary.
    fn model(&mut self, id: u32) -> Result<CameraModel, DatasetError>;
    /// A camera's `PARAMS[]`: the rest of the line in text (its count
    /// checked against the model's), the model's count of values in binary.
    fn params(&mut self, id: u32, model: CameraModel) -> Result<Vec<f64>, DatasetError>;
    /// An image's `NAME`: the rest of the line in text, NUL-terminated in
    /// binary.
    fn name(&mut self, id: u32) -> Result<String, DatasetError>;
    /// The length of a list whose entries hold `values_bytes.0` values
    /// (`values_bytes.1` bytes in binary): in text the values left on the line, or on the next
    /// line with `next_line` (images.txt's keypoints); in binary a `u64`
    /// count.
    fn list(
        &mut self,
        name: Name,
        values_bytes: (usize, usize),
        next_line: bool,
    ) -> Result<usize, DatasetError>;
    /// A keypoint's `POINT3D_ID`: `-1` (text) or `2^64 - 1` (binary) for
    /// none.
    fn point_ref(&mut self, name: Name) -> Result<Option<u64>, DatasetError>;
}

/// Reads every record of a file in `encoding` with `parse` (given the
/// fields and the record's index); returns the records and their locations
/// (`" (line 4)"`, `" (byte 120)"`).
fn records<T>(
    encoding: ModelEncoding,
    path: &Path,
    bytes: &[u8],
    kind: RecordKind,
    parse: fn(&mut dyn Fields, usize) -> Result<T, DatasetError>,
) -> Result<(Vec<T>, Vec<String>), DatasetError> {
    match encoding {
        ModelEncoding::Text => text::records(path, bytes, parse),
        ModelEncoding::Binary => binary::records(path, bytes, kind, parse),
    }
}

fn camera(f: &mut dyn Fields, i: usize) -> Result<ColmapCamera, DatasetError> {
    let id = f.u32(&|| format!("camera {i}: CAMERA_ID"))?;
    let field = |s: &'static str| move || format!("cameras[CAMERA_ID={id}].{s}");
    let model = f.model(id)?;
    let width = f.u64(&field("WIDTH"))?;
    let height = f.u64(&field("HEIGHT"))?;
    let params = f.params(id, model)?;
    Ok(ColmapCamera {
        id,
        model,
        width,
        height,
        params,
    })
}

fn image(f: &mut dyn Fields, i: usize) -> Result<ColmapImage, DatasetError> {
    let id = f.u32(&|| format!("image {i}: IMAGE_ID"))?;
    let field = |s: &'static str| move || format!("images[IMAGE_ID={id}].{s}");
    let mut qvec = [0f64; 4];
    for (q, s) in qvec.iter_mut().zip(["QW", "QX", "QY", "QZ"]) {
        *q = f.f64(&field(s))?;
    }
    let mut tvec = [0f64; 3];
    for (t, s) in tvec.iter_mut().zip(["TX", "TY", "TZ"]) {
        *t = f.f64(&field(s))?;
    }
    let camera_id = f.u32(&field("CAMERA_ID"))?;
    let name = f.name(id)?;
    let n = f.list(&field("POINTS2D"), (3, 24), true)?;
    let mut points2d = Vec::with_capacity(n);
    for k in 0..n {
        let entry = |s: &'static str| move || format!("images[IMAGE_ID={id}].POINTS2D[{k}].{s}");
        points2d.push(Observation {
            x: f.f64(&entry("X"))?,
            y: f.f64(&entry("Y"))?,
            point3d_id: f.point_ref(&entry("POINT3D_ID"))?,
        });
    }
    Ok(ColmapImage {
        id,
        qvec,
        tvec,
        camera_id,
        name,
        points2d,
    })
}

fn point(f: &mut dyn Fields, i: usize) -> Result<ColmapPoint, DatasetError> {
    let id = f.u64(&|| format!("point {i}: POINT3D_ID"))?;
    let field = |s: &'static str| move || format!("points3D[POINT3D_ID={id}].{s}");
    let mut xyz = [0f64; 3];
    for (x, s) in xyz.iter_mut().zip(["X", "Y", "Z"]) {
        *x = f.f64(&field(s))?;
    }
    let mut rgb = [0u8; 3];
    for (c, s) in rgb.iter_mut().zip(["R", "G", "B"]) {
        *c = f.u8(&field(s))?;
    }
    let error = f.f64(&field("ERROR"))?;
    let n = f.list(&field("TRACK"), (2, 8), false)?;
    let mut track = Vec::with_capacity(n);
    for k in 0..n {
        let entry = |s: &'static str| move || format!("points3D[POINT3D_ID={id}].TRACK[{k}].{s}");
        track.push(TrackElement {
            image_id: f.u32(&entry("IMAGE_ID"))?,
            point2d_idx: f.u32(&entry("POINT2D_IDX"))?,
        });
    }
    Ok(ColmapPoint {
        id,
        xyz,
        rgb,
        error,
        track,
    })
}

/// The text encoding: whitespace-separated words, one record a line (two
/// for an image), `#` comments.
mod text {
    use super::*;

    type Lines<'a> = std::slice::Iter<'a, (usize, String)>;

    /// The words of one record's line, and the lines after it.
    pub(super) struct Line<'a, 'b> {
        path: &'a Path,
        number: usize,
        words: Vec<&'a str>,
        next: usize,
        rest: &'b mut Lines<'a>,
    }

    impl Line<'_, '_> {
        fn field(&self, name: Name) -> String {
            format!("{} (line {})", name(), self.number)
        }

        fn word<T: std::str::FromStr>(
            &mut self,
            name: Name,
            what: &str,
        ) -> Result<T, DatasetError> {
            let Some(w) = self.words.get(self.next) else {
                return Err(DatasetError::MissingField {
                    path: self.path.to_path_buf(),
                    field: self.field(name),
                    hint: format!(" (the line ends after {} values)", self.words.len()),
                });
            };
            self.next += 1;
            w.parse().map_err(|_| DatasetError::WrongType {
                path: self.path.to_path_buf(),
                field: self.field(name),
                expected: what.to_string(),
                found: format!("{w:?}"),
            })
        }

        /// The words left on the line, joined by single spaces.
        fn rest_of_line(&mut self) -> String {
            let s = self.words[self.next.min(self.words.len())..].join(" ");
            self.next = self.words.len();
            s
        }
    }

    impl Fields for Line<'_, '_> {
        fn u32(&mut self, name: Name) -> Result<u32, DatasetError> {
            self.word(name, "a whole number from 0 to 2^32 - 1")
        }
        fn u64(&mut self, name: Name) -> Result<u64, DatasetError> {
            self.word(name, "a whole number from 0 to 2^64 - 1")
        }
        fn u8(&mut self, name: Name) -> Result<u8, DatasetError> {
            self.word(name, "a whole number from 0 to 255")
        }
        fn f64(&mut self, name: Name) -> Result<f64, DatasetError> {
            self.word(name, "a number")
        }
        fn model(&mut self, id: u32) -> Result<CameraModel, DatasetError> {
            let name = || format!("cameras[CAMERA_ID={id}].MODEL");
            let m: String = self.word(&name, "a camera model name")?;
            CameraModel::from_name(&m).ok_or_else(|| DatasetError::Unsupported {
                path: self.path.to_path_buf(),
                field: self.field(&name),
                message: format!(
                    "camera {id}: {m:?} is not a COLMAP camera model; vknerf supports {}",
                    SUPPORTED_MODELS.join(", ")
                ),
            })
        }
        fn params(&mut self, id: u32, model: CameraModel) -> Result<Vec<f64>, DatasetError> {
            let left = self.words.len() - self.next.min(self.words.len());
            if left != model.num_params {
                return Err(DatasetError::InvalidValue {
                    path: self.path.to_path_buf(),
                    field: self.field(&|| format!("cameras[CAMERA_ID={id}].PARAMS")),
                    message: format!(
                        "{} takes {} parameters, the line has {left}",
                        model.name, model.num_params
                    ),
                });
            }
            (0..left)
                .map(|k| self.f64(&|| format!("cameras[CAMERA_ID={id}].PARAMS[{k}]")))
                .collect()
        }
        fn name(&mut self, id: u32) -> Result<String, DatasetError> {
            if self.next >= self.words.len() {
                return Err(DatasetError::MissingField {
                    path: self.path.to_path_buf(),
                    field: self.field(&|| format!("images[IMAGE_ID={id}].NAME")),
                    hint: format!(" (the line ends after {} values)", self.words.len()),
                });
            }
            Ok(self.rest_of_line())
        }
        fn list(
            &mut self,
            name: Name,
            (values, _): (usize, usize),
            next_line: bool,
        ) -> Result<usize, DatasetError> {
            if next_line {
                // The next line, whatever it holds (it may be empty).
                let Some((number, line)) = self.rest.next() else {
                    return Ok(0);
                };
                self.number = *number;
                self.words = line.split_whitespace().collect();
                self.next = 0;
            }
            let left = self.words.len() - self.next.min(self.words.len());
            if !left.is_multiple_of(values) {
                return Err(DatasetError::InvalidValue {
                    path: self.path.to_path_buf(),
                    field: self.field(name),
                    message: format!("{left} values are not a list of {values}-value entries"),
                });
            }
            Ok(left / values)
        }
        fn point_ref(&mut self, name: Name) -> Result<Option<u64>, DatasetError> {
            let p: i64 = self.word(name, "a point id, or -1 for none")?;
            Ok((p >= 0).then_some(p as u64))
        }
    }

    /// The lines of a text file: `(1-based line number, trimmed text)`.
    fn lines(path: &Path, bytes: &[u8]) -> Result<Vec<(usize, String)>, DatasetError> {
        let text = std::str::from_utf8(bytes).map_err(|e| DatasetError::InvalidValue {
            path: path.to_path_buf(),
            field: format!("byte {}", e.valid_up_to()),
            message: "the file is not UTF-8 text (a binary model is named .bin)".into(),
        })?;
        Ok(text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim().to_string()))
            .collect())
    }

    /// Parses every data line (comments and blank lines skipped) with
    /// `parse`; see [`super::records`].
    pub(super) fn records<T>(
        path: &Path,
        bytes: &[u8],
        parse: fn(&mut dyn Fields, usize) -> Result<T, DatasetError>,
    ) -> Result<(Vec<T>, Vec<String>), DatasetError> {
        let all = lines(path, bytes)?;
        let mut rest = all.iter();
        let (mut out, mut at) = (Vec::new(), Vec::new());
        while let Some((number, line)) = rest.next() {
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let mut fields = Line {
                path,
                number: *number,
                words: line.split_whitespace().collect(),
                next: 0,
                rest: &mut rest,
            };
            out.push(parse(&mut fields, out.len())?);
            at.push(format!(" (line {number})"));
        }
        Ok((out, at))
    }
}

/// The binary encoding: little-endian values, a `u64` count before every
/// list.
mod binary {
    use super::*;

    /// A little-endian reader that names the field it was reading when the
    /// file ends.
    pub(super) struct Reader<'a> {
        path: &'a Path,
        bytes: &'a [u8],
        pos: usize,
        /// Where the record being read starts.
        record: usize,
    }

    impl<'a> Reader<'a> {
        fn take(&mut self, n: usize, name: Name) -> Result<&'a [u8], DatasetError> {
            if self.bytes.len() - self.pos < n {
                return Err(DatasetError::Truncated {
                    path: self.path.to_path_buf(),
                    field: name(),
                    offset: self.pos as u64,
                    needed: n as u64,
                    size: self.bytes.len() as u64,
                });
            }
            let s = &self.bytes[self.pos..self.pos + n];
            self.pos += n;
            Ok(s)
        }

        fn array<const N: usize>(&mut self, name: Name) -> Result<[u8; N], DatasetError> {
            Ok(self.take(N, name)?.try_into().expect("N bytes"))
        }

        /// A record count, checked against the bytes left (each record takes
        /// at least `min_size`), so a corrupt count cannot ask for more
        /// memory than the file could hold.
        fn count(&mut self, min_size: usize, name: Name) -> Result<usize, DatasetError> {
            let at = self.pos;
            let n = u64::from_le_bytes(self.array(name)?);
            let left = (self.bytes.len() - self.pos) as u64;
            if n.saturating_mul(min_size as u64) > left {
                return Err(DatasetError::Truncated {
                    path: self.path.to_path_buf(),
                    field: format!("{} = {n}", name()),
                    offset: at as u64 + 8,
                    needed: n.saturating_mul(min_size as u64),
                    size: self.bytes.len() as u64,
                });
            }
            Ok(n as usize)
        }

        /// Errors unless every byte was read.
        fn finish(&self, what: &str) -> Result<(), DatasetError> {
            if self.pos != self.bytes.len() {
                return Err(DatasetError::InvalidValue {
                    path: self.path.to_path_buf(),
                    field: format!("byte {}", self.pos),
                    message: format!(
                        "{} bytes follow the last {what}; the file is not a COLMAP model or is corrupt",
                        self.bytes.len() - self.pos
                    ),
                });
            }
            Ok(())
        }
    }

    impl Fields for Reader<'_> {
        fn u32(&mut self, name: Name) -> Result<u32, DatasetError> {
            Ok(u32::from_le_bytes(self.array(name)?))
        }
        fn u64(&mut self, name: Name) -> Result<u64, DatasetError> {
            Ok(u64::from_le_bytes(self.array(name)?))
        }
        fn u8(&mut self, name: Name) -> Result<u8, DatasetError> {
            Ok(self.array::<1>(name)?[0])
        }
        fn f64(&mut self, name: Name) -> Result<f64, DatasetError> {
            Ok(f64::from_le_bytes(self.array(name)?))
        }
        fn model(&mut self, id: u32) -> Result<CameraModel, DatasetError> {
            let name = || format!("cameras[CAMERA_ID={id}].MODEL");
            let model_id = i32::from_le_bytes(self.array(&name)?);
            CameraModel::from_id(model_id).ok_or_else(|| DatasetError::Unsupported {
                path: self.path.to_path_buf(),
                field: format!("{} (byte {})", name(), self.record),
                message: format!(
                    "camera {id}: model id {model_id} is not a COLMAP camera model; vknerf supports {}",
                    SUPPORTED_MODELS.join(", ")
                ),
            })
        }
        fn params(&mut self, id: u32, model: CameraModel) -> Result<Vec<f64>, DatasetError> {
            (0..model.num_params)
                .map(|k| self.f64(&|| format!("cameras[CAMERA_ID={id}].PARAMS[{k}]")))
                .collect()
        }
        fn name(&mut self, id: u32) -> Result<String, DatasetError> {
            let start = self.pos;
            let field = || format!("images[IMAGE_ID={id}].NAME");
            let Some(end) = self.bytes[start..].iter().position(|&b| b == 0) else {
                return Err(DatasetError::Truncated {
                    path: self.path.to_path_buf(),
                    field: format!("{} (NUL-terminated)", field()),
                    offset: start as u64,
                    needed: (self.bytes.len() - start + 1) as u64,
                    size: self.bytes.len() as u64,
                });
            };
            self.pos = start + end + 1;
            std::str::from_utf8(&self.bytes[start..start + end])
                .map(str::to_string)
                .map_err(|_| DatasetError::InvalidValue {
                    path: self.path.to_path_buf(),
                    field: format!("{} (byte {})", field(), self.record),
                    message: "the name is not UTF-8".into(),
                })
        }
        fn list(
            &mut self,
            name: Name,
            (_, bytes): (usize, usize),
            _next_line: bool,
        ) -> Result<usize, DatasetError> {
            self.count(bytes, &|| format!("{} count", name()))
        }
        fn point_ref(&mut self, name: Name) -> Result<Option<u64>, DatasetError> {
            let p = self.u64(name)?;
            Ok((p != u64::MAX).then_some(p))
        }
    }

    /// A `u64` count and that many records, and nothing after them; see
    /// [`super::records`].
    pub(super) fn records<T>(
        path: &Path,
        bytes: &[u8],
        kind: RecordKind,
        parse: fn(&mut dyn Fields, usize) -> Result<T, DatasetError>,
    ) -> Result<(Vec<T>, Vec<String>), DatasetError> {
        let mut r = Reader {
            path,
            bytes,
            pos: 0,
            record: 0,
        };
        let n = r.count(kind.min_bytes, &|| format!("number of {}s", kind.what))?;
        let mut out = Vec::with_capacity(n);
        let mut at = Vec::with_capacity(n);
        for i in 0..n {
            r.record = r.pos;
            at.push(format!(" (byte {})", r.pos));
            out.push(parse(&mut r, i)?);
        }
        r.finish(kind.what)?;
        Ok((out, at))
    }
}

// ---------------------------------------------------------------------------
// Loading.

/// The first of `dir/sparse/0`, `dir/sparse` and `dir` that holds
/// `cameras.bin` or `cameras.txt`.
pub fn find_model(dir: &Path) -> Option<PathBuf> {
    [
        dir.join("sparse").join("0"),
        dir.join("sparse"),
        dir.to_path_buf(),
    ]
    .into_iter()
    .find(|d| ColmapModel::encoding_in(d).is_some())
}

/// The model folder and the folder holding `images/`.
fn locate(
    dir: &Path,
    explicit: Option<&Path>,
    warnings: &mut Vec<String>,
) -> Result<(PathBuf, PathBuf), DatasetError> {
    let model = match explicit {
        Some(m) => {
            let m = if m.is_relative() && !m.exists() && dir.join(m).exists() {
                dir.join(m)
            } else {
                m.to_path_buf()
            };
            if ColmapModel::encoding_in(&m).is_none() {
                return Err(DatasetError::MissingFile {
                    path: m.join("cameras.bin"),
                    what: "--colmap-model names a folder holding cameras.bin or cameras.txt, \
                           images and points3D"
                        .into(),
                });
            }
            m
        }
        None => {
            let m = find_model(dir).ok_or_else(|| DatasetError::MissingFile {
                path: dir.join("sparse/0/cameras.bin"),
                what: "a COLMAP model: looked for cameras.{bin,txt} in sparse/0, sparse and the \
                       folder itself; name another folder with --colmap-model"
                    .into(),
            })?;
            if m.ends_with("sparse/0") {
                let others: Vec<String> = std::fs::read_dir(dir.join("sparse"))
                    .into_iter()
                    .flatten()
                    .flatten()
                    .map(|e| e.path())
                    .filter(|p| p != &m && ColmapModel::encoding_in(p).is_some())
                    .map(|p| p.display().to_string())
                    .collect();
                if !others.is_empty() {
                    warn(
                        warnings,
                        format!(
                            "{}: COLMAP made several models; using sparse/0 (also there: {}; pick one with --colmap-model)",
                            dir.display(),
                            others.join(", ")
                        ),
                    );
                }
            }
            m
        }
    };
    let mut bases = vec![dir.to_path_buf()];
    bases.extend(model.ancestors().skip(1).take(2).map(Path::to_path_buf));
    bases.dedup();
    let base = bases
        .iter()
        .find(|b| b.join("images").is_dir())
        .cloned()
        .ok_or_else(|| DatasetError::MissingFile {
            path: dir.join("images"),
            what: format!(
                "the COLMAP model's images folder (looked for images/ in {})",
                bases
                    .iter()
                    .map(|b| b.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })?;
    Ok((model, base))
}

/// The folder to read images from: `images_N` for `downscale = N > 1` when it
/// exists (then `Some(N)`), else `images`.
pub(crate) fn image_folder(base: &Path, downscale: u32) -> (PathBuf, Option<u32>) {
    if downscale > 1 {
        let d = base.join(format!("images_{downscale}"));
        if d.is_dir() {
            return (d, Some(downscale));
        }
    }
    (base.join("images"), None)
}

/// An image named `name` in `folder`: as named, else (for the `images_N`
/// copies, which LLFF writes as PNG) the same stem with another extension.
fn find_image(folder: &Path, name: &str, other_extensions: bool) -> Option<PathBuf> {
    let p = folder.join(name);
    if p.is_file() {
        return Some(p);
    }
    if !other_extensions {
        return None;
    }
    ["png", "jpg", "jpeg", "PNG", "JPG", "JPEG"]
        .iter()
        .map(|e| p.with_extension(e))
        .find(|q| q.is_file())
}

/// Loads one split of the COLMAP capture in `dir` (see the module
/// documentation for the layout, splits and normalisation).
pub fn load_colmap(dir: &Path, split: Split, opts: &LoadOptions) -> Result<Dataset, DatasetError> {
    let mut warnings = Vec::new();
    let (model_dir, base) = locate(dir, opts.colmap_model.as_deref(), &mut warnings)?;
    let (model, at) = read_located(&model_dir)?;
    if at.points_file.is_none() {
        warn(
            &mut warnings,
            format!(
                "{}: no points3D.{} file: the capture has no sparse points",
                model_dir.display(),
                at.encoding.extension()
            ),
        );
    }
    if model.images.is_empty() {
        return Err(DatasetError::EmptySplit {
            path: at.images_file.clone(),
            split,
            reason: "the model has no registered images".into(),
        });
    }
    let cameras: HashMap<u32, &ColmapCamera> = model.cameras.iter().map(|c| (c.id, c)).collect();
    let mut order: Vec<&ColmapImage> = model.images.iter().collect();
    order.sort_by(|a, b| a.name.cmp(&b.name));
    let (folder, factor) = image_folder(&base, opts.downscale);

    // Every image's camera, pose and file (all splits: the split rule and
    // the normalisation need them all).
    let mut views = Vec::with_capacity(order.len());
    for img in &order {
        let cam = cameras[&img.camera_id];
        let k =
            cam.intrinsics_or_field()
                .map_err(|(field, message)| DatasetError::Unsupported {
                    path: at.cameras_file.clone(),
                    field: at.camera_field(&model, cam.id, field),
                    message,
                })?;
        let file = find_image(&folder, &img.name, factor.is_some()).ok_or_else(|| {
            DatasetError::MissingImage {
                json: at.images_file.clone(),
                field: at.image_field(&model, img.id, "NAME"),
                image: folder.join(&img.name),
                tried: String::new(),
            }
        })?;
        views.push((img, cam, k, img.c2w(), file));
    }
    let c2w: Vec<Mat4> = views.iter().map(|v| v.3).collect();
    let points: Vec<Vec3> = model
        .points3d
        .iter()
        .map(|p| DVec3::from(p.xyz).as_vec3())
        .collect();
    let k0 = views[0].2;
    let norm = normalize::fit(&CaptureGeometry {
        c2w: &c2w,
        ndc_focal: (
            k0.fx / (0.5 * k0.width as f32),
            k0.fy / (0.5 * k0.height as f32),
        ),
        points: &points,
        bounds: None,
        kind: opts.scene,
    });

    let n = views.len();
    let picked = holdout(
        n,
        split,
        &at.images_file,
        &format!("the model has {n} images, sorted by name"),
    )?;
    let selected: Vec<_> = views
        .into_iter()
        .enumerate()
        .filter(|(i, _)| picked.contains(i))
        .map(|(_, v)| v)
        .collect();
    let pending: Vec<PendingFrame> = selected
        .iter()
        .map(|(img, _, _, c2w, file)| PendingFrame {
            image_path: file.clone(),
            field: at.image_field(&model, img.id, "NAME"),
            c2w: *c2w,
            depth_file: None,
        })
        .collect();
    let by_id: HashMap<u64, DVec3> = model
        .points3d
        .iter()
        .map(|p| (p.id, DVec3::from(p.xyz)))
        .collect();
    let bounds: Vec<Option<[f32; 2]>> = selected
        .iter()
        .map(|(img, _, _, c2w, _)| view_bounds(img, c2w, &by_id))
        .collect();
    let images = decode_all(&pending)?;
    let mut intrinsics = Vec::with_capacity(images.len());
    for ((img, cam, k, _, file), image) in selected.iter().zip(&images) {
        let found = (image.width, image.height);
        let (w, h) = (k.width, k.height);
        let fits = match factor {
            None => found == (w, h),
            Some(f) => {
                let near =
                    |have: u32, full: u32| (have as f64 - full as f64 / f as f64).abs() < 1.0;
                near(found.0, w) && near(found.1, h)
            }
        };
        if !fits {
            let (expected, reference) = match factor {
                None => (
                    (w, h),
                    format!(
                        "camera {}'s WIDTH x HEIGHT in {}",
                        cam.id,
                        at.cameras_file.display()
                    ),
                ),
                Some(f) => (
                    (w / f, h / f),
                    format!(
                        "camera {}'s {w}x{h} in {} divided by {f} (the {} folder)",
                        cam.id,
                        at.cameras_file.display(),
                        folder.display()
                    ),
                ),
            };
            return Err(DatasetError::ImageSize {
                json: at.images_file.clone(),
                field: at.image_field(&model, img.id, "NAME"),
                image: file.clone(),
                found,
                expected,
                reference,
            });
        }
        intrinsics.push(match factor {
            Some(_) => resize_intrinsics(k, found.0, found.1),
            None => k.downscaled(opts.downscale),
        });
    }
    let load_scale = if factor.is_some() { 1 } else { opts.downscale };
    let images = downscale_each(&at.images_file, images, load_scale, &mut warnings)?;
    let t = norm.transform;
    let frames: Vec<Frame> = pending
        .into_iter()
        .zip(images)
        .zip(intrinsics)
        .zip(bounds)
        .map(|(((p, image), k), b)| Frame {
            camera: Camera::new(k, t.c2w_to_world(&p.c2w)),
            image,
            file: p.image_path,
            depth_file: None,
            bounds: b.map(|b| b.map(|x| x * t.scale)),
            scale: 1,
            time: None,
            warp_id: None,
            appearance_id: None,
        })
        .collect();
    let world_points = model
        .points3d
        .iter()
        .zip(&points)
        .map(|(p, &x)| SparsePoint {
            position: t.to_world(x),
            color: p.rgb,
            error: p.error as f32,
        })
        .collect();
    let what = format!(
        "COLMAP {} model {} ({} images, {} cameras, {} points)",
        at.encoding.name(),
        model_dir.display(),
        model.images.len(),
        model.cameras.len(),
        model.points3d.len()
    );
    let capture = Capture {
        format: Format::Colmap,
        split,
        source: model_dir,
        what,
        folder,
        copies: factor,
        frames,
        points: world_points,
        warnings,
    };
    Ok(capture_dataset(capture, &norm, opts.downscale))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_round_trips_through_qvec_and_tvec() {
        let k = Intrinsics::from_fov_x(32, 24, 0.8);
        let cam = Camera::look_at(
            k,
            Vec3::new(1.0, -3.0, 2.0),
            Vec3::new(0.1, 0.2, 0.0),
            Vec3::Z,
        );
        let img = ColmapImage::from_c2w(1, 1, "a.png", &cam.c2w);
        assert!(img.c2w().abs_diff_eq(cam.c2w, 1e-6));
        // COLMAP's projection: x_cam = R x + t, +Z forward, +Y down.
        let p = Vec3::new(0.3, -0.2, 0.4);
        let x = img.rotation() * p.as_dvec3() + DVec3::from(img.tvec);
        let want = cam.project(p).unwrap();
        let u = k.fx as f64 * x.x / x.z + k.cx as f64;
        let v = k.fy as f64 * x.y / x.z + k.cy as f64;
        assert!((u - want.x as f64).abs() < 1e-3 && (v - want.y as f64).abs() < 1e-3);
    }

    #[test]
    fn models_map_onto_intrinsics() {
        let cam = |name: &str, params: Vec<f64>| ColmapCamera {
            id: 7,
            model: CameraModel::from_name(name).unwrap(),
            width: 40,
            height: 30,
            params,
        };
        let k = cam("SIMPLE_RADIAL", vec![35.0, 20.0, 15.5, 0.01])
            .intrinsics()
            .unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (35.0, 35.0, 20.0, 15.5));
        assert_eq!(k.distortion.unwrap().k1, 0.01);
        let k = cam("OPENCV", vec![35.0, 36.0, 20.0, 15.0, 0.1, 0.2, 0.3, 0.4])
            .intrinsics()
            .unwrap();
        let d = k.distortion.unwrap();
        assert_eq!((k.fy, d.k2, d.p1, d.p2), (36.0, 0.2, 0.3, 0.4));
        let err = cam("OPENCV_FISHEYE", vec![1.0; 8])
            .intrinsics()
            .unwrap_err();
        assert!(
            err.contains("camera 7")
                && err.contains("OPENCV_FISHEYE")
                && err.contains("PINHOLE, SIMPLE_RADIAL"),
            "{err}"
        );
    }
}
