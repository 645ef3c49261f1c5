//! `vknerf-bench kernels`: each kernel at a stated, fixed size, timed and
//! checked against its oracle on the same inputs.

use super::{time_stage, BenchOptions, StageReport, Work};
use crate::compare::compare;
use crate::error::Result;
use crate::kernels::{adam::Adam, reduce::ReduceSum};
use crate::oracle;
use crate::oracle::adam::AdamConfig;
use crate::rng::Rng;
use crate::vk::Context;

/// Relative tolerance for elementwise kernels whose arithmetic matches the
/// oracle's operation for operation (a few f32 ulps).
pub const ELEMENTWISE_TOL: f64 = 1e-5;

/// Adam over 2^20 parameters (one step; the oracle runs the same step).
pub fn adam(ctx: &Context, opts: &BenchOptions) -> Result<StageReport> {
    let n = ((1u64 << 20) / opts.size_divisor).max(1) as usize;
    let mut rng = Rng::new(1);
    let params = rng.vec(n, -1.0, 1.0);
    let grads = rng.vec(n, -1.0, 1.0);
    let cfg = AdamConfig::default();
    let kernel = Adam::new(ctx)?;
    let p = ctx.buffer_from("params", &params)?;
    let g = ctx.buffer_from("grads", &grads)?;
    let m = ctx.create_buffer("m", 4 * n as u64)?;
    let v = ctx.create_buffer("v", 4 * n as u64)?;
    let timing = time_stage(ctx, opts, |rec| {
        kernel.record(rec, &cfg, 1, 1.0, n as u32, &p, &g, &m, &v)
    })?;
    // Check one step from a fresh state.
    ctx.upload(&p, &params)?;
    let mut rec = ctx.recorder();
    rec.fill(&m, 0);
    rec.fill(&v, 0);
    kernel.record(&mut rec, &cfg, 1, 1.0, n as u32, &p, &g, &m, &v)?;
    ctx.submit(rec)?;
    let (mut want, mut wm, mut wv) = (params.clone(), vec![0.0; n], vec![0.0; n]);
    oracle::adam::adam(&cfg, 1, 1.0, &mut want, &grads, &mut wm, &mut wv);
    let errors = [
        compare(&ctx.download::<f32>(&p)?, &want),
        compare(&ctx.download::<f32>(&m)?, &wm),
        compare(&ctx.download::<f32>(&v)?, &wv),
    ];
    // Reads params, grads, m, v; writes params, m, v.
    let work = Work {
        elements: n as u64,
        flops: Some(14.0 * n as f64),
        bytes: Some(28.0 * n as f64),
    };
    Ok(StageReport::new(
        "adam",
        "params",
        timing,
        work,
        &errors,
        ELEMENTWISE_TOL,
    ))
}

/// Sum and mean of 2^22 floats.
pub fn reduce_sum(ctx: &Context, opts: &BenchOptions) -> Result<StageReport> {
    let n = ((1u64 << 22) / opts.size_divisor).max(1) as usize;
    let x = Rng::new(2).vec(n, 0.0, 1.0);
    let kernel = ReduceSum::new(ctx, n as u64)?;
    let input = ctx.buffer_from("x", &x)?;
    let out = ctx.create_buffer("sum", 8)?;
    let timing = time_stage(ctx, opts, |rec| kernel.record(rec, &input, n as u32, &out))?;
    let got = ctx.download::<f32>(&out)?;
    let (sum, mean) = oracle::reduce::reduce_sum(&x);
    let errors = [compare(&got, &[sum, mean])];
    let work = Work {
        elements: n as u64,
        flops: Some(n as f64),
        bytes: Some(4.0 * n as f64),
    };
    // f32 tree summation of positive values: relative error grows like log2(n) ulps.
    Ok(StageReport::new(
        "reduce_sum",
        "floats",
        timing,
        work,
        &errors,
        1e-5,
    ))
}

/// Every kernel's stages, in a fixed order.
pub fn run_all(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    run_filtered(ctx, opts, None)
}

type Stage = fn(&Context, &BenchOptions) -> Result<Vec<StageReport>>;

/// The stages whose group name contains `filter` (all when `None`).
pub fn run_filtered(
    ctx: &Context,
    opts: &BenchOptions,
    filter: Option<&str>,
) -> Result<Vec<StageReport>> {
    let stages: Vec<(&str, Stage)> = vec![
        ("adam", |c, o| adam(c, o).map(|r| vec![r])),
        ("reduce_sum", |c, o| reduce_sum(c, o).map(|r| vec![r])),
    ];
    let mut rows = Vec::new();
    for (name, stage) in stages {
        if filter.is_none_or(|f| name.contains(f)) {
            rows.extend(stage(ctx, opts)?);
        }
    }
    Ok(rows)
}
