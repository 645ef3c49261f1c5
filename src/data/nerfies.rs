//! Nerfies' dataset format (Park et al., "Nerfies: Deformable Neural
//! Radiance Fields", ICCV 2021, and its capture-processing notebook), as
//! the released captures lay it out:
//!
//! - `dataset.json`: `ids` (every item's id, a string), `train_ids`,
//!   `val_ids` (subsets of `ids`), and `count` (= the number of `ids`) and
//!   `num_exemplars` (= the number of `train_ids`), checked when present.
//!   **Splits** (Nerfies' protocol): train = `train_ids`, val and test both
//!   = `val_ids`.
//! - `metadata.json`: an object keyed by id; each entry has `warp_id` and
//!   `appearance_id` (non-negative integers: the rows of the deformation and
//!   appearance code tables, [`Frame::warp_id`], [`Frame::appearance_id`]),
//!   `camera_id` (a non-negative integer, default 0) and optionally `time`
//!   ([`Frame::time`]; when any entry has a time outside `[0, 1]`, every
//!   time is mapped by `(t - min) / (max - min)` over all entries, said in
//!   the description). Every id of the split needs an entry. A val/test
//!   `warp_id` that no training item has (no code would be learnt for it)
//!   takes the code of the training item nearest in time (in id without
//!   times), with a warning.
//! - `camera/{id}.json`: Nerfies' camera: `orientation` (3x3, the
//!   world-to-camera rotation, its rows the camera's axes in world
//!   coordinates; orthonormal within 1e-3 with determinant +1), `position`
//!   (the camera centre, world), `focal_length` (pixels), `principal_point`
//!   `[cx, cy]` (pixels, pixel centres at `+0.5` as vknerf's), `skew`,
//!   `pixel_aspect_ratio` (`fy = focal_length * pixel_aspect_ratio`),
//!   `radial_distortion` `[k1, k2, k3]`, `tangential_distortion` `[p1, p2]`
//!   (OpenCV's model, as Nerfies' camera code applies it) and `image_size`
//!   `[w, h]` of the full-resolution image. OpenCV axes (x right, y down, z
//!   forward), so vknerf's camera-to-world (OpenGL axes) has the columns
//!   `[row 0, -row 1, -row 2, position]`. vknerf's camera has no skew and
//!   no `k3`: a non-zero `skew` or `k3` is refused with an error naming the
//!   file and field; `k1, k2, p1, p2` become [`Distortion`].
//! - `scene.json`: `scale`, `center` (Nerfies maps a world point `p` to the
//!   scene point `(p - center) * scale`; vknerf's world is that scene frame:
//!   cameras, points and depths are mapped so, [`Dataset::transform`]),
//!   `near`, `far` (ray distances in scene units). vknerf's extension keys
//!   (as in its Blender files; the generator writes them): `scene_aabb`,
//!   `scene_kind`, `cascades`.
//! - `rgb/{s}x/{id}.png` with `s` the downscale (Nerfies stores 1x, 2x, 4x,
//!   ...); without a `rgb/{s}x` folder the `rgb/1x` images are area-filtered
//!   at load, as the other loaders do. A `rgb/{s}x` image must be within a
//!   pixel of `image_size / s`; its intrinsics are scaled per axis to its
//!   size. `depth/{s}x/{id}.exr` (else `depth/1x/{id}.exr`), vknerf's
//!   extension, becomes [`Frame::depth_file`].
//! - `points.npy` (optional): float `[P, 3]`, world points on the static
//!   background, loaded into [`Dataset::background_points`] in the scene
//!   frame.
//!
//! **Scene box.** The extension keys when present; otherwise the cube
//! `[-1, 1]^3` of the scene frame ([`NERFIES_AABB`]: Nerfies' normalisation
//! puts the subject's box inside the unit cube) with the fewest cascades
//! (1 to 8) whose field holds every camera's reach, its largest coordinate
//! plus `far`; the scene is an object (white background) when that is 1
//! cascade, else unbounded (at least
//! [`MIN_UNBOUNDED_CASCADES`](super::normalize::MIN_UNBOUNDED_CASCADES)).
//!
//! [`write_nerfies_files`] writes the JSON files and `points.npy` (the
//! generator's `--format nerfies`; it writes the images and depth maps).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3, Mat4, Vec3, Vec4};
use serde_json::{json, Value};

use super::normalize::MIN_UNBOUNDED_CASCADES;
use super::{
    decode_all, downscale_each, npy, parse_json, read_json, read_text, resize_intrinsics, warn,
    Aabb, Camera, Dataset, DatasetError, Distortion, Format, Frame, Image, Intrinsics, Json,
    PendingFrame, SceneKind, SceneTransform, Split,
};
use crate::io::write_atomic;

