//! Nerfies' deformation field on the device (Park et al. 2021, section 3):
//! each training image's warp code and each sample's position, encoded with
//! the coarse-to-fine window, go through the deformation MLP, whose output
//! (an SE(3) screw, or a translation) moves the sample into the canonical
//! field, the hash grid. The elastic and background regularisers run on a
//! batch of their own each step, through the same network.
//!
//! A step of a deformable field, inside [`super::field::Field`]:
//! - forward: [`Deformation::record_warp`] (each sample's image, encode,
//!   MLP, warp) -> the hash grid reads [`Deformation::warped`];
//! - backward: the hash grid's position gradient into
//!   [`Deformation::d_warped`], [`Deformation::record_backward`] (warp,
//!   MLP, codes), then [`Deformation::record_regularisers`] (probes, their
//!   forward, the two losses, their backward), all accumulating into the
//!   same gradients; [`Deformation::record_adam`].

use std::sync::atomic::{AtomicU32, Ordering};

use crate::error::{Error, Result};
use crate::kernels::adam::Adam;
use crate::kernels::appearance::AppearanceKernels;
use crate::kernels::background_loss::BackgroundLoss;
use crate::kernels::deform_encode::DeformEncode;
use crate::kernels::deform_probe::DeformProbe;
use crate::kernels::elastic_loss::ElasticLoss;
use crate::kernels::se3_warp::Se3Warp;
use crate::kernels::BatchLayout;
use crate::nerf::config::{time_code, DeformationConfig, ModelConfig, WarpCodes};
use crate::nerf::field::{Appearance, Network, ParamGroup};
use crate::nerf::stages;
use crate::oracle::adam::AdamConfig;
use crate::rng::Rng;
use crate::vk::{Buffer, Context, Recorder};

/// Nerfies' initialisation of the warp's output layer: `U(-1e-4, 1e-4)`,
/// so that training starts from (almost) the identity warp.
pub const OUTPUT_INIT_BOUND: f32 = 1e-4;

/// The deformation field: kernels, parameters and scratch.
pub struct Deformation {
    /// Its configuration.
    pub config: DeformationConfig,
    encode: DeformEncode,
    network: Network,
    warp: Se3Warp,
    elastic: ElasticLoss,
    background: BackgroundLoss,
    probe: DeformProbe,
    expand: AppearanceKernels,
    /// Deformation MLP weights.
    pub weights: ParamGroup,
    /// `[images, code_dims]` f32: a warp code per training image (learned:
    /// zero at first, as Nerfies' embeddings start near zero, so the warp
    /// starts as the same for every image; [`WarpCodes::Time`]: fixed,
    /// [`Deformation::set_time_codes`]).
    pub codes: ParamGroup,
    /// `[capacity]` u32: each sample's row of `codes`.
    pub sample_image: Buffer,
    /// `[capacity, width]` f32: the MLP's input (the regularisers' batch
    /// reuses it after the samples' backward).
    input: Buffer,
    /// `[train_capacity, hidden]` f32: the MLP's activations (training).
    act: Buffer,
    /// `[capacity, n_params]` f32: the MLP's output.
    out: Buffer,
    /// `[capacity, 3]` f32: the warped positions, what the hash grid reads.
    pub warped: Buffer,
    /// `[train_capacity, 3]` f32: the loss's gradient with respect to
    /// `warped` (the hash grid's position backward writes it).
    pub d_warped: Buffer,
    d_out: Buffer,
    d_input: Buffer,
    /// The regularisers' points `[probes * 4 + background, 3]` and images.
    reg_points: Buffer,
    reg_image: Buffer,
    /// `[probes]` f32: each elastic probe's loss (weighted) of the last step.
    pub elastic_loss: Buffer,
    /// `[background points]` f32: each static point's background loss
    /// (weighted) of the last step.
    pub background_loss: Buffer,
    /// Static points in the field's `[0, 1]^3` (the background loss's
    /// pool), with their count; `None` until [`Deformation::set_static_points`].
    pool: Option<(Buffer, u32)>,
    /// The window's alpha for the next forward (f32 bits: the field is
    /// shared with the precompile threads).
    alpha: AtomicU32,
    /// Seed of the next regulariser batch.
    seed: AtomicU32,
    capacity: u32,
    train_capacity: u32,
}

impl Deformation {
    /// Rows of the regularisers' batch: 4 per elastic probe, then the
    /// background points.
    fn reg_rows(c: &DeformationConfig) -> u32 {
        4 * c.elastic_probes + c.background_points
    }

