//! The generated scene in the real-capture formats: a COLMAP sparse model
//! (text or binary) or LLFF's `poses_bounds.npy`, beside the rendered
//! images, so the loaders of real captures are tested end to end on a scene
//! whose truth is known.
//!
//! [`generate_as`] renders with [`generate`] (the Blender writer, into a
//! staging folder it removes afterwards), reads the cameras back from that
//! output, and lays out `out` as a capture of that format:
//! - `images/<split>_<i>.png`: the rendered views of every split (RGBA, as
//!   the Blender writer renders them; the loaders composite them on white),
//!   named so that their name order is train, val, test... sorted (`test_`,
//!   `train_`, `val_`);
//! - `depth/<split>_<i>.exr`: each view's exact z-depth (one channel `Z`,
//!   +infinity where the pixel-centre ray misses, as in the Blender layout);
//! - COLMAP: `sparse/0/cameras.{txt,bin}` (a `PINHOLE` camera per image, or
//!   one shared), `images.{txt,bin}` (poses, and each image's keypoints: the
//!   exact projections of the points it sees), `points3D.{txt,bin}`:
//!   [`GeneratedFormat::points`] points drawn on the true surfaces
//!   ([`Scene::sample_surface`]), each kept when at least two views see it
//!   unoccluded (the ray from the camera centre hits the scene first at the
//!   point, and the point projects inside the image), coloured as the first
//!   of them sees it, with reprojection error 0;
//! - LLFF: `poses_bounds.npy` with each view's near and far bound the
//!   smallest and largest finite depth of its depth map (from the scene's
//!   box when the view sees nothing).
//!
//! The capture's coordinates are the generated scene's world, so a loader's
//! `transform.c2w_to_capture` gives back the Blender copy's cameras.
//!
//! **Nerfies** ([`SceneFormat::Nerfies`], the moving scene only, object
//! layout: [`super::motion`]): rendered directly (no staging), ids
//! `cam0_<step>` (the train camera at time step `step`, five digits) and
//! `cam1_<step>` (the validation rig); `train_ids` every `cam0_`, `val_ids`
//! the rig at the Blender copy's **test** steps (every 4th: Nerfies' val and
//! test split are the same, so both load as the Blender test split; the
//! Blender val steps are not written). `metadata.json`: `warp_id` =
//! `appearance_id` = the time step (what the Blender loader derives from the
//! times), `camera_id` 0 or 1, `time`. `camera/<id>.json` the exact cameras;
//! `scene.json`: scale 1, centre 0 (the scene frame is the generator's
//! world), `near` / `far` the least and greatest depth seen (times 0.9 and
//! 1.5), and vknerf's `scene_aabb` (`[-1, 1]^3`), `scene_kind` (`object`),
//! `cascades` (1); `rgb/1x/<id>.png` (RGBA), `depth/1x/<id>.exr` and
//! `points.npy` (the static background points, float32 `[P, 3]`).

use std::path::{Path, PathBuf};

use glam::Vec3;

use super::generator::{generated, read_depth_exr, render, write_depth_exr};
use super::{generate_layout, GenerateOptions, GeneratedScene, Ray};
use crate::data::colmap::{
    ColmapCamera, ColmapImage, ColmapModel, ColmapPoint, Observation, TrackElement,
};
use crate::data::llff::{write_poses_bounds, LlffView};
use crate::data::nerfies::{
    write_nerfies_files, NerfiesCamera, NerfiesFiles, NerfiesMetadata, NerfiesScene,
};
use crate::data::{load_blender, Camera, SceneKind, Split};
use crate::error::{Error, Result};
use crate::rng::Rng;

/// The format `vknerf generate` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneFormat {
    /// NeRF-synthetic (the generator's own layout).
    Blender,
    /// A COLMAP model in text files.
    ColmapText,
    /// A COLMAP model in binary files.
    ColmapBinary,
    /// LLFF's `poses_bounds.npy`.
    Llff,
    /// Nerfies' layout (`dataset.json`, `metadata.json`, `camera/*.json`,
    /// `rgb/1x/*.png`): the moving scene only ([`GenerateOptions::motion`]).
    Nerfies,
}

