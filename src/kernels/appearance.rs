//! Host side of the per-image appearance codes' kernels (NeRF-W's appearance
//! embeddings, nerfacto's `appearance_embedding`):
//! `glsl/appearance_expand.comp` (each sample's image, from its ray) and
//! `glsl/appearance_backward.comp` or `glsl/appearance_backward_cas.comp`
//! (the codes' gradient, summed per ray). The glue
//! ([`crate::kernels::field_glue`]) copies the codes into the colour MLP's
//! input between the two. Oracle: [`crate::oracle::appearance`].

use crate::error::{Error, Result};
use crate::oracle::field_glue::GlueConfig;
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/appearance_expand.comp` and
    /// `glsl/common/appearance_backward.glsl`.
    pub struct AppearancePush {
        pub n_rays: u32,
        pub n_samples: u32,
    }
}

/// Most code columns the backward kernel sums (8 named `vec4` accumulators).
pub const MAX_CODE_COLUMNS: u32 = 32;

/// How the codes' gradient is added into `d_codes`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CodeGradVariant {
    /// `atomicAdd` on floats (`shaderBufferFloat32AtomicAdd`):
    /// `glsl/appearance_backward.comp`.
    FloatAtomic,
    /// A compare-and-swap loop on the float's bits, for devices without
    /// float atomics: `glsl/appearance_backward_cas.comp`.
    CompareSwap,
}

impl CodeGradVariant {
    /// Float atomics where the device has them, else compare-and-swap (as
    /// [`crate::kernels::hash_encode::TableGradVariant::for_device`]). One
    /// add per ray and code column, so the choice hardly shows in a step.
    pub fn for_device(ctx: &Context) -> Self {
        if ctx.info().float_atomic_add {
            CodeGradVariant::FloatAtomic
        } else {
            CodeGradVariant::CompareSwap
        }
    }

    /// An [`Error::Limit`] naming `kernel` when this variant cannot run on
    /// `ctx`'s device ([`CodeGradVariant::FloatAtomic`] without float atomics).
    pub fn check(self, ctx: &Context, kernel: &str) -> Result<()> {
        let info = ctx.info();
        if self == CodeGradVariant::FloatAtomic && !info.float_atomic_add {
            return Err(Error::Limit(format!(
                "{kernel}: {} has no float atomic add (shaderBufferFloat32AtomicAdd); use \
                 CodeGradVariant::CompareSwap",
                info.name
            )));
        }
        Ok(())
    }
}

/// The expand and backward kernels for one glue shape (`n_appearance > 0`).
pub struct AppearanceKernels {
    cfg: GlueConfig,
    variant: CodeGradVariant,
    expand: Pipeline,
    backward: Pipeline,
    max_groups: u32,
}

impl AppearanceKernels {
    /// The kernels for `cfg`'s code columns, with the device's
    /// [`CodeGradVariant`].
    pub fn new(ctx: &Context, cfg: &GlueConfig) -> Result<Self> {
        Self::with_variant(ctx, cfg, CodeGradVariant::for_device(ctx))
    }

    /// The kernels with a chosen gradient variant;
    /// [`CodeGradVariant::FloatAtomic`] fails on a device without float atomics.
    pub fn with_variant(ctx: &Context, cfg: &GlueConfig, variant: CodeGradVariant) -> Result<Self> {
        cfg.validate().map_err(Error::Invalid)?;
        let info = ctx.info();
        if !(1..=MAX_CODE_COLUMNS).contains(&cfg.n_appearance) {
            return Err(Error::Invalid(format!(
                "appearance: {} code columns; the kernels take 1 to {MAX_CODE_COLUMNS}",
                cfg.n_appearance
            )));
        }
        variant.check(ctx, "appearance")?;
        // One ray per invocation with loops of uneven length, as the marcher.
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(128);
        let expand = ctx.create_pipeline(
            &PipelineDesc::new("appearance_expand", shaders::APPEARANCE_EXPAND, 3)
                .push::<AppearancePush>()
                .local_size([wg, 1, 1]),
        )?;
        let (name, spirv) = match variant {
            CodeGradVariant::FloatAtomic => ("appearance_backward", shaders::APPEARANCE_BACKWARD),
            CodeGradVariant::CompareSwap => {
                ("appearance_backward_cas", shaders::APPEARANCE_BACKWARD_CAS)
            }
        };
        // Whole quads of d_color_in where the widths allow (the model's
        // widths always do), else single floats.
        let quads = [cfg.n_color_in(), cfg.code_col(), cfg.n_appearance]
            .iter()
            .all(|w| w.is_multiple_of(4));
        let spec = [
            (3, Spec::U32(cfg.n_color_in())),
            (4, Spec::U32(cfg.code_col())),
            (5, Spec::U32(cfg.n_appearance)),
            (6, Spec::Bool(quads)),
        ];
        let format = if quads {
            ash::vk::Format::R32G32B32A32_SFLOAT
        } else {
            ash::vk::Format::R32_SFLOAT
        };
        let backward = ctx.create_pipeline(
            &PipelineDesc::new(name, spirv, 4)
                .push::<AppearancePush>()
                .local_size([wg, 1, 1])
                .spec(&spec)
                .uniform_texel(2, format),
        )?;
        Ok(AppearanceKernels {
            cfg: *cfg,
            variant,
            expand,
            backward,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// The gradient variant in use.
    pub fn variant(&self) -> CodeGradVariant {
        self.variant
    }

    /// Records `pipeline` over `n_rays` rays: bindings `rays` and `pixel`
    /// (`[n_rays, 2]` u32 each, checked here), then `rest`.
    fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        pipeline: &'a Pipeline,
        (rays, pixel): (&'a Buffer, &'a Buffer),
        rest: &[Bind<'a>],
        (n_rays, n_samples): (u32, u32),
    ) -> Result<()> {
        rays.require(pipeline.name(), "rays", 8 * n_rays as u64)?;
        pixel.require(pipeline.name(), "pixel", 8 * n_rays as u64)?;
        let groups = pipeline.groups_for(n_rays as u64);
        if groups > self.max_groups {
            return Err(Error::Limit(format!(
                "{}: {n_rays} rays need {groups} workgroups, the device's maxComputeWorkGroupCount allows {}; split the batch",
                pipeline.name(),
                self.max_groups
            )));
        }
        let mut binds = vec![Bind::Read(rays), Bind::Read(pixel)];
        binds.extend_from_slice(rest);
        let push = AppearancePush { n_rays, n_samples };
        rec.dispatch(pipeline, &binds, bytemuck::bytes_of(&push), [groups, 1, 1])
    }

    /// Records the expand over the first `n_rays` rays: `rays` `[n_rays]`
    /// (u32 offset, u32 count), the marcher's; `pixel` `[n_rays, 2]` u32
    /// (image, pixel), the ray batch's. Writes `sample_image[s]` `[n_samples]`
    /// u32 at every sample `s < n_samples` of each ray, and nothing else.
    pub fn record_expand<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        rays: &'a Buffer,
        pixel: &'a Buffer,
        sample_image: &'a Buffer,
        n_rays: u32,
        n_samples: u32,
    ) -> Result<()> {
        if n_rays == 0 || n_samples == 0 {
            return Ok(());
        }
        sample_image.require("appearance_expand", "sample_image", 4 * n_samples as u64)?;
        // Only the rays' samples are written: the rest keeps its contents,
        // so the binding is read-write for the barriers' sake.
        self.record(
            rec,
            &self.expand,
            (rays, pixel),
            &[Bind::ReadWrite(sample_image)],
            (n_rays, n_samples),
        )
    }

    /// Records the codes' gradient: for each of the first `n_rays` rays and
    /// code column `k`, the sum of `d_color_in[s, code_col + k]` over its
    /// samples `s < n_samples` (`d_color_in`: `[n_samples, n_color_in]` f32,
    /// the colour MLP's input gradient) is added into
    /// `d_codes[image * n_appearance + k]` (`[rows, n_appearance]` f32,
    /// accumulated `+=`: zero-fill it first).
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        rays: &'a Buffer,
        pixel: &'a Buffer,
        d_color_in: &'a Buffer,
        d_codes: &'a Buffer,
        n_rays: u32,
        n_samples: u32,
    ) -> Result<()> {
        if n_rays == 0 || n_samples == 0 {
            return Ok(());
        }
        let c = &self.cfg;
        d_color_in.require(
            "appearance_backward",
            "d_color_in",
            4 * n_samples as u64 * c.n_color_in() as u64,
        )?;
        d_codes.require("appearance_backward", "d_codes", 4 * c.n_appearance as u64)?;
        self.record(
            rec,
            &self.backward,
            (rays, pixel),
            &[Bind::Read(d_color_in), Bind::ReadWrite(d_codes)],
            (n_rays, n_samples),
        )
    }
}
