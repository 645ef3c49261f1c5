//! Posed image datasets: the NeRF-synthetic ("Blender") format, the
//! Instant-NGP / nerfstudio `transforms.json` format, COLMAP sparse models
//! ([`colmap`]), LLFF's `poses_bounds.npy` ([`llff`]) and Nerfies' captures
//! ([`nerfies`]: `dataset.json`, `metadata.json`, `camera/*.json`).
//!
//! Every loader returns a [`Dataset`] of one [`Split`]: frames (camera + 8-bit
//! image + file), the scene box and the background colour. All cameras use
//! the OpenGL/NeRF convention of [`camera`] (camera-to-world, looking down
//! -Z, +Y up). Failures are [`DatasetError`]s that name the file and the
//! field (a JSON path, or a COLMAP / npy record); no input makes a loader
//! panic.
//!
//! [`load_with`] tells the format from what the folder holds, in this order
//! (the first that matches wins; [`LoadOptions::format`] overrides it):
//! `dataset.json` with `metadata.json` (Nerfies), `transforms.json` (Instant-NGP), `transforms_{train,val,test}.json`
//! (Blender), `poses_bounds.npy` (LLFF: the released LLFF scenes also hold a
//! COLMAP model, and NeRF reads their bounds), then a COLMAP model in
//! `sparse/0/`, `sparse/` or the folder itself (`cameras.{bin,txt}`). Real
//! captures (COLMAP, LLFF) are normalised by [`normalize::fit`] over every
//! camera of the capture, so all splits share one world.
//!
//! Images keep their 8 bits (the trainer uploads them as they are);
//! [`Image::rgb_f32`] gives float RGB composited on a background for
//! evaluation. `downscale = N` applies an `N x N` area filter (premultiplied
//! alpha) at load time and scales the intrinsics to match; a size that `N`
//! does not divide is cropped at the right and bottom, with a warning.

pub mod blender;
pub mod camera;
pub mod colmap;
pub mod images;
pub mod import;
pub mod llff;
pub mod multiscale;
pub mod nerfies;
pub mod ngp;
pub mod normalize;
pub(crate) mod npy;
pub mod views;

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3, Vec4};
use serde_json::Value;

pub use blender::{load_blender, BLENDER_AABB};
pub use camera::{Camera, Distortion, Intrinsics};
pub use colmap::{load_colmap, ColmapModel};
pub use images::Image;
pub use import::import;
pub use llff::load_llff;
pub use nerfies::load_nerfies;
pub use ngp::{load_ngp, NGP_DEFAULT_OFFSET, NGP_DEFAULT_SCALE, NGP_HOLDOUT_EVERY};
pub use normalize::{Ndc, Normalization, SceneKind, SceneTransform, SparsePoint};
pub use views::{
    add_image_noise, perturb_cameras, perturb_poses, scale_exposures, scene_centre,
    spread_exposures, subset_views,
};

/// Which part of a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Split {
    /// Training views.
    Train,
    /// Validation views.
    Val,
    /// Test views.
    Test,
}

impl Split {
    /// Every split, in the order train, val, test.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// `"train"`, `"val"` or `"test"` (as in `transforms_train.json`).
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "train" => Ok(Split::Train),
            "val" => Ok(Split::Val),
            "test" => Ok(Split::Test),
            _ => Err(format!("unknown split '{s}' (train, val or test)")),
        }
    }
}

/// An axis-aligned box, world space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb {
    /// Minimum corner.
    pub min: Vec3,
    /// Maximum corner.
    pub max: Vec3,
}

impl Aabb {
    /// A box from its corners.
    pub const fn new(min: Vec3, max: Vec3) -> Self {
        Aabb { min, max }
    }

    /// The cube of side `size` centred on `center`.
    pub fn cube(center: Vec3, size: f32) -> Self {
        Aabb {
            min: center - Vec3::splat(0.5 * size),
            max: center + Vec3::splat(0.5 * size),
        }
    }

    /// True when `p` lies inside or on the box.
    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    /// The box centre.
    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }

    /// The box size.
    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }
}

/// The outermost cascade of a grid over `aabb` with `cascades` cascades:
/// `aabb` scaled by `2^(cascades - 1)` about its centre.
pub fn domain_of(aabb: &Aabb, cascades: u32) -> Aabb {
    let s = (1u32 << (cascades.clamp(1, 8) - 1)) as f32;
    let c = aabb.center();
    let h = 0.5 * aabb.size() * s;
    Aabb::new(c - h, c + h)
}

/// Which format a dataset was read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// NeRF-synthetic: `transforms_{train,val,test}.json`.
    Blender,
    /// Instant-NGP / nerfstudio: one `transforms.json`.
    Ngp,
    /// A COLMAP sparse model (`cameras`, `images`, `points3D`, text or binary).
    Colmap,
    /// LLFF: `poses_bounds.npy` beside `images*/`.
    Llff,
    /// Nerfies: `dataset.json`, `metadata.json`, `scene.json`,
    /// `camera/{id}.json`, `rgb/{s}x/{id}.png`.
    Nerfies,
}

impl Format {
    /// `"blender"`, `"ngp"`, `"colmap"`, `"llff"` or `"nerfies"` (as
    /// `--format` takes it).
    pub fn name(self) -> &'static str {
        match self {
            Format::Blender => "blender",
            Format::Ngp => "ngp",
            Format::Colmap => "colmap",
            Format::Llff => "llff",
            Format::Nerfies => "nerfies",
        }
    }
}

impl std::fmt::Display for Format {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "blender" => Ok(Format::Blender),
            "ngp" => Ok(Format::Ngp),
            "colmap" => Ok(Format::Colmap),
            "llff" => Ok(Format::Llff),
            "nerfies" => Ok(Format::Nerfies),
            _ => Err(format!(
                "unknown dataset format '{s}' (blender, ngp, colmap, llff or nerfies)"
            )),
        }
    }
}