impl SceneFormat {
    /// `"blender"`, `"colmap-text"`, `"colmap-bin"`, `"llff"` or
    /// `"nerfies"` (as `vknerf generate --format` takes it).
    pub fn name(self) -> &'static str {
        match self {
            SceneFormat::Blender => "blender",
            SceneFormat::ColmapText => "colmap-text",
            SceneFormat::ColmapBinary => "colmap-bin",
            SceneFormat::Llff => "llff",
            SceneFormat::Nerfies => "nerfies",
        }
    }
}

impl std::str::FromStr for SceneFormat {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "blender" => Ok(SceneFormat::Blender),
            "colmap-text" => Ok(SceneFormat::ColmapText),
            "colmap-bin" => Ok(SceneFormat::ColmapBinary),
            "llff" => Ok(SceneFormat::Llff),
            "nerfies" => Ok(SceneFormat::Nerfies),
            _ => Err(format!(
                "unknown format '{s}' (blender, colmap-text, colmap-bin, llff or nerfies)"
            )),
        }
    }
}

/// How [`generate_as`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GeneratedFormat {
    /// The format.
    pub format: SceneFormat,
    /// COLMAP: one camera for every image instead of a camera per image.
    pub shared_camera: bool,
    /// COLMAP: surface points drawn (those fewer than two views see are
    /// dropped).
    pub points: usize,
    /// The layout rendered (`vknerf generate --layout`).
    pub layout: SceneKind,
}

impl GeneratedFormat {
    /// `format` with a camera per image and 4000 points drawn.
    pub fn new(format: SceneFormat) -> Self {
        GeneratedFormat {
            format,
            shared_camera: false,
            points: 4000,
            layout: SceneKind::Object,
        }
    }
}

/// One rendered view, moved into the capture layout.
struct View {
    name: String,
    camera: Camera,
    depth: PathBuf,
}

/// Renders the built-in scene into `out` in `how.format` (see the module
/// documentation). `out/images` must not hold files already.
pub fn generate_as(
    out: &Path,
    opts: &GenerateOptions,
    how: &GeneratedFormat,
) -> Result<GeneratedScene> {
    if how.format == SceneFormat::Blender {
        return generate_layout(out, opts, how.layout);
    }
    if how.format == SceneFormat::Nerfies {
        return generate_nerfies(out, opts, how.layout);
    }
    let images_dir = out.join("images");
    if std::fs::read_dir(&images_dir).is_ok_and(|mut d| d.next().is_some()) {
        return Err(Error::Invalid(format!(
            "{}: already holds files; generate into an empty folder",
            images_dir.display()
        )));
    }
    let staging = out.join(".vknerf-generate");
    let _ = std::fs::remove_dir_all(&staging);
    let mut g = generate_layout(&staging, opts, how.layout)?;
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| Error::Io { path, source }
    };
    let mut views = Vec::new();
    for split in Split::ALL {
        let d = load_blender(&staging, split, 1)?;
        let width = d.frames.len().saturating_sub(1).to_string().len().max(3);
        for (i, f) in d.frames.iter().enumerate() {
            let name = format!("{}_{i:0width$}", split.name());
            let image = images_dir.join(format!("{name}.png"));
            let depth = out.join("depth").join(format!("{name}.exr"));
            for (from, to) in [(Some(&f.file), &image), (f.depth_file.as_ref(), &depth)] {
                let from = from.ok_or_else(|| {
                    Error::Invalid(format!(
                        "{}: a frame without a depth file",
                        staging.display()
                    ))
                })?;
                let parent = to.parent().expect("a file in a folder");
                std::fs::create_dir_all(parent).map_err(io(parent))?;
                std::fs::rename(from, to).map_err(io(to))?;
            }
            views.push(View {
                name: format!("{name}.png"),
                camera: f.camera,
                depth,
            });
        }
    }
    views.sort_by(|a, b| a.name.cmp(&b.name));
    let mut files: Vec<PathBuf> = views
        .iter()
        .flat_map(|v| [images_dir.join(&v.name), v.depth.clone()])
        .collect();
    match how.format {
        SceneFormat::ColmapText | SceneFormat::ColmapBinary => {
            let model = colmap_model(&g, &views, how, opts.seed);
            let dir = out.join("sparse").join("0");
            files.extend(if how.format == SceneFormat::ColmapText {
                model.write_text(&dir)?
            } else {
                model.write_binary(&dir)?
            });
        }
        SceneFormat::Llff => {
            let mut rows = Vec::with_capacity(views.len());
            for v in &views {
                let (_, _, depth) = read_depth_exr(&v.depth)?;
                let finite = depth.iter().copied().filter(|d| d.is_finite());
                let (near, far) =
                    finite.fold((f32::INFINITY, 0f32), |(n, f), d| (n.min(d), f.max(d)));
                let bounds = if near.is_finite() && far > near {
                    [near as f64, far as f64]
                } else {
                    box_bounds(&g, &v.camera)
                };
                let k = v.camera.intrinsics;
                rows.push(LlffView {
                    c2w: v.camera.c2w,
                    height: k.height as f64,
                    width: k.width as f64,
                    focal: k.fx as f64,
                    bounds,
                });
            }
            let path = out.join("poses_bounds.npy");
            write_poses_bounds(&path, &rows)?;
            files.push(path);
        }
        SceneFormat::Blender | SceneFormat::Nerfies => unreachable!("handled above"),
    }
    std::fs::remove_dir_all(&staging).map_err(io(&staging))?;
    g.dir = out.to_path_buf();
    g.files = files;
    Ok(g)
}

