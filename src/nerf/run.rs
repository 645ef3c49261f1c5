//! The jobs behind the CLI, as library calls: train for a time or a number of
//! steps with periodic checkpoints, evaluate a split (PSNR, SSIM, per view),
//! render a split or an orbit to PNG, depth EXR and an MP4, WebM or GIF video.

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use crate::config::sizing::{MemoryLimits, SceneStats, SizeRequest, Sizing, TableSize};
use crate::data::{Camera, Dataset};
use crate::error::{Error, Result};
use crate::eval::metrics::{json_f64, psnr, ssim, PerView, Summary};
use crate::eval::output;
use crate::eval::video::{VideoChoice, VideoEncoder, VideoFormat};
use crate::nerf::checkpoint::Checkpoint;
use crate::nerf::config::ModelConfig;
use crate::nerf::model::{new_model, Model};
use crate::nerf::trainer::{BatchStats, Rendered, Trainer};
use crate::vk::Context;

/// When training stops.
#[derive(Debug, Clone, Copy)]
pub enum Budget {
    /// Seconds of training: wall-clock seconds from the first step, less
    /// the seconds observers held the loop for something else (a pause,
    /// a viewer's renders: [`TrainObserver::held`]).
    Seconds(f64),
    /// Training steps.
    Steps(u32),
}

/// What `train` reports.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainReport {
    /// Steps taken (in total, a resumed run included).
    pub steps: u32,
    /// Seconds spent in this run's steps (the budget of
    /// [`Budget::Seconds`]; the kernels' compile is not in it, nor the
    /// seconds observers held the loop: `held`).
    pub train_seconds: f64,
    /// The seconds observers held the loop between steps, summed over
    /// them ([`TrainObserver::held`]): paused, and at other work (the
    /// viewer's renders). Neither is in `train_seconds`.
    pub held: HeldSeconds,
    /// Seconds [`warm_up`] took before the first step: on drivers that
    /// compile at the first dispatch (lavapipe) the kernels' compile, a
    /// fraction of a second once Mesa's shader cache holds them.
    pub compile_seconds: f64,
    /// Seconds from the call to the last checkpoint written (compile, steps,
    /// checkpoints and the seconds observers held the loop).
    pub wall_seconds: f64,
    /// Samples evaluated per second.
    pub samples_per_second: f64,
    /// Rays per second.
    pub rays_per_second: f64,
    /// The last loss read back.
    pub last_loss: Option<f32>,
    /// Where the checkpoint went.
    pub checkpoint: PathBuf,
    /// Mean device milliseconds per step of each stage (timestamp scopes;
    /// the occupancy update is wall time, averaged over the steps that ran it).
    pub stage_ms: Vec<(String, f64)>,
    /// Steps this run took (`steps` counts a resumed run's earlier ones too).
    pub run_steps: u32,
    /// What this run's steps did, on average.
    pub step_sizes: StepSizes,
    /// Each stage's milliseconds summed over this run's steps and divided by
    /// all of them: a stage that runs on some steps only (the occupancy
    /// update) spread over every step, so that these sum to a step.
    pub stage_ms_per_step: Vec<(String, f64)>,
}

/// Means over a run's steps of what each step did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct StepSizes {
    /// Rays in the batch.
    pub rays: f64,
    /// Samples marched (with compaction, those the inference pass evaluated).
    pub marched: f64,
    /// Samples trained on (those marched, or with compaction those kept).
    pub samples: f64,
}

/// Dispatches every kernel a training run and its renders use once, and
/// undoes what that changed, so that the first step of a timed run trains at
/// full speed. Drivers that compile a pipeline at its first dispatch
/// (lavapipe: up to a minute for a whole job on two cores with empty caches)
/// compile here, off the training clock. One training step (with the
/// occupancy grid's refresh when the model's next step has one) and a render
/// of a view 16 pixels wide from the first training camera; then the
/// parameters, optimiser moments, occupancy grid and step count are restored
/// from a checkpoint taken before, so the run that follows is the run without
/// the warm-up. Returns the seconds it took.
///
/// Where Mesa's shader cache is on, the networks' kernels (most of the
/// compile) are first compiled in parallel on every core ([`Model::precompile`];
/// `VKNERF_PRECOMPILE_THREADS=N` sets the number of threads, 1: none).
pub fn warm_up(model: &mut dyn Model) -> Result<f64> {
    let start = Instant::now();
    let threads = std::env::var("VKNERF_PRECOMPILE_THREADS")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if threads > 1 && mesa_shader_cache_on() {
        model.precompile(threads)?;
    }
    let saved = model.checkpoint()?;
    model.step(true)?;
    if let Some(camera) = model.scene().cameras().first() {
        let small = Camera {
            intrinsics: camera.intrinsics.scaled_to_width(16),
            ..*camera
        };
        model.render(&small, [1.0; 3])?;
    }
    model.restore(&saved)?;
    Ok(start.elapsed().as_secs_f64())
}

/// The fewest steps [`budget_samples`] times for its rate.
pub const PROBE_STEPS: u32 = 4;

