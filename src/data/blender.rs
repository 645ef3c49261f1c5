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

use std::path::Path;

use glam::Vec3;

use super::{
    check_sizes_and_downscale, decode_all, read_json, resolve_image, Aabb, Camera, Dataset,
    DatasetError, Format, Frame, Intrinsics, Json, PendingFrame, Split,
};

/// The scene box of the NeRF-synthetic scenes: `[-1.5, 1.5]^3`.
pub const BLENDER_AABB: Aabb = Aabb::new(Vec3::splat(-1.5), Vec3::splat(1.5));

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
    let root = read_json(&path, "Blender transforms file")?;
    let j = Json { path: &path };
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
    let aabb = match j.get(&root, "scene_aabb") {
        Some(v) => j.aabb(v, "scene_aabb")?,
        None => BLENDER_AABB,
    };
    let background = match j.get(&root, "background") {
        Some(v) => j.vec3(v, "background")?.to_array(),
        None => [1.0; 3],
    };
    let entries = j.frames(&root, split)?;
    let mut pending = Vec::with_capacity(entries.len());
    for e in entries {
        let (i, f, fp, c2w) = (e.index, e.value, e.file_path, e.c2w);
        let prefix = format!("frames[{i}]");
        let fp_field = format!("{prefix}.file_path");
        let image_path =
            resolve_image(dir, fp, &[".png"]).map_err(|tried| DatasetError::MissingImage {
                json: path.clone(),
                field: fp_field.clone(),
                image: dir.join(fp),
                tried,
            })?;
        let depth_file = match j.get(f, "depth_file_path") {
            Some(v) => Some(dir.join(j.string(v, &format!("{prefix}.depth_file_path"))?)),
            None => None,
        };
        pending.push(PendingFrame {
            image_path,
            field: fp_field,
            c2w,
            depth_file,
        });
    }
    let images = decode_all(&pending)?;
    let (w0, h0) = (images[0].width, images[0].height);
    let mut warnings = Vec::new();
    let images = check_sizes_and_downscale(&path, &pending, images, downscale, &mut warnings)?;
    let intrinsics = Intrinsics::from_fov_x(w0, h0, angle as f32).downscaled(downscale);
    let frames: Vec<Frame> = pending
        .into_iter()
        .zip(images)
        .map(|(p, image)| Frame {
            camera: Camera::new(intrinsics, p.c2w),
            image,
            file: p.image_path,
            depth_file: p.depth_file,
            bounds: None,
        })
        .collect();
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
        cascades: 1,
        kind: super::SceneKind::Object,
        transform: super::SceneTransform::IDENTITY,
        points: Vec::new(),
        ndc: None,
        background,
        width: intrinsics.width,
        height: intrinsics.height,
        downscale,
        warnings,
    })
}
