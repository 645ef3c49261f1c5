//! The viewer during training: a [`TrainObserver`] that, between steps,
//! publishes the step's statistics, does what the page's buttons ask, and
//! renders the page's views within a share of the wall time.
//!
//! The policy: renders get at most [`TrainViewer::share`] (25% by default)
//! of the wall time since the first step, paused time excluded. After each
//! step the observer renders progressive levels while the seconds it has
//! spent rendering stay below that share of the seconds elapsed; a level
//! that starts within the budget finishes (a level cannot be split), so the
//! share can be overrun by one level, which the following steps pay back.
//! While paused, training takes no time and every level is rendered at once.
//!
//! Neither counts against the run's time budget: the observer reports its
//! paused seconds and its render seconds ([`TrainObserver::held`]) and the
//! loop's clock leaves them out, so `--seconds 600` trains 600 s whether
//! the page watches or not (the run's wall time grows by the pauses and by
//! at most the render share).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use super::{Action, Viewer};
use crate::error::Result;
use crate::nerf::model::Model;
use crate::nerf::run::{Control, HeldSeconds, StepEvent, TrainObserver};

/// The training loop's observer that serves a [`Viewer`] (see the module
/// documentation for the time policy).
pub struct TrainViewer<'v> {
    viewer: &'v mut Viewer,
    checkpoint: PathBuf,
    /// The most of the wall time renders may take, in (0, 1].
    pub share: f64,
    start: Option<Instant>,
    paused_seconds: f64,
    render_seconds: f64,
    paused: bool,
}

impl<'v> TrainViewer<'v> {
    /// Serves `viewer` during a run that writes its checkpoint to
    /// `checkpoint` (where the page's save button writes it while paused;
    /// otherwise the loop writes it, asked by [`Control::Checkpoint`]).
    pub fn new(viewer: &'v mut Viewer, checkpoint: PathBuf) -> Self {
        TrainViewer {
            viewer,
            checkpoint,
            share: 0.25,
            start: None,
            paused_seconds: 0.0,
            render_seconds: 0.0,
            paused: false,
        }
    }

    /// Seconds spent rendering for the page so far (pauses excluded).
    pub fn render_seconds(&self) -> f64 {
        self.render_seconds
    }

    /// Seconds the page has held training paused so far (renders and
    /// saves while paused included).
    pub fn paused_seconds(&self) -> f64 {
        self.paused_seconds
    }

    fn apply(
        &mut self,
        actions: Vec<Action>,
        model: &dyn Model,
        control: &mut Control,
    ) -> Result<()> {
        for a in actions {
            match a {
                Action::Pause => self.paused = true,
                Action::Resume => self.paused = false,
                Action::Checkpoint if self.paused => {
                    // The loop is held here: write it now, as the loop would.
                    model.checkpoint()?.save(&self.checkpoint)?;
                    self.viewer.note_saved(model.step_count());
                }
                Action::Checkpoint => {
                    *control = Control::Checkpoint;
                    self.viewer.note_saved(model.step_count());
                }
            }
            self.viewer.set_paused(self.paused);
        }
        Ok(())
    }
}

impl TrainObserver for TrainViewer<'_> {
    fn after_step(&mut self, model: &dyn Model, event: &StepEvent) -> Result<Control> {
        let start = *self.start.get_or_insert_with(Instant::now);
        self.viewer.publish(event, self.paused);
        let mut control = Control::Continue;
        let actions = self.viewer.poll();
        self.apply(actions, model, &mut control)?;
        loop {
            let budget = self.share * (start.elapsed().as_secs_f64() - self.paused_seconds);
            if !(self.viewer.has_work() && self.render_seconds < budget) {
                break;
            }
            self.render_seconds += self.viewer.render_next(model)?;
            let actions = self.viewer.poll();
            self.apply(actions, model, &mut control)?;
        }
        while self.paused {
            let t = Instant::now();
            if self.viewer.has_work() {
                self.viewer.render_next(model)?;
                let actions = self.viewer.poll();
                self.apply(actions, model, &mut control)?;
            } else {
                let actions = self.viewer.wait(Duration::from_millis(100));
                self.apply(actions, model, &mut control)?;
            }
            self.paused_seconds += t.elapsed().as_secs_f64();
        }
        Ok(control)
    }

    fn held(&self) -> HeldSeconds {
        HeldSeconds {
            paused: self.paused_seconds,
            working: self.render_seconds,
        }
    }

    fn finish(&mut self, _model: &dyn Model, event: &StepEvent) -> Result<()> {
        self.viewer.publish(event, false);
        self.viewer.finish_training();
        Ok(())
    }
}
