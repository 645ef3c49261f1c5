//! Model configuration: a serde struct with tiny-cuda-nn's / instant-ngp's key
//! names (`encoding`, `network`, `rgb_network`, `dir_encoding`, `optimizer`),
//! presets as functions, stored inside every checkpoint.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::oracle::adam::AdamConfig;
use crate::oracle::background_loss::NERFIES_BACKGROUND_SCALE;
pub use crate::oracle::deform_encode::DeformEncodeConfig;
use crate::oracle::dense::{DenseActivation, DenseConfig};
use crate::oracle::dense_field_glue::{DenseGlueConfig, SigmaActivation};
use crate::oracle::elastic_loss::NERFIES_ELASTIC_SCALE;
use crate::oracle::fourier_encode::FourierConfig;
use crate::oracle::hash_encode::HashGridConfig;
pub use crate::oracle::hierarchical::HierarchicalMode;
use crate::oracle::mlp::{MlpConfig, OutputActivation};
pub use crate::oracle::se3_warp::WarpMode;

pub mod sizing;
pub use sizing::{SceneStats, SizeRequest, Sizing, TableSize};

/// How a dense field encodes its input position (in the box's `[0, 1]^3`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PositionEncoding {
    /// The position itself (SIREN: its sines do the encoding).
    Identity,
    /// A Fourier-feature encoding: NeRF's frequencies or Gaussian features.
    Fourier(FourierConfig),
    /// Mip-NeRF's integrated positional encoding (Barron et al. 2021, eq.
    /// 14; [`crate::oracle::ipe_encode`]): the same rows `B` read with the
    /// diagonal variance of each sample's conical-frustum Gaussian
    /// ([`crate::oracle::conical_frustum`], in the box's normalised
    /// coordinates): `sin(B mu) exp(-B^2 var / 2)`, `cos(...)` likewise, in
    /// [`PositionEncoding::Fourier`]'s columns. No identity (refused by
    /// validation), so the width is `2 m`; with
    /// [`FourierConfig::positional`] and `var = 0` it is NeRF's positional
    /// encoding without the identity. Mip-NeRF uses `L = 16`.
    Integrated(FourierConfig),
}

impl PositionEncoding {
    /// Output width.
    pub fn n_output_dims(&self) -> u32 {
        match self {
            PositionEncoding::Identity => 3,
            PositionEncoding::Fourier(f) => f.n_output_dims() as u32,
            PositionEncoding::Integrated(f) => 2 * f.n_features() as u32,
        }
    }
}

/// The size of a dense preset: trunk width and depth, colour-network width,
/// samples per ray and rays per batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DenseShape {
    /// Trunk width (and feature width).
    pub width: u32,
    /// Trunk hidden layers.
    pub depth: u32,
    /// Colour network's hidden width.
    pub color_width: u32,
    /// Stratified samples per ray.
    pub coarse_samples: u32,
    /// Importance samples per ray (0: coarse only).
    pub fine_samples: u32,
    /// Rays per training batch.
    pub rays_per_batch: u32,
}

impl DenseShape {
    fn model(
        &self,
        position_encoding: PositionEncoding,
        direction_encoding: FourierConfig,
        trunk: DenseConfig,
        color: DenseConfig,
    ) -> DenseModelConfig {
        DenseModelConfig {
            position_encoding,
            direction_encoding,
            trunk,
            color,
            sigma_activation: SigmaActivation::Softplus,
            coarse_samples: self.coarse_samples,
            fine_samples: self.fine_samples,
            rays_per_batch: self.rays_per_batch,
            hierarchical: HierarchicalMode::Nerf,
            shared_network: false,
            coarse_loss_weight: 1.0,
        }
    }
}

/// A NeRF-family model on dense networks (presets `nerf`, `siren`,
/// `fourier`): encoded position -> trunk -> `[raw density | feature]`;
/// `[feature | encoded direction]` -> colour network -> RGB. Samples are
/// stratified between the ray's entry and exit of the scene box, then, with
/// `fine_samples > 0`, drawn again from the coarse network's weights for a
/// second (fine) network of the same shape, both trained on the image loss
/// (NeRF's hierarchical sampling).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DenseModelConfig {
    /// Position encoding.
    pub position_encoding: PositionEncoding,
    /// Direction encoding (NeRF: frequencies, L = 4, with the direction).
    pub direction_encoding: FourierConfig,
    /// Trunk: encoded position -> `1 + feature` (its last layer linear).
    pub trunk: DenseConfig,
    /// Colour network: `[feature | encoded direction]` -> 3 (sigmoid).
    pub color: DenseConfig,
    /// How the raw density becomes a density.
    pub sigma_activation: SigmaActivation,
    /// Stratified (coarse) samples per ray.
    pub coarse_samples: u32,
    /// Importance (fine) samples per ray; 0 trains the coarse network alone.
    pub fine_samples: u32,
    /// Rays per training batch.
    pub rays_per_batch: u32,
    /// How the two passes sample (`kernels::hierarchical`): NeRF's points,
    /// the fine pass merged with the coarse one (the default, and what
    /// checkpoints written before this field hold), or Mip-NeRF's
    /// intervals, the fine pass resampled from the blurred coarse weights
    /// and replacing the coarse samples.
    #[serde(default)]
    pub hierarchical: HierarchicalMode,
    /// One network for both passes (Mip-NeRF): the fine pass queries the
    /// coarse field, both passes' gradients summed into it, one Adam step;
    /// checkpoints hold the one field. Off (NeRF, older checkpoints): a
    /// second field of the same shape for the fine pass.
    #[serde(default)]
    pub shared_network: bool,
    /// Weight of the coarse pass's loss where there is a fine pass
    /// (Mip-NeRF's `coarse_loss_mult`, 0.1; NeRF and older checkpoints:
    /// 1). It scales the coarse pass's loss gradient; the loss reported is
    /// the fine pass's. Unused without a fine pass.
    #[serde(default = "one_f32")]
    pub coarse_loss_weight: f32,
}

impl DenseModelConfig {
    /// Feature width between trunk and colour network.
    pub fn n_feature(&self) -> u32 {
        self.trunk.n_output().saturating_sub(1)
    }

    /// The glue's widths.
    pub fn glue(&self) -> DenseGlueConfig {
        DenseGlueConfig {
            n_feature: self.n_feature(),
            n_dir: self.direction_encoding.n_output_dims() as u32,
            activation: self.sigma_activation,
        }
    }

    /// Samples the fine pass sees per ray: coarse and fine merged (NeRF),
    /// or the fine intervals alone (Mip-NeRF).
    pub fn fine_samples_per_ray(&self) -> u32 {
        self.hierarchical
            .fine_per_ray(self.coarse_samples, self.fine_samples)
    }

    /// Samples the field evaluates per ray and step, both passes.
    pub fn samples_per_ray(&self) -> u32 {
        self.coarse_samples
            + if self.fine_samples > 0 {
                self.fine_samples_per_ray()
            } else {
                0
            }
    }

    /// Checks that the pieces fit together; the message says what to change.
    pub fn validate(&self) -> Result<()> {
        self.trunk.validate()?;
        self.color.validate()?;
        match &self.position_encoding {
            PositionEncoding::Identity => {}
            PositionEncoding::Fourier(f) => f.validate().map_err(Error::Invalid)?,
            PositionEncoding::Integrated(f) => {
                crate::oracle::ipe_encode::validate(f).map_err(Error::Invalid)?
            }
        }
        self.direction_encoding.validate().map_err(Error::Invalid)?;
        if self.direction_encoding.n_dims != 3 {
            return Err(Error::Invalid(
                "dense.direction_encoding.n_dims must be 3".into(),
            ));
        }
        let pos = self.position_encoding.n_output_dims();
        if self.trunk.n_input != pos {
            return Err(Error::Invalid(format!(
                "dense.trunk.n_input is {} but the position encoding outputs {pos}",
                self.trunk.n_input
            )));
        }
        if self.trunk.n_output() < 2 {
            return Err(Error::Invalid(
                "dense.trunk must output the raw density and at least one feature".into(),
            ));
        }
        let want = self.n_feature() + self.direction_encoding.n_output_dims() as u32;
        if self.color.n_input != want {
            return Err(Error::Invalid(format!(
                "dense.color.n_input is {} but feature + direction encoding is {want}",
                self.color.n_input
            )));
        }
        if self.color.n_output() != 3 {
            return Err(Error::Invalid("dense.color must output RGB (3)".into()));
        }
        if self.coarse_samples < 2 || self.rays_per_batch == 0 {
            return Err(Error::Invalid(
                "dense: coarse_samples must be at least 2 and rays_per_batch at least 1".into(),
            ));
        }
        if matches!(self.position_encoding, PositionEncoding::Integrated(_))
            && self.hierarchical != HierarchicalMode::MipNerf
        {
            return Err(Error::Invalid(
                "dense: the integrated positional encoding reads each sample as an interval of \
                 its ray's cone; set dense.hierarchical to \"mip_nerf\" (Mip-NeRF's interval \
                 sampling)"
                    .into(),
            ));
        }
        if !(self.coarse_loss_weight.is_finite() && self.coarse_loss_weight >= 0.0) {
            return Err(Error::Invalid(format!(
                "dense.coarse_loss_weight is {}; use a finite weight >= 0 (NeRF 1, Mip-NeRF 0.1)",
                self.coarse_loss_weight
            )));
        }
        Ok(())
    }
}

