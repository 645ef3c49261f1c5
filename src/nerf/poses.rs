//! Camera pose refinement (`vknerf train --refine-poses`), as nerfstudio's
//! camera optimiser (SO3xR3) and BARF (Lin et al. 2021): each training
//! camera gets a learned correction `(omega, tau)`; its training rays are
//! corrected on the device ([`crate::kernels::pose_refine`]: `o' = o + tau`,
//! `d' = exp(omega) d`), and the corrections are optimised with Adam
//! together with the field, their gradient taken from the hash grid's
//! position gradient of every sample (not through the colour network's view
//! direction input: the geometry carries the pose, and the direction
//! gradient would pass through the SH encoding's backward, which the field
//! does not compute).
//!
//! The refined cameras are in the model's frame, which may drift as a whole
//! from the given one (nothing pins the gauge). Renders and held-out views
//! (given in the dataset's frame) go through the similarity that aligns the
//! refined training cameras' centres onto the given ones (Umeyama /
//! Horn: rotation, translation and scale), inverted ([`PoseRefinement::to_model`]).
//! The same alignment, onto the true poses, is how [`pose_error`] scores a
//! refinement (BARF's protocol). See `docs/pose_refinement.md`.

use glam::{Mat3, Quat, Vec3};

use crate::config::PoseRefineConfig;
use crate::data::camera::Camera;
use crate::error::{Error, Result};
use crate::kernels::adam::Adam;
use crate::kernels::pose_refine::{PoseRays, PoseRefine, PoseSampleBuffers, POSE_PARAMS};
use crate::nerf::field::ParamGroup;
use crate::oracle::adam::AdamConfig;
use crate::oracle::se3_warp::se3_exp;
use crate::vk::{Buffer, Context, Recorder};

/// A camera's pose correction applied on the host: `[exp(omega) R | t + tau]`
/// (what [`crate::oracle::pose_refine::pose_refine_ray`] does to its rays).
pub fn refine_camera(camera: &Camera, correction: &[f32]) -> Camera {
    let f = |i: usize| correction[i] as f64;
    let (rot, _) = se3_exp([f(0), f(1), f(2)], [0.0; 3]);
    // Row-major rows to glam's columns.
    let r = Mat3::from_cols_array_2d(&rot.map(|row| row.map(|x| x as f32))).transpose();
    let rotation = r * camera.rotation();
    let origin = camera.origin() + Vec3::new(correction[3], correction[4], correction[5]);
    Camera {
        intrinsics: camera.intrinsics,
        c2w: crate::data::camera::pose(rotation, origin),
    }
}

/// A similarity `x -> scale rotation x + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Rotation.
    pub rotation: Mat3,
    /// Uniform scale.
    pub scale: f32,
    /// Translation.
    pub translation: Vec3,
}

impl Similarity {
    /// The identity.
    pub const IDENTITY: Similarity = Similarity {
        rotation: Mat3::IDENTITY,
        scale: 1.0,
        translation: Vec3::ZERO,
    };

    /// The image of point `p`.
    pub fn apply(&self, p: Vec3) -> Vec3 {
        self.scale * (self.rotation * p) + self.translation
    }

    /// The inverse similarity.
    pub fn inverse(&self) -> Similarity {
        let rt = self.rotation.transpose();
        Similarity {
            rotation: rt,
            scale: 1.0 / self.scale,
            translation: -(rt * self.translation) / self.scale,
        }
    }

    /// `camera` moved by the similarity: its centre mapped, its axes rotated.
    pub fn apply_camera(&self, camera: &Camera) -> Camera {
        let r = self.rotation * camera.rotation();
        Camera {
            intrinsics: camera.intrinsics,
            c2w: crate::data::camera::pose(r, self.apply(camera.origin())),
        }
    }
}

