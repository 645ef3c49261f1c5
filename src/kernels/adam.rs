//! Host side of `glsl/adam.comp`; oracle: [`crate::oracle::adam`].

use crate::error::Result;
use crate::oracle::adam::{bias_corrections, AdamConfig};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/adam.comp`.
    pub struct AdamPush {
        pub n: u32,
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

/// The Adam optimiser kernel.
pub struct Adam {
    pipeline: Pipeline,
    /// The same with SPARSE.
    sparse: Pipeline,
}

impl Adam {
    /// Builds the pipelines (256-wide workgroups, or the device's maximum if lower).
    pub fn new(ctx: &Context) -> Result<Self> {
        let wg = ctx.info().max_workgroup_invocations.min(256);
        let desc = |spec| {
            PipelineDesc::new("adam", shaders::ADAM, 4)
                .push::<AdamPush>()
                .local_size([wg, 1, 1])
                .spec(spec)
        };
        let pipeline = ctx.create_pipeline(&desc(&[(3, Spec::Bool(false))]))?;
        let sparse = ctx.create_pipeline(&desc(&[(3, Spec::Bool(true))]))?;
        Ok(Adam { pipeline, sparse })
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
        let push = AdamPush {
            n,
            lr: cfg.learning_rate,
            beta1: cfg.beta1,
            beta2: cfg.beta2,
            epsilon: cfg.epsilon,
            l2: cfg.l2_reg,
            bias1,
            bias2,
            grad_scale,
        };
        let pipeline = if sparse { &self.sparse } else { &self.pipeline };
        rec.dispatch(
            pipeline,
            &[
                Bind::ReadWrite(params),
                Bind::Read(grads),
                Bind::ReadWrite(m),
                Bind::ReadWrite(v),
            ],
            bytemuck::bytes_of(&push),
            [pipeline.groups_for(n as u64), 1, 1],
        )
    }
}
