//! Host side of `glsl/conical_frustum.comp` (shared math in
//! `glsl/common/conical_frustum.glsl`): Mip-NeRF's conical frustums as
//! Gaussians (Barron et al. 2021, eq. 7), one per sample of the dense
//! trainer's layout, in the box's normalised coordinates, for the
//! integrated positional encoding ([`crate::kernels::ipe_encode`]). Oracle,
//! with the formulas and the sample-interval convention (`[t - dt/2, t +
//! dt/2]`): [`crate::oracle::conical_frustum`].
//!
//! Forward only: nothing upstream of the frustums is learned.

use crate::error::{Error, Result};
pub use crate::kernels::ipe_encode::GaussianBuffers;
pub use crate::oracle::conical_frustum::{FrustumParams, MAX_SAMPLES_PER_RAY};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/conical_frustum.comp`.
    pub struct ConicalFrustumPush {
        pub n_rays: u32,
        pub n_samples: u32,
        pub zero: u32,
        pub box_min_x: f32,
        pub box_min_y: f32,
        pub box_min_z: f32,
        pub inv_size_x: f32,
        pub inv_size_y: f32,
        pub inv_size_z: f32,
    }
}

/// The rays and their cones.
#[derive(Debug, Clone, Copy)]
pub struct ConeRays<'a> {
    /// origins: `[n_rays, 3]` f32, world units.
    pub origins: &'a Buffer,
    /// dirs: `[n_rays, 3]` f32, unit length.
    pub dirs: &'a Buffer,
    /// radius: `[n_rays]` f32, the cone's base radius per unit distance
    /// along the ray (its radius at `t` is `radius * t`).
    pub radius: &'a Buffer,
}

/// The samples, in the dense trainer's layout.
#[derive(Debug, Clone, Copy)]
pub struct FrustumSamples<'a> {
    /// rays: `[n_rays]` (u32 offset, u32 count) into `t` and `dt`.
    pub rays: &'a Buffer,
    /// t: `[S]` f32, the interval's midpoint along the ray (world units).
    pub t: &'a Buffer,
    /// dt: `[S]` f32, the interval's width (world units, >= 0): sample `s`
    /// is `[t_s - dt_s / 2, t_s + dt_s / 2]`.
    pub dt: &'a Buffer,
}

/// The conical-frustum kernel.
pub struct ConicalFrustum {
    pipeline: Pipeline,
    /// `maxComputeWorkGroupCount[0]` of the device.
    max_groups: u32,
}

impl ConicalFrustum {
    /// Builds the pipeline.
    pub fn new(ctx: &Context) -> Result<Self> {
        let info = ctx.info();
        // One ray per invocation with a loop over its samples (as the
        // hierarchical sampler).
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(128);
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new("conical_frustum", shaders::CONICAL_FRUSTUM, 8)
                .push::<ConicalFrustumPush>()
                .local_size([wg, 1, 1]),
        )?;
        Ok(ConicalFrustum {
            pipeline,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// Records the Gaussians of the `n_samples` (`S`) samples of `n_rays`
    /// rays: `out.mean` `[S, 3]` (`(mean - box_min) * inv_size`, not
    /// clamped) and `out.var` `[S, 3]` (the covariance's diagonal times
    /// `inv_size^2`) are written at every sample a
    /// ray covers (the rest are left as they are). A ray's samples past
    /// [`MAX_SAMPLES_PER_RAY`] or past `S` are not written (the counts live
    /// on the device, so this cannot be checked here; the dense trainer's
    /// samplers write at most 384 per ray). Zero rays record nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &FrustumParams,
        rays: &ConeRays<'a>,
        samples: &FrustumSamples<'a>,
        out: &GaussianBuffers<'a>,
        n_rays: u32,
        n_samples: u32,
    ) -> Result<()> {
        params.validate().map_err(Error::Invalid)?;
        if n_rays == 0 {
            return Ok(());
        }
        let k = "conical_frustum";
        if n_samples > u32::MAX - MAX_SAMPLES_PER_RAY {
            return Err(Error::Invalid(format!(
                "{k}: {n_samples} samples, at most {} are supported; split the batch",
                u32::MAX - MAX_SAMPLES_PER_RAY
            )));
        }
        let (r, s) = (n_rays as u64, n_samples as u64);
        rays.origins.require(k, "origins", 12 * r)?;
        rays.dirs.require(k, "dirs", 12 * r)?;
        rays.radius.require(k, "radius", 4 * r)?;
        samples.rays.require(k, "rays", 8 * r)?;
        samples.t.require(k, "t", 4 * s)?;
        samples.dt.require(k, "dt", 4 * s)?;
        out.mean.require(k, "mean", 12 * s)?;
        out.var.require(k, "var", 12 * s)?;
        let groups = self.pipeline.groups_within(r, "rays", self.max_groups)?;
        let push = ConicalFrustumPush {
            n_rays,
            n_samples,
            zero: 0,
            box_min_x: params.box_min[0],
            box_min_y: params.box_min[1],
            box_min_z: params.box_min[2],
            inv_size_x: params.inv_size[0],
            inv_size_y: params.inv_size[1],
            inv_size_z: params.inv_size[2],
        };
        rec.dispatch(
            &self.pipeline,
            &[
                Bind::Read(rays.origins),
                Bind::Read(rays.dirs),
                Bind::Read(rays.radius),
                Bind::Read(samples.rays),
                Bind::Read(samples.t),
                Bind::Read(samples.dt),
                Bind::Write(out.mean),
                Bind::Write(out.var),
            ],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }
}
