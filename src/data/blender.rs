//! The NeRF-synthetic ("Blender") format of Mildenhall et al.
//!
//! A folder holds `transforms_train.json`, `transforms_val.json` and
//! `transforms_test.json`, each with
//! - `camera_angle_x`: the horizontal field of view in radians; the focal
//!   length is `0.5 W / tan(0.5 camera_angle_x)` for both axes, and the
//!   principal point is the image centre; no distortion;
//! - `frames`: each with `file_path` (relative to the folder, with or
//!   without extension: it is tried as given, then with `.png` appended) and
//!   `transform_matrix` (4x4 camera-to-world, OpenGL convention, used as is).
//!
//! Only the requested split's JSON is read, so a folder holding only
//! `transforms_test.json` and `test/` loads its Test split.
//!
//! Scene box: the Blender scenes live in [`BLENDER_AABB`] = `[-1.5, 1.5]^3`.
//! Override it with [`Dataset::with_aabb`], or in the JSON with the
//! vknerf extension key `scene_aabb: [[minx, miny, minz], [maxx, maxy, maxz]]`
//! (the generator writes it). The background is white (the standard
//! evaluation protocol); an optional vknerf key `background: [r, g, b]`
//! overrides it. A frame may name a depth map with `depth_file_path`.
//!
//! Scene layout, vknerf's extension keys (the generator writes them for its
//! forward and unbounded layouts; an original Blender file has none, and is
//! an object scene with 1 cascade):
//! - `scene_kind`: `"object"`, `"forward"` or `"unbounded"` ([`SceneKind`];
//!   absent: object);
//! - `cascades`: occupancy-grid cascades, a whole number from 1 to 8 (the
//!   field spans `scene_aabb` scaled by `2^(cascades - 1)`; absent: 1, or
//!   [`MIN_UNBOUNDED_CASCADES`] for an unbounded scene);
//! - `ndc: {near, fx_ndc, fy_ndc}`, all positive, forward scenes only
//!   (absent for a forward scene: near 1 and the focal lengths of
//!   `camera_angle_x`, `fx / (W / 2)` and `fy / (H / 2)`); a forward scene's
//!   `scene_aabb` defaults to the NDC box [`NDC_AABB`];
//! - per frame `bounds: [near, far]`, the view's near and far z-depth (world
//!   units), with `0 < near < far`.
//!
//! Moving scenes (D-NeRF's key, which vknerf's `generate --motion` writes):
//! a frame's optional `time`, a number in `[0, 1]`, is its capture time
//! ([`Frame::time`]); either every frame of a split has one or none does.
//! [`Frame::warp_id`] is then the index of the frame's time among the sorted
//! distinct times of the **train** split (`transforms_train.json` is read
//! for its times when loading val or test), so a view at the same instant as
//! a training frame shares its deformation code. A val/test time that no
//! training time matches within [`TIME_MATCH`] takes the nearest one's id,
//! with a warning; without a train file a split indexes its own times, with
//! a warning.
//!
//! Static background points (a vknerf extension, Nerfies' `points.npy` under
//! another name): `background_points.npy` beside the JSONs, float `[P, 3]`
//! world points on surfaces that never move, loaded into
//! [`Dataset::background_points`] (the Blender world is the dataset's
//! world); a wrong shape or a non-finite value is an error naming the file.

use std::path::Path;

use glam::Vec3;
use serde_json::Value;

use super::normalize::{Ndc, MIN_UNBOUNDED_CASCADES, NDC_AABB};
use super::{
    check_relative, check_sizes_and_downscale, check_unique, decode_all, parse_json, read_json,
    read_text, resolve_image, Aabb, Camera, Dataset, DatasetError, Format, Frame, Intrinsics, Json,
    PendingFrame, SceneKind, Split,
};

/// The scene box of the NeRF-synthetic scenes: `[-1.5, 1.5]^3`.
pub const BLENDER_AABB: Aabb = Aabb::new(Vec3::splat(-1.5), Vec3::splat(1.5));

