//! The Instant-NGP radiance field on the device: hash grid -> density MLP ->
//! (truncated exp, SH of the direction, optionally the image's appearance
//! code) -> colour MLP, with its parameters, gradients, Adam state and the
//! scratch buffers one batch of samples needs. Reads like the algorithm:
//! `record_forward` (encode, density MLP, glue, colour MLP),
//! `record_backward` (the same in reverse), `record_adam`.

use crate::codegen::mlp::GradVariant;
use crate::error::{Error, Result};
use crate::kernels::adam::Adam;
use crate::kernels::appearance::AppearanceKernels;
use crate::kernels::field_glue::{CodeBuffers, FieldGlue};
use crate::kernels::hash_encode::{HashEncoding, Mapping, TableGradVariant};
use crate::kernels::mlp::{FusedMlp, GradReduction};
use crate::kernels::mlp_fast::{GeneratedMlp, GradTuning, MlpBuffers};
use crate::kernels::scene_contract::SceneContract;
use crate::kernels::sh_encode::SphericalHarmonics;
use crate::kernels::BatchLayout;
use crate::nerf::config::ModelConfig;
use crate::nerf::deformation::Deformation;
use crate::nerf::stages;
use crate::oracle::adam::AdamConfig;
use crate::oracle::mlp::MlpConfig;
use crate::rng::Rng;
use crate::vk::{Buffer, Context, Recorder};

/// An MLP kernel family: the generated straight-line kernels on CPU devices
/// (lavapipe), the loop-based fused kernel elsewhere.
pub enum Network {
    /// `kernels::mlp_fast`.
    Generated(Box<GeneratedMlp>),
    /// `kernels::mlp`.
    Fused(Box<FusedMlp>),
}

impl Network {
    /// Whether [`Network::new`] builds the generated kernels on `ctx`'s device.
    fn generated_on(ctx: &Context) -> bool {
        ctx.info().device_type == "CPU"
    }

    /// `input`: the layout of the input it reads ([`BatchLayout::Quads`] only
    /// for the generated kernels). `deterministic`: the weight gradient summed
    /// from per-workgroup partials in a fixed order, not with float atomics
    /// ([`ModelConfig::deterministic`]).
    pub(crate) fn new(
        ctx: &Context,
        cfg: &MlpConfig,
        capacity: u32,
        input: BatchLayout,
        deterministic: bool,
    ) -> Result<Self> {
        if Self::generated_on(ctx) {
            let tuning = GradTuning::for_network(ctx, Some(cfg));
            let mut m = GeneratedMlp::with_input_layout(ctx, cfg, tuning, input)?;
            m.reserve(ctx, capacity)?;
            if deterministic {
                m.set_grad_variant(GradVariant::Partials)?;
            }
            Ok(Network::Generated(Box::new(m)))
        } else if input == BatchLayout::Rows {
            let mut m = FusedMlp::new(ctx, cfg)?;
            if deterministic {
                m.set_grad_reduction(ctx, GradReduction::Partials)?;
            }
            Ok(Network::Fused(Box::new(m)))
        } else {
            Err(Error::Invalid(format!(
                "field: the fused MLP reads its input in rows, not {input:?}"
            )))
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        weights: &'a Buffer,
        output: &'a Buffer,
        activations: Option<&'a Buffer>,
        n: u32,
    ) -> Result<()> {
        match (self, activations) {
            (Network::Generated(m), a) => m.record_forward(rec, input, weights, output, a, n),
            (Network::Fused(m), Some(a)) => m.record_forward(rec, input, weights, output, a, n),
            (Network::Fused(m), None) => m.record_inference(rec, input, weights, output, n),
        }
    }

    #[allow(clippy::too_many_arguments)]
    pub(crate) fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        input: &'a Buffer,
        weights: &'a Buffer,
        activations: &'a Buffer,
        output: &'a Buffer,
        d_output: &'a Buffer,
        d_input: &'a Buffer,
        d_weights: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        match self {
            Network::Generated(m) => m.record_backward(
                rec,
                input,
                weights,
                activations,
                output,
                d_output,
                d_input,
                d_weights,
                n,
            ),
            Network::Fused(m) => m.record_backward(
                rec,
                input,
                weights,
                activations,
                output,
                d_output,
                d_input,
                d_weights,
                n,
            ),
        }
    }
}

/// One parameter group: values, gradient, Adam moments.
pub struct ParamGroup {
    /// Parameter values, f32.
    pub values: Buffer,
    /// Their gradient (zeroed before each backward).
    pub grads: Buffer,
    /// Adam's first moment.
    pub m: Buffer,
    /// Adam's second moment.
    pub v: Buffer,
    /// Number of f32 values.
    pub len: u32,
}

