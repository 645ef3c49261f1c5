//! Training and rendering of the dense NeRF-family models (presets `nerf`,
//! `mip_nerf`, `siren`, `fourier`), NeRF style: a batch of rays across all
//! training images; `N_c` stratified samples per ray through the coarse
//! field; then, with `fine_samples > 0`, `N_f` more drawn from the coarse
//! weights (`kernels::hierarchical`), merged with the coarse ones, through
//! the fine field; both composited against the pixels with an L2 loss, both
//! fields trained on their own loss (the sum), Adam. Only the loss is read
//! back.
//!
//! Mip-NeRF (`DenseModelConfig::hierarchical` = `MipNerf`,
//! `shared_network`): the samples are intervals, the fine intervals are
//! resampled from the blurred coarse weights and replace the coarse ones,
//! and one field serves both passes. A step then records: coarse forward,
//! composite, coarse backward (the gradients zero-filled, the loss gradient
//! scaled by `coarse_loss_weight`), the importance pass (it reads the
//! coarse densities from the field's scratch before the fine forward
//! overwrites them), fine forward, composite, fine backward *adding* into
//! the same gradients, one Adam step.

use std::collections::BTreeMap;

use crate::data::camera::Camera;
use crate::data::{Aabb, Dataset};
use crate::error::{Error, Result};
use crate::kernels::composite::{Compositor, ForwardBuffers, GradientBuffers, Loss, SampleBuffers};
use crate::kernels::conical_frustum::{
    ConeRays, ConicalFrustum, FrustumParams, FrustumSamples, GaussianBuffers,
};
use crate::kernels::hierarchical::{
    CoarseSamples, HierarchicalSampler, RayBuffers, SampleOutBuffers, SamplerParams,
};
use crate::kernels::ray_batch::{
    CameraTable, RayBatch, RayBatchOptions, RayGenerator, TrainImages,
};
use crate::kernels::reduce::ReduceSum;
use crate::nerf::checkpoint::{Checkpoint, Tensor};
use crate::nerf::config::{DenseModelConfig, ModelConfig};
use crate::nerf::dense_field::DenseField;
use crate::nerf::field::ParamGroup;
use crate::nerf::scene::SceneInfo;
use crate::nerf::trainer::{Rendered, StepStats};
use crate::vk::{Buffer, Context, Recorder};

/// One pass's samples (fixed count per ray) and the compositor's outputs.
struct Pass {
    per_ray: u32,
    rays: Buffer,
    /// `[S, 3]`: the sampler's positions, or with the integrated encoding
    /// the means of the samples' Gaussians (overwritten by the frustums).
    positions: Buffer,
    /// `[S, 3]`: the Gaussians' variances (integrated encoding only).
    var: Option<Buffer>,
    dirs: Buffer,
    t: Buffer,
    dt: Buffer,
    color: Buffer,
    opacity: Buffer,
    depth: Buffer,
    used: Buffer,
    median: Buffer,
    loss: Buffer,
}

impl Pass {
    /// Buffers for `max_rays` rays of `per_ray` samples, with variances
    /// when `gaussians` (the integrated encoding).
    fn new(
        ctx: &Context,
        name: &str,
        max_rays: u32,
        per_ray: u32,
        gaussians: bool,
    ) -> Result<Self> {
        let r = max_rays as u64;
        let s = r * per_ray as u64;
        let b = |what: &str, bytes: u64| ctx.create_buffer(&format!("{name} {what}"), bytes);
        Ok(Pass {
            per_ray,
            rays: b("rays", 8 * r)?,
            positions: b("positions", 12 * s)?,
            var: if gaussians {
                Some(b("variances", 12 * s)?)
            } else {
                None
            },
            dirs: b("dirs", 12 * s)?,
            t: b("t", 4 * s)?,
            dt: b("dt", 4 * s)?,
            color: b("color", 12 * r)?,
            opacity: b("opacity", 4 * r)?,
            depth: b("depth", 4 * r)?,
            used: b("samples used", 4 * r)?,
            median: b("median depth", 4 * r)?,
            loss: b("loss", 4 * r)?,
        })
    }