/// Near and far depth of the scene's box seen from `camera` (a view that
/// sees no surface).
fn box_bounds(g: &GeneratedScene, camera: &Camera) -> [f64; 2] {
    let b = g.scene.bounds();
    let d = camera.z_depth(g.transform.to_world(b.center())) as f64;
    let r = 0.5 * (b.size().length() * g.transform.scale) as f64;
    [(d - r).max(1e-3), (d + r).max(2e-3)]
}

/// The COLMAP model of `views`: cameras, posed images with their keypoints,
/// and the surface points they see.
fn colmap_model(
    g: &GeneratedScene,
    views: &[View],
    how: &GeneratedFormat,
    seed: u64,
) -> ColmapModel {
    let mut model = ColmapModel::default();
    for (i, v) in views.iter().enumerate() {
        let id = i as u32 + 1;
        let camera_id = if how.shared_camera { 1 } else { id };
        if !how.shared_camera || i == 0 {
            model.cameras.push(ColmapCamera::from_intrinsics(
                camera_id,
                &v.camera.intrinsics,
            ));
        }
        model
            .images
            .push(ColmapImage::from_c2w(id, camera_id, &v.name, &v.camera.c2w));
    }
    let mut rng = Rng::new(seed ^ 0x706f_696e_7473_3344);
    for local in g.scene.sample_surface(how.points, &mut rng) {
        let p = g.transform.to_world(local);
        let seen: Vec<(usize, glam::Vec2)> = views
            .iter()
            .enumerate()
            .filter_map(|(i, v)| visible(g, &v.camera, p).map(|px| (i, px)))
            .collect();
        if seen.len() < 2 {
            continue;
        }
        let first = g.transform.to_capture(views[seen[0].0].camera.origin());
        let rgb = g
            .scene
            .shade(&Ray {
                origin: first,
                dir: local - first,
            })
            .unwrap_or([0.0; 3])
            .map(|c| (c * 255.0).round().clamp(0.0, 255.0) as u8);
        let id = model.points3d.len() as u64 + 1;
        let mut track = Vec::with_capacity(seen.len());
        for (i, px) in seen {
            let img = &mut model.images[i];
            track.push(TrackElement {
                image_id: img.id,
                point2d_idx: img.points2d.len() as u32,
            });
            img.points2d.push(Observation {
                x: px.x as f64,
                y: px.y as f64,
                point3d_id: Some(id),
            });
        }
        model.points3d.push(ColmapPoint {
            id,
            xyz: p.as_dvec3().to_array(),
            rgb,
            error: 0.0,
            track,
        });
    }
    model
}

