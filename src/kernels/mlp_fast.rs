//! Host side of the MLP kernels generated per shape by [`crate::codegen::mlp`];
//! oracle: [`crate::oracle::mlp`]. Same shapes and contract as
//! [`super::mlp::FusedMlp`]: input `[n, in]`, output `[n, out]` (after the output
//! activation), saved activations `[n_hidden_layers, n, H]`, weights and their
//! gradient `[n_params]` in [`MlpConfig`]'s layout.
//!
//! The GLSL is generated for the shape, compiled at run time with shaderc and
//! cached per source (in memory, and on disk under
//! `$XDG_CACHE_HOME/vknerf/spirv/<hash>.spv`, else `~/.cache/...`:
//! [`crate::codegen::compile`]). Its benchmark, `vknerf-bench kernels`' rows
//! `mlp_fast ...`, is `bench::generated_mlp`.
//!
//! - forward: one dispatch, one invocation per sample;
//! - backward (default): one dispatch for the data gradient (also storing each
//!   layer's pre-activation gradient `delta` in scratch buffers owned by the
//!   [`GeneratedMlp`], see [`GeneratedMlp::reserve`]), then one dispatch per
//!   weight block of at most [`GradTuning::max_weights_per_kernel`] weights for
//!   the weight gradient (workgroups of 8 lanes, each lane looping over
//!   [`GradTuning::min_samples_per_lane`] samples or more), with float atomics
//!   ([`GradVariant::Atomic`]) or per-workgroup partials plus a fixed-order sum
//!   kernel ([`GradVariant::Partials`]); the two live in separate SPIR-V modules,
//!   and the atomic one is only built where the device has f32 atomic add;
//! - backward (fused, [`GradTuning::fused`]): one kernel for both gradients.
//!
//! Weights are read through their buffer device address; every buffer is still
//! declared to the recorder (the weights as a descriptor the kernels do not use)
//! so that it derives the barriers a real GPU needs.

use std::time::Instant;

use super::BatchLayout;
use crate::codegen::compile::{compile_glsl, CompileInfo};
use crate::codegen::mlp::{self as mlp_codegen, GradBlock, GradVariant, Layout, OutputAct, Shape};
use crate::error::{Error, Result};
use crate::oracle::mlp::{MlpConfig, OutputActivation};
use crate::push_constants;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` of [`mlp_codegen::generate_forward`].
    pub struct FwdPush { pub w: u64, pub n: u32, pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` of [`mlp_codegen::generate_backward`].
    pub struct BwdPush { pub w: u64, pub n: u32, pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` of [`mlp_codegen::generate_weight_grad`].
    pub struct GradPush { pub n: u32, pub tiles: u32, pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` of [`mlp_codegen::generate_backward_fused`].
    pub struct FusedPush { pub w: u64, pub n: u32, pub tiles: u32, pub zero: u32, pub pad: u32 }
}
push_constants! {
    /// Mirrors `Push` of [`mlp_codegen::generate_sum_partials`].
    pub struct SumPush { pub n_params: u32, pub groups: u32 }
}

/// Tuning of the generated kernels: the forward kernels' [`Layout`] and the
/// weight-gradient kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GradTuning {
    /// Lane mapping and weight reads of the forward kernels.
    pub layout: Layout,
    /// Most weights (lane-local accumulators) per weight-gradient kernel.
    pub max_weights_per_kernel: usize,
    /// Samples each lane accumulates at least before the cross-lane reduction
    /// (fewer workgroups when the batch is small).
    pub min_samples_per_lane: u32,
    /// Most workgroups (rows of the partials buffer).
    pub max_groups: u32,
    /// Samples per lane per loop iteration of the split weight-gradient kernels:
    /// each accumulator is written once per iteration (see
    /// [`mlp_codegen::generate_weight_grad`]).
    pub unroll: usize,
    /// One fused backward kernel ([`mlp_codegen::generate_backward_fused`])
    /// instead of the data-gradient kernel plus weight-gradient kernels. Off by
    /// default: its loop keeps every weight and every accumulator live, and
    /// lavapipe's first-dispatch compile of it took 14 s (32 -> 64 -> 16) and
    /// 74 s (32 -> 64 x2 -> 3) with Mesa's shader cache disabled.
    pub fused: bool,
}

impl Default for GradTuning {
    /// Tuned on lavapipe (2 threads): few long-running 8-lane workgroups, so
    /// the per-workgroup weight preload and reduction are amortised over many
    /// samples; 2048 accumulators per kernel and 4 samples per lane per
    /// iteration measured 1.7x faster than 1024 and 1 on the Instant-NGP
    /// networks' weight gradients (2048 and 4 compile in at most 6.3 s cold,
    /// 4096 took 21 s; docs/benchmarks_history.md).
    fn default() -> Self {
        GradTuning {
            layout: Layout::CPU,
            max_weights_per_kernel: 2048,
            min_samples_per_lane: 512,
            max_groups: 256,
            unroll: 4,
            fused: false,
        }
    }
}