    /// Builds the kernels, initialises the network from `rng` (its output
    /// layer at [`OUTPUT_INIT_BOUND`]) and allocates scratch for `capacity`
    /// samples of inference and `train_capacity` of training.
    pub fn new(
        ctx: &Context,
        model: &ModelConfig,
        capacity: u32,
        train_capacity: u32,
        rng: &mut Rng,
    ) -> Result<Self> {
        let config = model.deformation.ok_or_else(|| {
            Error::Invalid("deformation: the model has no deformation config".into())
        })?;
        config.validate()?;
        let reg = Self::reg_rows(&config);
        // The regularisers' batch reuses the training scratch.
        let train_capacity = train_capacity.min(capacity).max(reg);
        let capacity = capacity.max(train_capacity);
        let net = &config.network;
        let network = Network::new(
            ctx,
            net,
            train_capacity,
            BatchLayout::Rows,
            model.deterministic,
        )?;
        let mut init = net.init_params(rng);
        let last = net.layer_offset(net.n_layers() - 1);
        let bound = {
            let (rows, cols) = net.layer_shape(net.n_layers() - 1);
            (6.0 / (rows + cols) as f32).sqrt()
        };
        for w in &mut init[last..] {
            *w *= OUTPUT_INIT_BOUND / bound;
        }
        let width = config.encoding.width() as u64;
        let n_out = net.n_output as u64;
        let hidden = net.n_neurons as u64 * net.n_hidden_layers as u64;
        let (c, t) = (capacity as u64, train_capacity as u64);
        Ok(Deformation {
            encode: DeformEncode::new(ctx, &config.encoding)?,
            network,
            warp: Se3Warp::new(ctx, config.mode)?,
            elastic: ElasticLoss::new(ctx)?,
            background: BackgroundLoss::new(ctx)?,
            probe: DeformProbe::new(ctx)?,
            // Only the expand is used (each sample's image); its backward,
            // which needs a code width, never runs.
            expand: AppearanceKernels::new(
                ctx,
                &crate::oracle::field_glue::GlueConfig {
                    n_appearance: config.encoding.code_dims.max(1),
                    ..model.glue()
                },
            )?,
            weights: ParamGroup::new(ctx, "deformation weights", &init)?,
            codes: ParamGroup::new(
                ctx,
                "warp codes",
                &vec![0.0; config.images as usize * config.encoding.code_dims as usize],
            )?,
            sample_image: ctx.create_buffer("warp sample image", 4 * c)?,
            input: ctx.create_buffer("deformation input", 4 * c * width)?,
            act: ctx.create_buffer("deformation activations", 4 * t * hidden)?,
            out: ctx.create_buffer("deformation out", 4 * c * n_out)?,
            warped: ctx.create_buffer("warped positions", 12 * c)?,
            d_warped: ctx.create_buffer("d warped", 12 * t)?,
            d_out: ctx.create_buffer("d deformation out", 4 * t * n_out)?,
            d_input: ctx.create_buffer("d deformation input", 4 * t * width)?,
            reg_points: ctx.create_buffer("regulariser points", 12 * reg.max(1) as u64)?,
            reg_image: ctx.create_buffer("regulariser images", 4 * reg.max(1) as u64)?,
            elastic_loss: ctx
                .create_buffer("elastic loss", 4 * config.elastic_probes.max(1) as u64)?,
            background_loss: ctx.create_buffer(
                "background loss",
                4 * config.background_points.max(1) as u64,
            )?,
            pool: None,
            alpha: AtomicU32::new(config.alpha(1).to_bits()),
            seed: AtomicU32::new(0),
            config,
            capacity,
            train_capacity,
        })
    }

    /// Uploads the static points the background loss holds still, in the
    /// field's `[0, 1]^3` (an empty slice: no background loss).
    pub fn set_static_points(&mut self, ctx: &Context, points: &[[f32; 3]]) -> Result<()> {
        self.pool = if points.is_empty() {
            None
        } else {
            let flat: Vec<f32> = points.iter().flatten().copied().collect();
            Some((
                ctx.buffer_from("static points", &flat)?,
                points.len() as u32,
            ))
        };
        Ok(())
    }

