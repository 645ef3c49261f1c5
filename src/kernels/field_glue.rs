//! Host side of `glsl/field_glue.comp` (forward) and
//! `glsl/field_glue_backward.comp` (backward): the small kernels between
//! Instant-NGP's density and colour MLPs, which also append each sample's
//! appearance code to the colour MLP's input where the model has codes.
//! Oracle: [`crate::oracle::field_glue`].

use crate::error::{Error, Result};
pub use crate::oracle::field_glue::{
    ColorInputLayout, DensityActivation, GlueConfig, DENSITY_CLAMP, MAX_WIDTH,
};
use crate::push_constants;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

push_constants! {
    /// Mirrors `Push` in `glsl/field_glue_lane.comp`.
    pub struct FieldGlueLanePush {
        pub n: u32,
        pub zero: u32,
    }
}

push_constants! {
    /// Mirrors `Push` in `glsl/field_glue.comp` and `glsl/field_glue_backward.comp`.
    pub struct FieldGluePush {
        pub n: u32,
    }
}

/// The appearance inputs of [`FieldGlue::record_forward`], for a glue with
/// `n_appearance > 0`.
#[derive(Debug, Clone, Copy)]
pub struct CodeBuffers<'a> {
    /// `[n]` u32: each sample's row of `codes`
    /// ([`crate::kernels::appearance::AppearanceKernels::record_expand`], or
    /// the mean row everywhere).
    pub sample_image: &'a Buffer,
    /// `[rows, n_appearance]` f32: the code table.
    pub codes: &'a Buffer,
}

/// The density/colour glue: forward (sigma and the colour MLP's input) and
/// backward (into the density MLP's output, optionally the SH encoding). One
/// invocation per sample; widths, layout and activation are specialization
/// constants fixed at construction.
pub struct FieldGlue {
    cfg: GlueConfig,
    forward: Pipeline,
    /// The lane kernels, where chosen ([`FieldGlue::lane_supported`]).
    lane: Option<LaneKernels>,
    backward: Pipeline,
    backward_sh: Pipeline,
    max_groups: u32,
}

/// `glsl/field_glue_lane.comp` and `glsl/field_glue_backward_lane.comp`
/// (without and with `d_sh`).
struct LaneKernels {
    forward: Pipeline,
    backward: Pipeline,
    backward_sh: Pipeline,
}

impl FieldGlue {
    /// Builds the pipelines for `cfg` (widths in `1..=MAX_WIDTH`).
    pub fn new(ctx: &Context, cfg: GlueConfig) -> Result<Self> {
        let lane = ctx.info().device_type == "CPU" && Self::lane_supported(ctx, &cfg);
        Self::with_lane_kernels(ctx, cfg, lane)
    }

    /// Whether `glsl/field_glue_lane.comp` can run `cfg` on `ctx`'s device:
    /// widths that are multiples of 4, at most 32 (the code's may be 0), and
    /// subgroup shuffles.
    pub fn lane_supported(ctx: &Context, cfg: &GlueConfig) -> bool {
        let fits = |w: u32| w.is_multiple_of(4) && w <= 32;
        ctx.info().subgroup_shuffle
            && fits(cfg.n_sh)
            && fits(cfg.n_density)
            && fits(cfg.n_appearance)
    }