impl GradTuning {
    /// The default for `ctx`'s device: on a GPU (thousands of lanes) many more,
    /// shorter workgroups. Only correctness is tested there.
    /// `VKNERF_MLP_GRAD_WEIGHTS`, `VKNERF_MLP_GRAD_UNROLL` and
    /// `VKNERF_MLP_GRAD_FUSED` (0 or 1), and for the forward layout
    /// `VKNERF_MLP_SPL`, `VKNERF_MLP_CHUNK` and `VKNERF_MLP_BASED` (0 or 1),
    /// override the defaults (for tuning runs).
    pub fn for_device(ctx: &Context) -> Self {
        Self::for_network(ctx, None)
    }

    /// [`GradTuning::for_device`] for `config`'s network. On CPU devices a
    /// network of two or more hidden layers gets two samples per lane, 6
    /// outputs per chunk ([`Layout::CPU_DEEP`]): the colour network's
    /// inference ran 1.1x faster so on lavapipe, the density network's (one
    /// hidden layer) was no faster (docs/benchmarks_history.md).
    pub fn for_network(ctx: &Context, config: Option<&MlpConfig>) -> Self {
        let cpu = ctx.info().device_type == "CPU";
        let base = if cpu {
            let deep = config.is_some_and(|c| c.n_hidden_layers >= 2);
            GradTuning {
                layout: if deep { Layout::CPU_DEEP } else { Layout::CPU },
                ..GradTuning::default()
            }
        } else {
            GradTuning {
                layout: Layout::PLAIN,
                max_weights_per_kernel: 1024,
                min_samples_per_lane: 16,
                max_groups: 1024,
                unroll: 1,
                ..GradTuning::default()
            }
        };
        let env = |name: &str| {
            std::env::var(name)
                .ok()
                .and_then(|v| v.parse::<usize>().ok())
        };
        GradTuning {
            layout: Layout {
                samples_per_lane: env("VKNERF_MLP_SPL")
                    .filter(|&v| v > 0)
                    .map_or(base.layout.samples_per_lane, |v| v as u32),
                chunk: env("VKNERF_MLP_CHUNK")
                    .filter(|&v| v > 0)
                    .map_or(base.layout.chunk, |v| v as u32),
                based_weights: env("VKNERF_MLP_BASED")
                    .map_or(base.layout.based_weights, |v| v == 1),
            },
            max_weights_per_kernel: env("VKNERF_MLP_GRAD_WEIGHTS")
                .filter(|&v| v > 0)
                .unwrap_or(base.max_weights_per_kernel),
            unroll: env("VKNERF_MLP_GRAD_UNROLL")
                .filter(|&v| v > 0)
                .unwrap_or(base.unroll),
            fused: env("VKNERF_MLP_GRAD_FUSED").map_or(base.fused, |v| v == 1),
            ..base
        }
    }
}

struct GradKernel {
    blocks: Vec<GradBlock>,
    atomic: Option<Pipeline>,
    partials: Pipeline,
}

/// One generated kernel to compile ([`create_pipelines`]).
struct PipelineJob {
    name: String,
    src: String,
    bindings: u32,
    push: (u32, &'static [u32]),
    workgroup: u32,
}

/// Compiles `jobs` (shaderc, cached, then `vkCreateComputePipelines`) on as
/// many threads as there are cores, taking them from one list: pipeline
/// creation is thread-safe, and the driver's share of it (lavapipe
/// translates the SPIR-V and optimises its NIR there, seconds for the
/// biggest kernels) runs on the calling thread. Pipelines in `jobs`' order.
fn create_pipelines(
    ctx: &Context,
    jobs: &[PipelineJob],
) -> Result<(Vec<Pipeline>, Vec<CompileInfo>)> {
    let info = ctx.info();
    let one = |job: &PipelineJob| -> Result<(Pipeline, CompileInfo)> {
        let (spirv, source, shaderc_ms) = compile_glsl(&job.name, &job.src)?;
        let start = Instant::now();
        let mut desc =
            PipelineDesc::new(&job.name, &spirv, job.bindings).local_size([job.workgroup, 1, 1]);
        desc = mlp_codegen::declare_texel_bindings(desc, &job.src);
        desc.push_constant_bytes = job.push.0;
        desc.push_offsets = job.push.1;
        if job.workgroup == mlp_codegen::GRAD_LANES && info.subgroup_size < job.workgroup {
            desc.subgroup_size = Some(job.workgroup);
        }
        let p = ctx.create_pipeline(&desc)?;
        Ok((
            p,
            CompileInfo {
                name: job.name.clone(),
                glsl_bytes: job.src.len(),
                source: source.into(),
                shaderc_ms,
                pipeline_ms: start.elapsed().as_secs_f64() * 1e3,
            },
        ))
    };
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(jobs.len());
    let next = std::sync::atomic::AtomicUsize::new(0);
    type Built = (usize, Result<(Pipeline, CompileInfo)>);
    let results: Vec<Vec<Built>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(job) = jobs.get(i) else {
                            return mine;
                        };
                        mine.push((i, one(job)));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().unwrap_or_default())
            .collect()
    });
    let mut slots: Vec<Option<(Pipeline, CompileInfo)>> = (0..jobs.len()).map(|_| None).collect();
    for (i, r) in results.into_iter().flatten() {
        slots[i] = Some(r?);
    }
    slots
        .into_iter()
        .zip(jobs)
        .map(|(s, job)| {
            s.ok_or_else(|| Error::Invalid(format!("generated mlp: compiling {} failed", job.name)))
        })
        .collect::<Result<Vec<_>>>()
        .map(|v| v.into_iter().unzip())
}