/// Where `camera` sees the surface point `p` (its pixel position), or `None`
/// when `p` projects outside the image or another surface hides it.
fn visible(g: &GeneratedScene, camera: &Camera, p: Vec3) -> Option<glam::Vec2> {
    let px = camera.project(p)?;
    let k = camera.intrinsics;
    if !(px.x >= 0.0 && px.y >= 0.0 && px.x < k.width as f32 && px.y < k.height as f32) {
        return None;
    }
    let o = camera.origin();
    let dist = (p - o).length();
    let hit = g.intersect(&Ray {
        origin: o,
        dir: (p - o).normalize(),
    })?;
    ((hit.t - dist).abs() <= 1e-4 * dist.max(1.0)).then_some(px)
}

/// Renders the moving scene and writes it in Nerfies' layout (see the module
/// documentation).
fn generate_nerfies(
    out: &Path,
    opts: &GenerateOptions,
    layout: SceneKind,
) -> Result<GeneratedScene> {
    if opts.motion.is_none() {
        return Err(Error::Invalid(
            "generate: --format nerfies writes the moving scene: add --motion (or \
             --motion-amplitude 0 for the static scene with times)"
                .into(),
        ));
    }
    let rendered = render(opts, layout)?;
    let id = |v: &crate::scene::RenderedView| {
        let step = v.step.expect("a moving scene's view has its time step");
        match v.split {
            Split::Train => format!("cam0_{step:05}"),
            _ => format!("cam1_{step:05}"),
        }
    };
    let kept: Vec<_> = rendered
        .views
        .iter()
        .filter(|v| v.split != Split::Val)
        .collect();
    crate::data::parallel_map(&kept, |v| {
        let name = id(v);
        crate::io::write_atomic(&out.join(format!("rgb/1x/{name}.png")), &v.image.to_png())?;
        write_depth_exr(
            &out.join(format!("depth/1x/{name}.exr")),
            v.image.width,
            v.image.height,
            &v.depth,
        )
    })?;
    let mut files: Vec<PathBuf> = kept
        .iter()
        .flat_map(|v| {
            let name = id(v);
            [
                out.join(format!("rgb/1x/{name}.png")),
                out.join(format!("depth/1x/{name}.exr")),
            ]
        })
        .collect();
    let (near, far) = kept
        .iter()
        .filter_map(|v| v.bounds)
        .fold((f32::INFINITY, 0f32), |(n, f), b| {
            (n.min(b[0]), f.max(b[1]))
        });
    let (near, far) = if near < far {
        (0.9 * near as f64, 1.5 * far as f64)
    } else {
        (0.1, 2.0 * crate::scene::generator::CAMERA_RADIUS as f64)
    };
    let p = &rendered.placement;
    let items = kept
        .iter()
        .map(|v| {
            let step = v.step.expect("a moving scene's view has its time step") as u32;
            (
                id(v),
                NerfiesMetadata {
                    warp_id: step,
                    appearance_id: step,
                    camera_id: u32::from(v.split != Split::Train),
                    time: v.time,
                },
                NerfiesCamera::from_camera(&v.camera),
            )
        })
        .collect::<Vec<_>>();
    let ids: Vec<String> = items.iter().map(|i| i.0.clone()).collect();
    let nerfies = NerfiesFiles {
        train_ids: ids
            .iter()
            .filter(|i| i.starts_with("cam0_"))
            .cloned()
            .collect(),
        val_ids: ids
            .iter()
            .filter(|i| i.starts_with("cam1_"))
            .cloned()
            .collect(),
        ids,
        items,
        scene: NerfiesScene {
            scale: 1.0,
            center: [0.0; 3],
            near,
            far,
            aabb: Some(p.aabb),
            kind: Some(p.kind),
            cascades: Some(p.cascades),
        },
        points: rendered.background_points.clone(),
    };
    files.extend(write_nerfies_files(out, &nerfies)?);
    let n_val = nerfies.val_ids.len();
    let mut g = generated(out, opts, rendered, files);
    g.val = n_val;
    g.test = n_val;
    Ok(g)
}
