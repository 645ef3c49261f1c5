//! Training on the device, Instant-NGP style: a batch of rays across all
//! training images, marched through the occupancy grid, the field forward,
//! compositing + loss + its backward, the field backward, Adam; the occupancy
//! grid refreshed every few steps. Only counters and losses are read back.

use std::collections::BTreeMap;

use crate::data::camera::Camera;
use crate::data::{Aabb, Dataset};
use crate::error::{Error, Result};
use crate::kernels::composite::{
    CompositeRound, Compositor, DistortionLoss, ForwardBuffers, GradientBuffers, Loss,
    SampleBuffers, ROUND_STATE,
};
use crate::kernels::finite_check::FiniteCheck;
use crate::kernels::march::{MarchBuffers, MarchParams, Marcher, RayBuffers as MarchRays};
use crate::kernels::occupancy::{CellSelection, GridLayout, OccupancyConfig, OccupancyGrid};
use crate::kernels::ray_batch::CameraTable;
use crate::kernels::ray_batch::{RayBatch, RayBatchOptions, RayGenerator, TrainImages};
use crate::kernels::reduce::ReduceSum;
use crate::kernels::render_fused::{
    check_supported, FieldBuffers, FusedFootprint, FusedRenderer, RenderBuffers, RenderPath,
};
use crate::kernels::sample_footprint::{grid_units_per_world, SampleFootprint};
use crate::nerf::checkpoint::{Checkpoint, Tensor, OCCUPANCY_TENSOR};
use crate::nerf::config::{ModelConfig, WarpCodes};
use crate::nerf::field::{Appearance, Field};
use crate::nerf::poses::PoseRefinement;
pub use crate::nerf::scene::SceneInfo;
use crate::nerf::stages;
use crate::oracle::composite::RayState;
use crate::vk::{Buffer, Context};

/// A rendered view: linear RGB composited on the background, expected depth
/// (along the ray) and opacity, row-major.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// [h, w, 3] f32.
    pub rgb: Vec<f32>,
    /// [h, w] f32, expected distance along the ray (weighted by opacity).
    pub depth: Vec<f32>,
    /// [h, w] f32.
    pub opacity: Vec<f32>,
    /// [h, w] f32, median distance along the ray: where the accumulated
    /// weight reaches 0.5 (0 where the opacity stays below 0.5).
    pub median_depth: Vec<f32>,
    /// Samples composited over all pixels (those after early termination
    /// not counted).
    pub samples: u64,
    /// Samples the field evaluated (the staged path's last round of a ray
    /// marches past where it terminates; the fused path evaluates only what
    /// it composites).
    pub samples_evaluated: u64,
    /// Device milliseconds by stage, summed over the view (timestamp scopes).
    pub stage_ms: Vec<(String, f64)>,
}

impl Rendered {
    /// An empty view of `width x height` pixels, to be filled chunk by chunk.
    pub(crate) fn empty(width: u32, height: u32) -> Self {
        let pixels = width as usize * height as usize;
        Rendered {
            width,
            height,
            rgb: Vec::with_capacity(3 * pixels),
            depth: Vec::with_capacity(pixels),
            opacity: Vec::with_capacity(pixels),
            median_depth: Vec::with_capacity(pixels),
            samples: 0,
            samples_evaluated: 0,
            stage_ms: Vec::new(),
        }
    }

    /// Adds each stage's device time to the view's totals.
    pub(crate) fn add_stages(&mut self, stages: Vec<crate::vk::ScopeTiming>) {
        for st in stages {
            match self.stage_ms.iter_mut().find(|(n, _)| *n == st.name) {
                Some(e) => e.1 += st.ms,
                None => self.stage_ms.push((st.name, st.ms)),
            }
        }
    }
}

/// The checkpoint tensor of the training cameras' pose corrections
/// (`[C, 6]`: omega, tau per camera; `pose_refinement`).
pub const POSE_TENSOR: &str = "pose_corrections";

/// Huber loss threshold on colour residuals.
pub const HUBER_DELTA: f32 = 0.1;

/// With `sampling.compact_samples`: marched samples per step at most, in
/// units of `batch_samples` (the trained ones), where the device's storage
/// buffers allow it.
pub const COMPACT_HEADROOM: u32 = 4;

/// What one step did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StepStats {
    /// Step number (1-based).
    pub step: u32,
    /// Rays in the batch.
    pub rays: u32,
    /// Samples trained on (those marched, or with compaction those kept).
    pub samples: u32,
    /// Samples marched (with compaction, evaluated by the inference pass).
    pub marched: u32,
    /// Samples the batch's rays asked the marcher for: above `marched`, the
    /// marcher's capacity cut the batch and its last rays were not trained.
    pub wanted: u32,
    /// Mean loss per ray, when it was read back this step.
    pub loss: Option<f32>,
    /// Device time of each stage of the step (timestamp scopes).
    pub stages: Vec<crate::vk::ScopeTiming>,
    /// What the batch's rays rendered against their targets, read back with
    /// the loss (`None` on other steps, and for models that do not read it).
    pub batch: Option<BatchStats>,
    /// The parameter groups ([`crate::nerf::model::Model::parameter_group_names`]'s
    /// order, bit `i` for group `i`) whose gradients held an infinite or NaN
    /// value this step: when not 0, Adam was not applied (the step is
    /// skipped; the step count still advances).
    pub nonfinite_gradients: u32,
    /// The parameter groups (bits as `nonfinite_gradients`) holding an
    /// infinite or NaN value after this step, checked when the loss is read.
    pub nonfinite_parameters: u32,
}

/// Statistics of a training batch's rendered rays against their targets,
/// for the watchdogs ([`crate::nerf::watchdog`]): a few numbers from a
/// readback of the batch's colours, opacities and backgrounds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct BatchStats {
    /// Rays in the batch.
    pub rays: u32,
    /// Rays with opacity above 0.5: those the colour spreads are over.
    pub opaque_rays: u32,
    /// Spread of the predicted surface colours over the opaque rays: each
    /// ray's colour with its background's share taken out,
    /// `(c - (1 - a) bg) / a`, the standard deviation over rays of each
    /// channel, averaged over the three channels.
    pub color_spread: f32,
    /// The same of the targets' colours over the same rays (as they are:
    /// the target's alpha is not in the batch).
    pub target_spread: f32,
    /// Mean opacity (1 - the final transmittance) over the rays.
    pub mean_opacity: f32,
    /// Fraction of rays with opacity above 0.5.
    pub opaque_fraction: f32,
    /// Fraction of rays with opacity above 0.99.
    pub solid_fraction: f32,
}

