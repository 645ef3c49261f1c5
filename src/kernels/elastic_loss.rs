//! Host side of `glsl/elastic_loss.comp` (shared math in
//! `glsl/common/sym3_eigen.glsl`, `glsl/common/geman_mcclure.glsl`):
//! Nerfies' elastic regulariser on finite-difference Jacobians of the warp,
//! per probe of four warped points, with its gradient to those points.
//! Oracle, with the residual, its gradient, the floor and the Jacobi
//! sweeps: [`crate::oracle::elastic_loss`].

use crate::error::{Error, Result};
use crate::kernels::{row_end, ItemPipeline};
use crate::oracle::elastic_loss::check_elastic_args;
pub use crate::oracle::elastic_loss::{ELASTIC_LAMBDA_FLOOR, NERFIES_ELASTIC_SCALE};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/elastic_loss.comp`.
    pub struct ElasticLossPush {
        pub first: u32,
        pub m: u32,
        pub h: f32,
        pub c: f32,
        pub weight: f32,
    }
}

/// The elastic-loss pipeline.
pub struct ElasticLoss {
    pipeline: ItemPipeline,
}

impl ElasticLoss {
    /// Builds the pipeline, one invocation per probe.
    pub fn new(ctx: &Context) -> Result<Self> {
        Ok(ElasticLoss {
            pipeline: ItemPipeline::new::<ElasticLossPush>(
                ctx,
                ("elastic_loss", shaders::ELASTIC_LOSS, 3),
                &[],
            )?,
        })
    }

    /// Records the loss of `m` probes at rows `[first, first + 4 m)` of
    /// `warped` (`[rows, 3]` f32; probe `j`'s rows `first + 4 j ..` hold the
    /// warps of `x, x + h e_x, x + h e_y, x + h e_z`, `h` in box units), with
    /// Geman-McClure scale `c` (Nerfies: [`NERFIES_ELASTIC_SCALE`]) and
    /// `weight` (multiplying `c^2 rho`): `loss` `[m]` f32 (the
    /// per-probe loss, overwritten) and `d_warped` `[rows, 3]` f32 (the
    /// loss's gradient with respect to each warped point, overwritten at
    /// those rows only). Zero probes record nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        warped: &'a Buffer,
        first: u32,
        m: u32,
        h: f32,
        c: f32,
        weight: f32,
        loss: &'a Buffer,
        d_warped: &'a Buffer,
    ) -> Result<()> {
        check_elastic_args(h, c, weight).map_err(Error::Invalid)?;
        if m == 0 {
            return Ok(());
        }
        let k = "elastic_loss";
        let rows = row_end(k, first, 4 * m as u64)?;
        warped.require(k, "warped", 12 * rows)?;
        d_warped.require(k, "d_warped", 12 * rows)?;
        loss.require(k, "loss", 4 * m as u64)?;
        let push = ElasticLossPush {
            first,
            m,
            h,
            c,
            weight,
        };
        self.pipeline.dispatch(
            rec,
            &[Bind::Read(warped), Bind::Write(loss), Bind::Write(d_warped)],
            &push,
            (m, "probes"),
        )
    }
}
