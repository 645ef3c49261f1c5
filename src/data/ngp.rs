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
//! - vknerf's extension keys, all optional (`vknerf import` writes them, so
//!   an imported COLMAP or LLFF capture loads back as it was normalised):
//!   `scene_aabb: [[min], [max]]` (the scene box, instead of the
//!   `aabb_scale` cube), `cascades` (1 to 8), `scene_kind` (`"object"`,
//!   `"forward"`, `"unbounded"`), `ndc: {near, fx_ndc, fy_ndc}`,
//!   `capture_transform: {rotation: 3 rows of 3, translation: [3], scale}`
//!   (capture -> world, as [`SceneTransform`]), and per frame
//!   `bounds: [near, far]` (world units along the camera's -Z).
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
//! Frames. Each keeps its own size (per-frame `w`, `h`, or its image's), so
//! images of different sizes are fine; `Dataset::width`/`height` are the
//! largest. As instant-ngp does, frames are sorted by `file_path`. `file_path`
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
    check_path, check_unique, decode_all, downscale_each, holdout, parse_json, read_text,
    resolve_image, warn, Aabb, Camera, Dataset, DatasetError, Distortion, Format, Frame,
    Intrinsics, Json, Ndc, PendingFrame, SceneKind, SceneTransform, Split,
};
use crate::io::write_atomic;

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
    let text = read_text(&json_path, "Instant-NGP transforms.json")?;
    let file = parse_ngp(&json_path, &text, split)?;
    let j = Json { path: &json_path };
    let (root, scale, offset, aabb, cascades, ext) = (
        &file.root,
        file.scale,
        file.offset,
        file.aabb,
        file.cascades,
        file.ext,
    );
    let n_frames = file.n_frames;
    let listed: Vec<(usize, &str, &Value, Mat4)> = file
        .frames
        .iter()
        .map(|&(i, c2w)| {
            let f = &root["frames"][i];
            (i, f["file_path"].as_str().unwrap_or_default(), f, c2w)
        })
        .collect();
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
    let picked = holdout(
        n_kept,
        split,
        &json_path,
        &format!("{n_kept} frames have images"),
    )?;
    let selected: Vec<_> = kept
        .into_iter()
        .enumerate()
        .filter(|(k, _)| picked.contains(k))
        .map(|(_, f)| f)
        .collect();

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
        let found = [img.width, img.height];
        let declared = declared_size(&j, root, f, *i)?;
        let size = [0, 1].map(|a| declared[a].unwrap_or(found[a]));
        if size != found {
            return Err(DatasetError::ImageSize {
                json: j.path.to_path_buf(),
                field: pf.field.clone(),
                image: pf.image_path.clone(),
                found: (img.width, img.height),
                expected: (size[0], size[1]),
                reference: "the JSON's `w` x `h`".into(),
            });
        }
        let k = frame_intrinsics(&j, root, f, *i, found)?;
        intrinsics.push(k);
    }
    let mut bounds = Vec::with_capacity(selected.len());
    for (i, _, f, _) in &selected {
        bounds.push(match j.get(f, "bounds") {
            None => None,
            Some(v) => Some(near_far(&j, v, &format!("frames[{i}].bounds"))?),
        });
    }
    let images = downscale_each(&json_path, images, downscale, &mut warnings)?;
    let frames: Vec<Frame> = pending
        .into_iter()
        .zip(images)
        .zip(intrinsics.into_iter().zip(bounds))
        .map(|((p, image), (k, bounds))| {
            let mut c2w = p.c2w;
            let t = c2w.w_axis.truncate() * scale + offset;
            c2w.w_axis = t.extend(1.0);
            Frame {
                camera: Camera::new(k.downscaled(downscale), c2w),
                image,
                file: p.image_path,
                depth_file: None,
                bounds,
                scale: 1,
                time: None,
                warp_id: None,
                appearance_id: None,
            }
        })
        .collect();
    let width = frames.iter().map(|f| f.image.width).max().unwrap_or(0);
    let height = frames.iter().map(|f| f.image.height).max().unwrap_or(0);
    let kind = ext.kind.unwrap_or(if cascades > 1 {
        SceneKind::Unbounded
    } else {
        SceneKind::Object
    });
    let description = format!(
        "Instant-NGP {} ({} frames, up to {width}x{height}{}; {kind}{})",
        json_path.display(),
        frames.len(),
        if downscale > 1 {
            format!(", downscaled {downscale}x at load")
        } else {
            String::new()
        },
        if ext.transform.is_some() {
            ", with vknerf's imported normalisation"
        } else {
            ""
        }
    );
    Ok(Dataset {
        format: Format::Ngp,
        split,
        source: json_path,
        description,
        frames,
        aabb,
        cascades,
        kind,
        transform: ext.transform.unwrap_or(SceneTransform::IDENTITY),
        points: Vec::new(),
        ndc: ext.ndc,
        background: [1.0; 3],
        width,
        height,
        downscale,
        warnings,
        background_points: Vec::new(),
    })
}