/// The view-direction encoding (`{"otype": "SphericalHarmonics", "degree": 4}`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DirEncodingConfig {
    /// Spherical-harmonics degree, 1 to 4 (degree^2 coefficients).
    pub degree: u32,
}

/// Learning-rate schedule: instant-ngp's `ExponentialDecay` (multiply by
/// `decay_base` every `decay_interval` steps from `decay_start` on).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScheduleConfig {
    /// First step of the decay.
    pub decay_start: u32,
    /// Steps between decays.
    pub decay_interval: u32,
    /// Factor per decay.
    pub decay_base: f32,
}

impl ScheduleConfig {
    /// The learning-rate factor at `step` (0-based).
    pub fn factor(&self, step: u32) -> f32 {
        if step < self.decay_start || self.decay_interval == 0 {
            return 1.0;
        }
        let decays = (step - self.decay_start) / self.decay_interval + 1;
        self.decay_base.powi(decays as i32)
    }
}

/// Occupancy-grid sampling (Instant-NGP).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SamplingConfig {
    /// Grid resolution per axis (per cascade).
    pub grid_resolution: u32,
    /// Cascades of the grid, 1 to 8: the scene box, then boxes of twice the
    /// side each (Instant-NGP's `aabb_scale = 2^(cascades - 1)`), for
    /// unbounded scenes. The field spans the outermost one.
    #[serde(default = "one")]
    pub cascades: u32,
    /// EMA decay of the cell densities.
    pub density_decay: f32,
    /// Occupancy threshold (on optical thickness; capped by the grid mean).
    pub density_threshold: f32,
    /// Steps between grid updates.
    pub update_interval: u32,
    /// Steps during which every cell is updated (then a random subset).
    pub warmup_steps: u32,
    /// Cone angle for step sizes (0: constant steps of diagonal / 1024).
    pub cone_angle: f32,
    /// Most samples per ray.
    pub max_samples_per_ray: u32,
    /// Transmittance below which compositing stops.
    pub transmittance_threshold: f32,
    /// Train only on the samples in front of each ray's termination, as
    /// instant-ngp does: the network first evaluates every marched sample
    /// (inference), the compositor finds where each ray's transmittance
    /// ends, and the rays are re-marched keeping those samples; then
    /// `batch_samples` counts the kept samples. Off (older checkpoints):
    /// every marched sample is trained on, those behind the termination with
    /// zero gradient (about 45% of them on lego after 300 steps). The
    /// trainer turns it off where the marcher's capacity, at most
    /// `trainer::COMPACT_HEADROOM` x `batch_samples` and limited by the
    /// device's storage-buffer range, is under twice `batch_samples`.
    #[serde(default)]
    pub compact_samples: bool,
    /// Weight of Mip-NeRF 360's distortion loss on each ray's weights
    /// (`kernels::composite::DistortionLoss`, its distance unit half the
    /// scene box's side), against floaters and the haze an unbounded scene
    /// grows between its cameras and its surfaces; 0: none.
    #[serde(default)]
    pub distortion: f32,
    /// Distance from each camera before which rays take no samples
    /// (Instant-NGP's `near_distance`), world units; 0: from the camera.
    /// [`ModelConfig::preset_for`] sets it for unbounded scenes whose views
    /// carry depth bounds ([`near_for`]).
    #[serde(default)]
    pub near: f32,
}

fn one() -> u32 {
    1
}

fn one_f32() -> f32 {
    1.0
}

/// Samples a batch of the hash-grid presets on CPU devices
/// ([`ModelConfig::for_device`]).
pub const CPU_BATCH_SAMPLES: u32 = 1 << 16;

/// The smallest workgroup (invocations along x) of vknerf's per-sample
/// kernels, which dispatch one invocation per sample along x: a batch needs
/// samples / this many workgroups within `maxComputeWorkGroupCount[0]`.
pub const SAMPLE_WORKGROUP: u32 = 64;

/// The largest batches a hash-grid model fits on a device
/// ([`ModelConfig::batch_fit`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchFit {
    /// Trained samples: the activations and gradients fit.
    pub trained: u32,
    /// Marched samples: the inference pass's buffers fit.
    pub marched: u32,
    /// Trained samples with room for the sample compaction (twice the
    /// batch marched).
    pub compacted: u32,
}

/// Instant-NGP's cone angle for scenes larger than the unit box
/// (`aabb_scale > 1`): steps grow as `t / 256`, so a ray's samples spread
/// evenly in log-distance through the outer cascades. The finest cone angle
/// [`cone_angle_for`] gives.
pub const UNBOUNDED_CONE_ANGLE: f32 = 1.0 / 256.0;

/// The coarsest cone angle [`cone_angle_for`] gives: the coarsest measured
/// (fox at `--downscale 4`, where the rule gives it, and the generated
/// unbounded layout at 128 pixels, where the rule is capped to it).
pub const UNBOUNDED_CONE_ANGLE_MAX: f32 = 1.0 / 64.0;

/// Pixel footprints a step of Instant-NGP's [`UNBOUNDED_CONE_ANGLE`] spans
/// on the capture its defaults are known for, fox at full resolution
/// (`fl_x` 1375.52 pixels): 1375.52 / 256 = 5.37.
pub const UNBOUNDED_STEP_FOOTPRINTS: f32 = 1375.52 / 256.0;

/// The cone angle of an unbounded scene's march: a step `t * angle` spans
/// [`UNBOUNDED_STEP_FOOTPRINTS`] pixel footprints (`t / f`) at the training
/// views' median focal length `f` (pixels, the smaller of `fx` and `fy`),
/// as Instant-NGP's 1/256 does on fox at full resolution, within
/// [`UNBOUNDED_CONE_ANGLE`] and [`UNBOUNDED_CONE_ANGLE_MAX`]. Instant-NGP
/// keeps 1/256 at every resolution; at a quarter of it each ray then marches
/// four times the samples its pixels resolve. Fox at `--downscale 4` (f =
/// 344, angle 1/64; 300 s on 2 lavapipe cores, paired runs): 27.22 dB
/// against 25.94 dB with 1/256, 52 samples a ray against about 170
/// (BENCHMARKS.md, "Steps of a few pixel footprints on unbounded scenes").
pub fn cone_angle_for(dataset: &crate::data::Dataset) -> f32 {
    let mut f: Vec<f32> = dataset
        .frames
        .iter()
        .map(|fr| fr.camera.intrinsics.fx.min(fr.camera.intrinsics.fy))
        .filter(|f| f.is_finite() && *f > 0.0)
        .collect();
    if f.is_empty() {
        return UNBOUNDED_CONE_ANGLE;
    }
    f.sort_by(f32::total_cmp);
    cone_angle_for_focal(f[f.len() / 2])
}

/// [`cone_angle_for`]'s rule for a focal length of `focal` pixels.
pub fn cone_angle_for_focal(focal: f32) -> f32 {
    (UNBOUNDED_STEP_FOOTPRINTS / focal).clamp(UNBOUNDED_CONE_ANGLE, UNBOUNDED_CONE_ANGLE_MAX)
}

/// Cells per axis of each cascade of an unbounded scene's occupancy grid.
pub const UNBOUNDED_GRID_RESOLUTION: u32 = 64;
/// Default width of an appearance code (nerfacto's `appearance_embed_dim` is 32).
pub const DEFAULT_APPEARANCE_DIMS: u32 = 16;

/// Most code columns: the lane glue kernel writes them in at most 8 quads.
pub const MAX_APPEARANCE_DIMS: u32 = 32;

/// Per-image appearance codes (NeRF-W's appearance embeddings, nerfacto's
/// `appearance_embedding`): a learned `dims`-wide code per training image,
/// appended to the colour network's input, so exposure and white-balance
/// changes between photos need not be explained by the geometry or the view
/// dependence. Novel views use the mean code (row `images` of the table,
/// refreshed before rendering).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AppearanceConfig {
    /// Code width: a multiple of 4, at most [`MAX_APPEARANCE_DIMS`].
    pub dims: u32,
    /// Training images, one code each (set by whoever builds the
    /// configuration from the training split).
    pub images: u32,
}

