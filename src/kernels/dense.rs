//! Host side of the dense MLP: kernels generated per layer by
//! [`crate::codegen::dense`] and compiled at run time ([`crate::codegen::compile`],
//! cached like `mlp_fast`'s), plus `glsl/dense_delta.comp`; oracle: [`crate::oracle::dense`].
//!
//! Contract: input `[n, n_input]`, output `[n, n_output]`, parameters and
//! their gradient `[n_params]` in [`DenseConfig`]'s layout. The [`DenseMlp`]
//! owns the per-sample scratch (each layer's output, sine layers'
//! pre-activations, the deltas and the data gradients) for up to
//! [`DenseMlp::reserve`]d samples.
//!
//! Per layer, the forward is one dispatch per block of rows
//! ([`DenseTuning::macs_per_kernel`] multiply-adds per invocation), and the
//! backward is the delta kernel, one weight-gradient dispatch per block of
//! rows ([`DenseTuning::max_grad_weights`] accumulators per lane, float
//! atomics) and one data-gradient dispatch per block of input columns.

use std::collections::HashMap;

use crate::codegen::compile::compile_glsl;
use crate::codegen::dense::{self as dense_codegen, GRAD_LANES};
use crate::error::{Error, Result};
pub use crate::oracle::dense::{DenseActivation, DenseConfig, DenseInit, DenseLayer};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` of [`dense_codegen::generate_forward`].
    pub struct DenseFwdPush { pub w: u64, pub bias: u64, pub n: u32, pub out_stride: u32, pub row0: u32, pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` of [`dense_codegen::generate_backward_data`].
    pub struct DenseBwdPush { pub w: u64, pub n: u32, pub dx_stride: u32, pub col0: u32, pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` of [`dense_codegen::generate_weight_grad`].
    pub struct DenseGradPush { pub n: u32, pub tiles: u32, pub row0: u32, pub col0: u32, pub w_base: u32, pub b_base: u32, pub zero: u32 }
}
push_constants! {
    /// Mirrors `Push` in `glsl/dense_delta.comp`.
    pub struct DenseDeltaPush { pub count: u32, pub w0: f32 }
}

/// Block sizes of the generated kernels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DenseTuning {
    /// Multiply-adds per invocation of a forward or data-gradient kernel:
    /// the block of rows (columns) it computes. Larger blocks load each
    /// input fewer times (lavapipe's cost) but compile longer: on a NeRF
    /// trunk (16384 samples) 4096 ran the forward at 27 GFLOP/s, 8192 at 44,
    /// with first dispatches of a few seconds per kernel.
    pub macs_per_kernel: usize,
    /// Lane-local accumulators per weight-gradient kernel (a block of rows).
    pub max_grad_weights: usize,
    /// Samples each lane accumulates at least before the cross-lane reduction.
    pub min_samples_per_lane: u32,
    /// Most workgroups of a weight-gradient dispatch.
    pub max_groups: u32,
    /// Samples per lane per loop iteration of the weight-gradient kernels
    /// (each lane-local sum written once per iteration).
    pub grad_unroll: usize,
}

impl DenseTuning {
    /// Lavapipe: few long-running workgroups; GPUs: many short ones.
    /// `VKNERF_DENSE_MACS`, `VKNERF_DENSE_GRAD_WEIGHTS` and
    /// `VKNERF_DENSE_GRAD_UNROLL` override the block sizes (for tuning runs).
    pub fn for_device(ctx: &Context) -> Self {
        let cpu = ctx.info().device_type == "CPU";
        let env = |name: &str, default: usize| {
            std::env::var(name)
                .ok()
                .and_then(|v| v.parse().ok())
                .filter(|&v: &usize| v > 0)
                .unwrap_or(default)
        };
        DenseTuning {
            macs_per_kernel: env("VKNERF_DENSE_MACS", 8192),
            max_grad_weights: env("VKNERF_DENSE_GRAD_WEIGHTS", 1024),
            min_samples_per_lane: if cpu { 512 } else { 16 },
            max_groups: if cpu { 256 } else { 1024 },
            grad_unroll: env("VKNERF_DENSE_GRAD_UNROLL", if cpu { 4 } else { 1 }),
        }
    }
}

/// A block of a layer's rows (or columns) and the pipeline that computes it.
#[derive(Debug, Clone, Copy)]
struct Block {
    first: u32,
    pipeline: usize,
}

/// One weight-gradient kernel's block: rows `row0..` of `W` times columns
/// `col0..` of input part `skip` (false: the previous layer's output, true:
/// the skip input), offsets in the kernel's load units.
#[derive(Debug, Clone, Copy)]
struct GradBlock {
    row0: u32,
    col0: u32,
    row0_view: u32,
    col0_view: u32,
    skip: bool,
    pipeline: usize,
}

struct LayerKernels {
    forward: Vec<Block>,
    /// Columns of the previous layer's output (for layer 0: of the input).
    data: Vec<Block>,
    grad: Vec<GradBlock>,
    delta: usize,
}

/// Splits `0..total` into blocks of `size` (the last one shorter).
fn blocks(total: usize, size: usize) -> Vec<(u32, u32)> {
    let size = size.max(1);
    (0..total)
        .step_by(size)
        .map(|f| (f as u32, (size.min(total - f)) as u32))
        .collect()
}

/// Per-sample scratch for up to `capacity` samples.
struct Scratch {
    /// Layer outputs but the last (written to the caller's output).
    y: Vec<Buffer>,
    /// Pre-activations of sine layers (`None` for the others).
    z: Vec<Option<Buffer>>,
    delta: Buffer,
    dy: [Buffer; 2],
    capacity: u32,
}

/// The dense MLP for one [`DenseConfig`]: every layer's kernels and scratch.
pub struct DenseMlp {
    config: DenseConfig,
    tuning: DenseTuning,
    pipelines: Vec<Pipeline>,
    layers: Vec<LayerKernels>,
    scratch: Option<Scratch>,
    workgroup: u32,
    /// `maxComputeWorkGroupCount` x and y.
    max_groups: [u32; 2],
}

impl std::fmt::Debug for DenseMlp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DenseMlp")
            .field("config", &self.config)
            .field("tuning", &self.tuning)
            .field("pipelines", &self.pipelines.len())
            .finish()
    }
}

impl DenseMlp {
    /// Generates and builds every kernel for `config` with [`DenseTuning::for_device`].
    pub fn new(ctx: &Context, config: &DenseConfig) -> Result<Self> {
        Self::with_tuning(ctx, config, DenseTuning::for_device(ctx))
    }

    /// [`DenseMlp::new`] with explicit block sizes.
    pub fn with_tuning(ctx: &Context, config: &DenseConfig, tuning: DenseTuning) -> Result<Self> {
        config.validate()?;
        let info = ctx.info();
        if !info.float_atomic_add {
            return Err(Error::Limit(
                "the dense MLP's weight gradient adds with f32 buffer atomics \
                 (shaderBufferFloat32AtomicAdd), which this device lacks; choose another device \
                 with VKNERF_DEVICE"
                    .into(),
            ));
        }
        if !info.subgroup_shuffle || info.max_subgroup_size < GRAD_LANES {
            return Err(Error::Limit(format!(
                "the dense MLP's weight gradient reduces over {GRAD_LANES}-lane subgroups with \
                 shuffles; this device's subgroups have at most {} lanes",
                info.max_subgroup_size
            )));
        }
        let workgroup = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let mut pipelines: Vec<Pipeline> = Vec::new();
        let mut by_source: HashMap<String, usize> = HashMap::new();
        let mut generated = |name: &str,
                             src: String,
                             bindings: u32,
                             push: (u32, &[u32]),
                             wg: u32,
                             pipelines: &mut Vec<Pipeline>|
         -> Result<usize> {
            if let Some(&i) = by_source.get(&src) {
                return Ok(i);
            }
            let (spirv, _, _) = compile_glsl(name, &src)?;
            let mut desc = PipelineDesc::new(name, &spirv, bindings).local_size([wg, 1, 1]);
            desc = crate::codegen::mlp::declare_texel_bindings(desc, &src);
            desc.push_constant_bytes = push.0;
            desc.push_offsets = push.1;
            if wg == GRAD_LANES && info.subgroup_size < wg {
                desc.subgroup_size = Some(wg);
            }
            pipelines.push(ctx.create_pipeline(&desc)?);
            by_source.insert(src, pipelines.len() - 1);
            Ok(pipelines.len() - 1)
        };
        use crate::vk::PushConstants;
        let fwd_push = (
            std::mem::size_of::<DenseFwdPush>() as u32,
            DenseFwdPush::OFFSETS,
        );
        let bwd_push = (
            std::mem::size_of::<DenseBwdPush>() as u32,
            DenseBwdPush::OFFSETS,
        );
        let grad_push = (
            std::mem::size_of::<DenseGradPush>() as u32,
            DenseGradPush::OFFSETS,
        );
        let mut deltas: HashMap<u32, usize> = HashMap::new();
        let mut layers = Vec::new();
        for (l, layer) in config.layers.iter().enumerate() {
            let (cols, out) = config.layer_dims(l);
            let cols_total = cols;
            let a = config.layer_prev_width(l);
            let b = cols - a;
            let save_z = layer.activation.needs_pre_activation();
            let act = layer.activation;
            let mut forward = Vec::new();
            let rows = dense_codegen::forward_block(cols, out, tuning.macs_per_kernel);
            for (first, len) in blocks(out, rows) {
                let bindings = 3 + (b > 0) as u32 + save_z as u32;
                let p = generated(
                    &format!("dense_forward_l{l}"),
                    dense_codegen::generate_forward(a, b, len as usize, act, save_z),
                    bindings,
                    fwd_push,
                    workgroup,
                    &mut pipelines,
                )?;
                forward.push(Block { first, pipeline: p });
            }
            let mut data = Vec::new();
            let cblock = dense_codegen::forward_block(out, a, tuning.macs_per_kernel);
            for (first, len) in blocks(a, cblock) {
                let p = generated(
                    &format!("dense_backward_data_l{l}"),
                    dense_codegen::generate_backward_data(out, cols, len as usize),
                    3,
                    bwd_push,
                    workgroup,
                    &mut pipelines,
                )?;
                data.push(Block { first, pipeline: p });
            }
            let mut grad = Vec::new();
            // Blocks of rows x columns: each kernel loads rows + cols values
            // per sample for rows x cols multiply-adds.
            let quad_d = dense_codegen::grad_quads(out);
            let rows = out.min(32);
            for (row0, rlen) in blocks(out, rows) {
                for (skip, part) in [(false, a), (true, b)] {
                    if part == 0 {
                        continue;
                    }
                    let quad_x = dense_codegen::grad_quads(part);
                    let mut cols = part.min((tuning.max_grad_weights / rlen as usize).max(4));
                    if quad_x && cols < part {
                        cols = (cols / 4).max(1) * 4;
                    }
                    for (col0, clen) in blocks(part, cols) {
                        let bias = !skip && col0 == 0;
                        let p = generated(
                            &format!("dense_weight_grad_l{l}"),
                            dense_codegen::generate_weight_grad(
                                part,
                                out,
                                cols_total,
                                rlen as usize,
                                clen as usize,
                                bias,
                                tuning.grad_unroll,
                            ),
                            3,
                            grad_push,
                            GRAD_LANES,
                            &mut pipelines,
                        )?;
                        let view = |v: u32, quad: bool| if quad { v / 4 } else { v };
                        grad.push(GradBlock {
                            row0,
                            col0: col0 + if skip { a as u32 } else { 0 },
                            row0_view: view(row0, quad_d),
                            col0_view: view(col0, quad_x),
                            skip,
                            pipeline: p,
                        });
                    }
                }
            }
            let code = act.code();
            let delta = match deltas.get(&code) {
                Some(&i) => i,
                None => {
                    let spec = [(3, Spec::U32(code))];
                    pipelines.push(
                        ctx.create_pipeline(
                            &PipelineDesc::new("dense_delta", shaders::DENSE_DELTA, 4)
                                .push::<DenseDeltaPush>()
                                .local_size([workgroup, 1, 1])
                                .spec(&spec),
                        )?,
                    );
                    deltas.insert(code, pipelines.len() - 1);
                    pipelines.len() - 1
                }
            };
            layers.push(LayerKernels {
                forward,
                data,
                grad,
                delta,
            });
        }
        Ok(DenseMlp {
            config: config.clone(),
            tuning,
            pipelines,
            layers,
            scratch: None,
            workgroup,
            max_groups: [info.max_workgroup_count[0], info.max_workgroup_count[1]],
        })
    }

    /// The configuration it was built from.
    pub fn config(&self) -> &DenseConfig {
        &self.config
    }

    /// The block sizes in use.
    pub fn tuning(&self) -> DenseTuning {
        self.tuning
    }

    /// Distinct generated and static pipelines.
    pub fn pipeline_count(&self) -> usize {
        self.pipelines.len()
    }

    /// Samples one call may take (0 before [`DenseMlp::reserve`]).
    pub fn capacity(&self) -> u32 {
        self.scratch.as_ref().map_or(0, |s| s.capacity)
    }

    /// Makes room for up to `n` samples per call.
    pub fn reserve(&mut self, ctx: &Context, n: u32) -> Result<()> {
        if n <= self.capacity() {
            return Ok(());
        }
        let c = &self.config;
        let n64 = n.max(1) as u64;
        let last = c.n_layers() - 1;
        let mut y = Vec::new();
        let mut z = Vec::new();
        let mut widest_out = 1u64;
        let mut widest_prev = 1u64;
        for (l, layer) in c.layers.iter().enumerate() {
            let (_, out) = c.layer_dims(l);
            widest_out = widest_out.max(out as u64);
            widest_prev = widest_prev.max(c.layer_prev_width(l) as u64);
            if l < last {
                y.push(ctx.create_buffer(&format!("dense y{l}"), 4 * n64 * out as u64)?);
            }
            z.push(if layer.activation.needs_pre_activation() {
                Some(ctx.create_buffer(&format!("dense z{l}"), 4 * n64 * out as u64)?)
            } else {
                None
            });
        }
        self.scratch = Some(Scratch {
            y,
            z,
            delta: ctx.create_buffer("dense delta", 4 * n64 * widest_out)?,
            dy: [
                ctx.create_buffer("dense dy 0", 4 * n64 * widest_prev)?,
                ctx.create_buffer("dense dy 1", 4 * n64 * widest_prev)?,
            ],
            capacity: n,
        });
        Ok(())
    }

    fn check(what: &str, buffer: &Buffer, floats: u64) -> Result<()> {
        if buffer.size() < floats * 4 {
            return Err(Error::Invalid(format!(
                "dense mlp {what}: buffer '{}' holds {} bytes, needs {}",
                buffer.name(),
                buffer.size(),
                floats * 4
            )));
        }
        Ok(())
    }

    fn scratch_for(&self, n: u32) -> Result<&Scratch> {
        match &self.scratch {
            Some(s) if n <= s.capacity => Ok(s),
            _ => Err(Error::Invalid(format!(
                "dense mlp of {n} samples: call reserve({n}) first (room for {})",
                self.capacity()
            ))),
        }
    }

    /// Records the forward pass: input `[n, n_input]`, params `[n_params]`,
    /// output `[n, n_output]` (written). Saves what
    /// [`DenseMlp::record_backward`] needs in the scratch.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        params: &'a Buffer,
        output: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let c = &self.config;
        let n64 = n as u64;
        Self::check("input", input, n64 * c.n_input as u64)?;
        Self::check("params", params, c.n_params() as u64)?;
        Self::check("output", output, n64 * c.n_output() as u64)?;
        if n == 0 {
            return Ok(());
        }
        let sc = self.scratch_for(n)?;
        let last = c.n_layers() - 1;
        let addr = params.device_address();
        let groups = [n.div_ceil(self.workgroup), 1, 1];
        for (l, kernels) in self.layers.iter().enumerate() {
            let (cols, out) = c.layer_dims(l);
            let xa = if l == 0 { input } else { &sc.y[l - 1] };
            let y = if l == last { output } else { &sc.y[l] };
            for blk in &kernels.forward {
                let push = DenseFwdPush {
                    w: addr + 4 * (c.weight_offset(l) + blk.first as usize * cols) as u64,
                    bias: addr + 4 * (c.bias_offset(l) + blk.first as usize) as u64,
                    n,
                    out_stride: out as u32,
                    row0: blk.first,
                    zero: 0,
                };
                let mut binds = vec![Bind::Read(xa), Bind::Read(params), Bind::Write(y)];
                if c.layers[l].skip {
                    binds.push(Bind::Read(input));
                }
                if let Some(z) = &sc.z[l] {
                    binds.push(Bind::Write(z));
                }
                rec.dispatch(
                    &self.pipelines[blk.pipeline],
                    &binds,
                    bytemuck::bytes_of(&push),
                    groups,
                )?;
            }
        }
        Ok(())
    }

    /// Records the backward pass after [`DenseMlp::record_forward`] on the
    /// same input and params: d_output `[n, n_output]`; d_params `[n_params]`
    /// accumulated (`+=`: zero-fill it first); d_input `[n, n_input]`
    /// overwritten when given (networks without skip connections only).
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        params: &'a Buffer,
        output: &'a Buffer,
        d_output: &'a Buffer,
        d_input: Option<&'a Buffer>,
        d_params: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let c = &self.config;
        let n64 = n as u64;
        Self::check("input", input, n64 * c.n_input as u64)?;
        Self::check("params", params, c.n_params() as u64)?;
        Self::check("output", output, n64 * c.n_output() as u64)?;
        Self::check("d_output", d_output, n64 * c.n_output() as u64)?;
        Self::check("d_params", d_params, c.n_params() as u64)?;
        if let Some(d) = d_input {
            Self::check("d_input", d, n64 * c.n_input as u64)?;
            if c.layers.iter().any(|l| l.skip) {
                return Err(Error::Invalid(
                    "dense mlp: the input gradient of a network with skip connections is not \
                     computed on the device (its encodings have no parameters); pass no d_input"
                        .into(),
                ));
            }
        }
        if n == 0 {
            return Ok(());
        }
        let sc = self.scratch_for(n)?;
        let last = c.n_layers() - 1;
        let addr = params.device_address();
        let groups = [n.div_ceil(self.workgroup), 1, 1];
        let per_group = GRAD_LANES * self.tuning.min_samples_per_lane.max(1);
        let grad_groups = n
            .div_ceil(per_group)
            .clamp(1, self.tuning.max_groups.max(1));
        let unroll = self.tuning.grad_unroll.max(1) as u32;
        let tiles = n.div_ceil(grad_groups * GRAD_LANES).div_ceil(unroll).max(1) * unroll;
        let mut dy: &Buffer = d_output;
        for l in (0..=last).rev() {
            let kernels = &self.layers[l];
            let layer = &c.layers[l];
            let (cols, out) = c.layer_dims(l);
            let y = if l == last { output } else { &sc.y[l] };
            let z = sc.z[l].as_ref().unwrap_or(y);
            let count = n * out as u32;
            rec.dispatch(
                &self.pipelines[kernels.delta],
                &[
                    Bind::Read(dy),
                    Bind::Read(y),
                    Bind::Read(z),
                    Bind::Write(&sc.delta),
                ],
                bytemuck::bytes_of(&DenseDeltaPush {
                    count,
                    w0: layer.activation.w0(),
                }),
                self.pipelines[kernels.delta]
                    .grid_for(count as u64, self.max_groups)
                    .ok_or_else(|| {
                        Error::Limit(format!(
                            "dense mlp: {count} gradient elements need more workgroups than the \
                             device allows; use smaller batches"
                        ))
                    })?,
            )?;
            let xa = if l == 0 { input } else { &sc.y[l - 1] };
            for blk in &kernels.grad {
                let push = DenseGradPush {
                    n,
                    tiles,
                    row0: blk.row0_view,
                    col0: blk.col0_view,
                    w_base: (c.weight_offset(l) + blk.row0 as usize * cols + blk.col0 as usize)
                        as u32,
                    b_base: (c.bias_offset(l) + blk.row0 as usize) as u32,
                    zero: 0,
                };
                let x = if blk.skip { input } else { xa };
                rec.dispatch(
                    &self.pipelines[blk.pipeline],
                    &[
                        Bind::Read(x),
                        Bind::Read(&sc.delta),
                        Bind::ReadWrite(d_params),
                    ],
                    bytemuck::bytes_of(&push),
                    [grad_groups, 1, 1],
                )?;
            }
            let dx = match (l, d_input) {
                (0, None) => break,
                (0, Some(d)) => d,
                _ => &sc.dy[l % 2],
            };
            let stride = c.layer_prev_width(l) as u32;
            for blk in &kernels.data {
                let push = DenseBwdPush {
                    w: addr + 4 * (c.weight_offset(l) + blk.first as usize) as u64,
                    n,
                    dx_stride: stride,
                    col0: blk.first,
                    zero: 0,
                };
                rec.dispatch(
                    &self.pipelines[blk.pipeline],
                    &[Bind::Read(&sc.delta), Bind::Write(dx), Bind::Read(params)],
                    bytemuck::bytes_of(&push),
                    groups,
                )?;
            }
            dy = dx;
        }
        Ok(())
    }
}

/// Floating-point operations of one forward pass over `n` samples (2 per multiply-add).
pub fn forward_flops(config: &DenseConfig, n: u64) -> f64 {
    2.0 * n as f64 * config.macs_per_sample() as f64
}