/// The scene box of a Nerfies capture without vknerf's `scene_aabb`:
/// `[-1, 1]^3` of the scene frame.
pub const NERFIES_AABB: Aabb = Aabb::new(Vec3::splat(-1.0), Vec3::splat(1.0));
/// How far from orthonormal a camera's `orientation` may be (largest entry
/// of `R R^T - I`).
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-3;

/// One item's `metadata.json` entry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NerfiesMetadata {
    /// Row of the deformation code table.
    pub warp_id: u32,
    /// Row of the appearance code table.
    pub appearance_id: u32,
    /// Which physical camera took it (0 for the main camera).
    pub camera_id: u32,
    /// Capture time in `[0, 1]`, if known.
    pub time: Option<f32>,
}

/// Nerfies' camera (`camera/{id}.json`), see the module documentation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NerfiesCamera {
    /// World-to-camera rotation, rows = camera axes (OpenCV: x right, y
    /// down, z forward) in world coordinates.
    pub orientation: [[f64; 3]; 3],
    /// Camera centre, world.
    pub position: [f64; 3],
    /// Focal length along x, pixels.
    pub focal_length: f64,
    /// Principal point `[cx, cy]`, pixels.
    pub principal_point: [f64; 2],
    /// Skew (vknerf supports 0 only).
    pub skew: f64,
    /// `fy / fx`.
    pub pixel_aspect_ratio: f64,
    /// `[k1, k2, k3]` (vknerf supports `k3 = 0` only).
    pub radial_distortion: [f64; 3],
    /// `[p1, p2]`.
    pub tangential_distortion: [f64; 2],
    /// Full-resolution `[width, height]`, pixels.
    pub image_size: [u32; 2],
}

impl NerfiesCamera {
    /// The Nerfies camera of vknerf's `camera` (world = its world): rows
    /// `[x, -y, -z]` of its camera-to-world axes, its intrinsics (`skew` 0,
    /// `k3` 0). Exact for f32 cameras (entries written as f64).
    pub fn from_camera(camera: &Camera) -> Self {
        let m = camera.c2w;
        let (x, y, z) = (
            m.x_axis.truncate().as_dvec3(),
            m.y_axis.truncate().as_dvec3(),
            m.z_axis.truncate().as_dvec3(),
        );
        let k = camera.intrinsics;
        let d = k.distortion.unwrap_or_default();
        NerfiesCamera {
            orientation: [x.to_array(), (-y).to_array(), (-z).to_array()],
            position: m.w_axis.truncate().as_dvec3().to_array(),
            focal_length: k.fx as f64,
            principal_point: [k.cx as f64, k.cy as f64],
            skew: 0.0,
            pixel_aspect_ratio: k.fy as f64 / k.fx as f64,
            radial_distortion: [d.k1 as f64, d.k2 as f64, 0.0],
            tangential_distortion: [d.p1 as f64, d.p2 as f64],
            image_size: [k.width, k.height],
        }
    }

    /// The camera's JSON object, with Nerfies' keys.
    pub fn to_json(&self) -> Value {
        json!({
            "orientation": self.orientation,
            "position": self.position,
            "focal_length": self.focal_length,
            "principal_point": self.principal_point,
            "skew": self.skew,
            "pixel_aspect_ratio": self.pixel_aspect_ratio,
            "radial_distortion": self.radial_distortion,
            "tangential_distortion": self.tangential_distortion,
            "image_size": self.image_size,
        })
    }

    /// Reads and checks `camera/{id}.json` at `path`.
    pub fn read(path: &Path, what: &str) -> Result<Self, DatasetError> {
        Self::parse(path, &read_text(path, what)?)
    }