/// The static background points beside a Blender dataset's JSONs (see the
/// module documentation).
pub const BACKGROUND_POINTS_FILE: &str = "background_points.npy";

/// How close (in normalised time) a val/test frame's `time` must be to a
/// training frame's to share its warp code without a warning.
pub const TIME_MATCH: f32 = 1e-6;

/// Loads one split of a Blender-format folder; `downscale` >= 1.
pub fn load_blender(dir: &Path, split: Split, downscale: u32) -> Result<Dataset, DatasetError> {
    let path = dir.join(format!("transforms_{}.json", split.name()));
    if !path.is_file() {
        let present: Vec<String> = ["train", "val", "test"]
            .iter()
            .map(|s| format!("transforms_{s}.json"))
            .filter(|f| dir.join(f).is_file())
            .collect();
        let what = if !dir.is_dir() {
            format!("the dataset folder {} does not exist", dir.display())
        } else if dir.join("transforms.json").is_file() {
            "this folder holds an Instant-NGP transforms.json; load it with the ngp loader".into()
        } else if present.is_empty() {
            format!(
                "the {split} split of a Blender-format dataset; the folder has no transforms_*.json"
            )
        } else {
            format!(
                "the {split} split of a Blender-format dataset; the folder has only {}",
                present.join(", ")
            )
        };
        return Err(DatasetError::MissingFile { path, what });
    }
    let text = read_text(&path, "Blender transforms file")?;
    let file = parse_blender(&path, &text, split)?;
    let mut warnings = Vec::new();
    let warp_ids = warp_ids(dir, &path, split, &file.times, &mut warnings)?;
    let (angle, kind, ndc, times) = (file.camera_angle_x, file.kind, file.ndc, file.times);
    let (cascades, aabb, background) = (file.cascades, file.aabb, file.background);
    let mut pending = Vec::with_capacity(file.frames.len());
    let mut bounds = Vec::with_capacity(file.frames.len());
    for f in file.frames {
        let fp_field = format!("frames[{}].file_path", f.index);
        let fp = f.file_path.as_str();
        let image_path =
            resolve_image(dir, fp, &[".png"]).map_err(|tried| DatasetError::MissingImage {
                json: path.clone(),
                field: fp_field.clone(),
                image: dir.join(fp),
                tried,
            })?;
        bounds.push(f.bounds);
        pending.push(PendingFrame {
            image_path,
            field: fp_field,
            c2w: f.c2w,
            depth_file: f.depth_file_path.map(|d| dir.join(d)),
        });
    }
    let images = decode_all(&pending)?;
    let (w0, h0) = (images[0].width, images[0].height);
    let images = check_sizes_and_downscale(&path, &pending, images, downscale, &mut warnings)?;
    let full = Intrinsics::from_fov_x(w0, h0, angle as f32);
    let intrinsics = full.downscaled(downscale);
    let ndc = ndc.or_else(|| {
        (kind == SceneKind::Forward).then(|| Ndc {
            near: 1.0,
            fx_ndc: full.fx / (0.5 * w0 as f32),
            fy_ndc: full.fy / (0.5 * h0 as f32),
        })
    });
    let frames: Vec<Frame> = pending
        .into_iter()
        .zip(images)
        .zip(bounds)
        .zip(times.iter().zip(&warp_ids))
        .map(|(((p, image), bounds), (&time, &warp_id))| Frame {
            camera: Camera::new(intrinsics, p.c2w),
            image,
            file: p.image_path,
            depth_file: p.depth_file,
            bounds,
            scale: 1,
            time,
            warp_id,
            appearance_id: None,
        })
        .collect();
    let points_path = dir.join(BACKGROUND_POINTS_FILE);
    let background_points = if points_path.is_file() {
        super::npy::read_points(&points_path, "vknerf background_points.npy")?
    } else {
        Vec::new()
    };
    let description = format!(
        "Blender {} ({} frames, {}x{}{})",
        path.display(),
        frames.len(),
        intrinsics.width,
        intrinsics.height,
        if downscale > 1 {
            format!(", downscaled {downscale}x at load")
        } else {
            String::new()
        }
    );
    Ok(Dataset {
        format: Format::Blender,
        split,
        source: path,
        description,
        frames,
        aabb,
        cascades,
        kind,
        transform: super::SceneTransform::IDENTITY,
        points: Vec::new(),
        ndc,
        background,
        width: intrinsics.width,
        height: intrinsics.height,
        downscale,
        warnings,
        background_points,
    })
}

