//! Host side of `glsl/finite_check.comp` and `glsl/finite_check_lane.comp`;
//! oracle: [`crate::oracle::finite_check`].

use crate::error::{Error, Result};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/finite_check.comp`.
    pub struct FiniteCheckPush {
        pub n: u32,
        pub first: u32,
        pub bit: u32,
    }
}

/// Values each invocation tests.
const ITEMS: u32 = 4;

/// Whether float buffers hold an infinite or NaN value, as bits of one
/// `u32` flag word on the device (bit `i`: the `i`-th buffer checked).
pub struct FiniteCheck {
    pipeline: Pipeline,
    /// `glsl/finite_check_lane.comp` (one 4-value texel per invocation, whole
    /// workgroups of quads) for CPU drivers, where a storage-buffer load is a
    /// loop over the lanes: 4.2x faster on lavapipe (a 2^24-value buffer in
    /// 64 ms against 270 ms, measured under load); `None` on GPUs.
    lane: Option<Pipeline>,
    /// The device's `maxTexelBufferElements`.
    max_texels: u64,
    /// Most workgroups along x in one dispatch.
    max_groups: u32,
}

impl FiniteCheck {
    /// Builds the pipelines (256-wide workgroups, or the device's maximum if
    /// lower), with the lane kernel on CPU devices.
    pub fn new(ctx: &Context) -> Result<Self> {
        Self::with_lanes(ctx, ctx.info().device_type == "CPU")
    }

    /// [`Self::new`] with the lane kernel (`lanes`) or the per-value one only.
    pub fn with_lanes(ctx: &Context, lanes: bool) -> Result<Self> {
        let info = ctx.info();
        let wg = info.max_workgroup_invocations.min(256);
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new("finite_check", shaders::FINITE_CHECK, 2)
                .push::<FiniteCheckPush>()
                .local_size([wg, 1, 1])
                .spec(&[(3, Spec::U32(ITEMS))]),
        )?;
        let lane = if lanes {
            Some(
                ctx.create_pipeline(
                    &PipelineDesc::new("finite_check_lane", shaders::FINITE_CHECK_LANE, 2)
                        .push::<FiniteCheckPush>()
                        .local_size([wg, 1, 1])
                        .uniform_texel(0, ash::vk::Format::R32G32B32A32_UINT),
                )?,
            )
        } else {
            None
        };
        Ok(FiniteCheck {
            pipeline,
            lane,
            max_texels: info.max_texel_buffer_elements,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// Records the check of the first `n` floats of `values`, ORing `bit`
    /// into `flag[0]` (`flag`: [1] u32, cleared by the caller) when one is
    /// not finite.
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        values: &'a Buffer,
        n: u32,
        bit: u32,
        flag: &'a Buffer,
    ) -> Result<()> {
        if n as u64 * 4 > values.size() {
            return Err(Error::Invalid(format!(
                "finite_check: {n} values, buffer '{}' holds {} bytes",
                values.name(),
                values.size()
            )));
        }
        let mut first = 0u32;
        if let Some(lane) = &self.lane {
            // Whole workgroups of quads through the lane kernel (where the
            // buffer fits a texel view), the rest below.
            let wg = lane.local_size()[0];
            let groups = n / 4 / wg;
            let mut g0 = 0;
            while g0 < groups && values.padded_size() / 16 <= self.max_texels {
                let count = (groups - g0).min(self.max_groups);
                let push = FiniteCheckPush {
                    n,
                    first: g0 * wg,
                    bit,
                };
                rec.dispatch(
                    lane,
                    &[Bind::Read(values), Bind::ReadWrite(flag)],
                    bytemuck::bytes_of(&push),
                    [count, 1, 1],
                )?;
                g0 += count;
                first = g0 * wg * 4;
            }
        }
        let per_group = self.pipeline.local_size()[0] * ITEMS;
        while first < n {
            let groups = (n - first).div_ceil(per_group).min(self.max_groups);
            let push = FiniteCheckPush { n, first, bit };
            rec.dispatch(
                &self.pipeline,
                &[Bind::Read(values), Bind::ReadWrite(flag)],
                bytemuck::bytes_of(&push),
                [groups, 1, 1],
            )?;
            first = first.saturating_add(groups * per_group);
        }
        Ok(())
    }

    /// Clears `flag` and records the check of each `(buffer, n)` of
    /// `buffers`, buffer `i` setting bit `i` (at most 32 buffers).
    pub fn record_all<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        buffers: &[(&'a Buffer, u32)],
        flag: &'a Buffer,
    ) -> Result<()> {
        if buffers.len() > 32 {
            return Err(Error::Invalid(format!(
                "finite_check: {} buffers, one flag word holds 32",
                buffers.len()
            )));
        }
        rec.fill(flag, 0);
        for (i, &(b, n)) in buffers.iter().enumerate() {
            self.record(rec, b, n, 1 << i, flag)?;
        }
        Ok(())
    }
}