    fn out(&self) -> SampleOutBuffers<'_> {
        SampleOutBuffers {
            rays: &self.rays,
            positions: &self.positions,
            dirs: &self.dirs,
            t: &self.t,
            dt: &self.dt,
        }
    }

    fn samples<'a>(&'a self, field: &'a DenseField) -> SampleBuffers<'a> {
        SampleBuffers {
            rays: &self.rays,
            sigma: &field.scratch.sigma,
            rgb: &field.scratch.rgb,
            dt: &self.dt,
            t: &self.t,
        }
    }

    fn forward(&self) -> ForwardBuffers<'_> {
        ForwardBuffers {
            color: &self.color,
            opacity: &self.opacity,
            depth: &self.depth,
            samples_used: &self.used,
        }
    }
}

/// The trainer of a dense model: both fields and every buffer of a step.
pub struct DenseTrainer<'c> {
    ctx: &'c Context,
    config: ModelConfig,
    dense: DenseModelConfig,
    /// The box the samples span (the dataset's domain: its scene box, scaled
    /// by its outer cascades for unbounded scenes).
    pub aabb: Aabb,
    /// The scene (kind, NDC, transform), stored in checkpoints.
    pub scene: SceneInfo,
    /// The training images (`None` for a model loaded to render only).
    images: Option<TrainImages>,
    raygen: RayGenerator,
    batch: RayBatch,
    sampler: HierarchicalSampler,
    params: SamplerParams,
    /// Mip-NeRF's conical frustums (with the integrated encoding).
    frustum: Option<ConicalFrustum>,
    /// The coarse field (the only one when `fine_samples` is 0 or the
    /// network is shared).
    pub coarse: DenseField,
    /// The fine field (`None` without a fine pass or with
    /// `shared_network`, where the coarse field serves both passes).
    pub fine: Option<DenseField>,
    coarse_pass: Pass,
    fine_pass: Option<Pass>,
    compositor: Compositor,
    reduce: ReduceSum,
    loss_sum: Buffer,
    max_rays: u32,
    step: u32,
    seed: u32,
}

impl<'c> DenseTrainer<'c> {
    /// A trainer for `dataset`'s frames with `config` (whose `dense` must be set).
    pub fn new(
        ctx: &'c Context,
        dataset: &Dataset,
        config: &ModelConfig,
        seed: u64,
    ) -> Result<Self> {
        if dataset.frames.is_empty() {
            return Err(Error::Invalid("trainer: the dataset has no frames".into()));
        }
        Self::build(
            ctx,
            SceneInfo::of(dataset),
            Some(&dataset.frames),
            config,
            seed,
        )
    }

    /// A model of `scene` that renders but does not train (no training
    /// images): what a checkpoint rebuilds without its dataset.
    pub fn for_rendering(
        ctx: &'c Context,
        scene: SceneInfo,
        config: &ModelConfig,
        seed: u64,
    ) -> Result<Self> {
        Self::build(ctx, scene, None, config, seed)
    }

    fn build(
        ctx: &'c Context,
        scene: SceneInfo,
        images: Option<&[crate::data::Frame]>,
        config: &ModelConfig,
        seed: u64,
    ) -> Result<Self> {
        config.validate()?;
        let dense = config.dense.clone().ok_or_else(|| {
            Error::Invalid("dense trainer: the configuration has no `dense` model".into())
        })?;
        // Training batches and render chunks are the same size: every
        // per-sample buffer of the widest layer must fit one storage buffer.
        let fine_n = dense.fine_samples_per_ray();
        let has_fine = dense.fine_samples > 0;
        let per_ray = if has_fine {
            fine_n.max(dense.coarse_samples)
        } else {
            dense.coarse_samples
        };
        let widest = dense
            .trunk
            .layers
            .iter()
            .chain(&dense.color.layers)
            .map(|l| l.n_out)
            .chain([dense.trunk.n_input, dense.color.n_input])
            .max()
            .unwrap_or(1) as u64;
        let fits = ctx.info().max_storage_buffer_range / (4 * widest * per_ray as u64);
        if fits == 0 {
            return Err(Error::Limit(format!(
                "dense model: one ray's {per_ray} samples of {widest}-wide activations exceed the \
                 device's storage-buffer range"
            )));
        }
        let max_rays = dense.rays_per_batch.min(fits.min(u32::MAX as u64) as u32);
        // A shared network's scratch holds the larger of the two passes.
        let shared = has_fine && dense.shared_network;
        let coarse_capacity = if shared {
            per_ray
        } else {
            dense.coarse_samples
        };
        let coarse = DenseField::new(ctx, &dense, max_rays * coarse_capacity, seed)?;
        let fine = if has_fine && !shared {
            Some(DenseField::new(
                ctx,
                &dense,
                max_rays * fine_n,
                seed ^ 0x5EED,
            )?)
        } else {
            None
        };
        let gaussians = coarse.needs_variance();
        let fine_pass = if has_fine {
            Some(Pass::new(ctx, "fine", max_rays, fine_n, gaussians)?)
        } else {
            None
        };
        Ok(DenseTrainer {
            ctx,
            config: config.clone(),
            aabb: scene.domain(),
            images: match images {
                Some(frames) => Some(TrainImages::from_frames(ctx, frames, scene.ndc)?),
                None => None,
            },
            raygen: RayGenerator::new(ctx)?,
            batch: RayBatch::new(ctx, max_rays)?,
            sampler: HierarchicalSampler::new(ctx)?,
            params: SamplerParams::new(&scene.domain(), 0.0).with_mode(dense.hierarchical),
            frustum: if gaussians {
                Some(ConicalFrustum::new(ctx)?)
            } else {
                None
            },
            coarse,
            fine,
            coarse_pass: Pass::new(ctx, "coarse", max_rays, dense.coarse_samples, gaussians)?,
            fine_pass,
            compositor: Compositor::new(ctx, config.sampling.transmittance_threshold)?,
            reduce: ReduceSum::new(ctx, max_rays as u64)?,
            loss_sum: ctx.create_buffer("loss sum", 8)?,
            max_rays,
            step: 0,
            seed: seed as u32,
            dense,
            scene,
        })
    }

