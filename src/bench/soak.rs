//! The soak's report: what a long run's `train_log.csv` says about memory
//! (the resident set's and the device memory's slope after warm-up), the
//! loss (finite throughout) and the validation layer (messages over the
//! run), with two charts (`vknerf-bench soak-report`).

use std::path::{Path, PathBuf};

use super::charts::{line_chart, Line};
use crate::error::{Error, Result};
use crate::nerf::train_log::{slope, LogRow};

/// The summary of a training log.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SoakSummary {
    /// Rows in the log.
    pub rows: usize,
    /// Wall hours the log covers.
    pub hours: f64,
    /// Steps from the first row to the last.
    pub steps: u32,
    /// Seconds treated as warm-up (excluded from the slopes).
    pub warmup_seconds: f64,
    /// Resident set at the end of warm-up and at the end, MiB.
    pub rss_mib: Option<(f64, f64)>,
    /// The resident set's least-squares slope after warm-up, MiB per hour.
    pub rss_slope_mib_per_hour: Option<f64>,
    /// Device memory in live allocations at the end of warm-up and at the end, MiB.
    pub device_allocated_mib: (f64, f64),
    /// Its slope after warm-up, MiB per hour.
    pub device_slope_mib_per_hour: Option<f64>,
    /// Whether every loss read back was finite.
    pub loss_finite: bool,
    /// Losses read back (rows with a loss).
    pub losses: usize,
    /// The first and the last loss read back.
    pub loss_first_last: Option<(f64, f64)>,
    /// Validation messages over the run (the last row's count); `None`
    /// when the run had the validation layer off.
    pub validation_messages: Option<u64>,
}

/// Summarises `rows` (one run's log, `seconds` increasing), treating the
/// first `warmup_seconds` as warm-up.
pub fn summarize(path: &Path, rows: &[LogRow], warmup_seconds: f64) -> Result<SoakSummary> {
    let (Some(first), Some(last)) = (rows.first(), rows.last()) else {
        return Err(Error::Invalid(format!(
            "{}: the log has no rows",
            path.display()
        )));
    };
    if rows.windows(2).any(|w| w[1].seconds < w[0].seconds) {
        return Err(Error::Invalid(format!(
            "{}: 'seconds' goes back (a resumed run's rows?): report one run's log",
            path.display()
        )));
    }
    let after: Vec<&LogRow> = rows
        .iter()
        .filter(|r| r.seconds >= warmup_seconds)
        .collect();
    let hours = |s: f64| s / 3600.0;
    let rss: Vec<(f64, f64)> = after
        .iter()
        .filter_map(|r| r.rss_mib.map(|m| (hours(r.seconds), m)))
        .collect();
    let dev: Vec<(f64, f64)> = after
        .iter()
        .map(|r| (hours(r.seconds), r.device_allocated_mib))
        .collect();
    let losses: Vec<f64> = rows.iter().filter_map(|r| r.loss).collect();
    let start = after.first().copied().unwrap_or(last);
    Ok(SoakSummary {
        rows: rows.len(),
        hours: hours(last.seconds - first.seconds),
        steps: last.step.saturating_sub(first.step),
        warmup_seconds,
        rss_mib: start.rss_mib.zip(last.rss_mib),
        rss_slope_mib_per_hour: slope(&rss),
        device_allocated_mib: (start.device_allocated_mib, last.device_allocated_mib),
        device_slope_mib_per_hour: slope(&dev),
        loss_finite: losses.iter().all(|l| l.is_finite()),
        losses: losses.len(),
        loss_first_last: losses.first().copied().zip(losses.last().copied()),
        validation_messages: last.validation_messages,
    })
}

/// Draws `PREFIX_memory.{png,svg}` (resident set and device memory against
/// minutes) and `PREFIX_loss.{png,svg}`; returns the files written.
pub fn write_charts(prefix: &Path, title: &str, rows: &[LogRow]) -> Result<Vec<PathBuf>> {
    let stem = |s: &str| {
        let name = prefix
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        prefix.with_file_name(format!("{name}_{s}"))
    };
    let minutes = |r: &LogRow| r.seconds / 60.0;
    let memory = [
        Line {
            label: "resident set (MiB)".into(),
            points: rows
                .iter()
                .filter_map(|r| r.rss_mib.map(|m| (minutes(r), m)))
                .collect(),
        },
        Line {
            label: "device memory allocated (MiB)".into(),
            points: rows
                .iter()
                .map(|r| (minutes(r), r.device_allocated_mib))
                .collect(),
        },
        Line {
            label: "device memory blocks (MiB)".into(),
            points: rows
                .iter()
                .map(|r| (minutes(r), r.device_capacity_mib))
                .collect(),
        },
    ];
    let loss = [Line {
        label: "training loss (last read back)".into(),
        points: rows
            .iter()
            .filter_map(|r| r.loss.map(|l| (minutes(r), l)))
            .collect(),
    }];
    let (a, b) = line_chart(
        &stem("memory"),
        &format!("{title}: memory"),
        "wall time (minutes)",
        "MiB",
        &memory,
    )?;
    let (c, d) = line_chart(
        &stem("loss"),
        &format!("{title}: loss"),
        "wall time (minutes)",
        "loss",
        &loss,
    )?;
    Ok(vec![a, b, c, d])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(seconds: f64, rss: f64, loss: Option<f64>) -> LogRow {
        LogRow {
            seconds,
            step: seconds as u32,
            loss,
            samples_per_second: 1.0,
            rss_mib: Some(rss),
            device_allocated_mib: 100.0,
            device_capacity_mib: 128.0,
            validation_messages: None,
        }
    }

    #[test]
    fn a_leak_shows_as_a_slope_and_warm_up_is_left_out() {
        // 10 MiB a minute after warm-up: 600 MiB an hour; a jump during
        // warm-up does not count.
        let mut rows = vec![row(0.0, 50.0, None), row(60.0, 500.0, Some(0.1))];
        rows.extend((2..30).map(|m| row(60.0 * m as f64, 500.0 + 10.0 * m as f64, Some(0.05))));
        let s = summarize(Path::new("log"), &rows, 120.0).unwrap();
        assert!((s.rss_slope_mib_per_hour.unwrap() - 600.0).abs() < 1e-6);
        assert_eq!(s.device_slope_mib_per_hour, Some(0.0));
        assert!(s.loss_finite);
        assert_eq!(s.validation_messages, None, "validation off");
        rows.last_mut().unwrap().validation_messages = Some(3);
        let s = summarize(Path::new("log"), &rows, 120.0).unwrap();
        assert_eq!(s.validation_messages, Some(3), "the last row's count");
        rows.push(row(1800.0, 800.0, Some(f64::NAN)));
        assert!(
            !summarize(Path::new("log"), &rows, 120.0)
                .unwrap()
                .loss_finite
        );
        rows.push(row(10.0, 800.0, None));
        assert!(summarize(Path::new("log"), &rows, 120.0).is_err());
    }
}