    /// Parses and checks the text of a camera file (`path` names it in
    /// errors; nothing is read from disk).
    pub fn parse(path: &Path, text: &str) -> Result<Self, DatasetError> {
        let (root, j) = (parse_object(path, text, "an object")?, Json { path });
        let req = |key: &str| {
            j.get(&root, key)
                .ok_or_else(|| j.missing(key, " (a Nerfies camera file)"))
        };
        let orientation = {
            let field = "orientation";
            let v = req(field)?;
            let rows = j.array(v, field)?;
            let shape = "a 3x3 array of numbers (rows: the camera's axes in world coordinates)";
            if rows.len() != 3 {
                return Err(j.wrong(field, shape, v));
            }
            let mut m = [[0f64; 3]; 3];
            for (r, row) in rows.iter().enumerate() {
                let f = format!("{field}[{r}]");
                let cols = j.array(row, &f)?;
                if cols.len() != 3 {
                    return Err(j.wrong(&f, "an array of 3 numbers", row));
                }
                for (c, x) in cols.iter().enumerate() {
                    m[r][c] = finite(&j, x, &format!("{f}[{c}]"))?;
                }
            }
            let rot = DMat3::from_cols_array_2d(&m).transpose();
            let err = (rot * rot.transpose() - DMat3::IDENTITY)
                .to_cols_array()
                .iter()
                .fold(0f64, |a, x| a.max(x.abs()));
            if err > ORTHONORMAL_TOLERANCE || rot.determinant() <= 0.0 {
                return Err(j.invalid(
                    field,
                    format!(
                        "is not a rotation (|R R^T - I| = {err:.2e}, det = {:.4}): a \
                         world-to-camera rotation needs orthonormal rows and determinant +1",
                        rot.determinant()
                    ),
                ));
            }
            m
        };
        let position = numbers::<3>(&j, req("position")?, "position")?;
        let focal_length = finite(&j, req("focal_length")?, "focal_length")?;
        if focal_length <= 0.0 {
            return Err(j.invalid("focal_length", format!("{focal_length} must be positive")));
        }
        let principal_point = numbers::<2>(&j, req("principal_point")?, "principal_point")?;
        let opt = |key: &str, default: f64| match j.get(&root, key) {
            Some(v) => finite(&j, v, key),
            None => Ok(default),
        };
        let skew = opt("skew", 0.0)?;
        let pixel_aspect_ratio = opt("pixel_aspect_ratio", 1.0)?;
        if pixel_aspect_ratio <= 0.0 {
            return Err(j.invalid(
                "pixel_aspect_ratio",
                format!("{pixel_aspect_ratio} must be positive"),
            ));
        }
        let radial_distortion = match j.get(&root, "radial_distortion") {
            None => [0.0; 3],
            Some(v) => {
                let a = j.array(v, "radial_distortion")?;
                if a.len() != 2 && a.len() != 3 {
                    return Err(j.wrong("radial_distortion", "[k1, k2, k3] (or [k1, k2])", v));
                }
                let mut k = [0.0; 3];
                for (i, x) in a.iter().enumerate() {
                    k[i] = finite(&j, x, &format!("radial_distortion[{i}]"))?;
                }
                k
            }
        };
        let tangential_distortion = match j.get(&root, "tangential_distortion") {
            None => [0.0; 2],
            Some(v) => numbers::<2>(&j, v, "tangential_distortion")?,
        };
        let size = numbers::<2>(&j, req("image_size")?, "image_size")?;
        if !size
            .iter()
            .all(|&s| s >= 1.0 && s.fract() == 0.0 && s <= 65536.0)
        {
            return Err(j.invalid(
                "image_size",
                format!(
                    "[{}, {}] is not a [width, height] in whole pixels",
                    size[0], size[1]
                ),
            ));
        }
        Ok(NerfiesCamera {
            orientation,
            position,
            focal_length,
            principal_point,
            skew,
            pixel_aspect_ratio,
            radial_distortion,
            tangential_distortion,
            image_size: [size[0] as u32, size[1] as u32],
        })
    }

    /// vknerf's camera (full resolution, OpenGL axes, world = the file's
    /// world); a non-zero `skew` or `k3` is an error naming `path`.
    pub fn to_camera(&self, path: &Path) -> Result<Camera, DatasetError> {
        let unsupported = |field: &str, message: String| DatasetError::Unsupported {
            path: path.to_path_buf(),
            field: field.to_string(),
            message,
        };
        if self.skew != 0.0 {
            return Err(unsupported(
                "skew",
                format!(
                    "{} is not 0: vknerf's pinhole camera has no skew",
                    self.skew
                ),
            ));
        }
        if self.radial_distortion[2] != 0.0 {
            return Err(unsupported(
                "radial_distortion[2]",
                format!(
                    "k3 = {} is not 0: vknerf's distortion model has k1, k2, p1, p2 only",
                    self.radial_distortion[2]
                ),
            ));
        }
        let [k1, k2, _] = self.radial_distortion.map(|x| x as f32);
        let [p1, p2] = self.tangential_distortion.map(|x| x as f32);
        let d = Distortion { k1, k2, p1, p2 };
        let k = Intrinsics {
            width: self.image_size[0],
            height: self.image_size[1],
            fx: self.focal_length as f32,
            fy: (self.focal_length * self.pixel_aspect_ratio) as f32,
            cx: self.principal_point[0] as f32,
            cy: self.principal_point[1] as f32,
            distortion: (!d.is_zero()).then_some(d),
        };
        let r = self.orientation;
        let col = |v: [f64; 3], s: f64| {
            Vec4::new((s * v[0]) as f32, (s * v[1]) as f32, (s * v[2]) as f32, 0.0)
        };
        let p = DVec3::from(self.position).as_vec3();
        let c2w = Mat4::from_cols(
            col(r[0], 1.0),
            col(r[1], -1.0),
            col(r[2], -1.0),
            p.extend(1.0),
        );
        Ok(Camera::new(k, c2w))
    }
}

