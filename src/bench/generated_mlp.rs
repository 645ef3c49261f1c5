//! The benchmark of the generated MLP kernels ([`crate::kernels::mlp_fast`]):
//! forward, inference and backward passes of each network at each batch size,
//! timed beside the multiply-add ceiling measured just before them and checked
//! against [`crate::oracle::mlp`] (`vknerf-bench kernels`' rows `mlp_fast ...`,
//! through [`super::kernels::mlp_generated`]).

use super::{time_stage, timed, BenchOptions, StageReport, Timing, Work};
use crate::codegen::mlp::GradVariant;
use crate::compare::compare;
use crate::error::Result;
use crate::kernels::mlp_fast::{backward_flops, forward_flops, GeneratedMlp, GradTuning};
use crate::oracle::mlp::{self as oracle, MlpConfig, OutputActivation};
use crate::rng::Rng;
use crate::vk::Context;

/// The multiply-add ceiling (the best of `glsl/roofline_fma*.comp`, as `vknerf-bench
/// roofline` measures it) in GFLOP/s, at the median and at the fastest run.
pub fn fma_ceiling(ctx: &Context, opts: &BenchOptions) -> Result<(f64, f64)> {
    let (t, flops) = super::roofline::measure_fma(ctx, opts)?;
    Ok((
        flops / (t.ms_median * 1e-3) * 1e-9,
        flops / (t.ms_min * 1e-3) * 1e-9,
    ))
}

/// Options of [`bench_generated_mlp`].
#[derive(Debug, Clone)]
pub struct MlpBenchOptions<'p> {
    /// Repeats and warm-up.
    pub bench: BenchOptions<'p>,
    /// Batch sizes (samples).
    pub batches: Vec<u32>,
    /// Networks to measure, with a name each.
    pub configs: Vec<(String, MlpConfig)>,
    /// Samples compared with the oracle (the first ones and the last one).
    pub check_samples: u32,
    /// Which weight-gradient variants to time (a device without float atomics skips `Atomic`).
    pub variants: Vec<GradVariant>,
    /// Weight-gradient tuning (`None`: [`GradTuning::for_network`]).
    pub tuning: Option<GradTuning>,
}

impl Default for MlpBenchOptions<'_> {
    fn default() -> Self {
        MlpBenchOptions {
            bench: BenchOptions::default(),
            batches: vec![1 << 16, 1 << 18],
            configs: vec![
                (
                    "density".into(),
                    MlpConfig::new(32, 64, 1, 16, OutputActivation::None),
                ),
                (
                    "colour".into(),
                    MlpConfig::new(32, 64, 2, 3, OutputActivation::Sigmoid),
                ),
            ],
            check_samples: 2048,
            variants: vec![GradVariant::Atomic, GradVariant::Partials],
            tuning: None,
        }
    }
}