/// Nerfies' deformation field (Park et al. 2021): every training image has
/// a learned warp code; a deformation MLP over the windowed positional
/// encoding of a sample's position and its image's code outputs an SE(3)
/// screw (or a translation, the paper's ablation) that moves the sample
/// from the image's instant into one canonical (template) field, the hash
/// grid. Regularised by the elastic loss (Geman-McClure on the log singular
/// values of the warp's Jacobian, by finite differences) and the
/// background loss (static points stay put), and made coarse-to-fine by
/// the encoding's window, whose alpha grows linearly from 0 to `n_freqs`
/// over `alpha_steps` steps (Nerfies eq. 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DeformationConfig {
    /// SE(3) (Nerfies) or a translation field (the paper's ablation).
    pub mode: WarpMode,
    /// The position's windowed encoding and the code width (Nerfies: 8
    /// frequencies, 8-d codes).
    pub encoding: DeformEncodeConfig,
    /// The deformation network: `encoding.width()` inputs, 6 outputs
    /// (SE(3): rotation `r`, translation `v`) or 3 (translation), no output
    /// activation.
    pub network: MlpConfig,
    /// Training images, one warp code each (set from the training split).
    pub images: u32,
    /// Learned codes (Nerfies) or a fixed encoding of each frame's time
    /// (checkpoints before it: learned).
    #[serde(default)]
    pub codes: WarpCodes,
    /// Steps over which the window's alpha grows from 0 to `n_freqs`; 0: the
    /// whole encoding from the start (no coarse-to-fine).
    pub alpha_steps: u32,
    /// Adam's learning rate for the deformation network and the warp codes
    /// (the field's schedule scales it like the rest; Nerfies: 1e-3).
    pub learning_rate: f32,
    /// Steps over which the canonical hash grid opens coarse-to-fine (0:
    /// off): every sample's hash levels weighted as by Zip-NeRF's footprint
    /// (`erf(1 / sqrt(8 sigma^2 n_l^2))`) with one footprint for all,
    /// `sigma = 1 / (sqrt(8) n_c)`, the cut-off resolution `n_c` growing
    /// geometrically from the grid's coarsest to its finest level
    /// ([`DeformationConfig::canonical_footprint`]), then `sigma = 0` (every
    /// level). Not in Nerfies, whose canonical field is an MLP that learns
    /// coarse to fine by itself: a hash grid fits each instant's detail (a
    /// ghost of everything that moves) before the warp can move it, and its
    /// fine levels' position gradient is too noisy to guide the warp.
    pub canonical_window_steps: u32,
    /// Weight of the elastic loss (0: off).
    pub elastic_weight: f32,
    /// Geman-McClure scale of the elastic loss (Nerfies: 0.03).
    pub elastic_scale: f32,
    /// Points a step whose warp Jacobian the elastic loss sees.
    pub elastic_probes: u32,
    /// Finite-difference step of the Jacobian, in the scene box's units.
    pub elastic_step: f32,
    /// Weight of the background loss (0: off; it needs static points, which
    /// the dataset may not have).
    pub background_weight: f32,
    /// Geman-McClure scale of the background loss, box units (Nerfies: 0.03).
    pub background_scale: f32,
    /// Static points a step for the background loss.
    pub background_points: u32,
}

/// What a frame's warp code is.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WarpCodes {
    /// A learned latent code per warp id (Nerfies), from zero.
    #[default]
    Learned,
    /// A fixed Fourier encoding of the frame's capture time,
    /// [`time_code`] (D-NeRF's time input, through the code slot): the
    /// deformation network learns the motion as a function of time from
    /// every ray, where a learned code learns only from its own frame's.
    /// Needs every training frame's time.
    Time,
}

/// The [`WarpCodes::Time`] code of time `t` (in `[0, 1]`), `dims` wide:
/// `sin(pi 2^k t), cos(pi 2^k t)` for `k = 0, 1, ...` (a trailing odd
/// column holds `sin` of the next frequency). The lowest frequency turns
/// half a period over the capture, so no two instants share a code.
pub fn time_code(t: f32, dims: u32) -> Vec<f32> {
    (0..dims)
        .map(|j| {
            let phase = std::f32::consts::PI * (1u32 << (j / 2)) as f32 * t;
            if j % 2 == 0 {
                phase.sin()
            } else {
                phase.cos()
            }
        })
        .collect()
}

/// Nerfies' elastic loss weight (`elastic_init_weight`, `gpu_vrig_paper.gin`).
pub const NERFIES_ELASTIC_WEIGHT: f32 = 1e-3;
/// Nerfies' background loss weight (`background_loss_weight`).
pub const NERFIES_BACKGROUND_WEIGHT: f32 = 1.0;

/// Warp-code width of the `nerfies` preset (Nerfies' `num_warp_features`).
pub const DEFAULT_WARP_CODE_DIMS: u32 = 8;

impl DeformationConfig {
    /// Nerfies' warp field for `images` training images: SE(3), the
    /// position encoded with 8 frequencies, 8-d codes; the elastic and the
    /// background loss with Geman-McClure scale 0.03 and Nerfies' weights
    /// (`gpu_vrig_paper.gin`: elastic 1e-3, background 1), converted to
    /// this project's form `weight c^2 rho` from Nerfies' `lambda c rho`
    /// (`weight = lambda / c`). Smaller than Nerfies' 6 x 128 trunk with a
    /// skip: 2 hidden layers of 64 (no skip), so that the warp costs a
    /// fraction of a step on a CPU device (`BENCHMARKS.md`). The window
    /// opens over 200 steps (Nerfies: 80k of 250k steps, about a third of
    /// training; here about a third of what 2 CPU cores train in a few
    /// minutes).
    pub fn nerfies(images: u32) -> Self {
        let encoding = DeformEncodeConfig {
            n_freqs: 8,
            code_dims: DEFAULT_WARP_CODE_DIMS,
        };
        DeformationConfig {
            mode: WarpMode::Se3,
            encoding,
            network: MlpConfig::new(encoding.width(), 64, 2, 6, OutputActivation::None),
            images,
            codes: WarpCodes::Learned,
            alpha_steps: 200,
            learning_rate: 1e-3,
            canonical_window_steps: 200,
            elastic_weight: NERFIES_ELASTIC_WEIGHT / NERFIES_ELASTIC_SCALE,
            elastic_scale: NERFIES_ELASTIC_SCALE,
            elastic_probes: 1024,
            elastic_step: 1e-3,
            background_weight: NERFIES_BACKGROUND_WEIGHT / NERFIES_BACKGROUND_SCALE,
            background_scale: NERFIES_BACKGROUND_SCALE,
            background_points: 1024,
        }
    }

    /// This configuration with warp `mode`, the network's output resized.
    pub fn with_mode(mut self, mode: WarpMode) -> Self {
        self.mode = mode;
        self.network.n_output = mode.n_params();
        self
    }

    /// The window's alpha at `step` (1-based): `n_freqs * min(step /
    /// alpha_steps, 1)`, or `n_freqs` with `alpha_steps = 0`.
    pub fn alpha(&self, step: u32) -> f32 {
        let full = self.encoding.n_freqs as f32;
        if self.alpha_steps == 0 {
            return full;
        }
        full * (step as f32 / self.alpha_steps as f32).min(1.0)
    }

    /// The footprint (grid units) every sample of the canonical hash grid
    /// gets at `step` (1-based) for a grid of resolutions `n_min` to
    /// `n_max`: `1 / (sqrt(8) n_c)` with `n_c = n_min (n_max / n_min)^(step
    /// / canonical_window_steps)`, so a level of resolution `n_l` is weighted
    /// `erf(n_c / n_l)` (0.84 at the cut-off, 0.52 an octave finer); 0 (every
    /// level whole) from `canonical_window_steps` on, or with the window off.
    pub fn canonical_footprint(&self, step: u32, n_min: f32, n_max: f32) -> f32 {
        coarse_to_fine_footprint(step, [0, self.canonical_window_steps], n_min, n_max)
    }

    /// Checks the shape; the message says what to change.
    pub fn validate(&self) -> Result<()> {
        self.encoding.validate().map_err(Error::Invalid)?;
        let width = self.encoding.width();
        if self.network.n_input != width {
            return Err(Error::Invalid(format!(
                "deformation.network.n_input_dims is {} but 3 + 6 n_freqs + code_dims is {width}",
                self.network.n_input
            )));
        }
        let out = self.mode.n_params();
        if self.network.n_output != out {
            return Err(Error::Invalid(format!(
                "deformation.network.n_output_dims is {}; a {:?} warp takes {out}",
                self.network.n_output, self.mode
            )));
        }
        self.network.validate()?;
        if self.images == 0 {
            return Err(Error::Invalid(
                "deformation.images is 0; set it to the number of training images".into(),
            ));
        }
        if !(self.elastic_step > 0.0 && self.elastic_step.is_finite()) {
            return Err(Error::Invalid(format!(
                "deformation.elastic_step is {}; use a small positive distance (box units)",
                self.elastic_step
            )));
        }
        for (name, v) in [
            ("elastic_weight", self.elastic_weight),
            ("elastic_scale", self.elastic_scale),
            ("background_weight", self.background_weight),
            ("background_scale", self.background_scale),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Error::Invalid(format!(
                    "deformation.{name} is {v}; use a finite value >= 0"
                )));
            }
        }
        Ok(())
    }
}

/// The whole model: what `vknerf train --preset` selects and a checkpoint stores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// Preset this configuration came from.
    pub preset: String,
    /// Position encoding (tcnn `HashGrid`).
    pub encoding: HashGridConfig,
    /// Density network: encoding -> 16 outputs, density = truncated exp of the first.
    pub network: MlpConfig,
    /// View-direction encoding.
    pub dir_encoding: DirEncodingConfig,
    /// Colour network: [SH(dir) | density outputs | appearance code] -> RGB
    /// (sigmoid).
    pub rgb_network: MlpConfig,
    /// Adam's settings.
    pub optimizer: AdamConfig,
    /// Learning-rate schedule.
    pub schedule: ScheduleConfig,
    /// Ray marching and the occupancy grid.
    pub sampling: SamplingConfig,
    /// Samples per training batch (the ray count adapts to reach it).
    pub batch_samples: u32,
    /// Unbounded scenes: positions go through Mip-NeRF 360's scene
    /// contraction (`kernels::scene_contract`) before the hash grid, so the
    /// grid's cube holds the scene box at full resolution in its middle half
    /// and everything out to infinity in the shell around it. Off: the grid
    /// spans the whole march domain uniformly (Instant-NGP's `aabb_scale`).
    #[serde(default)]
    pub contraction: bool,
    /// With `contraction`: the uncontracted box's side in scene-box sides
    /// (1 up to the march domain's `2^(cascades-1)`). Mip-NeRF 360 and
    /// nerfacto leave every camera in the undistorted region;
    /// [`ModelConfig::preset_for`] grows it to hold the training cameras
    /// ([`contraction_box_for`]).
    #[serde(default = "one_f32")]
    pub contraction_box: f32,
    /// A dense NeRF-family model (presets `nerf`, `siren`, `fourier`).
    /// When set, it is the model: the hash grid, the two fused MLPs and the
    /// occupancy grid above are not built; `optimizer` and `schedule` apply.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dense: Option<DenseModelConfig>,
    /// Per-image appearance codes fed to the colour network (None: none, as
    /// in checkpoints written before they existed). Build with
    /// [`ModelConfig::with_appearance`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub appearance: Option<AppearanceConfig>,
    /// Nerfies' deformation field before the hash grid (preset `nerfies`):
    /// each sample warped by its image's code into the canonical field.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deformation: Option<DeformationConfig>,
    /// Reproducible training (`vknerf train --deterministic`): every
    /// gradient reduction runs in a fixed order (no float atomics, partial
    /// copies added in a fixed order, their count fixed per device type
    /// rather than by the CPU's thread count), so two runs of the same steps
    /// from the same seed on the same device and driver give bit-identical
    /// checkpoints (docs/reliability.md, "Reproducible training"). Kept in
    /// checkpoints, so a resumed run stays reproducible. Off: the fastest
    /// reductions the device has (float atomics), whose order varies.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub deterministic: bool,
    /// Camera pose refinement (`vknerf train --refine-poses`): a learned
    /// correction of every training camera's pose, with BARF's
    /// coarse-to-fine opening of the hash levels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_refinement: Option<PoseRefineConfig>,
}

