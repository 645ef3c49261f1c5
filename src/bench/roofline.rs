//! `vknerf-bench roofline`: ceilings measured on the selected device, so every
//! stage can report its fraction of a ceiling measured in the same run.
//! - multiply-add rate: straight-line, branch-free multiply-add chains;
//! - streaming bandwidth: `y = a x` over storage buffers;
//! - random 8-byte gathers from a table the size of one hash-grid level
//!   (2^19 entries x 2 f32) through a storage buffer and through a buffer
//!   device address, and from shared memory (a table that fits in it).

use super::{time_stage, BenchOptions, Timing};
use crate::error::{Error, Result};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Context, PipelineDesc, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/roofline_fma.comp`.
    pub struct FmaPush { pub m: f32, pub c: f32, pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` in `glsl/roofline_stream.comp`.
    pub struct StreamPush { pub a: f32 }
}
push_constants! {
    /// Mirrors `Push` in `glsl/roofline_gather_{ssbo,shared}.comp`.
    pub struct GatherPush { pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` in `glsl/roofline_gather_bda.comp`.
    pub struct GatherBdaPush { pub table: u64, pub zero: u32, pub pad: u32 }
}

/// Entries of a hash-grid level's table (2^19), each 2 f32.
pub const LEVEL_ENTRIES: u32 = 1 << 19;

/// One measured ceiling.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Ceiling {
    /// `fma`, `stream`, `gather_ssbo`, `gather_bda`, `gather_shared`.
    pub name: String,
    /// The rate at the median time.
    pub rate: f64,
    /// Its unit: GFLOP/s, GB/s or Ggather/s.
    pub unit: String,
    /// Device timings.
    pub timing: Timing,
    /// Problem description.
    pub what: String,
}

/// All ceilings of one run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Roofline {
    /// Each ceiling, in a fixed order.
    pub ceilings: Vec<Ceiling>,
}

impl Roofline {
    /// The rate of the named ceiling.
    pub fn rate(&self, name: &str) -> Option<f64> {
        self.ceilings
            .iter()
            .find(|c| c.name == name)
            .map(|c| c.rate)
    }
}

fn ceiling(name: &str, rate: f64, unit: &str, timing: Timing, what: String) -> Ceiling {
    Ceiling {
        name: name.into(),
        rate,
        unit: unit.into(),
        timing,
        what,
    }
}

/// Times the straight-line multiply-add microkernel (16 accumulators x 64
/// rounds x (mul + add) per invocation); returns the timing and the flops of
/// one run.
pub fn measure_fma(ctx: &Context, opts: &BenchOptions) -> Result<(Timing, f64)> {
    let wg = ctx.info().max_workgroup_invocations.min(256);
    // Multiply-add: 16 accumulators x 64 rounds x (mul + add) per invocation.
    let invocations = (1u64 << 20) / opts.size_divisor.max(1) / wg as u64 * wg as u64;
    let invocations = invocations.max(wg as u64);
    let fma = ctx.create_pipeline(
        &PipelineDesc::new("roofline_fma", shaders::ROOFLINE_FMA, 1)
            .push::<FmaPush>()
            .local_size([wg, 1, 1]),
    )?;
    let y = ctx.create_buffer("roofline fma out", 4 * invocations)?;
    let push = FmaPush {
        m: 0.999,
        c: 1e-3,
        zero: 0,
    };
    let groups = (invocations / wg as u64) as u32;
    let t = time_stage(ctx, opts, |rec| {
        rec.dispatch(
            &fma,
            &[Bind::Write(&y)],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    })?;
    let check = ctx.download::<f32>(&y)?;
    if check.iter().any(|v| !v.is_finite()) {
        return Err(Error::Invalid(
            "roofline_fma produced non-finite values".into(),
        ));
    }
    Ok((t, invocations as f64 * 16.0 * 64.0 * 2.0))
}

/// Measures every ceiling.
pub fn measure(ctx: &Context, opts: &BenchOptions) -> Result<Roofline> {
    let info = ctx.info();
    let wg = info.max_workgroup_invocations.min(256);
    let mut out = Vec::new();

    let (t, flops) = measure_fma(ctx, opts)?;
    out.push(ceiling(
        "fma",
        flops / (t.ms_median * 1e-3) * 1e-9,
        "GFLOP/s",
        t,
        format!(
            "{} invocations x 2048 flop, straight-line",
            flops as u64 / 2048
        ),
    ));

    // Streaming: 2^24 floats in, 2^24 out (capped by the storage-buffer range).
    let max_floats = (info.max_storage_buffer_range / 4).min(1 << 24);
    let n = (max_floats / opts.size_divisor.max(1)) / (4 * wg as u64) * (4 * wg as u64);
    let n = n.max(4 * wg as u64);
    let stream = ctx.create_pipeline(
        &PipelineDesc::new("roofline_stream", shaders::ROOFLINE_STREAM, 2)
            .push::<StreamPush>()
            .local_size([wg, 1, 1]),
    )?;
    let x = ctx.buffer_from("roofline stream x", &vec![1.5f32; n as usize])?;
    let y = ctx.create_buffer("roofline stream y", 4 * n)?;
    let push = StreamPush { a: 2.0 };
    let groups = (n / 4 / wg as u64) as u32;
    let t = time_stage(ctx, opts, |rec| {
        rec.dispatch(
            &stream,
            &[Bind::Read(&x), Bind::Write(&y)],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    })?;
    if ctx.download::<f32>(&y)?.iter().any(|&v| v != 3.0) {
        return Err(Error::Invalid(
            "roofline_stream computed a wrong result".into(),
        ));
    }
    out.push(ceiling(
        "stream",
        8.0 * n as f64 / (t.ms_median * 1e-3) * 1e-9,
        "GB/s",
        t,
        format!("y = a x over {n} f32 (read + write)"),
    ));
    drop((stream, x, y));

    // Random gathers: 16 per invocation.
    let invocations =
        ((1u64 << 20) / opts.size_divisor.max(1) / wg as u64 * wg as u64).max(wg as u64);
    let groups = (invocations / wg as u64) as u32;
    let gathers = invocations as f64 * 16.0;
    let table: Vec<f32> = (0..2 * LEVEL_ENTRIES)
        .map(|i| (i % 97) as f32 * 0.01)
        .collect();
    let table = ctx.buffer_from("roofline gather table", &table)?;
    let y = ctx.create_buffer("roofline gather out", 8 * invocations)?;
    let spec = [(3, Spec::U32(LEVEL_ENTRIES))];
    let gpush = GatherPush { zero: 0 };
    let ssbo = ctx.create_pipeline(
        &PipelineDesc::new("roofline_gather_ssbo", shaders::ROOFLINE_GATHER_SSBO, 2)
            .push::<GatherPush>()
            .local_size([wg, 1, 1])
            .spec(&spec),
    )?;
    let t = time_stage(ctx, opts, |rec| {
        rec.dispatch(
            &ssbo,
            &[Bind::Read(&table), Bind::Write(&y)],
            bytemuck::bytes_of(&gpush),
            [groups, 1, 1],
        )
    })?;
    out.push(ceiling(
        "gather_ssbo",
        gathers / (t.ms_median * 1e-3) * 1e-9,
        "Ggather/s",
        t,
        format!("{gathers} random vec2 gathers, table 2^19 x 8 B, storage buffer"),
    ));
    let bda = ctx.create_pipeline(
        &PipelineDesc::new("roofline_gather_bda", shaders::ROOFLINE_GATHER_BDA, 1)
            .push::<GatherBdaPush>()
            .local_size([wg, 1, 1])
            .spec(&spec),
    )?;
    let push = GatherBdaPush {
        table: table.device_address(),
        zero: 0,
        pad: 0,
    };
    let t = time_stage(ctx, opts, |rec| {
        // The table is read through its address: declare nothing for it but keep
        // it alive; it is never written in this recording.
        rec.dispatch(
            &bda,
            &[Bind::Write(&y)],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    })?;
    out.push(ceiling(
        "gather_bda",
        gathers / (t.ms_median * 1e-3) * 1e-9,
        "Ggather/s",
        t,
        format!("{gathers} random vec2 gathers, table 2^19 x 8 B, buffer device address"),
    ));
    // Shared memory: the largest power-of-two table that fits in half of it.
    let half = (info.max_shared_memory / 2 / 8).max(1);
    let shared_entries = if half.is_power_of_two() {
        half
    } else {
        half.next_power_of_two() / 2
    };
    let shared_entries = shared_entries.clamp(64, 1 << 14);
    let spec_shared = [(3, Spec::U32(shared_entries))];
    let shared = ctx.create_pipeline(
        &PipelineDesc::new("roofline_gather_shared", shaders::ROOFLINE_GATHER_SHARED, 2)
            .push::<GatherPush>()
            .local_size([wg, 1, 1])
            .spec(&spec_shared),
    )?;
    let t = time_stage(ctx, opts, |rec| {
        rec.dispatch(
            &shared,
            &[Bind::Read(&table), Bind::Write(&y)],
            bytemuck::bytes_of(&gpush),
            [groups, 1, 1],
        )
    })?;
    out.push(ceiling(
        "gather_shared",
        gathers / (t.ms_median * 1e-3) * 1e-9,
        "Ggather/s",
        t,
        format!("{gathers} random vec2 gathers, table {shared_entries} x 8 B in shared memory (fill included)"),
    ));
    Ok(Roofline { ceilings: out })
}

/// A human-readable table of the ceilings.
pub fn format_table(r: &Roofline) -> String {
    let mut s = format!(
        "{:<15} {:>10} {:<10} {:>10} {:>10}  {}\n",
        "ceiling", "rate", "unit", "median ms", "first ms", "what"
    );
    for c in &r.ceilings {
        s += &format!(
            "{:<15} {:>10.3} {:<10} {:>10.3} {:>10.1}  {}\n",
            c.name, c.rate, c.unit, c.timing.ms_median, c.timing.ms_first, c.what
        );
    }
    s
}