impl ParamGroup {
    pub(crate) fn new(ctx: &Context, name: &str, init: &[f32]) -> Result<Self> {
        let bytes = 4 * init.len() as u64;
        Ok(ParamGroup {
            values: ctx.buffer_from(name, init)?,
            grads: ctx.create_buffer(&format!("{name} grads"), bytes)?,
            m: ctx.create_buffer(&format!("{name} adam m"), bytes)?,
            v: ctx.create_buffer(&format!("{name} adam v"), bytes)?,
            len: init.len() as u32,
        })
    }
}

/// Which appearance code each sample of a forward (or backward) gets.
#[derive(Debug, Clone, Copy)]
pub enum Appearance<'a> {
    /// None: only for a model without appearance codes.
    None,
    /// Training: every sample gets its ray's image's code, and the backward
    /// adds the codes' gradient. `rays`: `[n_rays]` (u32 offset, u32 count),
    /// the marcher's ranges of the samples; `pixel`: `[n_rays, 2]` u32
    /// (image, pixel), the ray batch's.
    Training {
        /// The marcher's per-ray `(offset, count)`.
        rays: &'a Buffer,
        /// The ray batch's per-ray `(image, pixel)`.
        pixel: &'a Buffer,
        /// Rays.
        n_rays: u32,
    },
    /// Every sample gets the mean code (row `images` of the table): novel
    /// views, the occupancy grid's density pass, the compaction's inference.
    /// A deformable model (`nerfies`) does not warp: the canonical field.
    Mean,
    /// Every sample belongs to training frame `k`: a deformable model warps
    /// it by frame `k`'s warp code (the scene as it was at that frame's
    /// instant); appearance codes are the mean, as for [`Appearance::Mean`].
    Frame(u32),
}

/// Per-image appearance codes: the table (a parameter group), each sample's
/// row of it, and the expand and backward kernels.
pub struct AppearanceCodes {
    kernels: AppearanceKernels,
    /// `[images + 1, dims]` f32: one code per training image, then their
    /// mean ([`Field::refresh_mean_code`]). Initialised to zero.
    pub codes: ParamGroup,
    /// `[capacity]` u32: each sample's row of `codes`.
    pub sample_image: Buffer,
    /// Training images.
    pub images: u32,
    /// Code width.
    pub dims: u32,
}

/// Per-sample buffers for up to `capacity` samples.
pub struct FieldScratch {
    /// Hash encoding [S, L*F], in [`Field::encoded_layout`].
    pub encoded: Buffer,
    /// Density MLP output [S, 16].
    pub density_out: Buffer,
    density_act: Buffer,
    /// SH of the direction [S, degree^2].
    pub sh: Buffer,
    /// Colour MLP input [S, n_sh + n_density + appearance dims].
    pub color_in: Buffer,
    color_act: Buffer,
    /// Density sigma [S].
    pub sigma: Buffer,
    /// Colour [S, 3].
    pub rgb: Buffer,
    /// Gradient of the loss with respect to sigma [S] (from the compositor).
    pub d_sigma: Buffer,
    /// Gradient with respect to rgb [S, 3] (from the compositor).
    pub d_rgb: Buffer,
    d_color_in: Buffer,
    d_density_out: Buffer,
    d_encoded: Buffer,
    /// Contracted positions [S, 3] (models with `contraction`), what the hash
    /// grid read in the last forward.
    contracted: Option<Buffer>,
    /// Each sample's footprint [S] f32 (models whose hash grid weights its
    /// levels by it, `encoding.footprint_weighting`, as `instant_ngp_mip`):
    /// the standard deviation of its Gaussian in the grid's units. The
    /// caller writes it before [`Field::record_forward`] (the trainer with
    /// [`crate::kernels::sample_footprint`] after each march; points without
    /// a cone with [`Field::record_point_footprint`]), and the backward reads
    /// the same values.
    pub footprint: Option<Buffer>,
    /// The loss's gradient with respect to the samples' positions [S, 3]
    /// (the march domain's [0, 1]^3), written by the backward of a model
    /// whose camera poses are refined (`pose_refinement`), for
    /// [`crate::kernels::pose_refine`].
    pub d_positions: Option<Buffer>,
    /// Samples the inference buffers hold (a forward without `train`, the
    /// density for the occupancy grid).
    pub capacity: u32,
    /// Samples a training forward and its backward take at most (the
    /// buffers only training needs: activations and gradients).
    pub train_capacity: u32,
}

