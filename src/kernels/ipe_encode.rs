//! Host side of `glsl/ipe_encode.comp` (forward) and
//! `glsl/ipe_encode_backward.comp` (gradients with respect to the mean and
//! the variance): Mip-NeRF's integrated positional encoding of Gaussians
//! (Barron et al. 2021, eq. 13-14), a [`FourierConfig`] read with a diagonal
//! variance, in `fourier_encode`'s output layout without the identity.
//! Oracle (formulas, layout): [`crate::oracle::ipe_encode`].

use crate::error::{Error, Result};
use crate::kernels::fourier_encode::{FourierKernels, FourierPush};
pub use crate::oracle::fourier_encode::FourierConfig;
use crate::oracle::ipe_encode::validate;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Recorder};

/// Gaussians with diagonal covariances: what the encoding reads (and its
/// backward writes the gradients of), and what
/// [`crate::kernels::conical_frustum`] writes. `n` of them, `d = n_dims`
/// (3 for positions).
#[derive(Debug, Clone, Copy)]
pub struct GaussianBuffers<'a> {
    /// mean: `[n, d]` f32.
    pub mean: &'a Buffer,
    /// var: `[n, d]` f32, the covariance's diagonal (finite, >= 0).
    pub var: &'a Buffer,
}

/// An integrated positional encoding on the device: its frequency matrix
/// and the two pipelines (dimensions and rows specialised in).
pub struct IpeEncoding {
    config: FourierConfig,
    kernels: FourierKernels,
}

impl IpeEncoding {
    /// Uploads `config`'s matrix and builds the pipelines. `config` must have
    /// no identity ([`crate::oracle::ipe_encode::validate`]).
    pub fn new(ctx: &Context, config: &FourierConfig) -> Result<Self> {
        validate(config).map_err(Error::Invalid)?;
        let kernels = FourierKernels::new(
            ctx,
            config,
            ("ipe_encode", shaders::IPE_ENCODE, 4),
            ("ipe_encode_backward", shaders::IPE_ENCODE_BACKWARD, 6),
        )?;
        Ok(IpeEncoding {
            config: config.clone(),
            kernels,
        })
    }

    /// The configuration it was built from.
    pub fn config(&self) -> &FourierConfig {
        &self.config
    }

    fn check(&self, k: &str, g: &GaussianBuffers<'_>, n: u32) -> Result<()> {
        let bytes = 4 * n as u64 * self.config.n_dims as u64;
        g.mean.require(k, "mean", bytes)?;
        g.var.require(k, "var", bytes)
    }

    /// Records the forward pass: the Gaussians `g` (`[n, d]` each) -> `out`
    /// `[n, 2 m]` f32 (overwritten).
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        g: &GaussianBuffers<'a>,
        out: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let k = "ipe_encode";
        self.check(k, g, n)?;
        out.require(k, "out", 4 * n as u64 * self.config.n_output_dims() as u64)?;
        let kk = &self.kernels;
        let groups = kk.groups(&kk.forward, n)?;
        rec.dispatch(
            &kk.forward,
            &[
                Bind::Read(g.mean),
                Bind::Read(g.var),
                Bind::Read(&kk.matrix),
                Bind::Write(out),
            ],
            bytemuck::bytes_of(&FourierPush { n }),
            [groups, 1, 1],
        )
    }

    /// Records the backward pass: `d_out` `[n, 2 m]` -> `d_g.mean`,
    /// `d_g.var` `[n, d]` f32 (overwritten).
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        g: &GaussianBuffers<'a>,
        d_out: &'a Buffer,
        d_g: &GaussianBuffers<'a>,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let k = "ipe_encode_backward";
        self.check(k, g, n)?;
        self.check(k, d_g, n)?;
        d_out.require(
            k,
            "d_out",
            4 * n as u64 * self.config.n_output_dims() as u64,
        )?;
        let kk = &self.kernels;
        let groups = kk.groups(&kk.backward, n)?;
        rec.dispatch(
            &kk.backward,
            &[
                Bind::Read(g.mean),
                Bind::Read(g.var),
                Bind::Read(&kk.matrix),
                Bind::Read(d_out),
                Bind::Write(d_g.mean),
                Bind::Write(d_g.var),
            ],
            bytemuck::bytes_of(&FourierPush { n }),
            [groups, 1, 1],
        )
    }
}
