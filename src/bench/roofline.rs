//! `vknerf-bench roofline`: ceilings measured on the selected device, so every
//! stage can report its fraction of a ceiling measured in the same run.
//! - multiply-add rate: straight-line, branch-free multiply-add chains; and
//!   the same with one weight load per multiply-add (`fma_bcast`,
//!   `fma_bcast_based`: the form of the generated MLPs' hot loops, where every
//!   weight is a broadcast load at a literal offset);
//! - streaming bandwidth: `y = a x` over storage buffers (`stream`), and with
//!   `x` read as 4-float texels and `y` stored through the opaque shuffle
//!   (`stream_texel`: the form of the lane kernels for CPU drivers);
//! - random 8-byte gathers from a table the size of one hash-grid level
//!   (2^19 entries x 2 f32) through a storage buffer, a buffer device address
//!   and a uniform texel buffer (R32G32_SFLOAT; capped at
//!   `maxTexelBufferElements`), and from tables that fit a uniform buffer
//!   (`maxUniformBufferRange`) and shared memory.
//!
//! Every gather kernel sums 16 entries at pseudo-random indices per
//! invocation, straight-line; the sums are checked against the same sums on
//! the CPU.

use super::{time_stage, BenchOptions, Timing};
use crate::error::{Error, Result};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Spec};
use ash::vk::Format;

