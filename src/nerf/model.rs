//! One interface over every model family, for the jobs in [`super::run`] and
//! the CLI: Instant-NGP's [`Trainer`] and the dense NeRF family's
//! [`DenseTrainer`], chosen by the configuration (`ModelConfig::dense`).

use crate::data::camera::Camera;
use crate::data::{Dataset, Frame};
use crate::error::{Error, Result};
use crate::kernels::render_fused::RenderPath;
use crate::nerf::checkpoint::Checkpoint;
use crate::nerf::config::ModelConfig;
use crate::nerf::dense_trainer::DenseTrainer;
use crate::nerf::scene::SceneInfo;
use crate::nerf::trainer::{Rendered, StepStats, Trainer};
use crate::vk::Context;

/// A trainable, renderable radiance field.
pub trait Model {
    /// Its configuration (as stored in checkpoints).
    fn config(&self) -> &ModelConfig;
    /// Its scene (kind, box, NDC, transform, training cameras).
    fn scene(&self) -> &SceneInfo;
    /// One training step; reads the loss back when `read_loss`.
    fn step(&mut self, read_loss: bool) -> Result<StepStats>;
    /// Steps taken.
    fn step_count(&self) -> u32;
    /// Renders `camera` over `background` (a deformable model: its canonical
    /// template).
    fn render(&self, camera: &Camera, background: [f32; 3]) -> Result<Rendered>;
    /// Renders `camera` over `background` with the scene as it was at
    /// training frame `frame`'s instant (a deformable model warps by its
    /// code; a static model renders the one scene it has, whatever the
    /// frame; `None`: as [`Model::render`]).
    fn render_at(
        &self,
        camera: &Camera,
        background: [f32; 3],
        frame: Option<u32>,
    ) -> Result<Rendered> {
        let _ = frame;
        self.render(camera, background)
    }
    /// The training frame whose instant `frame` (a view of a dataset) shows:
    /// the training view with the same warp id, for a deformable model;
    /// `None` for a static model or a view without a warp id (rendered
    /// canonical). An error where the view's warp id matches no training
    /// view.
    fn frame_of(&self, frame: &Frame) -> Result<Option<u32>> {
        let (Some(_), Some(w)) = (&self.config().deformation, frame.warp_id) else {
            return Ok(None);
        };
        self.scene().training_frame_of(w).map(Some).ok_or_else(|| {
            Error::Invalid(format!(
                "{}: warp id {w} matches no training view's (the model knows {} training \
                 instants); evaluate on views of the capture the model was trained on",
                frame.file.display(),
                self.scene().warp_ids.len()
            ))
        })
    }
    /// Parameters, optimiser state and configuration.
    fn checkpoint(&self) -> Result<Checkpoint>;
    /// Restores from a checkpoint of the same configuration.
    fn restore(&mut self, ck: &Checkpoint) -> Result<()>;
    /// How `render` renders, in words.
    fn render_path_name(&self) -> String;
    /// Chooses the render path from `auto|fused|staged` (Instant-NGP models;
    /// dense models render one way and accept `auto` and `staged`).
    fn set_render_path(&self, ctx: &Context, name: &str) -> Result<()>;
    /// Compiles what of the model's kernels can be compiled in parallel on
    /// `threads` threads (see `Field::precompile_parallel`); returns how many
    /// kernels it dispatched (0: none can, and [`super::run::warm_up`]
    /// compiles everything in its step).
    fn precompile(&self, threads: usize) -> Result<usize>;
    /// The batch and scratch sizes chosen for the device, in words (`None`
    /// where the model has no device-dependent sizes).
    fn sizes_summary(&self) -> Option<String>;
    /// Trainable parameters (every parameter group's length).
    fn parameter_count(&self) -> u64;
    /// The parameter groups' names, in the order of the bits of
    /// `StepStats::nonfinite_gradients` (empty for a model without the
    /// trainer's finite check).
    fn parameter_group_names(&self) -> Vec<&'static str> {
        Vec::new()
    }
    /// The refined training cameras, aligned into the dataset's frame, for a
    /// model that refines its poses (`pose_refinement`); `None` otherwise.
    fn refined_cameras(&self) -> Result<Option<Vec<Camera>>> {
        Ok(None)
    }
}

