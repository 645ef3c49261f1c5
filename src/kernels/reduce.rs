//! Host side of `glsl/reduce_sum.comp`; oracle: [`crate::oracle::reduce`].

use crate::error::{Error, Result};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/reduce_sum.comp`.
    pub struct ReducePush {
        pub n: u32,
        pub last: u32,
        pub mean_scale: f32,
    }
}

/// Inputs each invocation adds before the subgroup reduction.
const ITEMS: u32 = 4;

/// Sum and mean of a float buffer, in passes of one partial per workgroup.
pub struct ReduceSum {
    pipeline: Pipeline,
    scratch: [Buffer; 2],
    capacity: u64,
}

impl ReduceSum {
    /// Builds the pipeline and scratch space for inputs of up to `capacity` floats.
    pub fn new(ctx: &Context, capacity: u64) -> Result<Self> {
        let info = ctx.info();
        let wg = info.max_workgroup_invocations.min(256);
        let max_subgroups = wg.div_ceil(info.min_subgroup_size.max(1));
        let spec = [(3, Spec::U32(ITEMS)), (4, Spec::U32(max_subgroups))];
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new("reduce_sum", shaders::REDUCE_SUM, 2)
                .push::<ReducePush>()
                .local_size([wg, 1, 1])
                .spec(&spec),
        )?;
        let per_group = (wg * ITEMS) as u64;
        let partials = capacity.div_ceil(per_group).max(2);
        let scratch = [
            ctx.create_buffer("reduce_sum partials a", partials * 4)?,
            ctx.create_buffer("reduce_sum partials b", partials * 4)?,
        ];
        Ok(ReduceSum {
            pipeline,
            scratch,
            capacity,
        })
    }

    /// Records the reduction of the first `n` floats of `input` into
    /// `out[0] = sum`, `out[1] = sum / n` (`out`: [2] f32).
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        n: u32,
        out: &'a Buffer,
    ) -> Result<()> {
        if n as u64 > self.capacity {
            return Err(Error::Invalid(format!(
                "reduce_sum: {n} elements, built for at most {}",
                self.capacity
            )));
        }
        let per_group = self.pipeline.local_size()[0] * ITEMS;
        let mean_scale = if n == 0 { 0.0 } else { 1.0 / n as f32 };
        let mut src = input;
        let mut count = n;
        let mut pass = 0;
        loop {
            let groups = count.div_ceil(per_group).max(1);
            let last = groups == 1;
            let dst = if last { out } else { &self.scratch[pass % 2] };
            let push = ReducePush {
                n: count,
                last: last as u32,
                mean_scale,
            };
            rec.dispatch(
                &self.pipeline,
                &[Bind::Read(src), Bind::Write(dst)],
                bytemuck::bytes_of(&push),
                [groups, 1, 1],
            )?;
            if last {
                return Ok(());
            }
            src = dst;
            count = groups;
            pass += 1;
        }
    }
}