/// vknerf's extension key of a transforms.json that lets its frames'
/// `file_path`s climb out of its folder with `..` (absolute paths stay
/// refused): `"allow_paths_outside": true`, which `vknerf import` writes
/// when its JSON points at the source's images elsewhere.
pub const ALLOW_PATHS_OUTSIDE: &str = "allow_paths_outside";

/// What an Instant-NGP transforms file says, read and checked before any
/// image is opened (see [`parse_ngp`]).
pub(crate) struct NgpFile {
    /// The parsed JSON (the loader reads each frame's intrinsics from it).
    root: Value,
    scale: f32,
    offset: Vec3,
    aabb: Aabb,
    cascades: u32,
    ext: Extensions,
    n_frames: usize,
    /// `(index in frames, camera-to-world)`, sorted by `file_path`.
    frames: Vec<(usize, Mat4)>,
}

/// Parses and checks the text of an Instant-NGP / nerfstudio transforms
/// file (`path` names it in errors; nothing is read from disk): the world
/// transform, the scene box, every frame's camera, lens and intrinsics keys
/// (with the size the JSON declares), its `file_path` (relative, inside the
/// folder, no image twice), but not the images.
pub(crate) fn parse_ngp(path: &Path, text: &str, split: Split) -> Result<NgpFile, DatasetError> {
    let root = parse_json(path, text)?;
    let j = Json { path };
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
    // instant-ngp's unit cube, with aabb_scale's cascades; vknerf's
    // extension keys (written by `vknerf import`) override both.
    let ext = extensions(&j, &root)?;
    let aabb = ext.aabb.unwrap_or(Aabb::cube(Vec3::splat(0.5), 1.0));
    let cascades = ext
        .cascades
        .unwrap_or((aabb_scale as u32).trailing_zeros() + 1);
    check_lens(&j, &root, "")?;

    // Frames, sorted by file_path, those without an image skipped.
    let entries = j.frames(&root, split)?;
    let n_frames = entries.len();
    let outside = match j.get(&root, ALLOW_PATHS_OUTSIDE) {
        None => false,
        Some(v) => v
            .as_bool()
            .ok_or_else(|| j.wrong(ALLOW_PATHS_OUTSIDE, "true or false", v))?,
    };
    let mut listed = Vec::with_capacity(n_frames);
    let mut seen = std::collections::HashMap::new();
    for e in entries {
        let (i, f, fp, c2w) = (e.index, e.value, e.file_path, e.c2w);
        let prefix = format!("frames[{i}]");
        check_lens(&j, f, &format!("{prefix}."))?;
        let fp_field = format!("{prefix}.file_path");
        check_path(path, &fp_field, fp, outside)?;
        check_unique(path, &mut seen, &fp_field, fp)?;
        // The intrinsics once with the size the JSON declares (or 1),
        // to refuse bad keys before any image is read; the loader derives
        // them again with the image's size.
        let declared = declared_size(&j, &root, f, i)?.map(|s| s.unwrap_or(1));
        frame_intrinsics(&j, &root, f, i, declared)?;
        if let Some(v) = j.get(f, "bounds") {
            near_far(&j, v, &format!("{prefix}.bounds"))?;
        }
        listed.push((i, fp, f, c2w));
    }
    listed.sort_by(|a, b| a.1.cmp(b.1));
    let frames = listed.iter().map(|&(i, _, _, c2w)| (i, c2w)).collect();
    Ok(NgpFile {
        root,
        scale,
        offset,
        aabb,
        cascades,
        ext,
        n_frames,
        frames,
    })
}

/// vknerf's optional extension keys of a transforms.json.
#[derive(Default)]
struct Extensions {
    aabb: Option<Aabb>,
    cascades: Option<u32>,
    kind: Option<SceneKind>,
    ndc: Option<Ndc>,
    transform: Option<SceneTransform>,
}

