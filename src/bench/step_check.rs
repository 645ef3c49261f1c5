//! One training step, stage by stage, on the device and through the CPU
//! oracles: the device step is built from the kernel wrappers the trainer uses
//! (ray batch, march, [`Field`]'s forward / backward / Adam, compositing), and
//! [`OracleScene`] is the one place the oracle step is built.
//!
//! Two uses share it:
//! - [`check_step`] (`vknerf-bench train`): after each device stage, its
//!   inputs and outputs are read back, the stage's oracle runs on the device's
//!   own inputs and the outputs are compared, so errors do not compound;
//! - [`oracle_step`] (`vknerf-bench oracle`): the oracles chained end to end
//!   (rays -> march -> encode -> MLPs -> composite + loss -> backward -> Adam),
//!   timed against the device step on the same batch.
//!
//! The field keeps its backward intermediates (`d_color_in`, `d_density_out`,
//! `d_encoded`) private, so the backward is checked at the three parameter
//! gradients, each from the oracle chain started at the device's forward
//! values and the compositor's gradients.

use std::time::Instant;

use crate::compare::{compare, ErrorStats};
use crate::data::Dataset;
use crate::error::{Error, Result};
use crate::kernels::composite::{Compositor, ForwardBuffers, GradientBuffers, Loss, SampleBuffers};
use crate::kernels::field_glue::GlueConfig;
use crate::kernels::march::{MarchBuffers, MarchParams, Marcher, RayBuffers as MarchRays};
use crate::kernels::ray_batch::{RayBatch, RayBatchOptions, RayGenerator, TrainImages};
use crate::nerf::config::ModelConfig;
use crate::nerf::field::{Appearance, Field, ParamGroup};
use crate::nerf::trainer::HUBER_DELTA;
use crate::oracle;
use crate::oracle::composite::{CompositeGradients, CompositeOutput, RaySamples};
use crate::oracle::march::MarchOutput;
use crate::oracle::ray_batch::{CameraParams, RayBatchOutput};
use crate::vk::{Buffer, Context};

/// The stages of a step, in order, as [`check_step`] names them.
pub const STAGES: &[&str] = &[
    "ray_batch",
    "march",
    "hash_encode",
    "density_mlp",
    "sh_encode",
    "field_glue",
    "color_mlp",
    "composite_fwd",
    "composite_bwd_loss",
    "color_mlp_bwd",
    "density_mlp_bwd",
    "hash_encode_bwd",
    "adam",
];

/// Adds `offset` to the first element of one stage's device output before it
/// is compared (to prove that a disagreeing stage fails the check).
#[derive(Debug, Clone)]
pub struct Perturb {
    /// One of [`STAGES`].
    pub stage: String,
    /// Added to the first compared value.
    pub offset: f32,
}

impl Perturb {
    /// Parses `STAGE` or `STAGE=OFFSET` (offset 1 by default).
    pub fn parse(s: &str) -> Result<Self> {
        let (stage, offset) = match s.split_once('=') {
            Some((a, b)) => (
                a,
                b.parse::<f32>().map_err(|_| {
                    Error::Invalid(format!("--perturb {s}: the offset '{b}' is not a number"))
                })?,
            ),
            None => (s, 1.0),
        };
        if !STAGES.contains(&stage) {
            return Err(Error::Invalid(format!(
                "--perturb {s}: unknown stage '{stage}'; stages: {}",
                STAGES.join(", ")
            )));
        }
        Ok(Perturb {
            stage: stage.to_string(),
            offset,
        })
    }
}

/// One stage's comparison with its oracle.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StageCheck {
    /// One of [`STAGES`].
    pub stage: String,
    /// Values compared.
    pub elements: usize,
    /// Largest absolute difference over the stage's outputs.
    pub max_abs: f64,
    /// Largest difference relative to each output's magnitude.
    pub max_rel: f64,
    /// Relative tolerance (integer outputs must match exactly).
    pub tolerance: f64,
    /// Whether every output is within tolerance.
    pub pass: bool,
    /// The worst output, or why the stage failed.
    pub detail: String,
}

/// Collects one stage's comparisons.
struct StageCompare<'p> {
    tolerance: f64,
    perturb: Option<&'p Perturb>,
    perturbed: bool,
    check: StageCheck,
}

impl<'p> StageCompare<'p> {
    fn new(stage: &'static str, tolerance: f64, perturb: Option<&'p Perturb>) -> Self {
        StageCompare {
            tolerance,
            perturb: perturb.filter(|p| p.stage == stage),
            perturbed: false,
            check: StageCheck {
                stage: stage.to_string(),
                elements: 0,
                max_abs: 0.0,
                max_rel: 0.0,
                tolerance,
                pass: true,
                detail: String::new(),
            },
        }
    }

    fn record(&mut self, what: &str, stats: ErrorStats, ok: bool) {
        let c = &mut self.check;
        c.elements += stats.len;
        if !ok {
            c.pass = false;
        }
        if stats.max_rel >= c.max_rel || !ok {
            c.detail = format!("{what}: {stats}");
        }
        c.max_abs = c.max_abs.max(stats.max_abs);
        c.max_rel = c.max_rel.max(stats.max_rel);
    }

    fn length_mismatch(&mut self, what: &str, got: usize, want: usize) -> bool {
        if got != want {
            self.check.pass = false;
            self.check.max_rel = f64::INFINITY;
            self.check.max_abs = f64::INFINITY;
            self.check.detail = format!("{what}: {got} values, the oracle has {want}");
            return true;
        }
        false
    }

