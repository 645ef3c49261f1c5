//! The timing harness behind `vknerf-bench`: every stage is timed with the
//! context's timestamp profiler (median of N after warm-up, plus the first
//! submission's wall time, which includes lavapipe's JIT compile) and checked
//! against its CPU oracle.

pub mod charts;
pub mod frontier;
pub mod generated_mlp;
pub mod kernels;
pub mod quality;
pub mod render;
pub mod roofline;
pub mod soak;
pub mod stability;
pub mod step_check;
pub mod train_step;
pub mod work;

use std::time::Instant;

use crate::compare::ErrorStats;
use crate::error::Result;
use crate::vk::{Context, Recorder};

/// How many times to run each stage.
#[derive(Debug, Clone, Copy)]
pub struct BenchOptions<'p> {
    /// Untimed runs after the first.
    pub warmup: usize,
    /// Timed runs; the report gives their median, min and max.
    pub repeats: usize,
    /// Problem sizes are divided by this (1 = the stated sizes; the demo's
    /// quick check uses a larger divisor).
    pub size_divisor: u64,
    /// Ceilings to re-measure after every timed run of a stage
    /// ([`roofline::Probe`]), so each stage is held against ceilings measured
    /// in the same minutes as itself ([`Timing::beside`]).
    pub probe: Option<&'p roofline::Probe>,
}

impl Default for BenchOptions<'_> {
    fn default() -> Self {
        BenchOptions {
            warmup: 2,
            repeats: 10,
            size_divisor: 1,
            probe: None,
        }
    }
}

/// Median, min and max of repeated measurements.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Spread {
    /// Median (of an even count, the mean of the middle two: of two
    /// repeats, their mean).
    pub median: f64,
    /// Smallest.
    pub min: f64,
    /// Largest.
    pub max: f64,
    /// How many.
    pub n: usize,
}

impl Spread {
    /// Summarises `samples` (NaN for all three when empty).
    pub fn of(samples: &[f64]) -> Self {
        let mut v = samples.to_vec();
        v.sort_by(|a, b| a.total_cmp(b));
        match (v.first(), v.last()) {
            (Some(&min), Some(&max)) => Spread {
                median: if v.len().is_multiple_of(2) {
                    (v[v.len() / 2 - 1] + v[v.len() / 2]) / 2.0
                } else {
                    v[v.len() / 2]
                },
                min,
                max,
                n: v.len(),
            },
            _ => Spread {
                median: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
                n: 0,
            },
        }
    }
}

/// Device timings of one stage.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Timing {
    /// Wall time of the first submission (pipeline compile included on drivers
    /// that compile at first dispatch, as lavapipe does).
    pub ms_first: f64,
    /// Median device time of the timed runs.
    pub ms_median: f64,
    /// Fastest timed run.
    pub ms_min: f64,
    /// Slowest timed run.
    pub ms_max: f64,
    /// The probe's ceilings, each the median of one run after every timed
    /// run of the stage (with [`BenchOptions::probe`]).
    pub beside: Option<roofline::Beside>,
    /// The same probe runs, each paired with the timed run before it: what
    /// fractions of the probe's ceilings are taken from.
    pub run_by_run: Option<roofline::RunByRun>,
}

/// One row of `vknerf-bench kernels`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StageReport {
    /// Stage name (kernel and direction).
    pub name: String,
    /// Problem size in `unit`s (samples, rays, parameters...).
    pub size: u64,
    /// What `size` counts.
    pub size_unit: String,
    /// See [`Timing`].
    pub ms_first: f64,
    /// See [`Timing`].
    pub ms_median: f64,
    /// See [`Timing`].
    pub ms_min: f64,
    /// See [`Timing`].
    pub ms_max: f64,
    /// Elements per second at the median time.
    pub throughput: f64,
    /// Unit of `throughput`.
    pub unit: String,
    /// Arithmetic rate at the median time, where the stage is arithmetic-bound.
    pub gflops: Option<f64>,
    /// Memory traffic rate at the median time, where the stage is memory-bound.
    pub gbps: Option<f64>,
    /// Largest absolute difference from the oracle over all outputs.
    pub max_abs_err: f64,
    /// Largest difference relative to the oracle's magnitude.
    pub max_rel_err: f64,
    /// Relative tolerance the stage is held to.
    pub tolerance: f64,
    /// Whether every output is within tolerance.
    pub pass: bool,
    /// The variant that ran (e.g. float atomics or a fallback), if any.
    pub variant: Option<String>,
    /// Random table gathers per second, for gather-bound stages.
    pub gathers_per_second: Option<f64>,
    /// Wall time of the plain-Rust oracle doing the same work on one core.
    pub oracle_ms: Option<f64>,
    /// How many times faster the kernel's median is than the oracle.
    pub speedup_vs_oracle: Option<f64>,
    /// The ceiling this stage is held against (`fma`, `stream`, `gather_ssbo`).
    pub roofline_kind: Option<String>,
    /// The stage's rate as a fraction of that ceiling, measured in the same run.
    pub roofline_fraction: Option<f64>,
    /// The ceiling's rate the fraction is taken against.
    pub roofline_ceiling: Option<f64>,
    /// Whether that ceiling was measured beside the stage's own runs
    /// ([`Timing::beside`]) rather than once before every stage.
    pub roofline_beside: bool,
    /// See [`Timing::beside`].
    pub beside: Option<roofline::Beside>,
    /// See [`Timing::run_by_run`].
    pub run_by_run: Option<roofline::RunByRun>,
    /// Free-form details (compile times, tuning).
    pub notes: Option<String>,
}

