//! Host side of `render_fused`, the fused per-ray renderer: one invocation per
//! ray marches it through the occupancy bitfield, evaluates the field (hash
//! encoding, density MLP, SH, colour MLP) at each sample it keeps and
//! composites the sample at once, with early termination; it writes colour,
//! opacity, expected and median depth and the samples used. Oracle:
//! [`crate::oracle::render_fused`].
//!
//! The kernel is generated for the model's shape (the networks as straight-line
//! code over named scalars by [`mlp_codegen::emit_network`], the levels'
//! constants specialised in as in the lane-per-sample hash kernels) around the
//! fixed part `glsl/common/render_fused.glsl`, and compiled at run time
//! through the SPIR-V cache of [`crate::codegen::compile`].
//!
//! This is the renderer for GPUs: no sample ever goes to memory. On lavapipe
//! the staged path (march, compact, batched field kernels, composite) is
//! faster, because inside the sample loop every weight load is a loop over the
//! 8 lanes (see `shared/LAVAPIPE.md`); [`RenderPath::for_device`] picks.

use std::fmt::Write as _;
use std::time::Instant;

use crate::codegen::compile::{compile_glsl, CompileInfo};
use crate::codegen::mlp as mlp_codegen;
use crate::config::ModelConfig;
use crate::error::{Error, Result};
use crate::kernels::hash_encode::{lane_spec, Mapping, LANE_MAX_LEVELS};
use crate::kernels::march::{MarchParams, MarchPush, RayBuffers, MAX_ITERATIONS};
use crate::kernels::mlp_fast::shape_of;
use crate::oracle::field_glue::{ColorInputLayout, DensityActivation};
use crate::oracle::hash_encode::levels;
use crate::push_constants;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder};

push_constants! {
    /// Mirrors `Push` of the generated kernel: `glsl/common/march.glsl`'s
    /// members, then the `MARCH_PUSH_EXTRA` ones.
    pub struct RenderFusedPush {
        pub n_rays: u32,
        pub capacity: u32,
        pub max_samples: u32,
        pub res: u32,
        pub cascades: u32,
        pub jitter: u32,
        pub seed: u32,
        pub box_min_x: f32,
        pub box_min_y: f32,
        pub box_min_z: f32,
        pub inv_size_x: f32,
        pub inv_size_y: f32,
        pub inv_size_z: f32,
        pub dt_min: f32,
        pub dt_max: f32,
        pub cone_angle: f32,
        pub dt_to_cells: f32,
        pub near: f32,
        pub threshold: f32,
        pub bg_r: f32,
        pub bg_g: f32,
        pub bg_b: f32,
        pub footprint_scale: f32,
        pub pad0: u32,
        pub wd: u64,
        pub wc: u64,
    }
}

/// How views are rendered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RenderPath {
    /// March and compact the samples, evaluate the field in batches with the
    /// training kernels, composite (`Trainer`'s staged path).
    Staged,
    /// One fused kernel per ray ([`FusedRenderer`]).
    Fused,
}

impl RenderPath {
    /// Staged on CPU devices (lavapipe), where the batched straight-line
    /// kernels are several times faster; fused elsewhere.
    pub fn for_device(ctx: &Context) -> Self {
        if ctx.info().device_type == "CPU" {
            RenderPath::Staged
        } else {
            RenderPath::Fused
        }
    }

    /// [`RenderPath::for_device`], staged where the fused kernel does not
    /// support `config` (models with appearance codes among them).
    pub fn for_model(ctx: &Context, config: &ModelConfig) -> Self {
        match Self::for_device(ctx) {
            RenderPath::Fused if check_supported(config).is_ok() => RenderPath::Fused,
            _ => RenderPath::Staged,
        }
    }

