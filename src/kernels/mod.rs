//! Host wrappers: one per GLSL kernel under `glsl/`, named after it. Each builds
//! its pipelines from the device's properties and records dispatches that
//! declare what they read and write.

pub mod adam;
pub mod appearance;
pub mod background_loss;
pub mod composite;
pub mod conical_frustum;
pub mod deform_encode;
pub mod deform_probe;
pub mod dense;
pub mod dense_field_glue;
pub mod density_grid;
pub mod elastic_loss;
pub mod field_glue;
pub mod finite_check;
pub mod fourier_encode;
pub mod hash_encode;
pub mod hierarchical;
pub mod ipe_encode;
pub mod march;
pub mod mlp;
pub mod mlp_fast;
pub mod occupancy;
pub mod pose_refine;
pub mod ray_batch;
pub mod reduce;
pub mod render_fused;
pub mod sample_footprint;
pub mod scene_contract;
pub mod se3_warp;
pub mod sh_encode;

pub use crate::codegen::BatchLayout;

use crate::error::Result;
use crate::vk::{Bind, Context, Pipeline, PipelineDesc, PushConstants, Recorder, Spec};

/// A kernel of one invocation per item (point, probe) along x, in
/// workgroups of up to 256 invocations (the device's limits permitting),
/// with the device's workgroup-count limit: the common shape of the
/// deformation kernels (`se3_warp`, `deform_encode`, `elastic_loss`,
/// `background_loss`, `deform_probe`).
pub(crate) struct ItemPipeline {
    pipeline: Pipeline,
    /// `maxComputeWorkGroupCount[0]` of the device.
    max_groups: u32,
}

impl ItemPipeline {
    /// Builds the pipeline `name` (`bindings` storage buffers, push
    /// constants `P`, specialization constants `spec` from id 3).
    pub(crate) fn new<P: PushConstants>(
        ctx: &Context,
        (name, spirv, bindings): (&str, &[u8], u32),
        spec: &[(u32, Spec)],
    ) -> Result<Self> {
        let info = ctx.info();
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new(name, spirv, bindings)
                .push::<P>()
                .local_size([wg, 1, 1])
                .spec(spec),
        )?;
        Ok(ItemPipeline {
            pipeline,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// The kernel's name.
    pub(crate) fn name(&self) -> &str {
        self.pipeline.name()
    }

    /// Records one dispatch over `n` items (`what`: "points", "probes"),
    /// or an error when they need more workgroups than the device allows.
    pub(crate) fn dispatch<'a, P: PushConstants>(
        &'a self,
        rec: &mut Recorder<'a>,
        binds: &[Bind<'a>],
        push: &P,
        (n, what): (u32, &str),
    ) -> Result<()> {
        let groups = self
            .pipeline
            .groups_within(n as u64, what, self.max_groups)?;
        rec.dispatch(
            &self.pipeline,
            binds,
            bytemuck::bytes_of(push),
            [groups, 1, 1],
        )
    }
}

/// The end of the rows `[first, first + count)` of an `[rows, 3]` f32
/// buffer, or an error naming `kernel` when the kernel's 32-bit float
/// indices (`3 * row`) cannot reach them.
pub(crate) fn row_end(kernel: &str, first: u32, count: u64) -> Result<u64> {
    let end = first as u64 + count;
    if end > (u32::MAX / 3) as u64 {
        return Err(crate::error::Error::Invalid(format!(
            "{kernel}: rows up to {end} exceed the kernel's 32-bit indices; split the batch"
        )));
    }
    Ok(end)
}
