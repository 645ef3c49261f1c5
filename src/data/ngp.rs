//! The Instant-NGP / nerfstudio format: one `transforms.json`.
//!
//! Keys read (top level, and per frame where a frame overrides the top
//! level: `w`, `h`, `fl_x`, `fl_y`, `cx`, `cy`, `camera_angle_x`,
//! `camera_angle_y`, `x_fov`, `y_fov`, `k1`, `k2`, `p1`, `p2`):
//! - Intrinsics: `w`, `h` (default: the image's size; when given they must
//!   match it); focal length per axis from `x_fov` (degrees), else `fl_x`,
//!   else `camera_angle_x` (radians, `0.5 w / tan(0.5 angle)`); same for y
//!   with `h`; when only one axis is given both use it (instant-ngp's
//!   `read_focal_length`). A frame that gives any focal key replaces the
//!   top-level focal lengths. `cx`, `cy` in pixels (default: the centre).
//!   Distortion `k1 k2 p1 p2` (OpenCV radial-tangential). `k3`/`k4` non-zero,
//!   `is_fisheye: true`, or a nerfstudio `camera_model` other than `OPENCV` /
//!   `PINHOLE` / `SIMPLE_PINHOLE` are refused as unsupported.
//! - `scale` (default [`NGP_DEFAULT_SCALE`] = 0.33) and `offset` (a number
//!   or 3 numbers, default [`NGP_DEFAULT_OFFSET`] = `[0.5, 0.5, 0.5]`); or
//!   instant-ngp's `aabb: [[min], [max]]`, which sets `scale = 1 / longest
//!   side` and `offset = 0.5 - centre * scale`.
//! - `aabb_scale` (default 1, a power of two up to 128, as instant-ngp
//!   requires).
//!
//! Coordinates. instant-ngp's `nerf_matrix_to_ngp` does three things to each
//! NeRF camera-to-world matrix: (1) negates the camera Y and Z columns
//! (OpenGL camera -> OpenCV camera), (2) maps the position `t` to
//! `t * scale + offset`, (3) cycles the world axes (`x, y, z <- y, z, x`).
//! vknerf keeps the OpenGL camera convention of every other dataset and the
//! NeRF world axes, so it does only (2): the rotation part is kept as is and
//! `t' = t * scale + offset`. vknerf's world is thus instant-ngp's with the
//! axis cycle undone (a rotation), and the same scene lands in the same
//! place. The scene box is instant-ngp's unit cube `[0, 1]^3` (centred on
//! the default offset), the occupancy grid's innermost cascade; `aabb_scale
//! = 2^k` adds `k` cascades of twice the side each, as instant-ngp's grid
//! has, so the field spans `[0.5 - aabb_scale / 2, 0.5 + aabb_scale / 2]^3`
//! ([`Dataset::domain`]). `aabb_scale > 1` makes the scene
//! [`SceneKind::Unbounded`] (steps grow with distance there), else it is an
//! object.
//!
//! Frames. As instant-ngp does, frames are sorted by `file_path`. `file_path`
//! is relative to the JSON's folder, tried as given, then with `.png`,
//! `.jpg`, `.jpeg` appended. Frames whose image file does not exist are
//! skipped, with one warning that counts them (the shipped fox scene lists 67
//! frames for 50 images).
//!
//! Splits. The format has none: of the frames with images, in sorted order,
//! every [`NGP_HOLDOUT_EVERY`]-th (index 0, 8, 16, ...) is held out and
//! forms both Val and Test (the same frames); the rest is Train.
//!
//! The images are taken as they are (usually RGB JPEG, no alpha), and the
//! background is white.

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};
use serde_json::Value;

use super::camera::focal_from_fov;
use super::{
    check_sizes_and_downscale, decode_all, read_json, resolve_image, warn, Aabb, Camera, Dataset,
    DatasetError, Distortion, Format, Frame, Intrinsics, Json, PendingFrame, SceneKind, Split,
};

/// instant-ngp's default `scale` (its `NERF_SCALE`).
pub const NGP_DEFAULT_SCALE: f32 = 0.33;
/// instant-ngp's default `offset`.
pub const NGP_DEFAULT_OFFSET: [f32; 3] = [0.5, 0.5, 0.5];
/// Every this-many-th frame (with an image, sorted by `file_path`) is held
/// out as Val/Test.
pub const NGP_HOLDOUT_EVERY: usize = 8;