/// How [`load_with`] reads a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadOptions {
    /// Average `N x N` pixel blocks (or, for COLMAP and LLFF, read
    /// `images_N/` where it exists); at least 1.
    pub downscale: u32,
    /// The format, or `None` to tell it from the folder's files.
    pub format: Option<Format>,
    /// The kind of scene, or `None` to let [`normalize::fit`] decide (COLMAP
    /// and LLFF; Blender and Instant-NGP files state their own).
    pub scene: Option<SceneKind>,
    /// A COLMAP model folder (`cameras`, `images`, `points3D`), instead of
    /// looking in `sparse/0`, `sparse` and the dataset folder.
    pub colmap_model: Option<PathBuf>,
}

impl Default for LoadOptions {
    /// Full resolution, format detected, kind decided, model looked for.
    fn default() -> Self {
        LoadOptions {
            downscale: 1,
            format: None,
            scene: None,
            colmap_model: None,
        }
    }
}

impl LoadOptions {
    /// The defaults with `downscale`.
    pub fn downscaled(downscale: u32) -> Self {
        LoadOptions {
            downscale,
            ..Default::default()
        }
    }
}

/// One posed view.
#[derive(Debug, Clone)]
pub struct Frame {
    /// The camera (intrinsics already downscaled to match `image`).
    pub camera: Camera,
    /// The image, 8-bit RGB or RGBA.
    pub image: Image,
    /// The image file it came from.
    pub file: PathBuf,
    /// The frame's depth map (vknerf's generated scenes: `depth_file_path`,
    /// an EXR of depth along the camera -Z axis), when the JSON names one.
    pub depth_file: Option<PathBuf>,
    /// Near and far scene depth of this view (world units, along the
    /// camera's -Z axis), when the format gives them (LLFF's bounds).
    pub bounds: Option<[f32; 2]>,
    /// How much smaller than the loaded images this frame is: 1 as loaded;
    /// 2, 4, 8 for the copies [`multiscale::multiscale`] adds (Mip-NeRF's
    /// multiscale protocol, each pixel an `scale x scale` block of the
    /// loaded image's).
    pub scale: u32,
    /// The capture time of a moving scene, normalised to `[0, 1]` (D-NeRF's
    /// per-frame `"time"`, Nerfies' metadata `time`); `None` for a static
    /// dataset.
    pub time: Option<f32>,
    /// Which deformation latent code the frame uses (row of the warp-code
    /// table, Nerfies' `warp_id`); `None` for a static dataset. For the
    /// Blender format it is the index of the frame's time among the sorted
    /// distinct times of the train split.
    pub warp_id: Option<u32>,
    /// Which appearance latent code the frame uses (Nerfies'
    /// `appearance_id`); `None` when the format gives none.
    pub appearance_id: Option<u32>,
}

/// One split of a dataset, loaded.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The format it was read from.
    pub format: Format,
    /// The split.
    pub split: Split,
    /// The file it was read from (the JSON, `poses_bounds.npy`, or the
    /// COLMAP model folder).
    pub source: PathBuf,
    /// One line saying what was read and how (format, file, text or binary,
    /// image folder, the normalisation's summary), for the CLI to print.
    pub description: String,
    /// The frames. Each keeps its own size and intrinsics (COLMAP's
    /// undistorted images differ by a few pixels).
    pub frames: Vec<Frame>,
    /// The scene box (world space): the innermost cascade of the occupancy
    /// grid, where the subject lives. With `cascades > 1` the field spans the
    /// box scaled by `2^(cascades - 1)` about its centre (Instant-NGP's
    /// `aabb_scale`).
    pub aabb: Aabb,
    /// Occupancy-grid cascades, 1 to 8: 1 for objects, more for unbounded
    /// scenes (`log2(aabb_scale) + 1`).
    pub cascades: u32,
    /// What kind of capture this is (object, forward-facing, unbounded),
    /// which decides how rays are sampled.
    pub kind: SceneKind,
    /// From the capture's own coordinates to this dataset's world
    /// (identity for Blender and Instant-NGP, whose files already are in it).
    pub transform: SceneTransform,
    /// Sparse points in world coordinates (COLMAP's `points3D`), if any.
    pub points: Vec<SparsePoint>,
    /// Normalised device coordinates, for forward-facing scenes
    /// (`kind == Forward`): rays are sampled in NDC, and `aabb` is the NDC box.
    pub ndc: Option<Ndc>,
    /// Background colour for compositing (white by default, the standard
    /// NeRF protocol).
    pub background: [f32; 3],
    /// Image width after downscaling (the widest frame's, when they differ).
    pub width: u32,
    /// Image height after downscaling (the tallest frame's, when they differ).
    pub height: u32,
    /// The downscale factor applied.
    pub downscale: u32,
    /// Every warning the loader printed (also written to stderr).
    pub warnings: Vec<String>,
    /// Points known to lie on surfaces that do not move (Nerfies'
    /// `points.npy`, or vknerf's `background_points.npy` beside a Blender
    /// dataset's JSONs), in this dataset's world (after the loader's
    /// normalisation of the cameras); empty when the dataset has none.
    pub background_points: Vec<Vec3>,
}

impl Dataset {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True when there are no frames (loaders never return such a dataset).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The box the field spans: the scene box scaled by `2^(cascades - 1)`
    /// about its centre (the occupancy grid's outermost cascade).
    pub fn domain(&self) -> Aabb {
        domain_of(&self.aabb, self.cascades)
    }

    /// The same dataset with another scene box.
    pub fn with_aabb(mut self, aabb: Aabb) -> Self {
        self.aabb = aabb;
        self
    }

    /// How many deformation latent codes the train split uses: one more than
    /// the largest `warp_id` of the train split's frames (the rows of the
    /// warp-code table), 0 for a static dataset (no frame has a `warp_id`).
    /// Call it on the train split; a val/test split's ids index the same
    /// table (their loaders map them onto the train split's codes).
    pub fn n_warp_codes(&self) -> u32 {
        self.frames
            .iter()
            .filter_map(|f| f.warp_id)
            .max()
            .map_or(0, |m| m + 1)
    }

