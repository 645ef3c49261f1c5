//! Renders the built-in [`Scene`] into a posed NeRF-synthetic ("Blender")
//! dataset, so everything trains and tests with no download.
//!
//! Layout of the output folder:
//! - `transforms_train.json`, `transforms_val.json`, `transforms_test.json`:
//!   `camera_angle_x` ([`CAMERA_ANGLE_X`]), `scene_aabb` (vknerf's extension
//!   key, `[-1, 1]^3`), and per frame `file_path` (`./train/r_3`, no
//!   extension, as in the original), `depth_file_path` and
//!   `transform_matrix` (camera-to-world, OpenGL convention). The matrix
//!   entries are f32 values written exactly (as f64), so a loader gets
//!   bit-identical cameras.
//! - `train/r_<i>.png`, ...: 8-bit RGBA, straight alpha; alpha 0 where no
//!   surface is seen, fractional at edges (5 samples per pixel: the pixel
//!   centre and a rotated 2x2 grid, all weighted equally; colour is the
//!   average over the samples that hit).
//! - `depth/train/r_<i>.exr`, ...: one f32 channel `Z`, the **z-depth**
//!   (distance along the camera's -Z axis, not the ray length) of the
//!   surface hit by the ray through the pixel *centre*; **+infinity** where
//!   that ray hits nothing. A pixel's alpha is 0 exactly when none of its 5
//!   samples hit, so alpha 0 implies infinite depth, and alpha 255 implies a
//!   finite one.
//!
//! Cameras: on the sphere of radius [`CAMERA_RADIUS`] around the origin,
//! looking at the origin with world +Z up; azimuth uniform, 80 % of the
//! views above the equator (elevation 5 to 75 degrees, uniform by area) and
//! 20 % below (-30 to -5 degrees). Each split draws its own cameras from the
//! seed; train gets `views`, val and test `max(1, views / 4)` each.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use glam::Vec3;
use serde_json::json;

use super::{Ray, Scene};
use crate::data::{Aabb, Camera, Image, Intrinsics, Split};
use crate::error::{Error, Result};
use crate::io::write_atomic;
use crate::rng::Rng;

/// Horizontal field of view of the generated cameras, radians.
pub const CAMERA_ANGLE_X: f32 = 0.8;
/// Distance of the generated cameras from the origin.
pub const CAMERA_RADIUS: f32 = 4.0;
/// The scene box written into the generated dataset (`scene_aabb`).
pub const SCENE_AABB: Aabb = Aabb::new(Vec3::splat(-1.0), Vec3::splat(1.0));
/// Sub-pixel sample positions (offsets inside the pixel); the first is the
/// centre, whose ray also gives the depth.
pub const PIXEL_SAMPLES: [(f32, f32); 5] = [
    (0.5, 0.5),
    (0.375, 0.125),
    (0.875, 0.375),
    (0.125, 0.625),
    (0.625, 0.875),
];

/// What to generate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GenerateOptions {
    /// Train views; val and test get `max(1, views / 4)` each.
    pub views: usize,
    /// Image side in pixels (square images).
    pub size: u32,
    /// Seed of the camera poses.
    pub seed: u64,
}

impl Default for GenerateOptions {
    /// 100 train views (25 val, 25 test) at 128 x 128, seed 0.
    fn default() -> Self {
        GenerateOptions {
            views: 100,
            size: 128,
            seed: 0,
        }
    }
}

impl GenerateOptions {
    /// Number of views of a split.
    pub fn count(&self, split: Split) -> usize {
        match split {
            Split::Train => self.views,
            Split::Val | Split::Test => (self.views / 4).max(1),
        }
    }
}

/// What [`generate`] wrote.
#[derive(Debug, Clone)]
pub struct GeneratedScene {
    /// The output folder.
    pub dir: PathBuf,
    /// The scene rendered (the truth for geometry checks).
    pub scene: Scene,
    /// Views per split.
    pub train: usize,
    /// Views per split.
    pub val: usize,
    /// Views per split.
    pub test: usize,
    /// Image side in pixels.
    pub size: u32,
    /// The cameras' `camera_angle_x`.
    pub camera_angle_x: f32,
    /// The scene box written.
    pub aabb: Aabb,
    /// Every file written (JSON, PNG, EXR), in order.
    pub files: Vec<PathBuf>,
}