/// Work done by one run of a stage, for the rates.
#[derive(Debug, Clone, Copy, Default)]
pub struct Work {
    /// Elements processed.
    pub elements: u64,
    /// Floating-point operations.
    pub flops: Option<f64>,
    /// Bytes read and written.
    pub bytes: Option<f64>,
}

impl std::ops::Add for Work {
    type Output = Work;

    /// The work of two stages run one after the other (a figure either
    /// counts is the sum, with the other's as 0).
    fn add(self, o: Work) -> Work {
        let sum = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (None, None) => None,
            _ => Some(a.unwrap_or(0.0) + b.unwrap_or(0.0)),
        };
        Work {
            elements: self.elements + o.elements,
            flops: sum(self.flops, o.flops),
            bytes: sum(self.bytes, o.bytes),
        }
    }
}

impl StageReport {
    /// Builds a row from timings, work and the comparisons with the oracle.
    pub fn new(
        name: &str,
        size_unit: &str,
        timing: Timing,
        work: Work,
        errors: &[ErrorStats],
        tolerance: f64,
    ) -> Self {
        let secs = timing.ms_median.max(1e-9) * 1e-3;
        let max_abs = errors.iter().fold(0f64, |m, e| m.max(e.max_abs));
        let max_rel = errors.iter().fold(0f64, |m, e| m.max(e.max_rel));
        let pass = !errors.is_empty() && errors.iter().all(|e| e.within(0.0, tolerance));
        StageReport {
            name: name.to_string(),
            size: work.elements,
            size_unit: size_unit.to_string(),
            ms_first: timing.ms_first,
            ms_median: timing.ms_median,
            ms_min: timing.ms_min,
            ms_max: timing.ms_max,
            throughput: work.elements as f64 / secs,
            unit: format!("{size_unit}/s"),
            gflops: work.flops.map(|f| f / secs * 1e-9),
            gbps: work.bytes.map(|b| b / secs * 1e-9),
            max_abs_err: max_abs,
            max_rel_err: max_rel,
            tolerance,
            pass,
            variant: None,
            gathers_per_second: None,
            oracle_ms: None,
            speedup_vs_oracle: None,
            roofline_kind: None,
            roofline_fraction: None,
            roofline_ceiling: None,
            roofline_beside: false,
            beside: timing.beside,
            run_by_run: timing.run_by_run,
            notes: None,
        }
    }

    /// Records the stage's random gathers (per run), for its gather rate.
    pub fn with_gathers(mut self, gathers: f64) -> Self {
        self.gathers_per_second = Some(gathers / (self.ms_median.max(1e-9) * 1e-3));
        self
    }

    /// Records the oracle's time for the same work.
    pub fn with_oracle_ms(mut self, ms: f64) -> Self {
        self.oracle_ms = Some(ms);
        self.speedup_vs_oracle = Some(ms / self.ms_median.max(1e-9));
        self
    }

    /// Holds the stage against a ceiling: `rate` is the ceiling in the unit
    /// of the stage's matching figure (GFLOP/s for `fma`, GB/s for `stream`,
    /// gathers/s for gathers). Where the probe measured the same ceiling
    /// beside the stage's runs, that one is used instead: the fraction is the
    /// median of the run-by-run fractions ([`Timing::run_by_run`]), and the
    /// ceiling shown the median of the probe's rates ([`Timing::beside`]).
    pub fn with_roofline(mut self, kind: &str, ceiling: f64) -> Self {
        let own = match kind {
            "fma" => self.gflops,
            "stream" | "stream_texel" => self.gbps,
            _ => self.gathers_per_second,
        };
        let unit = roofline_unit(kind);
        let beside = self.beside.and_then(|b| b.rate(kind)).map(|c| c * unit);
        let per_unit = self.run_by_run.and_then(|r| r.per_unit(kind));
        let Some(own) = own else {
            return self;
        };
        let fraction = match per_unit {
            // The stage's work per run, in the ceiling's units.
            Some(p) => Some(own * (self.ms_median * 1e-3) / unit * p),
            None => (ceiling > 0.0).then(|| own / ceiling),
        };
        if let Some(f) = fraction.filter(|f| f.is_finite()) {
            self.roofline_kind = Some(kind.to_string());
            self.roofline_fraction = Some(f);
            self.roofline_ceiling = Some(beside.unwrap_or(ceiling));
            self.roofline_beside = beside.is_some();
        }
        self
    }

