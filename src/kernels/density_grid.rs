//! Host side of `glsl/density_grid.comp`: the lattice points at which a mesh
//! export evaluates the field's density; oracle:
//! [`crate::oracle::density_grid`].

use crate::error::{Error, Result};
use crate::oracle::density_grid::grid_steps;
pub use crate::oracle::density_grid::GridPlacement;
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/density_grid.comp`.
    pub struct DensityGridPush {
        pub n: u32,
        pub first: u32,
        pub res_x: u32,
        pub res_y: u32,
        pub res_z: u32,
        pub step_x: f32,
        pub step_y: f32,
        pub step_z: f32,
        pub origin_x: f32,
        pub origin_y: f32,
        pub origin_z: f32,
        pub span_x: f32,
        pub span_y: f32,
        pub span_z: f32,
    }
}

/// Produces lattice positions of a `res[0] x res[1] x res[2]` grid spanning
/// the scene box corner to corner (in the field's `[0, 1]^3`, placed by a
/// [`GridPlacement`]), a range of linear indices at a time.
pub struct DensityGrid {
    pipeline: Pipeline,
    res: [u32; 3],
    place: GridPlacement,
    max_groups: u32,
}

impl DensityGrid {
    /// A grid of `res` points per axis (each 2..=4096; at most 2^32 - 1
    /// points) over the whole cube.
    pub fn new(ctx: &Context, res: [u32; 3]) -> Result<Self> {
        Self::placed(ctx, res, GridPlacement::WHOLE)
    }

    /// A grid of `res` points per axis over the box `place` puts in the cube.
    pub fn placed(ctx: &Context, res: [u32; 3], place: GridPlacement) -> Result<Self> {
        if res.iter().any(|&r| !(2..=4096).contains(&r)) {
            return Err(Error::Invalid(format!(
                "density_grid: resolution {res:?} must lie in 2..=4096 per axis"
            )));
        }
        if res.iter().map(|&r| r as u64).product::<u64>() >= u32::MAX as u64 {
            return Err(Error::Limit(format!(
                "density_grid: {res:?} has 2^32 points or more; lower the resolution"
            )));
        }
        let info = ctx.info();
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new("density_grid", shaders::DENSITY_GRID, 1)
                .push::<DensityGridPush>()
                .local_size([wg, 1, 1]),
        )?;
        Ok(DensityGrid {
            pipeline,
            res,
            place,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// Points per axis.
    pub fn res(&self) -> [u32; 3] {
        self.res
    }

    /// All points of the grid.
    pub fn points(&self) -> u32 {
        self.res.iter().product()
    }

    /// Records positions `[n, 3]` f32 of points `first..first + n` into
    /// `positions` (overwritten).
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        first: u32,
        n: u32,
        positions: &'a Buffer,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        if first as u64 + n as u64 > self.points() as u64 {
            return Err(Error::Invalid(format!(
                "density_grid: points {first}..{} beyond the grid's {}",
                first as u64 + n as u64,
                self.points()
            )));
        }
        positions.require("density_grid", "positions", 12 * n as u64)?;
        let groups = self.pipeline.groups_for(n as u64);
        if groups > self.max_groups {
            return Err(Error::Limit(format!(
                "density_grid: {n} points need {groups} workgroups, the device allows {}; \
                 record fewer at a time",
                self.max_groups
            )));
        }
        let step = grid_steps(self.res);
        let push = DensityGridPush {
            n,
            first,
            res_x: self.res[0],
            res_y: self.res[1],
            res_z: self.res[2],
            step_x: step[0],
            step_y: step[1],
            step_z: step[2],
            origin_x: self.place.origin[0],
            origin_y: self.place.origin[1],
            origin_z: self.place.origin[2],
            span_x: self.place.span[0],
            span_y: self.place.span[1],
            span_z: self.place.span[2],
        };
        rec.dispatch(
            &self.pipeline,
            &[Bind::Write(positions)],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }
}
