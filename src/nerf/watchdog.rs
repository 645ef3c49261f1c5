//! Watchdogs: a [`TrainObserver`] that watches a training run for the ways a
//! NeRF fails without saying so, and says so: the colours collapse to one
//! grey, the density collapses (an empty or an all-opaque field), the loss
//! climbs for a sustained stretch or stops being finite, the gradients or
//! the parameters hold infinite or NaN values. Each failure has a message
//! that names what failed and what to change, an entry in `metrics.json`
//! ([`Watchdogs::to_json`]) and a policy: stop with an error
//! ([`Error::Training`]) or warn and go on. `docs/watchdogs.md` gives the
//! tests and thresholds.
//!
//! The statistics come from the step's readback ([`StepEvent::batch`], every
//! [`WatchdogConfig::every`] steps: [`TrainObserver::wants_readback`]); the
//! gradient guard itself is in the trainer (a step with a non-finite
//! gradient is not applied: [`StepEvent::nonfinite_gradients`]), and a
//! checkpoint with a non-finite value is never written
//! ([`crate::nerf::checkpoint::Checkpoint::check_finite`], called by
//! [`super::run::train_observed`] before every save).

use serde_json::{json, Value};

use super::model::Model;
use super::run::{Control, StepEvent, TrainObserver};
use super::trainer::BatchStats;
use crate::data::Dataset;
use crate::error::{Error, Result};

/// The watchdogs' thresholds and policy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WatchdogConfig {
    /// Read the loss and the batch's statistics every this many steps.
    pub every: u32,
    /// The collapse and loss-rise watchdogs watch from this step on (a fresh
    /// field renders one flat colour, and its loss wanders, for a while).
    pub grace_steps: u32,
    /// A collapse is reported after this many readings in a row show it.
    pub collapse_readings: u32,
    /// Colour collapse: the predicted colours' spread below this fraction of
    /// the targets' ...
    pub color_ratio: f32,
    /// ... while the targets' spread is at least this ...
    pub min_target_spread: f32,
    /// ... over at least this many opaque rays (the spreads are over the
    /// rays with opacity above 0.5; fewer: the reading does not count).
    pub min_opaque_rays: u32,
    /// Density collapse, empty: fewer than this fraction of the batch's rays
    /// opaque (opacity > 0.5) while at least [`Self::min_image_fraction`] of
    /// the images' pixels are opaque; full: more than `1 - empty_fraction`
    /// of the rays solid (opacity > 0.99) while at least that fraction of
    /// the pixels are transparent.
    pub empty_fraction: f32,
    /// See [`Self::empty_fraction`].
    pub min_image_fraction: f32,
    /// The loss watchdog smooths the readings by an exponential moving
    /// average with this weight on the newest.
    pub loss_smoothing: f32,
    /// It reports a rising loss when the smoothed loss stays above its
    /// minimum so far by this factor ...
    pub loss_rise_factor: f32,
    /// ... for this many readings in a row.
    pub loss_rise_readings: u32,
    /// Training stops with an error after this many steps in a row skipped
    /// for a non-finite gradient.
    pub max_skipped_in_a_row: u32,
    /// Whether the collapse watchdogs stop training with an error (true:
    /// `vknerf train`'s default) or warn and go on (`--watchdogs warn`).
    pub stop_on_collapse: bool,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        WatchdogConfig {
            every: 25,
            grace_steps: 200,
            collapse_readings: 4,
            color_ratio: 0.1,
            min_target_spread: 0.02,
            min_opaque_rays: 32,
            empty_fraction: 0.01,
            min_image_fraction: 0.1,
            loss_smoothing: 0.3,
            loss_rise_factor: 2.0,
            loss_rise_readings: 8,
            max_skipped_in_a_row: 10,
            stop_on_collapse: true,
        }
    }
}

/// What the training images hold, for the density watchdog: the fractions
/// of their pixels that are opaque (alpha >= 0.5, every pixel of an image
/// without alpha) and transparent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageCoverage {
    /// Fraction of pixels with alpha at least 0.5.
    pub opaque: f32,
    /// Fraction of pixels with alpha below 0.5.
    pub transparent: f32,
}