/// The field: kernels, parameters and scratch.
pub struct Field {
    /// The configuration it was built from.
    pub config: ModelConfig,
    hash: HashEncoding,
    density: Network,
    sh: SphericalHarmonics,
    glue: FieldGlue,
    color: Network,
    adam: Adam,
    /// Mip-NeRF 360's contraction before the hash grid (unbounded scenes).
    contract: Option<SceneContract>,
    /// Hash table.
    pub table: ParamGroup,
    /// Density MLP weights.
    pub density_weights: ParamGroup,
    /// Colour MLP weights.
    pub color_weights: ParamGroup,
    /// Per-image appearance codes, where the model has them.
    pub appearance: Option<AppearanceCodes>,
    /// Nerfies' deformation field, where the model has one.
    pub deformation: Option<Deformation>,
    /// The canonical grid's coarse-to-fine footprint (f32 bits) the next
    /// training forward gives every sample (a deformable model with
    /// `canonical_window_steps`; 0: every level).
    canonical_footprint: std::sync::atomic::AtomicU32,
    /// Scratch for one batch.
    pub scratch: FieldScratch,
}

impl Field {
    /// Builds the kernels, initialises the parameters from `seed` and
    /// allocates scratch for `capacity` samples.
    pub fn new(ctx: &Context, config: &ModelConfig, capacity: u32, seed: u64) -> Result<Self> {
        Self::with_capacities(ctx, config, capacity, capacity, seed)
    }

    /// The layout of the encoding the hash forward writes and the density
    /// network reads: in quads where the lane-per-sample hash forward writes
    /// it and a generated MLP reads it (BatchLayout::Quads: 1.2-1.3x on the
    /// hash forward on lavapipe), else rows.
    fn encoded_layout_for(ctx: &Context, config: &ModelConfig) -> BatchLayout {
        if Network::generated_on(ctx)
            && Mapping::for_device(ctx, &config.encoding) == Mapping::LanePerSample
            && BatchLayout::Quads.supports(config.encoding.n_output_dims())
        {
            BatchLayout::Quads
        } else {
            BatchLayout::Rows
        }
    }

    /// The generated network kernels [`Field::precompile`] dispatches (0
    /// where the networks are not the generated ones).
    pub fn precompile_kernels(&self) -> usize {
        self.generated_networks()
            .iter()
            .map(|(m, _)| m.precompile_kernels())
            .sum()
    }

    /// The generated networks, the colour network (the biggest kernels)
    /// first, each with the buffers the field's dispatches bind.
    fn generated_networks(&self) -> Vec<(&GeneratedMlp, MlpBuffers<'_>)> {
        let s = &self.scratch;
        let mut out = Vec::new();
        if let Network::Generated(m) = &self.color {
            out.push((
                &**m,
                MlpBuffers {
                    input: &s.color_in,
                    weights: &self.color_weights.values,
                    output: &s.rgb,
                    activations: &s.color_act,
                    d_output: &s.d_rgb,
                    d_input: &s.d_color_in,
                    d_weights: &self.color_weights.grads,
                },
            ));
        }
        if let Network::Generated(m) = &self.density {
            out.push((
                &**m,
                MlpBuffers {
                    input: &s.encoded,
                    weights: &self.density_weights.values,
                    output: &s.density_out,
                    activations: &s.density_act,
                    d_output: &s.d_density_out,
                    d_input: &s.d_encoded,
                    d_weights: &self.density_weights.grads,
                },
            ));
        }
        if let Some(d) = self
            .deformation
            .as_ref()
            .and_then(|d| d.generated_network())
        {
            out.push(d);
        }
        out
    }

    /// Dispatches generated network kernel `j` (below
    /// [`Field::precompile_kernels`]) once on 8 samples of the scratch
    /// ([`GeneratedMlp::precompile`]): it writes only scratch and gradients,
    /// which every backward zeroes first.
    pub fn precompile(&self, ctx: &Context, j: usize) -> Result<()> {
        let mut j = j;
        for (m, b) in self.generated_networks() {
            if j < m.precompile_kernels() {
                return m.precompile(ctx, j, &b);
            }
            j -= m.precompile_kernels();
        }
        Err(Error::Invalid(format!(
            "field precompile: kernel {j} past the {} there are",
            self.precompile_kernels()
        )))
    }

