//! A NeRF-family radiance field on dense networks (presets `nerf`, `siren`,
//! `fourier`): position encoding (`kernels::fourier_encode`, or none) ->
//! trunk (`kernels::dense`) -> glue (`kernels::dense_field_glue`: density
//! and feature) -> `[feature | encoded direction]` -> colour network ->
//! RGB. Owns its parameters, their gradients, Adam's moments and the
//! per-sample scratch of one batch. Reads like the algorithm:
//! `record_forward`, `record_backward`, `record_adam`.

use crate::error::{Error, Result};
use crate::kernels::adam::Adam;
use crate::kernels::dense::DenseMlp;
use crate::kernels::dense_field_glue::DenseFieldGlue;
use crate::kernels::fourier_encode::FourierEncoding;
use crate::nerf::config::{DenseModelConfig, PositionEncoding, ScheduleConfig};
use crate::nerf::field::ParamGroup;
use crate::oracle::adam::AdamConfig;
use crate::rng::Rng;
use crate::vk::{Buffer, Context, Recorder};

/// Per-sample buffers for up to `capacity` samples.
pub struct DenseScratch {
    /// Encoded position `[S, P]` (unused with the identity encoding).
    pub encoded: Buffer,
    /// Encoded direction `[S, D]`.
    pub dir_encoded: Buffer,
    /// Trunk output `[S, 1 + F]`.
    pub trunk_out: Buffer,
    /// Colour network input `[S, F + D]`.
    pub color_in: Buffer,
    /// Density `[S]`.
    pub sigma: Buffer,
    /// Colour `[S, 3]`.
    pub rgb: Buffer,
    /// Loss gradient with respect to sigma `[S]` (from the compositor).
    pub d_sigma: Buffer,
    /// Loss gradient with respect to rgb `[S, 3]` (from the compositor).
    pub d_rgb: Buffer,
    d_color_in: Buffer,
    d_trunk_out: Buffer,
    /// Samples the buffers hold.
    pub capacity: u32,
}

/// The dense field: kernels, parameters and scratch.
pub struct DenseField {
    /// The configuration it was built from.
    pub config: DenseModelConfig,
    position: Option<FourierEncoding>,
    direction: FourierEncoding,
    trunk: DenseMlp,
    color: DenseMlp,
    glue: DenseFieldGlue,
    adam: Adam,
    /// Trunk parameters.
    pub trunk_params: ParamGroup,
    /// Colour-network parameters.
    pub color_params: ParamGroup,
    /// Scratch for one batch.
    pub scratch: DenseScratch,
}

impl DenseField {
    /// Builds the kernels, initialises the parameters from `seed` and
    /// allocates scratch for `capacity` samples.
    pub fn new(ctx: &Context, config: &DenseModelConfig, capacity: u32, seed: u64) -> Result<Self> {
        config.validate()?;
        let position = match &config.position_encoding {
            PositionEncoding::Identity => None,
            PositionEncoding::Fourier(f) => Some(FourierEncoding::new(ctx, f)?),
            PositionEncoding::Integrated(_) => {
                return Err(Error::Invalid(
                    "dense field: the integrated positional encoding (mip_nerf) is not wired \
                     into the dense field yet"
                        .into(),
                ))
            }
        };
        let direction = FourierEncoding::new(ctx, &config.direction_encoding)?;
        let mut trunk = DenseMlp::new(ctx, &config.trunk)?;
        trunk.reserve(ctx, capacity)?;
        let mut color = DenseMlp::new(ctx, &config.color)?;
        color.reserve(ctx, capacity)?;
        let glue = DenseFieldGlue::new(ctx, config.glue())?;
        let mut rng = Rng::new(seed);
        let trunk_params =
            ParamGroup::new(ctx, "trunk params", &config.trunk.init_params(&mut rng))?;
        let color_params =
            ParamGroup::new(ctx, "color params", &config.color.init_params(&mut rng))?;
        let s = capacity.max(1) as u64;
        let f = |name: &str, width: u32| ctx.create_buffer(name, 4 * s * width.max(1) as u64);
        let g = config.glue();
        let scratch = DenseScratch {
            encoded: f("dense encoded", config.position_encoding.n_output_dims())?,
            dir_encoded: f("dense dir encoded", g.n_dir)?,
            trunk_out: f("dense trunk out", 1 + g.n_feature)?,
            color_in: f("dense color in", g.n_feature + g.n_dir)?,
            sigma: f("dense sigma", 1)?,
            rgb: f("dense rgb", 3)?,
            d_sigma: f("dense d sigma", 1)?,
            d_rgb: f("dense d rgb", 3)?,
            d_color_in: f("dense d color in", g.n_feature + g.n_dir)?,
            d_trunk_out: f("dense d trunk out", 1 + g.n_feature)?,
            capacity,
        };
        Ok(DenseField {
            config: config.clone(),
            position,
            direction,
            trunk,
            color,
            glue,
            adam: Adam::new(ctx)?,
            trunk_params,
            color_params,
            scratch,
        })
    }

