//! `vknerf-bench quality`: speed against accuracy. Each preset (and each hash
//! table size asked for) trains for a wall-clock budget; at fixed fractions
//! of it the clock stops while a fixed subset of held-out views is rendered
//! and scored (PSNR), so the curve is held-out PSNR against training time.
//! The device time of each stage per step is kept for the stacked bar chart.

use std::time::Instant;

use super::charts::{self, Bar, Line};
use super::Spread;
use crate::data::Dataset;
use crate::error::{Error, Result};
use crate::eval::metrics::psnr;
use crate::nerf::config::ModelConfig;
use crate::nerf::trainer::Trainer;
use crate::vk::Context;

/// What to train and when to evaluate.
#[derive(Debug, Clone)]
pub struct QualityOptions {
    /// Presets (`ModelConfig::PRESETS`).
    pub presets: Vec<String>,
    /// log2 hash table sizes to try (empty: each preset's own).
    pub sizes: Vec<u32>,
    /// Training seconds per run.
    pub seconds: f64,
    /// Fractions of `seconds` at which to evaluate, increasing, ending at 1.
    pub fractions: Vec<f64>,
    /// Held-out views scored at each point (evenly spaced over the split).
    pub eval_views: usize,
    /// Runs per configuration (seeds 0, 1, ...): median, min and max reported.
    pub repeats: usize,
    /// Samples per training batch (default: each preset's).
    pub batch_samples: Option<u32>,
}

/// One evaluation point of one configuration, over its repeats.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct QualityPoint {
    /// Fraction of the budget.
    pub fraction: f64,
    /// Training seconds when evaluated (clock paused for the evaluation).
    pub seconds: Spread,
    /// Steps taken by then.
    pub steps: Spread,
    /// Mean PSNR over the evaluated views, dB.
    pub psnr: Spread,
}

/// One configuration's curve and profile.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct QualityRun {
    /// Legend label, e.g. `instant_ngp T=2^17`.
    pub label: String,
    /// Preset name.
    pub preset: String,
    /// log2 of the hash table size.
    pub log2_hashmap_size: u32,
    /// Trainable parameters.
    pub parameters: u64,
    /// The curve.
    pub points: Vec<QualityPoint>,
    /// Mean device (or, for the occupancy update, wall) ms per step by stage,
    /// median over repeats.
    pub stage_ms: Vec<(String, f64)>,
    /// Samples per second of training, over repeats.
    pub samples_per_second: Spread,
    /// Seconds spent evaluating (not counted in the curve), per repeat.
    pub eval_seconds: Spread,
}

/// The configurations `opts` asks for, sized to `train`'s images
/// ([`ModelConfig::preset_for`]), with their labels.
pub fn configurations(
    opts: &QualityOptions,
    train: &Dataset,
) -> Result<Vec<(String, ModelConfig)>> {
    let mut out = Vec::new();
    for preset in &opts.presets {
        let mut base = ModelConfig::preset_for(preset, train)?;
        if let Some(b) = opts.batch_samples {
            base.batch_samples = b;
        }
        if opts.sizes.is_empty() {
            let t = base.encoding.log2_hashmap_size;
            out.push((format!("{preset} T=2^{t}"), base));
            continue;
        }
        for &t in &opts.sizes {
            let mut cfg = base.clone();
            cfg.encoding.log2_hashmap_size = t;
            cfg.validate().map_err(|e| {
                Error::Invalid(format!(
                    "--sizes {t}: {e} (log2 hash table sizes, e.g. 14,16,19)"
                ))
            })?;
            out.push((format!("{preset} T=2^{t}"), cfg));
        }
    }
    Ok(out)
}

/// Indices of `n` views spread over `len`.
fn view_subset(len: usize, n: usize) -> Vec<usize> {
    let n = n.clamp(1, len.max(1));
    (0..n).map(|i| i * len / n).collect()
}

/// Mean PSNR of `trainer` over `views` of `val`.
fn score(trainer: &Trainer<'_>, val: &Dataset, views: &[usize]) -> Result<f64> {
    let mut sum = 0.0;
    for &i in views {
        let r = trainer.render(&val.frames[i].camera, val.background)?;
        sum += psnr(&r.rgb, &val.rgb_f32(i));
    }
    Ok(sum / views.len() as f64)
}

