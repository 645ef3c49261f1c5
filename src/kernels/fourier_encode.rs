//! Host side of `glsl/fourier_encode.comp` (forward) and
//! `glsl/fourier_encode_backward.comp` (gradient with respect to the
//! positions): Fourier-feature encodings, NeRF's positional encoding and
//! Gaussian random Fourier features among them. Oracle:
//! [`crate::oracle::fourier_encode`] (the layout is documented there).

use crate::error::{Error, Result};
pub use crate::oracle::fourier_encode::FourierConfig;
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/fourier_encode*.comp` and `glsl/ipe_encode*.comp`.
    pub struct FourierPush {
        pub n: u32,
    }
}

/// The device side of a Fourier-family encoding: the frequency matrix and a
/// forward and a backward pipeline with `fourier.glsl`'s constants (`D`, `M`,
/// `IDENTITY`) specialised in. [`FourierEncoding`] and
/// [`crate::kernels::ipe_encode::IpeEncoding`] (whose kernels read the same
/// matrix and constants) are built on it.
pub(crate) struct FourierKernels {
    pub(crate) matrix: Buffer,
    pub(crate) forward: Pipeline,
    pub(crate) backward: Pipeline,
    /// `maxComputeWorkGroupCount[0]` of the device.
    max_groups: u32,
}

/// A kernel's name, SPIR-V and binding count.
pub(crate) type KernelSource = (&'static str, &'static [u8], u32);

impl FourierKernels {
    /// Uploads `config`'s matrix (already validated) and builds `forward` and
    /// `backward` for it, one invocation per point.
    pub(crate) fn new(
        ctx: &Context,
        config: &FourierConfig,
        forward: KernelSource,
        backward: KernelSource,
    ) -> Result<Self> {
        let info = ctx.info();
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let spec = [
            (3, Spec::U32(config.n_dims)),
            (4, Spec::U32(config.n_features() as u32)),
            (5, Spec::Bool(config.include_identity)),
        ];
        let pipeline = |(name, spirv, bindings): KernelSource| {
            ctx.create_pipeline(
                &PipelineDesc::new(name, spirv, bindings)
                    .push::<FourierPush>()
                    .local_size([wg, 1, 1])
                    .spec(&spec),
            )
        };
        Ok(FourierKernels {
            forward: pipeline(forward)?,
            backward: pipeline(backward)?,
            matrix: ctx.buffer_from(&format!("{} matrix", forward.0), &config.matrix)?,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// Workgroups for `n` points of `pipeline`, within the device's limit.
    pub(crate) fn groups(&self, pipeline: &Pipeline, n: u32) -> Result<u32> {
        pipeline.groups_within(n as u64, "points", self.max_groups)
    }
}

/// A Fourier-feature encoding on the device: its frequency matrix and the
/// two pipelines (dimensions, features and the identity specialised in).
pub struct FourierEncoding {
    config: FourierConfig,
    kernels: FourierKernels,
}

impl FourierEncoding {
    /// Uploads `config`'s matrix and builds the pipelines.
    pub fn new(ctx: &Context, config: &FourierConfig) -> Result<Self> {
        config.validate().map_err(Error::Invalid)?;
        let kernels = FourierKernels::new(
            ctx,
            config,
            ("fourier_encode", shaders::FOURIER_ENCODE, 3),
            (
                "fourier_encode_backward",
                shaders::FOURIER_ENCODE_BACKWARD,
                4,
            ),
        )?;
        Ok(FourierEncoding {
            config: config.clone(),
            kernels,
        })
    }

    /// The configuration it was built from.
    pub fn config(&self) -> &FourierConfig {
        &self.config
    }

    /// Records the forward pass: `positions` `[n, d]` f32 -> `out`
    /// `[n, n_output_dims]` f32 (overwritten).
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        out: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let c = &self.config;
        let k = "fourier_encode";
        positions.require(k, "positions", 4 * n as u64 * c.n_dims as u64)?;
        out.require(k, "out", 4 * n as u64 * c.n_output_dims() as u64)?;
        let kk = &self.kernels;
        let groups = kk.groups(&kk.forward, n)?;
        rec.dispatch(
            &kk.forward,
            &[
                Bind::Read(positions),
                Bind::Read(&kk.matrix),
                Bind::Write(out),
            ],
            bytemuck::bytes_of(&FourierPush { n }),
            [groups, 1, 1],
        )
    }

    /// Records the backward pass: `d_out` `[n, n_output_dims]` -> `d_positions`
    /// `[n, d]` (overwritten).
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        d_out: &'a Buffer,
        d_positions: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let c = &self.config;
        let k = "fourier_encode_backward";
        positions.require(k, "positions", 4 * n as u64 * c.n_dims as u64)?;
        d_out.require(k, "d_out", 4 * n as u64 * c.n_output_dims() as u64)?;
        d_positions.require(k, "d_positions", 4 * n as u64 * c.n_dims as u64)?;
        let kk = &self.kernels;
        let groups = kk.groups(&kk.backward, n)?;
        rec.dispatch(
            &kk.backward,
            &[
                Bind::Read(positions),
                Bind::Read(&kk.matrix),
                Bind::Read(d_out),
                Bind::Write(d_positions),
            ],
            bytemuck::bytes_of(&FourierPush { n }),
            [groups, 1, 1],
        )
    }
}
