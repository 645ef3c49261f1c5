//! Host side of the multiresolution hash encoding (Instant-NGP):
//! `glsl/hash_encode_fwd.comp` (forward), `glsl/hash_encode_bwd_atomic.comp` or
//! `glsl/hash_encode_bwd_cas.comp` (backward to the table; without atomics,
//! `glsl/hash_encode_bwd_partials_lane.comp` then
//! `glsl/hash_encode_bwd_partials_sum.comp`) and
//! `glsl/hash_encode_bwd_pos.comp` (backward to the positions), and their
//! lane-per-sample forms (`glsl/hash_encode_*_lane.comp`).
//! Oracle: [`crate::oracle::hash_encode`], which also owns the level math.
//!
//! A grid with [`HashGridConfig::footprint_weighting`] (Zip-NeRF's
//! anti-aliasing) takes one more per-sample input in every pass, the
//! footprint (`[n]` f32, each sample's Gaussian standard deviation in the
//! grid's `[0, 1]` units), and weights each level by
//! [`crate::oracle::hash_encode::footprint_weight`]: specialization constant 8
//! (`FOOTPRINT`) of every kernel, off for a plain grid, whose kernels then
//! compile to what they were (the footprint binding is bound to a 16-byte
//! placeholder and never read). Every mapping and table-gradient variant
//! supports it; the `*_footprint` recording methods pass it.

use super::BatchLayout;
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