    /// The parameter groups with their checkpoint names (without a prefix).
    pub fn groups(&self) -> [(&'static str, &ParamGroup); 2] {
        [("trunk", &self.trunk_params), ("color", &self.color_params)]
    }

    fn check(&self, n: u32) -> Result<()> {
        if n > self.scratch.capacity {
            return Err(Error::Invalid(format!(
                "dense field: {n} samples, scratch holds {}",
                self.scratch.capacity
            )));
        }
        Ok(())
    }

    fn trunk_input<'a>(&'a self, positions: &'a Buffer) -> &'a Buffer {
        match self.position {
            Some(_) => &self.scratch.encoded,
            None => positions,
        }
    }

    /// Forward over `n` samples: `positions` `[n, 3]` in the box's
    /// `[0, 1]^3`, `dirs` `[n, 3]` unit; writes `sigma` and `rgb` in the
    /// scratch and keeps what the backward needs.
    pub fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        dirs: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.check(n)?;
        let s = &self.scratch;
        rec.begin_scope("encode (position, direction)")?;
        if let Some(p) = &self.position {
            p.record_forward(rec, positions, &s.encoded, n)?;
        }
        self.direction
            .record_forward(rec, dirs, &s.dir_encoded, n)?;
        rec.end_scope()?;
        rec.begin_scope("trunk MLP")?;
        self.trunk.record_forward(
            rec,
            self.trunk_input(positions),
            &self.trunk_params.values,
            &s.trunk_out,
            n,
        )?;
        rec.end_scope()?;
        rec.begin_scope("glue + colour MLP")?;
        self.glue
            .record_forward(rec, &s.trunk_out, &s.dir_encoded, &s.sigma, &s.color_in, n)?;
        self.color
            .record_forward(rec, &s.color_in, &self.color_params.values, &s.rgb, n)?;
        rec.end_scope()
    }

    /// Backward from `d_sigma` and `d_rgb` in the scratch into both
    /// parameter gradients (zeroed first), after [`DenseField::record_forward`]
    /// on the same samples.
    pub fn record_backward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        positions: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        self.check(n)?;
        let s = &self.scratch;
        rec.fill(&self.trunk_params.grads, 0);
        rec.fill(&self.color_params.grads, 0);
        rec.begin_scope("colour MLP backward + glue")?;
        self.color.record_backward(
            rec,
            &s.color_in,
            &self.color_params.values,
            &s.rgb,
            &s.d_rgb,
            Some(&s.d_color_in),
            &self.color_params.grads,
            n,
        )?;
        self.glue.record_backward(
            rec,
            &s.trunk_out,
            &s.d_sigma,
            &s.d_color_in,
            &s.d_trunk_out,
            n,
        )?;
        rec.end_scope()?;
        rec.begin_scope("trunk MLP backward")?;
        self.trunk.record_backward(
            rec,
            self.trunk_input(positions),
            &self.trunk_params.values,
            &s.trunk_out,
            &s.d_trunk_out,
            None,
            &self.trunk_params.grads,
            n,
        )?;
        rec.end_scope()
    }

    /// One Adam step (1-based) on both groups, the learning rate scaled by `schedule`.
    pub fn record_adam<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        optimizer: &AdamConfig,
        schedule: &ScheduleConfig,
        step: u32,
    ) -> Result<()> {
        let mut cfg = *optimizer;
        cfg.learning_rate *= schedule.factor(step.saturating_sub(1));
        for g in [&self.trunk_params, &self.color_params] {
            self.adam
                .record(rec, &cfg, step, 1.0, g.len, &g.values, &g.grads, &g.m, &g.v)?;
        }
        Ok(())
    }
}
