//! `vknerf-bench train`: the whole training step against the machine. Each
//! stage the trainer times ([`crate::nerf::stages`]) gets its useful work in
//! one step from the step's own sizes (rays, samples marched, samples
//! trained, averaged over the run) and the model's shapes, by the kernels'
//! formulas in [`super::work`]; its rate at its measured time is held
//! against ceilings measured in the same run (`fma`, the streaming rate, and
//! for the networks `fma_bcast`, the form of their multiply-adds). The sums
//! over the stages against the step's time put the gap to the hardware in
//! one number.

use super::roofline::Roofline;
use super::{work, Spread, Work};
use crate::nerf::config::ModelConfig;
use crate::nerf::run::{StepSizes, TrainReport};
use crate::nerf::stages;

/// One stage's useful work in one step.
#[derive(Debug, Clone, Copy)]
pub struct StageWork {
    /// Its flops and bytes.
    pub work: Work,
    /// Whether its arithmetic is a network's (held against `fma_bcast`
    /// too).
    pub network: bool,
}

/// The field's forward over `n` samples, by stage: the hash encoding (with
/// the scene contraction where the model contracts), the density network,
/// SH + glue, the colour network; `train`: the networks store their
/// activations for the backward.
fn field_forward(cfg: &ModelConfig, n: u64, train: bool) -> [Work; 4] {
    let mut hash = work::hash_encode(&cfg.encoding, n);
    if cfg.contraction {
        hash = hash + work::scene_contract(n);
    }
    if let (Some(d), false) = (&cfg.deformation, train) {
        // The compaction's inference warps every marched sample first
        // (a training forward has the warp's own stage).
        hash = hash + work::mlp_forward(&d.network, n, false);
    }
    [
        hash,
        work::mlp_forward(&cfg.network, n, train),
        work::sh_forward(cfg.dir_encoding.degree, n) + work::glue_forward(&cfg.glue(), n),
        work::mlp_forward(&cfg.rgb_network, n, train),
    ]
}

/// The useful work of `stage` (a name of [`crate::nerf::stages`]) in one
/// step of `sizes`, for a model `cfg` of `parameters` parameters; `None` for
/// a stage without a model (the occupancy update: upkeep rather than the
/// step's work; and names the model does not know).
pub fn stage_work(
    cfg: &ModelConfig,
    parameters: u64,
    sizes: &StepSizes,
    stage: &str,
) -> Option<StageWork> {
    let rays = sizes.rays.round() as u64;
    let marched = sizes.marched.round() as u64;
    let s = sizes.samples.round() as u64;
    let [hash, density, sh_glue, color] = field_forward(cfg, s, true);
    let other = |work| {
        Some(StageWork {
            work,
            network: false,
        })
    };
    let network = |work| {
        Some(StageWork {
            work,
            network: true,
        })
    };
    match stage {
        stages::RAY_BATCH => other(work::ray_batch(rays)),
        stages::MARCH => other(work::march(rays, marched)),
        // Inference over every marched sample, the composite of the kept
        // ones (those in front of where each ray terminates) and the
        // re-march that writes them.
        stages::COMPACTION => {
            let infer = field_forward(cfg, marched, false)
                .into_iter()
                .fold(Work::default(), |a, b| a + b);
            other(infer + work::composite_forward(s) + work::march(rays, s))
        }
        stages::APPEARANCE_EXPAND => other(work::appearance_expand(rays, s)),
        stages::ENCODE_HASH => other(hash),
        stages::DENSITY_MLP => network(density),
        stages::ENCODE_SH_GLUE => other(sh_glue),
        stages::COLOR_MLP => network(color),
        stages::COMPOSITE => other(work::composite_forward(s) + work::composite_backward(s)),
        stages::COLOR_MLP_BACKWARD => network(work::mlp_backward(&cfg.rgb_network, s)),
        stages::APPEARANCE_BACKWARD => {
            other(work::appearance_backward(cfg.appearance_dims(), rays, s))
        }
        stages::DENSITY_MLP_BACKWARD => network(
            work::glue_backward(&cfg.glue(), s, false) + work::mlp_backward(&cfg.network, s),
        ),
        stages::ENCODE_HASH_BACKWARD => other(work::hash_encode(&cfg.encoding, s)),
        stages::ADAM => other(work::adam(parameters)),
        stages::FINITE_CHECK => other(work::finite_check(parameters)),
        stages::DEFORMATION => {
            let d = cfg.deformation.as_ref()?;
            network(work::mlp_forward(&d.network, s, true))
        }
        stages::DEFORMATION_BACKWARD => {
            let d = cfg.deformation.as_ref()?;
            network(work::mlp_backward(&d.network, s))
        }
        stages::DEFORMATION_REGULARISERS => {
            let d = cfg.deformation.as_ref()?;
            let rows = 4 * d.elastic_probes as u64 + d.background_points as u64;
            network(
                work::mlp_forward(&d.network, rows, true) + work::mlp_backward(&d.network, rows),
            )
        }
        _ => None,
    }
}