/// The buffers [`GeneratedMlp::precompile`] binds: those the model's own
/// dispatches bind (the same sizes), as in [`GeneratedMlp::record_forward`]
/// and [`GeneratedMlp::record_backward`].
#[derive(Clone, Copy)]
pub struct MlpBuffers<'a> {
    /// `[n, in]`.
    pub input: &'a Buffer,
    /// `[n_params]`.
    pub weights: &'a Buffer,
    /// `[n, out]`.
    pub output: &'a Buffer,
    /// `[n_hidden_layers, n, H]`.
    pub activations: &'a Buffer,
    /// `[n, out]`.
    pub d_output: &'a Buffer,
    /// `[n, in]`.
    pub d_input: &'a Buffer,
    /// `[n_params]`.
    pub d_weights: &'a Buffer,
}

/// The generated MLP for one [`MlpConfig`]: forward (training and inference)
/// and backward kernels.
pub struct GeneratedMlp {
    config: MlpConfig,
    shape: Shape,
    workgroup: u32,
    forward: Pipeline,
    inference: Pipeline,
    backward: Option<Pipeline>,
    grads: Vec<GradKernel>,
    /// Fused backward: (atomic, partials).
    fused: Option<(Option<Pipeline>, Pipeline)>,
    sum_partials: Pipeline,
    variant: GradVariant,
    tuning: GradTuning,
    /// Per layer `[capacity, rows_l]` pre-activation gradients.
    deltas: Vec<Buffer>,
    partials: Buffer,
    capacity: u32,
    compile: Vec<CompileInfo>,
}

impl std::fmt::Debug for GeneratedMlp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GeneratedMlp")
            .field("config", &self.config)
            .field("variant", &self.variant)
            .field("workgroup", &self.workgroup)
            .field("tuning", &self.tuning)
            .field("capacity", &self.capacity)
            .finish()
    }
}

pub(crate) fn shape_of(config: &MlpConfig, save_activations: bool) -> Shape {
    Shape {
        n_input: config.n_input,
        n_neurons: config.n_neurons,
        n_hidden_layers: config.n_hidden_layers,
        n_output: config.n_output,
        output_activation: match config.output_activation {
            OutputActivation::None => OutputAct::None,
            OutputActivation::Sigmoid => OutputAct::Sigmoid,
            OutputActivation::Exponential => OutputAct::Exponential,
        },
        save_activations,
        layout: mlp_codegen::Layout::PLAIN,
        input_layout: BatchLayout::Rows,
    }
}

impl GeneratedMlp {
    /// Generates, compiles and builds every kernel for `config` with the default
    /// [`GradTuning::for_network`]. The weight-gradient variant is [`GradVariant::Atomic`]
    /// where the device has f32 buffer atomic add, else [`GradVariant::Partials`].
    /// Call [`GeneratedMlp::reserve`] before recording a backward pass.
    pub fn new(ctx: &Context, config: &MlpConfig) -> Result<Self> {
        Self::with_tuning(ctx, config, GradTuning::for_network(ctx, Some(config)))
    }

    /// [`GeneratedMlp::new`] with explicit weight-gradient tuning.
    pub fn with_tuning(ctx: &Context, config: &MlpConfig, tuning: GradTuning) -> Result<Self> {
        Self::with_input_layout(ctx, config, tuning, BatchLayout::Rows)
    }

