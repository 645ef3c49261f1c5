//! Host side of `glsl/ray_batch.comp` (training rays drawn across all
//! training images) and `glsl/ray_batch_render.comp` (the rays of every pixel
//! of one camera); oracle: [`crate::oracle::ray_batch`], which also documents
//! the hash, the jitter and the background.
//!
//! Training images live on the device as 8-bit RGBA packed one u32 per pixel,
//! each image's rows one after the other; images may differ in size (COLMAP's
//! undistorted images do). A storage buffer may not exceed the device's
//! `maxStorageBufferRange` (128 MiB on lavapipe: 52 images of 800 x 800), so
//! [`TrainImages`] packs whole images, in order, into up to
//! [`MAX_IMAGE_CHUNKS`] buffers, starting a new one when the next image would
//! not fit; each camera's `CameraParams::image` says which buffer and word its
//! image starts at. What does not fit is an [`Error::Limit`].

use crate::data::{Camera, Dataset, Frame, Ndc};
use crate::error::{Error, Result};
pub use crate::oracle::ray_batch::{
    pack_rgba8, Background, CameraParams, RayBatchOptions, RayBatchOutput,
};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

/// Most image buffers a batch reads (bindings 1..=4 of `ray_batch.comp`).
pub const MAX_IMAGE_CHUNKS: usize = 4;