impl BatchStats {
    /// The statistics of `n` rays: `color`, `target`, `background`:
    /// `[n, 3]` f32 (at least), `opacity`: `[n]` f32 (at least).
    pub fn of(
        n: usize,
        color: &[f32],
        target: &[f32],
        opacity: &[f32],
        background: &[f32],
    ) -> Self {
        let o = &opacity[..n];
        let opaque: Vec<usize> = (0..n).filter(|&r| o[r] > 0.5).collect();
        let spread = |value: &dyn Fn(usize, usize) -> f64| -> f32 {
            if opaque.is_empty() {
                return 0.0;
            }
            let k = opaque.len() as f64;
            let mut total = 0.0f64;
            for c in 0..3 {
                let (mut s, mut s2) = (0.0f64, 0.0f64);
                for &r in &opaque {
                    let v = value(r, c);
                    s += v;
                    s2 += v * v;
                }
                let mean = s / k;
                total += (s2 / k - mean * mean).max(0.0).sqrt();
            }
            (total / 3.0) as f32
        };
        let surface = |r: usize, c: usize| {
            let a = o[r] as f64;
            (color[3 * r + c] as f64 - (1.0 - a) * background[3 * r + c] as f64) / a
        };
        let frac = |t: f32| o.iter().filter(|&&a| a > t).count() as f32 / n.max(1) as f32;
        BatchStats {
            rays: n as u32,
            opaque_rays: opaque.len() as u32,
            color_spread: spread(&surface),
            target_spread: spread(&|r, c| target[3 * r + c] as f64),
            mean_opacity: (o.iter().map(|&a| a as f64).sum::<f64>() / n.max(1) as f64) as f32,
            opaque_fraction: frac(0.5),
            solid_fraction: frac(0.99),
        }
    }
}

/// Per-sample buffers of the marcher.
struct Samples {
    rays: Buffer,
    positions: Buffer,
    dirs: Buffer,
    dt: Buffer,
    t: Buffer,
    totals: Buffer,
}

/// The trainer: owns the field, the grid and every buffer of a step.
pub struct Trainer<'c> {
    ctx: &'c Context,
    /// The field being trained.
    pub field: Field,
    /// The scene box (the occupancy grid's innermost cascade).
    pub aabb: Aabb,
    /// The scene: its kind, NDC and capture transform (stored in checkpoints).
    pub scene: SceneInfo,
    /// The training images (`None` for a model loaded to render only).
    images: Option<TrainImages>,
    raygen: RayGenerator,
    batch: RayBatch,
    grid: OccupancyGrid,
    marcher: Marcher,
    params: MarchParams,
    compositor: Compositor,
    reduce: ReduceSum,
    samples: Samples,
    fwd: [Buffer; 4],
    loss: Buffer,
    loss_sum: Buffer,
    cells_positions: Buffer,
    cells_indices: Buffer,
    max_rays: u32,
    rays: u32,
    step: u32,
    seed: u32,
    /// Compaction is on (configured, and the marcher's capacity has room).
    compact: bool,
    /// Models whose hash grid weights its levels by the samples' footprint
    /// (`instant_ngp_mip`): the kernel that writes the field's
    /// `scratch.footprint` after every march, with the march domain's grid
    /// units per world unit.
    footprint: Option<(SampleFootprint, f32)>,
    render_path: std::cell::Cell<RenderPath>,
    fused: std::sync::OnceLock<FusedRenderer>,
    round: std::sync::OnceLock<CompositeRound>,
    /// The guard: checks the gradients before Adam (and the parameters when
    /// the loss is read) for infinite or NaN values.
    finite: FiniteCheck,
    /// `[1]` u32: bit `i` for a non-finite gradient of group `i`, bit
    /// `16 + i` for a non-finite parameter.
    finite_flag: Buffer,
    /// Test hook ([`Trainer::inject_gradient_fault`]): the group whose
    /// gradients the next step overwrites with NaN.
    fault: Option<usize>,
    /// The training cameras' learned pose corrections (`pose_refinement`).
    poses: Option<PoseRefinement>,
}