    /// Compares floats within the stage's relative tolerance.
    fn floats(&mut self, what: &str, got: &[f32], want: &[f32]) {
        if self.length_mismatch(what, got.len(), want.len()) {
            return;
        }
        let stats = match self.perturb.filter(|_| !self.perturbed && !got.is_empty()) {
            Some(p) => {
                self.perturbed = true;
                let mut g = got.to_vec();
                g[0] += p.offset;
                compare(&g, want)
            }
            None => compare(got, want),
        };
        let ok = stats.within(0.0, self.tolerance);
        self.record(what, stats, ok);
    }

    /// Compares integers exactly.
    fn ints(&mut self, what: &str, got: &[u32], want: &[u32]) {
        if self.length_mismatch(what, got.len(), want.len()) {
            return;
        }
        let mut g: Vec<f32> = got.iter().map(|&v| v as f32).collect();
        if let Some(p) = self.perturb.filter(|_| !self.perturbed && !g.is_empty()) {
            self.perturbed = true;
            g[0] += p.offset;
        }
        let w: Vec<f32> = want.iter().map(|&v| v as f32).collect();
        let mismatches = g.iter().zip(&w).filter(|(a, b)| a != b).count();
        let stats = compare(&g, &w);
        self.record(what, stats, mismatches == 0);
        if mismatches > 0 {
            self.check.detail = format!("{what}: {mismatches} of {} differ ({stats})", g.len());
        }
    }

    fn finish(mut self) -> StageCheck {
        if self.check.elements == 0 && self.check.detail.is_empty() {
            self.check.detail = "nothing to compare".into();
        }
        if self.perturb.is_some() {
            self.check.detail += " [perturbed]";
        }
        self.check
    }
}

/// One parameter group's values and Adam moments on the host.
#[derive(Debug, Clone)]
pub struct HostGroup {
    /// Values.
    pub values: Vec<f32>,
    /// First moment.
    pub m: Vec<f32>,
    /// Second moment.
    pub v: Vec<f32>,
}

impl HostGroup {
    fn download(ctx: &Context, g: &ParamGroup) -> Result<Self> {
        Ok(HostGroup {
            values: ctx.download(&g.values)?,
            m: ctx.download(&g.m)?,
            v: ctx.download(&g.v)?,
        })
    }
}

/// The field's parameters on the host: hash table, density and colour weights.
#[derive(Debug, Clone)]
pub struct HostParams {
    /// Hash table.
    pub table: HostGroup,
    /// Density MLP weights.
    pub density: HostGroup,
    /// Colour MLP weights.
    pub color: HostGroup,
}

impl HostParams {
    /// Reads the field's parameters and Adam moments back.
    pub fn download(ctx: &Context, field: &Field) -> Result<Self> {
        Ok(HostParams {
            table: HostGroup::download(ctx, &field.table)?,
            density: HostGroup::download(ctx, &field.density_weights)?,
            color: HostGroup::download(ctx, &field.color_weights)?,
        })
    }
}

/// The field forward's values, as the oracle computes them.
#[derive(Debug, Clone)]
pub struct FieldForward {
    /// `[S, L*F]`.
    pub encoded: Vec<f32>,
    /// `[S, 16]`.
    pub density_out: Vec<f32>,
    /// Density MLP hidden activations.
    pub density_act: Vec<f32>,
    /// `[S]`.
    pub sigma: Vec<f32>,
    /// `[S, 32]`.
    pub color_in: Vec<f32>,
    /// `[S, 3]`.
    pub rgb: Vec<f32>,
    /// Colour MLP hidden activations.
    pub color_act: Vec<f32>,
}

/// Everything the oracle step reads besides the parameters: the model, the
/// training images and cameras, the march parameters and the occupancy
/// bitfield. Each method is one stage's oracle.
pub struct OracleScene {
    /// The model.
    pub config: ModelConfig,
    /// The glue between the density and colour networks, as the field builds it.
    pub glue: GlueConfig,
    /// One camera per training image.
    pub cameras: Vec<CameraParams>,
    /// Every image packed as the kernel reads it, `[h, w]` each.
    pub images: Vec<Vec<u32>>,
    /// March parameters.
    pub params: MarchParams,
    /// The occupancy bitfield.
    pub bitfield: Vec<u32>,
}

impl OracleScene {
    /// The oracle's view of a trainer's state: `dataset`'s training images,
    /// the march parameters and the bitfield read back from the device.
    pub fn new(
        ctx: &Context,
        dataset: &Dataset,
        config: &ModelConfig,
        params: &MarchParams,
        bitfield: &Buffer,
    ) -> Result<Self> {
        if config.appearance.is_some() {
            return Err(Error::Invalid(
                "step check: the oracle step has no appearance codes; check a model without \
                 them (ModelConfig.appearance = None)"
                    .into(),
            ));
        }
        if config.deformation.is_some() {
            return Err(Error::Invalid(
                "step check: the oracle step has no deformation field (nerfies; its kernels \
                 are checked one by one against their oracles in tests/); run with --no-check"
                    .into(),
            ));
        }
        if config.encoding.footprint_weighting {
            return Err(Error::Invalid(
                "step check: the oracle step has no footprint-weighted hash grid \
                 (instant_ngp_mip); check a model without it \
                 (encoding.footprint_weighting = false)"
                    .into(),
            ));
        }
        let cameras = dataset
            .frames
            .iter()
            .map(|f| CameraParams::from_camera(&f.camera).with_ndc(dataset.ndc))
            .collect();
        let images = dataset
            .frames
            .iter()
            .map(|f| oracle::ray_batch::pack_rgba8(&f.image))
            .collect();
        let n_sh = config.dir_encoding.degree.pow(2);
        Ok(OracleScene {
            config: config.clone(),
            glue: GlueConfig {
                n_sh,
                n_density: config.network.n_output,
                ..GlueConfig::default()
            },
            cameras,
            images,
            params: *params,
            bitfield: ctx.download(bitfield)?,
        })
    }