    /// Compiles this field's generated network kernels (on CPU devices such
    /// as lavapipe, which compile each pipeline at its first dispatch: most
    /// of a training run's compile time is theirs) on `threads` threads: this
    /// one, dispatching on this field, and `threads - 1` more, each on a
    /// device of its own like `ctx`'s (without validation) with a field of
    /// the same configuration and capacities, so that every buffer has the
    /// size the compiled code is specialised to. They take the kernels from
    /// one list and dispatch each once ([`Field::precompile`]); Mesa's shader
    /// cache then serves what the other threads compiled to this field's
    /// pipelines at their first dispatch, so the threads only save time
    /// where that cache is on (Mesa's default). Returns the number of kernels
    /// dispatched. Where the first kernel comes from the cache in under half a
    /// second (a warm start), this thread dispatches the rest alone.
    pub fn precompile_parallel(&self, ctx: &Context, threads: usize) -> Result<usize> {
        let total = self.precompile_kernels();
        if total == 0 {
            return Ok(0);
        }
        use std::sync::atomic::{AtomicU8, AtomicUsize, Ordering};
        // Kernel 0 (the colour network's forward, one of the biggest) goes
        // first, on this thread: served from Mesa's cache in milliseconds, it
        // says the cache is warm, and the workers stop before building their
        // fields (seconds of pipeline creation that a warm start does not
        // need); compiled, it says they are worth it.
        const UNKNOWN: u8 = 0;
        const WARM: u8 = 1;
        const COLD: u8 = 2;
        let cache = AtomicU8::new(UNKNOWN);
        let next = AtomicUsize::new(1);
        let take = |field: &Field, ctx: &Context| -> Result<usize> {
            let mut done = 0;
            loop {
                let j = next.fetch_add(1, Ordering::Relaxed);
                if j >= total {
                    return Ok(done);
                }
                field.precompile(ctx, j)?;
                done += 1;
            }
        };
        let options = crate::vk::ContextOptions {
            validation: false,
            device: Some(ctx.info().index.to_string()),
            force_staging: false,
            limit_overrides: ctx.limit_overrides().cloned(),
        };
        let (capacity, train_capacity) = (self.scratch.capacity, self.scratch.train_capacity);
        std::thread::scope(|scope| {
            let workers: Vec<_> = (1..threads.max(1))
                .map(|_| {
                    scope.spawn(|| -> Result<usize> {
                        let ctx = Context::new(&options)?;
                        // Wait (at most a second) to hear whether the cache is warm.
                        let start = std::time::Instant::now();
                        while cache.load(Ordering::Acquire) == UNKNOWN
                            && start.elapsed().as_secs_f64() < 1.0
                        {
                            std::thread::sleep(std::time::Duration::from_millis(5));
                        }
                        if cache.load(Ordering::Acquire) == WARM {
                            return Ok(0);
                        }
                        let field = Field::with_capacities(
                            &ctx,
                            &self.config,
                            capacity,
                            train_capacity,
                            0,
                        )?;
                        take(&field, &ctx)
                    })
                })
                .collect();
            let start = std::time::Instant::now();
            let first = self.precompile(ctx, 0);
            let warm = start.elapsed().as_secs_f64() < 0.5;
            cache.store(if warm { WARM } else { COLD }, Ordering::Release);
            first?;
            let mut done = 1 + take(self, ctx)?;
            for w in workers {
                done += w
                    .join()
                    .map_err(|_| Error::Invalid("precompile: a worker thread panicked".into()))??;
            }
            Ok(done)
        })
    }

