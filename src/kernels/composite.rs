//! Host side of `glsl/composite.comp` (forward) and
//! `glsl/composite_backward.comp` (fused loss and backward); oracle:
//! [`crate::oracle::composite`].

use crate::error::{Error, Result};
pub use crate::oracle::composite::{DistortionLoss, Loss, DEFAULT_THRESHOLD};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/composite.comp`.
    pub struct CompositePush {
        pub n_rays: u32,
        pub n_samples: u32,
        pub threshold: f32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/composite_backward.comp`.
    pub struct CompositeBackwardPush {
        pub n_rays: u32,
        pub n_samples: u32,
        /// 0: L2, 1: Huber.
        pub loss_kind: u32,
        pub huber_delta: f32,
        pub loss_scale: f32,
        /// The distortion loss's weight (0: none).
        pub distortion: f32,
        /// Its `s(t) = t / (t + scale)` (1 when there is none).
        pub distortion_scale: f32,
    }
}

/// The per-sample inputs of both passes. `S` is the number of samples
/// (`sigma.size() / 4`); every ray's range must lie within `0..S` (the kernels
/// clip ranges that do not).
#[derive(Debug, Clone, Copy)]
pub struct SampleBuffers<'a> {
    /// rays: [n_rays] (u32 offset, u32 count) into the sample arrays.
    pub rays: &'a Buffer,
    /// sigma: [S] f32, activated density (>= 0).
    pub sigma: &'a Buffer,
    /// rgb: [S, 3] f32.
    pub rgb: &'a Buffer,
    /// dt: [S] f32, step length of each sample.
    pub dt: &'a Buffer,
    /// t: [S] f32, distance along the ray (for the depth; the backward ignores it).
    pub t: &'a Buffer,
}

/// The forward pass's outputs (and the backward's inputs).
#[derive(Debug, Clone, Copy)]
pub struct ForwardBuffers<'a> {
    /// color: [n_rays, 3] f32, background included.
    pub color: &'a Buffer,
    /// opacity: [n_rays] f32, the sum of the weights (1 - final transmittance).
    pub opacity: &'a Buffer,
    /// depth: [n_rays] f32, expected depth `sum w t` (not normalised).
    pub depth: &'a Buffer,
    /// samples_used: [n_rays] u32, samples composited before early termination.
    pub samples_used: &'a Buffer,
}

/// The backward pass's outputs.
#[derive(Debug, Clone, Copy)]
pub struct GradientBuffers<'a> {
    /// d_sigma: [S] f32 (overwritten within every ray's range; zero after termination).
    pub d_sigma: &'a Buffer,
    /// d_rgb: [S, 3] f32 (overwritten like `d_sigma`).
    pub d_rgb: &'a Buffer,
    /// loss: [n_rays] f32, per-ray loss times `loss_scale`.
    pub loss: &'a Buffer,
}

/// Volume compositing of packed per-ray samples with early termination, and
/// its fused loss + backward. One invocation per ray.
pub struct Compositor {
    forward: Pipeline,
    /// `glsl/composite_median.comp`: the forward plus the median depth.
    forward_median: Pipeline,
    backward: Pipeline,
    threshold: f32,
    /// The distortion loss the backward adds, if any.
    distortion: Option<DistortionLoss>,
    /// `maxComputeWorkGroupCount[0]` of the device.
    max_groups: u32,
}

impl Compositor {
    /// The same compositor whose backward adds `distortion`'s gradient
    /// (Mip-NeRF 360's distortion loss; `None`: the photometric loss alone).
    pub fn with_distortion(mut self, distortion: Option<DistortionLoss>) -> Result<Self> {
        if let Some(d) = distortion {
            if !(d.weight.is_finite() && d.weight >= 0.0 && d.scale.is_finite() && d.scale > 0.0) {
                return Err(Error::Invalid(format!(
                    "composite: distortion weight {} must be >= 0 and scale {} > 0",
                    d.weight, d.scale
                )));
            }
        }
        self.distortion = distortion;
        Ok(self)
    }

    /// The distortion loss the backward adds.
    pub fn distortion(&self) -> Option<DistortionLoss> {
        self.distortion
    }