push_constants! {
    /// Mirrors `Push` in `glsl/roofline_fma.comp`.
    pub struct FmaPush { pub m: f32, pub c: f32, pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` of [`fma_bcast_source`].
    pub struct FmaBcastPush { pub w: u64, pub zero: u32, pub pad: u32 }
}
push_constants! {
    /// Mirrors `Push` in `glsl/roofline_stream.comp`.
    pub struct StreamPush { pub a: f32 }
}
push_constants! {
    /// Mirrors `Push` in `glsl/roofline_stream_texel.comp`.
    pub struct StreamTexelPush { pub a: f32, pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` in `glsl/roofline_gather_{ssbo,texel,ubo,shared}.comp`.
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
    /// `fma`, `fma_bcast`, `fma_bcast_based`, `stream`, `stream_texel`, `gather_ssbo`, `gather_bda`, `gather_texel`,
    /// `gather_ubo`, `gather_shared`.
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

/// The multiply-add microkernels: (name, SPIR-V, accumulators, rounds). How
/// many independent accumulators reach the peak depends on the CPU's vector
/// registers (16 accumulators spill on a 16-register AVX2 core), so all are
/// timed and the best is the ceiling.
const FMA_VARIANTS: [(&str, &[u8], u32, u32); 3] = [
    ("roofline_fma8", shaders::ROOFLINE_FMA8, 8, 512),
    ("roofline_fma12", shaders::ROOFLINE_FMA12, 12, 341),
    ("roofline_fma", shaders::ROOFLINE_FMA, 16, 256),
];

/// Entry `j` of the gather table (as uploaded: float `i` is `(i % 97) / 100`).
fn table_entry(j: u32) -> [f32; 2] {
    let f = |i: u32| (i % 97) as f32 * 0.01;
    [f(2 * j), f(2 * j + 1)]
}

/// `roofline_hash` of `glsl/common/roofline.glsl`.
fn roofline_hash(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

/// Checks a gather kernel's output: invocation `i` wrote the sum of the 16
/// entries `glsl/common/roofline_gather.glsl` picks from a table of `entries`.
fn check_gathers(ctx: &Context, name: &str, y: &crate::vk::Buffer, entries: u32) -> Result<()> {
    let got = ctx.download::<[f32; 2]>(y)?;
    for (i, g) in got.iter().enumerate() {
        let mut h = roofline_hash(i as u32);
        let mut acc = [0f32; 2];
        for _ in 0..16 {
            h = h.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let e = table_entry((h >> 7) & (entries - 1));
            acc = [acc[0] + e[0], acc[1] + e[1]];
        }
        if (0..2).any(|k| (g[k] - acc[k]).abs() > 1e-5 * acc[k].abs().max(1.0)) {
            return Err(Error::Invalid(format!(
                "{name} computed a wrong sum at invocation {i}: {g:?}, expected {acc:?}"
            )));
        }
    }
    Ok(())
}

/// The largest power of two not above `n` (0 for 0).
fn pow2_floor(n: u64) -> u64 {
    if n == 0 {
        0
    } else {
        1 << (63 - n.leading_zeros())
    }
}

/// Times the straight-line multiply-add microkernels (8, 12 and 16
/// independent accumulators, each about 8192 flop per invocation) and returns
/// the fastest: its timing, the flops of one run and its accumulator count.
pub fn measure_fma(ctx: &Context, opts: &BenchOptions) -> Result<(Timing, f64)> {
    measure_fma_variants(ctx, opts).map(|(t, f, _)| (t, f))
}

/// The fastest multiply-add variant's timing and flops per run, and every
/// variant's rate in GFLOP/s by accumulator count.
pub type FmaVariants = (Timing, f64, Vec<(u32, f64)>);

/// [`measure_fma`], also returning every variant's rate in GFLOP/s, by
/// accumulator count.
pub fn measure_fma_variants(ctx: &Context, opts: &BenchOptions) -> Result<FmaVariants> {
    let wg = ctx.info().max_workgroup_invocations.min(256);
    let invocations = invocations(1 << 18, opts, wg);
    let y = ctx.create_buffer("roofline fma out", 4 * invocations)?;
    let best = fastest_fma(ctx, opts, &y)?;
    Ok((best.timing, best.flops, best.rates))
}

/// The fastest multiply-add variant, ready to run again.
struct FastestFma {
    pipeline: Pipeline,
    groups: u32,
    timing: Timing,
    flops: f64,
    rates: Vec<(u32, f64)>,
}

/// Times every multiply-add variant writing to `y` (one f32 per invocation,
/// a whole number of workgroups), checks each one's output is finite and
/// keeps the fastest.
fn fastest_fma(ctx: &Context, opts: &BenchOptions, y: &Buffer) -> Result<FastestFma> {
    // A ceiling's own runs need no probe beside them.
    let opts = &BenchOptions {
        probe: None,
        ..*opts
    };
    let wg = ctx.info().max_workgroup_invocations.min(256);
    let invocations = y.size() / 4;
    let groups = (invocations / wg as u64) as u32;
    let mut best: Option<FastestFma> = None;
    let mut rates = Vec::new();
    for (name, spirv, acc, rounds) in FMA_VARIANTS {
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new(name, spirv, 1)
                .push::<FmaPush>()
                .local_size([wg, 1, 1]),
        )?;
        let t = time_stage(ctx, opts, |rec| {
            rec.dispatch(
                &pipeline,
                &[Bind::Write(y)],
                bytemuck::bytes_of(&FMA_PUSH),
                [groups, 1, 1],
            )
        })?;
        let check = ctx.download::<f32>(y)?;
        if check.iter().any(|v| !v.is_finite()) {
            return Err(Error::Invalid(format!("{name} produced non-finite values")));
        }
        let flops = invocations as f64 * (acc * rounds * 2) as f64;
        let rate = flops / t.ms_median;
        rates.push((acc, rate * 1e-6));
        if best
            .as_ref()
            .is_none_or(|b| rate > b.flops / b.timing.ms_median)
        {
            best = Some(FastestFma {
                pipeline,
                groups,
                timing: t,
                flops,
                rates: Vec::new(),
            });
        }
    }
    let mut best = best.expect("at least one variant");
    best.rates = rates;
    Ok(best)
}

/// `base` invocations divided by the options' size divisor, a whole number of
/// workgroups of `wg` (at least one).
fn invocations(base: u64, opts: &BenchOptions, wg: u32) -> u64 {
    (base / opts.size_divisor.max(1) / wg as u64 * wg as u64).max(wg as u64)
}

/// Accumulators and rounds of [`fma_bcast_source`]: 12 x 341 weights (16 KiB,
/// in L1), 8184 flop per invocation like the `fma` kernels.
const BCAST_ACC: usize = 12;
const BCAST_ROUNDS: usize = 341;

/// GLSL of the broadcast-weight multiply-add microkernel: `a_k += w[j] * x_r`
/// over [`BCAST_ACC`] accumulators, every `w[j]` a distinct weight read
/// through a buffer reference at a literal offset (on lavapipe a scalar load
/// and a broadcast), straight-line. With `based`, through one base pointer per
/// `mlp_codegen::BASE_SPAN` weights (`mlp_codegen::based_weights`), as the
/// generated MLPs do on CPU devices. Bindings: 0 out `[invocations]` f32,
/// 1 the weights (read by address). Generated rather than written out: 4092
/// distinct offsets.
pub fn fma_bcast_source(based: bool) -> String {
    use crate::codegen::mlp::{HEADER, REFS};
    use std::fmt::Write as _;
    let mut s = format!("{HEADER}#include \"opaque.glsl\"\n{REFS}");
    s.push_str(
        "layout(std430, set = 0, binding = 0) writeonly buffer Out { float y[]; };
layout(std430, set = 0, binding = 1) readonly buffer W { float unused_w[]; };
layout(push_constant) uniform Push { uint64_t w; uint zero; uint pad; } pc;
void main() {
    uint i = gl_GlobalInvocationID.x;
    F w = F(pc.w);
",
    );
    for r in 0..4 {
        let _ = writeln!(s, "    float x{r} = float((i + {r}u) & 1023u) * 1e-3;");
    }
    for k in 0..BCAST_ACC {
        let _ = writeln!(s, "    float a{k} = x{} + {k}.0;", k % 4);
    }
    let mut weight = crate::codegen::mlp::pointer_weights(based);
    for r in 0..BCAST_ROUNDS {
        for k in 0..BCAST_ACC {
            let j = r * BCAST_ACC + k;
            let w = weight(&mut s, j);
            let _ = writeln!(s, "    a{k} += {w} * x{};", r % 4);
        }
    }
    let sum: Vec<String> = (0..BCAST_ACC).map(|k| format!("a{k}")).collect();
    let _ = writeln!(
        s,
        "    y[i] = opaque_store_value({}, pc.zero);\n}}",
        sum.join(" + ")
    );
    s
}

/// Times the broadcast-weight multiply-add microkernel ([`fma_bcast_source`])
/// and checks a few invocations' results against the same sums on the CPU.
fn measure_fma_bcast(ctx: &Context, opts: &BenchOptions, based: bool) -> Result<Ceiling> {
    let name = if based {
        "fma_bcast_based"
    } else {
        "fma_bcast"
    };
    let (spirv, _, _) = crate::codegen::compile::compile_glsl(name, &fma_bcast_source(based))?;
    let wg = ctx.info().max_workgroup_invocations.min(256);
    let invocations = invocations(1 << 18, opts, wg);
    let pipeline = ctx.create_pipeline(
        &PipelineDesc::new(name, &spirv, 2)
            .push::<FmaBcastPush>()
            .local_size([wg, 1, 1]),
    )?;
    let n_w = BCAST_ACC * BCAST_ROUNDS;
    let weights: Vec<f32> = (0..n_w).map(|j| ((j * 37) % 101) as f32 * 1e-4).collect();
    let w = ctx.buffer_from("roofline fma_bcast weights", &weights)?;
    let y = ctx.create_buffer("roofline fma_bcast out", 4 * invocations)?;
    let push = FmaBcastPush {
        w: w.device_address(),
        zero: 0,
        pad: 0,
    };
    let t = time_stage(ctx, opts, |rec| {
        rec.dispatch(
            &pipeline,
            &[Bind::Write(&y), Bind::Read(&w)],
            bytemuck::bytes_of(&push),
            [(invocations / wg as u64) as u32, 1, 1],
        )
    })?;
    let got = ctx.download::<f32>(&y)?;
    for i in [0usize, 1, 1000, invocations as usize - 1] {
        let x: Vec<f32> = (0..4)
            .map(|r| ((i as u32 + r) & 1023) as f32 * 1e-3)
            .collect();
        let mut a: Vec<f32> = (0..BCAST_ACC).map(|k| x[k % 4] + k as f32).collect();
        for r in 0..BCAST_ROUNDS {
            for (k, acc) in a.iter_mut().enumerate() {
                *acc += weights[r * BCAST_ACC + k] * x[r % 4];
            }
        }
        let want = a.iter().fold(0.0f32, |s, v| s + v);
        if (got[i] - want).abs() > 1e-4 * want.abs().max(1.0) {
            return Err(Error::Invalid(format!(
                "roofline_{name} computed {} at invocation {i}, expected {want}",
                got[i]
            )));
        }
    }
    let flops = invocations as f64 * (2 * n_w) as f64;
    Ok(ceiling(
        name,
        flops / (t.ms_median * 1e-3) * 1e-9,
        "GFLOP/s",
        t,
        format!(
            "{:.0} Mflop, straight-line, {BCAST_ACC} accumulators, one weight broadcast load per \
             multiply-add ({})",
            flops * 1e-6,
            if based {
                format!(
                    "a base pointer per {} weights: 1-byte displacements",
                    crate::codegen::mlp::BASE_SPAN
                )
            } else {
                "one weight pointer: 4-byte displacements".to_string()
            }
        ),
    ))
}

/// Times one gather microkernel (`pipeline` with `binds` and `push`, over
/// `groups` workgroups), checks its output `y` (a table of `entries`), and
/// returns its rate as the ceiling `name`.
fn gather_ceiling<'a>(
    ctx: &'a Context,
    opts: &BenchOptions,
    name: &str,
    (pipeline, binds, push, groups): (&'a Pipeline, &[Bind<'a>], &[u8], u32),
    (y, entries, gathers): (&crate::vk::Buffer, u32, f64),
    what: String,
) -> Result<Ceiling> {
    let t = time_stage(ctx, opts, |rec| {
        rec.dispatch(pipeline, binds, push, [groups, 1, 1])
    })?;
    check_gathers(ctx, &format!("roofline_{name}"), y, entries)?;
    Ok(ceiling(
        name,
        gathers / (t.ms_median * 1e-3) * 1e-9,
        "Ggather/s",
        t,
        what,
    ))
}

/// Floats the streaming ceilings move each way: 2^24, capped by the
/// storage-buffer range, divided by the size divisor, a multiple of four
/// workgroups of `wg`.
fn stream_floats(ctx: &Context, opts: &BenchOptions, wg: u32) -> u64 {
    let max_floats = (ctx.info().max_storage_buffer_range / 4).min(1 << 24);
    let n = (max_floats / opts.size_divisor.max(1)) / (4 * wg as u64) * (4 * wg as u64);
    n.max(4 * wg as u64)
}

/// The `stream_texel` ceiling's pipeline.
fn stream_texel_pipeline(ctx: &Context, wg: u32) -> Result<Pipeline> {
    ctx.create_pipeline(
        &PipelineDesc::new("roofline_stream_texel", shaders::ROOFLINE_STREAM_TEXEL, 2)
            .push::<StreamTexelPush>()
            .local_size([wg, 1, 1])
            .uniform_texel(0, Format::R32G32B32A32_SFLOAT),
    )
}

/// The `gather_texel` ceiling's pipeline over a table of `entries`.
fn gather_texel_pipeline(ctx: &Context, wg: u32, entries: u32) -> Result<Pipeline> {
    ctx.create_pipeline(
        &PipelineDesc::new("roofline_gather_texel", shaders::ROOFLINE_GATHER_TEXEL, 2)
            .uniform_texel(0, Format::R32G32_SFLOAT)
            .push::<GatherPush>()
            .local_size([wg, 1, 1])
            .spec(&[(3, Spec::U32(entries))]),
    )
}

/// Measures every ceiling.
pub fn measure(ctx: &Context, opts: &BenchOptions) -> Result<Roofline> {
    let mut out = vec![fma_ceiling(ctx, opts)?];
    for based in [false, true] {
        out.push(measure_fma_bcast(ctx, opts, based)?);
    }
    out.extend(stream_ceilings(ctx, opts)?);
    out.extend(gather_ceilings(ctx, opts)?);
    Ok(Roofline { ceilings: out })
}

/// The ceilings a whole training step is held against (`vknerf-bench
/// train`): `fma`, `fma_bcast` (the networks' form), `stream` and
/// `stream_texel`; about 2 s on lavapipe.
pub fn measure_step(ctx: &Context, opts: &BenchOptions) -> Result<Roofline> {
    let mut out = vec![
        fma_ceiling(ctx, opts)?,
        measure_fma_bcast(ctx, opts, false)?,
    ];
    out.extend(stream_ceilings(ctx, opts)?);
    Ok(Roofline { ceilings: out })
}

/// The `fma` ceiling: the fastest multiply-add variant.
fn fma_ceiling(ctx: &Context, opts: &BenchOptions) -> Result<Ceiling> {
    let (t, flops, rates) = measure_fma_variants(ctx, opts)?;
    let rates = rates
        .iter()
        .map(|(acc, r)| format!("{acc}: {r:.1}"))
        .collect::<Vec<_>>()
        .join(", ");
    Ok(ceiling(
        "fma",
        flops / (t.ms_median * 1e-3) * 1e-9,
        "GFLOP/s",
        t,
        format!(
            "{:.0} Mflop, straight-line, best of (accumulators: GFLOP/s) {rates}",
            flops * 1e-6
        ),
    ))
}

/// The streaming ceilings: `stream`, and `stream_texel` where the device's
/// texel buffers hold the stream.
fn stream_ceilings(ctx: &Context, opts: &BenchOptions) -> Result<Vec<Ceiling>> {
    let info = ctx.info();
    let wg = info.max_workgroup_invocations.min(256);
    let mut out = Vec::new();
    // Streaming: 2^24 floats in, 2^24 out (capped by the storage-buffer range).
    let n = stream_floats(ctx, opts, wg);
    let x = ctx.buffer_from("roofline stream x", &vec![1.5f32; n as usize])?;
    let y = ctx.create_buffer("roofline stream y", 4 * n)?;
    let groups = (n / 4 / wg as u64) as u32;
    // Times `y = a x` (x = 1.5) through `pipeline` and checks y.
    let mut stream = |name: &str, pipeline: &Pipeline, push: &[u8], a: f32, what: String| {
        let t = time_stage(ctx, opts, |rec| {
            rec.dispatch(
                pipeline,
                &[Bind::Read(&x), Bind::Write(&y)],
                push,
                [groups, 1, 1],
            )
        })?;
        if ctx.download::<f32>(&y)?.iter().any(|&v| v != 1.5 * a) {
            return Err(Error::Invalid(format!(
                "roofline {name} computed a wrong result"
            )));
        }
        let rate = 8.0 * n as f64 / (t.ms_median * 1e-3) * 1e-9;
        out.push(ceiling(name, rate, "GB/s", t, what));
        Ok(())
    };
    let plain = ctx.create_pipeline(
        &PipelineDesc::new("roofline_stream", shaders::ROOFLINE_STREAM, 2)
            .push::<StreamPush>()
            .local_size([wg, 1, 1]),
    )?;
    stream(
        "stream",
        &plain,
        bytemuck::bytes_of(&StreamPush { a: 2.0 }),
        2.0,
        format!("y = a x over {n} f32 (read + write)"),
    )?;
    if n <= info.max_texel_buffer_elements.saturating_mul(4) {
        let texel = stream_texel_pipeline(ctx, wg)?;
        stream(
            "stream_texel",
            &texel,
            bytemuck::bytes_of(&StreamTexelPush { a: 4.0, zero: 0 }),
            4.0,
            format!("y = a x over {n} f32, x as 4-float texels, y through the opaque shuffle"),
        )?;
    }
    Ok(out)
}

/// The random-gather ceilings: storage buffer, buffer device address,
/// uniform texel buffer, uniform buffer, shared memory.
fn gather_ceilings(ctx: &Context, opts: &BenchOptions) -> Result<Vec<Ceiling>> {
    let info = ctx.info();
    let wg = info.max_workgroup_invocations.min(256);
    let mut out = Vec::new();
    // Random gathers: 16 per invocation.
    let invocations = invocations(1 << 20, opts, wg);
    let groups = (invocations / wg as u64) as u32;
    let gathers = invocations as f64 * 16.0;
    let table_data: Vec<[f32; 2]> = (0..LEVEL_ENTRIES).map(table_entry).collect();
    let table = ctx.buffer_from("roofline gather table", &table_data)?;
    let y = ctx.create_buffer("roofline gather out", 8 * invocations)?;
    let spec = [(3, Spec::U32(LEVEL_ENTRIES))];
    let gpush = GatherPush { zero: 0 };
    let ssbo = ctx.create_pipeline(
        &PipelineDesc::new("roofline_gather_ssbo", shaders::ROOFLINE_GATHER_SSBO, 2)
            .push::<GatherPush>()
            .local_size([wg, 1, 1])
            .spec(&spec),
    )?;
    out.push(gather_ceiling(
        ctx,
        opts,
        "gather_ssbo",
        (
            &ssbo,
            &[Bind::Read(&table), Bind::Write(&y)],
            bytemuck::bytes_of(&gpush),
            groups,
        ),
        (&y, LEVEL_ENTRIES, gathers),
        format!("{gathers} random vec2 gathers, table 2^19 x 8 B, storage buffer"),
    )?);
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
    // The table is read through its address: declare nothing for it but keep
    // it alive; it is never written in this recording.
    out.push(gather_ceiling(
        ctx,
        opts,
        "gather_bda",
        (&bda, &[Bind::Write(&y)], bytemuck::bytes_of(&push), groups),
        (&y, LEVEL_ENTRIES, gathers),
        format!("{gathers} random vec2 gathers, table 2^19 x 8 B, buffer device address"),
    )?);

    // Uniform texel buffer: the level's table through an R32G32_SFLOAT view,
    // capped at the device's texel-buffer size.
    let texel_entries = pow2_floor(info.max_texel_buffer_elements.min(LEVEL_ENTRIES as u64)) as u32;
    let capped = texel_entries < LEVEL_ENTRIES;
    let texel_table = if capped {
        Some(ctx.buffer_from(
            "roofline gather texel table",
            &table_data[..texel_entries as usize],
        )?)
    } else {
        None
    };
    let texel = gather_texel_pipeline(ctx, wg, texel_entries)?;
    let size = if capped {
        format!(
            "table {texel_entries} x 8 B (capped: maxTexelBufferElements is {})",
            info.max_texel_buffer_elements
        )
    } else {
        "table 2^19 x 8 B".to_string()
    };
    out.push(gather_ceiling(
        ctx,
        opts,
        "gather_texel",
        (&texel, &[
                Bind::Read(texel_table.as_ref().unwrap_or(&table)),
                Bind::Write(&y),
            ], bytemuck::bytes_of(&gpush), groups),
        (&y, texel_entries, gathers),
        format!("{gathers} random vec2 gathers, {size}, uniform texel buffer (R32G32_SFLOAT, texelFetch)"),
    )?);
    drop((texel, texel_table));

    // Uniform buffer: the largest power-of-two table that fits its range.
    let ubo_entries =
        pow2_floor((info.max_uniform_buffer_range / 8).min(LEVEL_ENTRIES as u64)) as u32;
    let ubo_table = ctx.buffer_from(
        "roofline gather uniform table",
        &table_data[..ubo_entries as usize],
    )?;
    let spec_ubo = [(3, Spec::U32(ubo_entries))];
    let ubo = ctx.create_pipeline(
        &PipelineDesc::new("roofline_gather_ubo", shaders::ROOFLINE_GATHER_UBO, 2)
            .uniform(0)
            .push::<GatherPush>()
            .local_size([wg, 1, 1])
            .spec(&spec_ubo),
    )?;
    out.push(gather_ceiling(
        ctx,
        opts,
        "gather_ubo",
        (&ubo, &[Bind::Read(&ubo_table), Bind::Write(&y)], bytemuck::bytes_of(&gpush), groups),
        (&y, ubo_entries, gathers),
        format!(
            "{gathers} random vec2 gathers, table {ubo_entries} x 8 B in a uniform buffer (maxUniformBufferRange {} B)",
            info.max_uniform_buffer_range
        ),
    )?);
    drop((ubo, ubo_table));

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
    out.push(gather_ceiling(
        ctx,
        opts,
        "gather_shared",
        (&shared, &[Bind::Read(&table), Bind::Write(&y)], bytemuck::bytes_of(&gpush), groups),
        (&y, shared_entries, gathers),
        format!("{gathers} random vec2 gathers, table {shared_entries} x 8 B in shared memory (fill included)"),
    )?);
    Ok(out)
}

/// The ceilings [`Probe`] re-measures, each in the unit of [`Roofline`]'s.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Beside {
    /// `fma`, GFLOP/s.
    pub fma: f64,
    /// `gather_texel`, Ggather/s.
    pub gather_texel: f64,
    /// `stream_texel`, GB/s.
    pub stream_texel: f64,
    /// Probe runs the medians are over.
    pub runs: usize,
}

