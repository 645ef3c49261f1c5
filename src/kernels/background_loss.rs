//! Host side of `glsl/background_loss.comp` (shared math in
//! `glsl/common/geman_mcclure.glsl`): Nerfies' background regulariser,
//! static points stay put, with its gradient to their warps. Oracle, with
//! the scale Nerfies uses: [`crate::oracle::background_loss`].

use crate::error::{Error, Result};
use crate::kernels::{row_end, ItemPipeline};
use crate::oracle::background_loss::check_background_args;
pub use crate::oracle::background_loss::NERFIES_BACKGROUND_SCALE;
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/background_loss.comp`.
    pub struct BackgroundLossPush {
        pub first: u32,
        pub b: u32,
        pub c: f32,
        pub weight: f32,
    }
}

/// The background-loss pipeline.
pub struct BackgroundLoss {
    pipeline: ItemPipeline,
}

impl BackgroundLoss {
    /// Builds the pipeline, one invocation per point.
    pub fn new(ctx: &Context) -> Result<Self> {
        Ok(BackgroundLoss {
            pipeline: ItemPipeline::new::<BackgroundLossPush>(
                ctx,
                ("background_loss", shaders::BACKGROUND_LOSS, 4),
                &[],
            )?,
        })
    }

    /// Records the loss of the `b` points at rows `[first, first + b)` of
    /// `points` (`[rows, 3]` f32, the static points, box units) and `warped`
    /// (`[rows, 3]` f32, their warps): `loss` `[b]` f32 (overwritten,
    /// `weight c^2 rho(|x' - x|^2)`) and `d_warped` `[rows, 3]` f32
    /// (overwritten at those rows only). `c`: the Geman-McClure scale
    /// (Nerfies: [`NERFIES_BACKGROUND_SCALE`]). Zero points record nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        points: &'a Buffer,
        warped: &'a Buffer,
        first: u32,
        b: u32,
        c: f32,
        weight: f32,
        loss: &'a Buffer,
        d_warped: &'a Buffer,
    ) -> Result<()> {
        check_background_args(c, weight).map_err(Error::Invalid)?;
        if b == 0 {
            return Ok(());
        }
        let k = "background_loss";
        let rows = row_end(k, first, b as u64)?;
        points.require(k, "points", 12 * rows)?;
        warped.require(k, "warped", 12 * rows)?;
        d_warped.require(k, "d_warped", 12 * rows)?;
        loss.require(k, "loss", 4 * b as u64)?;
        let push = BackgroundLossPush {
            first,
            b,
            c,
            weight,
        };
        self.pipeline.dispatch(
            rec,
            &[
                Bind::Read(points),
                Bind::Read(warped),
                Bind::Write(loss),
                Bind::Write(d_warped),
            ],
            &push,
            (b, "points"),
        )
    }
}
