//! Host side of `glsl/occupancy_sample.comp`, `glsl/occupancy_update.comp` and
//! `glsl/occupancy_bitfield.comp`: Instant-NGP's cascaded occupancy grid.
//! Oracle (and the layout, update and threshold rules):
//! [`crate::oracle::occupancy`].
//!
//! One training step's grid update: [`OccupancyGrid::record_sample`] produces
//! positions (normalised to the march domain) and cell indices; the caller
//! evaluates the density network there; [`OccupancyGrid::record_update`]
//! folds the densities in (or, for cells evaluated in several batches,
//! `record_update_begin`, one `record_update_splat` per batch and
//! `record_update_finish`: the grid decays once per update);
//! [`OccupancyGrid::record_bitfield`] rebuilds the bits the marcher reads ([`crate::kernels::march`]). The grid starts at 0
//! (nothing occupied); upload values or fill the bitfield to start otherwise.

use crate::data::Aabb;
use crate::error::{Error, Result};
use crate::kernels::reduce::ReduceSum;
use crate::oracle::occupancy::min_step;
pub use crate::oracle::occupancy::{
    CellSelection, GridLayout, DEFAULT_DECAY, DEFAULT_RES, DEFAULT_THRESHOLD,
};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/occupancy_sample.comp`.
    pub struct OccupancySamplePush {
        pub n: u32,
        pub first: u32,
        pub random: u32,
        pub select_seed: u32,
        pub jitter: u32,
        pub jitter_seed: u32,
        pub res: u32,
        pub cascades: u32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/occupancy_update.comp`.
    pub struct OccupancyUpdatePush {
        pub n: u32,
        pub phase: u32,
        pub res: u32,
        pub cascades: u32,
        pub decay: f32,
        pub dt_min: f32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/occupancy_bitfield.comp`.
    pub struct OccupancyBitfieldPush {
        pub n: u32,
        pub phase: u32,
        pub level: u32,
        pub res: u32,
        pub threshold: f32,
    }
}

/// Update and threshold settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OccupancyConfig {
    /// EMA decay per update (instant-ngp: 0.95).
    pub decay: f32,
    /// Occupancy threshold on a cell's optical thickness (instant-ngp: 0.01);
    /// the bitfield uses `min(threshold, mean of cascade 0)`.
    pub threshold: f32,
}

impl Default for OccupancyConfig {
    fn default() -> Self {
        OccupancyConfig {
            decay: DEFAULT_DECAY,
            threshold: DEFAULT_THRESHOLD,
        }
    }
}

/// The grid's buffers and kernels.
pub struct OccupancyGrid {
    layout: GridLayout,
    config: OccupancyConfig,
    dt_min: f32,
    sample: Pipeline,
    update: Pipeline,
    bits: Pipeline,
    reduce: ReduceSum,
    grid: Buffer,
    splat: Buffer,
    bitfield: Buffer,
    mean: Buffer,
    max_groups: u32,
}

impl OccupancyGrid {
    /// A zeroed grid over `aabb` (cascade 0) with `layout`'s cascades.
    pub fn new(
        ctx: &Context,
        aabb: &Aabb,
        layout: GridLayout,
        config: OccupancyConfig,
    ) -> Result<Self> {
        if GridLayout::new(layout.res, layout.cascades) != Some(layout) {
            return Err(Error::Invalid(format!(
                "occupancy: res {} must be a power of two in 4..=512 and cascades {} in 1..=8",
                layout.res, layout.cascades
            )));
        }
        if !(config.decay >= 0.0 && config.decay <= 1.0) || config.threshold.is_nan() {
            return Err(Error::Invalid(format!(
                "occupancy: decay {} must lie in [0, 1] and threshold {} be a number",
                config.decay, config.threshold
            )));
        }
        if !aabb.size().cmpgt(glam::Vec3::ZERO).all() {
            return Err(Error::Invalid(format!("occupancy: empty box {aabb:?}")));
        }
        let info = ctx.info();
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let sample = ctx.create_pipeline(
            &PipelineDesc::new("occupancy_sample", shaders::OCCUPANCY_SAMPLE, 2)
                .push::<OccupancySamplePush>()
                .local_size([wg, 1, 1]),
        )?;
        let update = ctx.create_pipeline(
            &PipelineDesc::new("occupancy_update", shaders::OCCUPANCY_UPDATE, 4)
                .push::<OccupancyUpdatePush>()
                .local_size([wg, 1, 1]),
        )?;
        let bits = ctx.create_pipeline(
            &PipelineDesc::new("occupancy_bitfield", shaders::OCCUPANCY_BITFIELD, 3)
                .push::<OccupancyBitfieldPush>()
                .local_size([wg, 1, 1]),
        )?;
        let cells = layout.cells() as u64;
        Ok(OccupancyGrid {
            layout,
            config,
            dt_min: min_step(aabb),
            sample,
            update,
            bits,
            reduce: ReduceSum::new(ctx, layout.cells_per_cascade() as u64)?,
            grid: ctx.create_buffer("occupancy grid", 4 * cells)?,
            splat: ctx.create_buffer("occupancy splat", 4 * cells)?,
            bitfield: ctx.create_buffer("occupancy bitfield", 4 * layout.words() as u64)?,
            mean: ctx.create_buffer("occupancy mean", 8)?,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// The grid's shape.
    pub fn layout(&self) -> GridLayout {
        self.layout
    }

    /// Decay and threshold.
    pub fn config(&self) -> OccupancyConfig {
        self.config
    }

    /// `dt_min`: densities are stored as `sigma dt_min 2^c`.
    pub fn dt_min(&self) -> f32 {
        self.dt_min
    }

    /// The float grid, `[C res^3]` f32 (optical thickness per cell).
    pub fn grid(&self) -> &Buffer {
        &self.grid
    }

    /// The bitfield, `[C res^3 / 32]` u32.
    pub fn bitfield(&self) -> &Buffer {
        &self.bitfield
    }

    /// `[2]` f32: sum and mean of cascade 0, from the last
    /// [`OccupancyGrid::record_bitfield`].
    pub fn mean(&self) -> &Buffer {
        &self.mean
    }

    fn groups(&self, pipeline: &Pipeline, n: u32) -> u32 {
        pipeline.groups_for(n as u64).min(self.max_groups)
    }

    /// Records the production of `n` cells of `sel` into `positions` (`[n, 3]`
    /// f32, normalised to the march domain) and `indices` (`[n]` u32); with
    /// `jitter = Some(seed)` positions are uniform within the cells, else the
    /// cell centres. A [`CellSelection::Range`] must stay within the grid.
    #[allow(clippy::too_many_arguments)]
    pub fn record_sample<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        sel: CellSelection,
        n: u32,
        jitter: Option<u32>,
        positions: &'a Buffer,
        indices: &'a Buffer,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let (random, first, select_seed) = match sel {
            CellSelection::Range { first } => {
                if first as u64 + n as u64 > self.layout.cells() as u64 {
                    return Err(Error::Invalid(format!(
                        "occupancy_sample: cells {first}..{} beyond the grid's {}",
                        first as u64 + n as u64,
                        self.layout.cells()
                    )));
                }
                (0, first, 0)
            }
            CellSelection::Random { seed } => (1, 0, seed),
        };
        positions.require("occupancy", "positions", 12 * n as u64)?;
        indices.require("occupancy", "indices", 4 * n as u64)?;
        let push = OccupancySamplePush {
            n,
            first,
            random,
            select_seed,
            jitter: jitter.is_some() as u32,
            jitter_seed: jitter.unwrap_or(0),
            res: self.layout.res,
            cascades: self.layout.cascades,
        };
        rec.dispatch(
            &self.sample,
            &[Bind::Write(positions), Bind::Write(indices)],
            bytemuck::bytes_of(&push),
            [self.groups(&self.sample, n), 1, 1],
        )
    }

    /// Records one update of the grid (the oracle's `update`) from `n`
    /// evaluated cells: `indices` (`[n]` u32, as [`OccupancyGrid::record_sample`]
    /// wrote them) and `densities` (`[n]` f32, the network's activated
    /// density):
    /// [`OccupancyGrid::record_update_begin`], one
    /// [`OccupancyGrid::record_update_splat`] and
    /// [`OccupancyGrid::record_update_finish`].
    pub fn record_update<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        indices: &'a Buffer,
        densities: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.record_update_begin(rec);
        self.record_update_splat(rec, indices, densities, n)?;
        self.record_update_finish(rec)
    }

    /// Starts an update whose cells come in several batches: clears the
    /// splat (every cell's maximum new value).
    pub fn record_update_begin<'a>(&'a self, rec: &mut Recorder<'a>) {
        rec.fill(&self.splat, 0);
    }

    /// Folds one batch of an update into the splat: cell `indices[i]` keeps
    /// the largest optical thickness of `densities[i]` over every batch since
    /// [`OccupancyGrid::record_update_begin`]. Batches may repeat cells and
    /// come in any order.
    pub fn record_update_splat<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        indices: &'a Buffer,
        densities: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        indices.require("occupancy", "indices", 4 * n as u64)?;
        densities.require("occupancy", "densities", 4 * n as u64)?;
        if n == 0 {
            return Ok(());
        }
        let push = self.update_push(n, 0);
        rec.dispatch(
            &self.update,
            &[
                Bind::Read(indices),
                Bind::Read(densities),
                Bind::ReadWrite(&self.splat),
                Bind::Read(&self.grid),
            ],
            bytemuck::bytes_of(&push),
            [self.groups(&self.update, n), 1, 1],
        )
    }

    /// Ends an update: `grid = max(grid * decay, splat)` over every cell,
    /// once, whatever the number of batches (a cell no batch evaluated
    /// decays).
    pub fn record_update_finish<'a>(&'a self, rec: &mut Recorder<'a>) -> Result<()> {
        let cells = self.layout.cells();
        let push = self.update_push(cells, 1);
        // Phase 1 reads neither indices nor densities: bind the splat in
        // their slots (read only, as this dispatch reads it anyway).
        rec.dispatch(
            &self.update,
            &[
                Bind::Read(&self.splat),
                Bind::Read(&self.splat),
                Bind::Read(&self.splat),
                Bind::ReadWrite(&self.grid),
            ],
            bytemuck::bytes_of(&push),
            [self.groups(&self.update, cells), 1, 1],
        )
    }

    fn update_push(&self, n: u32, phase: u32) -> OccupancyUpdatePush {
        OccupancyUpdatePush {
            n,
            phase,
            res: self.layout.res,
            cascades: self.layout.cascades,
            decay: self.config.decay,
            dt_min: self.dt_min,
        }
    }

    /// Records the mean of cascade 0 (into [`OccupancyGrid::mean`], with
    /// [`ReduceSum`]), the bitfield with threshold `min(threshold, mean)`, and
    /// its max pooling into the outer cascades.
    pub fn record_bitfield<'a>(&'a self, rec: &mut Recorder<'a>) -> Result<()> {
        self.reduce
            .record(rec, &self.grid, self.layout.cells_per_cascade(), &self.mean)?;
        let mut push = OccupancyBitfieldPush {
            n: self.layout.words(),
            phase: 0,
            level: 0,
            res: self.layout.res,
            threshold: self.config.threshold,
        };
        rec.dispatch(
            &self.bits,
            &[
                Bind::Read(&self.grid),
                Bind::Read(&self.mean),
                Bind::Write(&self.bitfield),
            ],
            bytemuck::bytes_of(&push),
            [self.bits.groups_for(push.n as u64), 1, 1],
        )?;
        // Max pooling, cascade by cascade outwards.
        let half = self.layout.res / 2;
        for level in 1..self.layout.cascades {
            push.phase = 1;
            push.level = level;
            push.n = half * half * half;
            rec.dispatch(
                &self.bits,
                &[
                    Bind::Read(&self.grid),
                    Bind::Read(&self.mean),
                    Bind::ReadWrite(&self.bitfield),
                ],
                bytemuck::bytes_of(&push),
                [self.bits.groups_for(push.n as u64), 1, 1],
            )?;
        }
        Ok(())
    }
}
