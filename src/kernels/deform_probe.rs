//! Host side of `glsl/deform_probe.comp`: the regularisers' batch of points
//! for the deformation field, `m` elastic probes (four points each) drawn
//! from the training samples and `b` background points drawn from a pool of
//! static points, each with its image (row of the warp-code table). The
//! trainer warps the batch, then [`crate::kernels::elastic_loss`] reads
//! rows `[0, 4 m)` and [`crate::kernels::background_loss`] rows `[4 m, 4 m
//! + b)`. Oracle, with the draws: [`crate::oracle::deform_probe`].

use crate::error::{Error, Result};
use crate::kernels::{row_end, ItemPipeline};
pub use crate::oracle::deform_probe::{ProbeBatch, MAX_PROBES};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/deform_probe.comp`.
    pub struct DeformProbePush {
        pub n: u32,
        pub m: u32,
        pub h: f32,
        pub p: u32,
        pub b: u32,
        pub n_images: u32,
        pub seed: u32,
    }
}

/// The probe-batch pipeline.
pub struct DeformProbe {
    pipeline: ItemPipeline,
}

impl DeformProbe {
    /// Builds the pipeline, one invocation per output row.
    pub fn new(ctx: &Context) -> Result<Self> {
        Ok(DeformProbe {
            pipeline: ItemPipeline::new::<DeformProbePush>(
                ctx,
                ("deform_probe", shaders::DEFORM_PROBE, 5),
                &[],
            )?,
        })
    }

    /// Records the batch: from the `n` training samples (`sample_positions`
    /// `[n, 3]` f32, box units; `sample_image` `[n]` u32) `m` probes with
    /// step `h` (box units), and from the `p` static points of `pool`
    /// (`[p, 3]` f32, box units) `b` background points with images drawn
    /// from `0..n_images`; `seed` picks the draws (the step number, say).
    /// Writes `points` `[4 m + b, 3]` f32 and `image` `[4 m + b]` u32
    /// (overwritten). Nothing is recorded when `4 m + b` is 0.
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        sample_positions: &'a Buffer,
        sample_image: &'a Buffer,
        n: u32,
        m: u32,
        h: f32,
        pool: &'a Buffer,
        p: u32,
        b: u32,
        n_images: u32,
        seed: u32,
        points: &'a Buffer,
        image: &'a Buffer,
    ) -> Result<()> {
        let batch = ProbeBatch {
            n,
            m,
            h,
            pool: p,
            b,
            n_images,
            seed,
        };
        batch.validate().map_err(Error::Invalid)?;
        let k = "deform_probe";
        let rows = row_end(k, 0, batch.rows())?;
        if rows == 0 {
            return Ok(());
        }
        if m > 0 {
            sample_positions.require(k, "sample_positions", 12 * n as u64)?;
            sample_image.require(k, "sample_image", 4 * n as u64)?;
        }
        if b > 0 {
            pool.require(k, "pool", 12 * p as u64)?;
        }
        points.require(k, "points", 12 * rows)?;
        image.require(k, "image", 4 * rows)?;
        let push = DeformProbePush {
            n,
            m,
            h,
            p,
            b,
            n_images,
            seed,
        };
        self.pipeline.dispatch(
            rec,
            &[
                Bind::Read(sample_positions),
                Bind::Read(sample_image),
                Bind::Read(pool),
                Bind::Write(points),
                Bind::Write(image),
            ],
            &push,
            (rows as u32, "rows"),
        )
    }
}
