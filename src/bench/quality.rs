//! `vknerf-bench quality`: speed against accuracy. Each preset (and each hash
//! table size asked for) trains for a wall-clock budget; at fixed fractions
//! of it the clock stops while a fixed subset of held-out views is rendered
//! and scored (PSNR), so the curve is held-out PSNR against training time.
//! The device time of each stage per step is kept for the stacked bar chart.
//! Every preset trains, the dense NeRF family's included ([`new_model`]),
//! with the batch `vknerf train` would choose on the device
//! ([`ModelConfig::for_device`]) unless `batch_samples` is given.
//!
//! With `multiscale`, training and held-out views follow Mip-NeRF's
//! multiscale protocol ([`crate::data::multiscale`]): every image at full,
//! 1/2, 1/4 and 1/8 resolution; each point then also reports PSNR and SSIM
//! per scale, and its `psnr` is the average over scales.

use std::time::Instant;

use super::charts::{self, Bar, Line};
use super::Spread;
use crate::data::Dataset;
use crate::error::{Error, Result};
use crate::eval::metrics::{psnr, ssim};
use crate::nerf::config::ModelConfig;
use crate::nerf::model::{new_model, Model};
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
    /// Samples per training batch (default: each preset's, as
    /// [`ModelConfig::for_device`] adapts it).
    pub batch_samples: Option<u32>,
    /// Mip-NeRF's multiscale protocol for training and held-out views.
    pub multiscale: bool,
}

impl QualityOptions {
    /// `cfg` at the batch these options train: `batch_samples` where given
    /// (set by [`configurations`]), else what `vknerf train` picks on
    /// `ctx`'s device ([`ModelConfig::for_device`]).
    pub fn device_config(&self, cfg: ModelConfig, ctx: &Context) -> ModelConfig {
        match self.batch_samples {
            Some(_) => cfg,
            None => cfg.for_device(ctx.info()),
        }
    }
}