/// What a Blender transforms file says, read and checked before any image
/// is opened (see [`parse_blender`]).
#[derive(Debug, Clone)]
pub struct BlenderFile {
    /// `camera_angle_x`, radians, in `(0, pi)`.
    pub camera_angle_x: f64,
    /// `scene_kind` (object when absent).
    pub kind: SceneKind,
    /// `cascades`, 1 to 8.
    pub cascades: u32,
    /// `ndc`, forward scenes only.
    pub ndc: Option<Ndc>,
    /// `scene_aabb`, or the default box of the kind.
    pub aabb: Aabb,
    /// `background` (white when absent).
    pub background: [f32; 3],
    /// The `frames`, in file order.
    pub frames: Vec<BlenderFrame>,
    /// Each frame's `time` (all `None` for a static scene).
    pub times: Vec<Option<f32>>,
}

/// One entry of a Blender file's `frames`, checked.
#[derive(Debug, Clone)]
pub struct BlenderFrame {
    /// Its index in `frames`.
    pub index: usize,
    /// `file_path`, relative to the folder and inside it (see
    /// [`super::check_relative`]).
    pub file_path: String,
    /// `transform_matrix`, camera-to-world.
    pub c2w: glam::Mat4,
    /// `depth_file_path`, relative to the folder and inside it, when present.
    pub depth_file_path: Option<String>,
    /// `bounds: [near, far]`, when present.
    pub bounds: Option<[f32; 2]>,
}