/// Loads one split of an Instant-NGP dataset; `path` is the folder holding
/// `transforms.json` or the JSON file itself; `downscale` >= 1.
pub fn load_ngp(path: &Path, split: Split, downscale: u32) -> Result<Dataset, DatasetError> {
    let json_path = if path.is_dir() {
        path.join("transforms.json")
    } else {
        path.to_path_buf()
    };
    let base = json_path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let root = read_json(&json_path, "Instant-NGP transforms.json")?;
    let j = Json { path: &json_path };
    if !root.is_object() {
        return Err(j.wrong("(top level)", "an object", &root));
    }

    // World transform and scene box.
    let mut scale = j
        .opt_number(&root, "scale", "")?
        .map(|s| s as f32)
        .unwrap_or(NGP_DEFAULT_SCALE);
    if scale.is_nan() || scale <= 0.0 {
        return Err(j.invalid("scale", "must be positive"));
    }
    let mut offset = match j.get(&root, "offset") {
        None => Vec3::from(NGP_DEFAULT_OFFSET),
        Some(v) if v.is_number() => Vec3::splat(j.number(v, "offset")? as f32),
        Some(v) => j.vec3(v, "offset")?,
    };
    if let Some(v) = j.get(&root, "aabb") {
        let b = j.aabb(v, "aabb")?;
        scale = 1.0 / b.size().max_element();
        offset = Vec3::splat(0.5) - b.center() * scale;
    }
    if !offset.is_finite() {
        return Err(j.invalid("offset", "must be finite"));
    }
    let aabb_scale = j.opt_number(&root, "aabb_scale", "")?.unwrap_or(1.0);
    if !((1.0..=128.0).contains(&aabb_scale)
        && aabb_scale.fract() == 0.0
        && (aabb_scale as u32).is_power_of_two())
    {
        return Err(j.invalid(
            "aabb_scale",
            format!("{aabb_scale} is not a power of two from 1 to 128 (instant-ngp's rule)"),
        ));
    }
    let aabb = Aabb::cube(Vec3::splat(0.5), 1.0);
    let cascades = (aabb_scale as u32).trailing_zeros() + 1;
    let kind = if cascades > 1 {
        SceneKind::Unbounded
    } else {
        SceneKind::Object
    };
    check_lens(&j, &root, "")?;

    // Frames, sorted by file_path, those without an image skipped.
    let entries = j.frames(&root, split)?;
    let n_frames = entries.len();
    let mut listed = Vec::with_capacity(n_frames);
    for e in entries {
        let (i, f, fp, c2w) = (e.index, e.value, e.file_path, e.c2w);
        let prefix = format!("frames[{i}]");
        check_lens(&j, f, &format!("{prefix}."))?;
        listed.push((i, fp, f, c2w));
    }
    listed.sort_by(|a, b| a.1.cmp(b.1));
    let mut kept = Vec::with_capacity(listed.len());
    let mut missing = Vec::new();
    for (i, fp, f, c2w) in listed {
        match resolve_image(&base, fp, &[".png", ".jpg", ".jpeg"]) {
            Ok(p) => kept.push((i, p, f, c2w)),
            Err(_) => missing.push(fp.to_string()),
        }
    }
    let mut warnings = Vec::new();
    if !missing.is_empty() {
        let shown: Vec<&str> = missing.iter().take(5).map(String::as_str).collect();
        warn(
            &mut warnings,
            format!(
                "{}: {} of {} frames have no image file and are skipped ({}{})",
                json_path.display(),
                missing.len(),
                n_frames,
                shown.join(", "),
                if missing.len() > shown.len() {
                    ", ..."
                } else {
                    ""
                }
            ),
        );
    }
    if kept.is_empty() {
        return Err(DatasetError::EmptySplit {
            path: json_path.clone(),
            split,
            reason: format!("none of the {} frames has an image file", n_frames),
        });
    }
    let n_kept = kept.len();
    let selected: Vec<_> = kept
        .into_iter()
        .enumerate()
        .filter(|(k, _)| (k % NGP_HOLDOUT_EVERY == 0) != (split == Split::Train))
        .map(|(_, f)| f)
        .collect();
    if selected.is_empty() {
        return Err(DatasetError::EmptySplit {
            path: json_path.clone(),
            split,
            reason: format!(
                "{n_kept} frames have images; every {NGP_HOLDOUT_EVERY}th (from the first) is held out as val/test, the rest is train"
            ),
        });
    }

    let pending: Vec<PendingFrame> = selected
        .iter()
        .map(|(i, p, _, c2w)| PendingFrame {
            image_path: p.clone(),
            field: format!("frames[{i}].file_path"),
            c2w: *c2w,
            depth_file: None,
        })
        .collect();
    let images = decode_all(&pending)?;

    // Per-frame intrinsics, from the image size where w/h are absent.
    let mut intrinsics = Vec::with_capacity(selected.len());
    for ((i, _, f, _), (pf, img)) in selected.iter().zip(pending.iter().zip(&images)) {
        let k = frame_intrinsics(&j, &root, f, *i, img, pf)?;
        intrinsics.push(k);
    }
    let images = check_sizes_and_downscale(&json_path, &pending, images, downscale, &mut warnings)?;
    let frames: Vec<Frame> = pending
        .into_iter()
        .zip(images)
        .zip(intrinsics)
        .map(|((p, image), k)| {
            let mut c2w = p.c2w;
            let t = c2w.w_axis.truncate() * scale + offset;
            c2w.w_axis = t.extend(1.0);
            Frame {
                camera: Camera::new(k.downscaled(downscale), c2w),
                image,
                file: p.image_path,
                depth_file: None,
                bounds: None,
            }
        })
        .collect();
    let (width, height) = (frames[0].image.width, frames[0].image.height);
    Ok(Dataset {
        format: Format::Ngp,
        split,
        source: json_path,
        frames,
        aabb,
        cascades,
        kind,
        transform: super::SceneTransform::IDENTITY,
        points: Vec::new(),
        ndc: None,
        background: [1.0; 3],
        width,
        height,
        downscale,
        warnings,
    })
}