impl<'c> Trainer<'c> {
    /// A trainer for `dataset`'s training frames with `config`.
    pub fn new(
        ctx: &'c Context,
        dataset: &Dataset,
        config: &ModelConfig,
        seed: u64,
    ) -> Result<Self> {
        if dataset.frames.is_empty() {
            return Err(Error::Invalid("trainer: the dataset has no frames".into()));
        }
        let mut t = Self::build(
            ctx,
            SceneInfo::of(dataset),
            Some(&dataset.frames),
            config,
            seed,
        )?;
        if let Some(d) = t.field.deformation.as_mut() {
            // The background loss's static points, in the field's [0, 1]^3
            // (positions normalised to the march domain, as the marcher's).
            let domain = t.scene.domain();
            let (min, size) = (domain.min, domain.size());
            let points: Vec<[f32; 3]> = dataset
                .background_points
                .iter()
                .map(|p| ((*p - min) / size).to_array())
                .filter(|p| p.iter().all(|c| (0.0..=1.0).contains(c)))
                .collect();
            d.set_static_points(ctx, &points)?;
            if d.config.codes == WarpCodes::Time {
                d.set_time_codes(ctx, &dataset.warp_code_times(d.config.images)?)?;
            }
        }
        Ok(t)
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
        if config.dense.is_some() {
            return Err(Error::Invalid(format!(
                "trainer: preset '{}' is a dense model; build it with nerf::model::new_model",
                config.preset
            )));
        }
        let capacity = config.batch_samples;
        check_batch(config, ctx.info())?;
        // With compaction the marcher and the network's inference pass see
        // every marched sample, several times the trained ones, as far as
        // the widest per-sample scratch buffer fits a storage buffer (and
        // the heap, and the workgroup count). (Activations and gradients
        // are sized to the trained samples alone.)
        let fits = config.batch_fit(ctx.info()).marched;
        let march_capacity = capacity
            .saturating_mul(COMPACT_HEADROOM)
            .min(fits)
            .max(capacity);
        let compact = config.sampling.compact_samples && march_capacity >= 2 * capacity;
        let march_capacity = if compact { march_capacity } else { capacity };
        let field = Field::with_capacities(ctx, config, march_capacity, capacity, seed)
            .map_err(|e| with_batch_hint(e, capacity))?;
        let s = &config.sampling;
        let layout = GridLayout::new(s.grid_resolution, s.cascades).ok_or_else(|| {
            Error::Invalid(format!(
                "sampling.grid_resolution {} must be a power of two from 4 to 512 and \
                 sampling.cascades {} from 1 to 8",
                s.grid_resolution, s.cascades
            ))
        })?;
        if s.cascades != scene.cascades {
            return Err(Error::Invalid(format!(
                "trainer: the model has {} occupancy cascade(s), the scene {} ({} scene); \
                 build the configuration with ModelConfig::preset_for",
                s.cascades, scene.cascades, scene.kind
            )));
        }
        let aabb = scene.aabb();
        let grid = OccupancyGrid::new(
            ctx,
            &aabb,
            layout,
            OccupancyConfig {
                decay: s.density_decay,
                threshold: s.density_threshold,
            },
        )?;
        let params =
            MarchParams::new(&aabb, layout, s.cone_angle, s.max_samples_per_ray).with_near(s.near);
        let max_rays = (capacity / 4).max(1024);
        let c = march_capacity as u64;
        let samples = Samples {
            rays: ctx.create_buffer("march rays", 8 * max_rays as u64)?,
            positions: ctx.create_buffer("march positions", 12 * c)?,
            dirs: ctx.create_buffer("march dirs", 12 * c)?,
            dt: ctx.create_buffer("march dt", 4 * c)?,
            t: ctx.create_buffer("march t", 4 * c)?,
            totals: ctx.create_buffer("march totals", 8)?,
        };
        let r = max_rays as u64;
        let fwd = [
            ctx.create_buffer("ray color", 12 * r)?,
            ctx.create_buffer("ray opacity", 4 * r)?,
            ctx.create_buffer("ray depth", 4 * r)?,
            ctx.create_buffer("ray samples used", 4 * r)?,
        ];
        let poses = match config.pose_refinement {
            Some(p) => {
                if scene.ndc.is_some() {
                    return Err(Error::Invalid(
                        "pose refinement (--refine-poses) corrects world-space rays; this \
                         forward-facing scene's rays are in NDC, which it does not support yet"
                            .into(),
                    ));
                }
                Some(PoseRefinement::new(ctx, p, &scene.cameras(), max_rays)?)
            }
            None => None,
        };
        // Cell batches for the occupancy update go through the field's scratch.
        Ok(Trainer {
            poses,
            ctx,
            images: match images {
                Some(frames) => Some(TrainImages::from_frames(ctx, frames, scene.ndc)?),
                None => None,
            },
            raygen: RayGenerator::new(ctx)?,
            batch: RayBatch::new(ctx, max_rays)?,
            marcher: Marcher::new(ctx, max_rays)?,
            compositor: Compositor::new(ctx, s.transmittance_threshold)?.with_distortion(
                (s.distortion > 0.0).then(|| DistortionLoss {
                    weight: s.distortion,
                    scale: 0.5 * aabb.size().max_element(),
                }),
            )?,
            reduce: ReduceSum::new(ctx, max_rays as u64)?,
            loss: ctx.create_buffer("ray loss", 4 * r)?,
            loss_sum: ctx.create_buffer("loss sum", 8)?,
            cells_positions: ctx.create_buffer("cell positions", 12 * capacity as u64)?,
            cells_indices: ctx.create_buffer("cell indices", 4 * capacity as u64)?,
            field,
            aabb,
            scene,
            grid,
            params,
            samples,
            fwd,
            max_rays,
            rays: 4096.min(max_rays),
            step: 0,
            seed: seed as u32,
            compact,
            footprint: if config.encoding.footprint_weighting {
                Some((SampleFootprint::new(ctx)?, grid_units_per_world(&params)))
            } else {
                None
            },
            render_path: std::cell::Cell::new(RenderPath::for_model(ctx, config)),
            fused: std::sync::OnceLock::new(),
            round: std::sync::OnceLock::new(),
            finite: FiniteCheck::new(ctx)?,
            finite_flag: ctx.create_buffer("finite flag", 4)?,
            fault: None,
        })
    }