impl Beside {
    /// Each ceiling's median over `runs` (none for no runs).
    pub fn median(runs: &[Beside]) -> Option<Beside> {
        if runs.is_empty() {
            return None;
        }
        let med = |f: fn(&Beside) -> f64| {
            super::Spread::of(&runs.iter().map(f).collect::<Vec<_>>()).median
        };
        Some(Beside {
            fma: med(|b| b.fma),
            gather_texel: med(|b| b.gather_texel),
            stream_texel: med(|b| b.stream_texel),
            runs: runs.len(),
        })
    }

    /// The named ceiling, if the probe measures it.
    pub fn rate(&self, name: &str) -> Option<f64> {
        match name {
            "fma" => Some(self.fma),
            "gather_texel" => Some(self.gather_texel),
            "stream_texel" => Some(self.stream_texel),
            _ => None,
        }
    }
}

/// A stage's timed runs held one by one against the probe run that follows
/// each: for each ceiling [`Probe`] measures, the median over the runs of
/// `1 / (seconds of the run x the probe's rate after it)`. A stage doing `W`
/// units of a ceiling's work per run (Gflop for `fma`, Ggather for
/// `gather_texel`, GB for `stream_texel`) then reached `W` times this of that
/// ceiling: the median of its run-by-run fractions. On a machine whose speed
/// drifts within seconds, this pairs each run with the ceiling of its own
/// moment, where a ratio of the two medians can pair a fast run with a slow
/// probe.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RunByRun {
    /// Per Gflop of `fma` work.
    pub fma: f64,
    /// Per Ggather of `gather_texel` work.
    pub gather_texel: f64,
    /// Per GB of `stream_texel` work.
    pub stream_texel: f64,
    /// Runs the medians are over.
    pub runs: usize,
}