/// The instant-ngp-space position of a vknerf-space point from an NGP
/// dataset: instant-ngp cycles the axes (`x, y, z <- y, z, x`).
pub fn to_instant_ngp_axes(p: Vec3) -> Vec3 {
    Vec3::new(p.y, p.z, p.x)
}

/// The camera-to-world instant-ngp itself would use for one of our cameras
/// (OpenCV camera axes, cycled world axes); for comparing with its output.
pub fn to_instant_ngp_matrix(c2w: &Mat4) -> Mat4 {
    let mut m = *c2w;
    m.y_axis = -m.y_axis;
    m.z_axis = -m.z_axis;
    let cyc = |v: glam::Vec4| glam::Vec4::new(v.y, v.z, v.x, v.w);
    Mat4::from_cols(cyc(m.x_axis), cyc(m.y_axis), cyc(m.z_axis), cyc(m.w_axis))
}

/// Refuses lens models other than pinhole + OpenCV radial-tangential.
fn check_lens(j: &Json, obj: &Value, prefix: &str) -> Result<(), DatasetError> {
    for key in ["k3", "k4"] {
        if let Some(x) = j.opt_number(obj, key, prefix)? {
            if x != 0.0 {
                return Err(DatasetError::Unsupported {
                    path: j.path.to_path_buf(),
                    field: format!("{prefix}{key}"),
                    message: "only the k1 k2 p1 p2 (OpenCV) distortion model is supported".into(),
                });
            }
        }
    }
    if let Some(v) = j.get(obj, "is_fisheye") {
        if v.as_bool() == Some(true) {
            return Err(DatasetError::Unsupported {
                path: j.path.to_path_buf(),
                field: format!("{prefix}is_fisheye"),
                message: "fisheye cameras are not supported".into(),
            });
        }
    }
    if let Some(v) = j.get(obj, "camera_model") {
        let field = format!("{prefix}camera_model");
        let m = j.string(v, &field)?;
        if !matches!(m, "OPENCV" | "PINHOLE" | "SIMPLE_PINHOLE") {
            return Err(DatasetError::Unsupported {
                path: j.path.to_path_buf(),
                field,
                message: format!(
                    "camera model {m:?} is not supported (OPENCV, PINHOLE or SIMPLE_PINHOLE)"
                ),
            });
        }
    }
    Ok(())
}