/// The samples a time budget of `seconds` will train `model` on, for the
/// sizing rule's budget term ([`crate::config::sizing::budget_log2_table`]):
/// `seconds` times the samples per second of probe steps taken after
/// [`warm_up`] has compiled the kernels. A step budget has no budget term
/// ([`new_sized_model`]: a smaller table trains no more steps of a fixed
/// count; lego at 300 steps scored 24.70 dB at 2^15 against 25.97 at 2^17,
/// BENCHMARKS.md). The probe skips the first step (its occupancy update
/// visits every cell, once a run) and times one occupancy-update interval
/// of steps (its update included; at least [`PROBE_STEPS`]), the cycle the
/// early run repeats. The model is restored to where it was, so the run
/// that follows starts fresh; both happen off the training clock.
pub fn budget_samples(model: &mut dyn Model, seconds: f64) -> Result<u64> {
    Ok((seconds.max(0.0) * probe_rate(model)?) as u64)
}

/// The samples per second of [`budget_samples`]'s probe steps on `model`,
/// which is restored to where it was.
fn probe_rate(model: &mut dyn Model) -> Result<f64> {
    warm_up(model)?;
    let saved = model.checkpoint()?;
    model.step(false)?;
    let n = model.config().sampling.update_interval.max(PROBE_STEPS);
    let start = Instant::now();
    let mut samples = 0u64;
    for _ in 0..n {
        samples += model.step(false)?.samples as u64;
    }
    let rate = samples as f64 / start.elapsed().as_secs_f64().max(1e-9);
    model.restore(&saved)?;
    Ok(rate)
}

/// A new model of `config` sized by `request` for `dataset` (statistics
/// `stats`) on `ctx`'s device, for a run of `budget`, with what was decided.
/// For `--size auto` with a time budget the table is the smaller of the
/// images' and the budget's ([`budget_samples`]: the rate is measured on the
/// images' table, and that model is kept where the budget agrees with it);
/// a step budget keeps the images'.
/// Compiles the kernels of the model it returns where it probed.
pub fn new_sized_model<'c>(
    ctx: &'c Context,
    dataset: &Dataset,
    config: &ModelConfig,
    request: &SizeRequest,
    budget: Budget,
    seed: u64,
) -> Result<(Box<dyn Model + 'c>, Sizing)> {
    let stats = SceneStats::of(dataset);
    let limits = MemoryLimits::of(ctx.info());
    let (first, sizing) = config.clone().sized(request, &stats, &limits)?;
    let auto = request.table_for(config) == TableSize::Auto && config.dense.is_none();
    // Only a time budget has a budget term (budget_samples).
    let seconds = match budget {
        Budget::Seconds(s) if auto && request.budget_samples.is_none() => s,
        _ => return Ok((new_model(ctx, dataset, &first, seed)?, sizing)),
    };
    let mut model = new_model(ctx, dataset, &first, seed)?;
    let samples = budget_samples(model.as_mut(), seconds)?;
    let with_budget = SizeRequest {
        budget_samples: Some(samples),
        ..*request
    };
    let (cfg, sizing) = config.clone().sized(&with_budget, &stats, &limits)?;
    if cfg.encoding != first.encoding {
        model = new_model(ctx, dataset, &cfg, seed)?;
    }
    Ok((model, sizing))
}

/// Whether Mesa's on-disk shader cache is on (its default): not disabled by
/// `MESA_SHADER_CACHE_DISABLE` (or the older `MESA_GLSL_CACHE_DISABLE`).
fn mesa_shader_cache_on() -> bool {
    ["MESA_SHADER_CACHE_DISABLE", "MESA_GLSL_CACHE_DISABLE"]
        .iter()
        .all(|v| !matches!(std::env::var(v).as_deref(), Ok("true" | "1" | "yes")))
}

/// Trains until `budget` is spent, printing progress (step, loss, PSNR
/// estimate, samples/s, ETA) when `progress`, and writes
/// `out/checkpoint.safetensors` every `checkpoint_every` seconds and at the end.
/// The kernels are compiled first ([`warm_up`]): a time budget counts from the
/// first step.
pub fn train(
    trainer: &mut dyn Model,
    budget: Budget,
    out: &Path,
    checkpoint_every: f64,
    progress: bool,
) -> Result<TrainReport> {
    train_observed(trainer, budget, out, checkpoint_every, progress, &mut [])
}