    /// [`GeneratedMlp::with_tuning`] reading the input `[n, n_input]` in
    /// `input` layout ([`BatchLayout::Quads`]: what the lane-per-sample hash
    /// encoding writes fastest; needs `n_input` a multiple of 4). `d_input`
    /// and the other per-sample buffers stay rows.
    pub fn with_input_layout(
        ctx: &Context,
        config: &MlpConfig,
        tuning: GradTuning,
        input: BatchLayout,
    ) -> Result<Self> {
        let shape = Shape {
            layout: tuning.layout,
            input_layout: input,
            ..shape_of(config, true)
        };
        shape.check().map_err(Error::Invalid)?;
        let info = ctx.info();
        if !info.subgroup_shuffle {
            return Err(Error::Limit(
                "the generated MLP needs subgroup shuffles in compute shaders; choose another \
                 device with VKNERF_DEVICE"
                    .into(),
            ));
        }
        if info.max_subgroup_size < mlp_codegen::GRAD_LANES {
            return Err(Error::Limit(format!(
                "the generated MLP's weight gradient reduces over 8-lane subgroups; this device's \
                 subgroups have at most {} lanes",
                info.max_subgroup_size
            )));
        }
        let workgroup = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        // Every kernel is generated here and compiled (shaderc, then the
        // driver's pipeline creation) below, on every core at once.
        let mut jobs: Vec<PipelineJob> = Vec::new();
        let mut build = |name: &str,
                         src: String,
                         bindings: u32,
                         push: (u32, &'static [u32]),
                         wg: u32|
         -> Result<usize> {
            jobs.push(PipelineJob {
                name: name.to_string(),
                src,
                bindings,
                push,
                workgroup: wg,
            });
            Ok(jobs.len() - 1)
        };
        use crate::vk::PushConstants;
        let fwd_push = (std::mem::size_of::<FwdPush>() as u32, FwdPush::OFFSETS);
        let bwd_push = (std::mem::size_of::<BwdPush>() as u32, BwdPush::OFFSETS);
        let grad_push = (std::mem::size_of::<GradPush>() as u32, GradPush::OFFSETS);
        let sum_push = (std::mem::size_of::<SumPush>() as u32, SumPush::OFFSETS);
        let n_layers = shape.n_layers() as u32;
        let forward = build(
            "mlp_fast_forward",
            mlp_codegen::generate_forward(&shape),
            4,
            fwd_push,
            workgroup,
        )?;
        let inference = build(
            "mlp_fast_inference",
            mlp_codegen::generate_forward(&Shape {
                save_activations: false,
                ..shape
            }),
            3,
            fwd_push,
            workgroup,
        )?;
        let fused_push = (std::mem::size_of::<FusedPush>() as u32, FusedPush::OFFSETS);
        let mut backward = None;
        let mut grads = Vec::new();
        let mut fused = None;
        if tuning.fused {
            let atomic = if info.float_atomic_add {
                Some(build(
                    "mlp_fast_backward_fused_atomic",
                    mlp_codegen::generate_backward_fused(&shape, GradVariant::Atomic),
                    7,
                    fused_push,
                    mlp_codegen::GRAD_LANES,
                )?)
            } else {
                None
            };
            let partials = build(
                "mlp_fast_backward_fused_partials",
                mlp_codegen::generate_backward_fused(&shape, GradVariant::Partials),
                7,
                fused_push,
                mlp_codegen::GRAD_LANES,
            )?;
            fused = Some((atomic, partials));
        } else {
            backward = Some(build(
                "mlp_fast_backward",
                mlp_codegen::generate_backward(&shape),
                5 + n_layers,
                bwd_push,
                workgroup,
            )?);
            for (k, block) in shape
                .grad_blocks(tuning.max_weights_per_kernel)
                .into_iter()
                .enumerate()
            {
                let blocks = vec![block];
                // Float-atomic instructions live in their own module: a device
                // without the feature never sees them.
                let atomic = if info.float_atomic_add {
                    Some(build(
                        &format!("mlp_fast_dw{k}_atomic"),
                        mlp_codegen::generate_weight_grad(
                            &shape,
                            &blocks,
                            GradVariant::Atomic,
                            tuning.unroll,
                        ),
                        3 + n_layers,
                        grad_push,
                        mlp_codegen::GRAD_LANES,
                    )?)
                } else {
                    None
                };
                let partials = build(
                    &format!("mlp_fast_dw{k}_partials"),
                    mlp_codegen::generate_weight_grad(
                        &shape,
                        &blocks,
                        GradVariant::Partials,
                        tuning.unroll,
                    ),
                    3 + n_layers,
                    grad_push,
                    mlp_codegen::GRAD_LANES,
                )?;
                grads.push((blocks, atomic, partials));
            }
        }
        let sum_partials = build(
            "mlp_fast_sum_partials",
            mlp_codegen::generate_sum_partials(),
            2,
            sum_push,
            workgroup,
        )?;
        let (built, compile) = create_pipelines(ctx, &jobs)?;
        let mut built: Vec<Option<Pipeline>> = built.into_iter().map(Some).collect();
        let mut take = |i: usize| built[i].take().expect("each kernel is taken once");
        let forward = take(forward);
        let inference = take(inference);
        let backward = backward.map(&mut take);
        let fused = fused.map(|(a, p): (Option<usize>, usize)| (a.map(&mut take), take(p)));
        let grads = grads
            .into_iter()
            .map(|(blocks, atomic, partials)| GradKernel {
                blocks,
                atomic: atomic.map(&mut take),
                partials: take(partials),
            })
            .collect();
        let sum_partials = take(sum_partials);
        // One row of partial gradients per workgroup, all within a storage
        // buffer's range and the largest heap.
        let room = match info.max_heap_bytes {
            0 => info.max_storage_buffer_range,
            h => info.max_storage_buffer_range.min(h),
        };
        let rows_fit = (room / (shape.n_params() as u64 * 4)).clamp(1, u32::MAX as u64) as u32;
        let max_groups = tuning
            .max_groups
            .clamp(1, info.max_workgroup_count[0])
            .min(rows_fit);
        let partials = ctx.create_buffer(
            "mlp_fast partial weight gradients",
            max_groups as u64 * shape.n_params() as u64 * 4,
        )?;
        let variant = if info.float_atomic_add {
            GradVariant::Atomic
        } else {
            GradVariant::Partials
        };
        Ok(GeneratedMlp {
            config: *config,
            shape,
            workgroup,
            forward,
            inference,
            backward,
            grads,
            fused,
            sum_partials,
            variant,
            tuning: GradTuning {
                max_groups,
                ..tuning
            },
            deltas: Vec::new(),
            partials,
            capacity: 0,
            compile,
        })
    }

    /// The network's shape.
    pub fn config(&self) -> &MlpConfig {
        &self.config
    }

    /// Invocations per workgroup of the forward and data-backward kernels.
    pub fn workgroup_size(&self) -> u32 {
        self.workgroup
    }

    /// How each kernel's SPIR-V was obtained, with shaderc and pipeline times.
    pub fn compile_info(&self) -> &[CompileInfo] {
        &self.compile
    }

    /// The generated GLSL of every kernel (for inspection).
    pub fn sources(&self) -> Vec<(String, String)> {
        let mut v = vec![
            ("forward".into(), mlp_codegen::generate_forward(&self.shape)),
            (
                "inference".into(),
                mlp_codegen::generate_forward(&Shape {
                    save_activations: false,
                    ..self.shape
                }),
            ),
            (
                "backward".into(),
                mlp_codegen::generate_backward(&self.shape),
            ),
        ];
        for (k, g) in self.grads.iter().enumerate() {
            v.push((
                format!("dw{k}_partials"),
                mlp_codegen::generate_weight_grad(
                    &self.shape,
                    &g.blocks,
                    GradVariant::Partials,
                    self.tuning.unroll,
                ),
            ));
        }
        v
    }

    /// Which weight-gradient reduction [`GeneratedMlp::record_backward`] uses.
    pub fn grad_variant(&self) -> GradVariant {
        self.variant
    }

    /// Forces a weight-gradient variant (tests run both); `Atomic` fails on a
    /// device without f32 buffer atomic add.
    pub fn set_grad_variant(&mut self, variant: GradVariant) -> Result<()> {
        let missing = self.grads.iter().any(|g| g.atomic.is_none())
            || self.fused.as_ref().is_some_and(|f| f.0.is_none());
        if variant == GradVariant::Atomic && missing {
            return Err(Error::Limit(
                "GradVariant::Atomic needs shaderBufferFloat32AtomicAdd (VK_EXT_shader_atomic_float), \
                 which this device lacks; use GradVariant::Partials"
                    .into(),
            ));
        }
        self.variant = variant;
        Ok(())
    }

    /// Layout of the input the kernels read.
    pub fn input_layout(&self) -> BatchLayout {
        self.shape.input_layout
    }

    /// The weight-gradient tuning in use.
    pub fn tuning(&self) -> GradTuning {
        self.tuning
    }

    /// Weight-gradient kernels of the unfused backward (one per weight block;
    /// none when the backward is fused).
    pub fn weight_grad_kernels(&self) -> usize {
        self.grads.len()
    }

    /// Whether the backward is the fused kernel ([`GradTuning::fused`]).
    pub fn is_fused(&self) -> bool {
        self.fused.is_some()
    }

    /// Changes how many samples each lane accumulates at least (the number of
    /// weight-gradient workgroups follows); capped by `max_groups` as built.
    pub fn set_min_samples_per_lane(&mut self, samples: u32) {
        self.tuning.min_samples_per_lane = samples.max(1);
    }

    /// Makes room for backward passes of up to `n` samples (the per-layer
    /// `delta` scratch buffers).
    pub fn reserve(&mut self, ctx: &Context, n: u32) -> Result<()> {
        if n <= self.capacity {
            return Ok(());
        }
        let mut deltas = Vec::new();
        for l in 0..self.shape.n_layers() {
            let (rows, _) = self.shape.layer_shape(l);
            deltas.push(ctx.create_buffer(
                &format!("mlp_fast delta layer {l}"),
                n as u64 * rows as u64 * 4,
            )?);
        }
        self.deltas = deltas;
        self.capacity = n;
        Ok(())
    }

    fn check(what: &str, buffer: &Buffer, floats: u64) -> Result<()> {
        if buffer.size() < floats * 4 {
            return Err(Error::Invalid(format!(
                "generated mlp {what}: buffer '{}' holds {} bytes, needs {}",
                buffer.name(),
                buffer.size(),
                floats * 4
            )));
        }
        Ok(())
    }

    fn groups(&self, n: u32) -> u32 {
        n.div_ceil(self.workgroup).max(1)
    }

    /// Records the forward pass. input `[n, in]`, weights `[n_params]`, output
    /// `[n, out]` (written); `activations` `[n_hidden_layers, n, H]` (written)
    /// for training, `None` for inference.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        weights: &'a Buffer,
        output: &'a Buffer,
        activations: Option<&'a Buffer>,
        n: u32,
    ) -> Result<()> {
        let c = &self.config;
        Self::check("input", input, n as u64 * c.n_input as u64)?;
        Self::check("weights", weights, c.n_params() as u64)?;
        Self::check("output", output, n as u64 * c.n_output as u64)?;
        if let Some(a) = activations {
            Self::check("activations", a, c.activations_len(n as usize) as u64)?;
        }
        if n == 0 {
            return Ok(());
        }
        let push = FwdPush {
            w: weights.device_address(),
            n,
            zero: 0,
        };
        let spl = self.shape.layout.samples_per_lane;
        let groups = [self.groups(n.div_ceil(spl)), 1, 1];
        match activations {
            Some(a) => rec.dispatch(
                &self.forward,
                &[
                    Bind::Read(input),
                    Bind::Read(weights),
                    Bind::Write(output),
                    Bind::Write(a),
                ],
                bytemuck::bytes_of(&push),
                groups,
            ),
            None => rec.dispatch(
                &self.inference,
                &[Bind::Read(input), Bind::Read(weights), Bind::Write(output)],
                bytemuck::bytes_of(&push),
                groups,
            ),
        }
    }