    /// The codes of [`WarpCodes::Time`]: row `w` is [`time_code`] of
    /// `times[w]`, the capture time of the frames of warp id `w`. Called
    /// once a trainer is built (a checkpoint's restore then overwrites them
    /// with the same values).
    pub fn set_time_codes(&self, ctx: &Context, times: &[f32]) -> Result<()> {
        let (rows, dims) = (self.config.images, self.config.encoding.code_dims);
        if times.len() != rows as usize {
            return Err(Error::Invalid(format!(
                "deformation: {} times for {rows} warp codes",
                times.len()
            )));
        }
        let codes: Vec<f32> = times.iter().flat_map(|&t| time_code(t, dims)).collect();
        ctx.upload(&self.codes.values, &codes)
    }

    /// Sets the step (1-based) the next forward and backward belong to: the
    /// window's alpha and the regularisers' seed.
    pub fn set_step(&self, step: u32) {
        self.alpha
            .store(self.config.alpha(step).to_bits(), Ordering::Relaxed);
        self.seed
            .store(step.wrapping_mul(0x9E37_79B9), Ordering::Relaxed);
    }

    /// The window's alpha the next forward uses.
    pub fn alpha(&self) -> f32 {
        f32::from_bits(self.alpha.load(Ordering::Relaxed))
    }

    /// The parameter groups with their checkpoint names.
    pub fn groups(&self) -> [(&'static str, &ParamGroup); 2] {
        [
            ("deformation_weights", &self.weights),
            ("warp_codes", &self.codes),
        ]
    }

    /// Writes each of the `n` samples' image (row of `codes`) by
    /// `appearance` (the training rays' images, or one frame for every
    /// sample) and warps the first `n` of `positions` (`[n, 3]` in
    /// `[0, 1]^3`) into [`Deformation::warped`]; `train` keeps what the
    /// backward needs. Returns false, recording nothing, where the samples
    /// are not warped ([`Appearance::Mean`] or [`Appearance::None`]: the
    /// canonical field).
    pub fn record_warp<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        appearance: Appearance<'a>,
        n: u32,
        train: bool,
    ) -> Result<bool> {
        let cap = if train {
            self.train_capacity
        } else {
            self.capacity
        };
        if n > cap {
            return Err(Error::Invalid(format!(
                "deformation: {n} samples, the scratch holds {cap}"
            )));
        }
        if matches!(appearance, Appearance::None | Appearance::Mean) {
            return Ok(false);
        }
        rec.begin_scope(stages::DEFORMATION)?;
        match appearance {
            Appearance::Frame(k) => {
                if k >= self.config.images {
                    return Err(Error::Invalid(format!(
                        "deformation: frame {k} asked for; the model has warp codes for {} \
                         training frames (0 to {})",
                        self.config.images,
                        self.config.images - 1
                    )));
                }
                rec.fill(&self.sample_image, k);
            }
            Appearance::Training {
                rays,
                pixel,
                n_rays,
            } => self
                .expand
                .record_expand(rec, rays, pixel, &self.sample_image, n_rays, n)?,
            Appearance::None | Appearance::Mean => {}
        }
        self.record_network(rec, positions, &self.sample_image, n, train)?;
        rec.end_scope()?;
        Ok(true)
    }