/// What a training run tells its observers after each step.
#[derive(Debug, Clone, Copy)]
pub struct StepEvent {
    /// The model's step count after this step (a resumed run's earlier
    /// steps included).
    pub step: u32,
    /// Steps this run has taken.
    pub run_steps: u32,
    /// The loss read back at this step (every 25th step), if any.
    pub loss: Option<f32>,
    /// The last loss read back in this run.
    pub last_loss: Option<f32>,
    /// Seconds of training in this run: from the first step, less the
    /// seconds observers held the loop ([`TrainObserver::held`]).
    pub elapsed: f64,
    /// The fraction of the budget spent, in [0, 1].
    pub fraction: f64,
    /// Samples trained per second over this run.
    pub samples_per_second: f64,
    /// Rays per second over this run.
    pub rays_per_second: f64,
    /// Samples per ray at this step.
    pub samples_per_ray: f64,
    /// The batch's statistics, read back with the loss (Instant-NGP models).
    pub batch: Option<BatchStats>,
    /// Parameter groups (bits, [`Model::parameter_group_names`]' order)
    /// whose gradients were not finite: the step was not applied.
    pub nonfinite_gradients: u32,
    /// Parameter groups (bits) holding a non-finite value after the step,
    /// checked when the loss is read.
    pub nonfinite_parameters: u32,
}

impl StepEvent {
    /// Seconds of training left at this run's pace (pauses and other held
    /// time to come not included).
    pub fn eta_seconds(&self) -> f64 {
        (self.elapsed / self.fraction.max(1e-9) - self.elapsed).max(0.0)
    }
}

/// What an observer asks of the training loop after a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    /// Go on.
    Continue,
    /// Write the checkpoint now, then go on.
    Checkpoint,
    /// Stop training (the final checkpoint is written as at the budget's end).
    Stop,
}

/// Seconds an observer held the training loop between steps for something
/// other than training (totals since the run began).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct HeldSeconds {
    /// Paused: the loop waited on the observer and took no steps (the
    /// viewer's Pause button).
    pub paused: f64,
    /// At other work between steps (the viewer's renders for its page).
    pub working: f64,
}

impl HeldSeconds {
    /// Paused and working, together.
    pub fn total(&self) -> f64 {
        self.paused + self.working
    }
}

impl std::ops::Add for HeldSeconds {
    type Output = HeldSeconds;
    fn add(self, o: HeldSeconds) -> HeldSeconds {
        HeldSeconds {
            paused: self.paused + o.paused,
            working: self.working + o.working,
        }
    }
}

/// Something that watches a training run between steps: a log, a viewer, a
/// watchdog. It runs on the training thread, so whatever it does (a render,
/// a pause that blocks) is time the steps do not get; what it reports in
/// [`TrainObserver::held`] the run's clock leaves out.
pub trait TrainObserver {
    /// Called after every step with the model and what the step did.
    fn after_step(&mut self, model: &dyn Model, event: &StepEvent) -> Result<Control>;
    /// Whether the step that brings the model's step count to `step`
    /// should read the loss (and the batch's statistics) back; the loop
    /// reads it every 25th step in any case.
    fn wants_readback(&self, _step: u32) -> bool {
        false
    }
    /// The seconds this observer has held the loop so far for something
    /// other than training (a pause, renders for a viewer): the run's clock
    /// ([`Budget::Seconds`], [`StepEvent::elapsed`], samples per second,
    /// the checkpoints' training seconds) leaves them out, so that a pause
    /// does not spend the budget. Asked after every `after_step`; a total
    /// that never goes down. Work that belongs to training (a watchdog's
    /// checks, a log's rows) is not held time: the default, none.
    fn held(&self) -> HeldSeconds {
        HeldSeconds::default()
    }
    /// Called once after the last step, before the final checkpoint.
    fn finish(&mut self, _model: &dyn Model, _event: &StepEvent) -> Result<()> {
        Ok(())
    }
}

/// [`train`], calling each of `observers` after every step (in order) and
/// doing what they ask: the earliest [`Control::Stop`] wins.
pub fn train_observed(
    trainer: &mut dyn Model,
    budget: Budget,
    out: &Path,
    checkpoint_every: f64,
    progress: bool,
    observers: &mut [&mut dyn TrainObserver],
) -> Result<TrainReport> {
    train_resumed(
        trainer,
        budget,
        0.0,
        out,
        checkpoint_every,
        progress,
        observers,
    )
}

/// The metadata key of a checkpoint's training seconds, summed over the
/// runs that trained it (a resumed `--seconds` budget counts them).
pub const TRAIN_SECONDS_KEY: &str = "train_seconds";

/// The training seconds a checkpoint records ([`TRAIN_SECONDS_KEY`]; 0 for
/// checkpoints written before vknerf recorded them).
pub fn checkpoint_train_seconds(ck: &Checkpoint) -> f64 {
    ck.metadata
        .get(TRAIN_SECONDS_KEY)
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s >= 0.0)
        .unwrap_or(0.0)
}