    /// `auto` ([`RenderPath::for_model`]), `staged` or `fused` (the CLI's
    /// `--render-path`).
    pub fn parse(ctx: &Context, config: &ModelConfig, name: &str) -> Result<Self> {
        match name {
            "auto" => Ok(Self::for_model(ctx, config)),
            "staged" => Ok(RenderPath::Staged),
            "fused" => Ok(RenderPath::Fused),
            other => Err(Error::Invalid(format!(
                "render path '{other}': use auto, staged or fused"
            ))),
        }
    }
}

/// The field's parameter buffers.
#[derive(Debug, Clone, Copy)]
pub struct FieldBuffers<'a> {
    /// Hash table `[entries, 2]` f32.
    pub table: &'a Buffer,
    /// Density MLP weights.
    pub density: &'a Buffer,
    /// Colour MLP weights.
    pub color: &'a Buffer,
}

/// Where the renderer writes, per ray.
#[derive(Debug, Clone, Copy)]
pub struct RenderBuffers<'a> {
    /// `[n_rays, 3]` f32 colour over the background.
    pub color: &'a Buffer,
    /// `[n_rays]` f32 accumulated weight.
    pub opacity: &'a Buffer,
    /// `[n_rays]` f32 expected depth `sum w t` (not normalised).
    pub depth: &'a Buffer,
    /// `[n_rays]` f32 median depth (0 where the opacity stays below 0.5).
    pub median_depth: &'a Buffer,
    /// `[n_rays]` u32 samples composited.
    pub samples_used: &'a Buffer,
}

/// The rays' cones for a model whose hash grid weights its levels by the
/// samples' footprint (`encoding.footprint_weighting`, `instant_ngp_mip`).
#[derive(Debug, Clone, Copy)]
pub struct FusedFootprint<'a> {
    /// `[n_rays]` f32: each ray's cone, the base radius per unit distance
    /// along the unit direction (the ray batch's `radius`).
    pub radius: &'a Buffer,
    /// Grid units per world unit
    /// ([`crate::kernels::sample_footprint::grid_units_per_world`] of the
    /// march parameters): a sample's footprint is `radius * scale * t`.
    pub scale: f32,
}

/// The fused renderer for one model shape.
pub struct FusedRenderer {
    pipeline: Pipeline,
    config: ModelConfig,
    compile: CompileInfo,
}

impl std::fmt::Debug for FusedRenderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FusedRenderer")
            .field("preset", &self.config.preset)
            .field("compile", &self.compile)
            .finish()
    }
}

/// Why `config` cannot be rendered by the fused kernel, if it cannot.
pub fn check_supported(config: &ModelConfig) -> std::result::Result<(), String> {
    if config.contraction {
        return Err(
            "render_fused: the fused kernel does not contract positions (unbounded scenes \
             with contraction render on the staged path)"
                .into(),
        );
    }
    if config.deformation.is_some() {
        return Err(
            "render_fused: the fused kernel has no deformation field (nerfies); render with the \
             staged path (--render-path staged, or auto, which picks it for such models)"
                .into(),
        );
    }
    if let Some(a) = config.appearance {
        return Err(format!(
            "render_fused: the fused kernel has no per-image appearance codes (the model has \
             {} code columns); render with the staged path (--render-path staged, or auto, \
             which picks it for such models)",
            a.dims
        ));
    }
    let enc = &config.encoding;
    if !Mapping::lane_supports(enc) {
        return Err(format!(
            "render_fused: the hash grid needs 2 features per level and at most 16 levels \
             (has {} x {})",
            enc.n_levels, enc.n_features_per_level
        ));
    }
    let glue = config.glue();
    if config.network.n_input != 2 * enc.n_levels {
        return Err(format!(
            "render_fused: the density network takes {} inputs, the encoding gives {}",
            config.network.n_input,
            2 * enc.n_levels
        ));
    }
    if config.rgb_network.n_input != glue.n_color_in() {
        return Err(format!(
            "render_fused: the colour network takes {} inputs, SH + density give {}",
            config.rgb_network.n_input,
            glue.n_color_in()
        ));
    }
    if config.rgb_network.n_output < 3 || !(1..=4).contains(&config.dir_encoding.degree) {
        return Err("render_fused: needs 3 colour outputs and SH degree 1 to 4".into());
    }
    shape_of(&config.network, false).check()?;
    shape_of(&config.rgb_network, false).check()
}