fn extensions(j: &Json, root: &Value) -> Result<Extensions, DatasetError> {
    let mut e = Extensions::default();
    if let Some(v) = j.get(root, "scene_aabb") {
        e.aabb = Some(j.aabb(v, "scene_aabb")?);
    }
    if let Some(c) = j.opt_number(root, "cascades", "")? {
        if !((1.0..=8.0).contains(&c) && c.fract() == 0.0) {
            return Err(j.invalid("cascades", format!("{c} is not a whole number from 1 to 8")));
        }
        e.cascades = Some(c as u32);
    }
    if let Some(v) = j.get(root, "scene_kind") {
        let s = j.string(v, "scene_kind")?;
        e.kind = Some(s.parse().map_err(|m: String| j.invalid("scene_kind", m))?);
    }
    if let Some(v) = j.get(root, "ndc") {
        let mut x = [0f32; 3];
        for (slot, key) in x.iter_mut().zip(["near", "fx_ndc", "fy_ndc"]) {
            let field = format!("ndc.{key}");
            let n = j
                .opt_number(v, key, "ndc.")?
                .ok_or_else(|| j.missing(&field, ""))?;
            if n <= 0.0 {
                return Err(j.invalid(&field, format!("{n} must be positive")));
            }
            *slot = n as f32;
        }
        e.ndc = Some(Ndc {
            near: x[0],
            fx_ndc: x[1],
            fy_ndc: x[2],
        });
    }
    if let Some(v) = j.get(root, "capture_transform") {
        let f = "capture_transform";
        let rows_v = j
            .get(v, "rotation")
            .ok_or_else(|| j.missing(&format!("{f}.rotation"), ""))?;
        let rows = j.array(rows_v, &format!("{f}.rotation"))?;
        if rows.len() != 3 {
            return Err(j.wrong(&format!("{f}.rotation"), "3 rows of 3 numbers", rows_v));
        }
        let mut rotation = [[0f32; 3]; 3];
        for (r, row) in rows.iter().enumerate() {
            rotation[r] = j.vec3(row, &format!("{f}.rotation[{r}]"))?.to_array();
        }
        let t_v = j
            .get(v, "translation")
            .ok_or_else(|| j.missing(&format!("{f}.translation"), ""))?;
        let translation = j.vec3(t_v, &format!("{f}.translation"))?.to_array();
        let scale = j
            .opt_number(v, "scale", &format!("{f}."))?
            .ok_or_else(|| j.missing(&format!("{f}.scale"), ""))?;
        if scale <= 0.0 {
            return Err(j.invalid(&format!("{f}.scale"), format!("{scale} must be positive")));
        }
        let t = SceneTransform {
            rotation,
            translation,
            scale: scale as f32,
        };
        let m = t.rotation_matrix().as_dmat3();
        let err = (m * m.transpose() - glam::DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .fold(0f64, |a, x| a.max(x.abs()));
        if !(err < 1e-4 && m.determinant() > 0.0) {
            return Err(j.invalid(
                &format!("{f}.rotation"),
                "is not a rotation (orthonormal rows, determinant +1)",
            ));
        }
        e.transform = Some(t);
    }
    Ok(e)
}

/// A `[near, far]` pair: finite, `0 <= near < far`.
fn near_far(j: &Json, v: &Value, field: &str) -> Result<[f32; 2], DatasetError> {
    let a = j.array(v, field)?;
    if a.len() != 2 {
        return Err(j.wrong(field, "[near, far]", v));
    }
    let near = j.number(&a[0], &format!("{field}[0]"))?;
    let far = j.number(&a[1], &format!("{field}[1]"))?;
    if !(near.is_finite() && far.is_finite() && near >= 0.0 && near < far) {
        return Err(j.invalid(field, format!("[{near}, {far}] needs 0 <= near < far")));
    }
    Ok([near as f32, far as f32])
}

/// Writes `d` (every frame, cameras as they are in `d`'s world) as a
/// nerfstudio-style `transforms.json` at `path` that [`load_ngp`] reads back
/// to the same cameras: per-frame `fl_x fl_y cx cy w h k1 k2 p1 p2`,
/// `file_path` relative to the JSON's folder, `"scale": 1.0` and
/// `"offset": [0, 0, 0]` (the coordinates are kept), `camera_model:
/// "OPENCV"`, `aabb_scale` (`2^(cascades - 1)`), and vknerf's extension keys
/// (see the module documentation). Written atomically.
pub fn write_ngp(path: &Path, d: &Dataset) -> crate::Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|source| crate::Error::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut frames = Vec::with_capacity(d.frames.len());
    for f in &d.frames {
        let k = f.camera.intrinsics;
        let dist = k.distortion.unwrap_or_default();
        let rows: Vec<Vec<f64>> = f
            .camera
            .transform_rows()
            .iter()
            .map(|r| r.iter().map(|&x| x as f64).collect())
            .collect();
        let mut v = serde_json::json!({
            "file_path": relative_path(dir, &f.file)?,
            "transform_matrix": rows,
            "fl_x": k.fx as f64, "fl_y": k.fy as f64,
            "cx": k.cx as f64, "cy": k.cy as f64,
            "w": k.width, "h": k.height,
            "k1": dist.k1 as f64, "k2": dist.k2 as f64,
            "p1": dist.p1 as f64, "p2": dist.p2 as f64,
        });
        if let Some(b) = f.bounds {
            v["bounds"] = serde_json::json!([b[0] as f64, b[1] as f64]);
        }
        frames.push(v);
    }
    let t = &d.transform;
    let corner = |p: Vec3| p.to_array().map(f64::from);
    let mut doc = serde_json::json!({
        "camera_model": "OPENCV",
        "scale": 1.0,
        "offset": [0.0, 0.0, 0.0],
        "aabb_scale": 1u32 << (d.cascades.clamp(1, 8) - 1),
        "scene_aabb": [corner(d.aabb.min), corner(d.aabb.max)],
        "cascades": d.cascades,
        "scene_kind": d.kind.name(),
        "capture_transform": {
            "rotation": t.rotation.map(|r| r.map(f64::from)),
            "translation": t.translation.map(f64::from),
            "scale": t.scale as f64,
        },
        "imported_from": {
            "format": d.format.name(),
            "source": d.source.display().to_string(),
            "description": d.description,
        },
        "frames": frames,
    });
    let outside = doc["frames"].as_array().is_some_and(|f| {
        f.iter()
            .any(|f| f["file_path"].as_str().is_some_and(|p| p.starts_with("..")))
    });
    if outside {
        // The images stay where they were: say so, or the loader refuses
        // paths that leave the folder (`super::check_relative`).
        doc[ALLOW_PATHS_OUTSIDE] = serde_json::json!(true);
    }
    if let Some(n) = d.ndc {
        doc["ndc"] = serde_json::json!({
            "near": n.near as f64, "fx_ndc": n.fx_ndc as f64, "fy_ndc": n.fy_ndc as f64,
        });
    }
    let text = serde_json::to_string_pretty(&doc).expect("JSON of plain values");
    write_atomic(path, text.as_bytes())
}