/// Parses and checks the text of a Blender transforms file (`path` names
/// it in errors; nothing is read from disk): every field the loader uses
/// and the paths it names (relative, inside the folder, no image twice),
/// but not the images.
pub fn parse_blender(path: &Path, text: &str, split: Split) -> Result<BlenderFile, DatasetError> {
    let root = parse_json(path, text)?;
    let j = Json { path };
    if !root.is_object() {
        return Err(j.wrong("(top level)", "an object", &root));
    }
    let angle = match j.get(&root, "camera_angle_x") {
        None => {
            return Err(j.missing(
                "camera_angle_x",
                " (the horizontal field of view in radians)",
            ))
        }
        Some(v) => j.number(v, "camera_angle_x")?,
    };
    if !(angle.is_finite() && angle > 0.0 && angle < std::f64::consts::PI) {
        return Err(j.invalid(
            "camera_angle_x",
            format!("{angle} is not a field of view in (0, pi) radians"),
        ));
    }
    let kind = match j.get(&root, "scene_kind") {
        Some(v) => j
            .string(v, "scene_kind")?
            .parse::<SceneKind>()
            .map_err(|e| j.invalid("scene_kind", e))?,
        None => SceneKind::Object,
    };
    let cascades = match j.get(&root, "cascades") {
        Some(v) => {
            let c = j.number(v, "cascades")?;
            if !((1.0..=8.0).contains(&c) && c.fract() == 0.0) {
                return Err(j.invalid(
                    "cascades",
                    format!(
                        "{c} is not a whole number from 1 to 8 (the field spans scene_aabb \
                         scaled by 2^(cascades - 1))"
                    ),
                ));
            }
            c as u32
        }
        None if kind == SceneKind::Unbounded => MIN_UNBOUNDED_CASCADES,
        None => 1,
    };
    let ndc = match j.get(&root, "ndc") {
        Some(v) => Some(read_ndc(&j, v, kind)?),
        None => None,
    };
    let aabb = match j.get(&root, "scene_aabb") {
        Some(v) => j.aabb(v, "scene_aabb")?,
        None if kind == SceneKind::Forward => NDC_AABB,
        None => BLENDER_AABB,
    };
    let background = match j.get(&root, "background") {
        Some(v) => j.vec3(v, "background")?.to_array(),
        None => [1.0; 3],
    };
    let entries = j.frames(&root, split)?;
    let times = read_times(&j, entries.iter().map(|e| (e.index, e.value)))?;
    let mut seen = std::collections::HashMap::new();
    let mut frames = Vec::with_capacity(entries.len());
    for e in entries {
        let (i, f) = (e.index, e.value);
        let prefix = format!("frames[{i}]");
        let fp_field = format!("{prefix}.file_path");
        check_relative(path, &fp_field, e.file_path)?;
        check_unique(path, &mut seen, &fp_field, e.file_path)?;
        let depth_file_path = match j.get(f, "depth_file_path") {
            Some(v) => {
                let field = format!("{prefix}.depth_file_path");
                let d = j.string(v, &field)?;
                check_relative(path, &field, d)?;
                Some(d.to_string())
            }
            None => None,
        };
        let bounds = match j.get(f, "bounds") {
            Some(v) => Some(read_bounds(&j, v, &format!("{prefix}.bounds"))?),
            None => None,
        };
        frames.push(BlenderFrame {
            index: i,
            file_path: e.file_path.to_string(),
            c2w: e.c2w,
            depth_file_path,
            bounds,
        });
    }
    Ok(BlenderFile {
        camera_angle_x: angle,
        kind,
        cascades,
        ndc,
        aabb,
        background,
        frames,
        times,
    })
}

/// The `time` of each frame (`(index, object)` of the `frames` array): all
/// `None` when no frame has one; a number in `[0, 1]` each when any has one.
fn read_times<'v>(
    j: &Json<'_>,
    frames: impl Iterator<Item = (usize, &'v Value)>,
) -> Result<Vec<Option<f32>>, DatasetError> {
    let mut times = Vec::new();
    let mut first_with: Option<usize> = None;
    let mut first_without: Option<usize> = None;
    for (i, f) in frames {
        let field = format!("frames[{i}].time");
        match j.get(f, "time") {
            None => {
                first_without.get_or_insert(i);
                times.push(None);
            }
            Some(v) => {
                first_with.get_or_insert(i);
                let t = j.number(v, &field)?;
                if !(0.0..=1.0).contains(&t) {
                    return Err(j.invalid(
                        &field,
                        format!("{t} is not a capture time normalised to [0, 1]"),
                    ));
                }
                times.push(Some(t as f32));
            }
        }
        if let (Some(with), Some(without)) = (first_with, first_without) {
            return Err(j.missing(
                &format!("frames[{without}].time"),
                &format!(" (frames[{with}] has a time: in a moving scene every frame needs one)"),
            ));
        }
    }
    Ok(times)
}

/// The sorted distinct values of `times` (those present).
fn distinct_times(times: &[Option<f32>]) -> Vec<f32> {
    let mut d: Vec<f32> = times.iter().flatten().copied().collect();
    d.sort_by(f32::total_cmp);
    d.dedup();
    d
}

