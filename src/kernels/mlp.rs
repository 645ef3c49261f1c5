//! Host side of the fully fused MLP: `glsl/mlp_forward.comp`,
//! `glsl/mlp_inference.comp`, `glsl/mlp_backward_atomic.comp`,
//! `glsl/mlp_backward_partials.comp` and `glsl/mlp_sum_partials.comp`;
//! oracle: [`crate::oracle::mlp`].
//!
//! Shapes (all f32, row-major): input `[n, in]`, output `[n, out]` (after the
//! output activation), saved activations `[n_hidden_layers, n, H]` (after each
//! hidden ReLU), weights and their gradient `[n_params]` in the layout of
//! [`MlpConfig`] (layer 0 `[H, in]`, then `[H, H]` matrices, then `[out, H]`).
//!
//! The forward pass is one dispatch for the whole network. The backward pass
//! is one dispatch with float atomics ([`GradReduction::FloatAtomics`]), or two
//! without ([`GradReduction::Partials`]: per-workgroup partial gradients in a
//! scratch buffer owned by the [`FusedMlp`], then a deterministic sum). Each
//! workgroup handles one tile of [`FusedMlp::workgroup_size`] samples; a batch
//! of more tiles than one dispatch may hold (`maxComputeWorkGroupCount`, or
//! [`FusedMlp::partial_groups`] for the partials variant) is split over several
//! dispatches (pairs), recorded in order.
//!
//! Mapping (simple on purpose; a later kernel generator replaces it): one
//! invocation per sample, hidden state in private arrays, loops over layers
//! and neurons, weights read from a storage buffer. The workgroup size and
//! hidden width are specialization constants.

use crate::error::{Error, Result};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

pub use crate::oracle::mlp::{Activation, MlpConfig, OutputActivation};