/// Times the generated forward and backward passes of each network at each batch
/// size and checks them against the oracle: forward output and d_input on the
/// first `check_samples` samples and the last one of each timed batch, d_weights
/// on a separate run over the first `check_samples` samples (the oracle sums in
/// f64). Rows: `mlp_fast <net> forward`, `mlp_fast <net> backward <variant>`;
/// `ms_first` is the first submission's wall time (lavapipe's JIT compile included).
pub fn bench_generated_mlp(ctx: &Context, opts: &MlpBenchOptions) -> Result<Vec<StageReport>> {
    let mut rows = Vec::new();
    for (net, cfg) in &opts.configs {
        let tuning = opts
            .tuning
            .unwrap_or_else(|| GradTuning::for_network(ctx, Some(cfg)));
        let mut mlp = GeneratedMlp::with_tuning(ctx, cfg, tuning)?;
        let max_n = opts.batches.iter().copied().max().unwrap_or(1);
        mlp.reserve(ctx, max_n)?;
        let jit = mlp.first_dispatch_times(ctx)?;
        let compile: Vec<String> = mlp
            .compile_info()
            .iter()
            .map(|c| format!("{} {} {:.0} ms", c.name, c.source, c.shaderc_ms))
            .chain(
                jit.iter()
                    .map(|(k, ms)| format!("first dispatch of {k}: {ms:.0} ms")),
            )
            .collect();
        let mut rng = Rng::new(0x5eed ^ cfg.n_params() as u64);
        let weights = cfg.init_params(&mut rng);
        let w_buf = ctx.buffer_from("bench weights", &weights)?;
        for &n in &opts.batches {
            let (ni, no) = (cfg.n_input as usize, cfg.n_output as usize);
            let x = rng.vec(n as usize * ni, -1.0, 1.0);
            let dy = rng.vec(n as usize * no, -1.0, 1.0);
            let x_buf = ctx.buffer_from("bench input", &x)?;
            let dy_buf = ctx.buffer_from("bench d_output", &dy)?;
            let y_buf = ctx.create_buffer("bench output", n as u64 * no as u64 * 4)?;
            let a_buf = ctx.create_buffer(
                "bench activations",
                cfg.activations_len(n as usize) as u64 * 4,
            )?;
            let dx_buf = ctx.create_buffer("bench d_input", n as u64 * ni as u64 * 4)?;
            let dw_buf = ctx.create_buffer("bench d_weights", cfg.n_params() as u64 * 4)?;
            let ceiling = fma_ceiling(ctx, &opts.bench)?;
            let t = time_stage(ctx, &opts.bench, |rec| {
                mlp.record_forward(rec, &x_buf, &w_buf, &y_buf, Some(&a_buf), n)
            })?;
            let pct = |t: &Timing, flops: f64, ceiling: (f64, f64)| {
                format!(
                    "fma ceiling {:.1} GFLOP/s (fastest {:.1}) just before: median {:.0}%, fastest {:.0}% of it",
                    ceiling.0,
                    ceiling.1,
                    flops / (t.ms_median * 1e-3) * 1e-9 / ceiling.0 * 100.0,
                    flops / (t.ms_min * 1e-3) * 1e-9 / ceiling.1 * 100.0
                )
            };
            let fwd_pct = pct(&t, forward_flops(cfg, n as u64), ceiling);
            // Oracle on a subset: the first samples and the last one.
            let m = (opts.check_samples.min(n)) as usize;
            let mut idx: Vec<usize> = (0..m).collect();
            if *idx.last().unwrap() != n as usize - 1 {
                idx.push(n as usize - 1);
            }
            let sub_x = rows_at(&x, &idx, ni);
            let sub_dy = rows_at(&dy, &idx, no);
            let ((want_y, want_a), oracle_fwd_ms) =
                timed(|| oracle::mlp_forward(cfg, &weights, &sub_x, idx.len()));
            // The oracle runs on the checked subset; its time is scaled to the
            // whole batch (it is linear in the samples).
            let scale = n as f64 / idx.len() as f64;
            let got_y = ctx.download::<f32>(&y_buf)?;
            let got_y = rows_at(&got_y, &idx, no);
            let fwd_err = [compare(&got_y, &want_y)];
            rows.push(
                StageReport::new(
                    &format!("mlp_fast {net} forward"),
                    "samples",
                    t,
                    Work {
                        elements: n as u64,
                        flops: Some(forward_flops(cfg, n as u64)),
                        bytes: None,
                    },
                    &fwd_err,
                    1e-5,
                )
                .with_roofline("fma", ceiling.0)
                .with_oracle_ms(oracle_fwd_ms * scale)
                .with_notes(format!("{fwd_pct}; {}", compile.join(", "))),
            );
            // Inference (no activations stored): the same arithmetic, fewer stores.
            let ceiling = fma_ceiling(ctx, &opts.bench)?;
            let yi_buf = ctx.create_buffer("bench output (inference)", n as u64 * no as u64 * 4)?;
            let t = time_stage(ctx, &opts.bench, |rec| {
                mlp.record_forward(rec, &x_buf, &w_buf, &yi_buf, None, n)
            })?;
            let got_yi = ctx.download::<f32>(&yi_buf)?;
            let got_yi = rows_at(&got_yi, &idx, no);
            rows.push(
                StageReport::new(
                    &format!("mlp_fast {net} inference"),
                    "samples",
                    t,
                    Work {
                        elements: n as u64,
                        flops: Some(forward_flops(cfg, n as u64)),
                        bytes: None,
                    },
                    &[compare(&got_yi, &want_y)],
                    1e-5,
                )
                .with_roofline("fma", ceiling.0)
                .with_oracle_ms(oracle_fwd_ms * scale)
                .with_notes(pct(&t, forward_flops(cfg, n as u64), ceiling)),
            );
            drop(yi_buf);
            let ((want_dx, _), oracle_bwd_ms) = timed(|| {
                oracle::mlp_backward(cfg, &weights, &sub_x, &want_a, &want_y, &sub_dy, idx.len())
            });
            for &variant in &opts.variants {
                if mlp.set_grad_variant(variant).is_err() {
                    continue;
                }
                let ceiling = fma_ceiling(ctx, &opts.bench)?;
                let t = time_stage(ctx, &opts.bench, |rec| {
                    mlp.record_backward(
                        rec, &x_buf, &w_buf, &a_buf, &y_buf, &dy_buf, &dx_buf, &dw_buf, n,
                    )
                })?;
                let bwd_pct = pct(&t, backward_flops(cfg, n as u64), ceiling);
                // The weight-gradient half alone (from the deltas just stored).
                let t_dw = time_stage(ctx, &opts.bench, |rec| {
                    mlp.record_weight_grad(rec, &x_buf, &a_buf, &dw_buf, n)
                })?;
                let got_dx = ctx.download::<f32>(&dx_buf)?;
                let got_dx = rows_at(&got_dx, &idx, ni);
                // d_weights on a batch of the first m samples alone.
                let m32 = m as u32;
                let mut rec = ctx.recorder();
                rec.fill(&dw_buf, 0);
                mlp.record_forward(&mut rec, &x_buf, &w_buf, &y_buf, Some(&a_buf), m32)?;
                mlp.record_backward(
                    &mut rec, &x_buf, &w_buf, &a_buf, &y_buf, &dy_buf, &dx_buf, &dw_buf, m32,
                )?;
                ctx.submit(rec)?;
                let (_, want_dw) = oracle::mlp_backward(
                    cfg,
                    &weights,
                    &x[..m * ni],
                    &want_a_prefix(cfg, &weights, &x, m),
                    &oracle::mlp_forward(cfg, &weights, &x[..m * ni], m).0,
                    &dy[..m * no],
                    m,
                );
                let got_dw = ctx.download::<f32>(&dw_buf)?;
                let (groups, tiles) = mlp.grad_grid(n);
                let errs = [compare(&got_dx, &want_dx), compare(&got_dw, &want_dw)];
                rows.push(
                    StageReport::new(
                        &format!("mlp_fast {net} backward"),
                        "samples",
                        t,
                        Work {
                            elements: n as u64,
                            flops: Some(backward_flops(cfg, n as u64)),
                            bytes: None,
                        },
                        &errs,
                        1e-4,
                    )
                    .with_variant(format!("{variant:?}"))
                    .with_roofline("fma", ceiling.0)
                    .with_oracle_ms(oracle_bwd_ms * scale)
                    .with_notes(format!(
                        "{} dW kernels, {groups} groups x {tiles} samples/lane; {bwd_pct}",
                        mlp.weight_grad_kernels()
                    )),
                );
                if mlp.is_fused() {
                    continue;
                }
                rows.push(
                    StageReport::new(
                        &format!("mlp_fast {net} dW only"),
                        "samples",
                        t_dw,
                        Work {
                            elements: n as u64,
                            flops: Some(forward_flops(cfg, n as u64)),
                            bytes: None,
                        },
                        &errs[1..],
                        1e-4,
                    )
                    .with_variant(format!("{variant:?}")),
                );
            }
        }
    }
    Ok(rows)
}

fn want_a_prefix(cfg: &MlpConfig, weights: &[f32], x: &[f32], m: usize) -> Vec<f32> {
    oracle::mlp_forward(cfg, weights, &x[..m * cfg.n_input as usize], m).1
}

/// The rows `idx` of `data` (`[_, width]`), in that order.
fn rows_at(data: &[f32], idx: &[usize], width: usize) -> Vec<f32> {
    idx.iter()
        .flat_map(|&s| data[s * width..(s + 1) * width].to_vec())
        .collect()
}
