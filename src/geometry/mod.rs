//! Geometry out of a trained field: depth maps, point clouds and meshes,
//! and their accuracy against known geometry.
//!
//! - [`points`]: expected and median depth per pixel, back-projection of
//!   confident pixels, voxel thinning, statistical outlier removal.
//! - [`field_mesh`]: density on a lattice (device kernel
//!   `glsl/density_grid.comp` + the field's density network), the
//!   isosurface ([`marching`]), vertex colours from the field.
//! - [`files`]: PLY (binary or ASCII) and OBJ, written atomically, and
//!   readers for them.
//! - [`accuracy`]: depth RMSE / AbsRel, Chamfer distance and F-score.
//! - [`raster`]: a CPU z-buffer rasterizer for mesh previews.
//!
//! The functions below are what `vknerf export` and `vknerf geometry-eval`
//! call.

pub mod accuracy;
pub mod field_mesh;
pub mod files;
pub mod knn;
pub mod marching;
pub mod points;
pub mod raster;

use std::path::Path;

use serde::Serialize;

use crate::data::Dataset;
use crate::error::{Error, Result};
use crate::nerf::trainer::Trainer;
use crate::vk::Context;
use accuracy::{DepthErrors, SurfaceErrors};
use marching::Mesh;
use points::{DepthKind, PointCloud};

/// How a point cloud is made.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PointOptions {
    /// Frames (indices into the dataset) to back-project; `None`: all.
    pub views: Option<Vec<usize>>,
    /// Which depth to back-project.
    pub kind: DepthKind,
    /// Pixels below this opacity are background (default 0.95).
    pub min_opacity: f32,
    /// Voxel side for thinning (scene units); `None` keeps every pixel's point.
    pub voxel: Option<f32>,
    /// Neighbours of the statistical outlier filter (0 disables it).
    pub knn: usize,
    /// A point whose mean neighbour distance exceeds `mean + std_ratio * std`
    /// is dropped.
    pub std_ratio: f32,
}

impl Default for PointOptions {
    fn default() -> Self {
        PointOptions {
            views: None,
            kind: DepthKind::Median,
            min_opacity: 0.95,
            voxel: None,
            knn: 16,
            std_ratio: 2.0,
        }
    }
}

/// The frames `views` names (all when `None`), checked against the dataset.
pub fn select_views(dataset: &Dataset, views: Option<&[usize]>) -> Result<Vec<usize>> {
    select_of(
        dataset.frames.len(),
        views,
        &dataset.source.display().to_string(),
    )
}

/// `views` (all of `0..n` when `None`), checked against `n` frames of `what`.
pub fn select_of(n: usize, views: Option<&[usize]>, what: &str) -> Result<Vec<usize>> {
    match views {
        None => Ok((0..n).collect()),
        Some(v) => {
            if let Some(&bad) = v.iter().find(|&&i| i >= n) {
                return Err(Error::Invalid(format!(
                    "views: frame {bad} does not exist ({what} has {n} frames)"
                )));
            }
            Ok(v.to_vec())
        }
    }
}

/// A point cloud from `dataset`'s views rendered by `trainer`: back-projected,
/// optionally thinned, floaters removed.
pub fn point_cloud(
    trainer: &Trainer<'_>,
    dataset: &Dataset,
    opts: &PointOptions,
) -> Result<PointCloud> {
    let cameras: Vec<crate::data::Camera> = dataset.frames.iter().map(|f| f.camera).collect();
    let views = select_views(dataset, opts.views.as_deref())?;
    let opts = PointOptions {
        views: Some(views),
        ..opts.clone()
    };
    point_cloud_from(trainer, &cameras, dataset.background, &opts)
}

/// A point cloud from `cameras` (those `opts.views` names, all when `None`)
/// rendered by `trainer` over `background`.
pub fn point_cloud_from(
    trainer: &Trainer<'_>,
    cameras: &[crate::data::Camera],
    background: [f32; 3],
    opts: &PointOptions,
) -> Result<PointCloud> {
    if !(0.0..=1.0).contains(&opts.min_opacity) {
        return Err(Error::Invalid(format!(
            "points: min_opacity {} must lie in [0, 1]",
            opts.min_opacity
        )));
    }
    let mut cloud = PointCloud::default();
    for i in select_of(cameras.len(), opts.views.as_deref(), "the camera list")? {
        let camera = &cameras[i];
        let r = trainer.render(camera, background)?;
        cloud.extend(points::back_project(
            camera,
            &r,
            background,
            opts.kind,
            opts.min_opacity,
        ));
    }
    if let Some(v) = opts.voxel.filter(|&v| v > 0.0) {
        cloud = points::voxel_downsample(&cloud, v);
    }
    if opts.knn > 0 {
        points::remove_outliers(&mut cloud, opts.knn, opts.std_ratio);
    }
    Ok(cloud)
}

