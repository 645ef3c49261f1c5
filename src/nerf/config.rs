//! Model configuration: a serde struct with tiny-cuda-nn's / instant-ngp's key
//! names (`encoding`, `network`, `rgb_network`, `dir_encoding`, `optimizer`),
//! presets as functions, stored inside every checkpoint.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::oracle::adam::AdamConfig;
use crate::oracle::hash_encode::HashGridConfig;
use crate::oracle::mlp::{MlpConfig, OutputActivation};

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
    /// Grid resolution per axis.
    pub grid_resolution: u32,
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
    /// Colour network: [SH(dir) | density outputs] -> RGB (sigmoid).
    pub rgb_network: MlpConfig,
    /// Adam's settings.
    pub optimizer: AdamConfig,
    /// Learning-rate schedule.
    pub schedule: ScheduleConfig,
    /// Ray marching and the occupancy grid.
    pub sampling: SamplingConfig,
    /// Samples per training batch (the ray count adapts to reach it).
    pub batch_samples: u32,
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
                density_decay: 0.95,
                density_threshold: 0.01,
                update_interval: 16,
                warmup_steps: 256,
                cone_angle: 0.0,
                max_samples_per_ray: 1024,
                transmittance_threshold: 1e-4,
                compact_samples: true,
            },
            batch_samples: 1 << 18,
        }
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

    /// The named preset (`vknerf presets` lists them).
    /// The glue between the density and the colour network: SH width
    /// `degree^2`, the density network's output width, the default column
    /// order (SH first) and density activation (truncated exp).
    pub fn glue(&self) -> crate::oracle::field_glue::GlueConfig {
        crate::oracle::field_glue::GlueConfig {
            n_sh: self.dir_encoding.degree.pow(2),
            n_density: self.network.n_output,
            ..Default::default()
        }
    }

    /// [`ModelConfig::preset`] sized to a dataset's images: `instant_ngp`'s
    /// finest hash-grid resolution N_max follows [`n_max_for_image`].
    pub fn preset_for(name: &str, dataset: &crate::data::Dataset) -> Result<Self> {
        match name {
            "instant_ngp" => Ok(Self::instant_ngp(n_max_for_image(
                dataset.width.max(dataset.height),
            ))),
            other => Self::preset(other),
        }
    }

    /// The named preset at its nominal size (`instant_ngp` with N_max = 2048,
    /// Instant-NGP's value for the 800-pixel synthetic scenes).
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "instant_ngp" => Ok(Self::instant_ngp(2048)),
            "demo" => Ok(Self::demo()),
            other => Err(Error::Invalid(format!(
                "unknown preset '{other}'; available: {}",
                Self::PRESETS.join(", ")
            ))),
        }
    }

    /// Names of the presets.
    pub const PRESETS: &'static [&'static str] = &["instant_ngp", "demo"];

    /// Checks that the pieces fit together; the message says what to change.
    pub fn validate(&self) -> Result<()> {
        self.encoding.validate()?;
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
        let rgb_in = self.dir_encoding.degree.pow(2) + self.network.n_output;
        if self.rgb_network.n_input != rgb_in {
            return Err(Error::Invalid(format!(
                "rgb_network.n_input_dims is {} but degree^2 + network.n_output_dims is {rgb_in}",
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
    use super::n_max_for_image;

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