impl RunByRun {
    /// From each timed run's milliseconds and the probe run after it (none
    /// for no runs).
    pub fn of(runs: &[(f64, Beside)]) -> Option<RunByRun> {
        if runs.is_empty() {
            return None;
        }
        let med = |f: fn(&Beside) -> f64| {
            let per_unit: Vec<f64> = runs
                .iter()
                .map(|(ms, b)| 1.0 / (ms * 1e-3 * f(b)))
                .collect();
            super::Spread::of(&per_unit).median
        };
        Some(RunByRun {
            fma: med(|b| b.fma),
            gather_texel: med(|b| b.gather_texel),
            stream_texel: med(|b| b.stream_texel),
            runs: runs.len(),
        })
    }

    /// The named ceiling's figure, if the probe measures it.
    pub fn per_unit(&self, name: &str) -> Option<f64> {
        match name {
            "fma" => Some(self.fma),
            "gather_texel" => Some(self.gather_texel),
            "stream_texel" => Some(self.stream_texel),
            _ => None,
        }
    }
}

/// Three ceilings, ready to re-measure in one submission: the fastest `fma`
/// variant, `gather_texel` and `stream_texel` at the sizes [`measure`] uses
/// (about 70 ms a run on lavapipe). `vknerf-bench kernels` runs it after every
/// timed run of every stage ([`BenchOptions::probe`]): on a shared or
/// throttling machine the rates drift by a factor of two within minutes, and
/// a fraction of a ceiling measured once at the start says more about the
/// drift than about the kernel.
pub struct Probe {
    fma: Pipeline,
    fma_out: Buffer,
    fma_groups: u32,
    fma_flops: f64,
    gather: Pipeline,
    table: Buffer,
    gather_out: Buffer,
    gather_groups: u32,
    gathers: f64,
    stream: Option<(Pipeline, Buffer, Buffer, u32, f64)>,
}