/// Camera pose refinement, as nerfstudio's camera optimiser (SO3xR3) and
/// BARF (Lin et al. 2021): each training camera `c` gets `(omega, tau)`,
/// its rays `o' = o + tau`, `d' = exp(omega) d`
/// ([`crate::oracle::pose_refine`]), optimised with Adam together with the
/// field from the samples' position gradient. See `docs/pose_refinement.md`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseRefineConfig {
    /// Training cameras (one correction each).
    pub cameras: u32,
    /// Adam's learning rate at step 1 (BARF's 1e-3).
    pub learning_rate: f32,
    /// The rate it decays to, exponentially, at `decay_steps` (BARF's 1e-5),
    /// and stays at.
    pub final_learning_rate: f32,
    /// Steps of the decay.
    pub decay_steps: u32,
    /// BARF's coarse-to-fine window over the hash levels, in steps: until
    /// `coarse_to_fine[0]` the grid's coarsest resolution dominates, the
    /// cut-off resolution then grows geometrically (the levels open one
    /// after the other, linearly in the level index, as BARF's frequency
    /// bands) until every level is whole at `coarse_to_fine[1]`
    /// ([`coarse_to_fine_footprint`]). `[0, 0]`: no window.
    pub coarse_to_fine: [u32; 2],
}

impl PoseRefineConfig {
    /// The defaults for `cameras` training cameras: lr 1e-3 decaying to
    /// 1e-5 over 2000 steps (BARF's rates), the levels opening from step 10
    /// to step 100 (BARF opens its bands over 10% to 50% of training). On
    /// lego at 100 px with 3 degrees and 3 % of pose noise, 300 steps
    /// (BENCHMARKS.md, "Pose refinement"), neither later windows ([20, 200],
    /// [50, 250]) nor higher rates (3e-3, 1e-2) refined better than these.
    /// `vknerf train --pose-window START,END` and `--pose-lr` change them.
    pub fn new(cameras: u32) -> Self {
        PoseRefineConfig {
            cameras,
            learning_rate: 1e-3,
            final_learning_rate: 1e-5,
            decay_steps: 2000,
            coarse_to_fine: [10, 100],
        }
    }

    /// The learning rate at `step` (1-based).
    pub fn rate(&self, step: u32) -> f32 {
        let f = (step.saturating_sub(1) as f32 / self.decay_steps.max(1) as f32).min(1.0);
        self.learning_rate * (self.final_learning_rate / self.learning_rate).powf(f)
    }

    /// Checks the values; the message says what to change.
    pub fn validate(&self) -> Result<()> {
        if self.cameras == 0 {
            return Err(Error::Invalid(
                "pose_refinement.cameras is 0; set it to the number of training images".into(),
            ));
        }
        for (name, v) in [
            ("learning_rate", self.learning_rate),
            ("final_learning_rate", self.final_learning_rate),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(Error::Invalid(format!(
                    "pose_refinement.{name} is {v}; use a positive rate"
                )));
            }
        }
        let [a, b] = self.coarse_to_fine;
        if a > b {
            return Err(Error::Invalid(format!(
                "pose_refinement.coarse_to_fine is [{a}, {b}]; the window must end after it starts"
            )));
        }
        Ok(())
    }
}

/// The footprint (grid units) every sample of a hash grid of resolutions
/// `n_min` to `n_max` gets at `step` (1-based) under a coarse-to-fine window
/// over steps `[start, end]`: `1 / (sqrt(8) n_c)` with `n_c = n_min (n_max /
/// n_min)^f`, `f = (step - start) / (end - start)` clamped to `[0, 1)`, so a
/// level of resolution `n_l` is weighted `erf(n_c / n_l)` (0.84 at the
/// cut-off, 0.52 an octave finer); 0 (every level whole) from `end` on, or
/// with `end = 0`.
pub fn coarse_to_fine_footprint(step: u32, [start, end]: [u32; 2], n_min: f32, n_max: f32) -> f32 {
    if end == 0 || step >= end {
        return 0.0;
    }
    let f = step.saturating_sub(start) as f32 / (end - start).max(1) as f32;
    let n_c = n_min * (n_max / n_min).max(1.0).powf(f);
    1.0 / (8f32.sqrt() * n_c)
}

impl ModelConfig {
    /// Instant-NGP's NeRF configuration (configs/nerf/base.json): hash grid
    /// L=16, F=2, T=2^19, N_min=16; density MLP 64 x 1 -> 16; SH degree 4;
    /// colour MLP 64 x 2 -> 3 sigmoid; Adam lr 1e-2, betas 0.9 / 0.99,
    /// epsilon 1e-15, L2 1e-6; exponential decay 0.33 every 10k steps from 20k;
    /// a 128^3 occupancy grid, decay 0.95, threshold 0.01, updated every 16
    /// steps (all cells for the first 256); 2^18 samples per batch, counted
    /// after compaction (samples behind each ray's termination dropped).
    /// `max_resolution` is N_max, which depends on the scene's scale (2048 for
    /// the unit-cube synthetic scenes).
    pub fn instant_ngp(max_resolution: u32) -> Self {
        let encoding = HashGridConfig::from_max_resolution(16, 2, 19, 16, max_resolution);
        let density_out = 16;
        let sh_degree = 4;
        ModelConfig {
            preset: "instant_ngp".into(),
            encoding,
            network: MlpConfig::new(
                encoding.n_output_dims() as u32,
                64,
                1,
                density_out,
                OutputActivation::None,
            ),
            dir_encoding: DirEncodingConfig { degree: sh_degree },
            rgb_network: MlpConfig::new(
                sh_degree * sh_degree + density_out,
                64,
                2,
                3,
                OutputActivation::Sigmoid,
            ),
            optimizer: AdamConfig {
                l2_reg: 1e-6,
                ..AdamConfig::default()
            },
            schedule: ScheduleConfig {
                decay_start: 20_000,
                decay_interval: 10_000,
                decay_base: 0.33,
            },
            sampling: SamplingConfig {
                grid_resolution: 128,
                cascades: 1,
                density_decay: 0.95,
                density_threshold: 0.01,
                update_interval: 16,
                warmup_steps: 256,
                cone_angle: 0.0,
                max_samples_per_ray: 1024,
                transmittance_threshold: 1e-4,
                compact_samples: true,
                distortion: 0.0,
                near: 0.0,
            },
            batch_samples: 1 << 18,
            contraction: false,
            contraction_box: 1.0,
            dense: None,
            appearance: None,
            deformation: None,
            deterministic: false,
            pose_refinement: None,
        }
    }

    /// `instant_ngp` with Zip-NeRF's anti-aliased hash grid (Barron et al.
    /// 2023, section 2): each level's features weighted by
    /// `erf(1 / sqrt(8 sigma^2 n_l^2))` of the sample's footprint sigma (its
    /// cone's radius, Mip-NeRF's, in the grid's units) and the level's
    /// resolution n_l ([`HashGridConfig::footprint_weighting`]), so levels
    /// finer than a pixel's footprint fade out instead of aliasing. The
    /// single-Gaussian form: Zip-NeRF's 6-point multisampling of each
    /// frustum is left out. Bounded scenes only (see [`ModelConfig::validate`]).
    pub fn instant_ngp_mip(max_resolution: u32) -> Self {
        let mut cfg = Self::instant_ngp(max_resolution);
        cfg.preset = "instant_ngp_mip".into();
        cfg.encoding.footprint_weighting = true;
        cfg
    }