    /// Records, for a footprint-weighted grid, each sample's footprint from
    /// the last march's ranges and `t` and the rays' cones (`radius`, `[n_rays]`
    /// f32) into the field's scratch, for every sample slot the marcher may
    /// have written (inside the caller's timing scope: part of the march).
    /// Nothing for a plain grid.
    fn record_footprint<'a>(
        &'a self,
        rec: &mut crate::vk::Recorder<'a>,
        radius: &'a Buffer,
        n_rays: u32,
    ) -> Result<()> {
        let (Some((kernel, scale)), Some(out)) = (&self.footprint, &self.field.scratch.footprint)
        else {
            return Ok(());
        };
        let s = &self.samples;
        kernel.record(
            rec,
            &s.rays,
            &s.t,
            radius,
            out,
            *scale,
            n_rays,
            self.field.scratch.capacity,
        )
    }

    /// The marcher's outputs, as the marcher writes them.
    fn march_buffers(&self) -> MarchBuffers<'_> {
        let s = &self.samples;
        MarchBuffers {
            rays: &s.rays,
            positions: &s.positions,
            dirs: &s.dirs,
            dt: &s.dt,
            t: &s.t,
            totals: &s.totals,
        }
    }

    /// The compositor's per-sample inputs: the marcher's ranges and steps, the field's sigma and rgb.
    fn sample_buffers(&self) -> SampleBuffers<'_> {
        let (s, sc) = (&self.samples, &self.field.scratch);
        SampleBuffers {
            rays: &s.rays,
            sigma: &sc.sigma,
            rgb: &sc.rgb,
            dt: &s.dt,
            t: &s.t,
        }
    }

    /// The compositor's per-ray outputs.
    fn forward_buffers(&self) -> ForwardBuffers<'_> {
        ForwardBuffers {
            color: &self.fwd[0],
            opacity: &self.fwd[1],
            depth: &self.fwd[2],
            samples_used: &self.fwd[3],
        }
    }

    /// Steps taken.
    pub fn step_count(&self) -> u32 {
        self.step
    }

    /// The device context it trains on.
    pub fn context(&self) -> &'c Context {
        self.ctx
    }

    /// The training cameras' pose refinement, where the model refines them.
    pub fn pose_refinement(&self) -> Option<&PoseRefinement> {
        self.poses.as_ref()
    }

    /// The occupancy grid.
    pub fn grid(&self) -> &OccupancyGrid {
        &self.grid
    }

    /// The march parameters (step sizes, box).
    pub fn march_params(&self) -> &MarchParams {
        &self.params
    }

    /// Refreshes the occupancy grid: every cell during warm-up, then a random
    /// quarter of them, in batches the field's scratch holds, folded into one
    /// update (the grid decays once per refresh).
    fn update_grid(&self) -> Result<()> {
        let cells = self.grid.layout().cells();
        let warm = self.step <= self.field.config.sampling.warmup_steps;
        let todo = if warm { cells } else { (cells / 4).max(1) };
        let chunk = self
            .field
            .scratch
            .capacity
            .min(self.cells_indices.size() as u32 / 4);
        // One update over every batch: the splat is cleared once and the
        // grid decays once (`record_update_finish`), as in Instant-NGP.
        // A moving scene's grid holds where anything is at any instant: each
        // refresh sees the density at one training frame's instant, drawn
        // at random, and the grid's decay (a cell stays occupied for many
        // refreshes after it was last dense) keeps the union of recent ones.
        let frame = match &self.field.deformation {
            Some(d) => Appearance::Frame(
                (self.seed ^ self.step.wrapping_mul(0x85EB_CA6B)).wrapping_mul(0x9E37_79B9)
                    % d.config.images,
            ),
            None => Appearance::Mean,
        };
        let mut rec = self.ctx.recorder();
        self.grid.record_update_begin(&mut rec);
        self.ctx.submit(rec)?;
        let mut done = 0;
        while done < todo {
            let n = chunk.min(todo - done);
            let sel = if warm {
                CellSelection::Range { first: done }
            } else {
                CellSelection::Random {
                    seed: self.seed ^ self.step.wrapping_mul(0x9E37_79B9) ^ done,
                }
            };
            let mut rec = self.ctx.recorder();
            let jitter = Some(self.step ^ done);
            self.grid.record_sample(
                &mut rec,
                sel,
                n,
                jitter,
                &self.cells_positions,
                &self.cells_indices,
            )?;
            self.field
                .record_density_at(&mut rec, &self.cells_positions, frame, n)?;
            self.grid.record_update_splat(
                &mut rec,
                &self.cells_indices,
                &self.field.scratch.sigma,
                n,
            )?;
            self.ctx.submit(rec)?;
            done += n;
        }
        let mut rec = self.ctx.recorder();
        self.grid.record_update_finish(&mut rec)?;
        self.grid.record_bitfield(&mut rec)?;
        self.ctx.submit(rec)?;
        Ok(())
    }

    /// The batch and scratch sizes this trainer chose for its device, in
    /// words: the trained samples a batch, the samples the marcher may write
    /// (several times more with compaction, as far as the widest per-sample
    /// buffer fits the device's storage-buffer range) and the rays a batch
    /// may hold.
    pub fn sizes_summary(&self) -> String {
        let range = self.ctx.info().max_storage_buffer_range;
        format!(
            "{} samples trained a batch; marcher capacity {} samples ({}; storage-buffer \
             range {} MiB); up to {} rays a batch",
            self.field.config.batch_samples,
            self.field.scratch.capacity,
            match (self.compact, self.field.config.sampling.compact_samples) {
                (true, _) => "sample compaction on",
                (false, false) => "sample compaction off in the configuration",
                (false, true) => "sample compaction off: twice the batch does not fit",
            },
            range >> 20,
            self.max_rays
        )
    }

    /// Compiles the field's network kernels in parallel on `threads` threads
    /// ([`crate::nerf::field::Field::precompile_parallel`]).
    pub fn precompile(&self, threads: usize) -> Result<usize> {
        self.field.precompile_parallel(self.ctx, threads)
    }

    /// How [`Trainer::render`] renders (by default [`RenderPath::for_device`]).
    pub fn render_path(&self) -> RenderPath {
        self.render_path.get()
    }

    /// Chooses how [`Trainer::render`] renders. [`RenderPath::Fused`] needs a
    /// model the fused kernel supports (`render_fused::check_supported`).
    pub fn set_render_path(&self, path: RenderPath) -> Result<()> {
        if path == RenderPath::Fused {
            check_supported(&self.field.config).map_err(Error::Invalid)?;
        }
        self.render_path.set(path);
        Ok(())
    }

    /// The fused renderer, generated and compiled at its first use.
    fn fused_renderer(&self) -> Result<&FusedRenderer> {
        if let Some(r) = self.fused.get() {
            return Ok(r);
        }
        let r = FusedRenderer::new(self.ctx, &self.field.config)?;
        Ok(self.fused.get_or_init(|| r))
    }

    /// Renders `camera` over `background` with the current field (no jitter),
    /// in chunks of rays, by [`Trainer::render_path`]: the staged path
    /// (marching in rounds, each round's samples through the field's batched
    /// kernels and composited onto per-ray state) or the fused per-ray kernel.
    pub fn render(&self, camera: &Camera, background: [f32; 3]) -> Result<Rendered> {
        self.render_at(camera, background, None)
    }

    /// [`Trainer::render`] of the scene at training frame `frame`'s instant:
    /// a deformable model (`nerfies`) warps by that frame's code (`None`:
    /// its canonical template); a static model renders the same scene
    /// whatever the frame.
    pub fn render_at(
        &self,
        camera: &Camera,
        background: [f32; 3],
        frame: Option<u32>,
    ) -> Result<Rendered> {
        self.field.refresh_mean_code(self.ctx)?;
        let frame = frame.filter(|_| self.field.deformation.is_some());
        // A camera of the dataset's frame, in the refined model's.
        let aligned = match &self.poses {
            Some(p) => p.to_model(self.ctx)?.apply_camera(camera),
            None => *camera,
        };
        let camera = &aligned;
        let table = CameraTable::with_ndc(self.ctx, std::slice::from_ref(camera), self.scene.ndc)?;
        let mut out = self.render_table(&table, camera, background, frame)?;
        if let Some(ndc) = &self.scene.ndc {
            crate::nerf::scene::ndc_depth_to_world(ndc, camera, &mut out);
        }
        Ok(out)
    }

    /// [`Trainer::render`] of camera 0 of `table` (`camera`), depths along the
    /// rays the table makes (NDC rays for forward-facing scenes).
    fn render_table(
        &self,
        table: &CameraTable,
        camera: &Camera,
        background: [f32; 3],
        frame: Option<u32>,
    ) -> Result<Rendered> {
        let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
        let pixels = w * h;
        let path = self.render_path.get();
        // The fused kernel and its median-depth output (the staged path keeps
        // the median in its per-ray state).
        let fused = match path {
            RenderPath::Fused => Some((
                self.fused_renderer()?,
                self.ctx
                    .create_buffer("render median depth", 4 * self.max_rays as u64)?,
            )),
            RenderPath::Staged => None,
        };
        let rb = self.batch.buffers();
        let mut out = Rendered::empty(w, h);
        let rays = MarchRays {
            origins: rb.origin,
            dirs: rb.direction,
        };
        let mut first = 0;
        while first < pixels {
            let n_rays = self.max_rays.min(pixels - first);
            let mut rec = self.ctx.recorder();
            rec.begin_scope("ray generation")?;
            self.raygen.record_render(
                &mut rec,
                table,
                0,
                first,
                n_rays,
                rb.origin,
                rb.direction,
                rb.radius,
            )?;
            rec.end_scope()?;
            let fwd = self.forward_buffers();
            if let Some((fused, median)) = &fused {
                let f = &self.field;
                rec.begin_scope("fused render")?;
                fused.record_footprint(
                    &mut rec,
                    &self.params,
                    &rays,
                    self.footprint.as_ref().map(|(_, scale)| FusedFootprint {
                        radius: rb.radius,
                        scale: *scale,
                    }),
                    self.grid.bitfield(),
                    &FieldBuffers {
                        table: &f.table.values,
                        density: &f.density_weights.values,
                        color: &f.color_weights.values,
                    },
                    &RenderBuffers {
                        color: fwd.color,
                        opacity: fwd.opacity,
                        depth: fwd.depth,
                        median_depth: median,
                        samples_used: fwd.samples_used,
                    },
                    n_rays,
                    background,
                    self.compositor.threshold(),
                )?;
                rec.end_scope()?;
                out.add_stages(self.ctx.submit(rec)?);
                let k = n_rays as usize;
                out.rgb
                    .extend_from_slice(&self.ctx.download::<f32>(&self.fwd[0])?[..3 * k]);
                out.opacity
                    .extend_from_slice(&self.ctx.download::<f32>(&self.fwd[1])?[..k]);
                out.depth
                    .extend_from_slice(&self.ctx.download::<f32>(&self.fwd[2])?[..k]);
                out.median_depth
                    .extend_from_slice(&self.ctx.download::<f32>(median)?[..k]);
                let used = self.ctx.download::<u32>(&self.fwd[3])?[..k]
                    .iter()
                    .map(|&u| u as u64)
                    .sum::<u64>();
                out.samples += used;
                out.samples_evaluated += used;
            } else {
                out.add_stages(self.ctx.submit(rec)?);
                self.render_rounds(&rays, n_rays, background, frame, &mut out)?;
            }
            first += n_rays;
        }
        Ok(out)
    }

    /// The staged path for `n_rays` rays whose origins and directions are in
    /// `rays`: marching in rounds of growing length (8, 16, 32, ... samples per
    /// ray; a round the field's slots cannot hold for every ray keeps its
    /// length for the next), each round's samples through the field's batched kernels and
    /// composited onto per-ray state, so that rays stop being marched, and
    /// their samples evaluated, once they terminate. Appends to `out`.
    fn render_rounds(
        &self,
        rays: &MarchRays<'_>,
        n_rays: u32,
        background: [f32; 3],
        frame: Option<u32>,
        out: &mut Rendered,
    ) -> Result<()> {
        let appearance = frame.map_or(Appearance::Mean, Appearance::Frame);
        let round = match self.round.get() {
            Some(r) => r,
            None => {
                let r = CompositeRound::new(self.ctx, self.compositor.threshold())?;
                self.round.get_or_init(|| r)
            }
        };
        let k = n_rays as usize;
        let state = self
            .ctx
            .buffer_from("render ray state", &CompositeRound::initial_state(k))?;
        let t_state = self.ctx.buffer_from("render march state", &vec![0f32; k])?;
        let s = &self.samples;
        let max = self.params.max_samples;
        let mut limit = 8.min(max);
        loop {
            let mut rec = self.ctx.recorder();
            let march_out = self.march_buffers();
            rec.begin_scope("march (rounds)")?;
            self.marcher.record_round(
                &mut rec,
                &self.params,
                rays,
                self.grid.bitfield(),
                &march_out,
                n_rays,
                limit,
                &t_state,
            )?;
            // The rays' cones: written with the rays by record_render.
            self.record_footprint(&mut rec, &self.batch.radius, n_rays)?;
            rec.end_scope()?;
            out.add_stages(self.ctx.submit(rec)?);
            let totals: Vec<u32> = self.ctx.download(&s.totals)?;
            let (n, wanted) = (totals[0], totals[1]);
            if wanted == 0 {
                break;
            }
            if n == 0 {
                return Err(Error::Limit(format!(
                    "render: the first ray's {limit} samples do not fit the field's {} slots",
                    self.field.scratch.capacity
                )));
            }
            out.samples_evaluated += n as u64;
            let mut rec = self.ctx.recorder();
            self.field
                .record_forward(&mut rec, &s.positions, &s.dirs, appearance, n, false)?;
            rec.begin_scope("composite (rounds)")?;
            round.record(&mut rec, &self.sample_buffers(), &state, &t_state, n_rays)?;
            rec.end_scope()?;
            out.add_stages(self.ctx.submit(rec)?);
            // A round that could not take every ray's samples (n < wanted)
            // left the rays it could not take where they were: they get the
            // same limit next round. Doubling it anyway let a ray first taken
            // in a late round march a long round past its termination (fox:
            // 158 samples a pixel evaluated for 76 composited).
            if n >= wanted {
                limit = (2 * limit).min(max);
            }
        }
        let st: Vec<f32> = self.ctx.download(&state)?;
        for v in st.chunks_exact(ROUND_STATE) {
            let ray = RayState::from_floats(v);
            for (c, bg) in ray.color.iter().zip(background) {
                out.rgb.push(c + ray.transmittance * bg);
            }
            out.opacity.push(ray.opacity);
            out.depth.push(ray.depth);
            out.median_depth.push(ray.median);
            out.samples += ray.samples as u64;
        }
        Ok(())
    }

    /// The parameters, the occupancy grid and the configuration as a checkpoint.
    pub fn checkpoint(&self) -> Result<Checkpoint> {
        let mut tensors = BTreeMap::new();
        let mut put = |name: &str, buf: &Buffer| -> Result<()> {
            let data: Vec<f32> = self.ctx.download(buf)?;
            tensors.insert(name.to_string(), Tensor::new(vec![data.len()], data));
            Ok(())
        };
        for (name, g) in self.field.groups() {
            put(name, &g.values)?;
            // Adam's moments, so that a resumed run continues the same optimisation.
            put(&format!("{name}.adam_m"), &g.m)?;
            put(&format!("{name}.adam_v"), &g.v)?;
        }
        put(OCCUPANCY_TENSOR, self.grid.grid())?;
        if let Some(p) = &self.poses {
            let g = &p.corrections;
            put(POSE_TENSOR, &g.values)?;
            put(&format!("{POSE_TENSOR}.adam_m"), &g.m)?;
            put(&format!("{POSE_TENSOR}.adam_v"), &g.v)?;
        }
        let mut metadata = BTreeMap::new();
        metadata.insert(
            "aabb".into(),
            serde_json::to_string(&[self.aabb.min.to_array(), self.aabb.max.to_array()])
                .unwrap_or_default(),
        );
        metadata.insert("seed".into(), self.seed.to_string());
        metadata.insert("rays".into(), self.rays.to_string());
        metadata.insert("scene".into(), self.scene.to_json());
        Ok(Checkpoint {
            config: self.field.config.clone(),
            step: self.step as u64,
            metadata,
            tensors,
        })
    }

    /// Restores parameters, grid and step count from `ck` (whose configuration
    /// must be this trainer's); the bitfield is rebuilt from the grid.
    pub fn restore(&mut self, ck: &Checkpoint) -> Result<()> {
        if ck.config != self.field.config {
            return Err(Error::Invalid(
                "checkpoint: its configuration differs from the trainer's".into(),
            ));
        }
        let mut buffers: Vec<(String, &Buffer)> = Vec::new();
        // Adam's moments are optional: a checkpoint without them (written for
        // distribution by `vknerf export checkpoint`, or by an older vknerf)
        // restores with zero moments, which only matters if training resumes
        // (and `train --resume` refuses it: model::check_optimiser_state).
        let has_moments = ck.tensor("hash_table.adam_m").is_ok();
        for (name, g) in self.field.groups() {
            buffers.push((name.to_string(), &g.values));
            if has_moments {
                buffers.push((format!("{name}.adam_m"), &g.m));
                buffers.push((format!("{name}.adam_v"), &g.v));
            } else {
                self.ctx.upload(&g.m, &vec![0f32; g.len as usize])?;
                self.ctx.upload(&g.v, &vec![0f32; g.len as usize])?;
            }
        }
        buffers.push((OCCUPANCY_TENSOR.into(), self.grid.grid()));
        if let Some(p) = &self.poses {
            let g = &p.corrections;
            buffers.push((POSE_TENSOR.into(), &g.values));
            if ck.tensor(&format!("{POSE_TENSOR}.adam_m")).is_ok() {
                buffers.push((format!("{POSE_TENSOR}.adam_m"), &g.m));
                buffers.push((format!("{POSE_TENSOR}.adam_v"), &g.v));
            }
        }
        for (name, buf) in buffers {
            let t = ck.tensor(&name)?;
            if 4 * t.data.len() as u64 != buf.size() {
                return Err(Error::Invalid(format!(
                    "checkpoint tensor '{name}' holds {} values, the model needs {}",
                    t.data.len(),
                    buf.size() / 4
                )));
            }
            self.ctx.upload(buf, &t.data)?;
        }
        let mut rec = self.ctx.recorder();
        self.grid.record_bitfield(&mut rec)?;
        self.ctx.submit(rec)?;
        if let Some(p) = self.poses.as_mut() {
            // The cameras the corrections are of: the training cameras the
            // checkpoint stored (this trainer may be built over held-out views).
            if let Some(scene) = crate::nerf::scene::SceneInfo::from_metadata(&ck.metadata)? {
                if scene.cameras.len() == p.config.cameras as usize {
                    p.set_given(&scene.cameras())?;
                }
            }
        }
        self.step = ck.step as u32;
        // What the step sets in the field (a deformable model's windows),
        // as they were when the checkpoint was written.
        self.field.set_step(self.step.max(1));
        if let Some(r) = ck.metadata.get("rays").and_then(|r| r.parse::<u32>().ok()) {
            self.rays = r.clamp(1, self.max_rays);
        }
        Ok(())
    }

    /// Test hook for the watchdogs: the next step overwrites every gradient
    /// of the parameter group `group` (a name of [`Field::groups`]) with NaN
    /// between the backward pass and the guard, as a numerical blow-up
    /// would, so the guard must skip that step's Adam.
    pub fn inject_gradient_fault(&mut self, group: &str) -> Result<()> {
        let names: Vec<&str> = self.field.groups().iter().map(|(n, _)| *n).collect();
        let i = names.iter().position(|n| *n == group).ok_or_else(|| {
            Error::Invalid(format!(
                "inject_gradient_fault: no parameter group '{group}' (the model has {})",
                names.join(", ")
            ))
        })?;
        self.fault = Some(i);
        Ok(())
    }

    /// One training step; reads the loss back when `read_loss`, with the
    /// batch's [`BatchStats`] and the parameters' finiteness. A step whose
    /// gradients hold an infinite or NaN value is not applied (no Adam:
    /// [`StepStats::nonfinite_gradients`]).
    pub fn step(&mut self, read_loss: bool) -> Result<StepStats> {
        let images = self.images.as_ref().ok_or_else(|| {
            Error::Invalid(
                "this model was loaded to render only (from its checkpoint, without a dataset); \
                 load it with the training data to train"
                    .into(),
            )
        })?;
        if let Some(a) = self.field.config.appearance {
            if a.images != images.n_images() {
                return Err(Error::Invalid(format!(
                    "trainer: the model has appearance codes for {} training images, this \
                     dataset has {}; train on the split the model was built for (rendering \
                     uses the mean code and works on any)",
                    a.images,
                    images.n_images()
                )));
            }
        }
        if let Some(p) = &self.poses {
            p.check_cameras(images.n_images() as usize)?;
        }
        self.step += 1;
        self.field.set_step(self.step);
        let fault = self.fault.take();
        let sampling = self.field.config.sampling;
        let mut stages = Vec::new();
        if self.step == 1 || self.step.is_multiple_of(sampling.update_interval.max(1)) {
            // Several submissions: its wall time stands for its device time.
            let start = std::time::Instant::now();
            self.update_grid()?;
            stages.push(crate::vk::ScopeTiming {
                name: stages::OCCUPANCY_UPDATE.into(),
                ms: start.elapsed().as_secs_f64() * 1e3,
            });
        }
        let n_rays = self.rays;
        let rb = self.batch.buffers();
        let s = &self.samples;
        let march_out = self.march_buffers();
        let mut rec = self.ctx.recorder();
        rec.begin_scope(stages::RAY_BATCH)?;
        // With pose refinement the batch is drawn from the given poses and
        // then corrected by each camera's learned pose.
        let drawn = match &self.poses {
            Some(p) => crate::kernels::ray_batch::RayBuffers {
                origin: &p.raw_origin,
                direction: &p.raw_direction,
                ..rb
            },
            None => rb,
        };
        self.raygen.record_batch(
            &mut rec,
            images,
            self.seed,
            self.step,
            &RayBatchOptions::default(),
            &drawn,
            n_rays,
        )?;
        if let Some(p) = &self.poses {
            p.record_apply(&mut rec, rb.pixel, (rb.origin, rb.direction), n_rays)?;
        }
        rec.end_scope()?;
        rec.begin_scope(stages::MARCH)?;
        self.marcher.record(
            &mut rec,
            &self.params,
            &MarchRays {
                origins: rb.origin,
                dirs: rb.direction,
            },
            self.grid.bitfield(),
            &march_out,
            n_rays,
            Some(self.seed ^ self.step),
        )?;
        self.record_footprint(&mut rec, rb.radius, n_rays)?;
        rec.end_scope()?;
        stages.extend(self.ctx.submit(rec)?);
        let totals: Vec<u32> = self.ctx.download(&s.totals)?;
        let marched = totals[0].min(self.field.scratch.capacity);
        let wanted = totals[1];
        let samples = self.sample_buffers();
        let fwd = self.forward_buffers();
        let appearance = Appearance::Training {
            rays: &s.rays,
            pixel: rb.pixel,
            n_rays,
        };
        let mut n = marched;
        if self.compact && marched > 0 {
            // Inference over every marched sample, composite to find where
            // each ray terminates, re-march keeping the samples in front.
            // A deformable model warps them by their images (where each ray
            // ends depends on the instant); others use the mean appearance.
            let inference = if self.field.deformation.is_some() {
                appearance
            } else {
                Appearance::Mean
            };
            let mut rec = self.ctx.recorder();
            rec.begin_scope(stages::COMPACTION)?;
            self.field.record_forward(
                &mut rec,
                &s.positions,
                &s.dirs,
                inference,
                marched,
                false,
            )?;
            self.compositor
                .record_forward(&mut rec, &samples, rb.background, &fwd, n_rays)?;
            self.marcher.record_limited(
                &mut rec,
                &self.params,
                &MarchRays {
                    origins: rb.origin,
                    dirs: rb.direction,
                },
                self.grid.bitfield(),
                &march_out,
                n_rays,
                Some(self.seed ^ self.step),
                fwd.samples_used,
                self.field.scratch.train_capacity,
            )?;
            self.record_footprint(&mut rec, rb.radius, n_rays)?;
            rec.end_scope()?;
            // The field's own scopes nest inside this one: only the outer
            // one is reported, so that a step's stages partition it (each
            // name once a step, their times summing to the step's).
            stages.extend(self.ctx.submit(rec)?.into_iter().take(1));
            n = self.ctx.download::<u32>(&s.totals)?[0].min(marched);
        }

        let mut rec = self.ctx.recorder();
        let sc = &self.field.scratch;
        let grads = GradientBuffers {
            d_sigma: &sc.d_sigma,
            d_rgb: &sc.d_rgb,
            loss: &self.loss,
        };
        if n > 0 {
            self.field
                .record_forward(&mut rec, &s.positions, &s.dirs, appearance, n, true)?;
        }
        rec.begin_scope(stages::COMPOSITE)?;
        self.compositor
            .record_forward(&mut rec, &samples, rb.background, &fwd, n_rays)?;
        self.compositor.record_backward(
            &mut rec,
            &samples,
            rb.target,
            &fwd,
            Loss::Huber { delta: HUBER_DELTA },
            1.0 / n_rays as f32,
            &grads,
            n_rays,
        )?;
        rec.end_scope()?;
        let groups = self.field.groups();
        if n > 0 {
            self.field
                .record_backward(&mut rec, &s.positions, appearance, n)?;
            if let Some(i) = fault {
                rec.fill(&groups[i].1.grads, f32::NAN.to_bits());
            }
        }
        // The guard: every gradient (and, when the loss is read, every
        // parameter) tested for inf / NaN into one flag word, read back
        // before Adam is recorded.
        let mut checked: Vec<(&Buffer, u32)> = Vec::new();
        if n > 0 {
            checked.extend(groups.iter().map(|(_, g)| (&g.grads, g.len)));
        }
        let params_bit = 16;
        rec.begin_scope(stages::FINITE_CHECK)?;
        self.finite
            .record_all(&mut rec, &checked, &self.finite_flag)?;
        if read_loss {
            for (i, (_, g)) in groups.iter().enumerate() {
                self.finite.record(
                    &mut rec,
                    &g.values,
                    g.len,
                    1 << (params_bit + i),
                    &self.finite_flag,
                )?;
            }
        }
        rec.end_scope()?;
        if read_loss {
            self.reduce
                .record(&mut rec, &self.loss, n_rays, &self.loss_sum)?;
        }
        stages.extend(self.ctx.submit(rec)?);
        let flag = self.ctx.download::<u32>(&self.finite_flag)?[0];
        let nonfinite_gradients = flag & ((1 << params_bit) - 1);
        let nonfinite_parameters = flag >> params_bit;
        if n > 0 && nonfinite_gradients == 0 {
            let mut rec = self.ctx.recorder();
            rec.begin_scope(stages::ADAM)?;
            self.field.record_adam(&mut rec, self.step)?;
            rec.end_scope()?;
            if let (Some(p), Some(d_positions)) = (&self.poses, &sc.d_positions) {
                let inv = self.scene.domain().size().recip().to_array();
                rec.begin_scope(stages::POSE_REFINE)?;
                p.record_backward_and_step(
                    &mut rec,
                    rb.pixel,
                    &crate::kernels::pose_refine::PoseSampleBuffers {
                        rays: &s.rays,
                        t: &s.t,
                        d_positions,
                        n_samples: n,
                        inv_size: inv,
                    },
                    n_rays,
                    (&self.field.config.optimizer, self.step),
                )?;
                rec.end_scope()?;
            }
            stages.extend(self.ctx.submit(rec)?);
        }
        let (loss, batch_stats) = if read_loss {
            let k = n_rays as usize;
            let color: Vec<f32> = self.ctx.download(&self.fwd[0])?;
            let opacity: Vec<f32> = self.ctx.download(&self.fwd[1])?;
            let target: Vec<f32> = self.ctx.download(rb.target)?;
            let background: Vec<f32> = self.ctx.download(rb.background)?;
            (
                Some(self.ctx.download::<f32>(&self.loss_sum)?[0]),
                Some(BatchStats::of(k, &color, &target, &opacity, &background)),
            )
        } else {
            (None, None)
        };
        // Aim the next batch at the target sample count (instant-ngp adapts
        // its ray count the same way), within the marcher's capacity.
        let per_ray = |k: f32| (k / n_rays as f32).max(1.0);
        let batch = self.field.config.batch_samples as f32;
        let mut target = batch / per_ray(wanted as f32);
        if self.compact {
            // Rays that did not fit count as the mean of those that did.
            let kept = n as f32 * (wanted as f32 / marched.max(1) as f32).max(1.0);
            let fits = self.field.scratch.capacity as f32 / per_ray(wanted as f32);
            target = (batch / per_ray(kept)).min(fits);
        }
        self.rays = (target as u32).clamp(256, self.max_rays);
        Ok(StepStats {
            step: self.step,
            rays: n_rays,
            samples: n,
            marched,
            wanted,
            loss,
            stages,
            batch: batch_stats,
            nonfinite_gradients,
            nonfinite_parameters,
        })
    }
}

