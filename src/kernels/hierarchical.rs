//! Host side of `glsl/hierarchical_stratified.comp` and
//! `glsl/hierarchical_importance.comp` (shared code in
//! `glsl/common/hierarchical.glsl`): NeRF's hierarchical volume sampling
//! (Mildenhall et al. 2020) and Mip-NeRF's interval resampling (Barron et
//! al. 2021), chosen by [`SamplerParams::mode`]. Oracle (and the exact bins,
//! padding, blur, jitter and `dt` rules): [`crate::oracle::hierarchical`].
//!
//! NeRF renders a ray twice: the coarse network at `N_c` stratified samples
//! between the ray's entry into and exit from the box
//! ([`HierarchicalSampler::record_stratified`]), then the fine network at
//! those samples merged with `N_f` more drawn from the coarse weights
//! ([`HierarchicalSampler::record_importance`]). Both write the layout the
//! marcher ([`crate::kernels::march::MarchBuffers`]) and the compositor
//! ([`crate::kernels::composite::SampleBuffers`]) use, with a fixed count per
//! ray (`offset = r N`, `count = N`): rays that miss the box get `N` samples
//! with `dt = 0`.
//!
//! Mip-NeRF ([`HierarchicalMode::MipNerf`]) renders a ray's *intervals*:
//! the stratified pass writes the `N_c` intervals between `N_c + 1` edges
//! (`t` the midpoint, `dt` the width), and the importance pass draws `N_f +
//! 1` new edges from the coarse weights blurred by a 2-tap max filter and
//! padded by 0.01, writing the `N_f` intervals between them in place of the
//! coarse ones (no merge); one network serves both passes there.

use crate::error::{Error, Result};
pub use crate::kernels::march::RayBuffers;
use crate::oracle::hierarchical::check_counts;
pub use crate::oracle::hierarchical::{
    HierarchicalMode, SamplerParams, FINE_STREAM, MAX_COARSE, MAX_FINE, MAX_STRATIFIED,
    RESAMPLE_PADDING, WEIGHT_PADDING,
};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/hierarchical_stratified.comp`.
    pub struct StratifiedPush {
        pub n_rays: u32,
        pub n_samples: u32,
        pub jitter: u32,
        pub seed: u32,
        pub zero: u32,
        pub intervals: u32,
        pub box_min_x: f32,
        pub box_min_y: f32,
        pub box_min_z: f32,
        pub inv_size_x: f32,
        pub inv_size_y: f32,
        pub inv_size_z: f32,
        pub near_min: f32,
        pub inv_n: f32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/hierarchical_importance.comp`.
    pub struct ImportancePush {
        pub n_rays: u32,
        pub n_coarse: u32,
        pub n_fine: u32,
        pub jitter: u32,
        pub seed: u32,
        pub zero: u32,
        pub intervals: u32,
        pub box_min_x: f32,
        pub box_min_y: f32,
        pub box_min_z: f32,
        pub inv_size_x: f32,
        pub inv_size_y: f32,
        pub inv_size_z: f32,
        pub near_min: f32,
        pub inv_n_fine: f32,
    }
}

/// Where a pass writes its samples: `N` per ray, `S = n_rays N` in all.
#[derive(Debug, Clone, Copy)]
pub struct SampleOutBuffers<'a> {
    /// rays: `[n_rays]` (u32 offset, u32 count) = `(r N, N)`.
    pub rays: &'a Buffer,
    /// positions: `[S, 3]` f32, normalised to the box, in `[0, 1]^3`.
    pub positions: &'a Buffer,
    /// dirs: `[S, 3]` f32, the ray's direction.
    pub dirs: &'a Buffer,
    /// t: `[S]` f32, distance along the ray (world units), sorted per ray.
    pub t: &'a Buffer,
    /// dt: `[S]` f32, `t` of the next sample minus this one's (`far - t`
    /// for a ray's last sample; world units, >= 0); Mip-NeRF: the width of
    /// the interval whose midpoint is `t`.
    pub dt: &'a Buffer,
}