    /// The capture time of each of the `n` warp codes (`n` at least
    /// [`Dataset::n_warp_codes`]): the time of the frames with that
    /// `warp_id`, for codes that encode time (`WarpCodes::Time` of the
    /// model's configuration); 0 for a code no frame uses. An error names a
    /// frame without a time, a warp id beyond `n`, and two frames of one
    /// code at different times.
    pub fn warp_code_times(&self, n: u32) -> Result<Vec<f32>, DatasetError> {
        let mut times: Vec<Option<f32>> = vec![None; n as usize];
        for (i, f) in self.frames.iter().enumerate() {
            let Some(w) = f.warp_id else { continue };
            let Some(t) = f.time.filter(|t| t.is_finite()) else {
                return Err(DatasetError::MissingField {
                    path: self.source.clone(),
                    field: format!("frames[{i}].time"),
                    hint: format!(
                        " ({}, warp id {w}): time-encoded warp codes need every frame's \
                         capture time; train with learned codes (--warp-codes learned)",
                        f.file.display()
                    ),
                });
            };
            let invalid = |message: String| DatasetError::InvalidValue {
                path: self.source.clone(),
                field: format!("frames[{i}].time"),
                message,
            };
            let slot = times.get_mut(w as usize).ok_or_else(|| {
                invalid(format!("warp id {w} is beyond the model's {n} warp codes"))
            })?;
            match *slot {
                Some(u) if (u - t).abs() > 1e-6 => {
                    return Err(invalid(format!(
                        "{t}, where another frame of warp id {w} is at {u}"
                    )))
                }
                _ => *slot = Some(t),
            }
        }
        // A code no frame uses is never read: time 0.
        Ok(times.into_iter().map(|t| t.unwrap_or(0.0)).collect())
    }

    /// Frame `i`'s float RGB composited on the dataset's background.
    pub fn rgb_f32(&self, i: usize) -> Vec<f32> {
        self.frames[i].image.rgb_f32(self.background)
    }
}

/// Loads `path` in whichever format it holds (see [`load_with`]), at
/// `downscale`.
pub fn load(path: &Path, split: Split, downscale: u32) -> Result<Dataset, DatasetError> {
    load_with(path, split, &LoadOptions::downscaled(downscale))
}

/// Loads one split of the dataset at `path` (a folder, or one of the
/// format's files: a `.json`, `poses_bounds.npy`, a COLMAP `cameras.bin`);
/// the format is `opts.format`, else [`detect`]ed.
pub fn load_with(path: &Path, split: Split, opts: &LoadOptions) -> Result<Dataset, DatasetError> {
    let format = match opts.format {
        Some(f) => f,
        None if opts.colmap_model.is_some() => Format::Colmap,
        None => detect(path)?,
    };
    let file_name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    let dir = if path.is_file() {
        path.parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."))
    } else {
        path
    };
    let mut d = match format {
        Format::Blender => load_blender(dir, split, opts.downscale)?,
        Format::Ngp if path.is_file() && !file_name.starts_with("transforms_") => {
            load_ngp(path, split, opts.downscale)?
        }
        Format::Ngp => load_ngp(dir, split, opts.downscale)?,
        Format::Colmap => load_colmap(dir, split, opts)?,
        Format::Llff => load_llff(dir, split, opts)?,
        Format::Nerfies => load_nerfies(dir, split, opts.downscale)?,
    };
    if let Some(k) = opts.scene {
        if matches!(format, Format::Blender | Format::Ngp | Format::Nerfies) && k != d.kind {
            let message = format!(
                "{}: --scene {k} is ignored: a {format} dataset states its own kind ({})",
                d.source.display(),
                d.kind
            );
            warn(&mut d.warnings, message);
        }
    }
    Ok(d)
}

/// What [`detect`] looks for, in order, as the error lists it.
pub const DETECTED_FILES: &str = "dataset.json with metadata.json (Nerfies), transforms.json (Instant-NGP), transforms_{train,val,test}.json \
     (Blender), poses_bounds.npy (LLFF), sparse/0/cameras.{bin,txt}, sparse/cameras.{bin,txt} or \
     cameras.{bin,txt} (COLMAP)";

/// The format of the dataset at `path`, from the files it holds (see the
/// module documentation for the order). A file path is told by its name.
pub fn detect(path: &Path) -> Result<Format, DatasetError> {
    let unknown = || DatasetError::UnknownFormat {
        path: path.to_path_buf(),
        looked_for: DETECTED_FILES.to_string(),
    };
    if path.is_file() {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        return match name {
            "dataset.json" | "metadata.json" | "scene.json" => Ok(Format::Nerfies),
            n if n.starts_with("transforms_") && n.ends_with(".json") => Ok(Format::Blender),
            n if n.ends_with(".json") => Ok(Format::Ngp),
            "poses_bounds.npy" => Ok(Format::Llff),
            n if colmap::MODEL_FILES.contains(&n) => Ok(Format::Colmap),
            _ => Err(unknown()),
        };
    }
    if !path.is_dir() {
        return Err(DatasetError::MissingFile {
            path: path.to_path_buf(),
            what: "the dataset folder does not exist".into(),
        });
    }
    if path.join("dataset.json").is_file() && path.join("metadata.json").is_file() {
        return Ok(Format::Nerfies);
    }
    if path.join("transforms.json").is_file() {
        return Ok(Format::Ngp);
    }
    if Split::ALL
        .iter()
        .any(|s| path.join(format!("transforms_{}.json", s.name())).is_file())
    {
        return Ok(Format::Blender);
    }
    if path.join("poses_bounds.npy").is_file() {
        return Ok(Format::Llff);
    }
    if colmap::find_model(path).is_some() {
        return Ok(Format::Colmap);
    }
    Err(unknown())
}

