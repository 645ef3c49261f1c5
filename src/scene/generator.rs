//! Renders the built-in [`Scene`] into a posed NeRF-synthetic ("Blender")
//! dataset, so everything trains and tests with no download.
//!
//! Three layouts ([`SceneKind`], see [`super::layout`] for their geometry):
//! `object` (the default, [`generate`]: the objects alone on a transparent
//! background, seen from a sphere of cameras), `forward` (a forward-facing
//! rig in a room, as LLFF captures are) and `unbounded` (a 360-degree walk
//! around the objects on a ground under a sky), by [`generate_layout`].
//! Rendering ([`render`]: cameras, images, depth, bounds, in memory) is apart
//! from writing ([`write_blender`]), so other writers can take the views.
//!
//! Layout of the output folder:
//! - `transforms_train.json`, `transforms_val.json`, `transforms_test.json`:
//!   `camera_angle_x` ([`CAMERA_ANGLE_X`]), `scene_aabb` (vknerf's extension
//!   key: `[-1, 1]^3` for object, `[-1.5, 1.5]^3` for unbounded, the NDC box
//!   `[-1.5, 1.5] x [-1.5, 1.5] x [-1, 1]` for forward), and per frame
//!   `file_path` (`./train/r_3`, no extension, as in the original),
//!   `depth_file_path` and `transform_matrix` (camera-to-world, OpenGL
//!   convention). The matrix entries are f32 values written exactly (as
//!   f64), so a loader gets bit-identical cameras. The forward and unbounded
//!   layouts add vknerf's extension keys (object files have none of them, so
//!   they stay what they were): `scene_kind` (`"forward"` or
//!   `"unbounded"`), `cascades` (1 for forward, 5 for unbounded), for forward
//!   `ndc: {near, fx_ndc, fy_ndc}` (near 1, `fx / (W / 2)`, `fy / (H / 2)`),
//!   and per frame `bounds: [near, far]`, the least and greatest depth the
//!   view's pixel centres see (world units). A `generator` object records
//!   the options and, for those layouts, `scene_transform`, the similarity
//!   from the analytic scene's frame to the dataset's world.
//! - `train/r_<i>.png`, ...: 8-bit RGBA, straight alpha; alpha 0 where no
//!   surface is seen, fractional at edges (5 samples per pixel: the pixel
//!   centre and a rotated 2x2 grid, all weighted equally; colour is the
//!   average over the samples that hit). In the forward and unbounded
//!   layouts every ray meets a surface, so every pixel is opaque.
//! - `depth/train/r_<i>.exr`, ...: one f32 channel `Z`, the **z-depth**
//!   (distance along the camera's -Z axis, not the ray length) of the
//!   surface hit by the ray through the pixel *centre*; **+infinity** where
//!   that ray hits nothing. A pixel's alpha is 0 exactly when none of its 5
//!   samples hit, so alpha 0 implies infinite depth, and alpha 255 implies a
//!   finite one.
//!
//! Object cameras: on the sphere of radius [`CAMERA_RADIUS`] around the origin,
//! looking at the origin with world +Z up; azimuth uniform, 80 % of the
//! views above the equator (elevation 5 to 75 degrees, uniform by area) and
//! 20 % below (-30 to -5 degrees). Each split draws its own cameras from the
//! seed; train gets `views`, val and test `max(1, views / 4)` each.

use std::path::{Path, PathBuf};

use glam::Vec3;
use serde_json::json;

