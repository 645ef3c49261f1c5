//! The training log: a CSV row every few seconds of a run with the step, the
//! loss, the speed and the memory in use (the process's resident set and the
//! device memory its allocator holds), so that a long run can be checked for
//! leaks and divergence afterwards (`vknerf train` writes `train_log.csv`;
//! `--log-every` sets the interval).

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::model::Model;
use super::run::{Control, StepEvent, TrainObserver};
use crate::error::{Error, Result};
use crate::vk::Context;

/// The CSV header of `train_log.csv`.
pub const TRAIN_LOG_HEADER: &str =
    "seconds,step,loss,samples_per_second,rss_mib,device_allocated_mib,device_capacity_mib";

/// A [`TrainObserver`] that appends a row to a CSV file every `every` seconds
/// of wall time and once at the end of the run. Rows are flushed as written,
/// so a killed run keeps its log. `seconds` is wall time since the log was
/// opened (the kernels' compile included).
pub struct TrainLog<'c> {
    ctx: &'c Context,
    path: PathBuf,
    file: File,
    every: f64,
    start: Instant,
    last: Option<Instant>,
}

impl<'c> TrainLog<'c> {
    /// Opens (appends to) the log at `path`, writing the header if the file
    /// is new or empty. A resumed run appends its rows after the earlier
    /// run's; `seconds` restarts at 0 with each run.
    pub fn open(ctx: &'c Context, path: &Path, every: f64) -> Result<Self> {
        let io = |source| Error::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        if file.metadata().map_err(io)?.len() == 0 {
            writeln!(file, "{TRAIN_LOG_HEADER}").map_err(io)?;
        }
        Ok(Self {
            ctx,
            path: path.to_path_buf(),
            file,
            every,
            start: Instant::now(),
            last: None,
        })
    }

    fn row(&mut self, event: &StepEvent) -> Result<()> {
        let mem = self.ctx.memory_in_use();
        let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
        let loss = event.last_loss.map_or(String::new(), |l| format!("{l:.6}"));
        let rss = resident_set_bytes().map_or(String::new(), |b| format!("{:.1}", mib(b)));
        writeln!(
            self.file,
            "{:.1},{},{},{:.0},{},{:.1},{:.1}",
            self.start.elapsed().as_secs_f64(),
            event.step,
            loss,
            event.samples_per_second,
            rss,
            mib(mem.allocated_bytes),
            mib(mem.capacity_bytes)
        )
        .and_then(|_| self.file.flush())
        .map_err(|source| Error::Io {
            path: self.path.clone(),
            source,
        })
    }
}

impl TrainObserver for TrainLog<'_> {
    fn after_step(&mut self, _model: &dyn Model, event: &StepEvent) -> Result<Control> {
        if self
            .last
            .is_none_or(|t| t.elapsed().as_secs_f64() >= self.every)
        {
            self.row(event)?;
            self.last = Some(Instant::now());
        }
        Ok(Control::Continue)
    }

    fn finish(&mut self, _model: &dyn Model, event: &StepEvent) -> Result<()> {
        self.row(event)
    }
}

/// The process's resident set size in bytes (`VmRSS` of `/proc/self/status`;
/// `None` where there is no such file).
pub fn resident_set_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}
