//! LLFF's forward-facing captures: `poses_bounds.npy` beside `images/` (and
//! its downscaled copies `images_2/`, `images_4/`, `images_8/`).
//!
//! `poses_bounds.npy` is an `N x 17` float64 array, one row per image in the
//! order of the image files sorted by name. A row is a 3x5 matrix in
//! row-major order, `[R | t | hwf]`, then the view's near and far depth
//! bounds. `R`'s columns are the camera's axes in the capture's world as
//! `[down, right, backwards]`, `t` the camera centre, and `hwf` the full
//! resolution's height, width and focal length (pixels). vknerf's camera axes
//! are `[right, up, backwards]`, so its camera-to-world takes the columns
//! `[R1, -R0, R2, t]`, as NeRF's `load_llff` does. The principal point is the
//! image centre; no distortion.
//!
//! Images: the `.png`, `.jpg`, `.jpeg` files (any case) of `images/`, or of
//! `images_N/` for `downscale = N > 1` when that folder exists. Their count
//! must equal the row count. Each frame's `h`, `w` and focal length are
//! scaled to its image's actual size (per axis, so a folder of copies that
//! rounded their size stays exact); an image whose aspect ratio contradicts
//! its row's `h x w` (by more than a pixel) is an error. Without `images_N/`
//! the full images are area-downscaled at load, as by the other loaders.
//!
//! Splits as for COLMAP: every
//! [`NGP_HOLDOUT_EVERY`](super::NGP_HOLDOUT_EVERY)-th image (0, 8, 16, ...
//! by name) is held out as Val and Test, the rest is Train. The capture is
//! normalised by [`normalize::fit`] over every row, the bounds included
//! (forward-facing captures are scaled so the nearest bound becomes 1 /
//! 0.75); each frame keeps its bounds, multiplied by the transform's scale,
//! as `Frame::bounds`. The background is white.
//!
//! [`write_poses_bounds`] writes the same layout (the generator's LLFF
//! output).

use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3, Mat4, Vec4};

use super::colmap::image_folder;
use super::normalize::{self, CaptureGeometry};
use super::npy;
use super::{
    capture_dataset, decode_all, downscale_each, holdout, resize_intrinsics, Camera, Capture,
    Dataset, DatasetError, Format, Frame, Intrinsics, LoadOptions, PendingFrame, Split,
};
use crate::io::write_atomic;

/// One row of `poses_bounds.npy`, in vknerf's camera convention.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LlffView {
    /// Camera-to-world (looks down -Z, +Y up), capture coordinates.
    pub c2w: Mat4,
    /// Full-resolution image height, pixels (`hwf[0]`).
    pub height: f64,
    /// Full-resolution image width, pixels (`hwf[1]`).
    pub width: f64,
    /// Focal length at full resolution, pixels (`hwf[2]`).
    pub focal: f64,
    /// Near and far scene depth along the viewing axis, capture units.
    pub bounds: [f64; 2],
}

impl LlffView {
    /// Its full-resolution intrinsics: focal `f` on both axes, centred.
    pub fn intrinsics(&self) -> Intrinsics {
        let (w, h) = (self.width.round() as u32, self.height.round() as u32);
        Intrinsics {
            width: w,
            height: h,
            fx: self.focal as f32,
            fy: self.focal as f32,
            cx: 0.5 * self.width as f32,
            cy: 0.5 * self.height as f32,
            distortion: None,
        }
    }
}

/// Reads `poses_bounds.npy` (see the module documentation), checking shape,
/// finiteness, rotations, `hwf` and bounds.
pub fn read_poses_bounds(path: &Path) -> Result<Vec<LlffView>, DatasetError> {
    let bytes = super::read_bytes(path, "LLFF poses_bounds.npy")?;
    parse_poses_bounds(path, &bytes)
}