/// The ceilings a step is held against, each the mean of its passes (one
/// before the timed runs, one after: on a shared machine the rates drift
/// within minutes).
#[derive(Debug, Clone, serde::Serialize)]
pub struct StepCeilings {
    /// Multiply-adds, GFLOP/s.
    pub fma: f64,
    /// Multiply-adds that each load a weight (the networks' form), GFLOP/s.
    pub fma_bcast: f64,
    /// Streaming, GB/s: the faster of `stream` and `stream_texel` (the
    /// device's streaming rate in the form that reaches it; on lavapipe the
    /// texel form).
    pub stream: f64,
    /// Which one `stream` is.
    pub stream_kind: String,
    /// The passes ([`super::roofline::measure_step`]).
    pub passes: Vec<Roofline>,
}

impl StepCeilings {
    /// From the passes (`None` without any, or where one lacks `fma`,
    /// `fma_bcast` or `stream`).
    pub fn from_passes(passes: Vec<Roofline>) -> Option<StepCeilings> {
        let mean = |name: &str| -> Option<f64> {
            let v: Option<Vec<f64>> = passes.iter().map(|p| p.rate(name)).collect();
            v.filter(|v| !v.is_empty())
                .map(|v| v.iter().sum::<f64>() / v.len() as f64)
        };
        let (fma, fma_bcast, plain) = (mean("fma")?, mean("fma_bcast")?, mean("stream")?);
        let (stream, stream_kind) = match mean("stream_texel") {
            Some(t) if t > plain => (t, "stream_texel"),
            _ => (plain, "stream"),
        };
        Some(StepCeilings {
            fma,
            fma_bcast,
            stream,
            stream_kind: stream_kind.into(),
            passes,
        })
    }
}

/// Rates of some work at a time, and their fractions of the ceilings.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Rates {
    /// Useful GFLOP/s.
    pub gflops: Option<f64>,
    /// Useful GB/s.
    pub gbps: Option<f64>,
    /// `gflops` over the `fma` ceiling.
    pub of_fma: Option<f64>,
    /// `gbps` over the streaming ceiling.
    pub of_stream: Option<f64>,
    /// `gflops` over `fma_bcast` (networks, and the whole step).
    pub of_fma_bcast: Option<f64>,
}

impl Rates {
    /// `work` done in `ms`; with `bcast`, also against `fma_bcast`.
    fn of(work: &Work, ms: f64, ceilings: Option<&StepCeilings>, bcast: bool) -> Rates {
        let secs = ms * 1e-3;
        let rate = |v: Option<f64>| v.map(|v| v / secs * 1e-9).filter(|r| r.is_finite());
        let (gflops, gbps) = (rate(work.flops), rate(work.bytes));
        let over = |r: Option<f64>, c: Option<f64>| Some(r? / c.filter(|c| *c > 0.0)?);
        Rates {
            gflops,
            gbps,
            of_fma: over(gflops, ceilings.map(|c| c.fma)),
            of_stream: over(gbps, ceilings.map(|c| c.stream)),
            of_fma_bcast: over(gflops, ceilings.filter(|_| bcast).map(|c| c.fma_bcast)),
        }
    }
}