push_constants! {
    /// Mirrors `Push` in `glsl/common/mlp_common.glsl`.
    pub struct MlpPush {
        pub n: u32,
        pub n_in: u32,
        pub n_out: u32,
        pub n_hidden: u32,
        pub out_act: u32,
        pub n_params: u32,
        pub first_tile: u32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/mlp_sum_partials.comp`.
    pub struct SumPartialsPush {
        pub n_params: u32,
        pub n_groups: u32,
    }
}

/// How the backward pass adds the workgroups' weight gradients together.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GradReduction {
    /// `atomicAdd` on f32 into `d_weights` (`shaderBufferFloat32AtomicAdd`).
    FloatAtomics,
    /// Each workgroup writes its partial gradient to its own row of a scratch
    /// buffer `[n_groups, n_params]`; a second kernel sums the rows into
    /// `d_weights` in a fixed order (deterministic, no atomics needed).
    Partials,
}

/// Largest workgroup the kernels use (fewer where the device allows fewer).
const MAX_WORKGROUP: u32 = 128;
/// Largest weight chunk reduced per round through shared memory.
const MAX_CHUNK: u32 = 1024;
/// Scratch memory the partials variant may use (also capped by the device's
/// storage-buffer range).
const PARTIALS_BUDGET_BYTES: u64 = 32 << 20;
/// Most workgroups per dispatch of the partials variant (rows of its scratch buffer).
const MAX_PARTIAL_GROUPS: u64 = 1024;

/// The fully fused MLP, forward and backward, for one [`MlpConfig`].
pub struct FusedMlp {
    config: MlpConfig,
    forward: Pipeline,
    inference: Pipeline,
    backward_atomic: Option<Pipeline>,
    backward_partials: Pipeline,
    sum_partials: Pipeline,
    reduction: GradReduction,
    /// `[partial_groups, n_params]` f32, made when the partials variant is first selected.
    scratch: Option<Buffer>,
    partial_groups: u32,
    workgroup: u32,
    chunk: u32,
    max_groups: u32,
    max_storage_range: u64,
}

impl std::fmt::Debug for FusedMlp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedMlp")
            .field("config", &self.config)
            .field("reduction", &self.reduction)
            .field("workgroup", &self.workgroup)
            .field("chunk", &self.chunk)
            .field("partial_groups", &self.partial_groups)
            .finish()
    }
}

fn prev_power_of_two(v: u32) -> u32 {
    if v == 0 {
        0
    } else {
        1 << (31 - v.leading_zeros())
    }
}

impl FusedMlp {
    /// Validates `config` and builds the pipelines. The workgroup size (at
    /// most 128, a multiple of the largest subgroup size where possible) and
    /// the shared-memory weight chunk (half of the device's shared memory at
    /// most) come from the device's properties. The gradient reduction is
    /// [`GradReduction::FloatAtomics`] where the device has f32 buffer atomic
    /// add, else [`GradReduction::Partials`].
    pub fn new(ctx: &Context, config: &MlpConfig) -> Result<Self> {
        config.validate()?;
        let info = ctx.info();
        if !info.subgroup_arithmetic {
            return Err(Error::Limit(
                "the fused MLP's backward pass needs subgroup arithmetic operations in compute \
                 shaders, which this device lacks; choose another device with VKNERF_DEVICE"
                    .into(),
            ));
        }
        let h = config.n_neurons;
        let widest_input = config.n_input.max(h);
        let min_sg = info.min_subgroup_size.max(1);
        let max_sg = info.max_subgroup_size.max(min_sg);
        let mut wg = MAX_WORKGROUP
            .min(info.max_workgroup_invocations)
            .min(info.max_workgroup_size[0]);
        if wg >= max_sg {
            wg -= wg % max_sg;
        }
        // Shared memory: partial[max_subgroups * chunk] floats; each chunk must
        // hold at least one row of the widest layer. Shrink the workgroup until it fits.
        let (max_subgroups, chunk) = loop {
            let max_subgroups = wg.div_ceil(min_sg);
            let budget_floats = info.max_shared_memory / 2 / 4;
            let chunk = prev_power_of_two((budget_floats / max_subgroups).min(MAX_CHUNK));
            if chunk >= widest_input {
                break (max_subgroups, chunk);
            }
            if wg <= min_sg {
                return Err(Error::Limit(format!(
                    "the fused MLP needs {} bytes of shared memory per subgroup for a layer \
                     input of width {widest_input}, the device has {} bytes in all \
                     (maxComputeSharedMemorySize); use a smaller n_neurons or n_input_dims \
                     (the preset's network)",
                    widest_input * 4 * 2,
                    info.max_shared_memory
                )));
            }
            wg = (wg / 2).max(min_sg);
        };
        let array_w = h.max(crate::oracle::mlp::MAX_IO_DIMS);
        let fwd_spec = [(3, Spec::U32(h)), (4, Spec::U32(array_w))];
        let bwd_spec = [
            (3, Spec::U32(h)),
            (4, Spec::U32(array_w)),
            (5, Spec::U32(max_subgroups)),
            (6, Spec::U32(chunk)),
        ];
        let forward = ctx.create_pipeline(
            &PipelineDesc::new("mlp_forward", shaders::MLP_FORWARD, 4)
                .push::<MlpPush>()
                .local_size([wg, 1, 1])
                .spec(&fwd_spec),
        )?;
        let inference = ctx.create_pipeline(
            &PipelineDesc::new("mlp_inference", shaders::MLP_INFERENCE, 3)
                .push::<MlpPush>()
                .local_size([wg, 1, 1])
                .spec(&fwd_spec),
        )?;
        // A module with float-atomic instructions is rejected by a device
        // without the feature, so it is only built where the feature exists.
        let backward_atomic = if info.float_atomic_add {
            Some(
                ctx.create_pipeline(
                    &PipelineDesc::new("mlp_backward_atomic", shaders::MLP_BACKWARD_ATOMIC, 7)
                        .push::<MlpPush>()
                        .local_size([wg, 1, 1])
                        .spec(&bwd_spec),
                )?,
            )
        } else {
            None
        };
        let backward_partials = ctx.create_pipeline(
            &PipelineDesc::new("mlp_backward_partials", shaders::MLP_BACKWARD_PARTIALS, 7)
                .push::<MlpPush>()
                .local_size([wg, 1, 1])
                .spec(&bwd_spec),
        )?;
        let sum_wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let sum_partials = ctx.create_pipeline(
            &PipelineDesc::new("mlp_sum_partials", shaders::MLP_SUM_PARTIALS, 2)
                .push::<SumPartialsPush>()
                .local_size([sum_wg, 1, 1]),
        )?;
        let row_bytes = config.n_params() as u64 * 4;
        let budget = PARTIALS_BUDGET_BYTES.min(info.max_storage_buffer_range);
        let budget = match info.max_heap_bytes {
            0 => budget,
            h => budget.min(h),
        };
        let partial_groups = (budget / row_bytes)
            .clamp(1, MAX_PARTIAL_GROUPS)
            .min(info.max_workgroup_count[0] as u64) as u32;
        let mut mlp = FusedMlp {
            config: *config,
            forward,
            inference,
            backward_atomic,
            backward_partials,
            sum_partials,
            reduction: GradReduction::Partials,
            scratch: None,
            partial_groups,
            workgroup: wg,
            chunk,
            max_groups: info.max_workgroup_count[0],
            max_storage_range: info.max_storage_buffer_range,
        };
        let default = if mlp.backward_atomic.is_some() {
            GradReduction::FloatAtomics
        } else {
            GradReduction::Partials
        };
        mlp.set_grad_reduction(ctx, default)?;
        Ok(mlp)
    }

    /// The network's shape.
    pub fn config(&self) -> &MlpConfig {
        &self.config
    }

    /// Which weight-gradient reduction [`FusedMlp::record_backward`] uses.
    pub fn grad_reduction(&self) -> GradReduction {
        self.reduction
    }

    /// Forces a weight-gradient reduction (tests run both). Selecting
    /// [`GradReduction::Partials`] allocates its scratch buffer
    /// ([`FusedMlp::partial_groups`] x `n_params` floats) on first use;
    /// [`GradReduction::FloatAtomics`] fails on a device without f32 buffer atomic add.
    pub fn set_grad_reduction(&mut self, ctx: &Context, reduction: GradReduction) -> Result<()> {
        match reduction {
            GradReduction::FloatAtomics if self.backward_atomic.is_none() => {
                return Err(Error::Limit(
                    "GradReduction::FloatAtomics needs shaderBufferFloat32AtomicAdd \
                     (VK_EXT_shader_atomic_float), which this device lacks; use \
                     GradReduction::Partials"
                        .into(),
                ));
            }
            GradReduction::Partials if self.scratch.is_none() => {
                let bytes = self.partial_groups as u64 * self.config.n_params() as u64 * 4;
                self.scratch = Some(ctx.create_buffer("mlp partial weight gradients", bytes)?);
            }
            _ => {}
        }
        self.reduction = reduction;
        Ok(())
    }

    /// Caps the workgroups (scratch rows) per dispatch of the partials variant
    /// at `groups` (at least 1); a bigger batch takes several dispatch pairs.
    /// Less scratch memory, less parallelism; the result stays deterministic
    /// for a given cap. Reallocates the scratch buffer if one exists.
    pub fn set_partial_groups(&mut self, ctx: &Context, groups: u32) -> Result<()> {
        let groups = groups.clamp(1, self.max_groups);
        let bytes = groups as u64 * self.config.n_params() as u64 * 4;
        if bytes > self.max_storage_range {
            return Err(Error::Limit(format!(
                "mlp: {groups} partial groups need {bytes} bytes of scratch, more than the \
                 device's storage-buffer range (maxStorageBufferRange) of {} bytes; use fewer",
                self.max_storage_range
            )));
        }
        if self.scratch.is_some() {
            self.scratch = Some(ctx.create_buffer("mlp partial weight gradients", bytes)?);
        }
        self.partial_groups = groups;
        Ok(())
    }

    /// Invocations per workgroup (one sample each).
    pub fn workgroup_size(&self) -> u32 {
        self.workgroup
    }

    /// Weights reduced per round through shared memory in the backward pass.
    pub fn chunk(&self) -> u32 {
        self.chunk
    }

    /// Most workgroups per dispatch (rows of the scratch buffer) of the partials variant.
    pub fn partial_groups(&self) -> u32 {
        self.partial_groups
    }

    fn push(&self, n: u32, first_tile: u32) -> MlpPush {
        MlpPush {
            first_tile,
            n,
            n_in: self.config.n_input,
            n_out: self.config.n_output,
            n_hidden: self.config.n_hidden_layers,
            out_act: self.config.output_activation.code(),
            n_params: self.config.n_params() as u32,
        }
    }

    /// Checks that `buffer` holds at least `floats` f32 and can be bound whole.
    fn check(&self, what: &str, shape: &str, buffer: &Buffer, floats: u64, n: u32) -> Result<()> {
        let bytes = floats * 4;
        if bytes > self.max_storage_range {
            return Err(Error::Limit(format!(
                "mlp {what} {shape} needs {bytes} bytes for n = {n}, more than the device's \
                 storage-buffer range (maxStorageBufferRange) of {} bytes; split the batch",
                self.max_storage_range
            )));
        }
        if buffer.size() > self.max_storage_range {
            return Err(Error::Limit(format!(
                "mlp {what}: buffer '{}' of {} bytes exceeds the device's maxStorageBufferRange \
                 of {} bytes; use a smaller buffer",
                buffer.name(),
                buffer.size(),
                self.max_storage_range
            )));
        }
        if buffer.size() < bytes {
            return Err(Error::Invalid(format!(
                "mlp {what} {shape}: buffer '{}' holds {} bytes, n = {n} needs {bytes}",
                buffer.name(),
                buffer.size()
            )));
        }
        Ok(())
    }

    fn check_forward(
        &self,
        input: &Buffer,
        weights: &Buffer,
        output: &Buffer,
        n: u32,
    ) -> Result<()> {
        let c = &self.config;
        let n64 = n as u64;
        self.check("input", "[n, in]", input, n64 * c.n_input as u64, n)?;
        self.check("weights", "[n_params]", weights, c.n_params() as u64, n)?;
        self.check("output", "[n, out]", output, n64 * c.n_output as u64, n)
    }

    fn check_activations(&self, activations: &Buffer, n: u32) -> Result<()> {
        let floats = self.config.activations_len(n as usize) as u64;
        self.check(
            "activations",
            "[n_hidden_layers, n, H]",
            activations,
            floats,
            n,
        )
    }

    /// Splits the `n.div_ceil(workgroup)` tiles of `workgroup` samples into
    /// dispatches of at most `max_groups` workgroups: `(first_tile, groups)`.
    /// (The kernels never loop over tiles: lavapipe caps the loop iterations
    /// of an invocation, see glsl/common/mlp_common.glsl.)
    fn dispatches(&self, n: u32, max_groups: u32) -> impl Iterator<Item = (u32, u32)> {
        let tiles = n.div_ceil(self.workgroup);
        let step = max_groups.max(1);
        (0..tiles)
            .step_by(step as usize)
            .map(move |first| (first, step.min(tiles - first)))
    }

    /// Records the forward pass for training.
    /// input: `[n, in]` f32; weights: `[n_params]` f32;
    /// output: `[n, out]` f32 (written, after the output activation);
    /// activations: `[n_hidden_layers, n, H]` f32 (written, after each hidden ReLU).
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        weights: &'a Buffer,
        output: &'a Buffer,
        activations: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.check_forward(input, weights, output, n)?;
        self.check_activations(activations, n)?;
        for (first, groups) in self.dispatches(n, self.max_groups) {
            rec.dispatch(
                &self.forward,
                &[
                    Bind::Read(input),
                    Bind::Read(weights),
                    Bind::Write(output),
                    Bind::Write(activations),
                ],
                bytemuck::bytes_of(&self.push(n, first)),
                [groups, 1, 1],
            )?;
        }
        Ok(())
    }

    /// Records the forward pass for inference (no activations saved).
    /// input: `[n, in]` f32; weights: `[n_params]` f32;
    /// output: `[n, out]` f32 (written, after the output activation).
    pub fn record_inference<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        weights: &'a Buffer,
        output: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.check_forward(input, weights, output, n)?;
        for (first, groups) in self.dispatches(n, self.max_groups) {
            rec.dispatch(
                &self.inference,
                &[Bind::Read(input), Bind::Read(weights), Bind::Write(output)],
                bytemuck::bytes_of(&self.push(n, first)),
                [groups, 1, 1],
            )?;
        }
        Ok(())
    }

    /// Records the backward pass.
    /// input: `[n, in]` f32; weights: `[n_params]` f32;
    /// activations: `[n_hidden_layers, n, H]` f32 and output: `[n, out]` f32,
    /// both from [`FusedMlp::record_forward`]; d_output: `[n, out]` f32;
    /// d_input: `[n, in]` f32 (overwritten);
    /// d_weights: `[n_params]` f32 (accumulated `+=`: zero-fill it first, or
    /// leave it to accumulate over batches).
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
        self.check_forward(input, weights, output, n)?;
        self.check_activations(activations, n)?;
        self.check("d_output", "[n, out]", d_output, n64 * c.n_output as u64, n)?;
        self.check("d_input", "[n, in]", d_input, n64 * c.n_input as u64, n)?;
        self.check("d_weights", "[n_params]", d_weights, c.n_params() as u64, n)?;
        let reads = [
            Bind::Read(input),
            Bind::Read(weights),
            Bind::Read(activations),
            Bind::Read(output),
            Bind::Read(d_output),
            Bind::Write(d_input),
        ];
        match self.reduction {
            GradReduction::FloatAtomics => {
                let pipeline = self
                    .backward_atomic
                    .as_ref()
                    .expect("FloatAtomics is only selectable with the atomic pipeline");
                let mut binds = reads.to_vec();
                binds.push(Bind::ReadWrite(d_weights));
                for (first, groups) in self.dispatches(n, self.max_groups) {
                    rec.dispatch(
                        pipeline,
                        &binds,
                        bytemuck::bytes_of(&self.push(n, first)),
                        [groups, 1, 1],
                    )?;
                }
            }
            GradReduction::Partials => {
                let scratch = self
                    .scratch
                    .as_ref()
                    .expect("Partials is only selectable with its scratch buffer");
                let mut binds = reads.to_vec();
                binds.push(Bind::Write(scratch));
                let n_params = c.n_params() as u32;
                let sum_groups = self
                    .sum_partials
                    .groups_for(n_params as u64)
                    .min(self.max_groups);
                for (first, groups) in self.dispatches(n, self.partial_groups) {
                    rec.dispatch(
                        &self.backward_partials,
                        &binds,
                        bytemuck::bytes_of(&self.push(n, first)),
                        [groups, 1, 1],
                    )?;
                    let sum_push = SumPartialsPush {
                        n_params,
                        n_groups: groups,
                    };
                    rec.dispatch(
                        &self.sum_partials,
                        &[Bind::Read(scratch), Bind::ReadWrite(d_weights)],
                        bytemuck::bytes_of(&sum_push),
                        [sum_groups, 1, 1],
                    )?;
                }
            }
        }
        Ok(())
    }
}
