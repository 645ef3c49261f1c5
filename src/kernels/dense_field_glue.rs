//! Host side of `glsl/dense_field_glue.comp` (forward) and
//! `glsl/dense_field_glue_backward.comp`; oracle:
//! [`crate::oracle::dense_field_glue`] (the layout is documented there).

use crate::error::{Error, Result};
pub use crate::oracle::dense_field_glue::{DenseGlueConfig, SigmaActivation};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/dense_field_glue*.comp`.
    pub struct DenseGluePush {
        pub n: u32,
        pub n_feature: u32,
        pub n_dir: u32,
        pub activation: u32,
    }
}

/// The glue's two pipelines.
pub struct DenseFieldGlue {
    config: DenseGlueConfig,
    forward: Pipeline,
    backward: Pipeline,
    max_groups: [u32; 2],
}

impl DenseFieldGlue {
    /// Builds both pipelines.
    pub fn new(ctx: &Context, config: DenseGlueConfig) -> Result<Self> {
        let info = ctx.info();
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let make = |name: &str, spirv: &[u8]| {
            ctx.create_pipeline(
                &PipelineDesc::new(name, spirv, 4)
                    .push::<DenseGluePush>()
                    .local_size([wg, 1, 1]),
            )
        };
        Ok(DenseFieldGlue {
            config,
            forward: make("dense_field_glue", shaders::DENSE_FIELD_GLUE)?,
            backward: make(
                "dense_field_glue_backward",
                shaders::DENSE_FIELD_GLUE_BACKWARD,
            )?,
            max_groups: [info.max_workgroup_count[0], info.max_workgroup_count[1]],
        })
    }

    /// The configuration.
    pub fn config(&self) -> &DenseGlueConfig {
        &self.config
    }

    fn push(&self, n: u32) -> DenseGluePush {
        DenseGluePush {
            n,
            n_feature: self.config.n_feature,
            n_dir: self.config.n_dir,
            activation: self.config.activation.code(),
        }
    }

    fn groups(&self, p: &Pipeline, elements: u64) -> Result<[u32; 3]> {
        p.grid_for(elements, self.max_groups).ok_or_else(|| {
            Error::Limit(format!(
                "{}: {elements} elements need more workgroups than the device's maxComputeWorkGroupCount allows \
                 ({:?}); use smaller batches",
                p.name(),
                self.max_groups
            ))
        })
    }

    fn check(what: &str, b: &Buffer, floats: u64) -> Result<()> {
        if b.size() < 4 * floats {
            return Err(Error::Invalid(format!(
                "dense field glue {what}: buffer '{}' holds {} bytes, needs {}",
                b.name(),
                b.size(),
                4 * floats
            )));
        }
        Ok(())
    }

    /// `trunk [n, 1+F]`, `dir [n, D]` -> `sigma [n]`, `color_in [n, F+D]`.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        trunk: &'a Buffer,
        dir: &'a Buffer,
        sigma: &'a Buffer,
        color_in: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let (f, d, n64) = (
            self.config.n_feature as u64,
            self.config.n_dir as u64,
            n as u64,
        );
        Self::check("trunk", trunk, n64 * (1 + f))?;
        Self::check("dir", dir, n64 * d)?;
        Self::check("sigma", sigma, n64)?;
        Self::check("color_in", color_in, n64 * (f + d))?;
        if n == 0 {
            return Ok(());
        }
        rec.dispatch(
            &self.forward,
            &[
                Bind::Read(trunk),
                Bind::Read(dir),
                Bind::Write(sigma),
                Bind::Write(color_in),
            ],
            bytemuck::bytes_of(&self.push(n)),
            self.groups(&self.forward, n64 * (f + d))?,
        )
    }

    /// `trunk`, `d_sigma [n]`, `d_color_in [n, F+D]` -> `d_trunk [n, 1+F]`.
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        trunk: &'a Buffer,
        d_sigma: &'a Buffer,
        d_color_in: &'a Buffer,
        d_trunk: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let (f, d, n64) = (
            self.config.n_feature as u64,
            self.config.n_dir as u64,
            n as u64,
        );
        Self::check("trunk", trunk, n64 * (1 + f))?;
        Self::check("d_sigma", d_sigma, n64)?;
        Self::check("d_color_in", d_color_in, n64 * (f + d))?;
        Self::check("d_trunk", d_trunk, n64 * (1 + f))?;
        if n == 0 {
            return Ok(());
        }
        rec.dispatch(
            &self.backward,
            &[
                Bind::Read(trunk),
                Bind::Read(d_sigma),
                Bind::Read(d_color_in),
                Bind::Write(d_trunk),
            ],
            bytemuck::bytes_of(&self.push(n)),
            self.groups(&self.backward, n64 * (1 + f))?,
        )
    }
}