/// The eigenvector of the largest eigenvalue of the symmetric 4x4 `a`
/// (cyclic Jacobi rotations until the off-diagonal vanishes), in f64.
fn largest_eigenvector(mut a: [[f64; 4]; 4]) -> [f64; 4] {
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        if off < 1e-30 {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                for (k, (apk, aqk)) in rp.into_iter().zip(rq).enumerate() {
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    let best = (0..4)
        .max_by(|&i, &j| a[i][i].total_cmp(&a[j][j]))
        .unwrap_or(0);
    [v[0][best], v[1][best], v[2][best], v[3][best]]
}

/// The similarity that best maps the points `from` onto `to` in least
/// squares (Umeyama 1991; the rotation by Horn's quaternion method), or the
/// identity for fewer than 3 points or points that all coincide.
pub fn align_similarity(from: &[Vec3], to: &[Vec3]) -> Similarity {
    let n = from.len().min(to.len());
    if n < 3 {
        return Similarity::IDENTITY;
    }
    let mean = |p: &[Vec3]| p[..n].iter().map(|v| v.as_dvec3()).sum::<glam::DVec3>() / n as f64;
    let (ma, mb) = (mean(from), mean(to));
    let mut s = [[0.0f64; 3]; 3];
    let mut var_a = 0.0;
    for (a, b) in from[..n].iter().zip(&to[..n]) {
        let a = (a.as_dvec3() - ma).to_array();
        let b = (b.as_dvec3() - mb).to_array();
        for (row, ai) in s.iter_mut().zip(a) {
            for (x, bj) in row.iter_mut().zip(b) {
                *x += ai * bj;
            }
            var_a += ai * ai;
        }
    }
    if var_a < 1e-20 {
        return Similarity::IDENTITY;
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let q = largest_eigenvector([
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ]);
    let quat = Quat::from_xyzw(q[1] as f32, q[2] as f32, q[3] as f32, q[0] as f32).normalize();
    let rotation = Mat3::from_quat(quat);
    let rd = glam::DMat3::from_quat(glam::DQuat::from_xyzw(q[1], q[2], q[3], q[0]).normalize());
    // Umeyama's scale: sum b . R a over sum |a|^2.
    let mut num = 0.0;
    for (a, b) in from[..n].iter().zip(&to[..n]) {
        num += (b.as_dvec3() - mb).dot(rd * (a.as_dvec3() - ma));
    }
    let scale = (num / var_a).max(1e-12);
    let translation = (mb - scale * (rd * ma)).as_vec3();
    Similarity {
        rotation,
        scale: scale as f32,
        translation,
    }
}

/// How far cameras are from reference ones, after aligning their centres
/// onto the reference's ([`align_similarity`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PoseError {
    /// Mean rotation error, degrees.
    pub rotation_degrees: f64,
    /// Mean translation error, percent of each reference camera's distance
    /// to the scene's centre.
    pub translation_percent: f64,
    /// Largest rotation error, degrees.
    pub max_rotation_degrees: f64,
    /// Largest translation error, percent.
    pub max_translation_percent: f64,
}

/// The error of `cameras` against `reference` (the same cameras, in
/// order), after the similarity that aligns their centres onto the
/// reference's; translations in percent of each reference camera's
/// distance to `centre` (the scene box's). An error when the counts differ.
pub fn pose_error(cameras: &[Camera], reference: &[Camera], centre: Vec3) -> Result<PoseError> {
    if cameras.len() != reference.len() || cameras.is_empty() {
        return Err(Error::Invalid(format!(
            "pose error: {} cameras against {} reference cameras; pass the same training views",
            cameras.len(),
            reference.len()
        )));
    }
    let from: Vec<Vec3> = cameras.iter().map(Camera::origin).collect();
    let to: Vec<Vec3> = reference.iter().map(Camera::origin).collect();
    let sim = align_similarity(&from, &to);
    let (mut rot, mut trans, mut max_rot, mut max_trans) = (0.0, 0.0, 0f64, 0f64);
    for (c, r) in cameras.iter().zip(reference) {
        let aligned = sim.apply_camera(c);
        let delta = r.rotation().transpose() * aligned.rotation();
        let cos = ((delta.x_axis.x + delta.y_axis.y + delta.z_axis.z - 1.0) as f64 / 2.0)
            .clamp(-1.0, 1.0);
        let deg = cos.acos().to_degrees();
        let dist = (r.origin() - centre).length().max(1e-6) as f64;
        let pct = 100.0 * (aligned.origin() - r.origin()).length() as f64 / dist;
        rot += deg;
        trans += pct;
        max_rot = max_rot.max(deg);
        max_trans = max_trans.max(pct);
    }
    let n = cameras.len() as f64;
    Ok(PoseError {
        rotation_degrees: rot / n,
        translation_percent: trans / n,
        max_rotation_degrees: max_rot,
        max_translation_percent: max_trans,
    })
}

/// The trainer's pose refinement: the corrections (a parameter group,
/// `[C, 6]`), the cameras they correct, the kernels and the rays' buffers
/// before correction.
pub struct PoseRefinement {
    /// Its configuration.
    pub config: PoseRefineConfig,
    kernels: PoseRefine,
    adam: Adam,
    /// `[C, 6]` f32: `(omega, tau)` per training camera, zero at the start.
    pub corrections: ParamGroup,
    /// The given training cameras (the dataset's, in its frame).
    given: Vec<Camera>,
    /// `[R, 3]` f32: the ray batch's origins before correction.
    pub raw_origin: Buffer,
    /// `[R, 3]` f32: the ray batch's directions before correction.
    pub raw_direction: Buffer,
    ray_grads: Buffer,
}

impl PoseRefinement {
    /// Zero corrections of `config.cameras` cameras, for batches of up to
    /// `max_rays` rays; `cameras` are the given training cameras where there
    /// are as many (a model built over another split, to evaluate, gets
    /// them from its checkpoint: [`Self::set_given`]).
    pub fn new(
        ctx: &Context,
        config: PoseRefineConfig,
        cameras: &[Camera],
        max_rays: u32,
    ) -> Result<Self> {
        config.validate()?;
        let given = if cameras.len() == config.cameras as usize {
            cameras.to_vec()
        } else {
            Vec::new()
        };
        let r = max_rays.max(1) as u64;
        Ok(PoseRefinement {
            config,
            kernels: PoseRefine::new(ctx)?,
            adam: Adam::new(ctx)?,
            corrections: ParamGroup::new(
                ctx,
                "pose corrections",
                &vec![0.0; POSE_PARAMS * config.cameras as usize],
            )?,
            given,
            raw_origin: ctx.create_buffer("ray origin (given pose)", 12 * r)?,
            raw_direction: ctx.create_buffer("ray direction (given pose)", 12 * r)?,
            ray_grads: ctx.create_buffer("pose ray grads", 4 * POSE_PARAMS as u64 * r)?,
        })
    }

    /// Records the correction of `n_rays` rays of the batch (`pixel`: their
    /// images), from [`Self::raw_origin`] / [`Self::raw_direction`] into
    /// `origin` and `direction`.
    pub fn record_apply<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        pixel: &'a Buffer,
        (origin, direction): (&'a Buffer, &'a Buffer),
        n_rays: u32,
    ) -> Result<()> {
        self.kernels.record_forward(
            rec,
            &self.corrections.values,
            &PoseRays {
                pixel,
                origin: &self.raw_origin,
                direction: &self.raw_direction,
            },
            (origin, direction),
            n_rays,
        )
    }

    /// Records the corrections' gradient (from the samples' position
    /// gradient `samples.d_positions`) and their Adam step (1-based `step`,
    /// `base`'s betas and epsilon at [`PoseRefineConfig::rate`], no L2).
    pub fn record_backward_and_step<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        pixel: &'a Buffer,
        samples: &PoseSampleBuffers<'a>,
        n_rays: u32,
        (base, step): (&AdamConfig, u32),
    ) -> Result<()> {
        let g = &self.corrections;
        self.kernels.record_backward(
            rec,
            &g.values,
            &PoseRays {
                pixel,
                origin: &self.raw_origin,
                direction: &self.raw_direction,
            },
            samples,
            &self.ray_grads,
            &g.grads,
            n_rays,
        )?;
        let cfg = AdamConfig {
            learning_rate: self.config.rate(step),
            l2_reg: 0.0,
            ..*base
        };
        self.adam
            .record(rec, &cfg, step, 1.0, g.len, &g.values, &g.grads, &g.m, &g.v)
    }

    /// The given training cameras (empty where they are not known yet).
    pub fn given(&self) -> &[Camera] {
        &self.given
    }

    /// Sets the given training cameras (a checkpoint's stored scene's), as
    /// many as the model refines.
    pub fn set_given(&mut self, cameras: &[Camera]) -> Result<()> {
        self.check_cameras(cameras.len())?;
        self.given = cameras.to_vec();
        Ok(())
    }

    /// An error unless `n` is the number of cameras the model refines.
    pub fn check_cameras(&self, n: usize) -> Result<()> {
        if n != self.config.cameras as usize {
            return Err(Error::Invalid(format!(
                "pose refinement: the model refines {} training cameras, this dataset has {n} \
                 training images; train on the split the model was built for",
                self.config.cameras
            )));
        }
        Ok(())
    }

    /// The corrections, `[C, 6]` (read back).
    pub fn download(&self, ctx: &Context) -> Result<Vec<f32>> {
        ctx.download(&self.corrections.values)
    }

    /// The refined training cameras, in the model's frame.
    pub fn refined(&self, ctx: &Context) -> Result<Vec<Camera>> {
        self.check_cameras(self.given.len())?;
        let c = self.download(ctx)?;
        Ok(self
            .given
            .iter()
            .zip(c.chunks_exact(POSE_PARAMS))
            .map(|(cam, k)| refine_camera(cam, k))
            .collect())
    }

    /// The similarity from the dataset's frame to the model's: the inverse
    /// of the one aligning the refined cameras' centres onto the given
    /// ones'. Held-out and rendered cameras go through it.
    pub fn to_model(&self, ctx: &Context) -> Result<Similarity> {
        let refined: Vec<Vec3> = self.refined(ctx)?.iter().map(Camera::origin).collect();
        let given: Vec<Vec3> = self.given.iter().map(Camera::origin).collect();
        Ok(align_similarity(&refined, &given).inverse())
    }

    /// The refined training cameras aligned into the dataset's frame (what
    /// `refined_transforms.json` holds).
    pub fn refined_in_dataset_frame(&self, ctx: &Context) -> Result<Vec<Camera>> {
        let refined = self.refined(ctx)?;
        let from: Vec<Vec3> = refined.iter().map(Camera::origin).collect();
        let to: Vec<Vec3> = self.given.iter().map(Camera::origin).collect();
        let sim = align_similarity(&from, &to);
        Ok(refined.iter().map(|c| sim.apply_camera(c)).collect())
    }
}