    /// Attaches free-form details.
    pub fn with_notes(mut self, notes: impl Into<String>) -> Self {
        self.notes = Some(notes.into());
        self
    }

    /// Names the variant that ran.
    pub fn with_variant(mut self, variant: impl Into<String>) -> Self {
        self.variant = Some(variant.into());
        self
    }
}

/// Holds each stage without a ceiling yet against the one its work is bound
/// by, from a roofline measured in the same run: gathers for gather-bound
/// stages, multiply-adds for the networks, streaming bandwidth for the rest.
pub fn annotate_roofline(rows: &mut [StageReport], roof: &roofline::Roofline) {
    // Networks also against the ceiling of their form: every multiply-add
    // loading its weight (`fma_bcast`).
    if let Some(bcast) = roof.rate("fma_bcast") {
        for r in rows
            .iter_mut()
            .filter(|r| r.name.starts_with("mlp") || r.name.starts_with("dense"))
        {
            if let Some(g) = r.gflops {
                let note = format!(
                    "{:.0}% of fma_bcast ({bcast:.1} GFLOP/s)",
                    g / bcast * 100.0
                );
                r.notes = Some(match r.notes.take() {
                    Some(n) => format!("{note}; {n}"),
                    None => note,
                });
            }
        }
    }
    for r in rows.iter_mut().filter(|r| r.roofline_kind.is_none()) {
        let (kind, ceiling) = if r.gathers_per_second.is_some() {
            // Each against the access form its gathers use: the lane-per-sample
            // forward and position kernels read the table through a texel
            // buffer, the others through a storage buffer.
            let lane = r
                .variant
                .as_deref()
                .is_some_and(|v| v.starts_with("LanePerSample"));
            let texel = lane && (r.name == "hash_encode_fwd" || r.name == "hash_encode_bwd_pos");
            let kind = if texel { "gather_texel" } else { "gather_ssbo" };
            (kind, roof.rate(kind).map(|g| g * roofline_unit(kind)))
        } else if r.name.starts_with("mlp") || r.name.starts_with("dense") {
            ("fma", roof.rate("fma"))
        } else if matches!(r.variant.as_deref(), Some("LanePerQuad" | "LanePerSample")) {
            // Texel reads and opaque vec4 stores, as roofline_stream_texel.
            ("stream_texel", roof.rate("stream_texel"))
        } else {
            ("stream", roof.rate("stream"))
        };
        if let Some(c) = ceiling {
            *r = r.clone().with_roofline(kind, c);
        }
    }
}

/// Runs `f` and returns its result with its wall time in milliseconds (for
/// timing the single-threaded oracles).
pub fn timed<T>(f: impl FnOnce() -> T) -> (T, f64) {
    let start = Instant::now();
    let out = f();
    (out, start.elapsed().as_secs_f64() * 1e3)
}

/// Runs `record` once untimed (measuring its wall time), `warmup` more times,
/// then `repeats` times inside a timestamp scope, and summarises.
pub fn time_stage<'a>(
    ctx: &'a Context,
    opts: &BenchOptions,
    mut record: impl FnMut(&mut Recorder<'a>) -> Result<()>,
) -> Result<Timing> {
    let start = Instant::now();
    let mut rec = ctx.recorder();
    record(&mut rec)?;
    ctx.submit(rec)?;
    let ms_first = start.elapsed().as_secs_f64() * 1e3;
    for _ in 0..opts.warmup {
        let mut rec = ctx.recorder();
        record(&mut rec)?;
        ctx.submit(rec)?;
    }
    let mut samples = Vec::with_capacity(opts.repeats);
    let mut probed = Vec::new();
    for _ in 0..opts.repeats.max(1) {
        let mut rec = ctx.recorder();
        rec.begin_scope("stage")?;
        record(&mut rec)?;
        rec.end_scope()?;
        let t = ctx.submit(rec)?;
        // Without device timestamps, fall back to nothing rather than guess.
        samples.push(t.first().map(|s| s.ms).unwrap_or(f64::NAN));
        if let Some(p) = opts.probe {
            probed.push((*samples.last().expect("just pushed"), p.run(ctx)?));
        }
    }
    samples.sort_by(|a, b| a.total_cmp(b));
    Ok(Timing {
        ms_first,
        ms_median: samples[samples.len() / 2],
        ms_min: samples[0],
        ms_max: samples[samples.len() - 1],
        beside: roofline::Beside::median(&probed.iter().map(|(_, b)| *b).collect::<Vec<_>>()),
        run_by_run: roofline::RunByRun::of(&probed),
    })
}

