//! Host side of `glsl/deform_encode.comp` (forward) and
//! `glsl/deform_encode_backward.comp` / `glsl/deform_encode_backward_cas.comp`
//! (the warp codes' gradient), layout in `glsl/common/deform_encode.glsl`:
//! the input of Nerfies' deformation MLP, the windowed positional encoding
//! of each point with its image's warp code. Oracle, with the column
//! layout and the window: [`crate::oracle::deform_encode`].

use crate::error::{Error, Result};
pub use crate::kernels::appearance::CodeGradVariant;
use crate::kernels::ItemPipeline;
use crate::oracle::deform_encode::check_alpha;
pub use crate::oracle::deform_encode::DeformEncodeConfig;
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/deform_encode.comp`.
    pub struct DeformEncodePush {
        pub n: u32,
        pub rows: u32,
        pub alpha: f32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/common/deform_encode_backward.glsl`.
    pub struct DeformEncodeBackwardPush {
        pub n: u32,
        pub rows: u32,
    }
}

/// The encoding's forward and code-gradient pipelines for one shape.
pub struct DeformEncode {
    config: DeformEncodeConfig,
    variant: CodeGradVariant,
    forward: ItemPipeline,
    backward: ItemPipeline,
}

impl DeformEncode {
    /// The pipelines for `config`, with the device's [`CodeGradVariant`].
    pub fn new(ctx: &Context, config: &DeformEncodeConfig) -> Result<Self> {
        Self::with_variant(ctx, config, CodeGradVariant::for_device(ctx))
    }

    /// The pipelines with a chosen gradient variant;
    /// [`CodeGradVariant::FloatAtomic`] fails on a device without float
    /// atomics.
    pub fn with_variant(
        ctx: &Context,
        config: &DeformEncodeConfig,
        variant: CodeGradVariant,
    ) -> Result<Self> {
        config.validate().map_err(Error::Invalid)?;
        variant.check(ctx, "deform_encode")?;
        let spec = [
            (3, Spec::U32(config.n_freqs)),
            (4, Spec::U32(config.code_dims)),
        ];
        let forward = ItemPipeline::new::<DeformEncodePush>(
            ctx,
            ("deform_encode", shaders::DEFORM_ENCODE, 4),
            &spec,
        )?;
        let (name, spirv) = match variant {
            CodeGradVariant::FloatAtomic => {
                ("deform_encode_backward", shaders::DEFORM_ENCODE_BACKWARD)
            }
            CodeGradVariant::CompareSwap => (
                "deform_encode_backward_cas",
                shaders::DEFORM_ENCODE_BACKWARD_CAS,
            ),
        };
        let backward = ItemPipeline::new::<DeformEncodeBackwardPush>(ctx, (name, spirv, 3), &spec)?;
        Ok(DeformEncode {
            config: *config,
            variant,
            forward,
            backward,
        })
    }

    /// The configuration it was built for.
    pub fn config(&self) -> &DeformEncodeConfig {
        &self.config
    }

    /// The gradient variant in use.
    pub fn variant(&self) -> CodeGradVariant {
        self.variant
    }

    /// Rows of a code table held by `codes`, or an error when it holds none.
    fn code_rows(&self, kernel: &str, codes: &Buffer) -> Result<u32> {
        let row_bytes = 4 * self.config.code_dims as u64;
        codes.require(kernel, "codes", row_bytes)?;
        Ok((codes.size() / row_bytes).min(u32::MAX as u64) as u32)
    }

    /// Records the forward pass over `n` points: `positions` `[n, 3]` f32
    /// (box units), `image` `[n]` u32 (each point's row of `codes`; an index
    /// past the table reads its last row), `codes` `[rows, code_dims]` f32
    /// (rows: as many as the buffer holds), `alpha` the window (0 to
    /// `n_freqs`) -> `out` `[n, width]` f32 (overwritten). Zero points
    /// record nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        image: &'a Buffer,
        codes: &'a Buffer,
        alpha: f32,
        out: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        check_alpha(alpha).map_err(Error::Invalid)?;
        if n == 0 {
            return Ok(());
        }
        let k = "deform_encode";
        positions.require(k, "positions", 12 * n as u64)?;
        image.require(k, "image", 4 * n as u64)?;
        let rows = self.code_rows(k, codes)?;
        out.require(k, "out", 4 * n as u64 * self.config.width() as u64)?;
        self.forward.dispatch(
            rec,
            &[
                Bind::Read(positions),
                Bind::Read(image),
                Bind::Read(codes),
                Bind::Write(out),
            ],
            &DeformEncodePush { n, rows, alpha },
            (n, "points"),
        )
    }

    /// Records the codes' gradient over `n` points: the code columns of
    /// `d_out` (`[n, width]` f32) are added into `code_grads[image[i]]`
    /// (`[rows, code_dims]` f32, accumulated `+=`: zero-fill it first; an
    /// index past the table adds into its last row). Zero points record
    /// nothing.
    pub fn record_backward_codes<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        d_out: &'a Buffer,
        image: &'a Buffer,
        code_grads: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let k = self.backward.name();
        d_out.require(k, "d_out", 4 * n as u64 * self.config.width() as u64)?;
        image.require(k, "image", 4 * n as u64)?;
        let rows = self.code_rows(k, code_grads)?;
        self.backward.dispatch(
            rec,
            &[
                Bind::Read(d_out),
                Bind::Read(image),
                Bind::ReadWrite(code_grads),
            ],
            &DeformEncodeBackwardPush { n, rows },
            (n, "points"),
        )
    }
}