push_constants! {
    /// Mirrors `Push` in `glsl/ray_batch.comp`.
    pub struct RayBatchPush {
        pub n_rays: u32,
        pub seed: u32,
        pub step: u32,
        pub n_images: u32,
        /// Bit 0: jitter; bit 1: random background.
        pub flags: u32,
        pub bg_r: f32,
        pub bg_g: f32,
        pub bg_b: f32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/ray_batch_render.comp`.
    pub struct RenderRaysPush {
        pub camera: u32,
        pub width: u32,
        pub first_pixel: u32,
        pub n_rays: u32,
    }
}

/// Cameras on the device: a [`CameraParams`] array, with their image sizes.
pub struct CameraTable {
    buffer: Buffer,
    params: Vec<CameraParams>,
    sizes: Vec<(u32, u32)>,
}

impl CameraTable {
    /// Uploads `cameras` (at least one), with world-space rays.
    pub fn new(ctx: &Context, cameras: &[Camera]) -> Result<Self> {
        Self::with_ndc(ctx, cameras, None)
    }

    /// Uploads `cameras` (at least one), their rays in normalised device
    /// coordinates when `ndc` is given (forward-facing scenes).
    pub fn with_ndc(ctx: &Context, cameras: &[Camera], ndc: Option<Ndc>) -> Result<Self> {
        Self::from_params(
            ctx,
            cameras
                .iter()
                .map(|c| CameraParams::from_camera(c).with_ndc(ndc))
                .collect(),
        )
    }

    /// Uploads cameras as the kernels read them (at least one).
    pub fn from_params(ctx: &Context, params: Vec<CameraParams>) -> Result<Self> {
        if params.is_empty() {
            return Err(Error::Invalid("ray_batch: no cameras".into()));
        }
        let sizes = params.iter().map(|p| (p.image[0], p.image[1])).collect();
        let buffer = ctx.buffer_from("ray_batch cameras", &params)?;
        Ok(CameraTable {
            buffer,
            params,
            sizes,
        })
    }

    /// The device array.
    pub fn buffer(&self) -> &Buffer {
        &self.buffer
    }

    /// The host copy of what was uploaded.
    pub fn params(&self) -> &[CameraParams] {
        &self.params
    }

    /// Number of cameras.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// Always false (a table holds at least one camera).
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// Width and height of camera `i`'s image.
    pub fn size(&self, i: usize) -> (u32, u32) {
        self.sizes[i]
    }
}

/// The training images (packed RGBA8, in chunks of whole images) and their
/// cameras, on the device.
pub struct TrainImages {
    chunks: Vec<Buffer>,
    cameras: CameraTable,
    width: u32,
    height: u32,
    has_alpha: bool,
}

impl TrainImages {
    /// Uploads a dataset's frames (load it with `Split::Train` for training),
    /// with buffers up to the device's `maxStorageBufferRange`, rays in NDC
    /// where the dataset is forward-facing.
    pub fn from_dataset(ctx: &Context, dataset: &Dataset) -> Result<Self> {
        Self::from_frames(ctx, &dataset.frames, dataset.ndc)
    }

    /// Uploads `frames`, their rays in NDC when `ndc` is given.
    pub fn from_frames(ctx: &Context, frames: &[Frame], ndc: Option<Ndc>) -> Result<Self> {
        Self::build(ctx, frames, u64::MAX, ndc)
    }

    /// Uploads every frame (for a training dataset: `&dataset.frames`), with
    /// buffers up to the device's `maxStorageBufferRange`.
    pub fn new(ctx: &Context, frames: &[Frame]) -> Result<Self> {
        Self::build(ctx, frames, u64::MAX, None)
    }

    /// As [`TrainImages::new`], with image buffers of at most
    /// `min(max_buffer_bytes, maxStorageBufferRange)` bytes (a smaller value
    /// forces chunking, for tests).
    pub fn with_buffer_limit(
        ctx: &Context,
        frames: &[Frame],
        max_buffer_bytes: u64,
    ) -> Result<Self> {
        Self::build(ctx, frames, max_buffer_bytes, None)
    }

    fn build(
        ctx: &Context,
        frames: &[Frame],
        max_buffer_bytes: u64,
        ndc: Option<Ndc>,
    ) -> Result<Self> {
        if frames.is_empty() {
            return Err(Error::Invalid("ray_batch: no training frames".into()));
        }
        if frames.len() > u32::MAX as usize {
            return Err(Error::Limit(format!(
                "ray_batch: {} images exceed the kernel's 32-bit indices",
                frames.len()
            )));
        }
        for (i, f) in frames.iter().enumerate() {
            let k = &f.camera.intrinsics;
            let (w, h) = (f.image.width, f.image.height);
            if w == 0 || h == 0 || (k.width, k.height) != (w, h) {
                return Err(Error::Invalid(format!(
                    "ray_batch: frame {i} ({}) has a {w}x{h} image and a {}x{} camera; \
                     each training image must match its camera",
                    f.file.display(),
                    k.width,
                    k.height
                )));
            }
            if w as u64 * h as u64 > u32::MAX as u64 {
                return Err(Error::Limit(format!(
                    "ray_batch: frame {i} ({}) is {w}x{h}, more pixels than the kernel's \
                     32-bit indices; downscale the images",
                    f.file.display()
                )));
            }
        }
        let device_range = ctx.info().max_storage_buffer_range;
        let limit = device_range.min(max_buffer_bytes);
        let limited = || {
            if limit < device_range {
                format!(", limited to {limit}")
            } else {
                String::new()
            }
        };
        // Whole images in order, a new chunk when the next would not fit.
        let mut params = Vec::with_capacity(frames.len());
        let mut groups: Vec<Vec<&Frame>> = vec![Vec::new()];
        let mut used = 0u64;
        for f in frames {
            let bytes = 4 * f.image.width as u64 * f.image.height as u64;
            if bytes > limit {
                return Err(Error::Limit(format!(
                    "ray_batch: one {}x{} RGBA8 image takes {bytes} bytes, more than a storage \
                     buffer may span (maxStorageBufferRange {device_range} bytes{}); downscale \
                     the images (--downscale)",
                    f.image.width,
                    f.image.height,
                    limited()
                )));
            }
            if used + bytes > limit {
                groups.push(Vec::new());
                used = 0;
            }
            let chunk = groups.len() as u32 - 1;
            let mut p = CameraParams::from_camera(&f.camera).with_ndc(ndc);
            p.image[2] = chunk;
            p.image[3] = (used / 4) as u32;
            params.push(p);
            groups.last_mut().expect("one group at least").push(f);
            used += bytes;
        }
        if groups.len() > MAX_IMAGE_CHUNKS {
            let total: u64 = frames
                .iter()
                .map(|f| 4 * f.image.width as u64 * f.image.height as u64)
                .sum();
            return Err(Error::Limit(format!(
                "ray_batch: {} RGBA8 images ({} MiB) need {} buffers of at most \
                 maxStorageBufferRange {device_range} bytes{} each, the kernel reads at most \
                 {MAX_IMAGE_CHUNKS}; downscale the images (--downscale) or train on fewer",
                frames.len(),
                total >> 20,
                groups.len(),
                limited()
            )));
        }
        let mut chunks = Vec::with_capacity(groups.len());
        for (c, group) in groups.iter().enumerate() {
            let mut packed = Vec::new();
            for f in group {
                packed.extend(pack_rgba8(&f.image));
            }
            chunks.push(ctx.buffer_from(&format!("ray_batch images {c}"), &packed)?);
        }
        Ok(TrainImages {
            chunks,
            cameras: CameraTable::from_params(ctx, params)?,
            width: frames.iter().map(|f| f.image.width).max().unwrap_or(0),
            height: frames.iter().map(|f| f.image.height).max().unwrap_or(0),
            has_alpha: frames.iter().any(|f| f.image.has_alpha()),
        })
    }

    /// Number of images.
    pub fn n_images(&self) -> u32 {
        self.cameras.len() as u32
    }

    /// The widest image's width.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// The tallest image's height.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Whether any image has an alpha channel.
    pub fn has_alpha(&self) -> bool {
        self.has_alpha
    }

    /// The image buffers, in order.
    pub fn chunks(&self) -> &[Buffer] {
        &self.chunks
    }

    /// The cameras, one per image, as uploaded (with where each image lives).
    pub fn cameras(&self) -> &CameraTable {
        &self.cameras
    }
}

/// Where a training batch goes; every buffer holds at least `n_rays` rows.
#[derive(Debug, Clone, Copy)]
pub struct RayBuffers<'a> {
    /// `[R, 3]` f32.
    pub origin: &'a Buffer,
    /// `[R, 3]` f32, unit.
    pub direction: &'a Buffer,
    /// `[R, 3]` f32.
    pub target: &'a Buffer,
    /// `[R, 3]` f32.
    pub background: &'a Buffer,
    /// `[R, 2]` u32: image index, `y * width + x`.
    pub pixel: &'a Buffer,
    /// `[R]` f32: the pixel's cone, the base radius per unit distance
    /// (`oracle::ray_batch::camera_radius`; the radius at `t` is `radius t`).
    pub radius: &'a Buffer,
}

/// Device buffers for a batch of `n_rays` training rays.
pub struct RayBatch {
    /// Rays they hold.
    pub n_rays: u32,
    /// `[R, 3]` f32.
    pub origin: Buffer,
    /// `[R, 3]` f32.
    pub direction: Buffer,
    /// `[R, 3]` f32.
    pub target: Buffer,
    /// `[R, 3]` f32.
    pub background: Buffer,
    /// `[R, 2]` u32.
    pub pixel: Buffer,
    /// `[R]` f32: each ray's cone (Mip-NeRF's base radius per unit distance).
    pub radius: Buffer,
}

impl RayBatch {
    /// Zeroed buffers for `n_rays` rays.
    pub fn new(ctx: &Context, n_rays: u32) -> Result<Self> {
        let r = n_rays as u64;
        Ok(RayBatch {
            n_rays,
            origin: ctx.create_buffer("ray origin", 12 * r)?,
            direction: ctx.create_buffer("ray direction", 12 * r)?,
            target: ctx.create_buffer("ray target", 12 * r)?,
            background: ctx.create_buffer("ray background", 12 * r)?,
            pixel: ctx.create_buffer("ray pixel", 8 * r)?,
            radius: ctx.create_buffer("ray radius", 4 * r)?,
        })
    }

    /// The buffers as [`RayBuffers`].
    pub fn buffers(&self) -> RayBuffers<'_> {
        RayBuffers {
            origin: &self.origin,
            direction: &self.direction,
            target: &self.target,
            background: &self.background,
            pixel: &self.pixel,
            radius: &self.radius,
        }
    }

    /// Reads the whole batch back.
    pub fn download(&self, ctx: &Context) -> Result<RayBatchOutput> {
        Ok(RayBatchOutput {
            origin: ctx.download(&self.origin)?,
            direction: ctx.download(&self.direction)?,
            target: ctx.download(&self.target)?,
            background: ctx.download(&self.background)?,
            pixel: ctx.download(&self.pixel)?,
            radius: ctx.download(&self.radius)?,
        })
    }
}

/// The ray generators: training batches and per-camera render rays. One
/// invocation per ray.
pub struct RayGenerator {
    batch: Pipeline,
    render: Pipeline,
    max_groups: u32,
}

impl RayGenerator {
    /// Builds both pipelines.
    pub fn new(ctx: &Context) -> Result<Self> {
        let info = ctx.info();
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(128);
        let batch = ctx.create_pipeline(
            &PipelineDesc::new("ray_batch", shaders::RAY_BATCH, 11)
                .push::<RayBatchPush>()
                .local_size([wg, 1, 1]),
        )?;
        let render = ctx.create_pipeline(
            &PipelineDesc::new("ray_batch_render", shaders::RAY_BATCH_RENDER, 4)
                .push::<RenderRaysPush>()
                .local_size([wg, 1, 1]),
        )?;
        Ok(RayGenerator {
            batch,
            render,
            max_groups: info.max_workgroup_count[0],
        })
    }

    fn groups(&self, pipeline: &Pipeline, n: u32) -> Result<u32> {
        let groups = pipeline.groups_for(n as u64);
        if groups > self.max_groups {
            let max = self.max_groups;
            let most = max as u64 * pipeline.local_size()[0] as u64;
            return Err(Error::Limit(format!(
                "{}: {n} rays need {groups} workgroups, the device allows {max} \
                 (at most {most} rays per call); split the batch",
                pipeline.name()
            )));
        }
        Ok(groups)
    }

    /// Records the drawing of `n_rays` training rays of batch `(seed, step)`
    /// from `images` into `out` (overwritten). The same `(seed, step)` gives
    /// the same batch.
    #[allow(clippy::too_many_arguments)]
    pub fn record_batch<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        images: &'a TrainImages,
        seed: u32,
        step: u32,
        options: &RayBatchOptions,
        out: &RayBuffers<'a>,
        n_rays: u32,
    ) -> Result<()> {
        if n_rays == 0 {
            return Ok(());
        }
        let r = n_rays as u64;
        out.origin.require("ray_batch", "origin", 12 * r)?;
        out.direction.require("ray_batch", "direction", 12 * r)?;
        out.target.require("ray_batch", "target", 12 * r)?;
        out.background.require("ray_batch", "background", 12 * r)?;
        out.pixel.require("ray_batch", "pixel", 8 * r)?;
        out.radius.require("ray_batch", "radius", 4 * r)?;
        let bg = options.fixed_background();
        let push = RayBatchPush {
            n_rays,
            seed,
            step,
            n_images: images.n_images(),
            flags: options.flags(),
            bg_r: bg[0],
            bg_g: bg[1],
            bg_b: bg[2],
        };
        let chunk = |i: usize| Bind::Read(images.chunks.get(i).unwrap_or(&images.chunks[0]));
        let groups = self.groups(&self.batch, n_rays)?;
        rec.dispatch(
            &self.batch,
            &[
                Bind::Read(images.cameras.buffer()),
                chunk(0),
                chunk(1),
                chunk(2),
                chunk(3),
                Bind::Write(out.origin),
                Bind::Write(out.direction),
                Bind::Write(out.target),
                Bind::Write(out.background),
                Bind::Write(out.pixel),
                Bind::Write(out.radius),
            ],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }

    /// Records the rays of pixels `first_pixel .. first_pixel + n_rays`
    /// (row-major) of camera `camera` of `cameras`, through the pixel
    /// centres, into `origin` and `direction` ([n_rays, 3] f32 each) and
    /// their cones into `radius` ([n_rays] f32, `oracle::ray_batch::camera_radius`).
    /// A whole image is `first_pixel = 0`, `n_rays = width * height`.
    #[allow(clippy::too_many_arguments)]
    pub fn record_render<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        cameras: &'a CameraTable,
        camera: u32,
        first_pixel: u32,
        n_rays: u32,
        origin: &'a Buffer,
        direction: &'a Buffer,
        radius: &'a Buffer,
    ) -> Result<()> {
        if camera as usize >= cameras.len() {
            return Err(Error::Invalid(format!(
                "ray_batch_render: camera {camera} of {}",
                cameras.len()
            )));
        }
        let (width, height) = cameras.size(camera as usize);
        let pixels = width as u64 * height as u64;
        if first_pixel as u64 + n_rays as u64 > pixels {
            return Err(Error::Invalid(format!(
                "ray_batch_render: pixels {first_pixel}..{} are outside the {width}x{height} image",
                first_pixel as u64 + n_rays as u64
            )));
        }
        if n_rays == 0 {
            return Ok(());
        }
        let r = n_rays as u64;
        origin.require("ray_batch", "origin", 12 * r)?;
        direction.require("ray_batch", "direction", 12 * r)?;
        radius.require("ray_batch", "radius", 4 * r)?;
        let push = RenderRaysPush {
            camera,
            width,
            first_pixel,
            n_rays,
        };
        let groups = self.groups(&self.render, n_rays)?;
        rec.dispatch(
            &self.render,
            &[
                Bind::Read(cameras.buffer()),
                Bind::Write(origin),
                Bind::Write(direction),
                Bind::Write(radius),
            ],
            bytemuck::bytes_of(&push),
            [groups, 1, 1],
        )
    }
}