/// One stage of the step.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StageFigures {
    /// The trainer's name for it.
    pub name: String,
    /// Device milliseconds per step (median, min and max over the runs; a
    /// stage that runs on some steps only spread over all).
    pub ms: Spread,
    /// Useful flops per step (`None`: none counted).
    pub flops: Option<f64>,
    /// Useful bytes per step.
    pub bytes: Option<f64>,
    /// Whether its arithmetic is a network's.
    pub network: bool,
    /// Its work at its median time.
    pub rates: Rates,
}

/// The whole step.
#[derive(Debug, Clone, serde::Serialize)]
pub struct WholeStep {
    /// Device milliseconds: the stages' sum per step (over the runs).
    pub device_ms: Spread,
    /// Wall milliseconds per step (host waits and read-backs included).
    pub wall_ms: Spread,
    /// Useful flops per step, over every stage with a model.
    pub flops: f64,
    /// Useful bytes per step.
    pub bytes: f64,
    /// The step's work at the median device time.
    pub device: Rates,
    /// The step's work at the median wall time.
    pub wall: Rates,
}

/// `vknerf-bench train`'s figures against the machine.
#[derive(Debug, Clone, serde::Serialize)]
pub struct StepReport {
    /// Rays per step, over the runs.
    pub rays: Spread,
    /// Samples marched per step.
    pub marched: Spread,
    /// Samples trained per step.
    pub samples: Spread,
    /// The model's parameters (Adam's work).
    pub parameters: u64,
    /// Every stage, in the order the first run reported them.
    pub stages: Vec<StageFigures>,
    /// The step as a whole.
    pub step: WholeStep,
    /// The ceilings (`None` with `--no-roofline`).
    pub ceilings: Option<StepCeilings>,
}

/// The step's figures from the timed runs of a model `cfg` with
/// `parameters` parameters.
pub fn report(
    runs: &[TrainReport],
    cfg: &ModelConfig,
    parameters: u64,
    ceilings: Option<StepCeilings>,
) -> StepReport {
    let spread =
        |f: &dyn Fn(&TrainReport) -> f64| Spread::of(&runs.iter().map(f).collect::<Vec<_>>());
    let stage_ms = |r: &TrainReport, name: &str| {
        r.stage_ms_per_step
            .iter()
            .find(|(n, _)| n == name)
            .map_or(0.0, |x| x.1)
    };
    let sizes = StepSizes {
        rays: spread(&|r| r.step_sizes.rays).median,
        marched: spread(&|r| r.step_sizes.marched).median,
        samples: spread(&|r| r.step_sizes.samples).median,
    };
    let c = ceilings.as_ref();
    let mut total = Work::default();
    let names: Vec<String> = runs
        .first()
        .map(|r| r.stage_ms_per_step.iter().map(|(n, _)| n.clone()).collect())
        .unwrap_or_default();
    let stages = names
        .into_iter()
        .map(|name| {
            let ms = spread(&|r| stage_ms(r, &name));
            let model = stage_work(cfg, parameters, &sizes, &name);
            let work = model.map(|m| m.work).unwrap_or_default();
            let network = model.is_some_and(|m| m.network);
            total = total + work;
            StageFigures {
                rates: Rates::of(&work, ms.median, c, network),
                name,
                ms,
                flops: work.flops,
                bytes: work.bytes,
                network,
            }
        })
        .collect();
    let device_ms = spread(&|r| r.stage_ms_per_step.iter().map(|s| s.1).sum());
    let wall_ms = spread(&|r| r.train_seconds * 1e3 / r.run_steps.max(1) as f64);
    StepReport {
        rays: spread(&|r| r.step_sizes.rays),
        marched: spread(&|r| r.step_sizes.marched),
        samples: spread(&|r| r.step_sizes.samples),
        parameters,
        stages,
        step: WholeStep {
            device: Rates::of(&total, device_ms.median, c, true),
            wall: Rates::of(&total, wall_ms.median, c, true),
            device_ms,
            wall_ms,
            flops: total.flops.unwrap_or(0.0),
            bytes: total.bytes.unwrap_or(0.0),
        },
        ceilings,
    }
}

