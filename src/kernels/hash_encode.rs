//! Host side of the multiresolution hash encoding (Instant-NGP):
//! `glsl/hash_encode_fwd.comp` (forward), `glsl/hash_encode_bwd_atomic.comp` or
//! `glsl/hash_encode_bwd_cas.comp` (backward to the table) and
//! `glsl/hash_encode_bwd_pos.comp` (backward to the positions).
//! Oracle: [`crate::oracle::hash_encode`], which also owns the level math.

use crate::error::{Error, Result};
use crate::oracle::hash_encode::{levels, total_entries};
pub use crate::oracle::hash_encode::{HashGridConfig, LevelInfo};
use crate::push_constants;
use crate::rng::Rng;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in every `glsl/hash_encode*.comp`.
    pub struct HashEncodePush {
        /// First sample of the dispatch.
        pub base: u32,
        /// Samples in total.
        pub n: u32,
        /// Levels L.
        pub n_levels: u32,
    }
}

/// How the backward pass to the table accumulates into `d_table`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableGradVariant {
    /// `atomicAdd` on floats (`shaderBufferFloat32AtomicAdd`):
    /// `glsl/hash_encode_bwd_atomic.comp`.
    FloatAtomic,
    /// A compare-and-swap loop on the float's bits, for devices without float
    /// atomics: `glsl/hash_encode_bwd_cas.comp`.
    CompareSwap,
}

impl TableGradVariant {
    /// The variant a device supports best.
    pub fn for_device(ctx: &Context) -> Self {
        if ctx.info().float_atomic_add {
            TableGradVariant::FloatAtomic
        } else {
            TableGradVariant::CompareSwap
        }
    }
}

/// The hash encoding's kernels, with the level table uploaded once.
pub struct HashEncoding {
    config: HashGridConfig,
    levels: Vec<LevelInfo>,
    level_buffer: Buffer,
    variant: TableGradVariant,
    forward: Pipeline,
    backward_table: Pipeline,
    backward_position: Pipeline,
    /// Most workgroups along x in one dispatch (the device's limit).
    max_groups: u32,
}

impl HashEncoding {
    /// Builds the kernels for `config`, with the table-gradient variant the
    /// device supports best ([`TableGradVariant::for_device`]).
    pub fn new(ctx: &Context, config: &HashGridConfig) -> Result<Self> {
        Self::with_variant(ctx, config, TableGradVariant::for_device(ctx))
    }