/// Parses and checks the bytes of a `poses_bounds.npy` (`path` names it in
/// errors; nothing is read from disk).
pub fn parse_poses_bounds(path: &Path, bytes: &[u8]) -> Result<Vec<LlffView>, DatasetError> {
    let a = npy::parse(path, bytes)?;
    if a.cols != 17 || a.rows == 0 {
        return Err(DatasetError::InvalidValue {
            path: path.to_path_buf(),
            field: "shape".into(),
            message: format!(
                "({}, {}) should be (number of images, 17): per image a 3x5 pose [R | t | hwf] \
                 in row-major order, then near and far",
                a.rows, a.cols
            ),
        });
    }
    let mut out = Vec::with_capacity(a.rows);
    for i in 0..a.rows {
        let row = &a.data[17 * i..17 * (i + 1)];
        let field = format!("row {i}");
        let invalid = |message: String| DatasetError::InvalidValue {
            path: path.to_path_buf(),
            field: field.clone(),
            message,
        };
        if let Some(k) = row.iter().position(|x| !x.is_finite()) {
            return Err(DatasetError::NonFinite {
                path: path.to_path_buf(),
                field: format!("{field} (3x5 pose, then near, far)"),
                row: k / 5,
                column: k % 5,
                value: row[k].to_string(),
            });
        }
        let m = |r: usize, c: usize| row[5 * r + c];
        let col = |c: usize| DVec3::new(m(0, c), m(1, c), m(2, c));
        // [down, right, backwards] -> [right, up, backwards].
        let axes = DMat3::from_cols(col(1), -col(0), col(2));
        let ortho = (axes.transpose() * axes - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .fold(0f64, |acc, x| acc.max(x.abs()));
        if ortho > 1e-3 || axes.determinant() < 0.0 {
            if axes.determinant().abs() < 1e-6 {
                return Err(DatasetError::Singular {
                    path: path.to_path_buf(),
                    field: format!("{field} (rotation, columns 0-2)"),
                    det: axes.determinant(),
                });
            }
            return Err(invalid(format!(
                "the rotation (columns 0-2) is not a right-handed rotation [down, right, backwards] \
                 (off by {ortho:.2e} from orthonormal, determinant {:.4})",
                axes.determinant()
            )));
        }
        let (h, w, f) = (m(0, 4), m(1, 4), m(2, 4));
        if !(h >= 1.0 && w >= 1.0 && f > 0.0) {
            return Err(invalid(format!(
                "hwf (column 4) = ({h}, {w}, {f}) needs a positive height, width and focal length"
            )));
        }
        let (near, far) = (row[15], row[16]);
        if !(near > 0.0 && far > near) {
            return Err(invalid(format!(
                "bounds (values 15, 16) = ({near}, {far}) need 0 < near < far"
            )));
        }
        let c = |v: DVec3, w: f32| Vec4::new(v.x as f32, v.y as f32, v.z as f32, w);
        out.push(LlffView {
            c2w: Mat4::from_cols(
                c(axes.x_axis, 0.0),
                c(axes.y_axis, 0.0),
                c(axes.z_axis, 0.0),
                c(col(3), 1.0),
            ),
            height: h,
            width: w,
            focal: f,
            bounds: [near, far],
        });
    }
    Ok(out)
}

/// Writes `views` as `poses_bounds.npy` at `path`, atomically (rows in the
/// order given: the order of the image files by name).
pub fn write_poses_bounds(path: &Path, views: &[LlffView]) -> crate::Result<()> {
    let mut data = Vec::with_capacity(17 * views.len());
    for v in views {
        let m = v.c2w.as_dmat4();
        let (right, up, back, t) = (
            m.x_axis.truncate(),
            m.y_axis.truncate(),
            m.z_axis.truncate(),
            m.w_axis.truncate(),
        );
        let hwf = [v.height, v.width, v.focal];
        for r in 0..3 {
            data.extend([-up[r], right[r], back[r], t[r], hwf[r]]);
        }
        data.extend(v.bounds);
    }
    write_atomic(path, &npy::encode_f64_2d(views.len(), 17, &data))
}

/// The image files of `folder` (png, jpg, jpeg, any case), sorted by name.
fn list_images(folder: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let entries = std::fs::read_dir(folder).map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => DatasetError::MissingFile {
            path: folder.to_path_buf(),
            what: "the LLFF images folder beside poses_bounds.npy".into(),
        },
        _ => DatasetError::Io {
            path: folder.to_path_buf(),
            source,
        },
    })?;
    let mut files: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.is_file()
                && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg")
                })
        })
        .collect();
    files.sort();
    Ok(files)
}

