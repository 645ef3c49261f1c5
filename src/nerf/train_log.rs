//! The training log: a CSV row every few seconds of a run with the step, the
//! loss, the speed, the memory in use (the process's resident set and the
//! device memory its allocator holds) and, with the validation layer on, the
//! validation messages so far, so that a long run can be checked for leaks,
//! divergence and API misuse afterwards (`vknerf train` writes
//! `train_log.csv`; `--log-every` sets the interval).

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::model::Model;
use super::run::{Control, StepEvent, TrainObserver};
use crate::error::{Error, Result};
use crate::vk::Context;

/// The CSV header of `train_log.csv`.
pub const TRAIN_LOG_HEADER: &str = "seconds,step,loss,samples_per_second,rss_mib,\
     device_allocated_mib,device_capacity_mib,validation_messages";

/// The header of logs written before the `validation_messages` column
/// (read as logs without validation).
const TRAIN_LOG_HEADER_V1: &str =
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
        let validation = self
            .ctx
            .validation_counts()
            .map_or(String::new(), |c| c.count.to_string());
        writeln!(
            self.file,
            "{:.1},{},{},{:.0},{},{:.1},{:.1},{}",
            self.start.elapsed().as_secs_f64(),
            event.step,
            loss,
            event.samples_per_second,
            rss,
            mib(mem.allocated_bytes),
            mib(mem.capacity_bytes),
            validation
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

/// One row of `train_log.csv`; empty cells (no loss read yet, no `/proc`) are
/// `None`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LogRow {
    /// Wall seconds since the log was opened.
    pub seconds: f64,
    /// The model's step count.
    pub step: u32,
    /// The last loss read back.
    pub loss: Option<f64>,
    /// Samples trained per second over the run so far.
    pub samples_per_second: f64,
    /// The process's resident set, MiB.
    pub rss_mib: Option<f64>,
    /// Device memory in live allocations, MiB.
    pub device_allocated_mib: f64,
    /// Device memory in the allocator's blocks, MiB.
    pub device_capacity_mib: f64,
    /// Validation messages reported so far in the run (`None`: the layer
    /// was off, or the log predates the column).
    pub validation_messages: Option<u64>,
}

/// Reads a `train_log.csv`; an error names the file, the line and the column.
/// A resumed run's rows follow the earlier run's (each run's `seconds`
/// restarts at 0). Logs without the `validation_messages` column (written
/// before it) are read too.
pub fn read_train_log(path: &Path) -> Result<Vec<LogRow>> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let mut lines = text.lines().enumerate();
    let header = match lines.next() {
        Some((_, h)) if h.trim() == TRAIN_LOG_HEADER => TRAIN_LOG_HEADER,
        Some((_, h)) if h.trim() == TRAIN_LOG_HEADER_V1 => TRAIN_LOG_HEADER_V1,
        _ => {
            return Err(Error::Invalid(format!(
                "{}: line 1 is not the training log's header '{TRAIN_LOG_HEADER}'",
                path.display()
            )))
        }
    };
    let names: Vec<&str> = header.split(',').collect();
    let mut rows = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').collect();
        if cells.len() != names.len() {
            return Err(Error::Invalid(format!(
                "{}: line {}: {} columns, the header has {}",
                path.display(),
                i + 1,
                cells.len(),
                names.len()
            )));
        }
        let num = |k: usize| -> Result<Option<f64>> {
            let c = cells[k].trim();
            if c.is_empty() {
                return Ok(None);
            }
            c.parse::<f64>().map(Some).map_err(|_| {
                Error::Invalid(format!(
                    "{}: line {}, column '{}': '{c}' is not a number",
                    path.display(),
                    i + 1,
                    names[k]
                ))
            })
        };
        let need = |k: usize| -> Result<f64> {
            num(k)?.ok_or_else(|| {
                Error::Invalid(format!(
                    "{}: line {}, column '{}' is empty",
                    path.display(),
                    i + 1,
                    names[k]
                ))
            })
        };
        rows.push(LogRow {
            seconds: need(0)?,
            step: need(1)? as u32,
            loss: num(2)?,
            samples_per_second: need(3)?,
            rss_mib: num(4)?,
            device_allocated_mib: need(5)?,
            device_capacity_mib: need(6)?,
            validation_messages: match names.len() > 7 {
                true => num(7)?.map(|n| n as u64),
                false => None,
            },
        });
    }
    Ok(rows)
}

/// The least-squares slope of `points` (x, y), in y units per x unit; `None`
/// for fewer than two distinct x.
pub fn slope(points: &[(f64, f64)]) -> Option<f64> {
    let n = points.len() as f64;
    if points.len() < 2 {
        return None;
    }
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx) * (p.0 - mx)).sum();
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_of_a_line_and_of_too_few_points() {
        let pts: Vec<(f64, f64)> = (0..10).map(|i| (i as f64, 3.0 + 0.5 * i as f64)).collect();
        assert!((slope(&pts).unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(slope(&pts[..1]), None);
        assert_eq!(slope(&[(1.0, 2.0), (1.0, 3.0)]), None);
    }

    #[test]
    fn reads_its_own_rows_and_names_a_bad_cell() {
        let dir = std::env::temp_dir().join(format!("vknerf-train-log-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("train_log.csv");
        std::fs::write(
            &p,
            format!("{TRAIN_LOG_HEADER}\n1.5,3,,100,10.0,2.0,4.0,0\n2.5,4,0.01,120,,2.0,4.0,7\n"),
        )
        .unwrap();
        let rows = read_train_log(&p).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].loss, None);
        assert_eq!(rows[1].loss, Some(0.01));
        assert_eq!(rows[1].rss_mib, None);
        assert_eq!(rows[1].step, 4);
        assert_eq!(rows[0].validation_messages, Some(0));
        assert_eq!(rows[1].validation_messages, Some(7));
        // A log from before the validation column: no count.
        std::fs::write(
            &p,
            format!("{TRAIN_LOG_HEADER_V1}\n1.5,3,,100,10.0,2.0,4.0\n"),
        )
        .unwrap();
        assert_eq!(read_train_log(&p).unwrap()[0].validation_messages, None);
        std::fs::write(
            &p,
            format!("{TRAIN_LOG_HEADER}\n1.5,x,,100,10.0,2.0,4.0,\n"),
        )
        .unwrap();
        let e = read_train_log(&p).unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("'step'"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