/// Every way loading a dataset fails. Each message names the file and, for
/// JSON content, the field (`frames[3].transform_matrix`).
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file the format requires does not exist.
    #[error("{}: file not found ({what})", .path.display())]
    MissingFile {
        /// The file looked for.
        path: PathBuf,
        /// What it is and what to do.
        what: String,
    },
    /// A file exists but could not be read.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The JSON does not parse.
    #[error("{}:{line}:{column}: malformed JSON: {message}", .path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
        /// serde_json's message.
        message: String,
    },
    /// A required field is absent.
    #[error("{}: missing field `{field}`{hint}", .path.display())]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The field, as a path (`frames[2].file_path`).
        field: String,
        /// Extra advice (may be empty).
        hint: String,
    },
    /// A field has the wrong JSON type or shape.
    #[error("{}: field `{field}` should be {expected}, found {found}", .path.display())]
    WrongType {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// What was expected.
        expected: String,
        /// What is there.
        found: String,
    },
    /// A field has a value out of range.
    #[error("{}: field `{field}`: {message}", .path.display())]
    InvalidValue {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A matrix holds NaN or infinity.
    #[error("{}: field `{field}` has a non-finite entry (row {row}, column {column}: {value})", .path.display())]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// Row of the entry.
        row: usize,
        /// Column of the entry.
        column: usize,
        /// The value (as text).
        value: String,
    },
    /// A camera matrix whose rotation part is singular.
    #[error("{}: field `{field}`: the rotation part is singular (|det| = {det:e}); a camera-to-world matrix needs orthonormal axes", .path.display())]
    Singular {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// Determinant of the 3x3 rotation part.
        det: f64,
    },
    /// A frame's image file does not exist.
    #[error("{}: field `{field}`: image {} not found{tried}", .json.display(), .image.display())]
    MissingImage {
        /// The JSON file naming it.
        json: PathBuf,
        /// The field (`frames[3].file_path`).
        field: String,
        /// The path as given, resolved against the JSON's folder.
        image: PathBuf,
        /// The other names tried (may be empty).
        tried: String,
    },
    /// An image file could not be decoded.
    #[error("{}: cannot decode image: {message}", .path.display())]
    ImageDecode {
        /// The image.
        path: PathBuf,
        /// The decoder's message.
        message: String,
    },
    /// An image whose size differs from the split's or the JSON's.
    #[error("{}: field `{field}`: image {} is {}x{}, but {} is {}x{}", .json.display(), .image.display(), .found.0, .found.1, .reference, .expected.0, .expected.1)]
    ImageSize {
        /// The JSON file.
        json: PathBuf,
        /// The field naming the image.
        field: String,
        /// The image.
        image: PathBuf,
        /// Its size.
        found: (u32, u32),
        /// The size it should have.
        expected: (u32, u32),
        /// Where `expected` comes from.
        reference: String,
    },
    /// A split without frames.
    #[error("{}: split '{split}' has no frames ({reason})", .path.display())]
    EmptySplit {
        /// The file.
        path: PathBuf,
        /// The split.
        split: Split,
        /// Why.
        reason: String,
    },
    /// A feature of the format vknerf does not implement.
    #[error("{}: field `{field}`: {message}", .path.display())]
    Unsupported {
        /// The file.
        path: PathBuf,
        /// The field.
        field: String,
        /// What is unsupported.
        message: String,
    },
    /// A binary file ends inside a record.
    #[error("{}: truncated: `{field}` at byte {offset} needs {needed} bytes, the file has {size}", .path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// The record and field being read.
        field: String,
        /// Where it starts.
        offset: u64,
        /// Bytes it needs.
        needed: u64,
        /// The file's size.
        size: u64,
    },
    /// A folder holding no dataset format vknerf can tell.
    #[error("{}: cannot tell the dataset format: looked for {looked_for}; name it with --format blender|ngp|colmap|llff|nerfies (or --colmap-model PATH)", .path.display())]
    UnknownFormat {
        /// The folder.
        path: PathBuf,
        /// What was looked for.
        looked_for: String,
    },
    /// A bad downscale factor.
    #[error("downscale factor {factor} is invalid: it must be at least 1 and leave at least one pixel ({width}x{height} image)")]
    Downscale {
        /// The factor.
        factor: u32,
        /// Image width before downscaling.
        width: u32,
        /// Image height before downscaling.
        height: u32,
    },
}

impl From<DatasetError> for crate::Error {
    /// I/O failures keep their path and OS error; everything else becomes
    /// [`crate::Error::Invalid`] with the full message.
    fn from(e: DatasetError) -> Self {
        match e {
            DatasetError::Io { path, source } => crate::Error::Io { path, source },
            other => crate::Error::Invalid(other.to_string()),
        }
    }
}

// ---------------------------------------------------------------------------
// Shared helpers for the loaders.

/// Reads and parses a JSON file.
pub(crate) fn read_json(path: &Path, what: &str) -> Result<Value, DatasetError> {
    parse_json(path, &read_text(path, what)?)
}

/// Reads a text file (`what` names it when it is missing).
pub(crate) fn read_text(path: &Path, what: &str) -> Result<String, DatasetError> {
    let bytes = read_bytes(path, what)?;
    String::from_utf8(bytes).map_err(|e| DatasetError::InvalidValue {
        path: path.to_path_buf(),
        field: format!("byte {}", e.utf8_error().valid_up_to()),
        message: "the file is not UTF-8 text".into(),
    })
}

/// Reads a file (`what` names it when it is missing).
pub(crate) fn read_bytes(path: &Path, what: &str) -> Result<Vec<u8>, DatasetError> {
    std::fs::read(path).map_err(|source| match source.kind() {
        std::io::ErrorKind::NotFound => DatasetError::MissingFile {
            path: path.to_path_buf(),
            what: what.to_string(),
        },
        _ => DatasetError::Io {
            path: path.to_path_buf(),
            source,
        },
    })
}