/// Loads one split of the LLFF capture in `dir` (see the module
/// documentation).
pub fn load_llff(dir: &Path, split: Split, opts: &LoadOptions) -> Result<Dataset, DatasetError> {
    let path = dir.join("poses_bounds.npy");
    let views = read_poses_bounds(&path)?;
    let (folder, factor) = image_folder(dir, opts.downscale);
    let files = list_images(&folder)?;
    if files.len() != views.len() {
        return Err(DatasetError::InvalidValue {
            path: path.clone(),
            field: "shape".into(),
            message: format!(
                "{} rows for {} images in {}: poses_bounds.npy needs one row per image (in name order)",
                views.len(),
                files.len(),
                folder.display()
            ),
        });
    }
    let c2w: Vec<Mat4> = views.iter().map(|v| v.c2w).collect();
    let bounds: Vec<[f32; 2]> = views.iter().map(|v| v.bounds.map(|b| b as f32)).collect();
    let v0 = &views[0];
    let norm = normalize::fit(&CaptureGeometry {
        c2w: &c2w,
        ndc_focal: (
            (v0.focal / (0.5 * v0.width)) as f32,
            (v0.focal / (0.5 * v0.height)) as f32,
        ),
        points: &[],
        bounds: Some(&bounds),
        kind: opts.scene,
    });
    let n = views.len();
    let selected = holdout(
        n,
        split,
        &path,
        &format!("the capture has {n} images, sorted by name"),
    )?;
    let pending: Vec<PendingFrame> = selected
        .iter()
        .map(|&i| PendingFrame {
            image_path: files[i].clone(),
            field: format!("row {i}"),
            c2w: views[i].c2w,
            depth_file: None,
        })
        .collect();
    let images = decode_all(&pending)?;
    let load_scale = if factor.is_some() { 1 } else { opts.downscale };
    let mut intrinsics = Vec::with_capacity(images.len());
    for (&i, img) in selected.iter().zip(&images) {
        let v = &views[i];
        let s = img.width as f64 / v.width;
        if (v.height * s - img.height as f64).abs() > 1.0 {
            return Err(DatasetError::ImageSize {
                json: path.clone(),
                field: format!("row {i} (hwf)"),
                image: files[i].clone(),
                found: (img.width, img.height),
                expected: (img.width, (v.height * s).round() as u32),
                reference: format!(
                    "its row's {}x{} (w x h) at this width (the aspect ratio differs)",
                    v.width, v.height
                ),
            });
        }
        intrinsics
            .push(resize_intrinsics(&v.intrinsics(), img.width, img.height).downscaled(load_scale));
    }
    let mut warnings = Vec::new();
    let images = downscale_each(&path, images, load_scale, &mut warnings)?;
    let t = norm.transform;
    let frames: Vec<Frame> = pending
        .into_iter()
        .zip(images)
        .zip(intrinsics)
        .zip(&selected)
        .map(|(((p, image), k), &i)| Frame {
            camera: Camera::new(k, t.c2w_to_world(&p.c2w)),
            image,
            file: p.image_path,
            depth_file: None,
            bounds: Some(bounds[i].map(|b| b * t.scale)),
            scale: 1,
            time: None,
            warp_id: None,
            appearance_id: None,
        })
        .collect();
    let capture = Capture {
        format: Format::Llff,
        split,
        source: path.clone(),
        what: format!("LLFF {} ({n} images)", path.display()),
        folder,
        copies: factor,
        frames,
        points: Vec::new(),
        warnings,
    };
    Ok(capture_dataset(capture, &norm, opts.downscale))
}