    /// Ray batch `(seed, step)` of `n_rays` rays.
    pub fn rays(&self, seed: u32, step: u32, n_rays: u32) -> RayBatchOutput {
        oracle::ray_batch::ray_batch(
            &self.cameras,
            &self.images,
            seed,
            step,
            &RayBatchOptions::default(),
            n_rays,
        )
    }

    /// Marches `origins` / `dirs` `[n, 3]` with training jitter `seed`.
    pub fn march(&self, origins: &[f32], dirs: &[f32], seed: u32, capacity: u32) -> MarchOutput {
        oracle::march::march(
            &self.params,
            &self.bitfield,
            origins,
            dirs,
            Some(seed),
            capacity,
        )
    }

    /// Hash encoding of `positions` `[n, 3]`.
    pub fn hash_forward(&self, positions: &[f32], table: &[f32]) -> Vec<f32> {
        oracle::hash_encode::hash_encode_forward(&self.config.encoding, positions, table)
    }

    /// Density MLP over `n` rows of `encoded`: (output, activations).
    pub fn density_forward(&self, encoded: &[f32], w: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        oracle::mlp::mlp_forward(&self.config.network, w, encoded, n)
    }

    /// Spherical harmonics of `dirs` `[n, 3]`.
    pub fn sh(&self, dirs: &[f32]) -> Vec<f32> {
        oracle::sh_encode::sh_encode_forward(self.config.dir_encoding.degree, dirs)
    }

    /// Density activation and the colour network's input.
    pub fn glue_forward(&self, density_out: &[f32], sh: &[f32]) -> oracle::field_glue::GlueForward {
        oracle::field_glue::field_glue_forward(&self.glue, density_out, sh)
    }

    /// Colour MLP over `n` rows of `color_in`: (rgb, activations).
    pub fn color_forward(&self, color_in: &[f32], w: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
        oracle::mlp::mlp_forward(&self.config.rgb_network, w, color_in, n)
    }

    /// The whole field forward over `positions` and `dirs` `[n, 3]`.
    pub fn field_forward(&self, p: &HostParams, positions: &[f32], dirs: &[f32]) -> FieldForward {
        let n = positions.len() / 3;
        let encoded = self.hash_forward(positions, &p.table.values);
        let (density_out, density_act) = self.density_forward(&encoded, &p.density.values, n);
        let sh = self.sh(dirs);
        let glue = self.glue_forward(&density_out, &sh);
        let (rgb, color_act) = self.color_forward(&glue.color_in, &p.color.values, n);
        FieldForward {
            encoded,
            density_out,
            density_act,
            sigma: glue.sigma,
            color_in: glue.color_in,
            rgb,
            color_act,
        }
    }

    /// Compositing forward over `samples` on `background` `[n_rays, 3]`.
    pub fn composite_forward(&self, samples: &RaySamples, background: &[f32]) -> CompositeOutput {
        oracle::composite::composite_forward(
            samples,
            background,
            self.config.sampling.transmittance_threshold,
        )
    }

    /// The trainer's loss (Huber, mean over rays) and its gradients.
    pub fn composite_backward(
        &self,
        samples: &RaySamples,
        target: &[f32],
        forward: &CompositeOutput,
    ) -> CompositeGradients {
        let scale = 1.0 / samples.rays.len().max(1) as f32;
        oracle::composite::composite_backward(
            samples,
            target,
            forward,
            Loss::Huber { delta: HUBER_DELTA },
            scale,
        )
    }

    /// Colour MLP backward: (d_color_in, d_weights).
    pub fn color_backward(
        &self,
        w: &[f32],
        color_in: &[f32],
        act: &[f32],
        rgb: &[f32],
        d_rgb: &[f32],
    ) -> (Vec<f32>, Vec<f32>) {
        let n = rgb.len() / 3;
        let cfg = &self.config.rgb_network;
        oracle::mlp::mlp_backward(cfg, w, color_in, act, rgb, d_rgb, n)
    }

    /// Glue and density MLP backward: (d_encoded, d_weights).
    pub fn density_backward(
        &self,
        w: &[f32],
        f: &FieldForwardView,
        d_sigma: &[f32],
        d_color_in: &[f32],
    ) -> (Vec<f32>, Vec<f32>) {
        let n = f.sigma_len;
        let g =
            oracle::field_glue::field_glue_backward(&self.glue, f.density_out, d_sigma, d_color_in);
        let cfg = &self.config.network;
        oracle::mlp::mlp_backward(
            cfg,
            w,
            f.encoded,
            f.density_act,
            f.density_out,
            &g.d_density_out,
            n,
        )
    }

    /// Hash table gradient from `d_encoded`.
    pub fn hash_backward(&self, positions: &[f32], d_encoded: &[f32], n_params: usize) -> Vec<f32> {
        let mut d_table = vec![0.0; n_params];
        oracle::hash_encode::hash_encode_backward_table(
            &self.config.encoding,
            positions,
            d_encoded,
            &mut d_table,
        );
        d_table
    }