use super::{layout, motion, Hit, Ray, Scene};
use crate::data::blender::BACKGROUND_POINTS_FILE;
use crate::data::normalize::{Ndc, Normalization};
use crate::data::{
    parallel_map, Aabb, Camera, Image, Intrinsics, SceneKind, SceneTransform, Split,
};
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
#[derive(Debug, Clone, PartialEq)]
pub struct GenerateOptions {
    /// Train views; val and test get `max(1, views / 4)` each. With
    /// `motion`, the time steps: test gets the validation rig at every 4th,
    /// val at those halfway between ([`motion::steps`]).
    pub views: usize,
    /// Image side in pixels (square images).
    pub size: u32,
    /// Seed of the camera poses (and, with `motion`, of the background
    /// points).
    pub seed: u64,
    /// The moving scene's amplitude ([`motion`]; `vknerf generate --motion`
    /// is 1, `--motion-amplitude A` is `A`, from 0 to
    /// [`motion::MAX_AMPLITUDE`]), or `None` for the static scene. `Some(0.0)`
    /// is the static scene written as a moving one (times, the validation
    /// rig, background points): the control.
    pub motion: Option<f32>,
    /// Shiny materials ([`Scene::shiny`]; `vknerf generate --specular`): the
    /// same geometry and depth, a stronger, tighter highlight on every
    /// surface. Static scenes only.
    pub specular: bool,
}

impl Default for GenerateOptions {
    /// 100 train views (25 val, 25 test) at 128 x 128, seed 0, static,
    /// the default materials.
    fn default() -> Self {
        GenerateOptions {
            views: 100,
            size: 128,
            seed: 0,
            motion: None,
            specular: false,
        }
    }
}

impl GenerateOptions {
    /// Number of views of a split.
    pub fn count(&self, split: Split) -> usize {
        if self.motion.is_some() {
            return motion::steps(self.views, split).len();
        }
        match split {
            Split::Train => self.views,
            Split::Val | Split::Test => (self.views / 4).max(1),
        }
    }
}

/// What [`generate`] and [`generate_layout`] wrote.
#[derive(Debug, Clone)]
pub struct GeneratedScene {
    /// The output folder.
    pub dir: PathBuf,
    /// The scene rendered (the truth for geometry checks), in its own frame:
    /// `transform` takes it into the dataset's world ([`Self::intersect`]).
    pub scene: Scene,
    /// The layout.
    pub kind: SceneKind,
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
    /// Occupancy-grid cascades (5 for unbounded, else 1).
    pub cascades: u32,
    /// NDC parameters (forward only).
    pub ndc: Option<Ndc>,
    /// From the scene's frame to the dataset's world (identity but for
    /// forward).
    pub transform: SceneTransform,
    /// Every file written (JSON, PNG, EXR), in order.
    pub files: Vec<PathBuf>,
    /// The moving scene's amplitude ([`GenerateOptions::motion`]); `None`
    /// for a static scene.
    pub motion: Option<f32>,
    /// The static background points written (`background_points.npy`,
    /// Nerfies' `points.npy`), dataset world; empty for a static scene.
    pub background_points: Vec<Vec3>,
}

impl GeneratedScene {
    /// The first surface a world-space ray meets (`t`, point and normal in
    /// the dataset's world); for a moving scene, at its rest pose (`t = 0`).
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        intersect_placed(&self.scene, &self.transform, ray)
    }

    /// The true scene at capture time `time` (a frame's [`Frame::time`],
    /// `[0, 1]`), in its own frame: [`Scene::at_time`] for a moving scene,
    /// the scene itself for a static one.
    ///
    /// [`Frame::time`]: crate::data::Frame::time
    pub fn scene_at(&self, time: f32) -> Scene {
        match self.motion {
            Some(a) => Scene::at_time(time as f64, a as f64),
            None => self.scene.clone(),
        }
    }

    /// The first surface a world-space ray meets at capture time `time`
    /// ([`Self::scene_at`]), in the dataset's world.
    pub fn intersect_at(&self, ray: &Ray, time: f32) -> Option<Hit> {
        intersect_placed(&self.scene_at(time), &self.transform, ray)
    }
}

/// The first hit of the world ray `ray` on `scene` placed by `t`.
fn intersect_placed(scene: &Scene, t: &SceneTransform, ray: &Ray) -> Option<Hit> {
    if t.is_identity() {
        return scene.intersect(ray);
    }
    let r = t.rotation_matrix();
    let local = Ray {
        origin: t.to_capture(ray.origin),
        dir: r.transpose() * ray.dir,
    };
    let hit = scene.intersect(&local)?;
    Some(Hit {
        t: hit.t * t.scale,
        point: t.to_world(hit.point),
        normal: r * hit.normal,
        ..hit
    })
}