push_constants! {
    /// Mirrors `Push` in `glsl/hash_encode_bwd_partials_lane.comp`.
    pub struct HashEncodePartialsPush {
        /// Samples in total.
        pub n: u32,
        /// Samples per workgroup (a multiple of the subgroup size).
        pub chunk: u32,
        /// vec2 per partial copy: the block's entries, then one dummy slot per lane.
        pub stride: u32,
        /// 0 at run time: the opaque shuffle's index offset (glsl/common/opaque.glsl).
        pub zero: u32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/hash_encode_bwd_partials_sum.comp`.
    pub struct HashEncodePartialsSumPush {
        /// First entry of the dispatch, within the block.
        pub base: u32,
        /// Entries in the block.
        pub count: u32,
        /// vec2 per partial copy.
        pub stride: u32,
        /// Partial copies to add (at least 1).
        pub n_partials: u32,
        /// The block's first entry in `d_table`.
        pub offset: u32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/hash_encode_bwd_fixed_sum.comp`.
    pub struct HashEncodeFixedSumPush {
        /// First value of the dispatch.
        pub base: u32,
        /// Values in total (`n_params`).
        pub count: u32,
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
/// levels' tables, which stay in cache. Measured on lavapipe (docs/benchmarks_history.md):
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
/// `footprint`: the `FOOTPRINT` constant (id 8), each level weighted by the
/// sample's footprint.
pub(crate) fn lane_spec(
    block: &[LevelInfo],
    base: u32,
    total: u32,
    footprint: bool,
) -> Vec<(u32, Spec)> {
    let mut spec = vec![
        (4, Spec::U32(block.len() as u32)),
        (5, Spec::U32(base)),
        (6, Spec::U32(total)),
        (8, Spec::Bool(footprint)),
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
    /// No atomics: G workgroups of one subgroup each walk a chunk of the
    /// samples and add into their own partial copy of the level block's
    /// gradient with plain loads and stores, lanes hitting the same entry
    /// merged by shuffles first (`glsl/hash_encode_bwd_partials_lane.comp`);
    /// a second kernel adds the copies into `d_table` in a fixed order
    /// (`glsl/hash_encode_bwd_partials_sum.comp`), so the result is the same
    /// from run to run. [`Mapping::LanePerSample`] only. G is a tuning knob
    /// ([`HashEncoding::with_partial_groups`], `VKNERF_HASH_PARTIALS`).
    Partials,
    /// 64-bit fixed-point integer atomics (`shaderBufferInt64Atomics`): each
    /// contribution scaled by 2^48 and rounded (glsl/common/fixed_point.glsl),
    /// added with `atomicAdd` on int64 accumulators the encoding owns, then
    /// converted and added into `d_table` (`glsl/hash_encode_bwd_fixed_sum.comp`).
    /// Integer addition is associative, so the sum does not depend on the
    /// order the invocations run in: the same from run to run, on either
    /// mapping. Contributions below 2^-25 in magnitude are rounded by at most
    /// 2^-49 each; the sum's range is +-2^15 (see the GLSL).
    FixedPoint,
}

/// Fixed-point scale of [`TableGradVariant::FixedPoint`]: values are stored
/// as `round(v * 2^FIXED_BITS)` (`FIXED_BITS` in glsl/common/fixed_point.glsl).
pub use crate::oracle::hash_encode::FIXED_BITS;

/// Most partial copies (workgroups) per level block of [`TableGradVariant::Partials`].
pub const PARTIALS_MAX_GROUPS: u32 = 64;

/// Most bytes of partial copies [`TableGradVariant::Partials`] allocates
/// (also capped by the device's storage-buffer range): a block whose copies
/// would exceed it gets fewer copies, down to one.
pub const PARTIALS_MAX_BYTES: u64 = 128 << 20;

/// Partial copies per level block for [`TableGradVariant::Partials`]:
/// `VKNERF_HASH_PARTIALS` if set (1 to [`PARTIALS_MAX_GROUPS`]), else on a CPU
/// device one per thread (lavapipe's `LP_NUM_THREADS`, else the core count),
/// elsewhere the maximum. Measured on lavapipe (2 threads, quiet machine,
/// Instant-NGP's grid, 2^18 samples, whole backward pass): G = 1 686 ms,
/// 2 446 ms, 3 557 ms, 4 506 ms, 8 652 ms. Each copy of a 2^19-entry level
/// costs the sum kernel about 4.5 ms to read and zero, and more copies than
/// threads buy no parallelism, only imbalance (G = 3) or sum traffic.
fn default_partial_groups(info: &crate::vk::DeviceInfo) -> u32 {
    if let Some(g) = std::env::var("VKNERF_HASH_PARTIALS")
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
        .filter(|&g| (1..=PARTIALS_MAX_GROUPS).contains(&g))
    {
        return g;
    }
    if info.device_type != "CPU" {
        return PARTIALS_MAX_GROUPS;
    }
    let threads = std::env::var("LP_NUM_THREADS")
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
        .filter(|&t| t > 0)
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |t| t.get() as u32));
    threads.clamp(1, PARTIALS_MAX_GROUPS)
}

/// Partial copies per level block of [`HashEncoding::deterministic`]: fixed
/// per device type, not taken from the thread count (`LP_NUM_THREADS`, the
/// core count) nor from `VKNERF_HASH_PARTIALS`, because the number of copies
/// sets which samples are added together first and so the rounding of the
/// sums. On a CPU device 4 (lavapipe, 2 threads, Instant-NGP's grid: 506 ms
/// against 446 ms for 2 copies, see [`default_partial_groups`]), elsewhere
/// [`PARTIALS_MAX_GROUPS`] (a GPU needs many workgroups).
pub fn deterministic_partial_groups(info: &crate::vk::DeviceInfo) -> u32 {
    if info.device_type == "CPU" {
        4
    } else {
        PARTIALS_MAX_GROUPS
    }
}

/// One lane-per-sample level block of [`TableGradVariant::Partials`].
#[derive(Debug, Clone, Copy)]
struct PartialBlock {
    /// The block's first entry in the table.
    offset: u32,
    /// Entries of the block's levels.
    entries: u32,
    /// Partial copies (workgroups) it may use.
    groups: u32,
}

/// What [`TableGradVariant::Partials`] adds to the encoding.
struct PartialTables {
    /// `[copies, stride]` vec2 per block, reused by every block; all zero
    /// between uses (zeroed once at creation, then by the sum kernel).
    buffer: Buffer,
    sum: Pipeline,
    blocks: Vec<PartialBlock>,
    /// Lanes per workgroup of the scatter kernel (one subgroup).
    subgroup: u32,
    /// The requested copies per block, before the memory cap.
    groups: u32,
}

/// A scratch buffer of `bytes` that a sum kernel (`kernel`: name and
/// SPIR-V, push constants `P`, `wg` lanes) folds into the table gradient:
/// zeroed once here, then by the sum kernel as it consumes it.
fn accumulators<P: crate::vk::PushConstants>(
    ctx: &Context,
    name: &str,
    bytes: u64,
    kernel: (&str, &[u8]),
    wg: u32,
) -> Result<(Buffer, Pipeline)> {
    let buffer = ctx.create_buffer(name, bytes)?;
    let mut rec = ctx.recorder();
    rec.fill(&buffer, 0);
    ctx.submit(rec)?;
    let sum = ctx.create_pipeline(
        &PipelineDesc::new(kernel.0, kernel.1, 2)
            .push::<P>()
            .local_size([wg, 1, 1]),
    )?;
    Ok((buffer, sum))
}

impl TableGradVariant {
    /// The variant a device supports best: float atomics where it has them,
    /// else the compare-and-swap loop. [`TableGradVariant::Partials`] is not
    /// chosen: on lavapipe (2 threads, Instant-NGP's grid, 2^18 samples,
    /// interleaved runs) it took 385-430 ms against FloatAtomic's 337-360 ms
    /// when the atomics ran at their best, though FloatAtomic also spent whole
    /// runs at 625-700 ms where Partials stayed at 400-500 ms; CompareSwap
    /// took 810-1000 ms. `VKNERF_HASH_GRAD=atomic|cas|partials|fixed` overrides it
    /// (for tuning runs; `atomic` only where the device has float atomics,
    /// `fixed` where it has 64-bit buffer atomics).
    pub fn for_device(ctx: &Context) -> Self {
        let atomic = ctx.info().float_atomic_add;
        match std::env::var("VKNERF_HASH_GRAD").as_deref() {
            Ok("atomic") if atomic => return TableGradVariant::FloatAtomic,
            Ok("cas") => return TableGradVariant::CompareSwap,
            Ok("partials") => return TableGradVariant::Partials,
            Ok("fixed") if ctx.info().int64_atomics => return TableGradVariant::FixedPoint,
            _ => {}
        }
        if atomic {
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
    /// Layout of the forward's output.
    output: BatchLayout,
    /// One pipeline per level block (one block for the level-per-invocation mapping).
    forward: Vec<Pipeline>,
    backward_table: Vec<Pipeline>,
    backward_position: Vec<Pipeline>,
    /// Most workgroups along x in one dispatch (the device's limit).
    max_groups: u32,
    /// [`TableGradVariant::Partials`] only.
    partials: Option<PartialTables>,
    /// [`TableGradVariant::FixedPoint`] only: the int64 accumulators
    /// `[n_params]` (zero between uses) and the kernel that adds them into
    /// `d_table`.
    fixed: Option<(Buffer, Pipeline)>,
    /// What the footprint binding holds for a plain grid (never read there).
    no_footprint: Buffer,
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
        Self::with_output_layout(ctx, config, variant, mapping, BatchLayout::Rows)
    }

    /// [`HashEncoding::with_options`] with the forward writing its `[n, L * F]`
    /// encoding in `output` layout ([`BatchLayout::Quads`] needs L * F a
    /// multiple of 4). The backward passes read `d_out` in rows either way.
    pub fn with_output_layout(
        ctx: &Context,
        config: &HashGridConfig,
        variant: TableGradVariant,
        mapping: Mapping,
        output: BatchLayout,
    ) -> Result<Self> {
        let info = ctx.info();
        Self::build(
            ctx,
            config,
            variant,
            mapping,
            (lane_block(info), default_partial_groups(info)),
            output,
        )
    }

    /// The lane-per-sample mapping with `block` levels per pipeline (the
    /// tuning knob [`Mapping::LanePerSample`] otherwise takes from the device),
    /// the forward writing in `output` layout.
    pub fn with_lane_block(
        ctx: &Context,
        config: &HashGridConfig,
        variant: TableGradVariant,
        block: u32,
        output: BatchLayout,
    ) -> Result<Self> {
        if !(1..=LANE_MAX_LEVELS).contains(&block) {
            return Err(Error::Invalid(format!(
                "hash encoding: a lane block of {block} levels; use 1 to {LANE_MAX_LEVELS}"
            )));
        }
        Self::build(
            ctx,
            config,
            variant,
            Mapping::LanePerSample,
            (block, default_partial_groups(ctx.info())),
            output,
        )
    }

    /// The reproducible encoding (`ModelConfig::deterministic`), the forward
    /// writing in `output` layout: [`TableGradVariant::FixedPoint`] on the
    /// device's mapping where it has 64-bit buffer atomics, else
    /// [`TableGradVariant::Partials`] on the lane-per-sample mapping with
    /// [`deterministic_partial_groups`] copies per block. Either way the
    /// table's gradient does not depend on the order the invocations run in.
    /// Fails, naming what is missing, where neither is possible.
    pub fn deterministic(
        ctx: &Context,
        config: &HashGridConfig,
        output: BatchLayout,
    ) -> Result<Self> {
        let info = ctx.info();
        if info.int64_atomics {
            return Self::build(
                ctx,
                config,
                TableGradVariant::FixedPoint,
                Mapping::for_device(ctx, config),
                (lane_block(info), default_partial_groups(info)),
                output,
            );
        }
        if !Mapping::lane_supports(config) {
            return Err(Error::Limit(format!(
                "deterministic training: {} has no 64-bit buffer atomics \
                 (shaderBufferInt64Atomics) for the fixed-point table gradient, and the \
                 fixed-order partials need the lane-per-sample kernels, which need \
                 n_features_per_level = 2 and n_levels <= {LANE_MAX_LEVELS} (got {} and {}); \
                 train without --deterministic",
                info.name, config.n_features_per_level, config.n_levels
            )));
        }
        Self::build(
            ctx,
            config,
            TableGradVariant::Partials,
            Mapping::LanePerSample,
            (lane_block(info), deterministic_partial_groups(info)),
            output,
        )
    }

    /// [`TableGradVariant::Partials`] on the lane-per-sample mapping with
    /// `block` levels per pipeline and at most `groups` partial copies
    /// (workgroups) per block: the tuning knobs the device otherwise chooses.
    pub fn with_partial_groups(
        ctx: &Context,
        config: &HashGridConfig,
        block: u32,
        groups: u32,
    ) -> Result<Self> {
        if !(1..=LANE_MAX_LEVELS).contains(&block) || !(1..=PARTIALS_MAX_GROUPS).contains(&groups) {
            return Err(Error::Invalid(format!(
                "hash encoding: a lane block of {block} levels and {groups} partial copies; use \
                 1 to {LANE_MAX_LEVELS} and 1 to {PARTIALS_MAX_GROUPS}"
            )));
        }
        Self::build(
            ctx,
            config,
            TableGradVariant::Partials,
            Mapping::LanePerSample,
            (block, groups),
            BatchLayout::Rows,
        )
    }

    fn build(
        ctx: &Context,
        config: &HashGridConfig,
        variant: TableGradVariant,
        mapping: Mapping,
        (lane_block, partial_groups): (u32, u32),
        output: BatchLayout,
    ) -> Result<Self> {
        config.validate()?;
        if !output.supports(config.n_output_dims()) {
            return Err(Error::Invalid(format!(
                "hash encoding: {output:?} output needs n_levels * n_features_per_level a \
                 multiple of 4 (got {})",
                config.n_output_dims()
            )));
        }
        let quads = (7, Spec::Bool(output == BatchLayout::Quads));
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
        if variant == TableGradVariant::FixedPoint {
            if !info.int64_atomics {
                return Err(Error::Limit(format!(
                    "hash encoding: {} has no 64-bit buffer atomics (shaderBufferInt64Atomics), \
                     which TableGradVariant::FixedPoint needs; use TableGradVariant::Partials",
                    info.name
                )));
            }
            let bytes = 8 * config.n_params() as u64;
            if bytes > info.max_storage_buffer_range {
                return Err(Error::Limit(format!(
                    "hash encoding: TableGradVariant::FixedPoint's accumulators take {bytes} bytes \
                     (8 per table value), over the device's storage-buffer range \
                     (maxStorageBufferRange, {} bytes); lower log2_hashmap_size or use \
                     TableGradVariant::Partials",
                    info.max_storage_buffer_range
                )));
            }
        }
        if config.n_levels > info.max_workgroup_count[1] {
            return Err(Error::Limit(format!(
                "hash encoding: {} levels exceed the device's {} workgroups along y",
                config.n_levels, info.max_workgroup_count[1]
            )));
        }
        let partial_lanes = info.subgroup_size;
        if variant == TableGradVariant::Partials {
            if mapping != Mapping::LanePerSample {
                return Err(Error::Invalid(
                    "hash encoding: TableGradVariant::Partials runs on the lane-per-sample \
                     mapping only; use Mapping::LanePerSample (or FloatAtomic / CompareSwap)"
                        .into(),
                ));
            }
            if !info.subgroup_shuffle
                || !partial_lanes.is_power_of_two()
                || partial_lanes > info.max_workgroup_size[0].min(info.max_workgroup_invocations)
            {
                return Err(Error::Limit(format!(
                    "hash encoding: TableGradVariant::Partials needs subgroup shuffles and a \
                     power-of-two subgroup size that fits one workgroup; {} has shuffles: {}, \
                     subgroup size {}",
                    info.name, info.subgroup_shuffle, partial_lanes
                )));
            }
        }
        let levels = levels(config);
        let level_buffer = ctx.buffer_from("hash_encode levels", &levels)?;
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let footprint = (8, Spec::Bool(config.footprint_weighting));
        let spec = [(3, Spec::U32(config.n_features_per_level)), footprint];
        let pipeline = |name: &str, spirv: &[u8], bindings: u32| {
            ctx.create_pipeline(
                &PipelineDesc::new(name, spirv, bindings)
                    .push::<HashEncodePush>()
                    .local_size([wg, 1, 1])
                    .spec(&spec),
            )
        };
        let (forward, backward_table, backward_position, partial_blocks) = match mapping {
            Mapping::LevelPerInvocation => (
                vec![ctx.create_pipeline(
                    &PipelineDesc::new("hash_encode_fwd", shaders::HASH_ENCODE_FWD, 5)
                        .push::<HashEncodePush>()
                        .local_size([wg, 1, 1])
                        .spec(&[spec[0], quads, footprint]),
                )?],
                vec![match variant {
                    TableGradVariant::FloatAtomic => {
                        pipeline("hash_encode_bwd_atomic", shaders::HASH_ENCODE_BWD_ATOMIC, 5)?
                    }
                    TableGradVariant::CompareSwap => {
                        pipeline("hash_encode_bwd_cas", shaders::HASH_ENCODE_BWD_CAS, 5)?
                    }
                    TableGradVariant::FixedPoint => {
                        pipeline("hash_encode_bwd_fixed", shaders::HASH_ENCODE_BWD_FIXED, 5)?
                    }
                    TableGradVariant::Partials => unreachable!("rejected above"),
                }],
                vec![pipeline(
                    "hash_encode_bwd_pos",
                    shaders::HASH_ENCODE_BWD_POS,
                    6,
                )?],
                Vec::new(),
            ),
            Mapping::LanePerSample => {
                let block = lane_block.min(config.n_levels);
                let mut fwd = Vec::new();
                let mut bwd = Vec::new();
                let mut partial_blocks = Vec::new();
                for base in (0..config.n_levels).step_by(block as usize) {
                    let count = block.min(config.n_levels - base);
                    let blk = &levels[base as usize..(base + count) as usize];
                    let spec = lane_spec(blk, base, config.n_levels, config.footprint_weighting);
                    // The atomic and compare-swap scatters read positions and
                    // d_encoded through texel buffers (see the kernel).
                    let lane = |name: &str, spirv: &[u8], bindings: u32| {
                        ctx.create_pipeline(
                            &PipelineDesc::new(name, spirv, bindings)
                                .uniform_texel(0, ash::vk::Format::R32G32_SFLOAT)
                                .uniform_texel(1, ash::vk::Format::R32G32_SFLOAT)
                                .push::<HashEncodeLanePush>()
                                .local_size([wg, 1, 1])
                                .spec(&spec),
                        )
                    };
                    // Positions and table through texel buffers (see the kernel).
                    fwd.push(
                        ctx.create_pipeline(
                            &PipelineDesc::new(
                                "hash_encode_fwd_lane",
                                shaders::HASH_ENCODE_FWD_LANE,
                                4,
                            )
                            .uniform_texel(0, ash::vk::Format::R32G32_SFLOAT)
                            .uniform_texel(1, ash::vk::Format::R32G32_SFLOAT)
                            .push::<HashEncodeLanePush>()
                            .local_size([wg, 1, 1])
                            .spec(&[spec.as_slice(), &[quads]].concat()),
                        )?,
                    );
                    bwd.push(match variant {
                        TableGradVariant::FloatAtomic => lane(
                            "hash_encode_bwd_atomic_lane",
                            shaders::HASH_ENCODE_BWD_ATOMIC_LANE,
                            4,
                        )?,
                        TableGradVariant::CompareSwap => lane(
                            "hash_encode_bwd_cas_lane",
                            shaders::HASH_ENCODE_BWD_CAS_LANE,
                            4,
                        )?,
                        TableGradVariant::FixedPoint => lane(
                            "hash_encode_bwd_fixed_lane",
                            shaders::HASH_ENCODE_BWD_FIXED_LANE,
                            4,
                        )?,
                        TableGradVariant::Partials => {
                            // One subgroup per workgroup: the kernel merges
                            // colliding lanes with shuffles, so the whole
                            // workgroup must be one subgroup.
                            let mut desc = PipelineDesc::new(
                                "hash_encode_bwd_partials_lane",
                                shaders::HASH_ENCODE_BWD_PARTIALS_LANE,
                                4,
                            )
                            .push::<HashEncodePartialsPush>()
                            .local_size([partial_lanes, 1, 1])
                            .spec(&spec);
                            if info.min_subgroup_size != info.max_subgroup_size {
                                desc.subgroup_size = Some(partial_lanes);
                            }
                            let entries: u32 = blk.iter().map(|l| l.size).sum();
                            let copy_bytes = 8 * (entries + partial_lanes) as u64;
                            let cap = PARTIALS_MAX_BYTES.min(info.max_storage_buffer_range);
                            partial_blocks.push(PartialBlock {
                                offset: blk[0].offset,
                                entries,
                                groups: partial_groups.min((cap / copy_bytes) as u32).max(1),
                            });
                            ctx.create_pipeline(&desc)?
                        }
                    });
                }
                // The position pass sums over all levels per sample, so it runs as
                // one block: blocks would have to add to d_pos, and the surplus
                // lanes that redo the last sample would then add twice.
                let pos = ctx.create_pipeline(
                    &PipelineDesc::new(
                        "hash_encode_bwd_pos_lane",
                        shaders::HASH_ENCODE_BWD_POS_LANE,
                        5,
                    )
                    // Positions as 1-float texels here: reading them as
                    // 2-float texels (lane_position) measured 1.07-1.15x
                    // slower in this kernel, which reads them once per sample.
                    .uniform_texel(0, ash::vk::Format::R32_SFLOAT)
                    .uniform_texel(1, ash::vk::Format::R32G32_SFLOAT)
                    .uniform_texel(2, ash::vk::Format::R32G32_SFLOAT)
                    .push::<HashEncodeLanePush>()
                    .local_size([wg, 1, 1])
                    .spec(&lane_spec(
                        &levels,
                        0,
                        config.n_levels,
                        config.footprint_weighting,
                    )),
                )?;
                (fwd, bwd, vec![pos], partial_blocks)
            }
        };
        let partials = if variant == TableGradVariant::Partials {
            let bytes = partial_blocks
                .iter()
                .map(|b| b.groups as u64 * 8 * (b.entries + partial_lanes) as u64)
                .max()
                .unwrap_or(8);
            let (buffer, sum) = accumulators::<HashEncodePartialsSumPush>(
                ctx,
                "hash_encode partials",
                bytes,
                (
                    "hash_encode_bwd_partials_sum",
                    shaders::HASH_ENCODE_BWD_PARTIALS_SUM,
                ),
                wg,
            )?;
            Some(PartialTables {
                buffer,
                sum,
                blocks: partial_blocks,
                subgroup: partial_lanes,
                groups: partial_groups,
            })
        } else {
            None
        };
        let fixed = if variant == TableGradVariant::FixedPoint {
            Some(accumulators::<HashEncodeFixedSumPush>(
                ctx,
                "hash_encode fixed-point accumulators",
                8 * config.n_params() as u64,
                (
                    "hash_encode_bwd_fixed_sum",
                    shaders::HASH_ENCODE_BWD_FIXED_SUM,
                ),
                wg,
            )?)
        } else {
            None
        };
        Ok(HashEncoding {
            config: *config,
            levels,
            level_buffer,
            variant,
            mapping,
            lane_block,
            output,
            forward,
            backward_table,
            backward_position,
            max_groups: info.max_workgroup_count[0],
            partials,
            fixed,
            no_footprint: ctx.create_buffer("hash_encode no footprint", 16)?,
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

    /// Layout of the forward's output.
    pub fn output_layout(&self) -> BatchLayout {
        self.output
    }

    /// Which backward-to-table kernel runs.
    pub fn variant(&self) -> TableGradVariant {
        self.variant
    }

    /// [`TableGradVariant::Partials`]: the partial copies per level block
    /// requested, and the fewest a block got under [`PARTIALS_MAX_BYTES`].
    pub fn partial_groups(&self) -> Option<(u32, u32)> {
        self.partials.as_ref().map(|p| {
            let fewest = p.blocks.iter().map(|b| b.groups).min().unwrap_or(p.groups);
            (p.groups, fewest)
        })
    }

    /// Bytes of partial copies [`TableGradVariant::Partials`] holds (0 otherwise).
    pub fn partial_bytes(&self) -> u64 {
        self.partials.as_ref().map_or(0, |p| p.buffer.size())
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

    /// Whether the grid weights its levels by a per-sample footprint
    /// ([`HashGridConfig::footprint_weighting`]): the recordings then need one.
    pub fn footprint_weighting(&self) -> bool {
        self.config.footprint_weighting
    }

    /// The buffer the footprint binding gets: `footprint`, checked to hold
    /// `n` floats, where the grid weights its levels, the placeholder where it
    /// does not; a mismatch is an error, never silently ignored weights.
    fn footprint_binding<'a>(
        &'a self,
        footprint: Option<&'a Buffer>,
        n: u32,
    ) -> Result<&'a Buffer> {
        match (self.config.footprint_weighting, footprint) {
            (true, Some(f)) => {
                self.check("footprint", f, n as u64)?;
                Ok(f)
            }
            (false, None) => Ok(&self.no_footprint),
            (true, None) => Err(Error::Invalid(
                "hash encoding: the grid weights its levels by the samples' footprint \
                 (footprint_weighting); pass each sample's footprint (the *_footprint \
                 recording methods)"
                    .into(),
            )),
            (false, Some(_)) => Err(Error::Invalid(
                "hash encoding: a footprint passed to a grid without footprint_weighting; \
                 set HashGridConfig::footprint_weighting to weight its levels"
                    .into(),
            )),
        }
    }

    /// Records the forward pass over `n` samples.
    /// `positions`: [n, 3] f32 in [0, 1]; `table`: [entries, F] f32 ([`Self::n_params`]);
    /// `out`: [n, L * F] f32, overwritten. A grid with footprint weighting
    /// needs [`Self::record_forward_footprint`].
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        table: &'a Buffer,
        out: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.record_forward_footprint(rec, positions, None, table, out, n)
    }

    /// [`Self::record_forward`] with `footprint` (`[n]` f32, each sample's
    /// Gaussian standard deviation in the grid's units): required by a grid
    /// with [`HashGridConfig::footprint_weighting`], refused by one without.
    pub fn record_forward_footprint<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        footprint: Option<&'a Buffer>,
        table: &'a Buffer,
        out: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let fp = self.footprint_binding(footprint, n)?;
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
                    Bind::Read(fp),
                ],
            ),
            Mapping::LanePerSample => self.dispatch_chunks(
                rec,
                &self.forward,
                n,
                &[
                    Bind::Read(positions),
                    Bind::Read(table),
                    Bind::Write(out),
                    Bind::Read(fp),
                ],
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
        self.record_backward_table_footprint(rec, positions, None, d_out, d_table, n)
    }

    /// [`Self::record_backward_table`] of [`Self::record_forward_footprint`]:
    /// each level's `d_out` times its footprint weight (no gradient to the
    /// footprint, an input from the cone).
    pub fn record_backward_table_footprint<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        footprint: Option<&'a Buffer>,
        d_out: &'a Buffer,
        d_table: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let fp = self.footprint_binding(footprint, n)?;
        self.check("positions", positions, 3 * n as u64)?;
        self.check("d_out", d_out, n as u64 * self.n_output_dims() as u64)?;
        self.check("d_table", d_table, self.n_params() as u64)?;
        if let Some((acc, sum)) = &self.fixed {
            return self.record_fixed(rec, (acc, sum), positions, fp, d_out, d_table, n);
        }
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
                    Bind::Read(fp),
                ],
            ),
            Mapping::LanePerSample => match &self.partials {
                Some(partials) => {
                    self.record_partials(rec, partials, positions, fp, d_out, d_table, n)
                }
                None => self.dispatch_chunks(
                    rec,
                    &self.backward_table,
                    n,
                    &[
                        Bind::Read(positions),
                        Bind::Read(d_out),
                        Bind::ReadWrite(d_table),
                        Bind::Read(fp),
                    ],
                ),
            },
        }
    }

    /// [`TableGradVariant::FixedPoint`]: the scatter into the int64
    /// accumulators, then their sum into `d_table` (which zeroes them again).
    #[allow(clippy::too_many_arguments)]
    fn record_fixed<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        (acc, sum): (&'a Buffer, &'a Pipeline),
        positions: &'a Buffer,
        footprint: &'a Buffer,
        d_out: &'a Buffer,
        d_table: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let binds = match self.mapping {
            Mapping::LevelPerInvocation => vec![
                Bind::Read(&self.level_buffer),
                Bind::Read(positions),
                Bind::Read(d_out),
                Bind::ReadWrite(acc),
                Bind::Read(footprint),
            ],
            Mapping::LanePerSample => vec![
                Bind::Read(positions),
                Bind::Read(d_out),
                Bind::ReadWrite(acc),
                Bind::Read(footprint),
            ],
        };
        self.dispatch_chunks(rec, &self.backward_table, n, &binds)?;
        let count = self.n_params() as u64;
        let wg = sum.local_size()[0] as u64;
        let per_dispatch = wg * self.max_groups as u64;
        let mut base = 0u64;
        while base < count {
            let chunk = (count - base).min(per_dispatch);
            let push = HashEncodeFixedSumPush {
                base: base as u32,
                count: count as u32,
            };
            rec.dispatch(
                sum,
                &[Bind::ReadWrite(acc), Bind::ReadWrite(d_table)],
                bytemuck::bytes_of(&push),
                [chunk.div_ceil(wg) as u32, 1, 1],
            )?;
            base += chunk;
        }
        Ok(())
    }

    /// [`TableGradVariant::Partials`]: per level block, the scatter into the
    /// partial copies, then their sum into `d_table` (which zeroes them again).
    #[allow(clippy::too_many_arguments)]
    fn record_partials<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        partials: &'a PartialTables,
        positions: &'a Buffer,
        footprint: &'a Buffer,
        d_out: &'a Buffer,
        d_table: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let lanes = partials.subgroup as u64;
        for (pipeline, block) in self.backward_table.iter().zip(&partials.blocks) {
            let stride = block.entries + partials.subgroup;
            // Contiguous chunks of whole subgroup steps; no workgroup without samples.
            let groups = (block.groups.min(self.max_groups) as u64).min((n as u64).div_ceil(lanes));
            let chunk = (n as u64).div_ceil(groups).next_multiple_of(lanes);
            let groups = (n as u64).div_ceil(chunk) as u32;
            let push = HashEncodePartialsPush {
                n,
                chunk: chunk as u32,
                stride,
                zero: 0,
            };
            rec.dispatch(
                pipeline,
                &[
                    Bind::Read(positions),
                    Bind::Read(d_out),
                    Bind::ReadWrite(&partials.buffer),
                    Bind::Read(footprint),
                ],
                bytemuck::bytes_of(&push),
                [groups, 1, 1],
            )?;
            let wg = partials.sum.local_size()[0] as u64;
            let per_dispatch = wg * self.max_groups as u64;
            let mut base = 0u64;
            while base < block.entries as u64 {
                let count = (block.entries as u64 - base).min(per_dispatch);
                let push = HashEncodePartialsSumPush {
                    base: base as u32,
                    count: block.entries,
                    stride,
                    n_partials: groups,
                    offset: block.offset,
                };
                rec.dispatch(
                    &partials.sum,
                    &[Bind::ReadWrite(&partials.buffer), Bind::ReadWrite(d_table)],
                    bytemuck::bytes_of(&push),
                    [count.div_ceil(wg) as u32, 1, 1],
                )?;
                base += count;
            }
        }
        Ok(())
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
        self.record_backward_position_footprint(rec, positions, None, table, d_out, d_pos, n)
    }

    /// [`Self::record_backward_position`] of [`Self::record_forward_footprint`]:
    /// each level's term times its footprint weight.
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward_position_footprint<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        footprint: Option<&'a Buffer>,
        table: &'a Buffer,
        d_out: &'a Buffer,
        d_pos: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let fp = self.footprint_binding(footprint, n)?;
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
                    Bind::Read(fp),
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
                    Bind::Read(fp),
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