    /// One Adam step (1-based) on `g`, the learning rate scaled by the
    /// schedule, as `Field::record_adam` does it: the MLP weights dense with
    /// L2; the hash table (`table`) sparse (entries with a zero gradient keep
    /// value and moments), without L2.
    pub fn adam(&self, g: &mut HostGroup, grads: &[f32], step: u32, table: bool) {
        let mut cfg = self.config.optimizer;
        cfg.learning_rate *= self.config.schedule.factor(step.saturating_sub(1));
        let (p, m, v) = (&mut g.values, &mut g.m, &mut g.v);
        if table {
            cfg.l2_reg = 0.0;
            oracle::adam::adam_sparse(&cfg, step, 1.0, p, grads, m, v);
        } else {
            oracle::adam::adam(&cfg, step, 1.0, p, grads, m, v);
        }
    }
}

/// The forward values the density backward reads (device or oracle).
pub struct FieldForwardView<'a> {
    /// Samples.
    pub sigma_len: usize,
    /// `[S, L*F]`.
    pub encoded: &'a [f32],
    /// `[S, 16]`.
    pub density_out: &'a [f32],
    /// Density MLP activations.
    pub density_act: &'a [f32],
}

/// What [`oracle_step`] did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct OracleStepReport {
    /// Rays in the batch.
    pub rays: u32,
    /// Samples marched and evaluated.
    pub samples: u32,
    /// Wall milliseconds of each stage (one core).
    pub stage_ms: Vec<(String, f64)>,
    /// Wall milliseconds of the whole step.
    pub total_ms: f64,
}

/// One training step of `n_rays` rays through the oracles alone, updating
/// `p` as Adam does; `capacity` sample slots, as the device march has.
pub fn oracle_step(
    scene: &OracleScene,
    p: &mut HostParams,
    seed: u32,
    step: u32,
    n_rays: u32,
    capacity: u32,
) -> OracleStepReport {
    let start = Instant::now();
    let mut stage_ms = Vec::new();
    let mut lap = {
        let mut t = Instant::now();
        move |name: &str, stage_ms: &mut Vec<(String, f64)>| {
            stage_ms.push((name.to_string(), t.elapsed().as_secs_f64() * 1e3));
            t = Instant::now();
        }
    };
    let batch = scene.rays(seed, step, n_rays);
    lap("ray batch", &mut stage_ms);
    let m = scene.march(&batch.origin, &batch.direction, seed ^ step, capacity);
    lap("march", &mut stage_ms);
    let f = scene.field_forward(p, &m.positions, &m.dirs);
    lap("field forward (encode + MLPs)", &mut stage_ms);
    let samples = RaySamples {
        rays: &m.rays,
        sigma: &f.sigma,
        rgb: &f.rgb,
        dt: &m.dt,
        t: &m.t,
    };
    let fwd = scene.composite_forward(&samples, &batch.background);
    let grads = scene.composite_backward(&samples, &batch.target, &fwd);
    lap("composite + loss + backward", &mut stage_ms);
    let (d_color_in, d_color_w) = scene.color_backward(
        &p.color.values,
        &f.color_in,
        &f.color_act,
        &f.rgb,
        &grads.d_rgb,
    );
    let view = FieldForwardView {
        sigma_len: f.sigma.len(),
        encoded: &f.encoded,
        density_out: &f.density_out,
        density_act: &f.density_act,
    };
    let (d_encoded, d_density_w) =
        scene.density_backward(&p.density.values, &view, &grads.d_sigma, &d_color_in);
    let d_table = scene.hash_backward(&m.positions, &d_encoded, p.table.values.len());
    lap("field backward", &mut stage_ms);
    scene.adam(&mut p.table, &d_table, step, true);
    scene.adam(&mut p.density, &d_density_w, step, false);
    scene.adam(&mut p.color, &d_color_w, step, false);
    lap("adam", &mut stage_ms);
    OracleStepReport {
        rays: n_rays,
        samples: m.written,
        stage_ms,
        total_ms: start.elapsed().as_secs_f64() * 1e3,
    }
}

/// The point after each device stage at which [`DeviceStep::run`] calls back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Rays drawn.
    RayBatch,
    /// Rays marched (totals already read back).
    March,
    /// Field forward done.
    FieldForward,
    /// Compositing forward, loss and its backward done.
    Composite,
    /// Field backward done (parameter gradients written), Adam not yet.
    FieldBackward,
    /// Adam done.
    Adam,
}

/// The trainer's step over a batch of its own size, on the device, with the
/// trainer's kernel wrappers; each stage in its own submission.
pub struct DeviceStep<'c> {
    ctx: &'c Context,
    images: TrainImages,
    raygen: RayGenerator,
    batch: RayBatch,
    marcher: Marcher,
    compositor: Compositor,
    /// rays, positions, dirs, dt, t, totals.
    march: [Buffer; 6],
    /// color, opacity, depth, samples used.
    fwd: [Buffer; 4],
    loss: Buffer,
    /// Rays per batch.
    pub n_rays: u32,
    /// Sample slots of the march.
    pub capacity: u32,
}