/// Trains every configuration and scores it at each point.
pub fn run(
    ctx: &Context,
    train: &Dataset,
    val: &Dataset,
    opts: &QualityOptions,
) -> Result<Vec<QualityRun>> {
    if val.frames.is_empty() {
        return Err(Error::Invalid(
            "quality: the held-out split has no frames".into(),
        ));
    }
    if opts.fractions.is_empty() || opts.seconds <= 0.0 {
        return Err(Error::Invalid("quality: --seconds must be positive".into()));
    }
    let views = view_subset(val.frames.len(), opts.eval_views);
    let mut runs = Vec::new();
    for (label, cfg) in configurations(opts, train)? {
        let k = opts.fractions.len();
        let (mut secs, mut steps, mut psnrs) = (vec![vec![]; k], vec![vec![]; k], vec![vec![]; k]);
        let mut stage_runs: Vec<Vec<(String, f64)>> = Vec::new();
        let (mut rates, mut evals) = (Vec::new(), Vec::new());
        let mut parameters = 0;
        for rep in 0..opts.repeats.max(1) {
            // Building the trainer compiles the kernels: outside the clock.
            let mut trainer = Trainer::new(ctx, train, &cfg, rep as u64)?;
            parameters = trainer.field.parameter_count();
            let (mut trained, mut eval_s) = (0.0f64, 0.0f64);
            let (mut n_steps, mut samples) = (0u32, 0u64);
            let mut sums: Vec<(String, f64)> = Vec::new();
            for (j, &f) in opts.fractions.iter().enumerate() {
                let until = f * opts.seconds;
                let start = Instant::now();
                let base = trained;
                while trained < until {
                    let st = trainer.step(false)?;
                    n_steps += 1;
                    samples += st.samples as u64;
                    for t in &st.stages {
                        match sums.iter_mut().find(|(n, _)| *n == t.name) {
                            Some(e) => e.1 += t.ms,
                            None => sums.push((t.name.clone(), t.ms)),
                        }
                    }
                    trained = base + start.elapsed().as_secs_f64();
                }
                let t0 = Instant::now();
                let p = score(&trainer, val, &views)?;
                eval_s += t0.elapsed().as_secs_f64();
                eprintln!("quality: {label} run {rep}: {trained:.1} s, {n_steps} steps, {p:.2} dB");
                secs[j].push(trained);
                steps[j].push(n_steps as f64);
                psnrs[j].push(p);
            }
            rates.push(samples as f64 / trained.max(1e-9));
            evals.push(eval_s);
            stage_runs.push(
                sums.into_iter()
                    .map(|(n, ms)| (n, ms / n_steps.max(1) as f64))
                    .collect(),
            );
        }
        let stage_ms = stage_runs[0]
            .iter()
            .map(|(name, _)| {
                let v: Vec<f64> = stage_runs
                    .iter()
                    .map(|r| r.iter().find(|s| &s.0 == name).map_or(0.0, |s| s.1))
                    .collect();
                (name.clone(), Spread::of(&v).median)
            })
            .collect();
        runs.push(QualityRun {
            label,
            preset: cfg.preset.clone(),
            log2_hashmap_size: cfg.encoding.log2_hashmap_size,
            parameters,
            points: (0..k)
                .map(|j| QualityPoint {
                    fraction: opts.fractions[j],
                    seconds: Spread::of(&secs[j]),
                    steps: Spread::of(&steps[j]),
                    psnr: Spread::of(&psnrs[j]),
                })
                .collect(),
            stage_ms,
            samples_per_second: Spread::of(&rates),
            eval_seconds: Spread::of(&evals),
        });
    }
    Ok(runs)
}

/// A human-readable table: PSNR at each point, then stage times.
pub fn format_table(runs: &[QualityRun]) -> String {
    let mut s = format!(
        "{:<24} {:>9} {:>6} {:>9} {:>8} {:>10} {:>10} {:>10}\n",
        "run", "params", "frac", "seconds", "steps", "PSNR med", "min", "max"
    );
    for r in runs {
        for p in &r.points {
            s += &format!(
                "{:<24} {:>9} {:>6.3} {:>9.1} {:>8.0} {:>10.2} {:>10.2} {:>10.2}\n",
                r.label,
                r.parameters,
                p.fraction,
                p.seconds.median,
                p.steps.median,
                p.psnr.median,
                p.psnr.min,
                p.psnr.max
            );
        }
    }
    s += &format!("\n{:<24} {:<36} {:>10}\n", "run", "stage", "ms/step");
    for r in runs {
        for (name, ms) in &r.stage_ms {
            s += &format!("{:<24} {:<36} {:>10.2}\n", r.label, name, ms);
        }
        s += &format!(
            "{:<24} {:<36} {:>10.0}\n",
            r.label, "samples/s (median)", r.samples_per_second.median
        );
    }
    s
}

/// Writes `stem_psnr_time.{png,svg}` and `stem_stages.{png,svg}`.
pub fn write_charts(
    stem: &std::path::Path,
    title: &str,
    runs: &[QualityRun],
) -> Result<Vec<std::path::PathBuf>> {
    let lines: Vec<Line> = runs
        .iter()
        .map(|r| Line {
            label: r.label.clone(),
            points: r
                .points
                .iter()
                .map(|p| (p.seconds.median, p.psnr.median))
                .collect(),
        })
        .collect();
    let bars: Vec<Bar> = runs
        .iter()
        .map(|r| Bar {
            label: r.label.clone(),
            segments: r.stage_ms.clone(),
        })
        .collect();
    let name = |suffix: &str| {
        let file = format!(
            "{}_{suffix}",
            stem.file_name()
                .map(|f| f.to_string_lossy())
                .unwrap_or_default()
        );
        stem.with_file_name(file)
    };
    let (a, b) = charts::psnr_chart(
        &name("psnr_time"),
        &format!("{title}: held-out PSNR against training time"),
        &lines,
    )?;
    let (c, d) = charts::stage_chart(
        &name("stages"),
        &format!("{title}: device time per training step by stage"),
        &bars,
    )?;
    Ok(vec![a, b, c, d])
}