/// Checks a path that the dataset file `file` gives in `field`: it must be
/// relative to the dataset folder and stay inside it. Absolute paths
/// (`/x`, `C:\x`, `\\server\x`) are refused, and so is a path whose
/// `..` components climb above the folder (`../x`, `a/../../x`), counted
/// on the text alone (`/` and `\` both separate; `.` and empty parts are
/// skipped), so `./images/x.png`, `images/x.png` and `a/../images/x.png`
/// are accepted. A symbolic link inside the folder is followed: the rule is
/// about what the file says, not where the link points.
pub fn check_relative(file: &Path, field: &str, given: &str) -> Result<(), DatasetError> {
    check_path(file, field, given, false)
}

/// [`check_relative`], or with `allow_up` (an Instant-NGP file's
/// `allow_paths_outside: true`) only refusing absolute paths.
pub(crate) fn check_path(
    file: &Path,
    field: &str,
    given: &str,
    allow_up: bool,
) -> Result<(), DatasetError> {
    let refuse = |why: &str| DatasetError::InvalidValue {
        path: file.to_path_buf(),
        field: field.to_string(),
        message: format!(
            "{given:?} {why}: paths in a dataset file are relative to its folder and stay \
             inside it; move the file under the dataset folder and name it from there (an \
             Instant-NGP transforms.json may set \"allow_paths_outside\": true to use `..`)"
        ),
    };
    let text = given.replace('\\', "/");
    let bytes = text.as_bytes();
    let drive = bytes.len() >= 2 && bytes[0].is_ascii_alphabetic() && bytes[1] == b':';
    if text.starts_with('/') || drive {
        return Err(refuse("is an absolute path"));
    }
    if allow_up {
        return Ok(());
    }
    let mut depth = 0i64;
    for part in text.split('/') {
        match part {
            "" | "." => {}
            ".." => {
                depth -= 1;
                if depth < 0 {
                    return Err(refuse("leaves the dataset folder"));
                }
            }
            _ => depth += 1,
        }
    }
    Ok(())
}

/// Errors when `given` (the path in `field` of `file`) was already named by
/// an earlier field (recorded in `seen`): a dataset lists each image once.
/// Paths are compared after dropping `./` parts and turning `\` into `/`.
pub(crate) fn check_unique(
    file: &Path,
    seen: &mut std::collections::HashMap<String, String>,
    field: &str,
    given: &str,
) -> Result<(), DatasetError> {
    let norm = given.replace('\\', "/");
    let parts: Vec<&str> = norm
        .split('/')
        .filter(|p| !p.is_empty() && *p != ".")
        .collect();
    let key = parts.join("/");
    if let Some(first) = seen.get(&key) {
        return Err(DatasetError::InvalidValue {
            path: file.to_path_buf(),
            field: field.to_string(),
            message: format!(
                "{given:?} is the same image as `{first}`: each image is listed once (remove \
                 the duplicate frame)"
            ),
        });
    }
    seen.insert(key, field.to_string());
    Ok(())
}

/// Parses the JSON `text` of the file `path` (named in errors only): bare
/// `NaN` / `Infinity` tokens parse as markers that [`Json::number`] and
/// [`Json::matrix`] refuse naming the field.
pub(crate) fn parse_json(path: &Path, text: &str) -> Result<Value, DatasetError> {
    match serde_json::from_str(text) {
        Ok(v) => Ok(v),
        Err(e) => {
            // Python's json module writes NaN / Infinity as bare tokens, which
            // JSON forbids. Re-read them as markers so the error can name the
            // field holding them; any other syntax error is reported as is.
            if let Some(fixed) = mark_non_finite(text) {
                if let Ok(v) = serde_json::from_str(&fixed) {
                    return Ok(v);
                }
            }
            Err(DatasetError::Json {
                path: path.to_path_buf(),
                line: e.line(),
                column: e.column(),
                message: e.to_string(),
            })
        }
    }
}

/// The marker string standing for a bare NaN / Infinity token, as written
/// into the JSON text (`\u0000` escape) and as it reads once parsed.
const NON_FINITE_JSON: &str = "\\u0000vknerf-non-finite:";
const NON_FINITE_PARSED: &str = "\u{0}vknerf-non-finite:";

/// `text` with every bare `NaN`, `Infinity`, `-Infinity` (outside strings)
/// replaced by a marker string, or `None` when there is none.
fn mark_non_finite(text: &str) -> Option<String> {
    let mut out = String::with_capacity(text.len() + 64);
    let (mut in_str, mut escape, mut found) = (false, false, false);
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_str {
            if escape {
                escape = false;
            } else if c == '\\' {
                escape = true;
            } else if c == '"' {
                in_str = false;
            }
        } else if c == '"' {
            in_str = true;
        } else {
            let token = ["-Infinity", "Infinity", "NaN"]
                .into_iter()
                .find(|t| rest.starts_with(t));
            if let Some(t) = token {
                out.push_str(&format!("\"{NON_FINITE_JSON}{t}\""));
                rest = &rest[t.len()..];
                found = true;
                continue;
            }
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    found.then_some(out)
}

/// The bare token a marker string stands for (`"NaN"`, ...).
fn non_finite_token(v: &Value) -> Option<&str> {
    v.as_str()?.strip_prefix(NON_FINITE_PARSED)
}

fn type_name(v: &Value) -> String {
    match v {
        Value::Null => "null".into(),
        Value::Bool(b) => format!("the boolean {b}"),
        Value::Number(n) => format!("the number {n}"),
        Value::String(s) => format!("the string {s:?}"),
        Value::Array(a) => format!("an array of {} elements", a.len()),
        Value::Object(_) => "an object".into(),
    }
}

/// Typed access to a JSON document that names the file and field on error.
pub(crate) struct Json<'a> {
    pub path: &'a Path,
}