/// The JSON object in `text`, the content of `path` (`expected` names a
/// top level that is not an object).
fn parse_object(path: &Path, text: &str, expected: &str) -> Result<Value, DatasetError> {
    let root = parse_json(path, text)?;
    if !root.is_object() {
        return Err(Json { path }.wrong("(top level)", expected, &root));
    }
    Ok(root)
}

/// A finite number at `v` (NaN, infinity or a non-number: an error naming
/// `field`).
fn finite(j: &Json<'_>, v: &Value, field: &str) -> Result<f64, DatasetError> {
    let x = j.number(v, field)?;
    if !x.is_finite() {
        return Err(j.invalid(field, format!("{x} must be finite")));
    }
    Ok(x)
}

/// An array of exactly `N` finite numbers.
fn numbers<const N: usize>(j: &Json<'_>, v: &Value, field: &str) -> Result<[f64; N], DatasetError> {
    let a = j.array(v, field)?;
    if a.len() != N {
        return Err(j.wrong(field, &format!("an array of {N} numbers"), v));
    }
    let mut out = [0.0; N];
    for (i, x) in a.iter().enumerate() {
        out[i] = finite(j, x, &format!("{field}[{i}]"))?;
    }
    Ok(out)
}

/// A non-negative whole number at `v`.
fn index(j: &Json<'_>, v: &Value, field: &str) -> Result<u32, DatasetError> {
    match v.as_u64() {
        Some(n) if n <= u32::MAX as u64 => Ok(n as u32),
        _ => Err(j.wrong(field, "a non-negative integer", v)),
    }
}

/// `scene.json`: the world-to-scene map, the ray bounds and vknerf's
/// optional layout keys.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NerfiesScene {
    /// Scene units per world unit.
    pub scale: f64,
    /// The world point that becomes the scene origin.
    pub center: [f64; 3],
    /// Nearest ray distance, scene units.
    pub near: f64,
    /// Farthest ray distance, scene units.
    pub far: f64,
    /// vknerf's `scene_aabb` (scene frame), if written.
    pub aabb: Option<Aabb>,
    /// vknerf's `scene_kind`, if written.
    pub kind: Option<SceneKind>,
    /// vknerf's `cascades`, if written.
    pub cascades: Option<u32>,
}

impl NerfiesScene {
    /// The similarity from Nerfies' world to the scene frame:
    /// `(p - center) * scale`.
    pub fn transform(&self) -> SceneTransform {
        if self.scale == 1.0 && self.center == [0.0; 3] {
            return SceneTransform::IDENTITY;
        }
        let c = DVec3::from(self.center) * self.scale;
        SceneTransform::new(glam::Mat3::IDENTITY, self.scale as f32, -c.as_vec3())
    }

    fn read(path: &Path) -> Result<Self, DatasetError> {
        let what = "Nerfies scene.json (scale, center, near, far)";
        Self::parse(path, &read_text(path, what)?)
    }

    /// Parses and checks the text of a `scene.json` (`path` names it in
    /// errors).
    pub(crate) fn parse(path: &Path, text: &str) -> Result<Self, DatasetError> {
        let (root, j) = (parse_object(path, text, "an object")?, Json { path });
        let req = |key: &str| {
            j.get(&root, key)
                .ok_or_else(|| j.missing(key, " (scene.json has scale, center, near, far)"))
        };
        let scale = finite(&j, req("scale")?, "scale")?;
        if scale <= 0.0 {
            return Err(j.invalid("scale", format!("{scale} must be positive")));
        }
        let center = numbers::<3>(&j, req("center")?, "center")?;
        let near = finite(&j, req("near")?, "near")?;
        let far = finite(&j, req("far")?, "far")?;
        if !(0.0 <= near && near < far) {
            return Err(j.invalid(
                "far",
                format!("near {near}, far {far}: need 0 <= near < far"),
            ));
        }
        let aabb = match j.get(&root, "scene_aabb") {
            Some(v) => Some(j.aabb(v, "scene_aabb")?),
            None => None,
        };
        let kind = match j.get(&root, "scene_kind") {
            Some(v) => Some(
                j.string(v, "scene_kind")?
                    .parse::<SceneKind>()
                    .map_err(|e| j.invalid("scene_kind", e))?,
            ),
            None => None,
        };
        let cascades = match j.get(&root, "cascades") {
            Some(v) => {
                let c = index(&j, v, "cascades")?;
                if !(1..=8).contains(&c) {
                    return Err(j.invalid("cascades", format!("{c} is not from 1 to 8")));
                }
                Some(c)
            }
            None => None,
        };
        Ok(NerfiesScene {
            scale,
            center,
            near,
            far,
            aabb,
            kind,
            cascades,
        })
    }

