//! `vknerf import`: any dataset vknerf reads, written as one nerfstudio-style
//! `transforms.json` in the world it was loaded into.
//!
//! Every frame of every split is written (a frame that two splits share,
//! as Val and Test do for COLMAP and LLFF, once), with its own intrinsics
//! and size, its camera-to-world after normalisation, and its `file_path`
//! relative to the output folder, pointing at the original image (no image
//! is copied). `scale` 1 and `offset` 0 make the Instant-NGP loader keep the
//! coordinates, and vknerf's extension keys carry the scene box, cascades,
//! kind, NDC parameters, the capture transform and per-view bounds (see
//! [`super::ngp`]), so loading the output gives back the same cameras.
//! Splits are the Instant-NGP loader's (every 8th frame by `file_path` held
//! out), which for COLMAP and LLFF sources are the same frames as before.
//! Sparse points are not written.

use std::path::{Path, PathBuf};

use super::{load_with, ngp, Dataset, LoadOptions, Split};
use crate::error::{Error, Result};

/// What [`import`] wrote.
#[derive(Debug, Clone)]
pub struct Imported {
    /// The `transforms.json` written.
    pub json: PathBuf,
    /// Frames in it.
    pub frames: usize,
    /// The source's description (format, files, normalisation).
    pub description: String,
}

/// Reads the dataset at `data` with `opts` and writes it as
/// `out/transforms.json` (see the module documentation). With
/// `opts.downscale > 1` the images must come from `images_N/` copies (the
/// JSON points at image files, which must have the sizes it states).
pub fn import(data: &Path, opts: &LoadOptions, out: &Path) -> Result<Imported> {
    let mut merged: Option<Dataset> = None;
    let mut first_err = None;
    for split in Split::ALL {
        match load_with(data, split, opts) {
            Ok(d) => match merged.as_mut() {
                None => merged = Some(d),
                Some(m) => {
                    for f in d.frames {
                        if !m.frames.iter().any(|g| g.file == f.file) {
                            m.frames.push(f);
                        }
                    }
                }
            },
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    let Some(mut d) = merged else {
        return Err(first_err.map(Error::from).unwrap_or_else(|| {
            Error::Invalid(format!("{}: no split could be loaded", data.display()))
        }));
    };
    d.frames.sort_by(|a, b| a.file.cmp(&b.file));
    for f in &d.frames {
        let k = f.camera.intrinsics;
        let on_disk = image::image_dimensions(&f.file)
            .map_err(|e| Error::Invalid(format!("{}: {e}", f.file.display())))?;
        if on_disk != (k.width, k.height) {
            return Err(Error::Invalid(format!(
                "{}: the image is {}x{} on disk but was loaded at {}x{} (downscaled in memory); \
                 import at full resolution and pass --downscale when training, or provide \
                 images_{} copies",
                f.file.display(),
                on_disk.0,
                on_disk.1,
                k.width,
                k.height,
                d.downscale
            )));
        }
    }
    let json = out.join("transforms.json");
    ngp::write_ngp(&json, &d)?;
    Ok(Imported {
        json,
        frames: d.frames.len(),
        description: d.description,
    })
}