    /// Nerfies (Park et al. 2021) on Instant-NGP's field: `instant_ngp`'s
    /// hash grid as the canonical template, behind
    /// [`DeformationConfig::nerfies`]'s warp for `images` training images.
    /// Nerfies' appearance codes are [`ModelConfig::with_appearance`]
    /// (`--appearance`), off by default.
    pub fn nerfies(max_resolution: u32, images: u32) -> Self {
        let mut cfg = Self::instant_ngp(max_resolution);
        cfg.preset = "nerfies".into();
        cfg.deformation = Some(DeformationConfig::nerfies(images));
        // The occupancy grid of a moving scene is refreshed at one random
        // instant per refresh through the warp, whose MLP costs more per
        // cell than the canonical field: 64^3 cells instead of 128^3 (0.9 s
        // instead of 7 s a warm-up refresh on 2 lavapipe cores, generated
        // scene at 128 px). Compaction's inference pass would warp four
        // times the batch as well: off (on the same scene for 60 s, 50
        // steps and 19.36 dB without it, 38 steps and 19.44 dB with it).
        cfg.sampling.grid_resolution = 64;
        cfg.sampling.compact_samples = false;
        cfg
    }

    /// A dense model: `dense` with NeRF's optimiser (Adam lr 5e-4, betas
    /// 0.9 / 0.999, epsilon 1e-7, decayed 10x over 250k steps).
    fn dense_preset(name: &str, dense: DenseModelConfig) -> Self {
        let mut cfg = Self::instant_ngp(2048);
        cfg.preset = name.into();
        cfg.optimizer = AdamConfig {
            learning_rate: 5e-4,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-7,
            l2_reg: 0.0,
        };
        cfg.schedule = ScheduleConfig {
            decay_start: 25_000,
            decay_interval: 25_000,
            decay_base: 0.794,
        };
        cfg.batch_samples = dense.rays_per_batch * dense.fine_samples_per_ray();
        cfg.dense = Some(dense);
        cfg
    }

    /// The original NeRF (Mildenhall et al. 2020): positional encoding L = 10
    /// (position, with p) and L = 4 (direction); 8 ReLU layers of 256 with the
    /// input concatenated again before the sixth; a linear layer to the density
    /// and a 256-wide feature; `[feature | direction]` -> 128 (ReLU) -> RGB
    /// (sigmoid); 64 stratified + 128 importance samples per ray. Density
    /// activation softplus (Mip-NeRF's; NeRF's ReLU can leave rays with no
    /// density and no gradient at the start). 256 rays per batch (NeRF: 4096;
    /// lavapipe's 128 MiB buffers hold 512 rays of 256-wide activations).
    pub fn nerf() -> Self {
        Self::nerf_with(DenseShape {
            width: 256,
            depth: 8,
            color_width: 128,
            coarse_samples: 64,
            fine_samples: 128,
            rays_per_batch: 256,
        })
    }

    /// [`ModelConfig::nerf`] with another shape (the skip moves to layer
    /// `5 depth / 8`), e.g. for tests and quick runs.
    pub fn nerf_with(shape: DenseShape) -> Self {
        let pos = PositionEncoding::Fourier(FourierConfig::positional(3, 10, true));
        Self::dense_preset("nerf", Self::nerf_model(shape, pos))
    }

    /// NeRF's network of `shape` on the position encoding `pos`: a ReLU
    /// trunk of `depth` layers of `width` with the input concatenated again
    /// before layer `5 depth / 8`, a linear layer to the density and a
    /// `width`-wide feature, `[feature | direction (L = 4, with the
    /// direction)]` -> `color_width` (ReLU) -> RGB (sigmoid).
    fn nerf_model(shape: DenseShape, pos: PositionEncoding) -> DenseModelConfig {
        let dir = FourierConfig::positional(3, 4, true);
        let w = shape.width;
        let mut trunk = DenseConfig::relu(
            pos.n_output_dims(),
            w,
            shape.depth,
            w + 1,
            DenseActivation::None,
        );
        let skip = (5 * shape.depth as usize).div_ceil(8);
        if shape.depth >= 2 && skip < shape.depth as usize {
            trunk.layers[skip].skip = true;
        }
        let color = DenseConfig::relu(
            w + dir.n_output_dims() as u32,
            shape.color_width,
            1,
            3,
            DenseActivation::Sigmoid,
        );
        shape.model(pos, dir, trunk, color)
    }

    /// Mip-NeRF (Barron et al. 2021): NeRF's network (8 ReLU layers of 256,
    /// the input concatenated again before the sixth, a 256-wide feature,
    /// `[feature | direction]` -> 128 -> RGB) on the integrated positional
    /// encoding of each sample's conical frustum (`L = 16` octaves, no
    /// identity: 96 inputs; the directions' encoding `L = 4` with the
    /// direction, as NeRF), **one network queried by both passes**, 128
    /// coarse intervals and 128 fine ones resampled from the coarse weights
    /// blurred by the 2-tap max filter and padded by 0.01, replacing the
    /// coarse ones (`HierarchicalMode::MipNerf`), the coarse loss weighted
    /// 0.1. Softplus density. 256 rays per batch, as `nerf` (Mip-NeRF: 4096;
    /// a step of 256 rays x 256 samples through the 8 x 256 network already
    /// takes seconds on lavapipe, and the multiscale comparison runs both
    /// presets at the same batch; the 128 MiB storage buffers would hold 926
    /// rays of 128 samples of the 283-wide colour input).
    ///
    /// Optimiser: NeRF's Adam (lr 5e-4, betas 0.9 / 0.999, epsilon 1e-7).
    /// Mip-NeRF decays the learning rate log-linearly from 5e-4 to 5e-6 over
    /// its 1M steps after a 2500-step warm-up from 1 % (`lr_delay_steps`,
    /// `lr_delay_mult`). This project's schedule is Instant-NGP's stepwise
    /// exponential decay, which approximates the log-linear one: a factor of
    /// `0.01^(1/1000)` every 1000 steps reaches 5e-6 at 1M steps and is
    /// within 0.5 % of the log-linear rate at every step. The warm-up is left
    /// out: the schedule has none, and runs on this machine last hundreds to
    /// a few thousand steps, which a 2500-step warm-up would spend mostly
    /// at a fraction of the rate (it would lose the comparison with `nerf`
    /// at equal time for that alone).
    pub fn mip_nerf() -> Self {
        Self::mip_nerf_with(DenseShape {
            width: 256,
            depth: 8,
            color_width: 128,
            coarse_samples: 128,
            fine_samples: 128,
            rays_per_batch: 256,
        })
    }

    /// [`ModelConfig::mip_nerf`] with another shape (the skip as in
    /// [`ModelConfig::nerf_with`]), e.g. for tests and quick runs.
    pub fn mip_nerf_with(shape: DenseShape) -> Self {
        let pos = PositionEncoding::Integrated(FourierConfig::positional(3, 16, false));
        let dense = DenseModelConfig {
            hierarchical: HierarchicalMode::MipNerf,
            shared_network: true,
            coarse_loss_weight: 0.1,
            ..Self::nerf_model(shape, pos)
        };
        let mut cfg = Self::dense_preset("mip_nerf", dense);
        cfg.schedule = ScheduleConfig {
            decay_start: 1000,
            decay_interval: 1000,
            decay_base: 0.01f32.powf(1.0 / 1000.0),
        };
        cfg
    }

    /// A SIREN field (Sitzmann et al. 2020): the raw position through 5 sine
    /// layers of 256 (w0 = 30, the paper's initialisation), a linear layer to
    /// the density and a 256-wide feature, NeRF's direction encoding and
    /// colour network; 64 + 128 samples as `nerf`. Adam lr 1e-4 (the paper's).
    pub fn siren() -> Self {
        Self::siren_with(DenseShape {
            width: 256,
            depth: 5,
            color_width: 128,
            coarse_samples: 64,
            fine_samples: 128,
            rays_per_batch: 256,
        })
    }

    /// [`ModelConfig::siren`] with another shape.
    pub fn siren_with(shape: DenseShape) -> Self {
        let dir = FourierConfig::positional(3, 4, true);
        let w = shape.width;
        let trunk = DenseConfig::siren(3, w, shape.depth, w + 1, 30.0, DenseActivation::None);
        let color = DenseConfig::relu(
            w + dir.n_output_dims() as u32,
            shape.color_width,
            1,
            3,
            DenseActivation::Sigmoid,
        );
        let mut cfg = Self::dense_preset(
            "siren",
            shape.model(PositionEncoding::Identity, dir, trunk, color),
        );
        cfg.optimizer.learning_rate = 1e-4;
        cfg
    }

    /// A Fourier-feature field (Tancik et al. 2020): 128 Gaussian random
    /// features of the position (`sin, cos(2 pi B p)`, `B ~ N(0, 4^2)` on the
    /// box's unit cube, seeded), with the position itself, through 4 ReLU layers of 256, a linear layer to the density
    /// and a 256-wide feature, NeRF's direction encoding and colour network;
    /// 64 + 128 samples as `nerf`.
    pub fn fourier() -> Self {
        Self::fourier_with(DenseShape {
            width: 256,
            depth: 4,
            color_width: 128,
            coarse_samples: 64,
            fine_samples: 128,
            rays_per_batch: 256,
        })
    }

    /// [`ModelConfig::fourier`] with another shape.
    pub fn fourier_with(shape: DenseShape) -> Self {
        let mut pos = FourierConfig::gaussian(3, 128, 4.0, 1);
        pos.include_identity = true;
        let dir = FourierConfig::positional(3, 4, true);
        let w = shape.width;
        let trunk = DenseConfig::relu(
            pos.n_output_dims() as u32,
            w,
            shape.depth,
            w + 1,
            DenseActivation::None,
        );
        let color = DenseConfig::relu(
            w + dir.n_output_dims() as u32,
            shape.color_width,
            1,
            3,
            DenseActivation::Sigmoid,
        );
        Self::dense_preset(
            "fourier",
            shape.model(PositionEncoding::Fourier(pos), dir, trunk, color),
        )
    }