    fn to_json(self) -> Value {
        let mut v = json!({
            "scale": self.scale,
            "center": self.center,
            "near": self.near,
            "far": self.far,
        });
        if let Some(b) = self.aabb {
            v["scene_aabb"] = json!([
                b.min.to_array().map(f64::from),
                b.max.to_array().map(f64::from)
            ]);
        }
        if let Some(k) = self.kind {
            v["scene_kind"] = json!(k.name());
        }
        if let Some(c) = self.cascades {
            v["cascades"] = json!(c);
        }
        v
    }
}

/// What [`write_nerfies_files`] writes: everything but the images and depth
/// maps.
#[derive(Debug, Clone)]
pub struct NerfiesFiles {
    /// Every item's id, in order.
    pub ids: Vec<String>,
    /// The training ids.
    pub train_ids: Vec<String>,
    /// The validation ids (Nerfies' val and test split).
    pub val_ids: Vec<String>,
    /// Per id: its metadata and camera (world coordinates).
    pub items: Vec<(String, NerfiesMetadata, NerfiesCamera)>,
    /// `scene.json`.
    pub scene: NerfiesScene,
    /// Static background points (world), written as `points.npy` when not
    /// empty.
    pub points: Vec<Vec3>,
}

/// Writes `dataset.json`, `metadata.json`, `scene.json`, `camera/{id}.json`
/// and `points.npy` into `out`; returns the files written.
pub fn write_nerfies_files(out: &Path, f: &NerfiesFiles) -> crate::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    let mut put = |name: &str, v: &Value| -> crate::Result<()> {
        let path = out.join(name);
        let text = serde_json::to_string_pretty(v).expect("JSON of plain values");
        write_atomic(&path, text.as_bytes())?;
        files.push(path);
        Ok(())
    };
    put(
        "dataset.json",
        &json!({
            "count": f.ids.len(),
            "num_exemplars": f.train_ids.len(),
            "ids": f.ids,
            "train_ids": f.train_ids,
            "val_ids": f.val_ids,
        }),
    )?;
    let mut meta = serde_json::Map::new();
    for (id, m, _) in &f.items {
        let mut e = json!({
            "warp_id": m.warp_id,
            "appearance_id": m.appearance_id,
            "camera_id": m.camera_id,
        });
        if let Some(t) = m.time {
            e["time"] = json!(t as f64);
        }
        meta.insert(id.clone(), e);
    }
    put("metadata.json", &Value::Object(meta))?;
    put("scene.json", &f.scene.to_json())?;
    for (id, _, cam) in &f.items {
        put(&format!("camera/{id}.json"), &cam.to_json())?;
    }
    if !f.points.is_empty() {
        let path = out.join("points.npy");
        let data: Vec<f32> = f.points.iter().flat_map(|p| p.to_array()).collect();
        write_atomic(&path, &npy::encode_f32_2d(f.points.len(), 3, &data))?;
        files.push(path);
    }
    Ok(files)
}

/// Parses and checks the text of a `scene.json` (`path` names it in
/// errors; nothing is read from disk).
pub(crate) fn parse_scene(path: &Path, text: &str) -> Result<(), DatasetError> {
    NerfiesScene::parse(path, text).map(drop)
}

/// The id lists of a Nerfies `dataset.json`.
pub(crate) struct NerfiesIds {
    /// `ids`: every frame.
    pub ids: Vec<String>,
    /// `train_ids`.
    pub train_ids: Vec<String>,
    /// `val_ids`.
    pub val_ids: Vec<String>,
}

