//! Host side of `glsl/adam.comp` and `glsl/adam_lane.comp`; oracle: [`crate::oracle::adam`].

use crate::error::{Error, Result};
use crate::oracle::adam::{bias_corrections, AdamConfig};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/adam.comp`.
    pub struct AdamPush {
        pub n: u32,
        pub first: u32,
        pub zero: u32,
        pub lr: f32,
        pub beta1: f32,
        pub beta2: f32,
        pub epsilon: f32,
        pub l2: f32,
        pub bias1: f32,
        pub bias2: f32,
        pub grad_scale: f32,
    }
}

/// How invocations map to parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdamMapping {
    /// One invocation per parameter (`glsl/adam.comp`): for GPUs.
    PerParameter,
    /// One invocation per 4 parameters, straight-line, over whole workgroups
    /// (`glsl/adam_lane.comp`), the rest per parameter: for CPU drivers
    /// (lavapipe), where it measured 8.3-8.7x faster (BENCHMARKS.md).
    LanePerQuad,
}

impl AdamMapping {
    /// [`AdamMapping::LanePerQuad`] on CPU devices with subgroup shuffles,
    /// [`AdamMapping::PerParameter`] elsewhere.
    pub fn for_device(ctx: &Context) -> Self {
        let info = ctx.info();
        if info.device_type == "CPU" && info.subgroup_shuffle {
            AdamMapping::LanePerQuad
        } else {
            AdamMapping::PerParameter
        }
    }
}

/// The Adam optimiser kernel.
pub struct Adam {
    pipeline: Pipeline,
    /// The same with SPARSE.
    sparse: Pipeline,
    /// [`AdamMapping::LanePerQuad`]: `glsl/adam_lane.comp`, dense and sparse.
    lane: Option<(Pipeline, Pipeline)>,
    /// Most workgroups along x in one dispatch.
    max_groups: u32,
}

impl Adam {
    /// Builds the pipelines (256-wide workgroups, or the device's maximum if
    /// lower) with the device's [`AdamMapping`].
    pub fn new(ctx: &Context) -> Result<Self> {
        Self::with_mapping(ctx, AdamMapping::for_device(ctx))
    }

    /// Builds the pipelines for `mapping` ([`AdamMapping::LanePerQuad`] needs
    /// subgroup shuffles).
    pub fn with_mapping(ctx: &Context, mapping: AdamMapping) -> Result<Self> {
        let info = ctx.info();
        let wg = info.max_workgroup_invocations.min(256);
        let desc = |spec| {
            PipelineDesc::new("adam", shaders::ADAM, 4)
                .push::<AdamPush>()
                .local_size([wg, 1, 1])
                .spec(spec)
        };
        let pipeline = ctx.create_pipeline(&desc(&[(3, Spec::Bool(false))]))?;
        let sparse = ctx.create_pipeline(&desc(&[(3, Spec::Bool(true))]))?;
        let lane = match mapping {
            AdamMapping::PerParameter => None,
            AdamMapping::LanePerQuad => {
                if !info.subgroup_shuffle {
                    return Err(Error::Limit(format!(
                        "adam: AdamMapping::LanePerQuad needs subgroup shuffles, which {} lacks",
                        info.name
                    )));
                }
                let lane = |sparse: bool| {
                    let spec = [(3, Spec::Bool(sparse))];
                    let mut d = PipelineDesc::new("adam_lane", shaders::ADAM_LANE, 7)
                        .push::<AdamPush>()
                        .local_size([wg, 1, 1])
                        .spec(&spec);
                    for b in 0..4 {
                        d = d.uniform_texel(b, ash::vk::Format::R32G32B32A32_SFLOAT);
                    }
                    ctx.create_pipeline(&d)
                };
                Some((lane(false)?, lane(true)?))
            }
        };
        Ok(Adam {
            pipeline,
            sparse,
            lane,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// How invocations map to parameters.
    pub fn mapping(&self) -> AdamMapping {
        if self.lane.is_some() {
            AdamMapping::LanePerQuad
        } else {
            AdamMapping::PerParameter
        }
    }

    /// Records one step (`step` is 1-based) over `n` parameters.
    /// `params`, `m`, `v`: [n] f32, updated in place; `grads`: [n] f32.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        cfg: &AdamConfig,
        step: u32,
        grad_scale: f32,
        n: u32,
        params: &'a Buffer,
        grads: &'a Buffer,
        m: &'a Buffer,
        v: &'a Buffer,
    ) -> Result<()> {
        self.record_step(rec, cfg, step, grad_scale, false, n, params, grads, m, v)
    }

    /// [`Self::record`] for sparse gradients (oracle: `adam_sparse`): a
    /// parameter whose gradient is exactly zero keeps its value and moments,
    /// as tiny-cuda-nn treats the hash table.
    #[allow(clippy::too_many_arguments)]
    pub fn record_sparse<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        cfg: &AdamConfig,
        step: u32,
        grad_scale: f32,
        n: u32,
        params: &'a Buffer,
        grads: &'a Buffer,
        m: &'a Buffer,
        v: &'a Buffer,
    ) -> Result<()> {
        self.record_step(rec, cfg, step, grad_scale, true, n, params, grads, m, v)
    }

    #[allow(clippy::too_many_arguments)]
    fn record_step<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        cfg: &AdamConfig,
        step: u32,
        grad_scale: f32,
        sparse: bool,
        n: u32,
        params: &'a Buffer,
        grads: &'a Buffer,
        m: &'a Buffer,
        v: &'a Buffer,
    ) -> Result<()> {
        let (bias1, bias2) = bias_corrections(cfg, step);
        let mut push = AdamPush {
            n,
            first: 0,
            zero: 0,
            lr: cfg.learning_rate,
            beta1: cfg.beta1,
            beta2: cfg.beta2,
            epsilon: cfg.epsilon,
            l2: cfg.l2_reg,
            bias1,
            bias2,
            grad_scale,
        };
        let mut first = 0u32;
        if let Some((dense_q, sparse_q)) = &self.lane {
            // Whole workgroups of quads through the lane kernel, in dispatches
            // of at most `max_groups` workgroups; the rest below.
            let lane = if sparse { sparse_q } else { dense_q };
            let wg = lane.local_size()[0];
            let groups = n / 4 / wg;
            let mut g0 = 0;
            while g0 < groups {
                let count = (groups - g0).min(self.max_groups);
                push.first = g0 * wg;
                rec.dispatch(
                    lane,
                    &[
                        Bind::Read(params),
                        Bind::Read(grads),
                        Bind::Read(m),
                        Bind::Read(v),
                        Bind::Write(params),
                        Bind::Write(m),
                        Bind::Write(v),
                    ],
                    bytemuck::bytes_of(&push),
                    [count, 1, 1],
                )?;
                g0 += count;
            }
            first = groups * wg * 4;
        }
        let pipeline = if sparse { &self.sparse } else { &self.pipeline };
        let wg = pipeline.local_size()[0];
        let mut start = first;
        while start < n {
            let count = (n - start).min(self.max_groups * wg);
            push.first = start;
            rec.dispatch(
                pipeline,
                &[
                    Bind::ReadWrite(params),
                    Bind::Read(grads),
                    Bind::ReadWrite(m),
                    Bind::ReadWrite(v),
                ],
                bytemuck::bytes_of(&push),
                [pipeline.groups_for(count as u64), 1, 1],
            )?;
            start += count;
        }
        Ok(())
    }
}