/// One intrinsic key: the frame's value, else the top level's, with the
/// field name it came from.
fn lookup(
    j: &Json,
    root: &Value,
    frame: &Value,
    i: usize,
    key: &str,
) -> Result<Option<(f64, String)>, DatasetError> {
    let prefix = format!("frames[{i}].");
    if let Some(x) = j.opt_number(frame, key, &prefix)? {
        return Ok(Some((x, format!("{prefix}{key}"))));
    }
    Ok(j.opt_number(root, key, "")?.map(|x| (x, key.to_string())))
}

fn frame_intrinsics(
    j: &Json,
    root: &Value,
    frame: &Value,
    i: usize,
    img: &super::Image,
    pf: &PendingFrame,
) -> Result<Intrinsics, DatasetError> {
    let mut size = [img.width, img.height];
    for (axis, key) in ["w", "h"].iter().enumerate() {
        if let Some((x, field)) = lookup(j, root, frame, i, key)? {
            if !(x >= 1.0 && x.fract() == 0.0 && x <= u32::MAX as f64) {
                return Err(j.invalid(&field, format!("{x} is not a positive whole pixel count")));
            }
            size[axis] = x as u32;
        }
    }
    if size != [img.width, img.height] {
        return Err(DatasetError::ImageSize {
            json: j.path.to_path_buf(),
            field: pf.field.clone(),
            image: pf.image_path.clone(),
            found: (img.width, img.height),
            expected: (size[0], size[1]),
            reference: "the JSON's `w` x `h`".into(),
        });
    }
    let (w, h) = (size[0], size[1]);
    // Focal lengths: the frame's keys if it has any, else the top level's.
    let focal = |obj: &Value, prefix: &str| -> Result<[Option<f32>; 2], DatasetError> {
        let mut out = [None, None];
        for (axis, (res, a)) in [(w, "x"), (h, "y")].iter().enumerate() {
            let fov_deg = j.opt_number(obj, &format!("{a}_fov"), prefix)?;
            let fl = j.opt_number(obj, &format!("fl_{a}"), prefix)?;
            let angle = j.opt_number(obj, &format!("camera_angle_{a}"), prefix)?;
            out[axis] = if let Some(d) = fov_deg {
                Some(focal_from_fov(*res, d.to_radians() as f32))
            } else if let Some(f) = fl {
                Some(f as f32)
            } else {
                angle.map(|r| focal_from_fov(*res, r as f32))
            };
            if let Some(f) = out[axis] {
                if !(f.is_finite() && f > 0.0) {
                    return Err(j.invalid(
                        &format!("{prefix}fl_{a}"),
                        format!("focal length {f} must be positive"),
                    ));
                }
            }
        }
        Ok(out)
    };
    let prefix = format!("frames[{i}].");
    let mut fl = focal(frame, &prefix)?;
    if fl == [None, None] {
        fl = focal(root, "")?;
    }
    let (fx, fy) = match fl {
        [Some(x), Some(y)] => (x, y),
        [Some(x), None] => (x, x),
        [None, Some(y)] => (y, y),
        [None, None] => {
            return Err(j.missing(
                "fl_x",
                &format!(
                    " (no focal length for frames[{i}]: give fl_x / fl_y, camera_angle_x or x_fov, at the top level or in the frame)"
                ),
            ))
        }
    };
    let cx = lookup(j, root, frame, i, "cx")?.map_or(0.5 * w as f32, |v| v.0 as f32);
    let cy = lookup(j, root, frame, i, "cy")?.map_or(0.5 * h as f32, |v| v.0 as f32);
    let mut d = Distortion::default();
    for (key, slot) in [
        ("k1", &mut d.k1),
        ("k2", &mut d.k2),
        ("p1", &mut d.p1),
        ("p2", &mut d.p2),
    ] {
        if let Some((x, _)) = lookup(j, root, frame, i, key)? {
            *slot = x as f32;
        }
    }
    Ok(Intrinsics {
        width: w,
        height: h,
        fx,
        fy,
        cx,
        cy,
        distortion: (!d.is_zero()).then_some(d),
    })
}