/// How a mesh is made.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeshOptions {
    /// Lattice points along the box's longest side.
    pub resolution: u32,
    /// The density (sigma, per scene unit) of the surface.
    pub threshold: f32,
}

impl Default for MeshOptions {
    fn default() -> Self {
        MeshOptions {
            resolution: 128,
            threshold: DEFAULT_DENSITY_THRESHOLD,
        }
    }
}

/// Default isosurface density. Inside a trained surface sigma is in the
/// hundreds; at 10 per unit a 1/100-unit step is still only 10% opaque, so
/// this sits at the surface's outer edge without catching thin haze.
pub const DEFAULT_DENSITY_THRESHOLD: f32 = 10.0;

/// The density isosurface of `trainer`'s field over its scene box, coloured.
/// A forward-facing scene's field lives in NDC: its mesh is mapped back to
/// the world (`nerf::scene::ndc_to_world`).
pub fn mesh(ctx: &Context, trainer: &Trainer<'_>, opts: &MeshOptions) -> Result<Mesh> {
    let mut mesh = field_mesh::extract_mesh(
        ctx,
        &trainer.field,
        &trainer.aabb,
        opts.resolution,
        opts.threshold,
    )?;
    if let Some(ndc) = &trainer.scene.ndc {
        for v in &mut mesh.vertices {
            *v = crate::nerf::scene::ndc_to_world(ndc, *v);
        }
    }
    Ok(mesh)
}

/// Writes `cloud` as PLY.
pub fn write_points(path: &Path, cloud: &PointCloud, format: files::PlyFormat) -> Result<()> {
    files::write_ply(path, &cloud.positions, &cloud.colors, &[], format)
}

/// Writes `mesh` as PLY or OBJ, chosen by the extension (`.ply`, `.obj`).
pub fn write_mesh(path: &Path, mesh: &Mesh, format: files::PlyFormat) -> Result<()> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("obj") => files::write_obj(path, mesh),
        Some("ply") => {
            files::write_ply(path, &mesh.vertices, &mesh.colors, &mesh.triangles, format)
        }
        _ => Err(Error::Invalid(format!(
            "{}: a mesh is written as .ply or .obj",
            path.display()
        ))),
    }
}

/// Depth errors of `trainer`'s views of `dataset` against the exact depth
/// files its frames name (z-depth, `+inf` for background), both foreground
/// where the render's opacity is at least `min_opacity`.
pub fn depth_errors(
    trainer: &dyn crate::nerf::model::Model,
    dataset: &Dataset,
    kind: DepthKind,
    min_opacity: f32,
) -> Result<DepthErrors> {
    let mut views = Vec::new();
    for frame in &dataset.frames {
        let Some(file) = &frame.depth_file else {
            return Err(Error::Invalid(format!(
                "{}: frame {} names no depth_file_path, so there is no exact depth to compare with",
                dataset.source.display(),
                frame.file.display()
            )));
        };
        let (w, h, truth) = crate::scene::read_depth_exr(file)?;
        let k = &frame.camera.intrinsics;
        if (w, h) != (k.width, k.height) {
            return Err(Error::Invalid(format!(
                "{}: depth is {w}x{h}, the view {}x{} (load the dataset at downscale 1)",
                file.display(),
                k.width,
                k.height
            )));
        }
        let at = trainer.frame_of(frame)?;
        let r = trainer.render_at(&frame.camera, dataset.background, at)?;
        let ray = points::ray_depth(&r, kind, min_opacity);
        let z = points::ray_to_z_depth(&frame.camera, &ray);
        views.push(DepthErrors::of(&z, &truth));
    }
    Ok(DepthErrors::pool(&views))
}

/// Accuracy of one trained field on the built-in generated scene.
#[derive(Debug, Clone, Serialize)]
pub struct GeometryReport {
    /// Held-out depth, expected depth.
    pub depth_expected: DepthErrors,
    /// Held-out depth, median depth.
    pub depth_median: DepthErrors,
    /// The point cloud against the visible true surface.
    pub points: SurfaceErrors,
    /// The mesh (points sampled on it) against the visible true surface.
    pub mesh: SurfaceErrors,
    /// Mesh size.
    pub mesh_vertices: usize,
    /// Mesh size.
    pub mesh_triangles: usize,
    /// The F-score threshold as a share of the true surfaces' box diagonal.
    pub threshold_of_diagonal: f64,
}