impl<'c> DeviceStep<'c> {
    /// A step of `n_rays` rays over `dataset`'s training images, marching at
    /// most `capacity` samples (at most the field's training scratch); the
    /// steps and distances the compositor reads are sized to `field_capacity`
    /// (the field's `sigma` and `rgb`, which the compositor sizes by).
    pub fn new(
        ctx: &'c Context,
        dataset: &Dataset,
        config: &ModelConfig,
        n_rays: u32,
        capacity: u32,
        field_capacity: u32,
    ) -> Result<Self> {
        if n_rays == 0 || capacity == 0 || field_capacity < capacity {
            return Err(Error::Invalid(
                "step check: rays and sample capacity must be at least 1, the field's at least \
                 the march's"
                    .into(),
            ));
        }
        let c = capacity as u64;
        let f = field_capacity as u64;
        let r = n_rays as u64;
        Ok(DeviceStep {
            ctx,
            images: TrainImages::from_dataset(ctx, dataset)?,
            raygen: RayGenerator::new(ctx)?,
            batch: RayBatch::new(ctx, n_rays)?,
            marcher: Marcher::new(ctx, n_rays)?,
            compositor: Compositor::new(ctx, config.sampling.transmittance_threshold)?,
            march: [
                ctx.create_buffer("check march rays", 8 * r)?,
                ctx.create_buffer("check march positions", 12 * c)?,
                ctx.create_buffer("check march dirs", 12 * c)?,
                ctx.create_buffer("check march dt", 4 * f)?,
                ctx.create_buffer("check march t", 4 * f)?,
                ctx.create_buffer("check march totals", 8)?,
            ],
            fwd: [
                ctx.create_buffer("check ray color", 12 * r)?,
                ctx.create_buffer("check ray opacity", 4 * r)?,
                ctx.create_buffer("check ray depth", 4 * r)?,
                ctx.create_buffer("check ray samples used", 4 * r)?,
            ],
            loss: ctx.create_buffer("check ray loss", 4 * r)?,
            n_rays,
            capacity,
        })
    }

    fn march_buffers(&self) -> MarchBuffers<'_> {
        let m = &self.march;
        MarchBuffers {
            rays: &m[0],
            positions: &m[1],
            dirs: &m[2],
            dt: &m[3],
            t: &m[4],
            totals: &m[5],
        }
    }

    fn forward_buffers(&self) -> ForwardBuffers<'_> {
        ForwardBuffers {
            color: &self.fwd[0],
            opacity: &self.fwd[1],
            depth: &self.fwd[2],
            samples_used: &self.fwd[3],
        }
    }

    /// Runs batch `(seed, step)` through `field` (whose scratch must hold
    /// `capacity` samples) over `bitfield`, calling `probe` after each stage;
    /// returns the samples evaluated. Adam runs as step `step`.
    pub fn run(
        &self,
        field: &Field,
        params: &MarchParams,
        bitfield: &Buffer,
        seed: u32,
        step: u32,
        mut probe: impl FnMut(Stage, &Self, u32) -> Result<()>,
    ) -> Result<u32> {
        if self.capacity > field.scratch.train_capacity {
            return Err(Error::Invalid(format!(
                "step check: {} sample slots, the field's training scratch holds {}",
                self.capacity, field.scratch.train_capacity
            )));
        }
        let ctx = self.ctx;
        let rb = self.batch.buffers();
        let mut rec = ctx.recorder();
        self.raygen.record_batch(
            &mut rec,
            &self.images,
            seed,
            step,
            &RayBatchOptions::default(),
            &rb,
            self.n_rays,
        )?;
        ctx.submit(rec)?;
        probe(Stage::RayBatch, self, 0)?;
        let mo = self.march_buffers();
        let mut rec = ctx.recorder();
        self.marcher.record(
            &mut rec,
            params,
            &MarchRays {
                origins: rb.origin,
                dirs: rb.direction,
            },
            bitfield,
            &mo,
            self.n_rays,
            Some(seed ^ step),
        )?;
        ctx.submit(rec)?;
        let n = ctx.download::<u32>(mo.totals)?[0].min(self.capacity);
        probe(Stage::March, self, n)?;
        if n > 0 {
            let mut rec = ctx.recorder();
            field.record_forward(&mut rec, mo.positions, mo.dirs, Appearance::None, n, true)?;
            ctx.submit(rec)?;
        }
        probe(Stage::FieldForward, self, n)?;
        let sc = &field.scratch;
        let samples = SampleBuffers {
            rays: mo.rays,
            sigma: &sc.sigma,
            rgb: &sc.rgb,
            dt: mo.dt,
            t: mo.t,
        };
        let fwd = self.forward_buffers();
        let grads = GradientBuffers {
            d_sigma: &sc.d_sigma,
            d_rgb: &sc.d_rgb,
            loss: &self.loss,
        };
        let mut rec = ctx.recorder();
        self.compositor
            .record_forward(&mut rec, &samples, rb.background, &fwd, self.n_rays)?;
        self.compositor.record_backward(
            &mut rec,
            &samples,
            rb.target,
            &fwd,
            Loss::Huber { delta: HUBER_DELTA },
            1.0 / self.n_rays as f32,
            &grads,
            self.n_rays,
        )?;
        ctx.submit(rec)?;
        probe(Stage::Composite, self, n)?;
        if n > 0 {
            let mut rec = ctx.recorder();
            field.record_backward(&mut rec, mo.positions, Appearance::None, n)?;
            ctx.submit(rec)?;
            probe(Stage::FieldBackward, self, n)?;
            let mut rec = ctx.recorder();
            field.record_adam(&mut rec, step)?;
            ctx.submit(rec)?;
            probe(Stage::Adam, self, n)?;
        }
        Ok(n)
    }
}