/// Parses and checks the text of a `dataset.json` (`path` names it in
/// errors): three lists of ids, each id a file name (it names
/// `camera/{id}.json` and `rgb/{s}x/{id}.png`), listed once, the train and
/// val ids among `ids`, `count` and `num_exemplars` matching when given.
pub(crate) fn parse_dataset(path: &Path, text: &str) -> Result<NerfiesIds, DatasetError> {
    let ds = parse_object(path, text, "an object")?;
    let dj = Json { path };
    let all = ids(&dj, &ds, "ids")?;
    let train_ids = ids(&dj, &ds, "train_ids")?;
    let val_ids = ids(&dj, &ds, "val_ids")?;
    let known: std::collections::HashSet<&str> = all.iter().copied().collect();
    for (key, list) in [("train_ids", &train_ids), ("val_ids", &val_ids)] {
        if let Some(i) = list.iter().position(|id| !known.contains(id)) {
            return Err(dj.invalid(
                &format!("{key}[{i}]"),
                format!("id {:?} is not in `ids`", list[i]),
            ));
        }
    }
    for (key, want) in [("count", all.len()), ("num_exemplars", train_ids.len())] {
        if let Some(v) = dj.get(&ds, key) {
            let n = index(&dj, v, key)?;
            if n as usize != want {
                return Err(dj.invalid(
                    key,
                    format!(
                        "is {n}, but the file lists {want} ({})",
                        match key {
                            "count" => "ids",
                            _ => "train_ids",
                        }
                    ),
                ));
            }
        }
    }
    let owned = |v: Vec<&str>| v.into_iter().map(str::to_string).collect();
    Ok(NerfiesIds {
        ids: owned(all),
        train_ids: owned(train_ids),
        val_ids: owned(val_ids),
    })
}

/// The ids listed at `root[key]` (an array of strings).
fn ids<'v>(j: &Json<'_>, root: &'v Value, key: &str) -> Result<Vec<&'v str>, DatasetError> {
    let v = j
        .get(root, key)
        .ok_or_else(|| j.missing(key, " (dataset.json lists ids, train_ids and val_ids)"))?;
    let mut seen = HashMap::new();
    j.array(v, key)?
        .iter()
        .enumerate()
        .map(|(i, x)| {
            let field = format!("{key}[{i}]");
            let id = j.string(x, &field)?;
            if id.is_empty() || id == "." || id == ".." || id.contains(['/', '\\', '\0']) {
                return Err(j.invalid(
                    &field,
                    format!(
                        "{id:?} is not a file name: an id names camera/{{id}}.json and \
                         rgb/{{s}}x/{{id}}.png inside the capture folder"
                    ),
                ));
            }
            if let Some(first) = seen.insert(id, i) {
                return Err(j.invalid(
                    &field,
                    format!("id {id:?} is listed twice (also {key}[{first}])"),
                ));
            }
            Ok(id)
        })
        .collect()
}

/// One metadata entry, read and checked.
fn read_metadata(j: &Json<'_>, root: &Value, id: &str) -> Result<NerfiesMetadata, DatasetError> {
    let e = j.get(root, id).ok_or_else(|| {
        j.missing(
            id,
            " (dataset.json lists this id; metadata.json needs its warp_id and appearance_id)",
        )
    })?;
    if !e.is_object() {
        return Err(j.wrong(id, "an object {warp_id, appearance_id, camera_id, time}", e));
    }
    let field = |k: &str| format!("{id}.{k}");
    let req = |k: &str| j.get(e, k).ok_or_else(|| j.missing(&field(k), ""));
    let warp_id = index(j, req("warp_id")?, &field("warp_id"))?;
    let appearance_id = index(j, req("appearance_id")?, &field("appearance_id"))?;
    let camera_id = match j.get(e, "camera_id") {
        Some(v) => index(j, v, &field("camera_id"))?,
        None => 0,
    };
    let time = match j.get(e, "time") {
        Some(v) => Some(finite(j, v, &field("time"))? as f32),
        None => None,
    };
    Ok(NerfiesMetadata {
        warp_id,
        appearance_id,
        camera_id,
        time,
    })
}