/// One scale's scores at one evaluation point, over its repeats.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ScalePoint {
    /// The scale (1 full resolution, 2 half, 4, 8).
    pub scale: u32,
    /// Mean PSNR over the evaluated views at this scale, dB.
    pub psnr: Spread,
    /// Mean SSIM over those views.
    pub ssim: Spread,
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
    /// Mean PSNR over the evaluated views, dB (multiscale: the average over
    /// scales of each scale's mean).
    pub psnr: Spread,
    /// Multiscale runs: each scale's scores (empty otherwise).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub scales: Vec<ScalePoint>,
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
    /// Milliseconds to render and score one held-out view at the last
    /// point, per repeat (absent in runs recorded before it was kept).
    #[serde(default)]
    pub render_ms: Option<Spread>,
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
        if base.dense.is_some() {
            if !opts.sizes.is_empty() {
                return Err(Error::Invalid(format!(
                    "--sizes sets hash table sizes; the dense preset '{preset}' has none"
                )));
            }
            out.push((preset.clone(), base));
            continue;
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

/// Each scale's (scale, mean PSNR, mean SSIM).
type ScaleMeans = Vec<(u32, f64, f64)>;

/// Each scale's PSNRs and SSIMs over repeats.
type ScaleSamples = (u32, Vec<f64>, Vec<f64>);

/// Mean PSNR of `model` over every frame of `eval`, and with several scales
/// each scale's mean PSNR and SSIM (the PSNR then their average).
fn score(model: &dyn Model, eval: &Dataset) -> Result<(f64, ScaleMeans)> {
    let mut per: Vec<(u32, f64, f64, usize)> = Vec::new();
    let several = crate::data::multiscale::scales_of(&eval.frames).len() > 1;
    for (i, f) in eval.frames.iter().enumerate() {
        let r = model.render(&f.camera, eval.background)?;
        let truth = eval.rgb_f32(i);
        let p = psnr(&r.rgb, &truth);
        let q = if several {
            ssim(&r.rgb, &truth, r.width, r.height)
        } else {
            0.0
        };
        match per.iter_mut().find(|e| e.0 == f.scale) {
            Some(e) => {
                e.1 += p;
                e.2 += q;
                e.3 += 1;
            }
            None => per.push((f.scale, p, q, 1)),
        }
    }
    per.sort_by_key(|e| e.0);
    let scales: Vec<(u32, f64, f64)> = per
        .iter()
        .map(|&(s, p, q, n)| (s, p / n as f64, q / n as f64))
        .collect();
    let mean = scales.iter().map(|s| s.1).sum::<f64>() / scales.len() as f64;
    Ok((mean, if several { scales } else { Vec::new() }))
}

/// Trains every configuration `opts` asks for ([`configurations`]) and
/// scores it at each point.
pub fn run(
    ctx: &Context,
    train: &Dataset,
    val: &Dataset,
    opts: &QualityOptions,
) -> Result<Vec<QualityRun>> {
    let configs = configurations(opts, train)?;
    run_configs(ctx, train, val, opts, configs)
}

/// Trains each of the labelled `configs` (`opts`' presets and sizes
/// unused) and scores it at each of `opts`' points.
pub fn run_configs(
    ctx: &Context,
    train: &Dataset,
    val: &Dataset,
    opts: &QualityOptions,
    configs: Vec<(String, ModelConfig)>,
) -> Result<Vec<QualityRun>> {
    if val.frames.is_empty() {
        return Err(Error::Invalid(
            "quality: the held-out split has no frames".into(),
        ));
    }
    if opts.fractions.is_empty() || opts.seconds <= 0.0 {
        return Err(Error::Invalid("quality: --seconds must be positive".into()));
    }
    if opts.fractions.windows(2).any(|w| w[0] >= w[1])
        || opts.fractions.iter().any(|&f| !(f > 0.0 && f <= 1.0))
        || opts.fractions.last() != Some(&1.0)
    {
        return Err(Error::Invalid(format!(
            "quality: --fractions {:?} must increase within (0, 1] and end at 1",
            opts.fractions
        )));
    }
    let views = view_subset(val.frames.len(), opts.eval_views);
    let mut eval = val.clone();
    eval.frames = views.iter().map(|&i| val.frames[i].clone()).collect();
    let levels = crate::data::multiscale::MULTISCALE_LEVELS;
    let (train, eval) = if opts.multiscale {
        (
            crate::data::multiscale::multiscale(train, levels)?,
            crate::data::multiscale::multiscale(&eval, levels)?,
        )
    } else {
        (train.clone(), eval)
    };
    let train = &train;
    let mut runs = Vec::new();
    for (label, cfg) in configs {
        let cfg = opts.device_config(cfg, ctx);
        let k = opts.fractions.len();
        let (mut secs, mut steps, mut psnrs) = (vec![vec![]; k], vec![vec![]; k], vec![vec![]; k]);
        let mut by_scale: Vec<Vec<ScaleSamples>> = vec![Vec::new(); k];
        let mut stage_runs: Vec<Vec<(String, f64)>> = Vec::new();
        let (mut rates, mut evals, mut render_ms) = (Vec::new(), Vec::new(), Vec::new());
        let mut parameters = 0;
        for rep in 0..opts.repeats.max(1) {
            // Building the trainer and the warm-up step compile the kernels
            // (lavapipe compiles at first dispatch): outside the clock, as
            // `vknerf train` keeps them.
            let mut trainer = new_model(ctx, train, &cfg, rep as u64)?;
            crate::nerf::run::warm_up(trainer.as_mut())?;
            parameters = trainer.parameter_count();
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
                let (p, scales) = score(trainer.as_ref(), &eval)?;
                let took = t0.elapsed().as_secs_f64();
                eval_s += took;
                if j + 1 == k {
                    render_ms.push(1e3 * took / eval.frames.len().max(1) as f64);
                }
                eprintln!("quality: {label} run {rep}: {trained:.1} s, {n_steps} steps, {p:.2} dB");
                secs[j].push(trained);
                steps[j].push(n_steps as f64);
                psnrs[j].push(p);
                for (s, p, q) in scales {
                    match by_scale[j].iter_mut().find(|e| e.0 == s) {
                        Some(e) => {
                            e.1.push(p);
                            e.2.push(q);
                        }
                        None => by_scale[j].push((s, vec![p], vec![q])),
                    }
                }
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
                    scales: by_scale[j]
                        .iter()
                        .map(|(scale, p, q)| ScalePoint {
                            scale: *scale,
                            psnr: Spread::of(p),
                            ssim: Spread::of(q),
                        })
                        .collect(),
                })
                .collect(),
            stage_ms,
            samples_per_second: Spread::of(&rates),
            eval_seconds: Spread::of(&evals),
            render_ms: Some(Spread::of(&render_ms)),
        });
    }
    Ok(runs)
}

impl QualityRun {
    /// Its held-out PSNR against training seconds (medians), as a chart line.
    pub fn curve(&self) -> Line {
        Line {
            label: self.label.clone(),
            points: self
                .points
                .iter()
                .map(|p| (p.seconds.median, p.psnr.median))
                .collect(),
        }
    }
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
    if runs
        .iter()
        .any(|r| r.points.iter().any(|p| !p.scales.is_empty()))
    {
        s += &format!(
            "\n{:<24} {:>6} {:>9}  PSNR (SSIM) per scale, median over repeats\n",
            "run", "frac", "seconds"
        );
        for r in runs {
            for p in r.points.iter().filter(|p| !p.scales.is_empty()) {
                s += &format!(
                    "{:<24} {:>6.3} {:>9.1} ",
                    r.label, p.fraction, p.seconds.median
                );
                for sc in &p.scales {
                    s += &format!(
                        " 1/{}: {:.2} ({:.4})",
                        sc.scale, sc.psnr.median, sc.ssim.median
                    );
                }
                s += &format!("  avg {:.2}\n", p.psnr.median);
            }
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
    let lines: Vec<Line> = runs.iter().map(QualityRun::curve).collect();
    let bars: Vec<Bar> = runs
        .iter()
        .map(|r| Bar {
            label: r.label.clone(),
            segments: r.stage_ms.clone(),
        })
        .collect();
    let name = |suffix: &str| charts::suffixed(stem, suffix);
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