impl ImageCoverage {
    /// The coverage of `dataset`'s images, from every 7th pixel.
    pub fn of(dataset: &Dataset) -> Self {
        let (mut opaque, mut total) = (0u64, 0u64);
        for f in &dataset.frames {
            let im = &f.image;
            let n = (im.width * im.height) as usize;
            for p in (0..n).step_by(7) {
                total += 1;
                let a = if im.has_alpha() {
                    im.pixels[4 * p + 3]
                } else {
                    255
                };
                opaque += (a >= 128) as u64;
            }
        }
        let o = opaque as f32 / total.max(1) as f32;
        ImageCoverage {
            opaque: o,
            transparent: 1.0 - o,
        }
    }
}

/// A watchdog's report: the step it fired at and what it saw.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Firing {
    /// The model's step count when it fired.
    pub step: u32,
    /// The message (what failed, what it measured, what to change).
    pub detail: String,
}

/// The watchdogs over one training run (see the module documentation).
pub struct Watchdogs {
    config: WatchdogConfig,
    coverage: ImageCoverage,
    /// Whether to print each firing to standard error.
    verbose: bool,
    readings: u32,
    batch_readings: u32,
    color_run: u32,
    empty_run: u32,
    full_run: u32,
    smoothed: Option<f32>,
    min_smoothed: f32,
    rise_run: u32,
    skipped: u32,
    skipped_in_a_row: u32,
    max_skipped_in_a_row: u32,
    /// Each watchdog's first firing.
    pub color_collapse: Option<Firing>,
    /// See [`Watchdogs::color_collapse`].
    pub density_collapse: Option<Firing>,
    /// See [`Watchdogs::color_collapse`].
    pub loss_rising: Option<Firing>,
    /// See [`Watchdogs::color_collapse`].
    pub loss_not_finite: Option<Firing>,
    /// See [`Watchdogs::color_collapse`].
    pub nonfinite_parameters: Option<Firing>,
    /// The first skipped step (a non-finite gradient).
    pub nonfinite_gradients: Option<Firing>,
    /// The streak of skipped steps that stopped training, if one did.
    pub skipped_streak: Option<Firing>,
}

impl Watchdogs {
    /// Watchdogs for a run on `dataset`'s training images.
    pub fn new(dataset: &Dataset, config: WatchdogConfig) -> Self {
        Self::with_coverage(ImageCoverage::of(dataset), config)
    }

    /// Watchdogs for training images of `coverage`.
    pub fn with_coverage(coverage: ImageCoverage, config: WatchdogConfig) -> Self {
        Watchdogs {
            config,
            coverage,
            verbose: true,
            readings: 0,
            batch_readings: 0,
            color_run: 0,
            empty_run: 0,
            full_run: 0,
            smoothed: None,
            min_smoothed: f32::INFINITY,
            rise_run: 0,
            skipped: 0,
            skipped_in_a_row: 0,
            max_skipped_in_a_row: 0,
            color_collapse: None,
            density_collapse: None,
            loss_rising: None,
            loss_not_finite: None,
            nonfinite_parameters: None,
            nonfinite_gradients: None,
            skipped_streak: None,
        }
    }

    /// Prints each firing to standard error (the default) or not.
    pub fn verbose(mut self, on: bool) -> Self {
        self.verbose = on;
        self
    }

    /// Steps skipped for a non-finite gradient.
    pub fn skipped_steps(&self) -> u32 {
        self.skipped
    }

    /// Whether no watchdog fired and no step was skipped.
    pub fn silent(&self) -> bool {
        self.firings().iter().all(|(_, f)| f.is_none()) && self.skipped == 0
    }