/// Relative tolerances, with the reason for each.
fn tolerance(stage: &str) -> f64 {
    match stage {
        // Weight gradients sum thousands of terms in another order than the
        // oracle's f64 sums; the hash table's are atomics in any order.
        "color_mlp_bwd" | "density_mlp_bwd" | "hash_encode_bwd" => 1e-4,
        // d_sigma is a difference of nearly equal terms (exp() ulps
        // amplified), and d_rgb's weights carry the transmittance, a product
        // over up to hundreds of samples each a few ulps off: measured 3.4e-5.
        "composite_bwd_loss" => 1e-4,
        // Colour, opacity and depth are sums of those weights: measured 1.0e-5.
        "composite_fwd" => 5e-5,
        // The rest matches the oracle operation for operation: a few f32 ulps.
        _ => 1e-5,
    }
}

/// Runs batch `(seed, step)` of `dev` on the device with `field` over
/// `bitfield`, and after each stage compares its outputs with its oracle's on
/// the device's inputs. `perturb` offsets one stage's device output first.
/// Updates the field's parameters (Adam runs).
#[allow(clippy::too_many_arguments)]
pub fn check_step(
    ctx: &Context,
    dev: &DeviceStep<'_>,
    field: &Field,
    params: &MarchParams,
    bitfield: &Buffer,
    scene: &OracleScene,
    seed: u32,
    step: u32,
    perturb: Option<&Perturb>,
) -> Result<Vec<StageCheck>> {
    let mut checks: Vec<StageCheck> = Vec::new();
    let cmp = |stage: &'static str| StageCompare::new(stage, tolerance(stage), perturb);
    let mut batch: Option<RayBatchOutput> = None;
    let mut march: Option<MarchOutput> = None;
    // Device forward values: encoded, density_out, sigma, color_in, rgb.
    let mut fwd_dev: Vec<Vec<f32>> = Vec::new();
    let mut acts: (Vec<f32>, Vec<f32>) = (Vec::new(), Vec::new());
    let mut comp: Option<(Vec<f32>, Vec<f32>)> = None;
    let mut host: Option<HostParams> = None;
    let mut dev_grads: Vec<Vec<f32>> = Vec::new();
    let dl = |b: &Buffer, len: usize| -> Result<Vec<f32>> {
        let mut v: Vec<f32> = ctx.download(b)?;
        v.truncate(len);
        Ok(v)
    };
    let n_rays = dev.n_rays as usize;
    dev.run(field, params, bitfield, seed, step, |stage, d, n| {
        let n = n as usize;
        let sc = &field.scratch;
        match stage {
            Stage::RayBatch => {
                let got = d.batch.download(ctx)?;
                let want = scene.rays(seed, step, dev.n_rays);
                let mut c = cmp("ray_batch");
                c.floats("origin", &got.origin, &want.origin);
                c.floats("direction", &got.direction, &want.direction);
                c.floats("target", &got.target, &want.target);
                c.floats("background", &got.background, &want.background);
                c.ints("pixel", &got.pixel, &want.pixel);
                checks.push(c.finish());
                batch = Some(got);
            }
            Stage::March => {
                let b = batch.as_ref().expect("ray batch first");
                let want = scene.march(&b.origin, &b.direction, seed ^ step, dev.capacity);
                let totals: Vec<u32> = ctx.download(&d.march[5])?;
                let rays_flat: Vec<u32> = ctx.download(&d.march[0])?;
                let rays: Vec<[u32; 2]> = rays_flat[..2 * n_rays]
                    .chunks_exact(2)
                    .map(|r| [r[0], r[1]])
                    .collect();
                let got = MarchOutput {
                    rays,
                    positions: dl(&d.march[1], 3 * n)?,
                    dirs: dl(&d.march[2], 3 * n)?,
                    dt: dl(&d.march[3], n)?,
                    t: dl(&d.march[4], n)?,
                    written: totals[0],
                    wanted: totals[1],
                };
                let mut c = cmp("march");
                c.floats("t", &got.t, &want.t);
                c.floats("dt", &got.dt, &want.dt);
                c.floats("positions", &got.positions, &want.positions);
                c.floats("dirs", &got.dirs, &want.dirs);
                c.ints("totals", &totals, &[want.written, want.wanted]);
                let want_rays: Vec<u32> = want.rays.iter().flatten().copied().collect();
                c.ints("rays", &rays_flat[..2 * n_rays], &want_rays);
                checks.push(c.finish());
                march = Some(got);
            }
            Stage::FieldForward => {
                let m = march.as_ref().expect("march first");
                let cfg = &scene.config;
                let enc_w = cfg.encoding.n_output_dims();
                let dens_w = cfg.network.n_output as usize;
                let n_sh = scene.glue.n_sh as usize;
                let col_w = cfg.rgb_network.n_input as usize;
                let p = HostParams::download(ctx, field)?;
                // As rows (the oracles' layout), whatever layout the field writes.
                let encoded =
                    field
                        .encoded_layout()
                        .to_rows(&dl(&sc.encoded, n * enc_w)?, n, enc_w);
                let density_out = dl(&sc.density_out, n * dens_w)?;
                let sh = dl(&sc.sh, n * n_sh)?;
                let sigma = dl(&sc.sigma, n)?;
                let color_in = dl(&sc.color_in, n * col_w)?;
                let rgb = dl(&sc.rgb, 3 * n)?;

                let mut c = cmp("hash_encode");
                c.floats(
                    "encoded",
                    &encoded,
                    &scene.hash_forward(&m.positions, &p.table.values),
                );
                checks.push(c.finish());
                let (want, density_act) = scene.density_forward(&encoded, &p.density.values, n);
                let mut c = cmp("density_mlp");
                c.floats("density_out", &density_out, &want);
                checks.push(c.finish());
                let mut c = cmp("sh_encode");
                c.floats("sh", &sh, &scene.sh(&m.dirs));
                checks.push(c.finish());
                let want = scene.glue_forward(&density_out, &sh);
                let mut c = cmp("field_glue");
                c.floats("sigma", &sigma, &want.sigma);
                c.floats("color_in", &color_in, &want.color_in);
                checks.push(c.finish());
                let (want, color_act) = scene.color_forward(&color_in, &p.color.values, n);
                let mut c = cmp("color_mlp");
                c.floats("rgb", &rgb, &want);
                checks.push(c.finish());
                acts = (density_act, color_act);
                fwd_dev = vec![encoded, density_out, sigma, color_in, rgb];
                host = Some(p);
            }
            Stage::Composite => {
                let (b, m) = (
                    batch.as_ref().expect("batch"),
                    march.as_ref().expect("march"),
                );
                let empty = Vec::new();
                let (sigma, rgb) = match fwd_dev.as_slice() {
                    [_, _, s, _, r] => (s, r),
                    _ => (&empty, &empty),
                };
                let samples = RaySamples {
                    rays: &m.rays,
                    sigma,
                    rgb,
                    dt: &m.dt,
                    t: &m.t,
                };
                let got_fwd = CompositeOutput {
                    color: dl(&d.fwd[0], 3 * n_rays)?,
                    opacity: dl(&d.fwd[1], n_rays)?,
                    depth: dl(&d.fwd[2], n_rays)?,
                    samples_used: ctx.download::<u32>(&d.fwd[3])?[..n_rays].to_vec(),
                    ..CompositeOutput::default()
                };
                let want = scene.composite_forward(&samples, &b.background);
                let mut c = cmp("composite_fwd");
                c.floats("color", &got_fwd.color, &want.color);
                c.floats("opacity", &got_fwd.opacity, &want.opacity);
                c.floats("depth", &got_fwd.depth, &want.depth);
                c.ints("samples_used", &got_fwd.samples_used, &want.samples_used);
                checks.push(c.finish());
                // The backward's oracle reads the device's forward.
                let want = scene.composite_backward(&samples, &b.target, &got_fwd);
                let d_sigma = dl(&sc.d_sigma, n)?;
                let d_rgb = dl(&sc.d_rgb, 3 * n)?;
                let mut c = cmp("composite_bwd_loss");
                c.floats("d_sigma", &d_sigma, &want.d_sigma);
                c.floats("d_rgb", &d_rgb, &want.d_rgb);
                c.floats("loss", &dl(&d.loss, n_rays)?, &want.loss);
                checks.push(c.finish());
                comp = Some((d_sigma, d_rgb));
            }
            Stage::FieldBackward => {
                let m = march.as_ref().expect("march");
                let p = host.as_ref().expect("forward first");
                let (d_sigma, d_rgb) = comp.as_ref().expect("composite first");
                let [encoded, density_out, _, color_in, rgb] = fwd_dev.as_slice() else {
                    return Err(Error::Invalid("step check: no field forward".into()));
                };
                dev_grads = field
                    .groups()
                    .iter()
                    .map(|(_, g)| ctx.download::<f32>(&g.grads))
                    .collect::<Result<_>>()?;
                let (d_color_in, want_color) =
                    scene.color_backward(&p.color.values, color_in, &acts.1, rgb, d_rgb);
                let mut c = cmp("color_mlp_bwd");
                c.floats("d_color_weights", &dev_grads[2], &want_color);
                checks.push(c.finish());
                let view = FieldForwardView {
                    sigma_len: n,
                    encoded,
                    density_out,
                    density_act: &acts.0,
                };
                let (d_encoded, want_density) =
                    scene.density_backward(&p.density.values, &view, d_sigma, &d_color_in);
                let mut c = cmp("density_mlp_bwd");
                c.floats("d_density_weights", &dev_grads[1], &want_density);
                checks.push(c.finish());
                let want_table =
                    scene.hash_backward(&m.positions, &d_encoded, p.table.values.len());
                let mut c = cmp("hash_encode_bwd");
                c.floats("d_table", &dev_grads[0], &want_table);
                checks.push(c.finish());
            }
            Stage::Adam => {
                let mut p = host.take().expect("forward first");
                let got = HostParams::download(ctx, field)?;
                let mut c = cmp("adam");
                let groups = [
                    ("table", &mut p.table, &got.table, &dev_grads[0]),
                    ("density", &mut p.density, &got.density, &dev_grads[1]),
                    ("color", &mut p.color, &got.color, &dev_grads[2]),
                ];
                for (name, want, got, grads) in groups {
                    scene.adam(want, grads, step, name == "table");
                    c.floats(&format!("{name} values"), &got.values, &want.values);
                    c.floats(&format!("{name} m"), &got.m, &want.m);
                    c.floats(&format!("{name} v"), &got.v, &want.v);
                }
                checks.push(c.finish());
            }
        }
        Ok(())
    })?;
    for &stage in STAGES {
        if !checks.iter().any(|c| c.stage == stage) {
            checks.push(StageCheck {
                stage: stage.to_string(),
                elements: 0,
                max_abs: f64::NAN,
                max_rel: f64::NAN,
                tolerance: tolerance(stage),
                pass: false,
                detail: "did not run: the batch marched no samples".into(),
            });
        }
    }
    Ok(checks)
}

