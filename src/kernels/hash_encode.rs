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

push_constants! {
    /// Mirrors `Push` in every `glsl/hash_encode*_lane.comp`.
    pub struct HashEncodeLanePush {
        /// First sample of the dispatch.
        pub base: u32,
        /// Samples in total.
        pub n: u32,
        /// 0 at run time: the opaque shuffle's index offset (glsl/common/opaque.glsl).
        pub zero: u32,
    }
}

/// How invocations map to the work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mapping {
    /// One invocation per (sample, level), level metadata from a buffer
    /// (`glsl/hash_encode_fwd.comp` ...): plenty of parallelism for GPUs.
    LevelPerInvocation,
    /// One invocation per sample walking every level in straight-line code,
    /// the levels' constants specialised in (`glsl/hash_encode_*_lane.comp`):
    /// the layout CPU drivers such as lavapipe run fastest (no loops, no
    /// branches, no level loads). Needs F = 2 and at most 16 levels.
    LanePerSample,
}

/// Most levels the lane-per-sample kernels expand.
pub const LANE_MAX_LEVELS: u32 = 16;

/// Levels per lane-per-sample pipeline: each dispatch then touches only a few
/// levels' tables, which stay in cache. Measured on lavapipe (BENCHMARKS.md):
/// blocks of one level are fastest at 2^18 samples; `VKNERF_HASH_LANE_BLOCK`
/// overrides it.
fn lane_block(_info: &crate::vk::DeviceInfo) -> u32 {
    std::env::var("VKNERF_HASH_LANE_BLOCK")
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
        .filter(|&b| (1..=LANE_MAX_LEVELS).contains(&b))
        .unwrap_or(1)
}

/// Specialization constants of one lane-per-sample level block (see
/// glsl/common/hash_grid_lane.glsl): slot k's scale, resolution, size, offset
/// and dense flag at ids 16 + 5k.
pub(crate) fn lane_spec(block: &[LevelInfo], base: u32, total: u32) -> Vec<(u32, Spec)> {
    let mut spec = vec![
        (4, Spec::U32(block.len() as u32)),
        (5, Spec::U32(base)),
        (6, Spec::U32(total)),
    ];
    for (k, lv) in block.iter().enumerate() {
        let id = 16 + 5 * k as u32;
        spec.extend([
            (id, Spec::F32(lv.scale)),
            (id + 1, Spec::U32(lv.resolution)),
            (id + 2, Spec::U32(lv.size)),
            (id + 3, Spec::U32(lv.offset)),
            (id + 4, Spec::Bool(lv.is_dense())),
        ]);
    }
    spec
}

impl Mapping {
    /// Lane per sample on CPU devices where the configuration allows it,
    /// level per invocation elsewhere.
    pub fn for_device(ctx: &Context, config: &HashGridConfig) -> Self {
        if ctx.info().device_type == "CPU" && Self::lane_supports(config) {
            Mapping::LanePerSample
        } else {
            Mapping::LevelPerInvocation
        }
    }

    pub(crate) fn lane_supports(config: &HashGridConfig) -> bool {
        config.n_features_per_level == 2 && config.n_levels <= LANE_MAX_LEVELS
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
    mapping: Mapping,
    lane_block: u32,
    /// One pipeline per level block (one block for the level-per-invocation mapping).
    forward: Vec<Pipeline>,
    backward_table: Vec<Pipeline>,
    backward_position: Vec<Pipeline>,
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
        Self::with_options(ctx, config, variant, Mapping::for_device(ctx, config))
    }

    /// Builds the kernels with a chosen table-gradient variant and mapping;
    /// [`Mapping::LanePerSample`] needs F = 2 and at most 16 levels.
    pub fn with_options(
        ctx: &Context,
        config: &HashGridConfig,
        variant: TableGradVariant,
        mapping: Mapping,
    ) -> Result<Self> {
        Self::build(ctx, config, variant, mapping, lane_block(ctx.info()))
    }