/// The random stream of one split's cameras, from the seed.
pub(crate) fn split_rng(seed: u64, split: Split) -> Rng {
    let stream = match split {
        Split::Train => 0x7472_6169_6e00_0000u64,
        Split::Val => 0x7661_6c00_0000_0000,
        Split::Test => 0x7465_7374_0000_0000,
    };
    Rng::new(seed ^ stream)
}

/// The cameras of one split of the object layout, deterministic from
/// `opts.seed` ([`layout::cameras`] gives every layout's).
pub fn cameras(opts: &GenerateOptions, split: Split) -> Vec<Camera> {
    let mut rng = split_rng(opts.seed, split);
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

/// One rendered view, in the dataset's world.
#[derive(Debug, Clone)]
pub struct RenderedView {
    /// Its split.
    pub split: Split,
    /// Its index in the split.
    pub index: usize,
    /// The camera (dataset world).
    pub camera: Camera,
    /// 8-bit RGBA, straight alpha.
    pub image: Image,
    /// z-depth (world units along the camera's -Z axis) of each pixel
    /// centre's hit, row-major, +infinity where it misses.
    pub depth: Vec<f32>,
    /// The least and greatest finite value of `depth` (`None` when the view
    /// sees nothing).
    pub bounds: Option<[f32; 2]>,
    /// The capture time of a moving scene's view ([`motion::step_time`]),
    /// `None` for a static scene.
    pub time: Option<f32>,
    /// Its time step (the train frame index it shares its instant with), for
    /// a moving scene.
    pub step: Option<usize>,
}

/// A layout's views rendered into memory, before any writer (the Blender
/// one is [`write_blender`]).
#[derive(Debug, Clone)]
pub struct Rendered {
    /// What was asked.
    pub options: GenerateOptions,
    /// The analytic scene, in its own frame (the truth for geometry checks).
    pub scene: Scene,
    /// The dataset's world: the layout (`kind`), the similarity from the
    /// scene's frame to it (identity but for forward), the box, cascades and
    /// NDC.
    pub placement: Normalization,
    /// The cameras' `camera_angle_x`.
    pub camera_angle_x: f32,
    /// Every view: train, then val, then test, each in index order.
    pub views: Vec<RenderedView>,
    /// The static background points of a moving scene
    /// ([`motion::background_points`], dataset world); empty for a static
    /// scene.
    pub background_points: Vec<Vec3>,
}

impl Rendered {
    /// The views of one split, in index order.
    pub fn split(&self, split: Split) -> impl Iterator<Item = &RenderedView> {
        self.views.iter().filter(move |v| v.split == split)
    }
}

/// Renders the layout `kind`'s splits into memory (views in parallel on
/// every core; 8 bytes a pixel: the default 150 views of 128 x 128 take
/// 20 MB), in the dataset's world; see the module documentation. The same
/// options give the same views.
pub fn render(opts: &GenerateOptions, kind: SceneKind) -> Result<Rendered> {
    if opts.views == 0 {
        return Err(Error::Invalid("generate: views must be at least 1".into()));
    }
    if opts.size == 0 || opts.size > 8192 {
        return Err(Error::Invalid(format!(
            "generate: size {} must be from 1 to 8192 pixels",
            opts.size
        )));
    }
    if let Some(a) = opts.motion {
        motion::check_amplitude(a)?;
        if kind != SceneKind::Object {
            return Err(Error::Invalid(format!(
                "generate: the moving scene (--motion) has the object layout only, not {kind}"
            )));
        }
    }
    if opts.specular && opts.motion.is_some() {
        return Err(Error::Invalid(
            "generate: --specular is for the static scene; drop --motion or --specular".into(),
        ));
    }
    let mut scene = layout::scene(kind);
    if opts.specular {
        scene = scene.shiny();
    }
    let mut jobs = Vec::new();
    let mut steps = Vec::new();
    for split in [Split::Train, Split::Val, Split::Test] {
        if opts.motion.is_some() {
            for (i, (cam, step)) in motion::cameras(opts, split).into_iter().enumerate() {
                jobs.push((split, i, cam));
                steps.push(Some(step));
            }
        } else {
            for (i, cam) in layout::cameras(kind, opts, split).into_iter().enumerate() {
                jobs.push((split, i, cam));
                steps.push(None);
            }
        }
    }
    let times: Vec<Option<f32>> = steps
        .iter()
        .map(|s| s.map(|i| motion::step_time(i, opts.views)))
        .collect();
    let work: Vec<_> = jobs.iter().zip(&times).collect();
    let images = parallel_map(&work, |((_, _, cam), time)| {
        Ok::<_, Error>(match (opts.motion, time) {
            (Some(a), Some(t)) => render_view(&Scene::at_time(*t as f64, a as f64), cam),
            _ => render_view(&scene, cam),
        })
    })?;
    let bounds: Vec<Option<[f32; 2]>> = images
        .iter()
        .map(|(_, depth)| {
            let finite = depth.iter().copied().filter(|z| z.is_finite());
            let near = finite.clone().fold(f32::INFINITY, f32::min);
            let far = finite.fold(f32::NEG_INFINITY, f32::max);
            (near <= far).then_some([near, far])
        })
        .collect();
    let c2w: Vec<_> = jobs.iter().map(|j| j.2.c2w).collect();
    let k = jobs[0].2.intrinsics;
    let ndc_focal = (
        k.fx / (0.5 * k.width as f32),
        k.fy / (0.5 * k.height as f32),
    );
    let placement = layout::place(kind, &c2w, &bounds, ndc_focal);
    let t = placement.transform;
    let views = jobs
        .into_iter()
        .zip(images)
        .zip(bounds)
        .zip(times.into_iter().zip(steps))
        .map(
            |((((split, index, camera), (image, mut depth)), bounds), (time, step))| {
                if t.is_identity() {
                    // The cameras as drawn, bit for bit.
                    return RenderedView {
                        split,
                        index,
                        camera,
                        image,
                        depth,
                        bounds,
                        time,
                        step,
                    };
                }
                // The similarity keeps the camera's axes unit, so z-depths scale.
                depth.iter_mut().for_each(|z| *z *= t.scale);
                RenderedView {
                    split,
                    index,
                    camera: Camera::new(camera.intrinsics, t.c2w_to_world(&camera.c2w)),
                    image,
                    depth,
                    bounds: bounds.map(|b| b.map(|z| z * t.scale)),
                    time,
                    step,
                }
            },
        )
        .collect();
    let background_points = match opts.motion {
        Some(a) => motion::background_points(a as f64, opts.seed, motion::BACKGROUND_POINTS)
            .into_iter()
            .map(|p| t.to_world(p))
            .collect(),
        None => Vec::new(),
    };
    Ok(Rendered {
        options: opts.clone(),
        scene,
        placement,
        camera_angle_x: CAMERA_ANGLE_X,
        views,
        background_points,
    })
}

/// Writes `rendered` into `out` (created if needed) in the Blender format
/// (files in parallel); see the module documentation. Returns every file
/// written: per split its images and depth maps, then its JSON.
pub fn write_blender(out: &Path, rendered: &Rendered) -> Result<Vec<PathBuf>> {
    parallel_map(&rendered.views, |v| {
        write_atomic(&out.join(image_rel(v.split, v.index)), &v.image.to_png())?;
        write_depth_exr(
            &out.join(depth_rel(v.split, v.index)),
            v.image.width,
            v.image.height,
            &v.depth,
        )
    })?;
    let p = &rendered.placement;
    let layered = p.kind != SceneKind::Object;
    let opts = &rendered.options;
    let mut files = Vec::new();
    for split in [Split::Train, Split::Val, Split::Test] {
        let frames: Vec<_> = rendered
            .split(split)
            .map(|v| {
                let i = v.index;
                files.push(out.join(image_rel(split, i)));
                files.push(out.join(depth_rel(split, i)));
                let rows = v.camera.transform_rows();
                let m: Vec<Vec<f64>> = rows
                    .iter()
                    .map(|r| r.iter().map(|&x| x as f64).collect())
                    .collect();
                let mut frame = json!({
                    "file_path": format!("./{}/r_{i}", split.name()),
                    "depth_file_path": format!("./{}", depth_rel(split, i)),
                    "transform_matrix": m,
                });
                if let (true, Some(b)) = (layered, v.bounds) {
                    frame["bounds"] = json!(b.map(f64::from));
                }
                if let Some(t) = v.time {
                    frame["time"] = json!(t as f64);
                }
                frame
            })
            .collect();
        let mut doc = json!({
            "camera_angle_x": rendered.camera_angle_x as f64,
            "scene_aabb": [p.aabb.min.to_array().map(f64::from), p.aabb.max.to_array().map(f64::from)],
            "generator": {
                "name": "vknerf built-in scene",
                "seed": opts.seed,
                "views": opts.views,
                "size": opts.size,
                "depth": "EXR channel Z: depth along the camera -Z axis of the pixel-centre ray's hit, +inf where it misses",
            },
            "frames": frames,
        });
        if layered {
            doc["scene_kind"] = json!(p.kind.name());
            doc["cascades"] = json!(p.cascades);
            if let Some(ndc) = p.ndc {
                doc["ndc"] = json!({
                    "near": ndc.near as f64,
                    "fx_ndc": ndc.fx_ndc as f64,
                    "fy_ndc": ndc.fy_ndc as f64,
                });
            }
            let g = &mut doc["generator"];
            g["layout"] = json!(p.kind.name());
            g["placement"] = json!(p.summary);
            g["scene_transform"] = json!(p.transform);
            g["bounds"] = json!("per frame: the least and greatest finite depth of the view");
        }
        if let Some(a) = opts.motion {
            doc["generator"]["motion"] = json!({
                "amplitude": a as f64,
                "time": "per frame: the capture time, train frame i of N at i / (N - 1); val and test: the validation rig at train instants",
                "background_points": BACKGROUND_POINTS_FILE,
            });
        }
        let text = serde_json::to_string_pretty(&doc).expect("JSON of plain values");
        let path = out.join(format!("transforms_{}.json", split.name()));
        write_atomic(&path, text.as_bytes())?;
        files.push(path);
    }
    if opts.motion.is_some() {
        let path = out.join(BACKGROUND_POINTS_FILE);
        write_points_npy(&path, &rendered.background_points)?;
        files.push(path);
    }
    Ok(files)
}

/// Writes `points` as a float32 `[P, 3]` `.npy` file, atomically.
pub fn write_points_npy(path: &Path, points: &[Vec3]) -> Result<()> {
    let data: Vec<f32> = points.iter().flat_map(|p| p.to_array()).collect();
    write_atomic(
        path,
        &crate::data::npy::encode_f32_2d(points.len(), 3, &data),
    )
}

/// Renders the built-in scene into `out` (created if needed) in the Blender
/// format, in the object layout; see the module documentation.
pub fn generate(out: &Path, opts: &GenerateOptions) -> Result<GeneratedScene> {
    generate_layout(out, opts, SceneKind::Object)
}

/// Renders the layout `kind` ([`render`]) and writes it into `out` in the
/// Blender format ([`write_blender`]); the output is the same bytes for the
/// same options.
pub fn generate_layout(
    out: &Path,
    opts: &GenerateOptions,
    kind: SceneKind,
) -> Result<GeneratedScene> {
    let rendered = render(opts, kind)?;
    let files = write_blender(out, &rendered)?;
    Ok(generated(out, opts, rendered, files))
}

/// What a writer of `rendered` into `out` (the `files`) reports.
pub(crate) fn generated(
    out: &Path,
    opts: &GenerateOptions,
    rendered: Rendered,
    files: Vec<PathBuf>,
) -> GeneratedScene {
    let p = rendered.placement;
    GeneratedScene {
        dir: out.to_path_buf(),
        scene: rendered.scene,
        kind: p.kind,
        train: opts.count(Split::Train),
        val: opts.count(Split::Val),
        test: opts.count(Split::Test),
        size: opts.size,
        camera_angle_x: rendered.camera_angle_x,
        aabb: p.aabb,
        cascades: p.cascades,
        ndc: p.ndc,
        transform: p.transform,
        files,
        motion: opts.motion,
        background_points: rendered.background_points,
    }
}

pub(crate) fn image_rel(split: Split, i: usize) -> String {
    format!("{}/r_{i}.png", split.name())
}

fn depth_rel(split: Split, i: usize) -> String {
    format!("depth/{}/r_{i}.exr", split.name())
}

/// Writes a one-channel (`Z`, f32) EXR, ZIP-compressed, atomically.
pub fn write_depth_exr(path: &Path, width: u32, height: u32, depth: &[f32]) -> Result<()> {
    write_atomic(path, &depth_exr_bytes(path, width, height, depth)?)
}

/// The bytes [`write_depth_exr`] writes (`path` names the file in errors).
pub fn depth_exr_bytes(path: &Path, width: u32, height: u32, depth: &[f32]) -> Result<Vec<u8>> {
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
    Ok(buf.into_inner())
}

/// Reads a depth EXR written by [`write_depth_exr`] (channel `Z`):
/// `(width, height, row-major values)`.
pub fn read_depth_exr(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_depth_exr(path, &bytes)
}

/// Decodes the bytes of a depth EXR (`path` names it in errors): a size
/// over [`crate::data::images::MAX_IMAGE_SIDE`] a side is refused before
/// the depth buffer is allocated.
pub fn parse_depth_exr(path: &Path, bytes: &[u8]) -> Result<(u32, u32, Vec<f32>)> {
    use exr::prelude as ex;
    use exr::prelude::{ReadChannels, ReadLayers, ReadSpecificChannel};
    let max = crate::data::images::MAX_IMAGE_SIDE as usize;
    // The header first: a declared size over the limit is refused before
    // the decoder sizes its tables and buffers by it.
    let meta = exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false)
        .map_err(|e| Error::Invalid(format!("{}: reading depth EXR: {e}", path.display())))?;
    for h in meta.headers.iter() {
        let size = h.layer_size;
        if size.width() > max || size.height() > max {
            return Err(Error::Invalid(format!(
                "{}: field `dataWindow`: the depth EXR declares {} x {} pixels; vknerf reads \
                 at most {max} a side",
                path.display(),
                size.width(),
                size.height()
            )));
        }
    }
    let image = ex::read()
        .no_deep_data()
        .largest_resolution_level()
        .specific_channels()
        .required("Z")
        .collect_pixels(
            |res: ex::Vec2<usize>, _: &(ex::ChannelDescription,)| {
                // Too large: an empty buffer, refused below.
                let n = if res.width() <= max && res.height() <= max {
                    res.width() * res.height()
                } else {
                    0
                };
                (res.width(), vec![0f32; n])
            },
            |s: &mut (usize, Vec<f32>), p: ex::Vec2<usize>, (z,): (f32,)| {
                if let Some(v) = s.1.get_mut(p.y() * s.0 + p.x()) {
                    *v = z;
                }
            },
        )
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(|e| Error::Invalid(format!("{}: reading depth EXR: {e}", path.display())))?;
    let size = image.layer_data.size;
    let (_, values) = image.layer_data.channel_data.pixels;
    if values.len() != size.width() * size.height() {
        return Err(Error::Invalid(format!(
            "{}: field `dataWindow`: the depth EXR declares {} x {} pixels; vknerf reads at most \
             {max} a side",
            path.display(),
            size.width(),
            size.height()
        )));
    }
    Ok((size.width() as u32, size.height() as u32, values))
}