    /// How many kernels [`GeneratedMlp::precompile`] can dispatch: those a
    /// training run and its renders use with the current gradient variant
    /// (forward, inference, the data gradient, each weight-gradient block or
    /// the fused backward, and the partials' sum where that variant sums).
    pub fn precompile_kernels(&self) -> usize {
        let sums = usize::from(self.variant == GradVariant::Partials);
        let backward = if self.fused.is_some() {
            1
        } else {
            usize::from(self.backward.is_some()) + self.grads.len()
        };
        2 + backward + sums
    }

    /// Dispatches kernel `k` (below [`GeneratedMlp::precompile_kernels`]) once
    /// on the first 8 samples of `b`, in a submission of its own, so that a
    /// driver that compiles a pipeline at its first dispatch (lavapipe)
    /// compiles it now. Mesa's shader cache then hands the compiled kernel to
    /// every device of the process that dispatches the same kernel on
    /// buffers of the same sizes (llvmpipe compiles a kernel for the sizes of
    /// the texel buffers it reads: another size is another compile), so
    /// threads on devices of their own, each with buffers like the model's,
    /// can compile a model's kernels in parallel before it trains. What it
    /// writes (outputs, activations, deltas, `d_input`, and `d_weights` `+=`)
    /// is scratch. Needs [`GeneratedMlp::reserve`]`(8)`.
    pub fn precompile(&self, ctx: &Context, k: usize, b: &MlpBuffers<'_>) -> Result<()> {
        let c = self.config;
        let n = 8u32;
        if self.capacity < n {
            return Err(Error::Invalid(format!(
                "generated mlp precompile: call reserve({n}) first (room for {})",
                self.capacity
            )));
        }
        let n64 = n as u64;
        Self::check("input", b.input, n64 * c.n_input as u64)?;
        Self::check("weights", b.weights, c.n_params() as u64)?;
        Self::check("output", b.output, n64 * c.n_output as u64)?;
        Self::check(
            "activations",
            b.activations,
            c.activations_len(n as usize) as u64,
        )?;
        Self::check("d_output", b.d_output, n64 * c.n_output as u64)?;
        Self::check("d_input", b.d_input, n64 * c.n_input as u64)?;
        Self::check("d_weights", b.d_weights, c.n_params() as u64)?;
        let grad_out = match self.variant {
            GradVariant::Atomic => b.d_weights,
            GradVariant::Partials => &self.partials,
        };
        let data = usize::from(self.backward.is_some());
        let mut rec = ctx.recorder();
        match k {
            0 => self.record_forward(
                &mut rec,
                b.input,
                b.weights,
                b.output,
                Some(b.activations),
                n,
            )?,
            1 => self.record_forward(&mut rec, b.input, b.weights, b.output, None, n)?,
            2 if self.fused.is_some() => self.record_fused_backward(&mut rec, b, n, 1, 1)?,
            2 if data == 1 => self.record_data_grad(&mut rec, b, n, 1)?,
            k if self.fused.is_none() && k < 2 + data + self.grads.len() => {
                let push = GradPush {
                    n,
                    tiles: 1,
                    zero: 0,
                };
                let g = &self.grads[k - 2 - data];
                self.record_grad_block(&mut rec, g, b.input, b.activations, grad_out, &push, 1)?;
            }
            k if k < self.precompile_kernels() => {
                self.record_sum_partials(&mut rec, b.d_weights, 1)?
            }
            k => {
                return Err(Error::Invalid(format!(
                    "generated mlp precompile: kernel {k} of {}",
                    self.precompile_kernels()
                )))
            }
        }
        ctx.submit(rec)?;
        Ok(())
    }