    /// Builds both pipelines. `threshold`: rays stop once their transmittance
    /// falls below it ([`DEFAULT_THRESHOLD`] = 1e-4; 0 disables termination).
    pub fn new(ctx: &Context, threshold: f32) -> Result<Self> {
        if threshold.is_nan() || threshold < 0.0 {
            return Err(Error::Invalid(format!(
                "composite: transmittance threshold {threshold} must be >= 0"
            )));
        }
        let info = ctx.info();
        // One ray per invocation, loops of uneven length: moderate groups
        // spread the rays over the device's cores; 128 or the device's maximum.
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(128);
        let forward = ctx.create_pipeline(
            &PipelineDesc::new("composite", shaders::COMPOSITE, 10)
                .push::<CompositePush>()
                .local_size([wg, 1, 1]),
        )?;
        let forward_median = ctx.create_pipeline(
            &PipelineDesc::new("composite_median", shaders::COMPOSITE_MEDIAN, 11)
                .push::<CompositePush>()
                .local_size([wg, 1, 1]),
        )?;
        let backward = ctx.create_pipeline(
            &PipelineDesc::new("composite_backward", shaders::COMPOSITE_BACKWARD, 11)
                .push::<CompositeBackwardPush>()
                .local_size([wg, 1, 1]),
        )?;
        Ok(Compositor {
            forward,
            forward_median,
            backward,
            threshold,
            distortion: None,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// The early-termination threshold.
    pub fn threshold(&self) -> f32 {
        self.threshold
    }

    fn groups(&self, pipeline: &Pipeline, n_rays: u32) -> Result<u32> {
        let groups = pipeline.groups_for(n_rays as u64);
        if groups > self.max_groups {
            let max = self.max_groups;
            let most = max as u64 * pipeline.local_size()[0] as u64;
            return Err(Error::Limit(format!(
                "{}: {n_rays} rays need {groups} workgroups, the device's maxComputeWorkGroupCount allows {max} \
                 (at most {most} rays per call); split the batch",
                pipeline.name()
            )));
        }
        Ok(groups)
    }

    /// Checks the sample arrays and returns `S`.
    fn samples(samples: &SampleBuffers<'_>, n_rays: u32) -> Result<u32> {
        let s = samples.sigma.size() / 4;
        let s32 = u32::try_from(s)
            .map_err(|_| Error::Limit(format!("composite: {s} samples exceed u32")))?;
        samples
            .rays
            .require("composite", "rays", 8 * n_rays as u64)?;
        samples.rgb.require("composite", "rgb", 12 * s)?;
        samples.dt.require("composite", "dt", 4 * s)?;
        samples.t.require("composite", "t", 4 * s)?;
        Ok(s32)
    }

    /// Records the forward pass over `n_rays` rays.
    /// `background`: [n_rays, 3] f32 (per ray); outputs in `out` (overwritten).
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        samples: &SampleBuffers<'a>,
        background: &'a Buffer,
        out: &ForwardBuffers<'a>,
        n_rays: u32,
    ) -> Result<()> {
        self.record_forward_impl(rec, samples, background, out, None, n_rays)
    }

    /// As [`Compositor::record_forward`], and also the median depth
    /// (`glsl/composite_median.comp`): `median_depth` [n_rays] f32 gets the
    /// `t` of the first sample at which the accumulated weight reaches 0.5,
    /// 0 where the ray's opacity stays below 0.5.
    pub fn record_forward_median<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        samples: &SampleBuffers<'a>,
        background: &'a Buffer,
        out: &ForwardBuffers<'a>,
        median_depth: &'a Buffer,
        n_rays: u32,
    ) -> Result<()> {
        self.record_forward_impl(rec, samples, background, out, Some(median_depth), n_rays)
    }

    fn record_forward_impl<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        samples: &SampleBuffers<'a>,
        background: &'a Buffer,
        out: &ForwardBuffers<'a>,
        median_depth: Option<&'a Buffer>,
        n_rays: u32,
    ) -> Result<()> {
        if n_rays == 0 {
            return Ok(());
        }
        let n_samples = Self::samples(samples, n_rays)?;
        let r = n_rays as u64;
        background.require("composite", "background", 12 * r)?;
        out.color.require("composite", "color", 12 * r)?;
        out.opacity.require("composite", "opacity", 4 * r)?;
        out.depth.require("composite", "depth", 4 * r)?;
        out.samples_used
            .require("composite", "samples_used", 4 * r)?;
        if let Some(m) = median_depth {
            m.require("composite", "median_depth", 4 * r)?;
        }
        let push = CompositePush {
            n_rays,
            n_samples,
            threshold: self.threshold,
        };
        let pipeline = if median_depth.is_some() {
            &self.forward_median
        } else {
            &self.forward
        };
        let groups = self.groups(pipeline, n_rays)?;
        let mut binds = vec![
            Bind::Read(samples.rays),
            Bind::Read(samples.sigma),
            Bind::Read(samples.rgb),
            Bind::Read(samples.dt),
            Bind::Read(samples.t),
            Bind::Read(background),
            Bind::Write(out.color),
            Bind::Write(out.opacity),
            Bind::Write(out.depth),
            Bind::Write(out.samples_used),
        ];
        binds.extend(median_depth.map(Bind::Write));
        rec.dispatch(pipeline, &binds, bytemuck::bytes_of(&push), [groups, 1, 1])
    }