    /// [`FieldGlue::new`] with the kernels chosen: `lane` runs
    /// `glsl/field_glue_lane.comp` and `glsl/field_glue_backward_lane.comp`
    /// (the CPU default where [`FieldGlue::lane_supported`]; 4-float texel
    /// reads and `vec4` stores), else `glsl/field_glue.comp` and
    /// `glsl/field_glue_backward.comp`.
    pub fn with_lane_kernels(ctx: &Context, cfg: GlueConfig, lane: bool) -> Result<Self> {
        cfg.validate().map_err(Error::Invalid)?;
        if lane && !Self::lane_supported(ctx, &cfg) {
            return Err(Error::Invalid(format!(
                "field_glue: the lane kernels need n_sh, n_density and n_appearance multiples \
                 of 4, at most 32, and subgroup shuffles (got {}, {} and {})",
                cfg.n_sh, cfg.n_density, cfg.n_appearance
            )));
        }
        let info = ctx.info();
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(256);
        let density_first = cfg.layout == ColorInputLayout::DensityFirst;
        let base = [
            (3, Spec::U32(cfg.n_sh)),
            (4, Spec::U32(cfg.n_density)),
            (5, Spec::Bool(density_first)),
            (6, Spec::U32(cfg.activation.code())),
            (8, Spec::U32(cfg.n_appearance)),
        ];
        let forward = ctx.create_pipeline(
            &PipelineDesc::new("field_glue", shaders::FIELD_GLUE, 6)
                .push::<FieldGluePush>()
                .local_size([wg, 1, 1])
                .spec(&base),
        )?;
        let mut spec = base.to_vec();
        spec.push((7, Spec::Bool(false)));
        let backward = ctx.create_pipeline(
            &PipelineDesc::new("field_glue_backward", shaders::FIELD_GLUE_BACKWARD, 5)
                .push::<FieldGluePush>()
                .local_size([wg, 1, 1])
                .spec(&spec),
        )?;
        spec[5] = (7, Spec::Bool(true));
        let backward_sh = ctx.create_pipeline(
            &PipelineDesc::new("field_glue_backward_sh", shaders::FIELD_GLUE_BACKWARD, 5)
                .push::<FieldGluePush>()
                .local_size([wg, 1, 1])
                .spec(&spec),
        )?;
        let lane = if lane {
            let mut d = PipelineDesc::new("field_glue_lane", shaders::FIELD_GLUE_LANE, 6)
                .push::<FieldGlueLanePush>()
                .local_size([wg, 1, 1])
                .spec(&base);
            for b in [0, 1, 5] {
                d = d.uniform_texel(b, ash::vk::Format::R32G32B32A32_SFLOAT);
            }
            d = d.uniform_texel(4, ash::vk::Format::R32_UINT);
            let lane_bwd = |write_sh: bool| {
                let mut spec = base.to_vec();
                spec.push((7, Spec::Bool(write_sh)));
                let name = if write_sh {
                    "field_glue_backward_lane_sh"
                } else {
                    "field_glue_backward_lane"
                };
                ctx.create_pipeline(
                    &PipelineDesc::new(name, shaders::FIELD_GLUE_BACKWARD_LANE, 5)
                        .push::<FieldGlueLanePush>()
                        .local_size([wg, 1, 1])
                        .spec(&spec)
                        .uniform_texel(0, ash::vk::Format::R32G32B32A32_SFLOAT)
                        .uniform_texel(1, ash::vk::Format::R32_SFLOAT)
                        .uniform_texel(2, ash::vk::Format::R32G32B32A32_SFLOAT),
                )
            };
            Some(LaneKernels {
                forward: ctx.create_pipeline(&d)?,
                backward: lane_bwd(false)?,
                backward_sh: lane_bwd(true)?,
            })
        } else {
            None
        };
        Ok(FieldGlue {
            cfg,
            forward,
            lane,
            backward,
            backward_sh,
            max_groups: info.max_workgroup_count[0],
        })
    }

    /// Whether the lane kernels run (`glsl/field_glue_lane.comp`,
    /// `glsl/field_glue_backward_lane.comp`).
    pub fn lane_kernels(&self) -> bool {
        self.lane.is_some()
    }

    /// The configuration it was built for.
    pub fn config(&self) -> &GlueConfig {
        &self.cfg
    }

    fn groups(&self, pipeline: &Pipeline, n: u32) -> Result<u32> {
        let groups = pipeline.groups_for(n as u64);
        if groups > self.max_groups {
            let max = self.max_groups;
            let most = max as u64 * pipeline.local_size()[0] as u64;
            return Err(Error::Limit(format!(
                "{}: {n} samples need {groups} workgroups, the device's maxComputeWorkGroupCount allows {max} \
                 (at most {most} samples per call); split the batch",
                pipeline.name()
            )));
        }
        Ok(groups)
    }