/// A human-readable table of stage reports.
pub fn format_table(rows: &[StageReport]) -> String {
    let opt = |v: Option<f64>| v.map(|g| format!("{g:.2}")).unwrap_or_else(|| "-".into());
    let mut s = format!(
        "{:<54} {:>8} {:>9} {:>9} {:>9} {:>9} {:>10} {:>7} {:>6} {:>9} {:>9} {:>4} {:>10} {:>12}\n",
        "stage",
        "size",
        "first ms",
        "median",
        "min",
        "max",
        "elem/s",
        "GFLOP/s",
        "GB/s",
        "max abs",
        "max rel",
        "ok",
        "oracle ms",
        "roof"
    );
    for r in rows {
        s += &format!(
            "{:<54} {:>8} {:>9.1} {:>9.3} {:>9.3} {:>9.3} {:>10.3e} {:>7} {:>6} {:>9.2e} {:>9.2e} {:>4} {:>10} {:>12}\n",
            match &r.variant {
                Some(v) => format!("{} [{v}]", r.name),
                None => r.name.clone(),
            },
            r.size,
            r.ms_first,
            r.ms_median,
            r.ms_min,
            r.ms_max,
            r.throughput,
            opt(r.gflops),
            opt(r.gbps),
            r.max_abs_err,
            r.max_rel_err,
            if r.pass { "pass" } else { "FAIL" },
            r.oracle_ms.map(|m| format!("{m:.1}")).unwrap_or_else(|| "-".into()),
            roof_cell(r)
        );
    }
    s
}

/// A ceiling's rate in a stage's unit per the roofline's unit for `kind`:
/// gathers per second per Ggather/s for gather ceilings, 1 for GFLOP/s and
/// GB/s.
fn roofline_unit(kind: &str) -> f64 {
    match kind {
        "fma" | "stream" | "stream_texel" => 1.0,
        _ => 1e9,
    }
}

/// The table's `roof` cell: the fraction and its ceiling, `*` where that
/// ceiling was measured beside the stage ([`Timing::beside`]).
fn roof_cell(r: &StageReport) -> String {
    match (&r.roofline_kind, r.roofline_fraction) {
        (Some(k), Some(f)) => format!(
            "{:.0}% {k}{}",
            f * 100.0,
            if r.roofline_beside { "*" } else { "" }
        ),
        _ => "-".into(),
    }
}

/// The stage reports as a Markdown table (for BENCHMARKS.md).
pub fn format_markdown(rows: &[StageReport]) -> String {
    let opt = |v: Option<f64>, digits: usize| {
        v.map(|g| format!("{g:.digits$}"))
            .unwrap_or_else(|| "-".into())
    };
    let mut s = String::from(
        "| stage | variant | size | first ms | median ms | min ms | max ms | GFLOP/s | GB/s | Ggather/s | max rel err | pass | oracle ms (1 core) | vs oracle | of ceiling |\n\
         |---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|\n",
    );
    for r in rows {
        s += &format!(
            "| {} | {} | {} {} | {:.1} | {:.3} | {:.3} | {:.3} | {} | {} | {} | {:.1e} | {} | {} | {} | {} |\n",
            r.name,
            r.variant.as_deref().unwrap_or("-"),
            r.size,
            r.size_unit,
            r.ms_first,
            r.ms_median,
            r.ms_min,
            r.ms_max,
            opt(r.gflops, 2),
            opt(r.gbps, 2),
            opt(r.gathers_per_second.map(|g| g * 1e-9), 3),
            r.max_rel_err,
            if r.pass { "yes" } else { "**no**" },
            opt(r.oracle_ms, 1),
            opt(r.speedup_vs_oracle, 1) + "x",
            match (r.roofline_ceiling, r.roofline_beside) {
                (Some(c), true) => {
                    let unit = roofline_unit(r.roofline_kind.as_deref().unwrap_or_default());
                    format!("{} (ceiling beside: {:.3})", roof_cell(r), c / unit)
                }
                _ => roof_cell(r),
            },
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::Spread;

    #[test]
    fn a_spread_takes_the_middle_of_its_samples() {
        let odd = Spread::of(&[5.0, 1.0, 2.0]);
        assert_eq!((odd.median, odd.min, odd.max, odd.n), (2.0, 1.0, 5.0, 3));
        // Two repeats: their mean, not the better one.
        assert_eq!(Spread::of(&[23.0, 20.0]).median, 21.5);
        assert_eq!(Spread::of(&[4.0, 1.0, 3.0, 2.0]).median, 2.5);
        assert!(Spread::of(&[]).median.is_nan());
    }
}