    /// Records the fused loss and backward pass over `n_rays` rays.
    /// `background`, `target`: [n_rays, 3] f32; `forward`: the forward's
    /// outputs for the same inputs (its `color` and `samples_used` are read, so
    /// the backward keeps exactly the forward's termination points). The loss
    /// is `loss_scale * sum_channels loss(C - target)` (e.g. `loss_scale =
    /// 1 / n_rays` for a mean). Gradients and losses go to `grads`.
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        samples: &SampleBuffers<'a>,
        target: &'a Buffer,
        forward: &ForwardBuffers<'a>,
        loss: Loss,
        loss_scale: f32,
        grads: &GradientBuffers<'a>,
        n_rays: u32,
    ) -> Result<()> {
        if n_rays == 0 {
            return Ok(());
        }
        let n_samples = Self::samples(samples, n_rays)?;
        let r = n_rays as u64;
        target.require("composite", "target", 12 * r)?;
        forward.color.require("composite", "color", 12 * r)?;
        forward
            .samples_used
            .require("composite", "samples_used", 4 * r)?;
        grads
            .d_sigma
            .require("composite", "d_sigma", 4 * n_samples as u64)?;
        grads
            .d_rgb
            .require("composite", "d_rgb", 12 * n_samples as u64)?;
        grads.loss.require("composite", "loss", 4 * r)?;
        let (loss_kind, huber_delta) = match loss {
            Loss::L2 => (0, 0.0),
            Loss::Huber { delta } => {
                if delta.is_nan() || delta <= 0.0 {
                    return Err(Error::Invalid(format!(
                        "composite: Huber delta {delta} must be > 0"
                    )));
                }
                (1, delta)
            }
        };
        let (distortion, distortion_scale) =
            self.distortion.map_or((0.0, 1.0), |d| (d.weight, d.scale));
        let push = CompositeBackwardPush {
            n_rays,
            n_samples,
            loss_kind,
            huber_delta,
            loss_scale,
            distortion,
            distortion_scale,
        };
        let groups = self.groups(&self.backward, n_rays)?;
        rec.dispatch(
            &self.backward,
            &[
                Bind::Read(samples.rays),
                Bind::Read(samples.sigma),
                Bind::Read(samples.rgb),
                Bind::Read(samples.dt),
                Bind::Read(target),
                Bind::Read(forward.color),
                Bind::Read(forward.samples_used),
                Bind::ReadWrite(grads.d_sigma),
                Bind::Write(grads.d_rgb),
                Bind::Write(grads.loss),
                Bind::Read(samples.t),
            ],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }
}

/// Floats of per-ray state [`CompositeRound`] keeps: T, r, g, b, depth,
/// opacity, median depth, samples composited.
pub const ROUND_STATE: usize = 8;

/// `glsl/composite_round.comp`: compositing in rounds, for the renderer's
/// march in rounds ([`crate::kernels::march::Marcher::record_round`]): each
/// round composites the rays' new samples onto their state `[n_rays, 8]`
/// ([`ROUND_STATE`]; T = 1, the rest 0 before the first round) and ends the
/// march (`t_state[ray] = -1`) of a ray whose transmittance falls below the
/// threshold. Over all rounds a ray gets exactly [`Compositor`]'s forward
/// result. Oracle: [`crate::oracle::composite::composite_round`].
pub struct CompositeRound {
    pipeline: Pipeline,
    threshold: f32,
}

impl CompositeRound {
    /// The kernel, with early termination at transmittance `threshold`.
    pub fn new(ctx: &Context, threshold: f32) -> Result<Self> {
        if threshold.is_nan() || threshold < 0.0 {
            return Err(Error::Invalid(format!(
                "composite_round: transmittance threshold {threshold} must be >= 0"
            )));
        }
        let info = ctx.info();
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(128);
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new("composite_round", shaders::COMPOSITE_ROUND, 7)
                .push::<CompositePush>()
                .local_size([wg, 1, 1]),
        )?;
        Ok(CompositeRound {
            pipeline,
            threshold,
        })
    }

    /// The state a ray starts with.
    pub fn initial_state(n_rays: usize) -> Vec<f32> {
        let mut s = vec![0.0f32; ROUND_STATE * n_rays];
        for r in 0..n_rays {
            s[ROUND_STATE * r] = 1.0;
        }
        s
    }

    /// Records one round over `n_rays` rays.
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        samples: &SampleBuffers<'a>,
        state: &'a Buffer,
        t_state: &'a Buffer,
        n_rays: u32,
    ) -> Result<()> {
        if n_rays == 0 {
            return Ok(());
        }
        let r = n_rays as u64;
        let k = "composite_round";
        samples.rays.require(k, "rays", 8 * r)?;
        state.require(k, "state", 4 * ROUND_STATE as u64 * r)?;
        t_state.require(k, "t_state", 4 * r)?;
        let n_samples = (samples.sigma.size() / 4).min(u32::MAX as u64) as u32;
        samples.rgb.require(k, "rgb", 12 * n_samples as u64)?;
        samples.dt.require(k, "dt", 4 * n_samples as u64)?;
        samples.t.require(k, "t", 4 * n_samples as u64)?;
        let push = CompositePush {
            n_rays,
            n_samples,
            threshold: self.threshold,
        };
        rec.dispatch(
            &self.pipeline,
            &[
                Bind::Read(samples.rays),
                Bind::Read(samples.sigma),
                Bind::Read(samples.rgb),
                Bind::Read(samples.dt),
                Bind::Read(samples.t),
                Bind::ReadWrite(state),
                Bind::ReadWrite(t_state),
            ],
            bytemuck::bytes_of(&push),
            [self.pipeline.groups_for(r), 1, 1],
        )
    }
}