impl Model for Trainer<'_> {
    fn config(&self) -> &ModelConfig {
        &self.field.config
    }
    fn scene(&self) -> &SceneInfo {
        &self.scene
    }
    fn step(&mut self, read_loss: bool) -> Result<StepStats> {
        Trainer::step(self, read_loss)
            .map_err(|e| crate::nerf::trainer::with_batch_hint(e, self.field.config.batch_samples))
    }
    fn step_count(&self) -> u32 {
        Trainer::step_count(self)
    }
    fn render(&self, camera: &Camera, background: [f32; 3]) -> Result<Rendered> {
        Trainer::render(self, camera, background)
    }
    fn render_at(
        &self,
        camera: &Camera,
        background: [f32; 3],
        frame: Option<u32>,
    ) -> Result<Rendered> {
        Trainer::render_at(self, camera, background, frame)
    }
    fn checkpoint(&self) -> Result<Checkpoint> {
        Trainer::checkpoint(self)
    }
    fn restore(&mut self, ck: &Checkpoint) -> Result<()> {
        Trainer::restore(self, ck)
    }
    fn render_path_name(&self) -> String {
        format!("{:?}", self.render_path())
    }
    fn refined_cameras(&self) -> Result<Option<Vec<Camera>>> {
        self.pose_refinement()
            .map(|p| p.refined_in_dataset_frame(self.context()))
            .transpose()
    }
    fn set_render_path(&self, ctx: &Context, name: &str) -> Result<()> {
        let path = RenderPath::parse(ctx, &self.field.config, name)?;
        Trainer::set_render_path(self, path)
    }
    fn precompile(&self, threads: usize) -> Result<usize> {
        Trainer::precompile(self, threads)
    }
    fn sizes_summary(&self) -> Option<String> {
        Some(Trainer::sizes_summary(self))
    }
    fn parameter_count(&self) -> u64 {
        self.field.parameter_count()
    }
    fn parameter_group_names(&self) -> Vec<&'static str> {
        self.field.groups().iter().map(|(n, _)| *n).collect()
    }
}

impl Model for DenseTrainer<'_> {
    fn config(&self) -> &ModelConfig {
        DenseTrainer::config(self)
    }
    fn scene(&self) -> &SceneInfo {
        &self.scene
    }
    fn step(&mut self, read_loss: bool) -> Result<StepStats> {
        DenseTrainer::step(self, read_loss)
    }
    fn step_count(&self) -> u32 {
        DenseTrainer::step_count(self)
    }
    fn render(&self, camera: &Camera, background: [f32; 3]) -> Result<Rendered> {
        DenseTrainer::render(self, camera, background)
    }
    fn checkpoint(&self) -> Result<Checkpoint> {
        DenseTrainer::checkpoint(self)
    }
    fn restore(&mut self, ck: &Checkpoint) -> Result<()> {
        DenseTrainer::restore(self, ck)
    }
    fn render_path_name(&self) -> String {
        if self.shares_network() {
            "hierarchical (coarse + fine, one network)".into()
        } else if self.fine.is_some() {
            "hierarchical (coarse + fine)".into()
        } else {
            "stratified (coarse only)".into()
        }
    }
    fn set_render_path(&self, _ctx: &Context, name: &str) -> Result<()> {
        match name {
            "auto" | "staged" => Ok(()),
            other => Err(crate::Error::Invalid(format!(
                "--render-path {other}: the '{}' preset renders with its own sampler; use auto",
                self.config().preset
            ))),
        }
    }
    fn precompile(&self, _threads: usize) -> Result<usize> {
        Ok(0)
    }
    fn sizes_summary(&self) -> Option<String> {
        None
    }
    fn parameter_count(&self) -> u64 {
        std::iter::once(&self.coarse)
            .chain(self.fine.as_ref())
            .flat_map(|f| f.groups())
            .map(|(_, g)| g.len as u64)
            .sum()
    }
}

/// A new model for `config`: a [`DenseTrainer`] when `config.dense` is set,
/// else Instant-NGP's [`Trainer`].
pub fn new_model<'c>(
    ctx: &'c Context,
    dataset: &Dataset,
    config: &ModelConfig,
    seed: u64,
) -> Result<Box<dyn Model + 'c>> {
    Ok(if config.dense.is_some() {
        Box::new(DenseTrainer::new(ctx, dataset, config, seed)?)
    } else {
        Box::new(Trainer::new(ctx, dataset, config, seed)?)
    })
}

/// A model rebuilt from a loaded checkpoint (configuration, seed,
/// parameters, step), over `dataset`'s frames.
pub fn model_from<'c>(
    ctx: &'c Context,
    dataset: &Dataset,
    ck: &Checkpoint,
) -> Result<Box<dyn Model + 'c>> {
    let seed = checkpoint_seed(ck);
    if let Some(scene) = SceneInfo::from_metadata(&ck.metadata)? {
        scene.check_matches(dataset)?;
    }
    let mut m = new_model(ctx, dataset, &ck.config, seed)?;
    m.restore(ck)?;
    Ok(m)
}

