//! Host side of `glsl/sh_encode.comp` (forward) and
//! `glsl/sh_encode_backward.comp` (backward); oracle: [`crate::oracle::sh_encode`].

use crate::error::{Error, Result};
use crate::oracle::sh_encode::MAX_DEGREE;
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/sh_encode.comp` and `glsl/sh_encode_backward.comp`.
    pub struct ShPush {
        pub n: u32,
    }
}

/// Spherical-harmonics encoding of unit directions (degree 1..=4, so 1, 4, 9 or
/// 16 coefficients per direction), forward and backward. One invocation per
/// direction; the degree is a specialization constant.
pub struct SphericalHarmonics {
    degree: u32,
    forward: Pipeline,
    backward: Pipeline,
    /// `maxComputeWorkGroupCount[0]` of the device.
    max_groups: u32,
}

/// Workgroup width: 256 invocations, or the device's maximum if lower.
fn workgroup_size(ctx: &Context) -> u32 {
    let info = ctx.info();
    info.max_workgroup_invocations
        .min(info.max_workgroup_size[0])
        .min(256)
}

impl SphericalHarmonics {
    /// Builds the forward and backward pipelines for `degree` (1..=4).
    pub fn new(ctx: &Context, degree: u32) -> Result<Self> {
        if !(1..=MAX_DEGREE).contains(&degree) {
            return Err(Error::Invalid(format!(
                "spherical harmonics degree {degree} is not in 1..={MAX_DEGREE}"
            )));
        }
        let wg = workgroup_size(ctx);
        let spec = [(3, Spec::U32(degree))];
        let forward = ctx.create_pipeline(
            &PipelineDesc::new("sh_encode", shaders::SH_ENCODE, 2)
                .push::<ShPush>()
                .local_size([wg, 1, 1])
                .spec(&spec),
        )?;
        let backward = ctx.create_pipeline(
            &PipelineDesc::new("sh_encode_backward", shaders::SH_ENCODE_BACKWARD, 3)
                .push::<ShPush>()
                .local_size([wg, 1, 1])
                .spec(&spec),
        )?;
        Ok(SphericalHarmonics {
            degree,
            forward,
            backward,
            max_groups: ctx.info().max_workgroup_count[0],
        })
    }

    /// The degree it was built for.
    pub fn degree(&self) -> u32 {
        self.degree
    }

    /// Coefficients per direction: `degree * degree`.
    pub fn n_coefficients(&self) -> u32 {
        self.degree * self.degree
    }

    /// Workgroups for `n` directions, checked against the device's limit.
    fn groups(&self, pipeline: &Pipeline, n: u32) -> Result<u32> {
        let groups = pipeline.groups_for(n as u64);
        if groups > self.max_groups {
            let max = self.max_groups;
            let most = max as u64 * pipeline.local_size()[0] as u64;
            return Err(Error::Limit(format!(
                "{}: {n} directions need {groups} workgroups, the device allows {max} \
                 (at most {most} directions per call); split the batch",
                pipeline.name()
            )));
        }
        Ok(groups)
    }

    /// Records the forward pass over `n` directions.
    /// `dirs`: [n, 3] f32 unit vectors; `out`: [n, degree^2] f32 (overwritten).
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        dirs: &'a Buffer,
        out: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        dirs.require("sh_encode", "dirs", 12 * n as u64)?;
        out.require(
            "sh_encode",
            "out",
            4 * n as u64 * self.n_coefficients() as u64,
        )?;
        let groups = self.groups(&self.forward, n)?;
        rec.dispatch(
            &self.forward,
            &[Bind::Read(dirs), Bind::Write(out)],
            bytemuck::bytes_of(&ShPush { n }),
            [groups, 1, 1],
        )
    }

    /// Records the backward pass over `n` directions.
    /// `dirs`: [n, 3] f32; `d_out`: [n, degree^2] f32, the loss gradient with
    /// respect to the encoding; `d_dir`: [n, 3] f32 (overwritten) with
    /// `d_dir[i] = sum_k d_out[i, k] * d SH_k / d(x, y, z)`, the partial
    /// derivatives of the polynomials (x, y, z treated as independent).
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        dirs: &'a Buffer,
        d_out: &'a Buffer,
        d_dir: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        dirs.require("sh_encode", "dirs", 12 * n as u64)?;
        d_out.require(
            "sh_encode",
            "d_out",
            4 * n as u64 * self.n_coefficients() as u64,
        )?;
        d_dir.require("sh_encode", "d_dir", 12 * n as u64)?;
        let groups = self.groups(&self.backward, n)?;
        rec.dispatch(
            &self.backward,
            &[Bind::Read(dirs), Bind::Read(d_out), Bind::Write(d_dir)],
            bytemuck::bytes_of(&ShPush { n }),
            [groups, 1, 1],
        )
    }
}