/// The generated GLSL for `config` (see the module documentation).
pub fn generate(config: &ModelConfig) -> String {
    let glue = config.glue();
    let dens = shape_of(&config.network, false);
    let col = shape_of(&config.rgb_network, false);
    let mut s = String::from(
        "#version 460
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_shuffle : require
#extension GL_GOOGLE_include_directive : require
// Generated by src/kernels/render_fused.rs: the fused per-ray renderer.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(buffer_reference, std430, buffer_reference_align = 4) buffer F { float v[]; };
layout(std430, set = 0, binding = 0) readonly buffer Origins { float origins[]; };
layout(std430, set = 0, binding = 1) readonly buffer Dirs { float dirs[]; };
layout(std430, set = 0, binding = 2) readonly buffer Bitfield { uint bitfield[]; };
layout(std430, set = 0, binding = 3) readonly buffer Table { vec2 table[]; };
// Bindings 4 and 5: the density and colour weights, read through wd and wc.
layout(std430, set = 0, binding = 6) writeonly buffer Color { float color[]; };
layout(std430, set = 0, binding = 7) writeonly buffer Opacity { float opacity[]; };
layout(std430, set = 0, binding = 8) writeonly buffer Depth { float depth[]; };
layout(std430, set = 0, binding = 9) writeonly buffer Median { float median_depth[]; };
layout(std430, set = 0, binding = 10) writeonly buffer Used { uint samples_used[]; };
",
    );
    if config.encoding.footprint_weighting {
        // The rays' cones; the levels are weighted through FOOTPRINT (spec 8).
        s += "layout(std430, set = 0, binding = 11) readonly buffer Radius { float radius[]; };
#define RENDER_FOOTPRINT
";
    }
    s += "#define MARCH_VISIT
#define MARCH_PUSH_EXTRA float threshold; float bg_r; float bg_g; float bg_b; \\
    float footprint_scale; uint pad0; uint64_t wd; uint64_t wc;
#include \"hash_grid_lane.glsl\"
#include \"sh.glsl\"
#include \"march.glsl\"
#define RENDER_GATHER(k, cx, cy, cz) \\
    acc += CORNER_WEIGHT(k, cx, cy, cz) * table[CORNER_ENTRY(k, cx, cy, cz)];
#define RENDER_LEVEL(k) { LEVEL_CELL(k) vec2 acc = vec2(0.0); \\
    FOR_CORNERS(RENDER_GATHER, k) enc_##k = acc * LEVEL_WEIGHT(k); }
// The ray's cone in the grid's units per unit of t (set by main in
// render_fused.glsl; 0 without RENDER_FOOTPRINT).
float r_footprint_per_t;
void field_sample(vec3 p, vec3 d, float t, out float sigma, out vec3 rgb) {
    F wd = F(pc.wd);
    F wc = F(pc.wc);
    // The sample's footprint (read by LEVEL_WEIGHT; 0 and unused without one).
    float footprint_sigma = r_footprint_per_t * t;
";
    for k in 0..LANE_MAX_LEVELS {
        let _ = writeln!(s, "    vec2 enc_{k} = vec2(0.0);");
    }
    s += "    FOR_LEVELS(RENDER_LEVEL)\n";
    let enc = |k: usize| {
        format!(
            "enc_{}.{}",
            k / 2,
            if k.is_multiple_of(2) { "x" } else { "y" }
        )
    };
    mlp_codegen::emit_network(
        &mut s,
        &dens,
        "d_",
        &enc,
        &|i| format!("wd.v[{i}]"),
        &mut |_, _, _, _| {},
    );
    let x = match glue.activation {
        DensityActivation::TruncExp => "d_o_0".to_string(),
        DensityActivation::ClampedExp => "clamp(d_o_0, -15.0, 15.0)".to_string(),
    };
    let _ = writeln!(s, "    sigma = exp({x});");
    s += "    float sh[16];\n    sh_basis(d.x, d.y, d.z, sh);\n";
    let (ns, nd) = (glue.n_sh as usize, glue.n_density as usize);
    let color_in = move |k: usize| match glue.layout {
        ColorInputLayout::ShFirst if k < ns => format!("sh[{k}]"),
        ColorInputLayout::ShFirst => format!("d_o_{}", k - ns),
        ColorInputLayout::DensityFirst if k < nd => format!("d_o_{k}"),
        ColorInputLayout::DensityFirst => format!("sh[{}]", k - nd),
    };
    mlp_codegen::emit_network(
        &mut s,
        &col,
        "c_",
        &color_in,
        &|i| format!("wc.v[{i}]"),
        &mut |_, _, _, _| {},
    );
    s += "    rgb = vec3(c_o_0, c_o_1, c_o_2);\n}\n#include \"render_fused.glsl\"\n";
    s
}

impl FusedRenderer {
    /// Generates, compiles and builds the kernel for `config`.
    pub fn new(ctx: &Context, config: &ModelConfig) -> Result<Self> {
        check_supported(config).map_err(Error::Invalid)?;
        let info = ctx.info();
        if !info.subgroup_shuffle {
            return Err(Error::Limit(
                "render_fused needs subgroup shuffles in compute shaders".into(),
            ));
        }
        let name = "render_fused";
        let src = generate(config);
        let (spirv, source, shaderc_ms) = compile_glsl(name, &src)?;
        let start = Instant::now();
        // One ray per invocation, loops of uneven length (as the marcher).
        let wg = info
            .max_workgroup_invocations
            .min(info.max_workgroup_size[0])
            .min(64);
        let lv = levels(&config.encoding);
        let spec = lane_spec(
            &lv,
            0,
            config.encoding.n_levels,
            config.encoding.footprint_weighting,
        );
        let bindings = if config.encoding.footprint_weighting {
            12
        } else {
            11
        };
        let pipeline = ctx.create_pipeline(
            &PipelineDesc::new(name, &spirv, bindings)
                .push::<RenderFusedPush>()
                .local_size([wg, 1, 1])
                .spec(&spec),
        )?;
        let compile = CompileInfo {
            name: name.into(),
            glsl_bytes: src.len(),
            source: source.into(),
            shaderc_ms,
            pipeline_ms: start.elapsed().as_secs_f64() * 1e3,
        };
        Ok(FusedRenderer {
            pipeline,
            config: config.clone(),
            compile,
        })
    }

    /// Where the SPIR-V came from and how long it took.
    pub fn compile_info(&self) -> &CompileInfo {
        &self.compile
    }

    /// Records the rendering of `n_rays` rays over `background`, compositing
    /// while the transmittance is at least `threshold`. A model with a
    /// footprint-weighted grid needs [`FusedRenderer::record_footprint`].
    #[allow(clippy::too_many_arguments)]
    pub fn record<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &MarchParams,
        rays: &RayBuffers<'a>,
        bitfield: &'a Buffer,
        field: &FieldBuffers<'a>,
        out: &RenderBuffers<'a>,
        n_rays: u32,
        background: [f32; 3],
        threshold: f32,
    ) -> Result<()> {
        self.record_footprint(
            rec, params, rays, None, bitfield, field, out, n_rays, background, threshold,
        )
    }

    /// [`FusedRenderer::record`] with the rays' cones: required for a model
    /// whose hash grid weights its levels by the samples' footprint
    /// (each sample's footprint `radius * scale * t`, each level times
    /// `footprint_weight`, as the staged path), refused for one without.
    #[allow(clippy::too_many_arguments)]
    pub fn record_footprint<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        params: &MarchParams,
        rays: &RayBuffers<'a>,
        footprint: Option<FusedFootprint<'a>>,
        bitfield: &'a Buffer,
        field: &FieldBuffers<'a>,
        out: &RenderBuffers<'a>,
        n_rays: u32,
        background: [f32; 3],
        threshold: f32,
    ) -> Result<()> {
        match (self.config.encoding.footprint_weighting, &footprint) {
            (true, None) => {
                return Err(Error::Invalid(
                    "render_fused: the model weights its hash levels by the samples' \
                     footprint; pass the rays' cones (record_footprint with a FusedFootprint)"
                        .into(),
                ))
            }
            (false, Some(_)) => {
                return Err(Error::Invalid(
                    "render_fused: rays' cones passed for a model without footprint \
                     weighting (encoding.footprint_weighting)"
                        .into(),
                ))
            }
            (true, Some(f)) if !(f.scale.is_finite() && f.scale > 0.0) => {
                return Err(Error::Invalid(format!(
                    "render_fused: grid units per world unit {}; it must be finite and positive",
                    f.scale
                )))
            }
            _ => {}
        }
        if n_rays == 0 {
            return Ok(());
        }
        if params.max_samples == 0 || params.max_samples > MAX_ITERATIONS {
            return Err(Error::Invalid(format!(
                "render_fused: max_samples {} must lie in 1..={MAX_ITERATIONS}",
                params.max_samples
            )));
        }
        let r = n_rays as u64;
        let k = "render_fused";
        rays.origins.require(k, "origins", 12 * r)?;
        rays.dirs.require(k, "dirs", 12 * r)?;
        bitfield.require(k, "bitfield", 4 * params.layout.words() as u64)?;
        let c = &self.config;
        field
            .table
            .require(k, "hash table", 4 * c.encoding.n_params() as u64)?;
        field
            .density
            .require(k, "density weights", 4 * c.network.n_params() as u64)?;
        field
            .color
            .require(k, "colour weights", 4 * c.rgb_network.n_params() as u64)?;
        out.color.require(k, "color", 12 * r)?;
        out.opacity.require(k, "opacity", 4 * r)?;
        out.depth.require(k, "depth", 4 * r)?;
        out.median_depth.require(k, "median depth", 4 * r)?;
        out.samples_used.require(k, "samples used", 4 * r)?;
        if let Some(f) = &footprint {
            f.radius.require(k, "radius", 4 * r)?;
        }
        let m = MarchPush::new(params, n_rays, 0, None);
        let push = RenderFusedPush {
            n_rays,
            capacity: 0,
            max_samples: m.max_samples,
            res: m.res,
            cascades: m.cascades,
            jitter: 0,
            seed: 0,
            box_min_x: m.box_min_x,
            box_min_y: m.box_min_y,
            box_min_z: m.box_min_z,
            inv_size_x: m.inv_size_x,
            inv_size_y: m.inv_size_y,
            inv_size_z: m.inv_size_z,
            dt_min: m.dt_min,
            dt_max: m.dt_max,
            cone_angle: m.cone_angle,
            dt_to_cells: m.dt_to_cells,
            near: m.near,
            threshold,
            bg_r: background[0],
            bg_g: background[1],
            bg_b: background[2],
            footprint_scale: footprint.map_or(0.0, |f| f.scale),
            pad0: 0,
            wd: field.density.device_address(),
            wc: field.color.device_address(),
        };
        let mut binds = vec![
            Bind::Read(rays.origins),
            Bind::Read(rays.dirs),
            Bind::Read(bitfield),
            Bind::Read(field.table),
            Bind::Read(field.density),
            Bind::Read(field.color),
            Bind::Write(out.color),
            Bind::Write(out.opacity),
            Bind::Write(out.depth),
            Bind::Write(out.median_depth),
            Bind::Write(out.samples_used),
        ];
        if let Some(f) = &footprint {
            binds.push(Bind::Read(f.radius));
        }
        rec.dispatch(
            &self.pipeline,
            &binds,
            bytemuck::bytes_of(&push),
            [self.pipeline.groups_for(r), 1, 1],
        )
    }
}