    /// The model's configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Steps taken.
    pub fn step_count(&self) -> u32 {
        self.step
    }

    /// The field of the fine pass: the fine field, or the coarse one when
    /// the network is shared.
    fn fine_field(&self) -> &DenseField {
        self.fine.as_ref().unwrap_or(&self.coarse)
    }

    /// Whether the fine pass queries the coarse field (Mip-NeRF).
    pub fn shares_network(&self) -> bool {
        self.fine_pass.is_some() && self.fine.is_none()
    }

    /// With the integrated encoding: each of `pass`'s samples (an interval
    /// of its ray's cone, the rays' radii in the batch) as a Gaussian, the
    /// means over the pass's positions and the variances into its `var`.
    fn record_frustums<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        pass: &'a Pass,
        n_rays: u32,
    ) -> Result<()> {
        let (Some(frustum), Some(var)) = (&self.frustum, &pass.var) else {
            return Ok(());
        };
        frustum.record(
            rec,
            &FrustumParams::from(&self.params),
            &ConeRays {
                origins: &self.batch.origin,
                dirs: &self.batch.direction,
                radius: &self.batch.radius,
            },
            &FrustumSamples {
                rays: &pass.rays,
                t: &pass.t,
                dt: &pass.dt,
            },
            &GaussianBuffers {
                mean: &pass.positions,
                var,
            },
            n_rays,
            n_rays * pass.per_ray,
        )
    }

    /// Records both passes over the `n_rays` rays in the batch buffers:
    /// samples, fields forward, composite (and with `target`, the loss and
    /// every backward). `seed` jitters the samples (training) or not.
    fn record_passes<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        background: &'a Buffer,
        target: Option<&'a Buffer>,
        n_rays: u32,
        seed: Option<u32>,
    ) -> Result<()> {
        let rays = RayBuffers {
            origins: &self.batch.origin,
            dirs: &self.batch.direction,
        };
        let d = &self.dense;
        let cp = &self.coarse_pass;
        rec.begin_scope("stratified samples")?;
        self.sampler.record_stratified(
            rec,
            &self.params,
            &rays,
            &cp.out(),
            n_rays,
            d.coarse_samples,
            seed,
        )?;
        self.record_frustums(rec, cp, n_rays)?;
        rec.end_scope()?;
        let nc = n_rays * cp.per_ray;
        // (pass, its field, its samples, its loss weight).
        let coarse_weight = if self.fine_pass.is_some() {
            d.coarse_loss_weight
        } else {
            1.0
        };
        let mut passes: Vec<(&Pass, &DenseField, u32, f32)> =
            vec![(cp, &self.coarse, nc, coarse_weight)];
        if let Some(fp) = &self.fine_pass {
            passes.push((fp, self.fine_field(), n_rays * fp.per_ray, 1.0));
        }
        for (k, (pass, field, n, weight)) in passes.into_iter().enumerate() {
            if k == 1 {
                // The coarse densities are ready: draw the fine samples.
                rec.begin_scope("importance samples")?;
                self.sampler.record_importance(
                    rec,
                    &self.params,
                    &rays,
                    &CoarseSamples {
                        t: &cp.t,
                        dt: &cp.dt,
                        sigma: &self.coarse.scratch.sigma,
                    },
                    &pass.out(),
                    n_rays,
                    d.coarse_samples,
                    d.fine_samples,
                    seed,
                )?;
                self.record_frustums(rec, pass, n_rays)?;
                rec.end_scope()?;
            }
            field.record_forward(rec, &pass.positions, pass.var.as_ref(), &pass.dirs, n)?;
            rec.begin_scope("composite")?;
            if target.is_none() {
                // Rendering: the median depth too (the last pass's is read back).
                self.compositor.record_forward_median(
                    rec,
                    &pass.samples(field),
                    background,
                    &pass.forward(),
                    &pass.median,
                    n_rays,
                )?;
            } else {
                self.compositor.record_forward(
                    rec,
                    &pass.samples(field),
                    background,
                    &pass.forward(),
                    n_rays,
                )?;
            }
            if let Some(target) = target {
                self.compositor.record_backward(
                    rec,
                    &pass.samples(field),
                    target,
                    &pass.forward(),
                    Loss::L2,
                    weight / n_rays as f32,
                    &GradientBuffers {
                        d_sigma: &field.scratch.d_sigma,
                        d_rgb: &field.scratch.d_rgb,
                        loss: &pass.loss,
                    },
                    n_rays,
                )?;
            }
            rec.end_scope()?;
            if target.is_some() {
                // The fine pass through a shared network adds its gradients
                // to the coarse pass's.
                field.record_backward(rec, &pass.positions, n, k == 1 && self.shares_network())?;
            }
        }
        Ok(())
    }

    /// One training step; reads the (fine, else coarse) loss back when `read_loss`.
    pub fn step(&mut self, read_loss: bool) -> Result<StepStats> {
        self.step += 1;
        let n_rays = self.dense.rays_per_batch.min(self.max_rays);
        let rb = self.batch.buffers();
        let mut rec = self.ctx.recorder();
        rec.begin_scope("ray batch")?;
        self.raygen.record_batch(
            &mut rec,
            self.images.as_ref().ok_or_else(|| {
                Error::Invalid(
                    "this model was loaded to render only (from its checkpoint, without a dataset); \
                     load it with the training data to train"
                        .into(),
                )
            })?,
            self.seed,
            self.step,
            &RayBatchOptions::default(),
            &rb,
            n_rays,
        )?;
        rec.end_scope()?;
        self.record_passes(
            &mut rec,
            rb.background,
            Some(rb.target),
            n_rays,
            Some(self.seed ^ self.step),
        )?;
        rec.begin_scope("adam")?;
        for field in std::iter::once(&self.coarse).chain(self.fine.as_ref()) {
            field.record_adam(
                &mut rec,
                &self.config.optimizer,
                &self.config.schedule,
                self.step,
            )?;
        }
        rec.end_scope()?;
        let last = self.fine_pass.as_ref().unwrap_or(&self.coarse_pass);
        if read_loss {
            self.reduce
                .record(&mut rec, &last.loss, n_rays, &self.loss_sum)?;
        }
        let stages = self.ctx.submit(rec)?;
        // L2 on 3 channels, per ray: halve it to match the Huber loss's
        // `0.5 r^2`, which the progress line reads as a PSNR estimate.
        let loss = if read_loss {
            Some(0.5 * self.ctx.download::<f32>(&self.loss_sum)?[0])
        } else {
            None
        };
        let samples =
            n_rays * (self.coarse_pass.per_ray + self.fine_pass.as_ref().map_or(0, |p| p.per_ray));
        Ok(StepStats {
            step: self.step,
            rays: n_rays,
            samples,
            marched: samples,
            wanted: samples,
            loss,
            stages,
            ..Default::default()
        })
    }

    /// Renders `camera` over `background` (no jitter), in chunks of rays.
    pub fn render(&self, camera: &Camera, background: [f32; 3]) -> Result<Rendered> {
        let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
        let pixels = w * h;
        let table = CameraTable::with_ndc(self.ctx, std::slice::from_ref(camera), self.scene.ndc)?;
        let bg: Vec<f32> = (0..self.max_rays).flat_map(|_| background).collect();
        let bg = self.ctx.buffer_from("render background", &bg)?;
        let mut out = Rendered::empty(w, h);
        let last = self.fine_pass.as_ref().unwrap_or(&self.coarse_pass);
        let mut first = 0;
        while first < pixels {
            let n_rays = self.max_rays.min(pixels - first);
            let mut rec = self.ctx.recorder();
            rec.begin_scope("ray generation")?;
            self.raygen.record_render(
                &mut rec,
                &table,
                0,
                first,
                n_rays,
                &self.batch.origin,
                &self.batch.direction,
                &self.batch.radius,
            )?;
            rec.end_scope()?;
            self.record_passes(&mut rec, &bg, None, n_rays, None)?;
            out.add_stages(self.ctx.submit(rec)?);
            let k = n_rays as usize;
            out.rgb
                .extend_from_slice(&self.ctx.download::<f32>(&last.color)?[..3 * k]);
            out.opacity
                .extend_from_slice(&self.ctx.download::<f32>(&last.opacity)?[..k]);
            out.depth
                .extend_from_slice(&self.ctx.download::<f32>(&last.depth)?[..k]);
            out.median_depth
                .extend_from_slice(&self.ctx.download::<f32>(&last.median)?[..k]);
            out.samples += self.ctx.download::<u32>(&last.used)?[..k]
                .iter()
                .map(|&u| u as u64)
                .sum::<u64>();
            out.samples_evaluated += k as u64
                * (self.coarse_pass.per_ray + self.fine_pass.as_ref().map_or(0, |p| p.per_ray))
                    as u64;
            first += n_rays;
        }

        if let Some(ndc) = &self.scene.ndc {
            crate::nerf::scene::ndc_depth_to_world(ndc, camera, &mut out);
        }
        Ok(out)
    }

    fn groups(&self) -> Vec<(String, &ParamGroup)> {
        let mut v = Vec::new();
        for (prefix, field) in
            std::iter::once(("coarse", &self.coarse)).chain(self.fine.as_ref().map(|f| ("fine", f)))
        {
            for (name, g) in field.groups() {
                v.push((format!("{prefix}.{name}"), g));
            }
        }
        v
    }

    /// Parameters, Adam's moments and the configuration as a checkpoint.
    pub fn checkpoint(&self) -> Result<Checkpoint> {
        let mut tensors = BTreeMap::new();
        for (name, g) in self.groups() {
            for (suffix, buf) in [("", &g.values), (".adam_m", &g.m), (".adam_v", &g.v)] {
                let data: Vec<f32> = self.ctx.download(buf)?;
                tensors.insert(
                    format!("{name}{suffix}"),
                    Tensor::new(vec![data.len()], data),
                );
            }
        }
        let mut metadata = BTreeMap::new();
        metadata.insert(
            "aabb".into(),
            serde_json::to_string(&[self.aabb.min.to_array(), self.aabb.max.to_array()])
                .unwrap_or_default(),
        );
        metadata.insert("seed".into(), self.seed.to_string());
        metadata.insert("scene".into(), self.scene.to_json());
        Ok(Checkpoint {
            config: self.config.clone(),
            step: self.step as u64,
            metadata,
            tensors,
        })
    }

    /// Restores parameters (and Adam's moments where present) and the step count.
    pub fn restore(&mut self, ck: &Checkpoint) -> Result<()> {
        if ck.config != self.config {
            return Err(Error::Invalid(
                "checkpoint: its configuration differs from the trainer's".into(),
            ));
        }
        for (name, g) in self.groups() {
            let has_moments = ck.tensor(&format!("{name}.adam_m")).is_ok();
            let mut parts = vec![(name.clone(), &g.values)];
            if has_moments {
                parts.push((format!("{name}.adam_m"), &g.m));
                parts.push((format!("{name}.adam_v"), &g.v));
            } else {
                self.ctx.upload(&g.m, &vec![0f32; g.len as usize])?;
                self.ctx.upload(&g.v, &vec![0f32; g.len as usize])?;
            }
            for (tname, buf) in parts {
                let t = ck.tensor(&tname)?;
                if 4 * t.data.len() as u64 != buf.size() {
                    return Err(Error::Invalid(format!(
                        "checkpoint tensor '{tname}' holds {} values, the model needs {}",
                        t.data.len(),
                        buf.size() / 4
                    )));
                }
                self.ctx.upload(buf, &t.data)?;
            }
        }
        self.step = ck.step as u32;
        Ok(())
    }
}