impl std::fmt::Debug for Probe {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Probe")
            .field("fma_flops", &self.fma_flops)
            .field("gathers", &self.gathers)
            .field("stream", &self.stream.is_some())
            .finish()
    }
}

impl Probe {
    /// Builds the probe's pipelines and buffers; picks the `fma` variant
    /// that is fastest over two runs each.
    pub fn new(ctx: &Context, opts: &BenchOptions) -> Result<Probe> {
        let info = ctx.info();
        let wg = info.max_workgroup_invocations.min(256);
        let quick = BenchOptions {
            warmup: 1,
            repeats: 2,
            ..*opts
        };
        let inv = invocations(1 << 18, opts, wg);
        let fma_out = ctx.create_buffer("probe fma out", 4 * inv)?;
        let fma = fastest_fma(ctx, &quick, &fma_out)?;

        let inv = invocations(1 << 20, opts, wg);
        let entries = pow2_floor(info.max_texel_buffer_elements.min(LEVEL_ENTRIES as u64)) as u32;
        let table_data: Vec<[f32; 2]> = (0..entries).map(table_entry).collect();
        let table = ctx.buffer_from("probe gather table", &table_data)?;
        let gather_out = ctx.create_buffer("probe gather out", 8 * inv)?;
        let gather = gather_texel_pipeline(ctx, wg, entries)?;
        let n = stream_floats(ctx, opts, wg);
        let stream = if n <= info.max_texel_buffer_elements.saturating_mul(4) {
            let p = stream_texel_pipeline(ctx, wg)?;
            let x = ctx.buffer_from("probe stream x", &vec![1.5f32; n as usize])?;
            let y = ctx.create_buffer("probe stream y", 4 * n)?;
            Some((p, x, y, (n / 4 / wg as u64) as u32, 8.0 * n as f64))
        } else {
            None
        };
        Ok(Probe {
            fma: fma.pipeline,
            fma_out,
            fma_groups: fma.groups,
            fma_flops: fma.flops,
            gather,
            table,
            gather_out,
            gather_groups: (inv / wg as u64) as u32,
            gathers: inv as f64 * 16.0,
            stream,
        })
    }