    fn firings(&self) -> [(&'static str, &Option<Firing>); 7] {
        [
            ("colour_collapse", &self.color_collapse),
            ("density_collapse", &self.density_collapse),
            ("loss_rising", &self.loss_rising),
            ("loss_not_finite", &self.loss_not_finite),
            ("nonfinite_parameters", &self.nonfinite_parameters),
            ("nonfinite_gradients", &self.nonfinite_gradients),
            ("skipped_streak", &self.skipped_streak),
        ]
    }

    /// The `metrics.json` entry: each watchdog's first firing (`null`, or
    /// `{step, detail}`), the steps skipped, the longest streak, how many
    /// readings the watchdogs saw and the thresholds.
    pub fn to_json(&self) -> Value {
        let mut m = serde_json::Map::new();
        for (name, f) in self.firings() {
            m.insert(name.into(), json!(f));
        }
        let c = &self.config;
        m.insert("skipped_steps".into(), json!(self.skipped));
        m.insert(
            "max_skipped_in_a_row".into(),
            json!(self.max_skipped_in_a_row),
        );
        m.insert("readings".into(), json!(self.readings));
        m.insert("batch_readings".into(), json!(self.batch_readings));
        m.insert(
            "policy".into(),
            json!(if c.stop_on_collapse { "stop" } else { "warn" }),
        );
        m.insert(
            "thresholds".into(),
            json!({
                "every": c.every,
                "grace_steps": c.grace_steps,
                "collapse_readings": c.collapse_readings,
                "color_ratio": c.color_ratio,
                "min_target_spread": c.min_target_spread,
                "min_opaque_rays": c.min_opaque_rays,
                "empty_fraction": c.empty_fraction,
                "min_image_fraction": c.min_image_fraction,
                "loss_smoothing": c.loss_smoothing,
                "loss_rise_factor": c.loss_rise_factor,
                "loss_rise_readings": c.loss_rise_readings,
                "max_skipped_in_a_row": c.max_skipped_in_a_row,
            }),
        );
        m.insert(
            "image_coverage".into(),
            json!({"opaque": self.coverage.opaque, "transparent": self.coverage.transparent}),
        );
        Value::Object(m)
    }

    /// Records a firing in `slot` (its first), prints it, and returns what
    /// the policy asks: the error when `stop`.
    fn fire(
        verbose: bool,
        slot: &mut Option<Firing>,
        step: u32,
        detail: String,
        stop: bool,
    ) -> Result<Control> {
        if slot.is_none() {
            if verbose {
                eprintln!(
                    "\nwatchdog: {detail}{}",
                    if stop { "" } else { " (going on)" }
                );
            }
            *slot = Some(Firing {
                step,
                detail: detail.clone(),
            });
        }
        if stop {
            Err(Error::Training(detail))
        } else {
            Ok(Control::Continue)
        }
    }

    /// Feeds one step's event to the watchdogs, with the names of the
    /// model's parameter groups (bit `i` of the event's masks: `groups[i]`).
    pub fn observe(&mut self, groups: &[&str], event: &StepEvent) -> Result<Control> {
        let name_bits = |mask: u32| -> String {
            let names: Vec<String> = (0..32)
                .filter(|i| mask & (1 << i) != 0)
                .map(|i| {
                    groups
                        .get(i)
                        .map_or(format!("group {i}"), |s| s.to_string())
                })
                .collect();
            names.join(", ")
        };
        let c = self.config;
        let step = event.step;
        // Non-finite gradients: the trainer skipped the step's Adam.
        if event.nonfinite_gradients != 0 {
            self.skipped += 1;
            self.skipped_in_a_row += 1;
            self.max_skipped_in_a_row = self.max_skipped_in_a_row.max(self.skipped_in_a_row);
            let detail = format!(
                "non-finite gradients at step {step} in {}: the step was skipped (Adam not \
                 applied); {} skipped so far",
                name_bits(event.nonfinite_gradients),
                self.skipped
            );
            Self::fire(
                self.verbose,
                &mut self.nonfinite_gradients,
                step,
                detail,
                false,
            )?;
            if self.skipped_in_a_row >= c.max_skipped_in_a_row {
                let detail = format!(
                    "{} steps in a row (to step {step}) had non-finite gradients in {} and were \
                     skipped: training cannot go on; lower the learning rate (--lr), check the \
                     images and poses for bad values, or resume from the last checkpoint \
                     (never written with a non-finite value)",
                    self.skipped_in_a_row,
                    name_bits(event.nonfinite_gradients)
                );
                return Self::fire(self.verbose, &mut self.skipped_streak, step, detail, true);
            }
        } else {
            self.skipped_in_a_row = 0;
        }
        if event.nonfinite_parameters != 0 {
            let detail = format!(
                "non-finite parameters at step {step} in {}: training cannot recover from \
                 them; the last checkpoint (written before they appeared) is kept; lower the \
                 learning rate (--lr) and resume from it or start again",
                name_bits(event.nonfinite_parameters)
            );
            return Self::fire(
                self.verbose,
                &mut self.nonfinite_parameters,
                step,
                detail,
                true,
            );
        }
        let Some(loss) = event.loss else {
            return Ok(Control::Continue);
        };
        self.readings += 1;
        if !loss.is_finite() {
            let detail = format!(
                "the loss is not finite ({loss}) at step {step}: the field produced infinite \
                 or NaN colours or densities; lower the learning rate (--lr) and check the \
                 images for bad values"
            );
            return Self::fire(self.verbose, &mut self.loss_not_finite, step, detail, true);
        }
        let watched = step >= c.grace_steps;
        // A rising loss: the smoothed loss above its minimum by a factor for
        // several readings in a row.
        let s = match self.smoothed {
            None => loss,
            Some(prev) => prev + c.loss_smoothing * (loss - prev),
        };
        self.smoothed = Some(s);
        self.min_smoothed = self.min_smoothed.min(s);
        if watched && s > c.loss_rise_factor * self.min_smoothed {
            self.rise_run += 1;
        } else {
            self.rise_run = 0;
        }
        if self.rise_run >= c.loss_rise_readings {
            let detail = format!(
                "the loss has risen for {} readings in a row to step {step}: smoothed {s:.5} \
                 against its minimum {:.5} ({:.1}x, above the {:.1}x allowed): the optimisation \
                 is diverging; lower the learning rate (--lr)",
                self.rise_run,
                self.min_smoothed,
                s / self.min_smoothed.max(1e-12),
                c.loss_rise_factor
            );
            Self::fire(self.verbose, &mut self.loss_rising, step, detail, false)?;
        }
        if let Some(b) = event.batch {
            self.batch_readings += 1;
            return self.observe_batch(step, watched, &b);
        }
        Ok(Control::Continue)
    }

    fn observe_batch(&mut self, step: u32, watched: bool, b: &BatchStats) -> Result<Control> {
        let c = self.config;
        let run = |cond: bool, r: &mut u32| {
            *r = if watched && cond { *r + 1 } else { 0 };
            *r >= c.collapse_readings
        };
        let grey = b.opaque_rays >= c.min_opaque_rays
            && b.target_spread >= c.min_target_spread
            && b.color_spread < c.color_ratio * b.target_spread;
        if run(grey, &mut self.color_run) {
            let detail = format!(
                "colour collapse at step {step}: the predicted surface colours' spread is {:.4} \
                 against the targets' {:.4} (below {:.0}% of it for {} readings in a row): the field \
                 renders one flat colour; lower the learning rate (--lr), check that the \
                 images load with their colours, or try another --seed",
                b.color_spread,
                b.target_spread,
                100.0 * c.color_ratio,
                self.color_run
            );
            Self::fire(
                self.verbose,
                &mut self.color_collapse,
                step,
                detail,
                c.stop_on_collapse,
            )?;
        }
        let empty =
            self.coverage.opaque >= c.min_image_fraction && b.opaque_fraction < c.empty_fraction;
        if run(empty, &mut self.empty_run) {
            let detail = format!(
                "density collapse at step {step}: the field is empty: {:.2}% of the batch's rays \
                 are opaque (opacity > 0.5; mean opacity {:.4}) where {:.0}% of the images' \
                 pixels are, for {} readings in a row; check that the cameras look at the scene \
                 box (the poses, their scale), and lower the learning rate (--lr)",
                100.0 * b.opaque_fraction,
                b.mean_opacity,
                100.0 * self.coverage.opaque,
                self.empty_run
            );
            Self::fire(
                self.verbose,
                &mut self.density_collapse,
                step,
                detail,
                c.stop_on_collapse,
            )?;
        }
        let full = self.coverage.transparent >= c.min_image_fraction
            && b.solid_fraction > 1.0 - c.empty_fraction;
        if run(full, &mut self.full_run) {
            let detail = format!(
                "density collapse at step {step}: the field is opaque everywhere: {:.2}% of the \
                 batch's rays are solid (opacity > 0.99) where {:.0}% of the images' pixels are \
                 transparent, for {} readings in a row; lower the learning rate (--lr), and \
                 check the images' alpha and the scene box",
                100.0 * b.solid_fraction,
                100.0 * self.coverage.transparent,
                self.full_run
            );
            Self::fire(
                self.verbose,
                &mut self.density_collapse,
                step,
                detail,
                c.stop_on_collapse,
            )?;
        }
        Ok(Control::Continue)
    }
}

impl TrainObserver for Watchdogs {
    fn after_step(&mut self, model: &dyn Model, event: &StepEvent) -> Result<Control> {
        self.observe(&model.parameter_group_names(), event)
    }

    fn wants_readback(&self, step: u32) -> bool {
        self.config.every > 0 && step.is_multiple_of(self.config.every)
    }
}