/// A model rebuilt from a checkpoint alone, to render and export (its stored
/// scene and cameras stand in for the dataset; it cannot train).
pub fn model_for_rendering<'c>(ctx: &'c Context, ck: &Checkpoint) -> Result<Box<dyn Model + 'c>> {
    let scene = SceneInfo::from_metadata(&ck.metadata)?.ok_or_else(|| {
        crate::Error::Invalid(
            "this checkpoint stores no scene (written before vknerf kept the scene and cameras \
             in checkpoints); pass the dataset with --data"
                .into(),
        )
    })?;
    let seed = checkpoint_seed(ck);
    let mut m: Box<dyn Model + 'c> = if ck.config.dense.is_some() {
        Box::new(DenseTrainer::for_rendering(ctx, scene, &ck.config, seed)?)
    } else {
        Box::new(Trainer::for_rendering(ctx, scene, &ck.config, seed)?)
    };
    m.restore(ck)?;
    Ok(m)
}

/// The seed a checkpoint was trained with (0 when it does not say).
fn checkpoint_seed(ck: &Checkpoint) -> u64 {
    ck.metadata
        .get("seed")
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

/// [`model_from`] a checkpoint file, or where it is missing or corrupt the
/// previous checkpoint kept beside it, saying so on stderr
/// ([`Checkpoint::load_or_previous`]); an error restoring it names the file.
pub fn model_from_checkpoint<'c>(
    ctx: &'c Context,
    dataset: &Dataset,
    path: &std::path::Path,
) -> Result<Box<dyn Model + 'c>> {
    let (ck, from) = Checkpoint::load_or_previous(path)?;
    model_from(ctx, dataset, &ck).map_err(|e| naming_file(&from, e))
}

/// `e` with `path` in front of its message where it does not name it yet.
pub fn naming_file(path: &std::path::Path, e: Error) -> Error {
    match e {
        Error::Invalid(m) if !m.starts_with(&path.display().to_string()) => {
            Error::Invalid(format!("{}: {m}", path.display()))
        }
        other => other,
    }
}

/// Checks that the checkpoint `ck` (read from `path`) can resume a run of
/// `preset`: training resumes with the checkpoint's own configuration, so a
/// `--preset` naming another one is an error (naming the file, the field
/// and both presets) rather than silently ignored.
pub fn check_resume(path: &std::path::Path, ck: &Checkpoint, preset: &str) -> Result<()> {
    if ck.config.preset != preset {
        return Err(Error::Invalid(format!(
            "{}: field __metadata__.config.preset: the checkpoint was trained with preset '{}', \
             but --preset is '{preset}'; resume with --preset {}, or train afresh without --resume",
            path.display(),
            ck.config.preset,
            ck.config.preset
        )));
    }
    Ok(())
}

/// Checks that the checkpoint `ck` (read from `path`) holds the optimiser's
/// state that resuming continues: a checkpoint written for distribution
/// (`vknerf export checkpoint`, [`Checkpoint::for_distribution`]) has no
/// Adam moments. Restarted at zero at step N, where Adam's bias
/// corrections are near 1, the first update of every parameter with a
/// gradient is a whole learning rate (`(1 - beta1) g / sqrt((1 - beta2)
/// g^2)` is 1 for beta1 0.9, beta2 0.99) whatever its history, where the
/// run's own moments would have damped the noisy ones: not the run it
/// claims to continue. So it is refused, naming the file and the tensors
/// whose moments are missing.
pub fn check_optimiser_state(path: &std::path::Path, ck: &Checkpoint) -> Result<()> {
    let missing = ck.missing_optimiser_state();
    if missing.is_empty() {
        return Ok(());
    }
    Err(Error::Invalid(format!(
        "{}: the checkpoint holds no optimiser state for {} (tensors NAME.adam_m and \
         NAME.adam_v are missing: it was written for distribution, by `vknerf export \
         checkpoint`, or without them); --resume continues from a checkpoint that `vknerf \
         train` wrote: resume from that one, or train afresh without --resume",
        path.display(),
        missing.join(", ")
    )))
}

/// `vknerf train --resume`: the checkpoint at `path` (or the previous one
/// kept beside it), checked against `preset` ([`check_resume`]) and for its
/// optimiser state ([`check_optimiser_state`]), and the
/// model rebuilt from it; returns the checkpoint too (its step and
/// training seconds) and the file it came from.
pub fn resume_from_checkpoint<'c>(
    ctx: &'c Context,
    dataset: &Dataset,
    path: &std::path::Path,
    preset: &str,
) -> Result<(Box<dyn Model + 'c>, Checkpoint, std::path::PathBuf)> {
    let (ck, from) = Checkpoint::load_or_previous(path)?;
    check_resume(&from, &ck, preset)?;
    check_optimiser_state(&from, &ck)?;
    let model = model_from(ctx, dataset, &ck).map_err(|e| naming_file(&from, e))?;
    Ok((model, ck, from))
}