    /// [`Field::new`] with scratch for `capacity` samples of inference and
    /// `train_capacity` (at most `capacity`) of training: a trainer that
    /// compacts its samples evaluates several times more samples than it
    /// trains on, and only training keeps activations and gradients.
    pub fn with_capacities(
        ctx: &Context,
        config: &ModelConfig,
        capacity: u32,
        train_capacity: u32,
        seed: u64,
    ) -> Result<Self> {
        config.validate()?;
        let mapping = Mapping::for_device(ctx, &config.encoding);
        let encoded_layout = Self::encoded_layout_for(ctx, config);
        // A deformable model's canonical grid opens coarse-to-fine through
        // the footprint weighting (one footprint for every sample).
        // So does a model whose poses are refined (BARF's window).
        let window = config.coarse_to_fine_window();
        let encoding = crate::oracle::hash_encode::HashGridConfig {
            footprint_weighting: config.encoding.footprint_weighting || window,
            ..config.encoding
        };
        let hash = if config.deterministic {
            HashEncoding::deterministic(ctx, &encoding, encoded_layout)?
        } else {
            HashEncoding::with_output_layout(
                ctx,
                &encoding,
                TableGradVariant::for_device(ctx),
                mapping,
                encoded_layout,
            )?
        };
        let train_n = train_capacity.min(capacity);
        let det = config.deterministic;
        let density = Network::new(ctx, &config.network, train_n, encoded_layout, det)?;
        let color = Network::new(ctx, &config.rgb_network, train_n, BatchLayout::Rows, det)?;
        let sh = SphericalHarmonics::new(ctx, config.dir_encoding.degree)?;
        let n_sh = config.dir_encoding.degree.pow(2);
        let glue = FieldGlue::new(ctx, config.glue())?;
        let mut rng = Rng::new(seed);
        let table = ParamGroup::new(ctx, "hash table", &hash.init_params(&mut rng))?;
        let density_weights = ParamGroup::new(
            ctx,
            "density weights",
            &config.network.init_params(&mut rng),
        )?;
        let color_weights = ParamGroup::new(
            ctx,
            "color weights",
            &config.rgb_network.init_params(&mut rng),
        )?;
        let deformation = match config.deformation {
            Some(_) => Some(Deformation::new(
                ctx,
                config,
                capacity,
                train_capacity,
                &mut rng,
            )?),
            None => None,
        };
        let s = capacity as u64;
        let appearance = match config.appearance {
            Some(a) => Some(AppearanceCodes {
                kernels: AppearanceKernels::new(ctx, &config.glue())?,
                codes: ParamGroup::new(
                    ctx,
                    "appearance codes",
                    &vec![0.0; (a.images as usize + 1) * a.dims as usize],
                )?,
                sample_image: ctx.create_buffer("sample image", 4 * s)?,
                images: a.images,
                dims: a.dims,
            }),
            None => None,
        };
        let f = |name: &str, width: u64| ctx.create_buffer(name, 4 * s * width);
        // What only training needs: the activations and the gradients (but
        // d_sigma and d_rgb, which the compositor writes over every marched
        // sample's slot, at 16 bytes a sample).
        let t = train_capacity.min(capacity) as u64;
        let g = |name: &str, width: u64| ctx.create_buffer(name, 4 * t * width);
        let enc_w = config.encoding.n_output_dims() as u64;
        let dens_w = config.network.n_output as u64;
        let h_d = config.network.n_neurons as u64 * config.network.n_hidden_layers as u64;
        let h_c = config.rgb_network.n_neurons as u64 * config.rgb_network.n_hidden_layers as u64;
        let col_w = config.rgb_network.n_input as u64;
        let scratch = FieldScratch {
            encoded: f("encoded", enc_w)?,
            density_out: f("density out", dens_w)?,
            density_act: g("density activations", h_d)?,
            sh: f("sh", n_sh as u64)?,
            color_in: f("color in", col_w)?,
            color_act: g("color activations", h_c)?,
            sigma: f("sigma", 1)?,
            rgb: f("rgb", 3)?,
            d_sigma: f("d sigma", 1)?,
            d_rgb: f("d rgb", 3)?,
            d_color_in: g("d color in", col_w)?,
            d_density_out: g("d density out", dens_w)?,
            d_encoded: g("d encoded", enc_w)?,
            contracted: if config.contraction {
                Some(f("contracted positions", 3)?)
            } else {
                None
            },
            footprint: if encoding.footprint_weighting {
                Some(f("sample footprint", 1)?)
            } else {
                None
            },
            d_positions: if config.pose_refinement.is_some() {
                Some(g("d positions", 3)?)
            } else {
                None
            },
            capacity,
            train_capacity: t as u32,
        };
        Ok(Field {
            config: config.clone(),
            hash,
            density,
            sh,
            glue,
            color,
            adam: Adam::new(ctx)?,
            contract: if config.contraction {
                Some(SceneContract::new(
                    ctx,
                    config.sampling.cascades,
                    config.contraction_box,
                )?)
            } else {
                None
            },
            table,
            density_weights,
            color_weights,
            appearance,
            deformation,
            canonical_footprint: std::sync::atomic::AtomicU32::new(0),
            scratch,
        })
    }

    /// Layout of `scratch.encoded` (the gradient `d_encoded` is always rows).
    pub fn encoded_layout(&self) -> BatchLayout {
        self.hash.output_layout()
    }

    /// The parameter groups with their checkpoint names (`appearance_codes`
    /// last, where the model has them).
    pub fn groups(&self) -> Vec<(&'static str, &ParamGroup)> {
        let mut groups = vec![
            ("hash_table", &self.table),
            ("density_weights", &self.density_weights),
            ("color_weights", &self.color_weights),
        ];
        if let Some(d) = &self.deformation {
            groups.extend(d.groups());
        }
        if let Some(a) = &self.appearance {
            groups.push(("appearance_codes", &a.codes));
        }
        groups
    }

    /// Parameters over every group (what Adam steps).
    pub fn parameter_count(&self) -> u64 {
        self.groups().iter().map(|(_, g)| g.len as u64).sum()
    }