/// A table of the checks, one stage a line.
pub fn format_checks(checks: &[StageCheck]) -> String {
    let mut s = format!(
        "{:<20} {:>9} {:>10} {:>10} {:>9} {:>4}  {}\n",
        "stage", "values", "max abs", "max rel", "tol", "ok", "worst"
    );
    for c in checks {
        s += &format!(
            "{:<20} {:>9} {:>10.2e} {:>10.2e} {:>9.0e} {:>4}  {}\n",
            c.stage,
            c.elements,
            c.max_abs,
            c.max_rel,
            c.tolerance,
            if c.pass { "pass" } else { "FAIL" },
            c.detail
        );
    }
    s
}

/// Seed of the checked and timed batches (any fixed value).
pub const CHECK_SEED: u32 = 0x5EED;

/// A device step and the oracle's view of `trainer`'s current state, for a
/// batch of `n_rays` rays.
pub fn prepare<'c>(
    ctx: &'c Context,
    dataset: &Dataset,
    trainer: &crate::nerf::trainer::Trainer<'_>,
    n_rays: u32,
) -> Result<(DeviceStep<'c>, OracleScene)> {
    let cfg = &trainer.field.config;
    let dev = DeviceStep::new(
        ctx,
        dataset,
        cfg,
        n_rays,
        trainer.field.scratch.train_capacity,
        trainer.field.scratch.capacity,
    )?;
    let scene = OracleScene::new(
        ctx,
        dataset,
        cfg,
        trainer.march_params(),
        trainer.grid().bitfield(),
    )?;
    Ok((dev, scene))
}