    /// One line per preset, for `vknerf presets`.
    pub fn describe_presets() -> Vec<(&'static str, &'static str)> {
        vec![
            ("instant_ngp", "Instant-NGP: hash grid (16 levels, T = 2^19, N_max sized to the images), 64-wide fused MLPs, SH directions, occupancy grid (default)"),
            ("instant_ngp_mip", "Instant-NGP with Zip-NeRF's anti-aliased hash grid: each level weighted by erf(1/sqrt(8 sigma^2 n^2)) of the sample's cone footprint (bounded scenes)"),
            ("nerfies", "Nerfies: a per-image warp code and an SE(3) deformation MLP (windowed encoding, elastic and background losses) in front of Instant-NGP's hash grid, for subjects that move"),
            ("demo", "Instant-NGP sized to the built-in 128-pixel scene (T = 2^17, N_max 512, 64^3 grid)"),
            ("nerf", "NeRF: positional encoding L=10/4, 8x256 ReLU with a skip at layer 5, 256-d feature -> 128 -> RGB, 64 coarse + 128 fine samples"),
            ("mip_nerf", "Mip-NeRF: integrated positional encoding L=16 of conical frustums, NeRF's 8x256 network shared by both passes, 128 + 128 intervals resampled from blurred weights, coarse loss x0.1"),
            ("siren", "SIREN field: 5 sine layers of 256 (w0 = 30, the paper's init), NeRF's colour network, 64 + 128 samples"),
            ("fourier", "Fourier features: 128 Gaussian features (sigma 4) and the position, 4x256 ReLU, NeRF's colour network, 64 + 128 samples"),
        ]
    }

    /// The demo's model, sized to the built-in 128-pixel scene and to a CPU
    /// device: Instant-NGP's architecture with 16 levels up to N_max = 512,
    /// a 2^17-entry table, a 64^3 occupancy grid and 2^16 samples per batch.
    pub fn demo() -> Self {
        let mut cfg = Self::instant_ngp(512);
        cfg.preset = "demo".into();
        cfg.encoding = HashGridConfig::from_max_resolution(16, 2, 17, 16, 512);
        cfg.batch_samples = 1 << 16;
        cfg.sampling.grid_resolution = 64;
        cfg.sampling.warmup_steps = 128;
        cfg
    }

    /// This configuration with appearance codes of `dims` columns for
    /// `images` training images (`dims = 0`: without codes), the colour
    /// network's input widened (or narrowed) to match.
    pub fn with_appearance(mut self, dims: u32, images: u32) -> Self {
        self.appearance = (dims > 0).then_some(AppearanceConfig { dims, images });
        self.rgb_network.n_input = self.dir_encoding.degree.pow(2) + self.network.n_output + dims;
        self
    }

    /// This configuration with the view direction encoded by spherical
    /// harmonics of `degree` bands (1 to 4: `degree^2` coefficients; `vknerf
    /// train --sh-degree N`), the colour network's input resized to match.
    /// Degree 1 is the constant band alone (`Y_0^0 = 0.2821` for every
    /// direction), so the colour network gets no direction information:
    /// `--no-view-dirs`. The SH presets only (the dense presets encode the
    /// direction with frequencies).
    pub fn with_sh_degree(mut self, degree: u32) -> Result<Self> {
        if self.dense.is_some() {
            return Err(Error::Invalid(format!(
                "--sh-degree and --no-view-dirs apply to the presets with spherical-harmonics \
                 directions (instant_ngp, instant_ngp_mip, nerfies, demo), not to '{}'",
                self.preset
            )));
        }
        if !(1..=4).contains(&degree) {
            return Err(Error::Invalid(format!(
                "--sh-degree {degree}: spherical harmonics of 1 to 4 bands (1: no direction \
                 information, 4: the presets' default)"
            )));
        }
        self.dir_encoding.degree = degree;
        self.rgb_network.n_input = degree.pow(2) + self.network.n_output + self.appearance_dims();
        Ok(self)
    }

    /// Whether the hash grid opens coarse-to-fine over the first steps (a
    /// deformable model's canonical window, or BARF's window of a model
    /// whose poses are refined): one footprint for every sample.
    pub fn coarse_to_fine_window(&self) -> bool {
        self.deformation
            .is_some_and(|d| d.canonical_window_steps > 0)
            || self
                .pose_refinement
                .is_some_and(|p| p.coarse_to_fine[1] > 0)
    }

    /// Code columns of the colour network's input (0 without codes).
    pub fn appearance_dims(&self) -> u32 {
        self.appearance.map_or(0, |a| a.dims)
    }

    /// The glue between the density and the colour network: SH width
    /// `degree^2`, the density network's output width, the appearance code's
    /// width, the default column order (SH first) and density activation
    /// (truncated exp).
    pub fn glue(&self) -> crate::oracle::field_glue::GlueConfig {
        crate::oracle::field_glue::GlueConfig {
            n_sh: self.dir_encoding.degree.pow(2),
            n_density: self.network.n_output,
            n_appearance: self.appearance_dims(),
            ..Default::default()
        }
    }

    /// The defaults that depend on the device `info` describes: on a CPU
    /// device (lavapipe) the hash-grid presets train [`CPU_BATCH_SAMPLES`]
    /// samples a batch rather than Instant-NGP's 2^18. A CPU's step time
    /// grows in proportion to the batch, so within a time budget four times
    /// the steps of a quarter of the samples each train faster: lego at
    /// 200x200 for 10 minutes on 2 cores reached 30.65 dB on its val views
    /// with 2^16 against 30.35 dB with 2^18 (BENCHMARKS.md, "Lego in 10
    /// minutes at the defaults"). GPUs keep 2^18, which they need to fill.
    /// The dense presets and batches already at most that are unchanged.
    ///
    /// A hash-grid preset's batch is also lowered (to a multiple of 256)
    /// where it would not fit the device: [`Self::batch_fit`] (the storage
    /// range, the heap, the workgroup count, with room for the sample
    /// compaction); [`Self::batch_fit_note`] says why.
    pub fn for_device(mut self, info: &crate::vk::DeviceInfo) -> Self {
        if info.device_type == "CPU" && self.dense.is_none() {
            self.batch_samples = self.batch_samples.min(CPU_BATCH_SAMPLES);
        }
        if self.dense.is_none() {
            let fit = self.batch_fit(info);
            if self.batch_samples > fit.compacted {
                self.batch_samples = (fit.compacted / 256 * 256).max(256);
            }
        }
        self
    }

    /// Floats per trained sample of a hash-grid model's widest per-sample
    /// buffer (all the hidden layers' activations of a network, the
    /// encoding, the colour network's input); and per marched sample (which
    /// the sample compaction's inference pass sees several times more of).
    pub fn floats_per_sample(&self) -> (u64, u64) {
        let enc = self.encoding.n_output_dims() as u64;
        let marched = [
            enc,
            self.network.n_output as u64,
            self.rgb_network.n_input as u64,
            self.dir_encoding.degree.pow(2) as u64,
        ]
        .into_iter()
        .max()
        .unwrap_or(1)
        .max(1);
        let trained = [
            marched,
            self.network.n_neurons as u64 * self.network.n_hidden_layers as u64,
            self.rgb_network.n_neurons as u64 * self.rgb_network.n_hidden_layers as u64,
        ]
        .into_iter()
        .max()
        .unwrap_or(1);
        (trained, marched)
    }

    /// The largest batches (trained samples) a hash-grid model fits on the
    /// device `info` describes: each per-sample buffer within
    /// `maxStorageBufferRange` and the largest heap, and one workgroup of
    /// [`SAMPLE_WORKGROUP`] invocations per sample within
    /// `maxComputeWorkGroupCount[0]`.
    pub fn batch_fit(&self, info: &crate::vk::DeviceInfo) -> BatchFit {
        let (trained, marched) = self.floats_per_sample();
        let bytes = match info.max_heap_bytes {
            0 => info.max_storage_buffer_range,
            h => info.max_storage_buffer_range.min(h),
        };
        let groups = info.max_workgroup_count[0] as u64 * SAMPLE_WORKGROUP as u64;
        let cap = |v: u64| v.min(u32::MAX as u64) as u32;
        let marched_fit = (bytes / (4 * marched)).min(groups);
        BatchFit {
            trained: cap((bytes / (4 * trained)).min(groups)),
            marched: cap(marched_fit),
            compacted: cap((bytes / (4 * trained)).min(marched_fit / 2)),
        }
    }

    /// Why [`Self::for_device`] lowered the batch below `asked` for the
    /// device's limits, if it did (for the CLI to print).
    pub fn batch_fit_note(&self, asked: u32, info: &crate::vk::DeviceInfo) -> Option<String> {
        let fit = self.batch_fit(info);
        (self.dense.is_none() && asked.min(CPU_BATCH_SAMPLES) > fit.compacted).then(|| {
            format!(
                "batch: {} samples, lowered to fit this device (maxStorageBufferRange {} MiB, \
                 largest heap {} MiB, maxComputeWorkGroupCount[0] {}: at most {} samples a \
                 batch with sample compaction); --batch-samples sets it",
                self.batch_samples,
                info.max_storage_buffer_range >> 20,
                info.max_heap_bytes >> 20,
                info.max_workgroup_count[0],
                fit.compacted
            )
        })
    }