/// One entry of a transforms file's `frames` array: its index, the object,
/// its `file_path` and its camera-to-world `transform_matrix`.
pub(crate) struct FrameEntry<'v> {
    pub index: usize,
    pub value: &'v Value,
    pub file_path: &'v str,
    pub c2w: Mat4,
}

impl Json<'_> {
    /// The `frames` array of `root`, each entry's `file_path` and
    /// `transform_matrix` read and checked; an empty array is an error.
    pub fn frames<'v>(
        &self,
        root: &'v Value,
        split: Split,
    ) -> Result<Vec<FrameEntry<'v>>, DatasetError> {
        let frames_v = self
            .get(root, "frames")
            .ok_or_else(|| self.missing("frames", ""))?;
        let frames_v = self.array(frames_v, "frames")?;
        if frames_v.is_empty() {
            return Err(DatasetError::EmptySplit {
                path: self.path.to_path_buf(),
                split,
                reason: "field `frames` is an empty array".into(),
            });
        }
        let mut out = Vec::with_capacity(frames_v.len());
        for (i, f) in frames_v.iter().enumerate() {
            let prefix = format!("frames[{i}]");
            if !f.is_object() {
                return Err(self.wrong(&prefix, "an object", f));
            }
            let fp_field = format!("{prefix}.file_path");
            let fp = self
                .get(f, "file_path")
                .ok_or_else(|| self.missing(&fp_field, ""))?;
            let file_path = self.string(fp, &fp_field)?;
            let m_field = format!("{prefix}.transform_matrix");
            let m = self
                .get(f, "transform_matrix")
                .ok_or_else(|| self.missing(&m_field, ""))?;
            let c2w = self.matrix(m, &m_field)?;
            out.push(FrameEntry {
                index: i,
                value: f,
                file_path,
                c2w,
            });
        }
        Ok(out)
    }

    pub fn wrong(&self, field: &str, expected: &str, v: &Value) -> DatasetError {
        DatasetError::WrongType {
            path: self.path.to_path_buf(),
            field: field.to_string(),
            expected: expected.to_string(),
            found: type_name(v),
        }
    }

    pub fn missing(&self, field: &str, hint: &str) -> DatasetError {
        DatasetError::MissingField {
            path: self.path.to_path_buf(),
            field: field.to_string(),
            hint: hint.to_string(),
        }
    }

    pub fn invalid(&self, field: &str, message: impl Into<String>) -> DatasetError {
        DatasetError::InvalidValue {
            path: self.path.to_path_buf(),
            field: field.to_string(),
            message: message.into(),
        }
    }

    /// `obj[key]` if `obj` is an object holding `key` (and not null).
    pub fn get<'v>(&self, obj: &'v Value, key: &str) -> Option<&'v Value> {
        obj.as_object()
            .and_then(|o| o.get(key))
            .filter(|v| !v.is_null())
    }

    pub fn number(&self, v: &Value, field: &str) -> Result<f64, DatasetError> {
        if let Some(t) = non_finite_token(v) {
            return Err(self.invalid(field, format!("is {t}; it must be a finite number")));
        }
        v.as_f64().ok_or_else(|| self.wrong(field, "a number", v))
    }

    /// An optional number at `obj[key]`, named `prefix + key` in errors.
    pub fn opt_number(
        &self,
        obj: &Value,
        key: &str,
        prefix: &str,
    ) -> Result<Option<f64>, DatasetError> {
        match self.get(obj, key) {
            None => Ok(None),
            Some(v) => {
                let field = format!("{prefix}{key}");
                let x = self.number(v, &field)?;
                if !x.is_finite() {
                    return Err(self.invalid(&field, "must be finite"));
                }
                Ok(Some(x))
            }
        }
    }

    pub fn string<'v>(&self, v: &'v Value, field: &str) -> Result<&'v str, DatasetError> {
        v.as_str().ok_or_else(|| self.wrong(field, "a string", v))
    }

    pub fn array<'v>(&self, v: &'v Value, field: &str) -> Result<&'v [Value], DatasetError> {
        v.as_array()
            .map(|a| a.as_slice())
            .ok_or_else(|| self.wrong(field, "an array", v))
    }

    /// A 3-vector (array of 3 numbers).
    pub fn vec3(&self, v: &Value, field: &str) -> Result<Vec3, DatasetError> {
        let a = self.array(v, field)?;
        if a.len() != 3 {
            return Err(self.wrong(field, "an array of 3 numbers", v));
        }
        let mut out = [0f32; 3];
        for (k, x) in a.iter().enumerate() {
            out[k] = self.number(x, &format!("{field}[{k}]"))? as f32;
        }
        Ok(Vec3::from(out))
    }

    /// An axis-aligned box `[[minx, miny, minz], [maxx, maxy, maxz]]`.
    pub fn aabb(&self, v: &Value, field: &str) -> Result<Aabb, DatasetError> {
        let a = self.array(v, field)?;
        if a.len() != 2 {
            return Err(self.wrong(field, "[[min x, y, z], [max x, y, z]]", v));
        }
        let min = self.vec3(&a[0], &format!("{field}[0]"))?;
        let max = self.vec3(&a[1], &format!("{field}[1]"))?;
        if !(min.is_finite() && max.is_finite() && min.cmplt(max).all()) {
            return Err(self.invalid(field, "needs finite corners with min < max"));
        }
        Ok(Aabb::new(min, max))
    }

    /// A camera-to-world `transform_matrix`: 4 rows of 4 numbers (or 3 rows;
    /// the last row is taken as `[0, 0, 0, 1]` either way), finite, with a
    /// non-singular rotation part. Computed as f64, returned as f32.
    pub fn matrix(&self, v: &Value, field: &str) -> Result<Mat4, DatasetError> {
        let shape = "a 4x4 (or 3x4) array of numbers";
        let rows = self.array(v, field)?;
        if rows.len() != 4 && rows.len() != 3 {
            return Err(self.wrong(field, shape, v));
        }
        let mut m = [[0f64; 4]; 3];
        for (r, row) in rows.iter().enumerate() {
            let cols = self.array(row, &format!("{field}[{r}]"))?;
            if cols.len() != 4 {
                return Err(self.wrong(&format!("{field}[{r}]"), "an array of 4 numbers", row));
            }
            for (c, x) in cols.iter().enumerate() {
                let val = match non_finite_token(x) {
                    Some(t) => {
                        return Err(DatasetError::NonFinite {
                            path: self.path.to_path_buf(),
                            field: field.to_string(),
                            row: r,
                            column: c,
                            value: t.to_string(),
                        })
                    }
                    None => self.number(x, &format!("{field}[{r}][{c}]"))?,
                };
                if !val.is_finite() {
                    return Err(DatasetError::NonFinite {
                        path: self.path.to_path_buf(),
                        field: field.to_string(),
                        row: r,
                        column: c,
                        value: x.to_string(),
                    });
                }
                if r < 3 {
                    m[r][c] = val;
                }
            }
        }
        let rot = glam::DMat3::from_cols_array_2d(&[
            [m[0][0], m[1][0], m[2][0]],
            [m[0][1], m[1][1], m[2][1]],
            [m[0][2], m[1][2], m[2][2]],
        ]);
        let det = rot.determinant();
        if det.abs() < 1e-6 || !det.is_finite() {
            return Err(DatasetError::Singular {
                path: self.path.to_path_buf(),
                field: field.to_string(),
                det,
            });
        }
        let col = |c: usize, w: f32| Vec4::new(m[0][c] as f32, m[1][c] as f32, m[2][c] as f32, w);
        Ok(Mat4::from_cols(
            col(0, 0.0),
            col(1, 0.0),
            col(2, 0.0),
            col(3, 1.0),
        ))
    }
}