/// Loads one split of the Nerfies capture in `dir` (see the module
/// documentation); `downscale` >= 1.
pub fn load_nerfies(dir: &Path, split: Split, downscale: u32) -> Result<Dataset, DatasetError> {
    if downscale == 0 {
        return Err(DatasetError::Downscale {
            factor: 0,
            width: 0,
            height: 0,
        });
    }
    let ds_path = dir.join("dataset.json");
    let ds_text = read_text(&ds_path, "Nerfies dataset.json (ids, train_ids, val_ids)")?;
    let ds = parse_dataset(&ds_path, &ds_text)?;
    let all: Vec<&str> = ds.ids.iter().map(String::as_str).collect();
    let train_ids: Vec<&str> = ds.train_ids.iter().map(String::as_str).collect();
    let val_ids: Vec<&str> = ds.val_ids.iter().map(String::as_str).collect();
    let (list_key, list) = match split {
        Split::Train => ("train_ids", &train_ids),
        Split::Val | Split::Test => ("val_ids", &val_ids),
    };
    if list.is_empty() {
        return Err(DatasetError::EmptySplit {
            path: ds_path.clone(),
            split,
            reason: format!("`{list_key}` is empty (train: train_ids; val and test: val_ids)"),
        });
    }
    let meta_path = dir.join("metadata.json");
    let meta = read_json(
        &meta_path,
        "Nerfies metadata.json (warp and appearance ids)",
    )?;
    let mj = Json { path: &meta_path };
    if !meta.is_object() {
        return Err(mj.wrong("(top level)", "an object keyed by id", &meta));
    }
    let scene_path = dir.join("scene.json");
    let scene = NerfiesScene::read(&scene_path)?;
    let transform = scene.transform();
    let mut warnings = Vec::new();

    // Times: normalised over every entry of the file when any leaves [0, 1].
    let mut every_time = Vec::new();
    for id in &all {
        if let Some(v) = meta.get(*id).and_then(|e| mj.get(e, "time")) {
            every_time.push(finite(&mj, v, &format!("{id}.time"))?);
        }
    }
    let (t_min, t_max) = every_time
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &t| {
            (a.min(t), b.max(t))
        });
    let rescale = !every_time.is_empty() && (t_min < 0.0 || t_max > 1.0);
    let norm_time = |t: f32| -> f32 {
        if !rescale {
            t
        } else if t_max > t_min {
            ((t as f64 - t_min) / (t_max - t_min)) as f32
        } else {
            0.0
        }
    };

    let mut metas = Vec::with_capacity(list.len());
    for id in list.iter() {
        let mut m = read_metadata(&mj, &meta, id)?;
        m.time = m.time.map(norm_time);
        metas.push(m);
    }
    if split != Split::Train {
        let train: Vec<NerfiesMetadata> = train_ids
            .iter()
            .map(|id| {
                let mut m = read_metadata(&mj, &meta, id)?;
                m.time = m.time.map(norm_time);
                Ok(m)
            })
            .collect::<Result<_, DatasetError>>()?;
        let codes: std::collections::HashSet<u32> = train.iter().map(|m| m.warp_id).collect();
        let mut moved = Vec::new();
        for (id, m) in list.iter().zip(metas.iter_mut()) {
            if codes.contains(&m.warp_id) || train.is_empty() {
                continue;
            }
            let key = |t: &NerfiesMetadata| match (m.time, t.time) {
                (Some(a), Some(b)) => (a - b).abs() as f64,
                _ => (m.warp_id as f64 - t.warp_id as f64).abs(),
            };
            let near = train
                .iter()
                .min_by(|a, b| key(a).total_cmp(&key(b)))
                .expect("train is not empty");
            moved.push(format!("{id} ({} -> {})", m.warp_id, near.warp_id));
            m.warp_id = near.warp_id;
        }
        if !moved.is_empty() {
            warn(
                &mut warnings,
                format!(
                    "{}: {} {split} item(s) have a warp_id no training item has; each takes \
                     the code of the training item nearest in time (else in id): {}",
                    meta_path.display(),
                    moved.len(),
                    moved.join(", ")
                ),
            );
        }
    }

    // Cameras and images.
    let copies = dir.join(format!("rgb/{downscale}x"));
    let use_copies = downscale > 1 && copies.is_dir();
    let image_dir = if use_copies {
        copies
    } else {
        dir.join("rgb/1x")
    };
    let mut cams = Vec::with_capacity(list.len());
    let mut pending = Vec::with_capacity(list.len());
    for (i, id) in list.iter().enumerate() {
        let cam_path = dir.join("camera").join(format!("{id}.json"));
        let what = format!("the Nerfies camera of id {id:?} (dataset.json's {list_key}[{i}])");
        let nc = NerfiesCamera::read(&cam_path, &what)?;
        let cam = nc.to_camera(&cam_path)?;
        let field = format!("{list_key}[{i}]");
        let base = image_dir.join(id);
        let image_path = ["png", "jpg", "jpeg"]
            .iter()
            .map(|e| base.with_extension(e))
            .find(|p| p.is_file())
            .ok_or_else(|| DatasetError::MissingImage {
                json: ds_path.clone(),
                field: field.clone(),
                image: base.with_extension("png"),
                tried: " (also tried .jpg and .jpeg)".to_string(),
            })?;
        let depth_file = [downscale, 1]
            .iter()
            .map(|s| dir.join(format!("depth/{s}x/{id}.exr")))
            .find(|p| p.is_file());
        cams.push(cam);
        pending.push(PendingFrame {
            image_path,
            field,
            c2w: transform.c2w_to_world(&cam.c2w),
            depth_file,
        });
    }
    let images = decode_all(&pending)?;
    let mut intrinsics = Vec::with_capacity(images.len());
    for ((p, img), cam) in pending.iter().zip(&images).zip(&cams) {
        let k = cam.intrinsics;
        let (ew, eh) = if use_copies {
            (
                k.width as f64 / downscale as f64,
                k.height as f64 / downscale as f64,
            )
        } else {
            (k.width as f64, k.height as f64)
        };
        let off = |a: u32, b: f64| (a as f64 - b).abs() > if use_copies { 1.0 } else { 0.0 };
        if off(img.width, ew) || off(img.height, eh) {
            return Err(DatasetError::ImageSize {
                json: ds_path.clone(),
                field: p.field.clone(),
                image: p.image_path.clone(),
                found: (img.width, img.height),
                expected: (ew.round() as u32, eh.round() as u32),
                reference: format!(
                    "its camera's image_size{}",
                    if use_copies {
                        format!(" / {downscale}")
                    } else {
                        String::new()
                    }
                ),
            });
        }
        intrinsics.push(if use_copies {
            resize_intrinsics(&k, img.width, img.height)
        } else {
            k.downscaled(downscale)
        });
    }
    let images: Vec<Image> = if use_copies {
        images
    } else {
        downscale_each(&ds_path, images, downscale, &mut warnings)?
    };
    let frames: Vec<Frame> = pending
        .into_iter()
        .zip(images)
        .zip(intrinsics)
        .zip(&metas)
        .map(|(((p, image), k), m)| Frame {
            camera: Camera::new(k, p.c2w),
            image,
            file: p.image_path,
            depth_file: p.depth_file,
            bounds: None,
            scale: 1,
            time: m.time,
            warp_id: Some(m.warp_id),
            appearance_id: Some(m.appearance_id),
        })
        .collect();

    let points_path = dir.join("points.npy");
    let background_points = if points_path.is_file() {
        npy::read_points(
            &points_path,
            "Nerfies points.npy (static background points)",
        )?
        .into_iter()
        .map(|p| transform.to_world(p))
        .collect()
    } else {
        Vec::new()
    };

    // The box: the extension keys, else the unit cube with cascades holding
    // every camera's reach.
    let aabb = scene.aabb.unwrap_or(NERFIES_AABB);
    let reach = frames
        .iter()
        .map(|f| f.camera.origin().abs().max_element())
        .fold(0f32, f32::max)
        + scene.far as f32;
    let half = 0.5 * aabb.size().max_element();
    let holding = (1..=8u32)
        .find(|c| half * (1u32 << (c - 1)) as f32 >= reach)
        .unwrap_or(8);
    let kind = scene.kind.unwrap_or(if holding == 1 {
        SceneKind::Object
    } else {
        SceneKind::Unbounded
    });
    let cascades = scene.cascades.unwrap_or(match kind {
        SceneKind::Unbounded => holding.max(MIN_UNBOUNDED_CASCADES),
        _ => holding,
    });
    let width = frames.iter().map(|f| f.image.width).max().unwrap_or(0);
    let height = frames.iter().map(|f| f.image.height).max().unwrap_or(0);
    let by_camera: HashMap<u32, usize> = metas.iter().fold(HashMap::new(), |mut h, m| {
        *h.entry(m.camera_id).or_default() += 1;
        h
    });
    let description = format!(
        "Nerfies {} ({} {split} items from {list_key}, {} camera(s), {}x{}, images from {}{}{}); \
         scene frame: (p - center) * {}, {kind}, {cascades} cascade(s){}",
        dir.display(),
        frames.len(),
        by_camera.len(),
        width,
        height,
        image_dir.display(),
        if !use_copies && downscale > 1 {
            format!(" downscaled {downscale}x at load")
        } else {
            String::new()
        },
        if background_points.is_empty() {
            String::new()
        } else {
            format!(", {} background points", background_points.len())
        },
        scene.scale,
        if rescale {
            format!("; times mapped from [{t_min}, {t_max}] to [0, 1]")
        } else {
            String::new()
        }
    );
    Ok(Dataset {
        format: Format::Nerfies,
        split,
        source: ds_path,
        description,
        frames,
        aabb,
        cascades,
        kind,
        transform,
        points: Vec::new(),
        ndc: None,
        background: [1.0; 3],
        width,
        height,
        downscale,
        warnings,
        background_points,
    })
}
