//! Host side of `glsl/pose_refine.comp` (the training rays corrected by
//! their cameras' learned poses) and `glsl/pose_refine_backward.comp` (the
//! poses' gradient from the samples' position gradient, in two passes
//! without atomics). Shared math in `glsl/common/pose_refine.glsl`; oracle,
//! with the formulas: [`crate::oracle::pose_refine`].

use crate::error::Result;
use crate::kernels::ItemPipeline;
pub use crate::oracle::pose_refine::POSE_PARAMS;
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Recorder};

push_constants! {
    /// Mirrors `Push` in `glsl/pose_refine.comp`.
    pub struct PoseRefinePush {
        pub n_rays: u32,
        pub n_cameras: u32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/pose_refine_backward.comp`.
    pub struct PoseRefineBackwardPush {
        pub n_rays: u32,
        pub n_cameras: u32,
        pub n_samples: u32,
        pub pass: u32,
        pub inv_x: f32,
        pub inv_y: f32,
        pub inv_z: f32,
    }
}

/// The rays a correction reads and writes.
#[derive(Debug, Clone, Copy)]
pub struct PoseRays<'a> {
    /// `[R, 2]` u32: image index, pixel (the ray batch's).
    pub pixel: &'a Buffer,
    /// `[R, 3]` f32: the uncorrected origins.
    pub origin: &'a Buffer,
    /// `[R, 3]` f32: the uncorrected unit directions.
    pub direction: &'a Buffer,
}

/// The samples the backward reads.
#[derive(Debug, Clone, Copy)]
pub struct PoseSampleBuffers<'a> {
    /// `[R]` uvec2 (offset, count): the marcher's ranges.
    pub rays: &'a Buffer,
    /// `[S]` f32: distance along the ray (world units).
    pub t: &'a Buffer,
    /// `[S, 3]` f32: the hash grid's position gradient (march domain's `[0, 1]^3`).
    pub d_positions: &'a Buffer,
    /// Samples that may be read.
    pub n_samples: u32,
    /// `1 /` the march domain's size per axis.
    pub inv_size: [f32; 3],
}

/// The forward and backward pipelines.
pub struct PoseRefine {
    forward: ItemPipeline,
    backward: ItemPipeline,
}

impl PoseRefine {
    /// Builds both pipelines, one invocation per ray (per camera in the
    /// backward's second pass).
    pub fn new(ctx: &Context) -> Result<Self> {
        Ok(PoseRefine {
            forward: ItemPipeline::new::<PoseRefinePush>(
                ctx,
                ("pose_refine", shaders::POSE_REFINE, 6),
                &[],
            )?,
            backward: ItemPipeline::new::<PoseRefineBackwardPush>(
                ctx,
                ("pose_refine_backward", shaders::POSE_REFINE_BACKWARD, 8),
                &[],
            )?,
        })
    }

    /// Records the forward: `poses` `[C, 6]` f32 and `rays` -> `origin_out`,
    /// `direction_out` `[n_rays, 3]` f32 (overwritten). Zero rays record
    /// nothing.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        poses: &'a Buffer,
        rays: &PoseRays<'a>,
        (origin_out, direction_out): (&'a Buffer, &'a Buffer),
        n_rays: u32,
    ) -> Result<()> {
        if n_rays == 0 {
            return Ok(());
        }
        let k = "pose_refine";
        let r = n_rays as u64;
        rays.pixel.require(k, "pixel", 8 * r)?;
        rays.origin.require(k, "origin", 12 * r)?;
        rays.direction.require(k, "direction", 12 * r)?;
        origin_out.require(k, "origin_out", 12 * r)?;
        direction_out.require(k, "direction_out", 12 * r)?;
        let n_cameras = (poses.size() / (4 * POSE_PARAMS as u64)) as u32;
        self.forward.dispatch(
            rec,
            &[
                Bind::Read(poses),
                Bind::Read(rays.pixel),
                Bind::Read(rays.origin),
                Bind::Read(rays.direction),
                Bind::Write(origin_out),
                Bind::Write(direction_out),
            ],
            &PoseRefinePush { n_rays, n_cameras },
            (n_rays, "rays"),
        )
    }

    /// Records the backward: `d_poses` `[C, 6]` f32 (overwritten, `C` the
    /// cameras `poses` holds) from `samples`; `ray_grads` is `[n_rays, 6]`
    /// f32 scratch. Zero rays write zeros.
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        poses: &'a Buffer,
        rays: &PoseRays<'a>,
        samples: &PoseSampleBuffers<'a>,
        ray_grads: &'a Buffer,
        d_poses: &'a Buffer,
        n_rays: u32,
    ) -> Result<()> {
        let k = "pose_refine_backward";
        let r = n_rays.max(1) as u64;
        let s = samples.n_samples.max(1) as u64;
        rays.pixel.require(k, "pixel", 8 * r)?;
        rays.direction.require(k, "direction", 12 * r)?;
        samples.rays.require(k, "rays", 8 * r)?;
        samples.t.require(k, "t", 4 * s)?;
        samples.d_positions.require(k, "d_positions", 12 * s)?;
        ray_grads.require(k, "ray_grads", 4 * POSE_PARAMS as u64 * r)?;
        d_poses.require(k, "d_poses", poses.size())?;
        let n_cameras = (poses.size() / (4 * POSE_PARAMS as u64)) as u32;
        let [inv_x, inv_y, inv_z] = samples.inv_size;
        let push = |pass| PoseRefineBackwardPush {
            n_rays,
            n_cameras,
            n_samples: samples.n_samples,
            pass,
            inv_x,
            inv_y,
            inv_z,
        };
        let binds = |ray_grads: Bind<'a>| {
            [
                Bind::Read(poses),
                Bind::Read(rays.pixel),
                Bind::Read(rays.direction),
                Bind::Read(samples.rays),
                Bind::Read(samples.t),
                Bind::Read(samples.d_positions),
                ray_grads,
                Bind::Write(d_poses),
            ]
        };
        if n_rays > 0 {
            self.backward.dispatch(
                rec,
                &binds(Bind::Write(ray_grads)),
                &push(0),
                (n_rays, "rays"),
            )?;
        }
        self.backward.dispatch(
            rec,
            &binds(Bind::Read(ray_grads)),
            &push(1),
            (n_cameras, "cameras"),
        )
    }
}