/// The cameras of one split, deterministic from `opts.seed`.
pub fn cameras(opts: &GenerateOptions, split: Split) -> Vec<Camera> {
    let stream = match split {
        Split::Train => 0x7472_6169_6e00_0000u64,
        Split::Val => 0x7661_6c00_0000_0000,
        Split::Test => 0x7465_7374_0000_0000,
    };
    let mut rng = Rng::new(opts.seed ^ stream);
    let k = Intrinsics::from_fov_x(opts.size, opts.size, CAMERA_ANGLE_X);
    (0..opts.count(split))
        .map(|_| {
            let lower = rng.f32() < 0.2;
            let (lo, hi) = if lower {
                (-30f32, -5f32)
            } else {
                (5f32, 75f32)
            };
            let z = rng.range(lo.to_radians().sin(), hi.to_radians().sin());
            let el = z.asin();
            let az = rng.range(0.0, std::f32::consts::TAU);
            let eye = CAMERA_RADIUS * Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            // The JSON stores these f32 entries as f64 (exact both ways), so
            // a loader gets these cameras bit for bit.
            Camera::look_at(k, eye, Vec3::ZERO, Vec3::Z)
        })
        .collect()
}

/// Renders one view: the RGBA image and the z-depth map (row-major,
/// +infinity where the centre ray misses).
pub fn render_view(scene: &Scene, camera: &Camera) -> (Image, Vec<f32>) {
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    let mut px = Vec::with_capacity(w as usize * h as usize * 4);
    let mut depth = Vec::with_capacity(w as usize * h as usize);
    let forward = camera.forward();
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0f32; 3];
            let mut hits = 0u32;
            for (k, &(sx, sy)) in PIXEL_SAMPLES.iter().enumerate() {
                let (o, d) = camera.ray(x as f32 + sx, y as f32 + sy);
                let ray = Ray { origin: o, dir: d };
                if k == 0 {
                    depth.push(match scene.intersect(&ray) {
                        Some(hit) => hit.t * d.dot(forward),
                        None => f32::INFINITY,
                    });
                }
                if let Some(c) = scene.shade(&ray) {
                    hits += 1;
                    for i in 0..3 {
                        sum[i] += c[i];
                    }
                }
            }
            if hits == 0 {
                px.extend_from_slice(&[0, 0, 0, 0]);
            } else {
                let q = |v: f32| (v * 255.0).round().clamp(0.0, 255.0) as u8;
                let n = hits as f32;
                px.extend_from_slice(&[
                    q(sum[0] / n),
                    q(sum[1] / n),
                    q(sum[2] / n),
                    q(n / PIXEL_SAMPLES.len() as f32),
                ]);
            }
        }
    }
    (Image::new(w, h, 4, px), depth)
}