/// Samples drawn on each surface for Chamfer / F-score.
pub const SURFACE_SAMPLES: usize = 20_000;

/// Chamfer / F-score of `cloud` and `mesh` against the built-in scene's
/// surfaces visible from `cameras` ([`accuracy::visible_surface_points`]),
/// threshold `tau_share` of the scene's box diagonal, and the depth errors
/// of `held_out`'s views.
pub fn evaluate_on_builtin_scene(
    trainer: &Trainer<'_>,
    held_out: &Dataset,
    cameras: &[crate::data::Camera],
    cloud: &PointCloud,
    mesh: &Mesh,
    tau_share: f64,
) -> Result<GeometryReport> {
    let scene = crate::scene::Scene::builtin();
    let mut rng = crate::rng::Rng::new(0x6765_6f6d);
    let truth = accuracy::visible_surface_points(&scene, cameras, SURFACE_SAMPLES, &mut rng);
    let b = scene.bounds();
    let tau = (tau_share * (b.max - b.min).length() as f64) as f32;
    let on_mesh = accuracy::sample_mesh(mesh, SURFACE_SAMPLES, &mut rng);
    Ok(GeometryReport {
        depth_expected: depth_errors(trainer, held_out, DepthKind::Expected, 0.5)?,
        depth_median: depth_errors(trainer, held_out, DepthKind::Median, 0.5)?,
        points: SurfaceErrors::of(&cloud.positions, &truth, tau),
        mesh: SurfaceErrors::of(&on_mesh, &truth, tau),
        mesh_vertices: mesh.vertices.len(),
        mesh_triangles: mesh.triangles.len(),
        threshold_of_diagonal: tau_share,
    })
}

/// Rasterizes `mesh` from `camera` ([`raster::rasterize`], light from above
/// the camera's left shoulder, white background) into an 8-bit PNG, the
/// image `width` pixels wide (the camera's intrinsics scaled; `None`: as is).
pub fn write_mesh_preview(
    path: &Path,
    mesh: &Mesh,
    camera: &crate::data::Camera,
    width: Option<u32>,
) -> Result<()> {
    let mut cam = *camera;
    if let Some(w) = width.filter(|&w| w > 0) {
        cam.intrinsics = cam.intrinsics.scaled_to_width(w);
    }
    let light = cam.rotation() * glam::Vec3::new(-0.4, 0.6, 0.7);
    let img = raster::rasterize(mesh, &cam, light, [1.0; 3]);
    crate::eval::output::write_png_rgb(path, img.width, img.height, &img.rgb)
}

/// What [`geometry_eval`] does.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GeometryEvalOptions {
    /// Training frames to back-project.
    pub views: Vec<usize>,
    /// The mesh.
    pub mesh: MeshOptions,
    /// F-score threshold as a share of the true surfaces' box diagonal.
    pub tau_share: f64,
}

/// The whole accuracy run on the built-in generated scene: the point cloud
/// from `train`'s chosen views (default [`PointOptions`]), the mesh, both
/// written into `out` (`points.ply`, `mesh.ply`, `mesh.obj`, `mesh.png` seen
/// from the first test view), then [`evaluate_on_builtin_scene`] with the
/// training cameras defining the visible surface and `test` the held-out
/// depth.
pub fn geometry_eval(
    ctx: &Context,
    trainer: &Trainer<'_>,
    train: &Dataset,
    test: &Dataset,
    opts: &GeometryEvalOptions,
    out: &Path,
) -> Result<GeometryReport> {
    let cloud = point_cloud(
        trainer,
        train,
        &PointOptions {
            views: Some(opts.views.clone()),
            ..PointOptions::default()
        },
    )?;
    write_points(&out.join("points.ply"), &cloud, files::PlyFormat::Binary)?;
    let m = mesh(ctx, trainer, &opts.mesh)?;
    write_mesh(&out.join("mesh.ply"), &m, files::PlyFormat::Binary)?;
    write_mesh(&out.join("mesh.obj"), &m, files::PlyFormat::Binary)?;
    if let Some(frame) = test.frames.first() {
        write_mesh_preview(&out.join("mesh.png"), &m, &frame.camera, Some(320))?;
    }
    let cameras: Vec<crate::data::Camera> = train.frames.iter().map(|f| f.camera).collect();
    evaluate_on_builtin_scene(trainer, test, &cameras, &cloud, &m, opts.tau_share)
}