    /// One line on what the model is: its encoding, grid, sampling and
    /// options (the CLI prints it before training).
    pub fn summary(&self) -> String {
        let s = &self.sampling;
        let mut out = if self.dense.is_some() {
            format!("{}: dense MLP", self.preset)
        } else {
            let e = &self.encoding;
            format!(
                "{}: hash grid of {} levels, 2^{} entries, N_max {:.0}",
                self.preset,
                e.n_levels,
                e.log2_hashmap_size,
                e.max_resolution()
            )
        };
        out += &format!(
            "; occupancy {} cascade(s) of {}^3, cone angle {}; {} samples a batch",
            s.cascades, s.grid_resolution, s.cone_angle, self.batch_samples
        );
        if self.contraction {
            out += &format!(
                "; scene contraction, undistorted within {:.2} scene boxes",
                self.contraction_box
            );
        }
        if self.dense.is_none() && self.encoding.footprint_weighting {
            out += "; hash levels weighted by the cone's footprint (Zip-NeRF)";
        }
        if let Some(a) = &self.appearance {
            out += &format!("; appearance codes of {} dims", a.dims);
        }
        if let Some(d) = &self.deformation {
            out += &format!(
                "; {:?} deformation of {} codes x {} dims, {}x{} MLP, window over {} steps, \
                 elastic {}, background {}",
                d.mode,
                d.images,
                d.encoding.code_dims,
                d.network.n_neurons,
                d.network.n_hidden_layers,
                d.alpha_steps,
                d.elastic_weight,
                d.background_weight
            );
        }
        if let Some(p) = &self.pose_refinement {
            out += &format!(
                "; pose refinement of {} cameras, lr {:e} to {:e} over {} steps, levels open \
                 over steps {}..{}",
                p.cameras,
                p.learning_rate,
                p.final_learning_rate,
                p.decay_steps,
                p.coarse_to_fine[0],
                p.coarse_to_fine[1]
            );
        }
        if s.near > 0.0 {
            out += &format!("; rays start {:.3} from the camera", s.near);
        }
        if s.distortion > 0.0 {
            out += &format!("; distortion loss {}", s.distortion);
        }
        out
    }

    /// [`ModelConfig::preset`] sized to a dataset: `instant_ngp`'s finest
    /// hash-grid resolution N_max follows [`n_max_for_image`] over the scene
    /// box; the occupancy grid gets the dataset's cascades, and steps grow
    /// with distance ([`cone_angle_for`]) where there are several.
    /// Unbounded scenes contract positions before the hash grid
    /// (`contraction`; N_max doubles, the box filling half the grid); without
    /// contraction N_max is multiplied by `2^(cascades - 1)` (as instant-ngp
    /// scales its `desired_resolution` by `aabb_scale`).
    pub fn preset_for(name: &str, dataset: &crate::data::Dataset) -> Result<Self> {
        Self::preset_for_with(name, dataset, None)
    }

    /// [`ModelConfig::preset_for`], with contraction on or off (`None`: on
    /// for unbounded scenes with outer cascades; it needs cascades).
    pub fn preset_for_with(
        name: &str,
        dataset: &crate::data::Dataset,
        contraction: Option<bool>,
    ) -> Result<Self> {
        let contraction = dataset.cascades > 1
            && contraction.unwrap_or(dataset.kind == crate::data::SceneKind::Unbounded);
        let inner = if contraction {
            contraction_box_for(dataset)
        } else {
            1.0
        };
        let mut cfg = match name {
            "instant_ngp" | "instant_ngp_mip" | "nerfies" => {
                // A contracted grid holds the uncontracted box in its middle
                // half: N_max doubles (not scaled up with the box as well,
                // see contraction_box_for). The scene box spans
                // 2^-(cascades-1) of an uncontracted grid.
                let reach = if contraction {
                    2
                } else {
                    1u32 << (dataset.cascades.clamp(1, 8) - 1)
                };
                let n_max = n_max_for_image(dataset.width.max(dataset.height)) * reach;
                match name {
                    "instant_ngp_mip" => Self::instant_ngp_mip(n_max),
                    "nerfies" => Self::nerfies(n_max, dataset.frames.len().max(1) as u32),
                    _ => Self::instant_ngp(n_max),
                }
            }
            other => Self::preset(other)?,
        };
        cfg.contraction = contraction && cfg.dense.is_none();
        if cfg.contraction {
            cfg.contraction_box = inner;
        }
        cfg.sampling.cascades = dataset.cascades;
        if dataset.cascades > 1 {
            cfg.sampling.cone_angle = cone_angle_for(dataset);
            // A grid refresh evaluates the density at every cell during
            // warm-up: 128^3 cells per cascade cost 5 cascades x 2.1M cells
            // = 11 s a refresh on 2 lavapipe cores (the generated unbounded
            // scene), more than the 16 steps between refreshes. 64^3 per
            // cascade keeps any number of cascades (up to 8) within the
            // 2.1M cells of one 128^3 grid.
            cfg.sampling.grid_resolution =
                cfg.sampling.grid_resolution.min(UNBOUNDED_GRID_RESOLUTION);
            // Compaction marches up to 4x the batch to find where each ray
            // ends; early in an unbounded scene's training rays end late (the
            // space between cameras and surfaces is still haze), so the
            // inference pass buys few dropped samples. On fox (--downscale
            // 4, 150 s, paired runs on 2 lavapipe cores): 165 steps and
            // 21.38 dB without it, 110 steps and 19.26 dB with it; on
            // test_colmap (300 s, 2026-12-25) 16.99 dB without it, 16.30 dB
            // with it.
            cfg.sampling.compact_samples = false;
        }
        if dataset.kind == crate::data::SceneKind::Unbounded {
            cfg.sampling.near = near_for(dataset);
        }
        Ok(cfg)
    }

    /// The named preset at its nominal size (`instant_ngp` with N_max = 2048,
    /// Instant-NGP's value for the 800-pixel synthetic scenes).
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "instant_ngp" => Ok(Self::instant_ngp(2048)),
            "instant_ngp_mip" => Ok(Self::instant_ngp_mip(2048)),
            "nerfies" => Ok(Self::nerfies(2048, 1)),
            "demo" => Ok(Self::demo()),
            "nerf" => Ok(Self::nerf()),
            "mip_nerf" => Ok(Self::mip_nerf()),
            "siren" => Ok(Self::siren()),
            "fourier" => Ok(Self::fourier()),
            other => Err(Error::Invalid(format!(
                "unknown preset '{other}'; available: {}",
                Self::PRESETS.join(", ")
            ))),
        }
    }

    /// Names of the presets.
    pub const PRESETS: &'static [&'static str] = &[
        "instant_ngp",
        "instant_ngp_mip",
        "nerfies",
        "demo",
        "nerf",
        "mip_nerf",
        "siren",
        "fourier",
    ];

    /// The parts [`ModelConfig::deterministic`] covers: the hash-grid
    /// presets' table, networks and optimiser. Refused, naming the kernel that
    /// has only float atomics: a dense model (its weight gradient), appearance
    /// codes and the deformation's warp codes (their gradients).
    fn validate_deterministic(&self) -> Result<()> {
        let unsupported = if self.dense.is_some() {
            Some((
                format!("the dense preset '{}'", self.preset),
                "the dense MLP's weight gradient (kernels::dense)",
            ))
        } else if self.deformation.is_some() {
            Some((
                format!("the deformable preset '{}'", self.preset),
                "the warp codes' gradient (glsl/deform_encode_backward.comp)",
            ))
        } else if self.appearance.is_some() {
            Some((
                "appearance codes".to_string(),
                "the appearance codes' gradient (glsl/appearance_backward.comp)",
            ))
        } else {
            None
        };
        match unsupported {
            Some((what, kernel)) => Err(Error::Invalid(format!(
                "deterministic training does not cover {what} yet: {kernel} adds with float \
                 atomics, whose order varies from run to run; train without --deterministic \
                 (ModelConfig.deterministic = false){}",
                if self.appearance.is_some() && self.dense.is_none() {
                    " or without --appearance"
                } else {
                    ""
                }
            ))),
            None => Ok(()),
        }
    }

    /// Checks that the pieces fit together; the message says what to change.
    pub fn validate(&self) -> Result<()> {
        if self.deterministic {
            self.validate_deterministic()?;
        }
        if let Some(p) = &self.pose_refinement {
            if self.dense.is_some() || self.contraction || self.deformation.is_some() {
                return Err(Error::Invalid(format!(
                    "preset '{}': pose refinement (--refine-poses) takes its gradient through \
                     the hash grid of a bounded static scene; it does not combine with a dense \
                     model, scene contraction or a deformation field",
                    self.preset
                )));
            }
            p.validate()?;
        }
        if let Some(d) = &self.deformation {
            if self.dense.is_some() || self.contraction {
                return Err(Error::Invalid(format!(
                    "preset '{}': the deformation field (Nerfies) goes in front of the hash \
                     grid of a bounded scene; it does not combine with a dense model or with \
                     scene contraction",
                    self.preset
                )));
            }
            d.validate()?;
        }
        if let Some(d) = &self.dense {
            if self.appearance.is_some() {
                return Err(Error::Invalid(format!(
                    "appearance codes apply to the Instant-NGP presets, not to the dense \
                     preset '{}'; drop --appearance (ModelConfig.appearance = None)",
                    self.preset
                )));
            }
            d.validate()?;
            if self.schedule.decay_interval == 0 && self.schedule.decay_start > 0 {
                return Err(Error::Invalid(
                    "schedule.decay_interval must be positive".into(),
                ));
            }
            return Ok(());
        }
        if let Some(a) = self.appearance {
            if a.dims == 0 || !a.dims.is_multiple_of(4) || a.dims > MAX_APPEARANCE_DIMS {
                return Err(Error::Invalid(format!(
                    "appearance.dims is {}; use a multiple of 4 from 4 to {MAX_APPEARANCE_DIMS} \
                     (or no appearance codes)",
                    a.dims
                )));
            }
            if a.images == 0 {
                return Err(Error::Invalid(
                    "appearance.images is 0; set it to the number of training images".into(),
                ));
            }
        }
        self.encoding.validate()?;
        if self.encoding.footprint_weighting && self.contraction {
            // The footprint is the cone's radius in the uncontracted grid's
            // units; contraction shrinks space by its local Jacobian, which
            // the footprint does not follow yet. Refused rather than
            // weighted wrongly.
            return Err(Error::Invalid(format!(
                "preset '{}': the footprint-weighted hash grid (encoding.footprint_weighting) \
                 is for bounded scenes; this model contracts space (contraction), which the \
                 footprint does not follow: train unbounded scenes with instant_ngp, or turn \
                 contraction off",
                self.preset
            )));
        }
        self.network.validate()?;
        self.rgb_network.validate()?;
        let enc_out = self.encoding.n_output_dims() as u32;
        if self.network.n_input != enc_out {
            return Err(Error::Invalid(format!(
                "network.n_input_dims is {} but the encoding outputs {enc_out} (n_levels x n_features_per_level)",
                self.network.n_input
            )));
        }
        if !(1..=4).contains(&self.dir_encoding.degree) {
            return Err(Error::Invalid(format!(
                "dir_encoding.degree is {}; use 1 to 4",
                self.dir_encoding.degree
            )));
        }
        let rgb_in =
            self.dir_encoding.degree.pow(2) + self.network.n_output + self.appearance_dims();
        if self.rgb_network.n_input != rgb_in {
            return Err(Error::Invalid(format!(
                "rgb_network.n_input_dims is {} but degree^2 + network.n_output_dims + \
                 appearance.dims is {rgb_in}; build the configuration with \
                 ModelConfig::with_appearance",
                self.rgb_network.n_input
            )));
        }
        if self.rgb_network.n_output != 3 {
            return Err(Error::Invalid(format!(
                "rgb_network.n_output_dims is {}; the colour network outputs RGB (3)",
                self.rgb_network.n_output
            )));
        }
        if self.batch_samples == 0 {
            return Err(Error::Invalid("batch_samples must be at least 1".into()));
        }
        Ok(())
    }
}