    /// Dispatches every kernel once, each in its own submission on a tiny batch,
    /// and returns each one's wall time: on lavapipe the first dispatch of a
    /// pipeline is its LLVM compile (unless Mesa's shader cache has it; set
    /// `MESA_SHADER_CACHE_DISABLE=true` to measure cold compiles). Leaves the
    /// gradient variant as it was.
    pub fn first_dispatch_times(&mut self, ctx: &Context) -> Result<Vec<(String, f64)>> {
        let c = self.config;
        let n = 8u32;
        self.reserve(ctx, n)?;
        let bufs = [
            ctx.create_buffer("warm-up input", (n * c.n_input * 4) as u64)?,
            ctx.create_buffer("warm-up weights", c.n_params() as u64 * 4)?,
            ctx.create_buffer("warm-up output", (n * c.n_output * 4) as u64)?,
            ctx.create_buffer(
                "warm-up activations",
                c.activations_len(n as usize) as u64 * 4,
            )?,
            ctx.create_buffer("warm-up d_input", (n * c.n_input * 4) as u64)?,
            ctx.create_buffer("warm-up d_weights", c.n_params() as u64 * 4)?,
        ];
        let [x, w, y, a, dx, dw] = &bufs;
        let mut out = Vec::new();
        macro_rules! time {
            ($name:expr, $rec:ident => $body:expr) => {{
                let start = Instant::now();
                let mut $rec = ctx.recorder();
                $body?;
                ctx.submit($rec)?;
                out.push(($name.to_string(), start.elapsed().as_secs_f64() * 1e3));
            }};
        }
        let this = &*self;
        time!("forward", rec => this.record_forward(&mut rec, x, w, y, Some(a), n));
        time!("inference", rec => this.record_forward(&mut rec, x, w, y, None, n));
        let push = BwdPush {
            w: w.device_address(),
            n,
            zero: 0,
        };
        if let Some(b) = &this.backward {
            time!("backward (data)", rec => {
                let mut binds = vec![
                    Bind::Read(w),
                    Bind::Read(a),
                    Bind::Read(y),
                    Bind::Read(y),
                    Bind::Write(dx),
                ];
                binds.extend(this.deltas.iter().map(Bind::Write));
                rec.dispatch(b, &binds, bytemuck::bytes_of(&push), [1, 1, 1])
            });
        }
        let gpush = GradPush {
            n,
            tiles: 1,
            zero: 0,
        };
        for (k, g) in this.grads.iter().enumerate() {
            let mut list: Vec<(&str, &Pipeline, &Buffer)> =
                vec![("partials", &g.partials, &this.partials)];
            if let Some(p) = &g.atomic {
                list.push(("atomic", p, dw));
            }
            for (what, p, o) in list {
                time!(format!("dW block {k} (layer {} rows {}..{} {what})", g.blocks[0].layer, g.blocks[0].rows.0, g.blocks[0].rows.1), rec => {
                    let mut binds = vec![Bind::Read(x), Bind::Read(a)];
                    binds.extend(this.deltas.iter().map(Bind::Read));
                    binds.push(Bind::ReadWrite(o));
                    rec.dispatch(p, &binds, bytemuck::bytes_of(&gpush), [1, 1, 1])
                });
            }
        }
        if let Some((atomic, partials)) = &this.fused {
            let fpush = FusedPush {
                w: w.device_address(),
                n,
                tiles: 1,
                zero: 0,
                pad: 0,
            };
            let mut list: Vec<(&str, &Pipeline, &Buffer)> =
                vec![("partials", partials, &this.partials)];
            if let Some(p) = atomic {
                list.push(("atomic", p, dw));
            }
            for (what, p, o) in list {
                time!(format!("fused backward ({what})"), rec => {
                    let binds = [
                        Bind::Read(x),
                        Bind::Read(w),
                        Bind::Read(a),
                        Bind::Read(y),
                        Bind::Read(y),
                        Bind::Write(dx),
                        Bind::ReadWrite(o),
                    ];
                    rec.dispatch(p, &binds, bytemuck::bytes_of(&fpush), [1, 1, 1])
                });
            }
        }
        time!("sum partials", rec => {
            let sum = SumPush {
                n_params: c.n_params() as u32,
                groups: 1,
            };
            rec.dispatch(
                &this.sum_partials,
                &[Bind::Read(&this.partials), Bind::ReadWrite(dw)],
                bytemuck::bytes_of(&sum),
                [this.groups(c.n_params() as u32), 1, 1],
            )
        });
        drop(bufs);
        Ok(out)
    }