/// Each frame's warp id: the index of its time among the train split's
/// sorted distinct times (see the module documentation); all `None` for a
/// static split.
fn warp_ids(
    dir: &Path,
    path: &Path,
    split: Split,
    times: &[Option<f32>],
    warnings: &mut Vec<String>,
) -> Result<Vec<Option<u32>>, DatasetError> {
    if times.iter().all(Option::is_none) {
        return Ok(vec![None; times.len()]);
    }
    let codes = if split == Split::Train {
        distinct_times(times)
    } else {
        let train = dir.join("transforms_train.json");
        if train.is_file() {
            let root = read_json(&train, "Blender transforms file (train split)")?;
            let tj = Json { path: &train };
            let frames = tj
                .get(&root, "frames")
                .ok_or_else(|| tj.missing("frames", ""))?;
            let frames = tj.array(frames, "frames")?;
            let train_times = read_times(&tj, frames.iter().enumerate())?;
            if train_times.iter().all(Option::is_none) {
                return Err(tj.missing(
                    "frames[0].time",
                    &format!(
                        " ({} has times, so the train split needs them to number the warp codes)",
                        path.display()
                    ),
                ));
            }
            distinct_times(&train_times)
        } else {
            super::warn(
                warnings,
                format!(
                    "{}: no transforms_train.json beside it: warp ids index this split's own \
                     distinct times, not the training codes",
                    path.display()
                ),
            );
            distinct_times(times)
        }
    };
    let mut unmatched = Vec::new();
    let ids = times
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let t = t.expect("read_times: all or none");
            let (k, gap) = codes
                .iter()
                .enumerate()
                .map(|(k, &c)| (k, (c - t).abs()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .expect("a moving split has at least one time");
            if gap > TIME_MATCH {
                unmatched.push(format!("frames[{i}] (time {t}, nearest {})", codes[k]));
            }
            Some(k as u32)
        })
        .collect();
    if !unmatched.is_empty() {
        super::warn(
            warnings,
            format!(
                "{}: {} frame(s) match no training time within {TIME_MATCH}; each takes the \
                 nearest training time's warp code: {}",
                path.display(),
                unmatched.len(),
                unmatched.join(", ")
            ),
        );
    }
    Ok(ids)
}

/// The `ndc` object: `near`, `fx_ndc`, `fy_ndc`, each finite and positive,
/// in a forward scene.
fn read_ndc(j: &Json<'_>, v: &Value, kind: SceneKind) -> Result<Ndc, DatasetError> {
    if kind != SceneKind::Forward {
        return Err(j.invalid(
            "ndc",
            format!(
                "only forward-facing scenes (scene_kind \"forward\") use NDC; this file's \
                 scene_kind is {kind}"
            ),
        ));
    }
    if !v.is_object() {
        return Err(j.wrong("ndc", "an object {near, fx_ndc, fy_ndc}", v));
    }
    let mut x = [0f32; 3];
    for (slot, key) in x.iter_mut().zip(["near", "fx_ndc", "fy_ndc"]) {
        let field = format!("ndc.{key}");
        let value = j
            .opt_number(v, key, "ndc.")?
            .ok_or_else(|| j.missing(&field, " (ndc needs near, fx_ndc and fy_ndc)"))?;
        *slot = value as f32;
        if !(*slot > 0.0 && slot.is_finite()) {
            return Err(j.invalid(&field, format!("{value} must be positive")));
        }
    }
    Ok(Ndc {
        near: x[0],
        fx_ndc: x[1],
        fy_ndc: x[2],
    })
}

/// A frame's `bounds: [near, far]`, finite with `0 < near < far`.
fn read_bounds(j: &Json<'_>, v: &Value, field: &str) -> Result<[f32; 2], DatasetError> {
    let a = j.array(v, field)?;
    if a.len() != 2 {
        return Err(j.wrong(field, "[near, far] (an array of 2 numbers)", v));
    }
    let near = j.number(&a[0], &format!("{field}[0]"))?;
    let far = j.number(&a[1], &format!("{field}[1]"))?;
    let b = [near as f32, far as f32];
    if !(b[1].is_finite() && 0.0 < b[0] && b[0] < b[1]) {
        return Err(j.invalid(
            field,
            format!("[{near}, {far}] must be depths with 0 < near < far"),
        ));
    }
    Ok(b)
}