/// An explicit batch the device cannot hold ([`ModelConfig::batch_fit`]):
/// an [`Error::Limit`] naming the limit, the size asked for and
/// `--batch-samples`, before anything is allocated.
fn check_batch(config: &ModelConfig, info: &crate::vk::DeviceInfo) -> Result<()> {
    let n = config.batch_samples as u64;
    let (floats, _) = config.floats_per_sample();
    let bytes = 4 * floats * n;
    let fit = config.batch_fit(info);
    let most = fit.trained;
    let over = |limit: String| {
        Err(Error::Limit(format!(
            "a batch of {n} samples needs a buffer of {bytes} bytes ({floats} floats a sample) \
             and {} workgroups of {}; {limit}: at most {most} samples a batch fit; lower \
             --batch-samples",
            n.div_ceil(crate::nerf::config::SAMPLE_WORKGROUP as u64),
            crate::nerf::config::SAMPLE_WORKGROUP
        )))
    };
    if bytes > info.max_storage_buffer_range {
        return over(format!(
            "the device's maxStorageBufferRange is {} bytes",
            info.max_storage_buffer_range
        ));
    }
    if info.max_heap_bytes > 0 && bytes > info.max_heap_bytes {
        return over(format!(
            "the device's largest memory heap is {} bytes",
            info.max_heap_bytes
        ));
    }
    if n > most as u64 {
        return over(format!(
            "the device's maxComputeWorkGroupCount[0] is {}",
            info.max_workgroup_count[0]
        ));
    }
    Ok(())
}

/// `e`, where it is an [`Error::Limit`] that a smaller batch may avoid,
/// with the flag that sets the batch.
pub(crate) fn with_batch_hint(e: Error, batch: u32) -> Error {
    match e {
        Error::Limit(m) if !m.contains("no option changes") && !m.contains("--batch-samples") => {
            Error::Limit(format!(
                "{m} (with a batch of {batch} samples; --batch-samples sets it)"
            ))
        }
        e => e,
    }
}