/// [`train_observed`] for a run that continues one that trained
/// `prior_seconds` before: its checkpoints record `prior_seconds` plus this
/// run's training seconds. Each checkpoint write keeps the one before
/// ([`Checkpoint::save_keeping_previous`]).
pub fn train_resumed(
    trainer: &mut dyn Model,
    budget: Budget,
    prior_seconds: f64,
    out: &Path,
    checkpoint_every: f64,
    progress: bool,
    observers: &mut [&mut dyn TrainObserver],
) -> Result<TrainReport> {
    let ckpt = out.join("checkpoint.safetensors");
    let write_checkpoint = |trainer: &dyn Model, seconds: f64| -> Result<()> {
        let mut ck = trainer.checkpoint()?;
        ck.metadata.insert(
            TRAIN_SECONDS_KEY.into(),
            format!("{:.3}", prior_seconds + seconds),
        );
        save_finite(&ck, &ckpt)
    };
    let wall = Instant::now();
    if progress {
        eprint!(
            "compiling kernels (on a CPU device this takes a minute or so the first time; \
             later runs load them from the shader cache) ..."
        );
    }
    let compile_seconds = warm_up(trainer)?;
    if progress {
        eprintln!(" {compile_seconds:.1} s");
    }
    let start = Instant::now();
    // The run's clock: seconds since the first step less what the observers
    // held the loop for ([`TrainObserver::held`]).
    let held = |observers: &[&mut dyn TrainObserver]| {
        observers
            .iter()
            .fold(HeldSeconds::default(), |h, o| h + o.held())
    };
    let clock = |observers: &[&mut dyn TrainObserver]| {
        (start.elapsed().as_secs_f64() - held(observers).total()).max(0.0)
    };
    let mut last_save = Instant::now();
    let (mut samples, mut rays, mut marched, mut steps) = (0u64, 0u64, 0u64, 0u32);
    let mut last_loss = None;
    let mut stage_sum: Vec<(String, f64, u32)> = Vec::new();
    let mut event = StepEvent {
        step: trainer.step_count(),
        run_steps: 0,
        loss: None,
        last_loss: None,
        elapsed: 0.0,
        fraction: 0.0,
        samples_per_second: 0.0,
        rays_per_second: 0.0,
        samples_per_ray: 0.0,
        batch: None,
        nonfinite_gradients: 0,
        nonfinite_parameters: 0,
    };
    loop {
        let elapsed = clock(observers);
        let done = match budget {
            Budget::Seconds(s) => elapsed >= s,
            Budget::Steps(n) => steps >= n,
        };
        if done {
            break;
        }
        let next = trainer.step_count() + 1;
        let read = steps % 25 == 24 || observers.iter().any(|o| o.wants_readback(next));
        let st = trainer.step(read)?;
        steps += 1;
        for t in &st.stages {
            match stage_sum.iter_mut().find(|(n, _, _)| *n == t.name) {
                Some(e) => {
                    e.1 += t.ms;
                    e.2 += 1;
                }
                None => stage_sum.push((t.name.clone(), t.ms, 1)),
            }
        }
        samples += st.samples as u64;
        rays += st.rays as u64;
        marched += st.marched as u64;
        if let Some(l) = st.loss {
            last_loss = Some(l);
            if progress {
                let elapsed = clock(observers);
                let frac = match budget {
                    Budget::Seconds(s) => elapsed / s,
                    Budget::Steps(n) => steps as f64 / n as f64,
                };
                // Below the Huber threshold the loss is half the squared error
                // summed over 3 channels: MSE ~ 2 loss / 3.
                let psnr_est = -10.0 * (2.0 * l as f64 / 3.0).max(1e-12).log10();
                let filled = (frac.clamp(0.0, 1.0) * 20.0).round() as usize;
                // Rays the marcher's capacity cut from this batch, when any
                // (their samples beyond the capacity were not trained).
                let cut = match 100.0 * (1.0 - st.marched as f64 / st.wanted.max(1) as f64) {
                    p if p >= 1.0 => format!("  {p:>3.0}% of rays cut"),
                    p if p > 0.0 => "  <1% of rays cut".to_string(),
                    _ => String::new(),
                };
                eprint!(
                    "\r[{}{}] {:>3.0}%  step {:>6}  loss {:.5}  ~PSNR {:5.2} dB  {:>9.0} samples/s  \
                     {:>6.1} samples/ray{}  ETA {:>5.0} s   ",
                    "#".repeat(filled),
                    ".".repeat(20 - filled),
                    100.0 * frac.clamp(0.0, 1.0),
                    st.step,
                    l,
                    psnr_est,
                    samples as f64 / elapsed.max(1e-9),
                    st.samples as f64 / st.rays.max(1) as f64,
                    cut,
                    (elapsed / frac.max(1e-9) - elapsed).max(0.0)
                );
            }
        }
        let elapsed = clock(observers);
        event = StepEvent {
            step: st.step,
            run_steps: steps,
            loss: st.loss,
            last_loss,
            elapsed,
            fraction: match budget {
                Budget::Seconds(s) => elapsed / s.max(1e-9),
                Budget::Steps(n) => steps as f64 / n.max(1) as f64,
            }
            .clamp(0.0, 1.0),
            samples_per_second: samples as f64 / elapsed.max(1e-9),
            rays_per_second: rays as f64 / elapsed.max(1e-9),
            samples_per_ray: st.samples as f64 / st.rays.max(1) as f64,
            batch: st.batch,
            nonfinite_gradients: st.nonfinite_gradients,
            nonfinite_parameters: st.nonfinite_parameters,
        };
        let mut save = last_save.elapsed().as_secs_f64() >= checkpoint_every;
        let mut stop = false;
        for o in observers.iter_mut() {
            match o.after_step(&*trainer, &event)? {
                Control::Continue => {}
                Control::Checkpoint => save = true,
                Control::Stop => stop = true,
            }
        }
        if save {
            write_checkpoint(&*trainer, clock(observers))?;
            last_save = Instant::now();
        }
        if stop {
            break;
        }
    }
    for o in observers.iter_mut() {
        o.finish(&*trainer, &event)?;
    }
    if progress {
        eprintln!();
    }
    let secs = clock(observers);
    let per_step = steps.max(1) as f64;
    write_checkpoint(&*trainer, secs)?;
    Ok(TrainReport {
        steps: trainer.step_count(),
        train_seconds: secs,
        held: held(observers),
        compile_seconds,
        wall_seconds: wall.elapsed().as_secs_f64(),
        samples_per_second: samples as f64 / secs.max(1e-9),
        rays_per_second: rays as f64 / secs.max(1e-9),
        last_loss,
        checkpoint: ckpt,
        stage_ms: stage_sum
            .iter()
            .map(|(n, ms, k)| (n.clone(), ms / *k as f64))
            .collect(),
        run_steps: steps,
        step_sizes: StepSizes {
            rays: rays as f64 / per_step,
            marched: marched as f64 / per_step,
            samples: samples as f64 / per_step,
        },
        stage_ms_per_step: stage_sum
            .into_iter()
            .map(|(n, ms, _)| (n, ms / per_step))
            .collect(),
    })
}