/// Checks the trainer's next step, on a batch of `n_rays` rays, stage by
/// stage (updates the trainer's parameters as that step would).
pub fn check_trainer(
    ctx: &Context,
    dataset: &Dataset,
    trainer: &crate::nerf::trainer::Trainer<'_>,
    n_rays: u32,
    perturb: Option<&Perturb>,
) -> Result<Vec<StageCheck>> {
    let (dev, scene) = prepare(ctx, dataset, trainer, n_rays)?;
    check_step(
        ctx,
        &dev,
        &trainer.field,
        trainer.march_params(),
        trainer.grid().bitfield(),
        &scene,
        CHECK_SEED,
        trainer.step_count() + 1,
        perturb,
    )
}

/// The device step against the oracle step on the same batch.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SpeedReport {
    /// Rays in the batch.
    pub rays: u32,
    /// Samples marched and evaluated (the same on both).
    pub samples: u32,
    /// Device step wall milliseconds (every submission and the totals read-back).
    pub device_ms: super::Spread,
    /// Oracle step wall milliseconds (one core).
    pub oracle_ms: super::Spread,
    /// Oracle stage milliseconds of the median run.
    pub oracle_stage_ms: Vec<(String, f64)>,
    /// Samples per second of the device step (median).
    pub device_samples_per_second: f64,
    /// Samples per second of the oracle step (median).
    pub oracle_samples_per_second: f64,
    /// How many times faster the device step is.
    pub speedup: f64,
}

/// Times the trainer's next step on a batch of `n_rays` rays, through the
/// oracles (`oracle_repeats` runs) and on the device (`warmup` untimed runs,
/// then `repeats`), from the same state.
pub fn compare_speed(
    ctx: &Context,
    dataset: &Dataset,
    trainer: &crate::nerf::trainer::Trainer<'_>,
    n_rays: u32,
    warmup: usize,
    repeats: usize,
    oracle_repeats: usize,
) -> Result<SpeedReport> {
    let (dev, scene) = prepare(ctx, dataset, trainer, n_rays)?;
    let field = &trainer.field;
    let host = HostParams::download(ctx, field)?;
    let step = trainer.step_count() + 1;
    let mut oracle_runs = Vec::new();
    for _ in 0..oracle_repeats.max(1) {
        let mut p = host.clone();
        oracle_runs.push(oracle_step(
            &scene,
            &mut p,
            CHECK_SEED,
            step,
            n_rays,
            dev.capacity,
        ));
    }
    oracle_runs.sort_by(|a, b| a.total_ms.total_cmp(&b.total_ms));
    let oracle_ms = super::Spread::of(&oracle_runs.iter().map(|r| r.total_ms).collect::<Vec<_>>());
    let median = &oracle_runs[oracle_runs.len() / 2];
    let (params, bitfield) = (trainer.march_params(), trainer.grid().bitfield());
    let mut device = Vec::new();
    let mut samples = 0;
    for i in 0..warmup + repeats.max(1) {
        let start = Instant::now();
        samples = dev.run(field, params, bitfield, CHECK_SEED, step, |_, _, _| Ok(()))?;
        if i >= warmup {
            device.push(start.elapsed().as_secs_f64() * 1e3);
        }
    }
    if samples != median.samples {
        return Err(Error::Invalid(format!(
            "oracle step: the device marched {samples} samples, the oracle {}",
            median.samples
        )));
    }
    let device_ms = super::Spread::of(&device);
    let rate = |ms: f64| samples as f64 / (ms.max(1e-9) * 1e-3);
    Ok(SpeedReport {
        rays: n_rays,
        samples,
        device_samples_per_second: rate(device_ms.median),
        oracle_samples_per_second: rate(oracle_ms.median),
        speedup: oracle_ms.median / device_ms.median.max(1e-9),
        device_ms,
        oracle_ms,
        oracle_stage_ms: median.stage_ms.clone(),
    })
}