/// [`near_for`]'s fraction of the nearest depth bound: rays start in front
/// of the nearest surface any view sees, a fifth of its depth to spare (a
/// bound from sparse points is a percentile: a few points lie nearer). The
/// bounds are z-depths, so a ray's distance to that surface is at least as
/// long. On test_colmap (`--downscale 4 --steps 1000`, its 3 val views,
/// 2026-12-25): 16.27 dB at 0.5 (the earlier value), 18.60 dB at 0.8 and
/// 19.21 dB at 0.91, within the 0.7 dB two runs of one configuration
/// differ by; the space between half and 0.8 of the way to the subject is
/// where each camera grew a haze that renders its own photo and no other.
pub const NEAR_FRACTION: f32 = 0.8;

/// The near distance of an unbounded scene: [`NEAR_FRACTION`] of the least
/// near depth bound over its views (COLMAP's sparse points at each view's
/// 0.1 percentile depth, LLFF's bounds, the generator's exact depth); 0
/// where no view has bounds (Instant-NGP's `transforms.json`). Inside an
/// unbounded scene's march domain every camera can fill the space just in
/// front of it with a haze that renders its own photo and no other (the
/// held-out views then look through it); no surface is that close.
pub fn near_for(dataset: &crate::data::Dataset) -> f32 {
    dataset
        .frames
        .iter()
        .filter_map(|f| f.bounds)
        .map(|[near, _]| near)
        .filter(|n| n.is_finite() && *n > 0.0)
        .fold(None, |m: Option<f32>, n| Some(m.map_or(n, |m| m.min(n))))
        .map_or(0.0, |n| NEAR_FRACTION * n)
}

/// Margin of [`contraction_box_for`] beyond the farthest camera.
pub const CONTRACTION_CAMERA_MARGIN: f32 = 1.1;

/// The uncontracted box of a contracted model of `dataset`, in scene-box
/// sides: large enough to hold every training camera with
/// [`CONTRACTION_CAMERA_MARGIN`] (L-infinity distance from the box's centre),
/// at least the scene box and at most the march domain. Cameras in the
/// contracted shell see the space in front of them squeezed to a few coarse
/// cells, which the model fills with haze. On the generated unbounded scene
/// (`vknerf generate --layout unbounded --views 48 --size 64 --seed 3`:
/// cameras at distance 4 around a box of half-side 1.5; `train --steps
/// 200`, held-out val): 19.78 dB / SSIM 0.45 with the scene box as the
/// uncontracted box, 21.11 dB / 0.55 with this one (2.93 boxes); N_max
/// scaled up with the box as well (1502 instead of 512) overfits: 18.51 dB /
/// 0.30.
pub fn contraction_box_for(dataset: &crate::data::Dataset) -> f32 {
    let centre = dataset.aabb.center();
    let half = 0.5 * dataset.aabb.size().max_element();
    let far = dataset
        .frames
        .iter()
        .map(|f| (f.camera.origin() - centre).abs().max_element())
        .fold(0.0f32, f32::max);
    let widest = (1u32 << (dataset.cascades.clamp(1, 8) - 1)) as f32;
    if half <= 0.0 || !far.is_finite() {
        return 1.0;
    }
    (CONTRACTION_CAMERA_MARGIN * far / half).clamp(1.0, widest)
}

/// N_max for images of `side` pixels (the longer side): 2048 at 800 pixels,
/// Instant-NGP's value for the synthetic scenes, in proportion below that,
/// rounded up to a power of two, from 64 to 2048. Levels finer than the
/// images resolve only add hash collisions: on lego at 200 pixels, 300 steps
/// reached 26.52 dB (val) with N_max = 512 against 25.91 dB with 2048.
pub fn n_max_for_image(side: u32) -> u32 {
    ((2048 * side as u64).div_ceil(800) as u32)
        .next_power_of_two()
        .clamp(64, 2048)
}

#[cfg(test)]
mod tests {
    use super::{
        cone_angle_for_focal, n_max_for_image, time_code, UNBOUNDED_CONE_ANGLE,
        UNBOUNDED_CONE_ANGLE_MAX,
    };

    #[test]
    fn the_cone_angle_follows_the_pixel_footprint() {
        // Instant-NGP's 1/256 on fox at full resolution, where it was tuned.
        assert!((cone_angle_for_focal(1375.52) - UNBOUNDED_CONE_ANGLE).abs() < 1e-7);
        // Fox at --downscale 4 (fl_x 343.9): 1/64, the coarsest measured.
        let quarter = cone_angle_for_focal(1375.52 / 4.0);
        assert!((quarter - 1.0 / 64.0).abs() < 1e-6, "{quarter}");
        // Never finer than Instant-NGP's, never coarser than the cap.
        assert_eq!(cone_angle_for_focal(4000.0), UNBOUNDED_CONE_ANGLE);
        assert_eq!(cone_angle_for_focal(50.0), UNBOUNDED_CONE_ANGLE_MAX);
        // Between: a step spans the same pixel footprints at any focal.
        let a = cone_angle_for_focal(700.0);
        assert!((a * 700.0 - 1375.52 / 256.0).abs() < 1e-4, "{a}");
        // A longer focal length (finer pixels) never gets coarser steps.
        let mut last = f32::MAX;
        for f in (10..5000).step_by(7) {
            let a = cone_angle_for_focal(f as f32);
            assert!(a <= last, "focal {f}: {a} after {last}");
            last = a;
        }
    }

    #[test]
    fn a_time_code_is_its_fourier_features() {
        let c = time_code(0.0, 8);
        assert_eq!(c, vec![0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0]);
        let t = 0.3f32;
        let c = time_code(t, 5);
        let pi = std::f32::consts::PI;
        let want = [
            (pi * t).sin(),
            (pi * t).cos(),
            (2.0 * pi * t).sin(),
            (2.0 * pi * t).cos(),
            (4.0 * pi * t).sin(),
        ];
        for (a, b) in c.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{c:?} against {want:?}");
        }
        // No two instants of a capture share a code: the lowest frequency
        // alone (cos(pi t)) falls strictly over [0, 1].
        let codes: Vec<Vec<f32>> = (0..=100).map(|i| time_code(i as f32 / 100.0, 8)).collect();
        for w in codes.windows(2) {
            assert!(
                w[1][1] < w[0][1],
                "cos(pi t) does not fall: {:?} {:?}",
                w[0],
                w[1]
            );
        }
    }

    #[test]
    fn n_max_follows_the_image_size() {
        assert_eq!(n_max_for_image(800), 2048);
        assert_eq!(n_max_for_image(400), 1024);
        assert_eq!(n_max_for_image(200), 512);
        assert_eq!(n_max_for_image(100), 256);
        // The demo's 128-pixel scene: 327.7 rounds up to 512, its preset's value.
        assert_eq!(n_max_for_image(128), 512);
        assert_eq!(n_max_for_image(1920), 2048);
        assert_eq!(n_max_for_image(8), 64);
    }
}