/// Renders the built-in scene into `out` (created if needed) in the Blender
/// format; see the module documentation for the layout. Renders views in
/// parallel on every core; the output is the same bytes for the same options.
pub fn generate(out: &Path, opts: &GenerateOptions) -> Result<GeneratedScene> {
    if opts.views == 0 {
        return Err(Error::Invalid("generate: views must be at least 1".into()));
    }
    if opts.size == 0 || opts.size > 8192 {
        return Err(Error::Invalid(format!(
            "generate: size {} must be from 1 to 8192 pixels",
            opts.size
        )));
    }
    let scene = Scene::builtin();
    let splits = [Split::Train, Split::Val, Split::Test];
    let mut jobs = Vec::new();
    for split in splits {
        for (i, cam) in cameras(opts, split).into_iter().enumerate() {
            jobs.push((split, i, cam));
        }
    }
    let next = AtomicUsize::new(0);
    let failure: Mutex<Option<Error>> = Mutex::new(None);
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(jobs.len());
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| loop {
                let j = next.fetch_add(1, Ordering::Relaxed);
                if j >= jobs.len() || failure.lock().unwrap().is_some() {
                    break;
                }
                let (split, i, cam) = &jobs[j];
                let (img, depth) = render_view(&scene, cam);
                let r =
                    write_atomic(&out.join(image_rel(*split, *i)), &img.to_png()).and_then(|()| {
                        write_depth_exr(
                            &out.join(depth_rel(*split, *i)),
                            img.width,
                            img.height,
                            &depth,
                        )
                    });
                if let Err(e) = r {
                    failure.lock().unwrap().get_or_insert(e);
                    break;
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap() {
        return Err(e);
    }
    let mut files = Vec::new();
    for split in splits {
        let frames: Vec<_> = jobs
            .iter()
            .filter(|j| j.0 == split)
            .map(|(_, i, cam)| {
                files.push(out.join(image_rel(split, *i)));
                files.push(out.join(depth_rel(split, *i)));
                let rows = cam.transform_rows();
                let m: Vec<Vec<f64>> = rows
                    .iter()
                    .map(|r| r.iter().map(|&x| x as f64).collect())
                    .collect();
                json!({
                    "file_path": format!("./{}/r_{i}", split.name()),
                    "depth_file_path": format!("./{}", depth_rel(split, *i)),
                    "transform_matrix": m,
                })
            })
            .collect();
        let doc = json!({
            "camera_angle_x": CAMERA_ANGLE_X as f64,
            "scene_aabb": [SCENE_AABB.min.to_array().map(f64::from), SCENE_AABB.max.to_array().map(f64::from)],
            "generator": {
                "name": "vknerf built-in scene",
                "seed": opts.seed,
                "views": opts.views,
                "size": opts.size,
                "depth": "EXR channel Z: depth along the camera -Z axis of the pixel-centre ray's hit, +inf where it misses",
            },
            "frames": frames,
        });
        let text = serde_json::to_string_pretty(&doc).expect("JSON of plain values");
        let path = out.join(format!("transforms_{}.json", split.name()));
        write_atomic(&path, text.as_bytes())?;
        files.push(path);
    }
    Ok(GeneratedScene {
        dir: out.to_path_buf(),
        scene,
        train: opts.count(Split::Train),
        val: opts.count(Split::Val),
        test: opts.count(Split::Test),
        size: opts.size,
        camera_angle_x: CAMERA_ANGLE_X,
        aabb: SCENE_AABB,
        files,
    })
}

fn image_rel(split: Split, i: usize) -> String {
    format!("{}/r_{i}.png", split.name())
}

fn depth_rel(split: Split, i: usize) -> String {
    format!("depth/{}/r_{i}.exr", split.name())
}

/// Writes a one-channel (`Z`, f32) EXR, ZIP-compressed, atomically.
pub fn write_depth_exr(path: &Path, width: u32, height: u32, depth: &[f32]) -> Result<()> {
    use exr::prelude as ex;
    use exr::prelude::WritableImage;
    let w = width as usize;
    if depth.len() != w * height as usize {
        return Err(Error::Invalid(format!(
            "{}: depth buffer has {} values for {width}x{height}",
            path.display(),
            depth.len()
        )));
    }
    let channels = ex::SpecificChannels::build()
        .with_channel("Z")
        .with_pixel_fn(|p: ex::Vec2<usize>| (depth[p.y() * w + p.x()],));
    let layer = ex::Layer::new(
        (w, height as usize),
        ex::LayerAttributes::default(),
        ex::Encoding::SMALL_LOSSLESS,
        channels,
    );
    let image = ex::Image::from_layer(layer);
    let mut buf = std::io::Cursor::new(Vec::new());
    image
        .write()
        .non_parallel()
        .to_buffered(&mut buf)
        .map_err(|e| Error::Invalid(format!("{}: encoding EXR: {e}", path.display())))?;
    write_atomic(path, &buf.into_inner())
}

/// Reads a depth EXR written by [`write_depth_exr`] (channel `Z`):
/// `(width, height, row-major values)`.
pub fn read_depth_exr(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    use exr::prelude as ex;
    use exr::prelude::{ReadChannels, ReadLayers, ReadSpecificChannel};
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let image = ex::read()
        .no_deep_data()
        .largest_resolution_level()
        .specific_channels()
        .required("Z")
        .collect_pixels(
            |res: ex::Vec2<usize>, _: &(ex::ChannelDescription,)| {
                (res.width(), vec![0f32; res.width() * res.height()])
            },
            |s: &mut (usize, Vec<f32>), p: ex::Vec2<usize>, (z,): (f32,)| {
                s.1[p.y() * s.0 + p.x()] = z
            },
        )
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(|e| Error::Invalid(format!("{}: reading depth EXR: {e}", path.display())))?;
    let size = image.layer_data.size;
    let (_, values) = image.layer_data.channel_data.pixels;
    Ok((size.width() as u32, size.height() as u32, values))
}