    /// The lane-per-sample mapping with `block` levels per pipeline (the
    /// tuning knob [`Mapping::LanePerSample`] otherwise takes from the device).
    pub fn with_lane_block(
        ctx: &Context,
        config: &HashGridConfig,
        variant: TableGradVariant,
        block: u32,
    ) -> Result<Self> {
        if !(1..=LANE_MAX_LEVELS).contains(&block) {
            return Err(Error::Invalid(format!(
                "hash encoding: a lane block of {block} levels; use 1 to {LANE_MAX_LEVELS}"
            )));
        }
        Self::build(ctx, config, variant, Mapping::LanePerSample, block)
    }

    fn build(
        ctx: &Context,
        config: &HashGridConfig,
        variant: TableGradVariant,
        mapping: Mapping,
        lane_block: u32,
    ) -> Result<Self> {
        config.validate()?;
        if mapping == Mapping::LanePerSample && !Mapping::lane_supports(config) {
            return Err(Error::Invalid(format!(
                "hash encoding: the lane-per-sample mapping needs n_features_per_level = 2 and \
                 n_levels <= {LANE_MAX_LEVELS} (got {} and {}); use Mapping::LevelPerInvocation",
                config.n_features_per_level, config.n_levels
            )));
        }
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
        let (forward, backward_table, backward_position) = match mapping {
            Mapping::LevelPerInvocation => (
                vec![pipeline("hash_encode_fwd", shaders::HASH_ENCODE_FWD, 4)?],
                vec![match variant {
                    TableGradVariant::FloatAtomic => {
                        pipeline("hash_encode_bwd_atomic", shaders::HASH_ENCODE_BWD_ATOMIC, 4)?
                    }
                    TableGradVariant::CompareSwap => {
                        pipeline("hash_encode_bwd_cas", shaders::HASH_ENCODE_BWD_CAS, 4)?
                    }
                }],
                vec![pipeline(
                    "hash_encode_bwd_pos",
                    shaders::HASH_ENCODE_BWD_POS,
                    5,
                )?],
            ),
            Mapping::LanePerSample => {
                let block = lane_block.min(config.n_levels);
                let mut fwd = Vec::new();
                let mut bwd = Vec::new();
                for base in (0..config.n_levels).step_by(block as usize) {
                    let count = block.min(config.n_levels - base);
                    let blk = &levels[base as usize..(base + count) as usize];
                    let lane = |name: &str, spirv: &[u8], bindings: u32| {
                        ctx.create_pipeline(
                            &PipelineDesc::new(name, spirv, bindings)
                                .push::<HashEncodeLanePush>()
                                .local_size([wg, 1, 1])
                                .spec(&lane_spec(blk, base, config.n_levels)),
                        )
                    };
                    fwd.push(lane(
                        "hash_encode_fwd_lane",
                        shaders::HASH_ENCODE_FWD_LANE,
                        3,
                    )?);
                    bwd.push(match variant {
                        TableGradVariant::FloatAtomic => lane(
                            "hash_encode_bwd_atomic_lane",
                            shaders::HASH_ENCODE_BWD_ATOMIC_LANE,
                            3,
                        )?,
                        TableGradVariant::CompareSwap => lane(
                            "hash_encode_bwd_cas_lane",
                            shaders::HASH_ENCODE_BWD_CAS_LANE,
                            3,
                        )?,
                    });
                }
                // The position pass sums over all levels per sample, so it runs as
                // one block: blocks would have to add to d_pos, and the surplus
                // lanes that redo the last sample would then add twice.
                let pos = ctx.create_pipeline(
                    &PipelineDesc::new(
                        "hash_encode_bwd_pos_lane",
                        shaders::HASH_ENCODE_BWD_POS_LANE,
                        4,
                    )
                    .push::<HashEncodeLanePush>()
                    .local_size([wg, 1, 1])
                    .spec(&lane_spec(&levels, 0, config.n_levels)),
                )?;
                (fwd, bwd, vec![pos])
            }
        };
        Ok(HashEncoding {
            config: *config,
            levels,
            level_buffer,
            variant,
            mapping,
            lane_block,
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

    /// How invocations map to the work.
    pub fn mapping(&self) -> Mapping {
        self.mapping
    }

    /// Levels per pipeline of the lane-per-sample mapping.
    pub fn lane_block(&self) -> u32 {
        self.lane_block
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
        match self.mapping {
            Mapping::LevelPerInvocation => self.dispatch_chunks(
                rec,
                &self.forward,
                n,
                &[
                    Bind::Read(&self.level_buffer),
                    Bind::Read(positions),
                    Bind::Read(table),
                    Bind::Write(out),
                ],
            ),
            Mapping::LanePerSample => self.dispatch_chunks(
                rec,
                &self.forward,
                n,
                &[Bind::Read(positions), Bind::Read(table), Bind::Write(out)],
            ),
        }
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
        match self.mapping {
            Mapping::LevelPerInvocation => self.dispatch_chunks(
                rec,
                &self.backward_table,
                n,
                &[
                    Bind::Read(&self.level_buffer),
                    Bind::Read(positions),
                    Bind::Read(d_out),
                    Bind::ReadWrite(d_table),
                ],
            ),
            Mapping::LanePerSample => self.dispatch_chunks(
                rec,
                &self.backward_table,
                n,
                &[
                    Bind::Read(positions),
                    Bind::Read(d_out),
                    Bind::ReadWrite(d_table),
                ],
            ),
        }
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
        match self.mapping {
            Mapping::LevelPerInvocation => self.dispatch_chunks(
                rec,
                &self.backward_position,
                n,
                &[
                    Bind::Read(&self.level_buffer),
                    Bind::Read(positions),
                    Bind::Read(table),
                    Bind::Read(d_out),
                    Bind::Write(d_pos),
                ],
            ),
            Mapping::LanePerSample => self.dispatch_chunks(
                rec,
                &self.backward_position,
                n,
                &[
                    Bind::Read(positions),
                    Bind::Read(table),
                    Bind::Read(d_out),
                    Bind::Write(d_pos),
                ],
            ),
        }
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
    /// `max_groups` workgroups); the level-per-invocation kernels also span
    /// the levels along y (except the position backward, which loops over them).
    fn dispatch_chunks<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        pipelines: &'a [Pipeline],
        n: u32,
        binds: &[Bind<'a>],
    ) -> Result<()> {
        for pipeline in pipelines {
            self.dispatch_one(
                rec,
                pipeline,
                std::ptr::eq(pipelines, &self.backward_position[..]),
                n,
                binds,
            )?;
        }
        Ok(())
    }

    fn dispatch_one<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        pipeline: &'a Pipeline,
        position_pass: bool,
        n: u32,
        binds: &[Bind<'a>],
    ) -> Result<()> {
        let lane = self.mapping == Mapping::LanePerSample;
        let groups_y = if lane || position_pass {
            1
        } else {
            self.config.n_levels
        };
        let wg = pipeline.local_size()[0] as u64;
        let per_dispatch = wg * self.max_groups as u64;
        let mut base = 0u64;
        while base < n as u64 {
            let count = (n as u64 - base).min(per_dispatch);
            let groups = [count.div_ceil(wg) as u32, groups_y, 1];
            if lane {
                let push = HashEncodeLanePush {
                    base: base as u32,
                    n,
                    zero: 0,
                };
                rec.dispatch(pipeline, binds, bytemuck::bytes_of(&push), groups)?;
            } else {
                let push = HashEncodePush {
                    base: base as u32,
                    n,
                    n_levels: self.config.n_levels,
                };
                rec.dispatch(pipeline, binds, bytemuck::bytes_of(&push), groups)?;
            }
            base += count;
        }
        Ok(())
    }
}