/// The coarse pass's samples, as [`HierarchicalSampler::record_stratified`]
/// wrote them (`N_c` per ray at `r N_c`), and the coarse network's density
/// at them.
#[derive(Debug, Clone, Copy)]
pub struct CoarseSamples<'a> {
    /// t: `[n_rays N_c]` f32, sorted per ray within `[near, far]`.
    pub t: &'a Buffer,
    /// dt: `[n_rays N_c]` f32.
    pub dt: &'a Buffer,
    /// sigma: `[n_rays N_c]` f32, activated density (>= 0, finite).
    pub sigma: &'a Buffer,
}

/// NeRF's two sampling passes.
pub struct HierarchicalSampler {
    stratified: Pipeline,
    importance: Pipeline,
    /// `maxComputeWorkGroupCount[0]` of the device.
    max_groups: u32,
}

impl HierarchicalSampler {
    /// Builds both pipelines.
    pub fn new(ctx: &Context) -> Result<Self> {
        let info = ctx.info();
        // One ray per invocation with loops over its samples (as the marcher).
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(128);
        let stratified = ctx.create_pipeline(
            &PipelineDesc::new(
                "hierarchical_stratified",
                shaders::HIERARCHICAL_STRATIFIED,
                7,
            )
            .push::<StratifiedPush>()
            .local_size([wg, 1, 1]),
        )?;
        let importance = ctx.create_pipeline(
            &PipelineDesc::new(
                "hierarchical_importance",
                shaders::HIERARCHICAL_IMPORTANCE,
                10,
            )
            .push::<ImportancePush>()
            .local_size([wg, 1, 1]),
        )?;
        Ok(HierarchicalSampler {
            stratified,
            importance,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// Workgroups for `n_rays`, within the device's limit.
    fn groups(&self, pipeline: &Pipeline, n_rays: u32) -> Result<u32> {
        let groups = pipeline.groups_for(n_rays as u64);
        if groups > self.max_groups {
            return Err(Error::Limit(format!(
                "{}: {n_rays} rays need {groups} workgroups, the device allows {}; split the \
                 batch",
                pipeline.name(),
                self.max_groups
            )));
        }
        Ok(groups)
    }

    /// Checks the parameters, the rays and the output buffers for `n_rays`
    /// rays of `per_ray` samples; returns `S`.
    fn check(
        kernel: &str,
        params: &SamplerParams,
        rays: &RayBuffers<'_>,
        out: &SampleOutBuffers<'_>,
        n_rays: u32,
        per_ray: u32,
    ) -> Result<u64> {
        params.validate().map_err(Error::Invalid)?;
        let s = n_rays as u64 * per_ray as u64;
        if s > u32::MAX as u64 {
            return Err(Error::Invalid(format!(
                "{kernel}: {n_rays} rays of {per_ray} samples make {s} samples, more than a \
                 u32 offset can address; split the batch"
            )));
        }
        let r = n_rays as u64;
        rays.origins.require(kernel, "origins", 12 * r)?;
        rays.dirs.require(kernel, "dirs", 12 * r)?;
        out.rays.require(kernel, "rays", 8 * r)?;
        out.positions.require(kernel, "positions", 12 * s)?;
        out.dirs.require(kernel, "sample dirs", 12 * s)?;
        out.t.require(kernel, "t", 4 * s)?;
        out.dt.require(kernel, "dt", 4 * s)?;
        Ok(s)
    }

    fn out_binds<'a>(out: &SampleOutBuffers<'a>) -> [Bind<'a>; 5] {
        [
            Bind::Write(out.rays),
            Bind::Write(out.positions),
            Bind::Write(out.dirs),
            Bind::Write(out.t),
            Bind::Write(out.dt),
        ]
    }

    /// Records the stratified (coarse) pass: `n_samples` (1 to
    /// [`MAX_STRATIFIED`]) samples per ray between the ray's `near` and
    /// `far` in the box of `params`, each jittered within its stratum from
    /// `seed` (training), or at the strata's centres with `None`; in
    /// [`HierarchicalMode::MipNerf`] the `n_samples` intervals between
    /// `n_samples + 1` edges (`linspace`, or each jittered within its cell).
    /// Zero rays record nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn record_stratified<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &SamplerParams,
        rays: &RayBuffers<'a>,
        out: &SampleOutBuffers<'a>,
        n_rays: u32,
        n_samples: u32,
        seed: Option<u32>,
    ) -> Result<()> {
        let k = "hierarchical_stratified";
        check_counts(n_samples, None).map_err(Error::Invalid)?;
        if n_rays == 0 {
            return Ok(());
        }
        Self::check(k, params, rays, out, n_rays, n_samples)?;
        let groups = self.groups(&self.stratified, n_rays)?;
        let push = StratifiedPush {
            n_rays,
            n_samples,
            jitter: seed.is_some() as u32,
            seed: seed.unwrap_or(0),
            zero: 0,
            intervals: params.mode.intervals() as u32,
            box_min_x: params.box_min[0],
            box_min_y: params.box_min[1],
            box_min_z: params.box_min[2],
            inv_size_x: params.inv_size[0],
            inv_size_y: params.inv_size[1],
            inv_size_z: params.inv_size[2],
            near_min: params.near_min,
            inv_n: 1.0 / n_samples as f32,
        };
        let mut binds = vec![Bind::Read(rays.origins), Bind::Read(rays.dirs)];
        binds.extend(Self::out_binds(out));
        rec.dispatch(
            &self.stratified,
            &binds,
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }

    /// Records the importance (fine) pass: from the `n_coarse` (1 to
    /// [`MAX_COARSE`]) coarse samples of each ray and their densities,
    /// `n_fine` (1 to [`MAX_FINE`]) samples drawn by inverse CDF from the
    /// coarse weights (stratified jitter from `seed`, or evenly spaced in
    /// the CDF with `None`), merged with the coarse ones: `n_coarse +
    /// n_fine` sorted samples per ray in `out` (which must not alias the
    /// coarse buffers). In [`HierarchicalMode::MipNerf`], `n_fine + 1` edges
    /// drawn from the blurred, padded weights of the coarse intervals and
    /// the `n_fine` intervals between them alone
    /// ([`HierarchicalMode::fine_per_ray`] per ray). `params` must be the
    /// stratified pass's. Zero rays record nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn record_importance<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &SamplerParams,
        rays: &RayBuffers<'a>,
        coarse: &CoarseSamples<'a>,
        out: &SampleOutBuffers<'a>,
        n_rays: u32,
        n_coarse: u32,
        n_fine: u32,
        seed: Option<u32>,
    ) -> Result<()> {
        let k = "hierarchical_importance";
        check_counts(n_coarse, Some(n_fine)).map_err(Error::Invalid)?;
        if n_rays == 0 {
            return Ok(());
        }
        let per_ray = params.mode.fine_per_ray(n_coarse, n_fine);
        Self::check(k, params, rays, out, n_rays, per_ray)?;
        let sc = n_rays as u64 * n_coarse as u64;
        coarse.t.require(k, "coarse t", 4 * sc)?;
        coarse.dt.require(k, "coarse dt", 4 * sc)?;
        coarse.sigma.require(k, "sigma", 4 * sc)?;
        let groups = self.groups(&self.importance, n_rays)?;
        let push = ImportancePush {
            n_rays,
            n_coarse,
            n_fine,
            jitter: seed.is_some() as u32,
            seed: seed.unwrap_or(0),
            zero: 0,
            intervals: params.mode.intervals() as u32,
            box_min_x: params.box_min[0],
            box_min_y: params.box_min[1],
            box_min_z: params.box_min[2],
            inv_size_x: params.inv_size[0],
            inv_size_y: params.inv_size[1],
            inv_size_z: params.inv_size[2],
            near_min: params.near_min,
            // Mip-NeRF draws n_fine + 1 edges: stratified over n_fine + 1
            // strata with jitter, linspace(0, 1, n_fine + 1) without.
            inv_n_fine: if params.mode.intervals() && seed.is_some() {
                1.0 / (n_fine + 1) as f32
            } else {
                1.0 / n_fine as f32
            },
        };
        let mut binds = vec![
            Bind::Read(rays.origins),
            Bind::Read(rays.dirs),
            Bind::Read(coarse.t),
            Bind::Read(coarse.dt),
            Bind::Read(coarse.sigma),
        ];
        binds.extend(Self::out_binds(out));
        rec.dispatch(
            &self.importance,
            &binds,
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }
}