    /// Weight-gradient workgroups and samples per lane for `n` samples.
    pub fn grad_grid(&self, n: u32) -> (u32, u32) {
        let lanes = mlp_codegen::GRAD_LANES;
        let per_group = lanes * self.tuning.min_samples_per_lane;
        let groups = n.div_ceil(per_group).clamp(1, self.tuning.max_groups);
        let u = self.tuning.unroll.max(1) as u32;
        let tiles = n.div_ceil(groups * lanes).div_ceil(u).max(1) * u;
        (groups, tiles)
    }

    /// Records the backward pass (the contract of [`crate::oracle::mlp::mlp_backward`]).
    /// input `[n, in]`, weights `[n_params]`, activations and output from
    /// [`GeneratedMlp::record_forward`], d_output `[n, out]`; d_input `[n, in]`
    /// (overwritten); d_weights `[n_params]` (accumulated `+=`: zero-fill it
    /// first). Needs [`GeneratedMlp::reserve`]`(n)`.
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        weights: &'a Buffer,
        activations: &'a Buffer,
        output: &'a Buffer,
        d_output: &'a Buffer,
        d_input: &'a Buffer,
        d_weights: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let c = &self.config;
        let n64 = n as u64;
        Self::check("input", input, n64 * c.n_input as u64)?;
        Self::check("weights", weights, c.n_params() as u64)?;
        Self::check(
            "activations",
            activations,
            c.activations_len(n as usize) as u64,
        )?;
        Self::check("output", output, n64 * c.n_output as u64)?;
        Self::check("d_output", d_output, n64 * c.n_output as u64)?;
        Self::check("d_input", d_input, n64 * c.n_input as u64)?;
        Self::check("d_weights", d_weights, c.n_params() as u64)?;
        if n == 0 {
            return Ok(());
        }
        let b = MlpBuffers {
            input,
            weights,
            output,
            activations,
            d_output,
            d_input,
            d_weights,
        };
        if self.fused.is_some() {
            let (groups, tiles) = self.grad_grid(n);
            self.record_fused_backward(rec, &b, n, groups, tiles)?;
            return self.record_sum_partials(rec, d_weights, groups);
        }
        if n > self.capacity {
            return Err(Error::Invalid(format!(
                "generated mlp backward of {n} samples: call reserve({n}) first (room for {})",
                self.capacity
            )));
        }
        self.record_data_grad(rec, &b, n, self.groups(n))?;
        self.record_weight_grad(rec, input, activations, d_weights, n)
    }

    /// The weight-gradient half of [`GeneratedMlp::record_backward`], from the
    /// deltas its data half stored (exposed for timing the halves apart).
    pub fn record_weight_grad<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        activations: &'a Buffer,
        d_weights: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 || n > self.capacity || self.fused.is_some() {
            return Ok(());
        }
        let (groups, tiles) = self.grad_grid(n);
        let out = match self.variant {
            GradVariant::Atomic => d_weights,
            GradVariant::Partials => &self.partials,
        };
        let push = GradPush { n, tiles, zero: 0 };
        for g in &self.grads {
            self.record_grad_block(rec, g, input, activations, out, &push, groups)?;
        }
        self.record_sum_partials(rec, d_weights, groups)
    }

    /// The fused backward kernel of the current variant (weight gradient into
    /// `b.d_weights` with atomics, else into the partials).
    fn record_fused_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        b: &MlpBuffers<'a>,
        n: u32,
        groups: u32,
        tiles: u32,
    ) -> Result<()> {
        let (atomic, partials) = self
            .fused
            .as_ref()
            .expect("the fused backward kernels exist when fused");
        let push = FusedPush {
            w: b.weights.device_address(),
            n,
            tiles,
            zero: 0,
            pad: 0,
        };
        let mut binds = vec![
            Bind::Read(b.input),
            Bind::Read(b.weights),
            Bind::Read(b.activations),
            Bind::Read(b.output),
            Bind::Read(b.d_output),
            Bind::Write(b.d_input),
        ];
        let pipeline = match self.variant {
            GradVariant::Atomic => {
                binds.push(Bind::ReadWrite(b.d_weights));
                atomic
                    .as_ref()
                    .expect("Atomic is only selectable with atomics")
            }
            GradVariant::Partials => {
                binds.push(Bind::Write(&self.partials));
                partials
            }
        };
        rec.dispatch(pipeline, &binds, bytemuck::bytes_of(&push), [groups, 1, 1])
    }

    /// The data-gradient kernel of the split backward (`d_input` and the
    /// per-layer deltas).
    fn record_data_grad<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        b: &MlpBuffers<'a>,
        n: u32,
        groups: u32,
    ) -> Result<()> {
        let push = BwdPush {
            w: b.weights.device_address(),
            n,
            zero: 0,
        };
        let mut binds = vec![
            Bind::Read(b.weights),
            Bind::Read(b.activations),
            Bind::Read(b.output),
            Bind::Read(b.d_output),
            Bind::Write(b.d_input),
        ];
        binds.extend(self.deltas.iter().map(Bind::Write));
        rec.dispatch(
            self.backward
                .as_ref()
                .expect("the split backward kernels exist unless fused"),
            &binds,
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }

    /// One weight-gradient block's kernel of the current variant, into `out`
    /// (`d_weights` with atomics, else the partials).
    #[allow(clippy::too_many_arguments)]
    fn record_grad_block<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        g: &'a GradKernel,
        input: &'a Buffer,
        activations: &'a Buffer,
        out: &'a Buffer,
        push: &GradPush,
        groups: u32,
    ) -> Result<()> {
        let mut binds = vec![Bind::Read(input), Bind::Read(activations)];
        binds.extend(self.deltas.iter().map(Bind::Read));
        let pipeline = match self.variant {
            GradVariant::Atomic => {
                binds.push(Bind::ReadWrite(out));
                g.atomic
                    .as_ref()
                    .expect("Atomic is only selectable with atomics")
            }
            GradVariant::Partials => {
                binds.push(Bind::Write(out));
                &g.partials
            }
        };
        rec.dispatch(pipeline, &binds, bytemuck::bytes_of(push), [groups, 1, 1])
    }

    fn record_sum_partials<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        d_weights: &'a Buffer,
        groups: u32,
    ) -> Result<()> {
        let c = &self.config;
        if self.variant == GradVariant::Partials {
            let sum = SumPush {
                n_params: c.n_params() as u32,
                groups,
            };
            rec.dispatch(
                &self.sum_partials,
                &[Bind::Read(&self.partials), Bind::ReadWrite(d_weights)],
                bytemuck::bytes_of(&sum),
                [self.groups(c.n_params() as u32), 1, 1],
            )?;
        }
        Ok(())
    }
}

/// Floating-point operations of one forward pass over `n` samples (2 per multiply-add).
pub fn forward_flops(config: &MlpConfig, n: u64) -> f64 {
    2.0 * n as f64 * config.n_params() as f64
}

/// Floating-point operations of one backward pass: input gradients plus weight
/// gradients (twice the forward), not counting the elementwise work.
pub fn backward_flops(config: &MlpConfig, n: u64) -> f64 {
    2.0 * forward_flops(config, n)
}