    /// Builds the kernels with a chosen table-gradient variant;
    /// [`TableGradVariant::FloatAtomic`] fails on a device without float atomics.
    pub fn with_variant(
        ctx: &Context,
        config: &HashGridConfig,
        variant: TableGradVariant,
    ) -> Result<Self> {
        config.validate()?;
        let info = ctx.info();
        if variant == TableGradVariant::FloatAtomic && !info.float_atomic_add {
            return Err(Error::Limit(format!(
                "hash encoding: {} has no float atomic add (shaderBufferFloat32AtomicAdd); \
                 use TableGradVariant::CompareSwap",
                info.name
            )));
        }
        if config.n_levels > info.max_workgroup_count[1] {
            return Err(Error::Limit(format!(
                "hash encoding: {} levels exceed the device's {} workgroups along y",
                config.n_levels, info.max_workgroup_count[1]
            )));
        }
        let levels = levels(config);
        let level_buffer = ctx.buffer_from("hash_encode levels", &levels)?;
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let spec = [(3, Spec::U32(config.n_features_per_level))];
        let pipeline = |name: &str, spirv: &[u8], bindings: u32| {
            ctx.create_pipeline(
                &PipelineDesc::new(name, spirv, bindings)
                    .push::<HashEncodePush>()
                    .local_size([wg, 1, 1])
                    .spec(&spec),
            )
        };
        let forward = pipeline("hash_encode_fwd", shaders::HASH_ENCODE_FWD, 4)?;
        let backward_table = match variant {
            TableGradVariant::FloatAtomic => {
                pipeline("hash_encode_bwd_atomic", shaders::HASH_ENCODE_BWD_ATOMIC, 4)?
            }
            TableGradVariant::CompareSwap => {
                pipeline("hash_encode_bwd_cas", shaders::HASH_ENCODE_BWD_CAS, 4)?
            }
        };
        let backward_position = pipeline("hash_encode_bwd_pos", shaders::HASH_ENCODE_BWD_POS, 5)?;
        Ok(HashEncoding {
            config: *config,
            levels,
            level_buffer,
            variant,
            forward,
            backward_table,
            backward_position,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// Test-only: at most `groups` workgroups along x per dispatch, so tests can
    /// exercise the chunking that large inputs need.
    #[doc(hidden)]
    pub fn limit_groups_for_test(&mut self, groups: u32) {
        self.max_groups = groups.clamp(1, self.max_groups);
    }

    /// The configuration.
    pub fn config(&self) -> &HashGridConfig {
        &self.config
    }

    /// The levels, as uploaded to the kernels.
    pub fn levels(&self) -> &[LevelInfo] {
        &self.levels
    }

    /// Which backward-to-table kernel runs.
    pub fn variant(&self) -> TableGradVariant {
        self.variant
    }

    /// Floats in the table: entries times F.
    pub fn n_params(&self) -> usize {
        total_entries(&self.levels) as usize * self.config.n_features_per_level as usize
    }

    /// Floats per encoded sample: L times F.
    pub fn n_output_dims(&self) -> usize {
        self.config.n_output_dims()
    }

    /// A fresh table, `[entries, F]` f32, uniform in [-1e-4, 1e-4] as in Instant-NGP.
    pub fn init_params(&self, rng: &mut Rng) -> Vec<f32> {
        rng.vec(self.n_params(), -1e-4, 1e-4)
    }

    /// Records the forward pass over `n` samples.
    /// `positions`: [n, 3] f32 in [0, 1]; `table`: [entries, F] f32 ([`Self::n_params`]);
    /// `out`: [n, L * F] f32, overwritten.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        table: &'a Buffer,
        out: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.check("positions", positions, 3 * n as u64)?;
        self.check("table", table, self.n_params() as u64)?;
        self.check("out", out, n as u64 * self.n_output_dims() as u64)?;
        self.dispatch_chunks(
            rec,
            &self.forward,
            n,
            self.config.n_levels,
            &[
                Bind::Read(&self.level_buffer),
                Bind::Read(positions),
                Bind::Read(table),
                Bind::Write(out),
            ],
        )
    }

    /// Records the backward pass to the table over `n` samples, accumulating:
    /// `d_table += d(out)/d(table)^T d_out` (zero-fill `d_table` first, e.g. with
    /// [`Recorder::fill`], for a plain gradient).
    /// `positions`: [n, 3] f32; `d_out`: [n, L * F] f32; `d_table`: [entries, F] f32.
    pub fn record_backward_table<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        d_out: &'a Buffer,
        d_table: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.check("positions", positions, 3 * n as u64)?;
        self.check("d_out", d_out, n as u64 * self.n_output_dims() as u64)?;
        self.check("d_table", d_table, self.n_params() as u64)?;
        self.dispatch_chunks(
            rec,
            &self.backward_table,
            n,
            self.config.n_levels,
            &[
                Bind::Read(&self.level_buffer),
                Bind::Read(positions),
                Bind::Read(d_out),
                Bind::ReadWrite(d_table),
            ],
        )
    }

    /// Records the backward pass to the positions over `n` samples.
    /// `positions`: [n, 3] f32; `table`: [entries, F] f32; `d_out`: [n, L * F] f32;
    /// `d_pos`: [n, 3] f32, overwritten with `d(out)/d(positions)^T d_out`.
    pub fn record_backward_position<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        table: &'a Buffer,
        d_out: &'a Buffer,
        d_pos: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.check("positions", positions, 3 * n as u64)?;
        self.check("table", table, self.n_params() as u64)?;
        self.check("d_out", d_out, n as u64 * self.n_output_dims() as u64)?;
        self.check("d_pos", d_pos, 3 * n as u64)?;
        self.dispatch_chunks(
            rec,
            &self.backward_position,
            n,
            1,
            &[
                Bind::Read(&self.level_buffer),
                Bind::Read(positions),
                Bind::Read(table),
                Bind::Read(d_out),
                Bind::Write(d_pos),
            ],
        )
    }

    /// Fails unless `buffer` holds at least `floats` f32 values.
    fn check(&self, what: &str, buffer: &Buffer, floats: u64) -> Result<()> {
        if buffer.size() < 4 * floats {
            return Err(Error::Invalid(format!(
                "hash encoding: {what} buffer '{}' holds {} bytes, needs {}",
                buffer.name(),
                buffer.size(),
                4 * floats
            )));
        }
        Ok(())
    }

    /// Dispatches `pipeline` over `n` samples along x (in chunks of at most
    /// `max_groups` workgroups) and `groups_y` workgroups along y.
    fn dispatch_chunks<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        pipeline: &'a Pipeline,
        n: u32,
        groups_y: u32,
        binds: &[Bind<'a>],
    ) -> Result<()> {
        let wg = pipeline.local_size()[0] as u64;
        let per_dispatch = wg * self.max_groups as u64;
        let mut base = 0u64;
        while base < n as u64 {
            let count = (n as u64 - base).min(per_dispatch);
            let push = HashEncodePush {
                base: base as u32,
                n,
                n_levels: self.config.n_levels,
            };
            rec.dispatch(
                pipeline,
                binds,
                bytemuck::bytes_of(&push),
                [count.div_ceil(wg) as u32, groups_y, 1],
            )?;
            base += count;
        }
        Ok(())
    }
}