/// Writes `model`'s checkpoint to `path` unless a value in it is not
/// finite ([`Checkpoint::check_finite`]: the error names the tensor, and the
/// checkpoint already there is kept).
pub fn save_finite(ck: &Checkpoint, path: &Path) -> Result<()> {
    ck.check_finite()
        .map_err(|e| Error::Training(format!("not writing {}: {e}", path.display())))?;
    ck.save_keeping_previous(path)
}

/// A trainer rebuilt from a checkpoint, over `dataset`'s frames (used for
/// their cameras and, when training resumes, their images).
pub fn trainer_from_checkpoint<'c>(
    ctx: &'c Context,
    dataset: &Dataset,
    path: &Path,
) -> Result<Trainer<'c>> {
    trainer_from(ctx, dataset, &Checkpoint::load(path)?)
}

/// A trainer rebuilt from a loaded checkpoint (its configuration, seed,
/// parameters, grid and step), over `dataset`'s frames.
pub fn trainer_from<'c>(
    ctx: &'c Context,
    dataset: &Dataset,
    ck: &Checkpoint,
) -> Result<Trainer<'c>> {
    let seed = ck
        .metadata
        .get("seed")
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    if ck.config.dense.is_some() {
        return Err(Error::Invalid(format!(
            "this needs an Instant-NGP model; the checkpoint holds a '{}' (dense) model, \
             which trains, renders and evaluates (vknerf train, render, eval) but has no \
             occupancy grid or fused kernels",
            ck.config.preset
        )));
    }
    if let Some(scene) = crate::nerf::scene::SceneInfo::from_metadata(&ck.metadata)? {
        scene.check_matches(dataset)?;
    }
    let mut t = Trainer::new(ctx, dataset, &ck.config, seed)?;
    t.restore(ck)?;
    Ok(t)
}

/// An Instant-NGP model rebuilt from a checkpoint alone, to render and
/// export (`Trainer::for_rendering` with the checkpoint's stored scene).
pub fn trainer_for_rendering<'c>(ctx: &'c Context, ck: &Checkpoint) -> Result<Trainer<'c>> {
    if ck.config.dense.is_some() {
        return Err(Error::Invalid(format!(
            "this needs an Instant-NGP model; the checkpoint holds a '{}' (dense) model",
            ck.config.preset
        )));
    }
    let scene = crate::nerf::scene::SceneInfo::from_metadata(&ck.metadata)?.ok_or_else(|| {
        Error::Invalid(
            "this checkpoint stores no scene (written before vknerf kept the scene and cameras \
             in checkpoints); pass the dataset with --data"
                .into(),
        )
    })?;
    let seed = ck
        .metadata
        .get("seed")
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let mut t = Trainer::for_rendering(ctx, scene, &ck.config, seed)?;
    t.restore(ck)?;
    Ok(t)
}

/// Renders every frame of `dataset`, scores it against its image composited
/// on the dataset's background, writes `out/NNN.png`, `out/NNN_depth.exr`
/// and a depth preview when `out` is given, and returns the summary.
pub fn evaluate(trainer: &dyn Model, dataset: &Dataset, out: Option<&Path>) -> Result<Summary> {
    evaluate_at(trainer, dataset, out, None)
}