/// Resolves a frame's `file_path` against the JSON's folder: as given, then
/// with each of `extensions` appended (`"./train/r_0"` + `".png"`).
pub(crate) fn resolve_image(
    base: &Path,
    file_path: &str,
    extensions: &[&str],
) -> Result<PathBuf, String> {
    let given = base.join(file_path.replace('\\', "/"));
    if given.is_file() {
        return Ok(given);
    }
    let mut tried = Vec::new();
    for ext in extensions {
        let mut s = given.clone().into_os_string();
        s.push(ext);
        let p = PathBuf::from(s);
        if p.is_file() {
            return Ok(p);
        }
        tried.push(p.display().to_string());
    }
    Err(if tried.is_empty() {
        String::new()
    } else {
        format!(" (also tried {})", tried.join(", "))
    })
}

/// One frame to decode: its image, the field naming it, its camera before
/// downscaling (intrinsics may still need the image size: see `finish`).
pub(crate) struct PendingFrame {
    pub image_path: PathBuf,
    pub field: String,
    pub c2w: Mat4,
    pub depth_file: Option<PathBuf>,
}

/// Decodes the images of `frames` on every core, in order; the first error
/// (in frame order) wins.
pub(crate) fn decode_all(frames: &[PendingFrame]) -> Result<Vec<Image>, DatasetError> {
    parallel_map(frames, |f| Image::decode(&f.image_path))
}

/// `f` applied to every item on every core, the results in item order. The
/// first error in item order wins: workers take items in order and stop
/// taking them once one has failed, so every item before a failure is done.
pub(crate) fn parallel_map<T: Sync, R: Send, E: Send>(
    items: &[T],
    f: impl Fn(&T) -> Result<R, E> + Sync,
) -> Result<Vec<R>, E> {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::Mutex;
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let slots: Vec<Mutex<Option<Result<R, E>>>> = items.iter().map(|_| Mutex::new(None)).collect();
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(items.len().max(1));
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                if failed.load(Ordering::Relaxed) {
                    break;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(item) = items.get(i) else { break };
                let r = f(item);
                let bad = r.is_err();
                *slots[i].lock().unwrap_or_else(|e| e.into_inner()) = Some(r);
                if bad {
                    failed.store(true, Ordering::Relaxed);
                }
            });
        }
    });
    let mut out = Vec::with_capacity(items.len());
    for slot in slots {
        // An empty slot was skipped after a failure that a later slot holds.
        if let Some(r) = slot.into_inner().unwrap_or_else(|e| e.into_inner()) {
            out.push(r?);
        }
    }
    Ok(out)
}

/// Checks every image has the size of the first (or `expected`), validates
/// and applies `downscale`, returns the downscaled images and the warnings.
pub(crate) fn check_sizes_and_downscale(
    json: &Path,
    frames: &[PendingFrame],
    images: Vec<Image>,
    downscale: u32,
    warnings: &mut Vec<String>,
) -> Result<Vec<Image>, DatasetError> {
    let (w, h) = (images[0].width, images[0].height);
    for (f, img) in frames.iter().zip(&images).skip(1) {
        if (img.width, img.height) != (w, h) {
            return Err(DatasetError::ImageSize {
                json: json.to_path_buf(),
                field: f.field.clone(),
                image: f.image_path.clone(),
                found: (img.width, img.height),
                expected: (w, h),
                reference: format!("the split's first image {}", frames[0].image_path.display()),
            });
        }
    }
    downscale_each(json, images, downscale, warnings)
}