/// Writes `cameras` (a dataset's training views, in order, with `files`
/// their images' paths as the dataset's `file_path` names them) as a
/// Blender `transforms.json`: `camera_angle_x` from the first camera (it
/// does not change with `--downscale`), then each frame's `file_path` and
/// 4x4 camera-to-world `transform_matrix`.
pub fn write_transforms(
    path: &std::path::Path,
    cameras: &[Camera],
    files: &[String],
) -> Result<()> {
    let first = cameras
        .first()
        .ok_or_else(|| Error::Invalid("refined transforms: no cameras".into()))?;
    let k = &first.intrinsics;
    let angle_x = 2.0 * (0.5 * k.width as f32 / k.fx).atan();
    let frames: Vec<serde_json::Value> = cameras
        .iter()
        .zip(files)
        .map(|(c, f)| {
            let rows: Vec<[f32; 4]> = (0..4).map(|i| c.c2w.row(i).to_array()).collect();
            serde_json::json!({ "file_path": f, "transform_matrix": rows })
        })
        .collect();
    let doc = serde_json::json!({ "camera_angle_x": angle_x, "frames": frames });
    let text = serde_json::to_string_pretty(&doc).expect("plain data");
    crate::io::write_atomic(path, text.as_bytes())
}

/// Parses `START,END` (`vknerf train --pose-window`): the steps of the
/// coarse-to-fine window, `START <= END`.
pub fn parse_window(text: &str) -> Result<[u32; 2]> {
    let bad = || {
        Error::Invalid(format!(
            "--pose-window {text}: give START,END, two step counts with START <= END \
             (0,0: no window), e.g. 10,100"
        ))
    };
    let (a, b) = text.split_once(',').ok_or_else(bad)?;
    let a: u32 = a.trim().parse().map_err(|_| bad())?;
    let b: u32 = b.trim().parse().map_err(|_| bad())?;
    if a > b {
        return Err(bad());
    }
    Ok([a, b])
}