/// `file` relative to the folder `dir` (both made absolute first), with `/`
/// separators.
fn relative_path(dir: &Path, file: &Path) -> crate::Result<String> {
    let abs = |p: &Path| {
        std::fs::canonicalize(p).map_err(|source| crate::Error::Io {
            path: p.to_path_buf(),
            source,
        })
    };
    let (from, to) = (abs(dir)?, abs(file)?);
    let a: Vec<_> = from.components().collect();
    let b: Vec<_> = to.components().collect();
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut parts: Vec<String> = vec!["..".to_string(); a.len() - common];
    parts.extend(
        b[common..]
            .iter()
            .map(|c| c.as_os_str().to_string_lossy().into_owned()),
    );
    Ok(parts.join("/"))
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

/// The `w` and `h` the JSON gives frame `i` (the frame's, else the top
/// level's), each when given; each a positive whole number.
fn declared_size(
    j: &Json,
    root: &Value,
    frame: &Value,
    i: usize,
) -> Result<[Option<u32>; 2], DatasetError> {
    let mut size = [None, None];
    for (axis, key) in ["w", "h"].iter().enumerate() {
        if let Some((x, field)) = lookup(j, root, frame, i, key)? {
            if !(x >= 1.0 && x.fract() == 0.0 && x <= u32::MAX as f64) {
                return Err(j.invalid(&field, format!("{x} is not a positive whole pixel count")));
            }
            size[axis] = Some(x as u32);
        }
    }
    Ok(size)
}

/// Frame `i`'s intrinsics for an image of `size` (checked against the
/// `w` / `h` keys by the caller).
fn frame_intrinsics(
    j: &Json,
    root: &Value,
    frame: &Value,
    i: usize,
    size: [u32; 2],
) -> Result<Intrinsics, DatasetError> {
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