/// [`evaluate`], each view rendered at its own instant (a moving scene's
/// views: [`Model::frame_of`]) or, with `frame`, every view at training
/// frame `frame`'s.
pub fn evaluate_at(
    trainer: &dyn Model,
    dataset: &Dataset,
    out: Option<&Path>,
    frame: Option<u32>,
) -> Result<Summary> {
    let mut views = Vec::new();
    for (i, view) in dataset.frames.iter().enumerate() {
        let at = match frame {
            Some(k) => Some(k),
            None => trainer.frame_of(view)?,
        };
        let r = trainer.render_at(&view.camera, dataset.background, at)?;
        let truth = dataset.rgb_f32(i);
        if let Some(dir) = out {
            write_view(dir, &format!("{i:03}"), &r)?;
        }
        views.push(PerView {
            index: i,
            file: view.file.display().to_string(),
            psnr: psnr(&r.rgb, &truth),
            ssim: ssim(&r.rgb, &truth, r.width, r.height),
            scale: view.scale,
        });
    }
    Ok(Summary::from_views(views))
}

/// Writes a rendered view as `NAME.png`, `NAME_depth.exr` (expected depth),
/// `NAME_median_depth.exr` and `NAME_depth.png` (a preview of the expected depth).
pub fn write_view(dir: &Path, name: &str, r: &Rendered) -> Result<()> {
    output::write_png_rgb(&dir.join(format!("{name}.png")), r.width, r.height, &r.rgb)?;
    let depth = crate::nerf::depth::expected_depth(r);
    output::write_depth_exr(
        &dir.join(format!("{name}_depth.exr")),
        r.width,
        r.height,
        &depth,
    )?;
    // Median depth (where the accumulated weight reaches 0.5), +inf where
    // the ray's opacity stays below 0.5.
    let median = crate::nerf::depth::ray_depth(r, crate::nerf::depth::DepthKind::Median, 0.5);
    output::write_depth_exr(
        &dir.join(format!("{name}_median_depth.exr")),
        r.width,
        r.height,
        &median,
    )?;
    if let Some((near, far)) = output::depth_preview_range(&depth, Some(&r.opacity)) {
        output::write_depth_preview(
            &dir.join(format!("{name}_depth.png")),
            r.width,
            r.height,
            &depth,
            Some(&r.opacity),
            near,
            far,
        )?;
    }
    Ok(())
}

/// `n` cameras for a video of `dataset`'s scene with its first frame's
/// intrinsics: an orbit around the scene box's centre (objects: at the first
/// frame's distance, 25 degrees above the horizon; unbounded scenes: at the
/// cameras' mean distance and elevation) or, for forward-facing scenes,
/// NeRF's spiral ([`crate::nerf::scene::SceneInfo::video_path`]).
pub fn orbit_cameras(dataset: &Dataset, n: usize) -> Result<Vec<Camera>> {
    crate::nerf::scene::SceneInfo::of(dataset).video_path(n)
}

/// Renders an orbit (or spiral) of `n` frames of `dataset`'s scene into
/// `out` as [`render_video`] does.
pub fn render_orbit(
    trainer: &dyn Model,
    dataset: &Dataset,
    out: &Path,
    n: usize,
    video: &VideoChoice,
    fps: f64,
) -> Result<VideoReport> {
    render_video(
        trainer,
        &orbit_cameras(dataset, n)?,
        dataset.background,
        out,
        video,
        fps,
    )
}

/// What [`render_video`] wrote.
#[derive(Debug, Clone)]
pub struct VideoReport {
    /// The video file: `orbit.mp4`, `orbit.webm` or `orbit.gif`.
    pub path: PathBuf,
    /// Its format (never auto).
    pub format: VideoFormat,
    /// Frames rendered and written.
    pub frames: usize,
    /// The frames' size in pixels (an MP4 or WebM rounds odd sides up to
    /// even: [`crate::eval::video::video_size`]).
    pub width: u32,
    /// See `width`.
    pub height: u32,
    /// Seconds from the first render to the video written (the first
    /// frame's kernel compile included).
    pub seconds: f64,
}

impl VideoReport {
    /// Seconds per frame, rendering and writing.
    pub fn seconds_per_frame(&self) -> f64 {
        self.seconds / self.frames.max(1) as f64
    }

    /// One line: frames, size, time, the file and its size.
    pub fn summary(&self) -> String {
        let bytes = std::fs::metadata(&self.path).map_or(0, |m| m.len()) as f64;
        let size = if bytes < 1e6 {
            format!("{:.1} kB", bytes / 1e3)
        } else {
            format!("{:.2} MB", bytes / 1e6)
        };
        format!(
            "rendered {} frames at {}x{} in {:.1} s ({:.2} s per frame, the first one's \
             kernel compiles included); wrote {} ({size})",
            self.frames,
            self.width,
            self.height,
            self.seconds,
            self.seconds_per_frame(),
            self.path.display(),
        )
    }
}

/// Where [`render_video`]'s frames go.
enum VideoSink {
    /// Streamed to ffmpeg as they come (started at the first frame).
    Ffmpeg(Option<VideoEncoder>),
    /// Kept for the GIF, `(width, height, rgba)`.
    Gif(Vec<(u32, u32, Vec<u8>)>),
}