/// After training a model that refines its poses: writes
/// `out/refined_transforms.json` (the refined training cameras aligned into
/// the dataset's frame, [`write_transforms`]) and, where the true poses are
/// known (`truth`: a dataset trained with `--perturb-poses`), scores the
/// given and the refined cameras against them ([`pose_error`]), prints both
/// and returns them as the `pose_refinement` entry of `metrics.json`.
/// `None` for a model that does not refine its poses and has no truth.
pub fn report(
    model: &dyn crate::nerf::model::Model,
    dataset: &crate::data::Dataset,
    truth: Option<&[Camera]>,
    out: &std::path::Path,
) -> Result<Option<serde_json::Value>> {
    let refined = model.refined_cameras()?;
    let centre = crate::data::scene_centre(dataset);
    let given: Vec<Camera> = dataset.frames.iter().map(|f| f.camera).collect();
    let mut doc = serde_json::Map::new();
    if let Some(refined) = &refined {
        let root = if dataset.source.is_dir() {
            dataset.source.clone()
        } else {
            dataset
                .source
                .parent()
                .map(|p| p.to_path_buf())
                .unwrap_or_default()
        };
        let files: Vec<String> = dataset
            .frames
            .iter()
            .map(|f| {
                f.file
                    .strip_prefix(&root)
                    .unwrap_or(&f.file)
                    .display()
                    .to_string()
            })
            .collect();
        let path = out.join("refined_transforms.json");
        write_transforms(&path, refined, &files)?;
        println!("refined poses: {}", path.display());
        doc.insert(
            "refined_transforms".into(),
            path.display().to_string().into(),
        );
    }
    if let Some(truth) = truth {
        let before = pose_error(&given, truth, centre)?;
        println!(
            "pose error of the given (perturbed) cameras: {:.3} deg, {:.3} % of the camera \
             distance (mean, after a similarity alignment of the centres)",
            before.rotation_degrees, before.translation_percent
        );
        doc.insert(
            "given".into(),
            serde_json::to_value(before).expect("plain data"),
        );
        if let Some(refined) = &refined {
            let after = pose_error(refined, truth, centre)?;
            println!(
                "pose error after refinement: {:.3} deg, {:.3} % (max {:.3} deg, {:.3} %)",
                after.rotation_degrees,
                after.translation_percent,
                after.max_rotation_degrees,
                after.max_translation_percent
            );
            doc.insert(
                "refined".into(),
                serde_json::to_value(after).expect("plain data"),
            );
        }
    }
    Ok((!doc.is_empty()).then_some(serde_json::Value::Object(doc)))
}