    /// Records the forward over `n` samples. `density_out`: [n, n_density]
    /// f32; `sh`: [n, n_sh] f32; `codes`: the appearance codes, given exactly
    /// when the glue has `n_appearance > 0`; writes `sigma` `[n]` and
    /// `color_in` [n, n_sh + n_density + n_appearance].
    #[allow(clippy::too_many_arguments)]
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        density_out: &'a Buffer,
        sh: &'a Buffer,
        sigma: &'a Buffer,
        color_in: &'a Buffer,
        codes: Option<CodeBuffers<'a>>,
        n: u32,
    ) -> Result<()> {
        if codes.is_some() != (self.cfg.n_appearance > 0) {
            return Err(Error::Invalid(format!(
                "field_glue: built for {} code columns, called {} codes",
                self.cfg.n_appearance,
                if codes.is_some() { "with" } else { "without" }
            )));
        }
        if n == 0 {
            return Ok(());
        }
        let n64 = n as u64;
        density_out.require(
            "field_glue",
            "density_out",
            4 * n64 * self.cfg.n_density as u64,
        )?;
        sh.require("field_glue", "sh", 4 * n64 * self.cfg.n_sh as u64)?;
        sigma.require("field_glue", "sigma", 4 * n64)?;
        color_in.require(
            "field_glue",
            "color_in",
            4 * n64 * self.cfg.n_color_in() as u64,
        )?;
        if let Some(c) = codes {
            c.sample_image
                .require("field_glue", "sample_image", 4 * n64)?;
            c.codes
                .require("field_glue", "codes", 4 * self.cfg.n_appearance as u64)?;
        }
        let lane_push = FieldGlueLanePush { n, zero: 0 };
        let push = FieldGluePush { n };
        let (pipeline, push) = match &self.lane {
            Some(lane) => (&lane.forward, bytemuck::bytes_of(&lane_push)),
            None => (&self.forward, bytemuck::bytes_of(&push)),
        };
        let groups = self.groups(pipeline, n)?;
        // Without codes, bindings 4 and 5 are never read: bind density_out there.
        rec.dispatch(
            pipeline,
            &[
                Bind::Read(density_out),
                Bind::Read(sh),
                Bind::Write(sigma),
                Bind::Write(color_in),
                Bind::Read(codes.map_or(density_out, |c| c.sample_image)),
                Bind::Read(codes.map_or(density_out, |c| c.codes)),
            ],
            push,
            [groups, 1, 1],
        )
    }

    /// Records the backward over `n` samples. `density_out`: the forward's
    /// input [n, n_density]; `d_sigma` `[n]` and `d_color_in`
    /// [n, n_sh + n_density + n_appearance]: gradients of the forward's
    /// outputs (the code columns are not read: see
    /// [`crate::kernels::appearance::AppearanceKernels::record_backward`]). Writes
    /// `d_density_out` [n, n_density] and, when given, `d_sh` [n, n_sh]
    /// (`None`: the SH gradient is neither computed nor stored).
    #[allow(clippy::too_many_arguments)]
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        density_out: &'a Buffer,
        d_sigma: &'a Buffer,
        d_color_in: &'a Buffer,
        d_density_out: &'a Buffer,
        d_sh: Option<&'a Buffer>,
        n: u32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let n64 = n as u64;
        density_out.require(
            "field_glue",
            "density_out",
            4 * n64 * self.cfg.n_density as u64,
        )?;
        d_sigma.require("field_glue", "d_sigma", 4 * n64)?;
        d_color_in.require(
            "field_glue",
            "d_color_in",
            4 * n64 * self.cfg.n_color_in() as u64,
        )?;
        d_density_out.require(
            "field_glue",
            "d_density_out",
            4 * n64 * self.cfg.n_density as u64,
        )?;
        if let Some(d_sh) = d_sh {
            d_sh.require("field_glue", "d_sh", 4 * n64 * self.cfg.n_sh as u64)?;
        }
        let lane_push = FieldGlueLanePush { n, zero: 0 };
        let push = FieldGluePush { n };
        let (pipeline, push) = match (&self.lane, d_sh.is_some()) {
            (Some(lane), false) => (&lane.backward, bytemuck::bytes_of(&lane_push)),
            (Some(lane), true) => (&lane.backward_sh, bytemuck::bytes_of(&lane_push)),
            (None, false) => (&self.backward, bytemuck::bytes_of(&push)),
            (None, true) => (&self.backward_sh, bytemuck::bytes_of(&push)),
        };
        let groups = self.groups(pipeline, n)?;
        // Without d_sh, binding 4 is never accessed: bind d_density_out there.
        rec.dispatch(
            pipeline,
            &[
                Bind::Read(density_out),
                Bind::Read(d_sigma),
                Bind::Read(d_color_in),
                Bind::Write(d_density_out),
                Bind::Write(d_sh.unwrap_or(d_density_out)),
            ],
            push,
            [groups, 1, 1],
        )
    }
}