    /// Writes the mean of the training images' codes into the table's last
    /// row, the code novel views are rendered with (host side: the table is
    /// small). Nothing to do without codes.
    pub fn refresh_mean_code(&self, ctx: &Context) -> Result<()> {
        if let Some(a) = &self.appearance {
            let mut codes: Vec<f32> = ctx.download(&a.codes.values)?;
            crate::oracle::appearance::refresh_mean_code(&mut codes, a.dims as usize);
            ctx.upload(&a.codes.values, &codes)?;
        }
        Ok(())
    }

    /// Records what gives each of the `n` samples its code (the expand, or
    /// the mean row everywhere) and returns the glue's code buffers; `None`
    /// for a model without codes.
    fn record_codes<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        appearance: Appearance<'a>,
        n: u32,
    ) -> Result<Option<CodeBuffers<'a>>> {
        let Some(a) = &self.appearance else {
            return Ok(None);
        };
        match appearance {
            Appearance::None => {
                return Err(Error::Invalid(
                    "field: the model has appearance codes; pass Appearance::Training \
                     (training) or Appearance::Mean (novel views)"
                        .into(),
                ))
            }
            Appearance::Mean | Appearance::Frame(_) => rec.fill(&a.sample_image, a.images),
            Appearance::Training {
                rays,
                pixel,
                n_rays,
            } => {
                rec.begin_scope(stages::APPEARANCE_EXPAND)?;
                a.kernels
                    .record_expand(rec, rays, pixel, &a.sample_image, n_rays, n)?;
                rec.end_scope()?;
            }
        }
        Ok(Some(CodeBuffers {
            sample_image: &a.sample_image,
            codes: &a.codes.values,
        }))
    }

    /// `n` samples fit the scratch: the inference buffers, or with `train`
    /// also the training ones.
    fn check(&self, n: u32, train: bool) -> Result<()> {
        let (cap, what) = if train {
            (self.scratch.train_capacity, "training")
        } else {
            (self.scratch.capacity, "inference")
        };
        if n > cap {
            return Err(Error::Invalid(format!(
                "field: {n} samples, the {what} scratch holds {cap}"
            )));
        }
        Ok(())
    }

    /// The positions the hash grid reads: `positions` itself, or for a model
    /// with `contraction` their contraction into the scratch.
    fn record_contract<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        n: u32,
    ) -> Result<&'a Buffer> {
        match (&self.contract, &self.scratch.contracted) {
            (Some(c), Some(out)) => {
                c.record(rec, positions, out, n)?;
                Ok(out)
            }
            _ => Ok(positions),
        }
    }

    /// The positions the canonical field reads: `positions` itself, or for a
    /// deformable model warped by the samples' frames ([`Appearance`]: the
    /// training rays' images, one frame, or none for the canonical field).
    fn record_deform<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        appearance: Appearance<'a>,
        n: u32,
        train: bool,
    ) -> Result<&'a Buffer> {
        match &self.deformation {
            Some(d) if d.record_warp(rec, positions, appearance, n, train)? => Ok(&d.warped),
            _ => Ok(positions),
        }
    }

    /// Sets the training step (1-based) of the next forward and backward: a
    /// deformable model's coarse-to-fine window and regulariser draw.
    pub fn set_step(&self, step: u32) {
        let e = &self.config.encoding;
        let n_max = e.max_resolution();
        let n_min = e.base_resolution as f32;
        let sigma = if let Some(d) = &self.deformation {
            d.set_step(step);
            d.config.canonical_footprint(step, n_min, n_max)
        } else if let Some(p) = &self.config.pose_refinement {
            crate::config::coarse_to_fine_footprint(step, p.coarse_to_fine, n_min, n_max)
        } else {
            return;
        };
        self.canonical_footprint
            .store(sigma.to_bits(), std::sync::atomic::Ordering::Relaxed);
    }

    /// Writes the canonical grid's coarse-to-fine footprint into the first
    /// `n` samples' footprints (a deformable model with a canonical window;
    /// nothing otherwise, or where the trainer writes the cones' footprints).
    fn record_canonical_footprint<'a>(&'a self, rec: &mut Recorder<'a>) {
        let window = self.config.coarse_to_fine_window();
        if let (true, false, Some(f)) = (
            window,
            self.config.encoding.footprint_weighting,
            &self.scratch.footprint,
        ) {
            let bits = self
                .canonical_footprint
                .load(std::sync::atomic::Ordering::Relaxed);
            rec.fill(f, bits);
        }
    }

    /// Zeroes the first `n` samples' footprints ([`FieldScratch::footprint`]):
    /// points without a cone (a mesh's vertices), which a footprint-weighted
    /// grid then evaluates at every level, as the plain grid does. Nothing
    /// to do for a plain grid.
    pub fn record_point_footprint<'a>(&'a self, rec: &mut Recorder<'a>, n: u32) -> Result<()> {
        self.check(n, false)?;
        if let Some(f) = &self.scratch.footprint {
            rec.fill(f, 0);
        }
        Ok(())
    }

    /// Density only (for the occupancy grid): `positions` [n, 3] in the box's
    /// [0,1]^3 -> `sigma` in the scratch (uses the SH slot as zeros, and the
    /// mean appearance code). A footprint-weighted grid is evaluated at
    /// points (footprint 0, every level: the occupancy grid bounds the
    /// density of the finest detail).
    pub fn record_density<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.record_density_at(rec, positions, Appearance::Mean, n)
    }

    /// [`Field::record_density`] of the scene at `frame`'s instant
    /// ([`Appearance::Frame`]): a deformable model warps the points first
    /// (the occupancy grid of a moving scene, in the space rays march
    /// through); others ignore it.
    pub fn record_density_at<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        frame: Appearance<'a>,
        n: u32,
    ) -> Result<()> {
        self.check(n, false)?;
        self.record_point_footprint(rec, n)?;
        let s = &self.scratch;
        let positions = self.record_deform(rec, positions, frame, n, false)?;
        let positions = self.record_contract(rec, positions, n)?;
        self.hash.record_forward_footprint(
            rec,
            positions,
            s.footprint.as_ref(),
            &self.table.values,
            &s.encoded,
            n,
        )?;
        self.density.record_forward(
            rec,
            &s.encoded,
            &self.density_weights.values,
            &s.density_out,
            None,
            n,
        )?;
        let codes = self.record_codes(rec, Appearance::Mean, n)?;
        self.glue
            .record_forward(rec, &s.density_out, &s.sh, &s.sigma, &s.color_in, codes, n)
    }

    /// Forward over `n` samples: `positions` [n, 3] in [0,1]^3, `dirs` [n, 3]
    /// unit, each sample's appearance code by `appearance` (ignored by a
    /// model without codes, which may take any); writes `sigma` and `rgb` in
    /// the scratch. `train` keeps what the backward needs. A
    /// footprint-weighted grid reads the samples' footprints from
    /// [`FieldScratch::footprint`], which the caller has written.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        dirs: &'a Buffer,
        appearance: Appearance<'a>,
        n: u32,
        train: bool,
    ) -> Result<()> {
        self.check(n, train)?;
        let s = &self.scratch;
        let codes = self.record_codes(rec, appearance, n)?;
        self.record_canonical_footprint(rec);
        let positions = self.record_deform(rec, positions, appearance, n, train)?;
        rec.begin_scope(stages::ENCODE_HASH)?;
        let positions = self.record_contract(rec, positions, n)?;
        self.hash.record_forward_footprint(
            rec,
            positions,
            s.footprint.as_ref(),
            &self.table.values,
            &s.encoded,
            n,
        )?;
        rec.end_scope()?;
        rec.begin_scope(stages::DENSITY_MLP)?;
        let dact = train.then_some(&s.density_act);
        self.density.record_forward(
            rec,
            &s.encoded,
            &self.density_weights.values,
            &s.density_out,
            dact,
            n,
        )?;
        rec.end_scope()?;
        rec.begin_scope(stages::ENCODE_SH_GLUE)?;
        self.sh.record_forward(rec, dirs, &s.sh, n)?;
        self.glue
            .record_forward(rec, &s.density_out, &s.sh, &s.sigma, &s.color_in, codes, n)?;
        rec.end_scope()?;
        rec.begin_scope(stages::COLOR_MLP)?;
        let cact = train.then_some(&s.color_act);
        self.color.record_forward(
            rec,
            &s.color_in,
            &self.color_weights.values,
            &s.rgb,
            cact,
            n,
        )?;
        rec.end_scope()
    }

    /// Backward from `d_sigma` and `d_rgb` in the scratch into the parameter
    /// gradients (zeroed first). With [`Appearance::Training`] (the forward's
    /// rays) a model with codes adds their gradient too; otherwise it stays
    /// zero.
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        appearance: Appearance<'a>,
        n: u32,
    ) -> Result<()> {
        self.check(n, true)?;
        let s = &self.scratch;
        rec.fill(&self.color_weights.grads, 0);
        rec.fill(&self.density_weights.grads, 0);
        rec.fill(&self.table.grads, 0);
        if let Some(a) = &self.appearance {
            rec.fill(&a.codes.grads, 0);
        }
        if let Some(d) = &self.deformation {
            d.record_zero_grads(rec);
        }
        rec.begin_scope(stages::COLOR_MLP_BACKWARD)?;
        self.color.record_backward(
            rec,
            &s.color_in,
            &self.color_weights.values,
            &s.color_act,
            &s.rgb,
            &s.d_rgb,
            &s.d_color_in,
            &self.color_weights.grads,
            n,
        )?;
        rec.end_scope()?;
        if let (
            Some(a),
            Appearance::Training {
                rays,
                pixel,
                n_rays,
            },
        ) = (&self.appearance, appearance)
        {
            rec.begin_scope(stages::APPEARANCE_BACKWARD)?;
            a.kernels.record_backward(
                rec,
                rays,
                pixel,
                &s.d_color_in,
                &a.codes.grads,
                n_rays,
                n,
            )?;
            rec.end_scope()?;
        }
        rec.begin_scope(stages::DENSITY_MLP_BACKWARD)?;
        self.glue.record_backward(
            rec,
            &s.density_out,
            &s.d_sigma,
            &s.d_color_in,
            &s.d_density_out,
            None,
            n,
        )?;
        self.density.record_backward(
            rec,
            &s.encoded,
            &self.density_weights.values,
            &s.density_act,
            &s.density_out,
            &s.d_density_out,
            &s.d_encoded,
            &self.density_weights.grads,
            n,
        )?;
        rec.end_scope()?;
        rec.begin_scope(stages::ENCODE_HASH_BACKWARD)?;
        // The positions the forward's hash grid read: warped ones for a
        // deformable model's training rays, contracted ones where the model
        // contracts (the forward of this batch wrote them).
        let warped = match (&self.deformation, appearance) {
            (Some(d), Appearance::Training { .. }) => Some(d),
            _ => None,
        };
        let read = match warped {
            Some(d) => &d.warped,
            None => s.contracted.as_ref().unwrap_or(positions),
        };
        self.hash.record_backward_table_footprint(
            rec,
            read,
            s.footprint.as_ref(),
            &s.d_encoded,
            &self.table.grads,
            n,
        )?;
        let d_positions = match warped {
            Some(d) => Some(&d.d_warped),
            None => s.d_positions.as_ref(),
        };
        if let Some(d_positions) = d_positions {
            self.hash.record_backward_position_footprint(
                rec,
                read,
                s.footprint.as_ref(),
                &self.table.values,
                &s.d_encoded,
                d_positions,
                n,
            )?;
        }
        rec.end_scope()?;
        if let Some(d) = warped {
            d.record_backward(rec, positions, n)?;
            d.record_regularisers(rec, positions, n)?;
        }
        Ok(())
    }

    /// One Adam step (1-based) on every parameter group, the learning rate
    /// scaled by the schedule. As tiny-cuda-nn's Adam: the MLP weights get
    /// the L2 term; the hash table gets none, and its entries with a zero
    /// gradient (no sample touched them this step) are left alone, value and
    /// moments, instead of being moved by stale momentum or pulled to zero by
    /// the L2 term alone. The appearance codes get the dense step without
    /// L2 (every image has rays in almost every batch; the mean row's
    /// gradient is always zero, so its moments stay zero and it does not move).
    pub fn record_adam<'a>(&'a self, rec: &mut Recorder<'a>, step: u32) -> Result<()> {
        let mut cfg = self.config.optimizer;
        cfg.learning_rate *= self.config.schedule.factor(step.saturating_sub(1));
        let table_cfg = AdamConfig { l2_reg: 0.0, ..cfg };
        let t = &self.table;
        self.adam.record_sparse(
            rec, &table_cfg, step, 1.0, t.len, &t.values, &t.grads, &t.m, &t.v,
        )?;
        for g in [&self.density_weights, &self.color_weights] {
            self.adam
                .record(rec, &cfg, step, 1.0, g.len, &g.values, &g.grads, &g.m, &g.v)?;
        }
        if let Some(a) = &self.appearance {
            let g = &a.codes;
            self.adam.record(
                rec, &table_cfg, step, 1.0, g.len, &g.values, &g.grads, &g.m, &g.v,
            )?;
        }
        if let Some(d) = &self.deformation {
            // Nerfies' rate, under the same schedule.
            let rate = d.config.learning_rate * self.config.schedule.factor(step.saturating_sub(1));
            let (w, c) = (
                AdamConfig {
                    learning_rate: rate,
                    ..cfg
                },
                AdamConfig {
                    learning_rate: rate,
                    ..table_cfg
                },
            );
            d.record_adam(rec, &self.adam, &w, &c, step)?;
        }
        Ok(())
    }
}
