//! Host side of `glsl/sample_footprint.comp`: each marched sample's footprint
//! (its cone's radius in the hash grid's units), the per-sample input of the
//! anti-aliased hash grid ([`crate::kernels::hash_encode`] with
//! `footprint_weighting`). Oracle: [`crate::oracle::sample_footprint`].
//!
//! A separate small kernel rather than one more output of the marcher: it
//! runs only for models that weight their grid (the march kernels every
//! preset shares stay as they are), after every march that writes samples
//! the field reads (the training march, the compaction's re-march, each
//! rendering round), from what those marches already write (the per-ray
//! ranges and `t`).

use crate::error::{Error, Result};
pub use crate::oracle::sample_footprint::grid_units_per_world;
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/sample_footprint.comp`.
    pub struct SampleFootprintPush {
        /// Rays R.
        pub n_rays: u32,
        /// Samples; those at or past it are not written.
        pub n_samples: u32,
        /// Grid units per world unit ([`grid_units_per_world`]).
        pub scale: f32,
    }
}

/// The kernel.
pub struct SampleFootprint {
    pipeline: Pipeline,
    max_groups: u32,
}

impl SampleFootprint {
    /// Builds the pipeline.
    pub fn new(ctx: &Context) -> Result<Self> {
        let info = ctx.info();
        // One ray per invocation with loops of uneven length, as the marcher.
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(128);
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new("sample_footprint", shaders::SAMPLE_FOOTPRINT, 4)
                .push::<SampleFootprintPush>()
                .local_size([wg, 1, 1]),
        )?;
        Ok(SampleFootprint {
            pipeline,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// Records `footprint[s] = radius[r] * scale * t[s]` for every sample `s
    /// < n_samples` of each of the first `n_rays` rays. `rays`: `[n_rays]`
    /// (u32 offset, u32 count), the marcher's; `t`: `[n_samples]` f32, world
    /// units along the unit ray; `radius`: `[n_rays]` f32, the cone's radius
    /// per unit distance; `footprint`: `[n_samples]` f32, the grid's units
    /// (entries outside every ray's range are left as they were); `scale`:
    /// grid units per world unit, finite and positive.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        rays: &'a Buffer,
        t: &'a Buffer,
        radius: &'a Buffer,
        footprint: &'a Buffer,
        scale: f32,
        n_rays: u32,
        n_samples: u32,
    ) -> Result<()> {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(Error::Invalid(format!(
                "sample_footprint: grid units per world unit {scale}; it must be finite and positive"
            )));
        }
        if n_rays == 0 || n_samples == 0 {
            return Ok(());
        }
        let k = "sample_footprint";
        let (r, s) = (n_rays as u64, n_samples as u64);
        rays.require(k, "rays", 8 * r)?;
        radius.require(k, "radius", 4 * r)?;
        t.require(k, "t", 4 * s)?;
        footprint.require(k, "footprint", 4 * s)?;
        let groups = self.pipeline.groups_for(r);
        if groups > self.max_groups {
            return Err(Error::Limit(format!(
                "sample_footprint: {n_rays} rays need {groups} workgroups, the device has {}",
                self.max_groups
            )));
        }
        let push = SampleFootprintPush {
            n_rays,
            n_samples,
            scale,
        };
        // Only the rays' samples are written: read-write for the barriers.
        rec.dispatch(
            &self.pipeline,
            &[
                Bind::Read(rays),
                Bind::Read(t),
                Bind::Read(radius),
                Bind::ReadWrite(footprint),
            ],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }
}
