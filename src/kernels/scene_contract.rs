//! Host side of `glsl/scene_contract.comp`: Mip-NeRF 360's scene contraction
//! of sample positions for unbounded scenes; oracle:
//! [`crate::oracle::scene_contract`].

use crate::error::{Error, Result};
pub use crate::oracle::scene_contract::{contract_scale, contract_scale_with};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/scene_contract.comp`.
    pub struct ContractPush {
        pub n: u32,
        pub scale: f32,
    }
}

/// The contraction of a march domain of `cascades` cascades, undistorted
/// within `inner` scene boxes of its centre. One invocation per sample.
pub struct SceneContract {
    pipeline: Pipeline,
    scale: f32,
    max_groups: u32,
}

impl SceneContract {
    /// The kernel for a march domain of `cascades` cascades (1 to 8) whose
    /// uncontracted box is `inner` scene boxes wide (1 up to
    /// `2^(cascades-1)`).
    pub fn new(ctx: &Context, cascades: u32, inner: f32) -> Result<Self> {
        if !(1..=8).contains(&cascades) {
            return Err(Error::Invalid(format!(
                "scene_contract: {cascades} cascades (1 to 8)"
            )));
        }
        let widest = (1u32 << (cascades - 1)) as f32;
        if !(1.0..=widest).contains(&inner) {
            return Err(Error::Invalid(format!(
                "scene_contract: an uncontracted box of {inner} scene boxes (1 to {widest} with \
                 {cascades} cascades)"
            )));
        }
        let info = ctx.info();
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new("scene_contract", shaders::SCENE_CONTRACT, 2)
                .push::<ContractPush>()
                .local_size([wg, 1, 1]),
        )?;
        Ok(SceneContract {
            pipeline,
            scale: contract_scale_with(cascades, inner),
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// The `scale` it contracts with (`2^cascades / inner`).
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// Records the contraction of `n` positions ([n, 3] f32, march domain)
    /// into `contracted` ([n, 3] f32, the field's cube).
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        contracted: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        positions.require("scene_contract", "positions", 12 * n as u64)?;
        contracted.require("scene_contract", "contracted", 12 * n as u64)?;
        let groups = self.pipeline.groups_for(n as u64);
        if groups > self.max_groups {
            return Err(Error::Limit(format!(
                "scene_contract: {n} samples need {groups} workgroups, the device allows {} \
                 (maxComputeWorkGroupCount[0]); split the batch",
                self.max_groups
            )));
        }
        let push = ContractPush {
            n,
            scale: self.scale,
        };
        rec.dispatch(
            &self.pipeline,
            &[Bind::Read(positions), Bind::Write(contracted)],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }
}