    /// One run of each ceiling, in one submission (NaN for a ceiling the
    /// device could not time, and `stream_texel` where the device's texel
    /// buffers are too small for it).
    pub fn run(&self, ctx: &Context) -> Result<Beside> {
        let mut rec = ctx.recorder();
        rec.begin_scope("probe fma")?;
        rec.dispatch(
            &self.fma,
            &[Bind::Write(&self.fma_out)],
            bytemuck::bytes_of(&FMA_PUSH),
            [self.fma_groups, 1, 1],
        )?;
        rec.end_scope()?;
        rec.begin_scope("probe gather_texel")?;
        rec.dispatch(
            &self.gather,
            &[Bind::Read(&self.table), Bind::Write(&self.gather_out)],
            bytemuck::bytes_of(&GatherPush { zero: 0 }),
            [self.gather_groups, 1, 1],
        )?;
        rec.end_scope()?;
        if let Some((p, x, y, groups, _)) = &self.stream {
            rec.begin_scope("probe stream_texel")?;
            rec.dispatch(
                p,
                &[Bind::Read(x), Bind::Write(y)],
                bytemuck::bytes_of(&StreamTexelPush { a: 4.0, zero: 0 }),
                [*groups, 1, 1],
            )?;
            rec.end_scope()?;
        }
        let t = ctx.submit(rec)?;
        let ms = |i: usize| t.get(i).map_or(f64::NAN, |s| s.ms * 1e-3);
        Ok(Beside {
            fma: self.fma_flops / ms(0) * 1e-9,
            gather_texel: self.gathers / ms(1) * 1e-9,
            stream_texel: self
                .stream
                .as_ref()
                .map_or(f64::NAN, |(.., bytes)| bytes / ms(2) * 1e-9),
            runs: 1,
        })
    }
}

/// The push constants of every `fma` run.
const FMA_PUSH: FmaPush = FmaPush {
    m: 0.999,
    c: 1e-3,
    zero: 0,
};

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