/// The table's columns after the stage's name.
const COLUMNS: [&str; 8] = [
    "ms/step",
    "min",
    "max",
    "GFLOP/s",
    "GB/s",
    "of fma",
    "of stream",
    "of fma_bcast",
];

/// The table's rows: each stage's name and cells (see [`COLUMNS`]), then the
/// whole step against its device time and against its wall time.
fn rows(r: &StepReport) -> Vec<(String, Vec<String>)> {
    let num = |v: Option<f64>| v.map_or_else(|| "-".into(), |v| format!("{v:.2}"));
    let pct = |v: Option<f64>| v.map_or_else(|| "-".into(), |v| format!("{:.1}%", v * 100.0));
    let row = |name: &str, ms: &Spread, rates: &Rates| {
        let cells = vec![
            format!("{:.2}", ms.median),
            format!("{:.2}", ms.min),
            format!("{:.2}", ms.max),
            num(rates.gflops),
            num(rates.gbps),
            pct(rates.of_fma),
            pct(rates.of_stream),
            pct(rates.of_fma_bcast),
        ];
        (name.to_string(), cells)
    };
    let mut out: Vec<_> = r
        .stages
        .iter()
        .map(|st| row(&st.name, &st.ms, &st.rates))
        .collect();
    out.push(row(
        "whole step (device time)",
        &r.step.device_ms,
        &r.step.device,
    ));
    out.push(row("whole step (wall time)", &r.step.wall_ms, &r.step.wall));
    out
}

/// The report as a table: the ceilings, the step's sizes, a row a stage,
/// the whole step, its useful work.
pub fn format_table(r: &StepReport) -> String {
    let mut s = String::new();
    if let Some(c) = &r.ceilings {
        s += &format!(
            "ceilings (mean of {} passes, this run): fma {:.1} GFLOP/s, fma_bcast {:.1} GFLOP/s, \
             stream {:.2} GB/s ({})\n",
            c.passes.len(),
            c.fma,
            c.fma_bcast,
            c.stream,
            c.stream_kind
        );
    }
    s += &format!(
        "per step: {:.0} rays, {:.0} samples marched, {:.0} trained; {} parameters\n",
        r.rays.median, r.marched.median, r.samples.median, r.parameters
    );
    let width = |c: &str| c.len().max(9);
    s += &format!("{:<46}", "stage");
    for c in COLUMNS {
        s += &format!(" {c:>w$}", w = width(c));
    }
    s += "\n";
    for (name, cells) in rows(r) {
        s += &format!("{name:<46}");
        for (c, head) in cells.iter().zip(COLUMNS) {
            s += &format!(" {c:>w$}", w = width(head));
        }
        s += "\n";
    }
    s += &format!(
        "useful work per step: {:.3} GFLOP, {:.3} GB\n",
        r.step.flops * 1e-9,
        r.step.bytes * 1e-9
    );
    s
}

/// The stage table as Markdown (for BENCHMARKS.md).
pub fn format_markdown(r: &StepReport) -> String {
    let mut s = format!("| stage | {} |\n|---|", COLUMNS.join(" | "));
    s += &"---:|".repeat(COLUMNS.len());
    s += "\n";
    for (name, cells) in rows(r) {
        s += &format!("| {name} | {} |\n", cells.join(" | "));
    }
    s
}