/// Validates `downscale` against every image and applies it (images may
/// differ in size); one warning names the sizes it does not divide.
pub(crate) fn downscale_each(
    source: &Path,
    images: Vec<Image>,
    downscale: u32,
    warnings: &mut Vec<String>,
) -> Result<Vec<Image>, DatasetError> {
    let mut cropped: Vec<(u32, u32)> = Vec::new();
    for img in &images {
        let (w, h) = (img.width, img.height);
        if downscale == 0 || w / downscale == 0 || h / downscale == 0 {
            return Err(DatasetError::Downscale {
                factor: downscale,
                width: w,
                height: h,
            });
        }
        if downscale > 1 && (w % downscale != 0 || h % downscale != 0) && !cropped.contains(&(w, h))
        {
            cropped.push((w, h));
        }
    }
    if !cropped.is_empty() {
        let sizes: Vec<String> = cropped
            .iter()
            .map(|(w, h)| {
                format!(
                    "{w}x{h} -> {}x{}",
                    w / downscale * downscale,
                    h / downscale * downscale
                )
            })
            .collect();
        let what = if cropped.len() == 1 {
            format!("the {}x{} images", cropped[0].0, cropped[0].1)
        } else {
            "some images".to_string()
        };
        warn(
            warnings,
            format!(
                "{}: downscale {downscale} does not divide {what}; they are cropped (right and bottom) before downscaling ({})",
                source.display(),
                sizes.join(", ")
            ),
        );
    }
    Ok(if downscale == 1 {
        images
    } else {
        images.into_iter().map(|i| i.downscale(downscale)).collect()
    })
}

/// `k` for the same camera imaging `width x height` pixels (a resized copy
/// of its image): focal lengths and principal point scaled per axis.
pub(crate) fn resize_intrinsics(k: &Intrinsics, width: u32, height: u32) -> Intrinsics {
    let sx = width as f32 / k.width as f32;
    let sy = height as f32 / k.height as f32;
    Intrinsics {
        width,
        height,
        fx: k.fx * sx,
        fy: k.fy * sy,
        cx: k.cx * sx,
        cy: k.cy * sy,
        distortion: k.distortion,
    }
}

/// The indices of `split` among `n` frames in their order: every
/// [`NGP_HOLDOUT_EVERY`]-th (0, 8, 16, ...) is held out as Val and Test (the
/// same frames), the rest is Train. An empty split is an error naming
/// `path`; `what` says what the `n` frames are.
pub(crate) fn holdout(
    n: usize,
    split: Split,
    path: &Path,
    what: &str,
) -> Result<Vec<usize>, DatasetError> {
    let held = |i: &usize| i.is_multiple_of(NGP_HOLDOUT_EVERY);
    let picked: Vec<usize> = (0..n)
        .filter(|i| held(i) != (split == Split::Train))
        .collect();
    if picked.is_empty() {
        return Err(DatasetError::EmptySplit {
            path: path.to_path_buf(),
            split,
            reason: format!(
                "{what}; every {NGP_HOLDOUT_EVERY}th (from the first) is held out as val/test, the rest is train"
            ),
        });
    }
    Ok(picked)
}

/// A real capture's split, loaded: what [`capture_dataset`] assembles.
pub(crate) struct Capture {
    pub format: Format,
    pub split: Split,
    /// The file (or model folder) it was read from.
    pub source: PathBuf,
    /// The description's first part (format, file, counts).
    pub what: String,
    /// The images folder, and `Some(N)` when it is the `images_N` copies.
    pub folder: PathBuf,
    pub copies: Option<u32>,
    pub frames: Vec<Frame>,
    pub points: Vec<SparsePoint>,
    pub warnings: Vec<String>,
}

/// The [`Dataset`] of a normalised capture: scene box, cascades, kind,
/// transform and NDC from `norm`, sizes the largest frame's, and the
/// description with the image folder and the normalisation's summary.
pub(crate) fn capture_dataset(c: Capture, norm: &Normalization, downscale: u32) -> Dataset {
    let width = c.frames.iter().map(|f| f.image.width).max().unwrap_or(0);
    let height = c.frames.iter().map(|f| f.image.height).max().unwrap_or(0);
    let scaled = match c.copies {
        Some(f) => format!(" (the {f}x copies)"),
        None if downscale > 1 => format!(" (downscaled {downscale}x at load)"),
        None => String::new(),
    };
    Dataset {
        format: c.format,
        split: c.split,
        source: c.source,
        description: format!(
            "{}, images from {}{scaled}; {}",
            c.what,
            c.folder.display(),
            norm.summary
        ),
        frames: c.frames,
        aabb: norm.aabb,
        cascades: norm.cascades,
        kind: norm.kind,
        transform: norm.transform,
        points: c.points,
        ndc: norm.ndc,
        background: [1.0; 3],
        width,
        height,
        downscale,
        warnings: c.warnings,
        background_points: Vec::new(),
    }
}

/// Records a warning and prints it on stderr, once per process: the
/// splits of a dataset are read from the same files (an Instant-NGP capture's
/// train, val and test frames from one `transforms.json`), so loading three
/// of them would otherwise print a file's warning three times. Every
/// dataset still records it in its `warnings`.
pub(crate) fn warn(warnings: &mut Vec<String>, message: String) {
    if first_time(&message) {
        eprintln!("warning: {message}");
    }
    warnings.push(message);
}

/// Whether this process sees `message` for the first time.
fn first_time(message: &str) -> bool {
    static SEEN: std::sync::Mutex<Option<std::collections::HashSet<String>>> =
        std::sync::Mutex::new(None);
    let mut seen = SEEN.lock().unwrap_or_else(|e| e.into_inner());
    seen.get_or_insert_with(Default::default)
        .insert(message.to_string())
}

#[cfg(test)]
mod tests {
    /// A warning prints once per process, and every dataset still records it.
    #[test]
    fn a_warning_prints_once_and_is_recorded_each_time() {
        let message = "vknerf data test: a warning seen twice".to_string();
        assert!(super::first_time(&message));
        assert!(!super::first_time(&message));
        assert!(super::first_time("vknerf data test: another warning"));
        let (mut a, mut b) = (Vec::new(), Vec::new());
        super::warn(&mut a, "vknerf data test: recorded twice".into());
        super::warn(&mut b, "vknerf data test: recorded twice".into());
        assert_eq!(a, b);
        assert_eq!(a.len(), 1);
    }
}
