//! Host side of `glsl/se3_warp.comp` (forward) and
//! `glsl/se3_warp_backward.comp` (gradient with respect to the deformation
//! MLP's output), shared math in `glsl/common/se3.glsl`: Nerfies' SE(3)
//! deformation field applied to points in box units, or its translation
//! ablation. Oracle, with the formulas and the small-angle series:
//! [`crate::oracle::se3_warp`].

use crate::error::{Error, Result};
use crate::kernels::ItemPipeline;
pub use crate::oracle::se3_warp::WarpMode;
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/se3_warp*.comp`.
    pub struct Se3WarpPush {
        pub n: u32,
        pub stride: u32,
    }
}

/// The warp's forward and backward pipelines for one [`WarpMode`].
pub struct Se3Warp {
    mode: WarpMode,
    forward: ItemPipeline,
    backward: ItemPipeline,
}

impl Se3Warp {
    /// Builds both pipelines for `mode`, one invocation per point.
    pub fn new(ctx: &Context, mode: WarpMode) -> Result<Self> {
        let spec = [(3, Spec::Bool(mode == WarpMode::Se3))];
        Ok(Se3Warp {
            mode,
            forward: ItemPipeline::new::<Se3WarpPush>(
                ctx,
                ("se3_warp", shaders::SE3_WARP, 3),
                &spec,
            )?,
            backward: ItemPipeline::new::<Se3WarpPush>(
                ctx,
                ("se3_warp_backward", shaders::SE3_WARP_BACKWARD, 4),
                &spec,
            )?,
        })
    }

    /// The field it applies.
    pub fn mode(&self) -> WarpMode {
        self.mode
    }

    /// Checks the arguments both passes share.
    fn check(
        &self,
        kernel: &str,
        positions: &Buffer,
        params: &Buffer,
        stride: u32,
        n: u32,
    ) -> Result<()> {
        self.mode.check_stride(stride).map_err(Error::Invalid)?;
        positions.require(kernel, "positions", 12 * n as u64)?;
        params.require(kernel, "params", 4 * n as u64 * stride as u64)
    }

    /// Records the forward pass: `positions` `[n, 3]` f32 (box units) and
    /// `params` `[n, stride]` f32 (the deformation MLP's output rows,
    /// `stride` >= [`WarpMode::n_params`]) -> `warped` `[n, 3]` f32
    /// (overwritten). Zero points record nothing.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        params: &'a Buffer,
        stride: u32,
        warped: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        self.check("se3_warp", positions, params, stride, n)?;
        warped.require("se3_warp", "warped", 12 * n as u64)?;
        self.forward.dispatch(
            rec,
            &[
                Bind::Read(positions),
                Bind::Read(params),
                Bind::Write(warped),
            ],
            &Se3WarpPush { n, stride },
            (n, "points"),
        )
    }

    /// Records the backward pass: `d_warped` `[n, 3]` f32 -> `d_params`
    /// `[n, stride]` f32 (overwritten, every column: zero past
    /// [`WarpMode::n_params`]). `positions` and `params` as in
    /// [`Self::record_forward`]. Zero points record nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        params: &'a Buffer,
        stride: u32,
        d_warped: &'a Buffer,
        d_params: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let k = "se3_warp_backward";
        self.check(k, positions, params, stride, n)?;
        d_warped.require(k, "d_warped", 12 * n as u64)?;
        d_params.require(k, "d_params", 4 * n as u64 * stride as u64)?;
        self.backward.dispatch(
            rec,
            &[
                Bind::Read(positions),
                Bind::Read(params),
                Bind::Read(d_warped),
                Bind::Write(d_params),
            ],
            &Se3WarpPush { n, stride },
            (n, "points"),
        )
    }
}