/// Renders `cameras` over `background` into `out/orbit_NNN.png` (with
/// depth, as [`write_view`]) and a video of them at `fps` in the format
/// `video` chose (`out/orbit.mp4`, `.webm` or `.gif`), with a progress bar
/// (frames done, elapsed, ETA) on standard error when it is a terminal.
/// Frames go to ffmpeg as they are rendered; a failure keeps the PNG frames
/// written so far and leaves no partial video.
pub fn render_video(
    trainer: &dyn Model,
    cameras: &[Camera],
    background: [f32; 3],
    out: &Path,
    video: &VideoChoice,
    fps: f64,
) -> Result<VideoReport> {
    let frames = vec![None; cameras.len()];
    render_video_at(
        trainer, "orbit", cameras, &frames, background, out, video, fps,
    )
}

/// [`render_video`] with each view at an instant: view `i` renders
/// `cameras[i]` at training frame `frames[i]` ([`Model::render_at`]: a
/// moving scene's orbit at one instant, or a time-lapse from one camera),
/// the files named `{stem}_NNN.*` and `{stem}.mp4` (or `.webm`, `.gif`).
#[allow(clippy::too_many_arguments)]
pub fn render_video_at(
    trainer: &dyn Model,
    stem: &str,
    cameras: &[Camera],
    frames: &[Option<u32>],
    background: [f32; 3],
    out: &Path,
    video: &VideoChoice,
    fps: f64,
) -> Result<VideoReport> {
    if cameras.is_empty() {
        return Err(Error::Invalid("render_video: no cameras".into()));
    }
    if frames.len() != cameras.len() {
        return Err(Error::Invalid(format!(
            "render_video: {} cameras but {} frames",
            cameras.len(),
            frames.len()
        )));
    }
    if !(fps.is_finite() && fps > 0.0) {
        return Err(Error::Invalid(format!(
            "frames per second must be positive, got {fps}"
        )));
    }
    let path = out.join(video.file_name(stem));
    let mut sink = match (video.format, &video.ffmpeg) {
        (VideoFormat::Gif, _) => VideoSink::Gif(Vec::new()),
        (VideoFormat::Mp4 | VideoFormat::Webm, Some(_)) => VideoSink::Ffmpeg(None),
        (format, _) => {
            return Err(Error::Invalid(format!(
                "{}: {format} needs ffmpeg (VideoFormat::choose finds it)",
                path.display()
            )))
        }
    };
    // Hidden (draws nothing) when standard error is not a terminal.
    let bar = ProgressBar::new(cameras.len() as u64).with_style(
        ProgressStyle::with_template(
            "rendering {pos}/{len} frames [{bar:30}] {elapsed} elapsed, ETA {eta}",
        )
        .expect("a valid template")
        .progress_chars("=> "),
    );
    // Redrawn every second, so that elapsed time moves between slow frames.
    bar.enable_steady_tick(std::time::Duration::from_secs(1));
    let start = Instant::now();
    let (mut width, mut height) = (0, 0);
    for (i, (cam, frame)) in cameras.iter().zip(frames).enumerate() {
        let r = trainer.render_at(cam, background, *frame)?;
        write_view(out, &format!("{stem}_{i:03}"), &r)?;
        (width, height) = (r.width, r.height);
        let rgb = output::to_rgb8(&r.rgb);
        match &mut sink {
            VideoSink::Ffmpeg(encoder) => {
                let encoder = match encoder {
                    Some(e) => e,
                    None => encoder.insert(VideoEncoder::create(
                        video.ffmpeg.as_deref().expect("checked above"),
                        &path,
                        video.format,
                        r.width,
                        r.height,
                        fps,
                    )?),
                };
                encoder.push(&rgb)?;
            }
            VideoSink::Gif(frames) => {
                let rgba = rgb
                    .chunks_exact(3)
                    .flat_map(|c| [c[0], c[1], c[2], 255])
                    .collect();
                frames.push((r.width, r.height, rgba));
            }
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    match sink {
        VideoSink::Ffmpeg(encoder) => {
            encoder.expect("one frame at least").finish()?;
        }
        VideoSink::Gif(frames) => {
            // GIF stores centiseconds: the delay is rounded down to 10 ms.
            output::write_gif(&path, &frames, (1000.0 / fps).round() as u32)?;
        }
    }
    Ok(VideoReport {
        path,
        format: video.format,
        frames: cameras.len(),
        width,
        height,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Writes `cameras` as a nerfstudio camera path (`camera_path.json`:
/// `camera_type`, `render_width`, `render_height`, `fps`, `seconds`, and per
/// keyframe `camera_to_world` as 16 row-major numbers, `fov` (vertical,
/// degrees) and `aspect`), in the coordinates `cameras` are given in.
pub fn write_camera_path(path: &Path, cameras: &[Camera], fps: f64) -> Result<()> {
    let first = cameras
        .first()
        .ok_or_else(|| Error::Invalid("camera path: no cameras".into()))?;
    let k = first.intrinsics;
    let keyframes: Vec<serde_json::Value> = cameras
        .iter()
        .map(|c| {
            let rows = c.transform_rows();
            let flat: Vec<f64> = rows.iter().flatten().map(|&v| v as f64).collect();
            let k = c.intrinsics;
            json!({
                "camera_to_world": flat,
                "fov": k.fov_y().to_degrees(),
                "aspect": k.width as f64 / k.height as f64,
            })
        })
        .collect();
    let doc = json!({
        "camera_type": "perspective",
        "render_width": k.width,
        "render_height": k.height,
        "fps": fps,
        "seconds": cameras.len() as f64 / fps,
        "camera_path": keyframes,
    });
    let text = serde_json::to_string_pretty(&doc).expect("plain data");
    crate::io::write_atomic(path, text.as_bytes())
}

/// A camera path as [`read_camera_path`] reads it.
#[derive(Debug, Clone)]
pub struct CameraPath {
    /// One camera per frame, `render_width` x `render_height`.
    pub cameras: Vec<Camera>,
    /// The frames per second the file asks for.
    pub fps: f64,
}

/// Reads a nerfstudio camera path (what [`write_camera_path`] and the
/// viewer's page write): every `camera_path` entry's `camera_to_world` (16
/// numbers, row-major) and `fov` (vertical, degrees) as a centred pinhole
/// of `render_width` x `render_height` with square pixels, as nerfstudio's
/// renderer reads it (`aspect` and `keyframes` are not used); `fps` as
/// given. Errors name the file and the field.
pub fn read_camera_path(path: &Path) -> Result<CameraPath> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |what: String| Error::Invalid(format!("{}: {what}", path.display()));
    let doc: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
    let size = |key: &str| -> Result<u32> {
        doc[key]
            .as_u64()
            .filter(|&v| v >= 1 && v <= u32::MAX as u64)
            .map(|v| v as u32)
            .ok_or_else(|| bad(format!("{key} must be a positive whole number of pixels")))
    };
    let (width, height) = (size("render_width")?, size("render_height")?);
    let fps = doc["fps"]
        .as_f64()
        .filter(|f| f.is_finite() && *f > 0.0)
        .ok_or_else(|| bad("fps must be a positive number".into()))?;
    let entries = doc["camera_path"]
        .as_array()
        .filter(|a| !a.is_empty())
        .ok_or_else(|| bad("camera_path must be a list of one camera at least".into()))?;
    let cameras = entries
        .iter()
        .enumerate()
        .map(|(i, e)| {
            let m: Vec<f32> = e["camera_to_world"]
                .as_array()
                .filter(|m| m.len() == 16)
                .and_then(|m| m.iter().map(|v| v.as_f64().map(|v| v as f32)).collect())
                .filter(|m: &Vec<f32>| m.iter().all(|v| v.is_finite()))
                .ok_or_else(|| {
                    bad(format!(
                        "camera_path[{i}].camera_to_world must be 16 finite numbers (row-major 4x4)"
                    ))
                })?;
            let fov = e["fov"]
                .as_f64()
                .filter(|f| f.is_finite() && *f > 0.0 && *f < 180.0)
                .ok_or_else(|| {
                    bad(format!(
                        "camera_path[{i}].fov must be a vertical field of view in degrees, in (0, 180)"
                    ))
                })?;
            Ok(Camera::new(
                crate::data::Intrinsics::from_fov_y(width, height, fov.to_radians() as f32),
                glam::Mat4::from_cols_slice(&m).transpose(),
            ))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(CameraPath { cameras, fps })
}

/// The `metrics.json` every measuring command writes. With the validation
/// layer on, `validation_messages` counts what it said so far (`count`,
/// `errors`, `warnings`); off, it is null.
pub fn metrics_json(
    ctx: &Context,
    report: Option<&TrainReport>,
    summary: Option<&Summary>,
) -> serde_json::Value {
    json!({
        "psnr": summary.map(|s| json_f64(s.mean_psnr)),
        "ssim": summary.map(|s| json_f64(s.mean_ssim)),
        "train_seconds": report.map(|r| r.train_seconds),
        "paused_seconds": report.map(|r| r.held.paused),
        "observer_seconds": report.map(|r| r.held.working),
        "compile_seconds": report.map(|r| r.compile_seconds),
        "wall_seconds": report.map(|r| r.wall_seconds),
        "steps": report.map(|r| r.steps),
        "samples_per_second": report.map(|r| r.samples_per_second),
        "rays_per_second": report.map(|r| r.rays_per_second),
        "stage_ms": report.map(|r| r.stage_ms.iter().map(|(n, ms)| json!({"stage": n, "ms": ms})).collect::<Vec<_>>()),
        "device": ctx.info().name,
        "driver": ctx.info().driver,
        "vknerf_version": env!("CARGO_PKG_VERSION"),
        "git_commit": crate::io::GIT_COMMIT,
        "date": crate::io::utc_now(),
        "views": summary.map(|s| s.to_json()),
        "validation_messages": ctx.validation_counts(),
    })
}