    /// Encode, MLP, warp over `n` points with their images.
    fn record_network<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        points: &'a Buffer,
        image: &'a Buffer,
        n: u32,
        train: bool,
    ) -> Result<()> {
        self.encode.record_forward(
            rec,
            points,
            image,
            &self.codes.values,
            self.alpha(),
            &self.input,
            n,
        )?;
        self.network.record_forward(
            rec,
            &self.input,
            &self.weights.values,
            &self.out,
            train.then_some(&self.act),
            n,
        )?;
        self.warp.record_forward(
            rec,
            points,
            &self.out,
            self.config.network.n_output,
            &self.warped,
            n,
        )
    }

    /// The backward of the last [`Deformation::record_network`] from
    /// `d_warped` into the weights' and codes' gradients (accumulated).
    fn record_network_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        points: &'a Buffer,
        image: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.warp.record_backward(
            rec,
            points,
            &self.out,
            self.config.network.n_output,
            &self.d_warped,
            &self.d_out,
            n,
        )?;
        self.network.record_backward(
            rec,
            &self.input,
            &self.weights.values,
            &self.act,
            &self.out,
            &self.d_out,
            &self.d_input,
            &self.weights.grads,
            n,
        )?;
        if self.config.codes == WarpCodes::Time {
            // Fixed codes: nothing to learn.
            return Ok(());
        }
        self.encode
            .record_backward_codes(rec, &self.d_input, image, &self.codes.grads, n)
    }

    /// Zeroes the gradients (before a backward).
    pub fn record_zero_grads<'a>(&'a self, rec: &mut Recorder<'a>) {
        rec.fill(&self.weights.grads, 0);
        rec.fill(&self.codes.grads, 0);
    }

    /// The samples' backward: from [`Deformation::d_warped`] (the hash grid's
    /// position gradient of the last training forward over `n` samples of
    /// `positions`) into the weights' and codes' gradients.
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        if n > self.train_capacity {
            return Err(Error::Invalid(format!(
                "deformation: {n} samples, the training scratch holds {}",
                self.train_capacity
            )));
        }
        rec.begin_scope(stages::DEFORMATION_BACKWARD)?;
        self.record_network_backward(rec, positions, &self.sample_image, n)?;
        rec.end_scope()
    }

    /// The regularisers, after [`Deformation::record_backward`] (they reuse
    /// its scratch): elastic probes at `n` training samples of `positions`
    /// (with their images, [`Deformation::sample_image`]) and static points
    /// at random training images; their losses into
    /// [`Deformation::elastic_loss`] and [`Deformation::background_loss`] and
    /// their gradients added to the weights'
    /// and codes'. Each loss is a mean over its points times its weight.
    pub fn record_regularisers<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let c = &self.config;
        let probes = if c.elastic_weight > 0.0 && n > 0 {
            c.elastic_probes
        } else {
            0
        };
        let (pool, pool_len, statics) = match (&self.pool, c.background_weight > 0.0) {
            (Some((p, len)), true) => (Some(p), *len, c.background_points),
            _ => (None, 0, 0),
        };
        let rows = 4 * probes + statics;
        if rows == 0 {
            return Ok(());
        }
        rec.begin_scope(stages::DEFORMATION_REGULARISERS)?;
        self.probe.record(
            rec,
            positions,
            &self.sample_image,
            n,
            probes,
            c.elastic_step,
            // Without static points nothing reads the pool: bind the samples.
            pool.unwrap_or(positions),
            pool_len,
            statics,
            c.images,
            self.seed.load(Ordering::Relaxed),
            &self.reg_points,
            &self.reg_image,
        )?;
        self.record_network(rec, &self.reg_points, &self.reg_image, rows, true)?;
        if probes > 0 {
            self.elastic.record(
                rec,
                &self.warped,
                0,
                probes,
                c.elastic_step,
                c.elastic_scale,
                c.elastic_weight / probes as f32,
                &self.elastic_loss,
                &self.d_warped,
            )?;
        }
        if statics > 0 {
            self.background.record(
                rec,
                &self.reg_points,
                &self.warped,
                4 * probes,
                statics,
                c.background_scale,
                c.background_weight / statics as f32,
                &self.background_loss,
                &self.d_warped,
            )?;
        }
        self.record_network_backward(rec, &self.reg_points, &self.reg_image, rows)?;
        rec.end_scope()
    }

    /// Adam on the weights (with the MLPs' L2 term, `cfg`) and the codes
    /// (`codes_cfg`, without).
    pub fn record_adam<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        adam: &'a Adam,
        cfg: &AdamConfig,
        codes_cfg: &AdamConfig,
        step: u32,
    ) -> Result<()> {
        let w = &self.weights;
        adam.record(rec, cfg, step, 1.0, w.len, &w.values, &w.grads, &w.m, &w.v)?;
        if self.config.codes == WarpCodes::Time {
            return Ok(());
        }
        let g = &self.codes;
        adam.record(
            rec, codes_cfg, step, 1.0, g.len, &g.values, &g.grads, &g.m, &g.v,
        )
    }

    /// The generated network with the buffers its dispatches bind (for
    /// the field's parallel precompile), where it is a generated one.
    pub(crate) fn generated_network(
        &self,
    ) -> Option<(
        &crate::kernels::mlp_fast::GeneratedMlp,
        crate::kernels::mlp_fast::MlpBuffers<'_>,
    )> {
        match &self.network {
            Network::Generated(m) => Some((
                &**m,
                crate::kernels::mlp_fast::MlpBuffers {
                    input: &self.input,
                    weights: &self.weights.values,
                    output: &self.out,
                    activations: &self.act,
                    d_output: &self.d_out,
                    d_input: &self.d_input,
                    d_weights: &self.weights.grads,
                },
            )),
            Network::Fused(_) => None,
        }
    }
}
