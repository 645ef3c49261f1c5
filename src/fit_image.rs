//! `vknerf fit-image`: fit one image (pixel coordinate -> RGB) with five
//! coordinate networks and compare them, the 2-D experiment behind NeRF's
//! positional encoding, Fourier features (Tancik et al. 2020), SIREN
//! (Sitzmann et al. 2020) and Instant-NGP's hash grid.
//!
//! Everything runs on the device with the existing kernels:
//!
//! | method    | input                                                        | network                                  |
//! |-----------|--------------------------------------------------------------|------------------------------------------|
//! | `relu`    | pixel centre in [-1, 1]^2                                    | ReLU MLP `width` x `depth`, 3 sigmoid    |
//! | `pe`      | NeRF's positional encoding, L = 10 octaves, identity kept    | the same MLP                             |
//! | `fourier` | 128 Gaussian random Fourier features, sigma 10               | the same MLP                             |
//! | `siren`   | pixel centre in [-1, 1]^2                                    | SIREN `width` x `depth`, w0 = 30, linear |
//! | `hash`    | 16-level hash grid (F = 2, T = 2^17, N_min 16, N_max = side) | ReLU MLP 64 x 2, 3 sigmoid               |
//!
//! SIREN's linear output `o` is fitted in [-1, 1], as in the paper: the colour
//! is `0.5 o + 0.5`. Evaluation clamps every colour to [0, 1] (the image one
//! would display); the training loss does not (its gradient would vanish
//! outside the range).
//!
//! **The hash grid is 3-D** ([`HashEncoding`]): a 2-D image is fitted through
//! the `z = 0.5` slice of a 3-D grid, positions `(u, v, 0.5)` with `u, v` the
//! pixel centres in [0, 1]. Since a level's vertex coordinate is
//! `p * scale + 0.5`, `z = 0.5` usually falls between two vertex planes, so each
//! level interpolates trilinearly between two z-planes at a fixed fraction:
//! 8 corner lookups per level where a 2-D grid would need 4, and twice the
//! table entries touched (the hash spreads both planes over the same table).
//! Dense levels allocate `res^3` entries of which two planes are used.
//!
//! Training: the mean over a batch of pixels of the squared colour error
//! summed over channels (`glsl/fit_image_loss.comp`); `batch` random pixels per
//! step (drawn uniformly with replacement, seeded), or the whole image in
//! order when the batch covers it. Adam on every parameter group with the
//! learning rate decayed exponentially to `lr_decay` times its start over
//! the run (the same schedule for every method): the ReLU MLPs (relu, pe,
//! fourier, hash) `lr` 1e-2 (Instant-NGP's), betas (0.9, 0.999), epsilon
//! 1e-8; the hash table lr 1e-2 with Instant-NGP's betas (0.9, 0.99), epsilon
//! 1e-15, sparse (untouched entries keep their value and moments); SIREN
//! 1e-3. The papers use 1e-3 (Fourier features) and 1e-4 (SIREN) over
//! thousands of full-image steps; in the few hundred steps this tool runs on a
//! CPU device those are far from converged (64 x 64 generated image, width 64,
//! 300 steps of 2048 pixels: fourier 14.8 / 24.1 / 31.3 dB at lr 1e-3 / 3e-3 /
//! 1e-2, pe 12.9 / 18.4 / 22.2, relu 10.6 / - / 11.6, hash 34.8 / - / 45.5; SIREN
//! 14.1 dB at 1e-4 (width 64, 4096 pixels), 24.0 at 1e-3, 28.1 at 3e-3). The
//! flags `--lr`, `--siren-lr` and `--hash-lr` restore the papers' values.
//!
//! Defaults are sized for lavapipe on two cores (`--compare` on a 256 x 256
//! image in about ten minutes): width 64 (a step of 16384 pixels costs
//! about 4 to 5 times as much at 128 on lavapipe); Tancik et al. use m = 256 Fourier features, the default here is
//! 128 because the first layer's weight gradient dominates the step at 512
//! inputs (1.5 s per step of 16384 pixels at width 64 on lavapipe).
//!
//! Evaluation: every `eval_every` steps (and at step 0 and the last step) the
//! whole image is predicted on the device in batch-sized chunks; the loss
//! kernel writes the clamped reconstruction and per-pixel squared errors,
//! `reduce_sum` adds them, and only the sum (8 bytes) is read back for the
//! PSNR (`10 log10(1 / MSE)`, MSE over pixels and channels, peak 1). The
//! reconstruction itself is read back once, at the end. Training time is host
//! wall time of the training submissions (coordinate uploads included),
//! evaluation excluded; the first dispatch of every pipeline (lavapipe
//! compiles at first use) happens in an untimed warm-up step run with a zero
//! learning rate whose Adam moments are then cleared.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Instant;

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::kernels::adam::Adam;
use crate::kernels::dense::DenseMlp;
use crate::kernels::fourier_encode::{FourierConfig, FourierEncoding};
use crate::kernels::hash_encode::{HashEncoding, HashGridConfig};
use crate::kernels::reduce::ReduceSum;
use crate::oracle::adam::AdamConfig;
use crate::oracle::dense::{DenseActivation, DenseConfig};
use crate::push_constants;
use crate::rng::Rng;
use crate::shaders;
use crate::vk::{Bind, Buffer, Context, Pipeline, PipelineDesc, Recorder, Spec};

// ---------------------------------------------------------------------------
// Methods and options
// ---------------------------------------------------------------------------

/// A coordinate network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// ReLU MLP on raw coordinates.
    Relu,
    /// NeRF's positional encoding, then the ReLU MLP.
    Pe,
    /// Gaussian random Fourier features, then the ReLU MLP.
    Fourier,
    /// SIREN: sine activations on raw coordinates.
    Siren,
    /// Multiresolution hash grid, then a small ReLU MLP.
    Hash,
}

impl Method {
    /// Every method, in the order `--compare` runs and draws them.
    pub const ALL: [Method; 5] = [
        Method::Relu,
        Method::Pe,
        Method::Fourier,
        Method::Siren,
        Method::Hash,
    ];

    /// The name `--method` takes.
    pub fn name(self) -> &'static str {
        match self {
            Method::Relu => "relu",
            Method::Pe => "pe",
            Method::Fourier => "fourier",
            Method::Siren => "siren",
            Method::Hash => "hash",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s.trim().to_ascii_lowercase())
            .ok_or_else(|| {
                Error::Invalid(format!(
                    "--method '{s}' is unknown; use relu, pe, fourier, siren or hash"
                ))
            })
    }
}

/// Hyper-parameters of a fit (see the module documentation for what each
/// method does with them).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FitOptions {
    /// Training steps.
    pub steps: u32,
    /// Pixels per step (the whole image when it has fewer).
    pub batch: u32,
    /// Evaluate the full image every this many steps (0: only at the start and end).
    pub eval_every: u32,
    /// Seed of the initialisation, the Fourier matrix and the pixel sampling.
    pub seed: u64,
    /// Hidden width of the relu, pe, fourier and siren networks.
    pub width: u32,
    /// Their hidden layers.
    pub depth: u32,
    /// Hidden width of the hash method's MLP.
    pub hash_width: u32,
    /// Its hidden layers.
    pub hash_depth: u32,
    /// Adam learning rate of the ReLU MLPs (relu, pe, fourier, hash).
    pub lr: f32,
    /// Adam learning rate of SIREN.
    pub siren_lr: f32,
    /// Adam learning rate of the hash table.
    pub hash_lr: f32,
    /// Learning-rate factor reached at the last step (exponential decay; 1: constant).
    pub lr_decay: f32,
    /// Octaves L of the positional encoding.
    pub pe_frequencies: u32,
    /// Gaussian Fourier features m.
    pub fourier_features: u32,
    /// Their scale sigma.
    pub fourier_sigma: f32,
    /// SIREN's w0.
    pub siren_w0: f32,
    /// Hash grid levels.
    pub hash_levels: u32,
    /// log2 of the hash table size T per level.
    pub hash_log2_size: u32,
    /// Coarsest hash grid resolution.
    pub hash_base_resolution: u32,
    /// Finest resolution (None: the image's longer side).
    pub hash_max_resolution: Option<u32>,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            steps: 500,
            batch: 1 << 14,
            eval_every: 50,
            seed: 0,
            width: 64,
            depth: 3,
            hash_width: 64,
            hash_depth: 2,
            lr: 1e-2,
            siren_lr: 1e-3,
            hash_lr: 1e-2,
            lr_decay: 0.1,
            pe_frequencies: 10,
            fourier_features: 128,
            fourier_sigma: 10.0,
            siren_w0: 30.0,
            hash_levels: 16,
            hash_log2_size: 17,
            hash_base_resolution: 16,
            hash_max_resolution: None,
        }
    }
}

impl FitOptions {
    /// Checks the options; the message names the flag to change.
    pub fn validate(&self) -> Result<()> {
        let bad = |flag: &str, why: &str| Err(Error::Invalid(format!("--{flag}: {why}")));
        if self.steps == 0 {
            return bad("steps", "must be at least 1");
        }
        if self.batch == 0 {
            return bad("batch", "must be at least 1");
        }
        if self.width == 0 || self.depth == 0 || self.hash_width == 0 || self.hash_depth == 0 {
            return bad("width", "widths and depths must be at least 1");
        }
        for (flag, lr) in [
            ("lr", self.lr),
            ("siren-lr", self.siren_lr),
            ("hash-lr", self.hash_lr),
            ("lr-decay", self.lr_decay),
        ] {
            if !(lr.is_finite() && lr > 0.0) {
                return bad(flag, "must be a positive number");
            }
        }
        if !(self.fourier_sigma.is_finite() && self.fourier_sigma > 0.0) {
            return bad("fourier-sigma", "must be a positive number");
        }
        if self.pe_frequencies == 0 || self.fourier_features == 0 {
            return bad("pe-frequencies", "encodings need at least one frequency");
        }
        Ok(())
    }

    /// The learning-rate factor of step `step` (1-based): `lr_decay^((step - 1) / steps)`.
    pub fn lr_factor(&self, step: u32) -> f32 {
        let t = step.saturating_sub(1) as f64 / self.steps.max(1) as f64;
        (self.lr_decay as f64).powf(t) as f32
    }
}

// ---------------------------------------------------------------------------
// The target image
// ---------------------------------------------------------------------------

/// The image to fit: linear float RGB in [0, 1], `[h, w, 3]` row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct FitTarget {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `[h, w, 3]` colours.
    pub rgb: Vec<f32>,
    /// Where it came from (a path, or `generated`).
    pub source: String,
}

impl FitTarget {
    /// Loads a PNG or JPEG, composites alpha on white, and resizes it (area-
    /// averaging triangle filter) so that its longer side is `size` pixels
    /// (`size` 0: keep the file's size). Errors name the file.
    pub fn load(path: &Path, size: u32) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|source| Error::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let img = image::load_from_memory(&bytes).map_err(|e| {
            Error::Invalid(format!(
                "--image {}: not a readable PNG or JPEG ({e})",
                path.display()
            ))
        })?;
        let img = img.into_rgba32f();
        let (w0, h0) = img.dimensions();
        let img = if size > 0 && w0.max(h0) != size {
            let scale = size as f64 / w0.max(h0) as f64;
            let w = ((w0 as f64 * scale).round() as u32).max(1);
            let h = ((h0 as f64 * scale).round() as u32).max(1);
            image::imageops::resize(&img, w, h, image::imageops::FilterType::Triangle)
        } else {
            img
        };
        let (width, height) = img.dimensions();
        // Composite on white (straight alpha).
        let rgb = img
            .pixels()
            .flat_map(|p| {
                let a = p.0[3].clamp(0.0, 1.0);
                [0, 1, 2].map(|c| (p.0[c].clamp(0.0, 1.0) * a + (1.0 - a)).clamp(0.0, 1.0))
            })
            .collect();
        Ok(FitTarget {
            width,
            height,
            rgb,
            source: path.display().to_string(),
        })
    }

    /// The procedural test image, `size` x `size`: a smooth colour gradient
    /// with, per quadrant, a checkerboard (16 cells across the image), concentric
    /// rings (bands 1/48 of the side), a sharp-edged disc with a square hole,
    /// and stripes whose frequency grows across the quadrant (a chirp): sharp
    /// edges and detail down to a few pixels at 64 x 64, which a ReLU MLP on raw
    /// coordinates blurs.
    pub fn generated(size: u32) -> Self {
        let size = size.max(1);
        let mut rgb = Vec::with_capacity(3 * (size * size) as usize);
        for y in 0..size {
            for x in 0..size {
                let u = (x as f32 + 0.5) / size as f32;
                let v = (y as f32 + 0.5) / size as f32;
                rgb.extend_from_slice(&generated_pixel(u, v));
            }
        }
        FitTarget {
            width: size,
            height: size,
            rgb,
            source: "generated".into(),
        }
    }

    /// Pixels in the image.
    pub fn n_pixels(&self) -> u32 {
        self.width * self.height
    }

    /// PSNR of predicting every pixel as the image's mean colour: the floor
    /// any fit should clear by far.
    pub fn mean_colour_psnr(&self) -> f64 {
        let n = self.n_pixels() as usize;
        let mut mean = [0f64; 3];
        for p in self.rgb.chunks_exact(3) {
            for c in 0..3 {
                mean[c] += p[c] as f64 / n as f64;
            }
        }
        let pred: Vec<f32> = (0..n).flat_map(|_| mean.map(|m| m as f32)).collect();
        crate::eval::metrics::psnr(&pred, &self.rgb)
    }

    /// Pixel-centre coordinates `[n, 2]` in [-1, 1]^2 (x right, y down).
    pub fn coords_ndc(&self, pixels: impl Iterator<Item = u32>) -> Vec<f32> {
        let (w, h) = (self.width as f32, self.height as f32);
        pixels
            .flat_map(|i| {
                let (x, y) = ((i % self.width) as f32, (i / self.width) as f32);
                [2.0 * (x + 0.5) / w - 1.0, 2.0 * (y + 0.5) / h - 1.0]
            })
            .collect()
    }

    /// Hash-grid positions `[n, 3]`: `(u, v, 0.5)` with `u, v` in [0, 1].
    pub fn coords_grid(&self, pixels: impl Iterator<Item = u32>) -> Vec<f32> {
        let (w, h) = (self.width as f32, self.height as f32);
        pixels
            .flat_map(|i| {
                let (x, y) = ((i % self.width) as f32, (i / self.width) as f32);
                [(x + 0.5) / w, (y + 0.5) / h, 0.5]
            })
            .collect()
    }
}

/// One pixel of [`FitTarget::generated`] at `(u, v)` in [0, 1]^2.
fn generated_pixel(u: f32, v: f32) -> [f32; 3] {
    let mut c = [0.2 + 0.6 * u, 0.25 + 0.5 * v, 0.7 - 0.4 * u * v];
    if u < 0.5 && v < 0.5 {
        // Checkerboard: 8 x 8 cells in the quadrant.
        let (cx, cy) = ((u * 16.0).floor() as i32, (v * 16.0).floor() as i32);
        if (cx + cy) % 2 == 0 {
            c = [0.95, 0.93, 0.85];
        } else {
            c = [0.08, 0.1, 0.2];
        }
    } else if u >= 0.5 && v < 0.5 {
        // Concentric rings around the quadrant's centre.
        let r = ((u - 0.75).powi(2) + (v - 0.25).powi(2)).sqrt();
        if r < 0.22 {
            c = if (r * 48.0).floor() as i32 % 2 == 0 {
                [0.95, 0.55, 0.1]
            } else {
                [0.1, 0.45, 0.5]
            };
        }
    } else if u < 0.5 {
        // A disc with a square hole.
        let (dx, dy) = (u - 0.25, v - 0.75);
        if dx.abs() < 0.06 && dy.abs() < 0.06 {
            c = [0.15, 0.2, 0.85];
        } else if dx * dx + dy * dy < 0.19 * 0.19 {
            c = [0.85, 0.1, 0.12];
        }
    } else {
        // Stripes of growing frequency (a chirp) across the quadrant.
        let t = (u - 0.5) * 2.0;
        let phase = 6.0 * t + 14.0 * t * t;
        if phase.floor() as i32 % 2 == 0 {
            c = [0.95, 0.85, 0.2];
        } else {
            c = [0.35, 0.1, 0.45];
        }
        if v > 0.9 {
            c = [0.05, 0.05, 0.05];
        }
    }
    c
}

// ---------------------------------------------------------------------------
// The loss kernel: glsl/fit_image_loss.comp, its wrapper and oracle
// ---------------------------------------------------------------------------

push_constants! {
    /// Mirrors `Push` in `glsl/fit_image_loss.comp`.
    pub struct FitImageLossPush {
        pub n: u32,
        pub base: u32,
        pub out_scale: f32,
        pub out_offset: f32,
        pub grad_scale: f32,
    }
}

/// The L2 image loss and its evaluation pass (`glsl/fit_image_loss.comp`).
/// Oracle: [`fit_image_loss_train`], [`fit_image_loss_eval`].
pub struct FitImageLoss {
    train: Pipeline,
    eval: Pipeline,
    /// Bound where a mode has no use for a binding.
    unused: Buffer,
}

impl FitImageLoss {
    /// Builds both pipelines (256-wide workgroups, or the device's maximum).
    pub fn new(ctx: &Context) -> Result<Self> {
        let wg = ctx.info().max_workgroup_invocations.min(256);
        let pipeline = |eval: bool| {
            ctx.create_pipeline(
                &PipelineDesc::new("fit_image_loss", shaders::FIT_IMAGE_LOSS, 6)
                    .push::<FitImageLossPush>()
                    .local_size([wg, 1, 1])
                    .spec(&[(3, Spec::Bool(eval))]),
            )
        };
        Ok(FitImageLoss {
            train: pipeline(false)?,
            eval: pipeline(true)?,
            unused: ctx.create_buffer("fit_image_loss unused", 16)?,
        })
    }

    /// Training: `pred` `[n, 3]` raw outputs, `indices` `[n]` u32 target pixels,
    /// `target` `[P, 3]` -> `d_pred` `[n, 3]` (the gradient of `grad_scale`
    /// times the summed squared error) and `sq_err` `[n]` (per sample, summed over
    /// channels), both overwritten. Colour = `out_scale * o + out_offset`.
    #[allow(clippy::too_many_arguments)]
    pub fn record_train<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        pred: &'a Buffer,
        indices: &'a Buffer,
        target: &'a Buffer,
        d_pred: &'a Buffer,
        sq_err: &'a Buffer,
        n: u32,
        out_scale: f32,
        out_offset: f32,
        grad_scale: f32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let k = "fit_image_loss";
        let n64 = n as u64;
        pred.require(k, "pred", 12 * n64)?;
        indices.require(k, "indices", 4 * n64)?;
        d_pred.require(k, "d_pred", 12 * n64)?;
        sq_err.require(k, "sq_err", 4 * n64)?;
        let push = FitImageLossPush {
            n,
            base: 0,
            out_scale,
            out_offset,
            grad_scale,
        };
        rec.dispatch(
            &self.train,
            &[
                Bind::Read(pred),
                Bind::Read(indices),
                Bind::Read(target),
                Bind::Write(d_pred),
                Bind::Write(sq_err),
                Bind::Write(&self.unused),
            ],
            bytemuck::bytes_of(&push),
            [self.train.groups_for(n64), 1, 1],
        )
    }

    /// Evaluation of pixels `base .. base + n`: `pred` `[n, 3]` raw outputs ->
    /// `recon[base + i]` = the clamped colour, `sq_err[base + i]` = its squared
    /// error summed over channels (`recon` `[P, 3]`, `sq_err` `[P]`).
    #[allow(clippy::too_many_arguments)]
    pub fn record_eval<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        pred: &'a Buffer,
        target: &'a Buffer,
        sq_err: &'a Buffer,
        recon: &'a Buffer,
        base: u32,
        n: u32,
        out_scale: f32,
        out_offset: f32,
    ) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        let k = "fit_image_loss";
        let end = base as u64 + n as u64;
        pred.require(k, "pred", 12 * n as u64)?;
        target.require(k, "target", 12 * end)?;
        sq_err.require(k, "sq_err", 4 * end)?;
        recon.require(k, "recon", 12 * end)?;
        let push = FitImageLossPush {
            n,
            base,
            out_scale,
            out_offset,
            grad_scale: 0.0,
        };
        rec.dispatch(
            &self.eval,
            &[
                Bind::Read(pred),
                Bind::Read(&self.unused),
                Bind::Read(target),
                Bind::Write(&self.unused),
                Bind::Write(sq_err),
                Bind::Write(recon),
            ],
            bytemuck::bytes_of(&push),
            [self.eval.groups_for(n as u64), 1, 1],
        )
    }
}

/// Oracle of the TRAIN pass of `glsl/fit_image_loss.comp`: `(d_pred [n, 3], sq_err [n])`.
pub fn fit_image_loss_train(
    pred: &[f32],
    indices: &[u32],
    target: &[f32],
    out_scale: f32,
    out_offset: f32,
    grad_scale: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = indices.len();
    let mut d_pred = vec![0.0; 3 * n];
    let mut sq_err = vec![0.0; n];
    for (i, &p) in indices.iter().enumerate() {
        let mut err = 0.0f32;
        for ch in 0..3 {
            let c = out_scale * pred[3 * i + ch] + out_offset;
            let d = c - target[3 * p as usize + ch];
            err += d * d;
            d_pred[3 * i + ch] = grad_scale * 2.0 * out_scale * d;
        }
        sq_err[i] = err;
    }
    (d_pred, sq_err)
}

/// Oracle of the EVAL pass of `glsl/fit_image_loss.comp` over pixels
/// `base .. base + n` (`n = pred.len() / 3`): `(sq_err [n], recon [n, 3])`
/// for those pixels.
pub fn fit_image_loss_eval(
    pred: &[f32],
    target: &[f32],
    base: usize,
    out_scale: f32,
    out_offset: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = pred.len() / 3;
    let mut sq_err = vec![0.0; n];
    let mut recon = vec![0.0; 3 * n];
    for i in 0..n {
        let mut err = 0.0f32;
        for ch in 0..3 {
            let c = (out_scale * pred[3 * i + ch] + out_offset).clamp(0.0, 1.0);
            recon[3 * i + ch] = c;
            let d = c - target[3 * (base + i) + ch];
            err += d * d;
        }
        sq_err[i] = err;
    }
    (sq_err, recon)
}

// ---------------------------------------------------------------------------
// A fit on the device
// ---------------------------------------------------------------------------

/// One evaluation of the full image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EvalPoint {
    /// Steps done.
    pub step: u32,
    /// Training seconds so far (evaluation and warm-up excluded).
    pub seconds: f64,
    /// PSNR of the clamped reconstruction (dB).
    pub psnr: f64,
}

/// The outcome of one method's fit.
#[derive(Debug, Clone, Serialize)]
pub struct FitReport {
    /// The method.
    pub method: Method,
    /// What it is, in words (encoding, network, learning rates).
    pub description: String,
    /// Trainable parameters (MLP plus hash table).
    pub n_params: usize,
    /// Steps run.
    pub steps: u32,
    /// Pixels per step.
    pub batch: u32,
    /// PSNR curve.
    pub curve: Vec<EvalPoint>,
    /// PSNR at the end.
    pub final_psnr: f64,
    /// Training seconds (evaluation and warm-up excluded).
    pub train_seconds: f64,
    /// Mean training milliseconds per step.
    pub ms_per_step: f64,
    /// Seconds of the untimed warm-up (pipeline compiles).
    pub warmup_seconds: f64,
    /// Seconds of all evaluations together.
    pub eval_seconds: f64,
    /// Mean device milliseconds per training step by stage (timestamp
    /// queries; empty where the device has none).
    pub stage_ms: Vec<(String, f64)>,
    /// The final reconstruction, `[h, w, 3]` in [0, 1].
    #[serde(skip)]
    pub reconstruction: Vec<f32>,
}

/// Values, gradient and Adam moments of one parameter group.
struct Params {
    values: Buffer,
    grads: Buffer,
    m: Buffer,
    v: Buffer,
    len: u32,
}

impl Params {
    fn new(ctx: &Context, name: &str, init: &[f32]) -> Result<Self> {
        let bytes = 4 * init.len() as u64;
        Ok(Params {
            values: ctx.buffer_from(name, init)?,
            grads: ctx.create_buffer(&format!("{name} grads"), bytes)?,
            m: ctx.create_buffer(&format!("{name} adam m"), bytes)?,
            v: ctx.create_buffer(&format!("{name} adam v"), bytes)?,
            len: init.len() as u32,
        })
    }
}

enum Encoder {
    /// Coordinates straight into the network.
    Raw,
    /// Positional encoding or Gaussian Fourier features.
    Fourier(Box<FourierEncoding>),
    /// The hash grid and its table.
    Hash(Box<HashEncoding>, Box<Params>),
}

/// The network, parameters and buffers of one method's fit.
struct Fitter {
    encoder: Encoder,
    mlp: DenseMlp,
    mlp_params: Params,
    loss: FitImageLoss,
    adam: Adam,
    reduce: ReduceSum,
    mlp_adam: AdamConfig,
    table_adam: AdamConfig,
    out_scale: f32,
    out_offset: f32,
    n_pixels: u32,
    batch: u32,
    /// The whole image in order each step (no sampling).
    full_batch: bool,
    target: Buffer,
    /// Batch coordinates `[batch, dims]` and target pixels `[batch]`.
    coords: Buffer,
    indices: Buffer,
    /// Encoded batch `[batch, enc]` and its gradient (hash only).
    enc: Option<Buffer>,
    d_enc: Option<Buffer>,
    out: Buffer,
    d_out: Buffer,
    batch_err: Buffer,
    /// `(first pixel, pixels, coordinates)` of each evaluation chunk.
    eval_chunks: Vec<(u32, u32, Buffer)>,
    eval_err: Buffer,
    recon: Buffer,
    sums: Buffer,
}

/// The network configuration, encoding and output mapping of `method`.
fn build_parts(
    ctx: &Context,
    target: &FitTarget,
    method: Method,
    opts: &FitOptions,
) -> Result<(Encoder, DenseConfig, f32, String)> {
    let mlp = |n_input: u32| {
        DenseConfig::relu(n_input, opts.width, opts.depth, 3, DenseActivation::Sigmoid)
    };
    let shape = format!("{}x{}", opts.width, opts.depth);
    Ok(match method {
        Method::Relu => (
            Encoder::Raw,
            mlp(2),
            opts.lr,
            format!("raw (x, y) in [-1,1]^2 -> ReLU MLP {shape} -> 3 sigmoid"),
        ),
        Method::Pe => {
            let cfg = FourierConfig::positional(2, opts.pe_frequencies, true);
            let n = cfg.n_output_dims() as u32;
            (
                Encoder::Fourier(Box::new(FourierEncoding::new(ctx, &cfg)?)),
                mlp(n),
                opts.lr,
                format!(
                    "positional encoding L={} (+identity, {n} values) -> ReLU MLP {shape} -> 3 sigmoid",
                    opts.pe_frequencies
                ),
            )
        }
        Method::Fourier => {
            let cfg = FourierConfig::gaussian(
                2,
                opts.fourier_features,
                opts.fourier_sigma,
                opts.seed ^ 0xF0F0,
            );
            let n = cfg.n_output_dims() as u32;
            (
                Encoder::Fourier(Box::new(FourierEncoding::new(ctx, &cfg)?)),
                mlp(n),
                opts.lr,
                format!(
                    "{} Gaussian Fourier features sigma {} ({n} values) -> ReLU MLP {shape} -> 3 sigmoid",
                    opts.fourier_features, opts.fourier_sigma
                ),
            )
        }
        Method::Siren => (
            Encoder::Raw,
            DenseConfig::siren(
                2,
                opts.width,
                opts.depth,
                3,
                opts.siren_w0,
                DenseActivation::None,
            ),
            opts.siren_lr,
            format!(
                "raw (x, y) in [-1,1]^2 -> SIREN {shape} w0={} -> 3 linear in [-1,1]",
                opts.siren_w0
            ),
        ),
        Method::Hash => {
            let side = target.width.max(target.height);
            let max_res = opts
                .hash_max_resolution
                .unwrap_or(side)
                .max(opts.hash_base_resolution);
            let cfg = HashGridConfig::from_max_resolution(
                opts.hash_levels,
                2,
                opts.hash_log2_size,
                opts.hash_base_resolution,
                max_res,
            );
            let hash = HashEncoding::new(ctx, &cfg)?;
            let mut rng = Rng::new(opts.seed ^ 0xAB5);
            let table = Params::new(ctx, "fit_image hash table", &hash.init_params(&mut rng))?;
            let n = hash.n_output_dims() as u32;
            let desc = format!(
                "hash grid {} levels x 2 (T=2^{}, N {}..{}, z=0.5 slice of 3-D) -> ReLU MLP {}x{} -> 3 sigmoid",
                opts.hash_levels,
                opts.hash_log2_size,
                opts.hash_base_resolution,
                max_res,
                opts.hash_width,
                opts.hash_depth
            );
            (
                Encoder::Hash(Box::new(hash), Box::new(table)),
                DenseConfig::relu(
                    n,
                    opts.hash_width,
                    opts.hash_depth,
                    3,
                    DenseActivation::Sigmoid,
                ),
                opts.lr,
                desc,
            )
        }
    })
}

impl Fitter {
    fn new(
        ctx: &Context,
        target: &FitTarget,
        method: Method,
        opts: &FitOptions,
    ) -> Result<(Self, String, usize)> {
        opts.validate()?;
        let n_pixels = target.n_pixels();
        if n_pixels == 0 || target.rgb.len() != 3 * n_pixels as usize {
            return Err(Error::Invalid(format!(
                "fit-image: image {} is {}x{} with {} values; it needs 3 per pixel",
                target.source,
                target.width,
                target.height,
                target.rgb.len()
            )));
        }
        let (encoder, cfg, mlp_lr, description) = build_parts(ctx, target, method, opts)?;
        cfg.validate()?;
        let batch = opts.batch.min(n_pixels);
        let full_batch = batch == n_pixels;
        let mut mlp = DenseMlp::new(ctx, &cfg)?;
        mlp.reserve(ctx, batch)?;
        let mut rng = Rng::new(opts.seed);
        let mlp_params = Params::new(ctx, "fit_image mlp", &cfg.init_params(&mut rng))?;
        let (dims, enc_width) = match &encoder {
            Encoder::Raw => (2u64, 0u64),
            Encoder::Fourier(f) => (2, f.config().n_output_dims() as u64),
            Encoder::Hash(h, _) => (3, h.n_output_dims() as u64),
        };
        let b = batch as u64;
        let f = |name: &str, floats: u64| ctx.create_buffer(name, 4 * floats);
        let hash = matches!(encoder, Encoder::Hash(..));
        let enc = if enc_width > 0 {
            Some(f("fit_image encoded", b * enc_width)?)
        } else {
            None
        };
        let d_enc = if hash {
            Some(f("fit_image d encoded", b * enc_width)?)
        } else {
            None
        };
        let coords_of = |pixels: std::ops::Range<u32>| {
            if hash {
                target.coords_grid(pixels)
            } else {
                target.coords_ndc(pixels)
            }
        };
        let mut eval_chunks = Vec::new();
        let mut base = 0;
        while base < n_pixels {
            let n = batch.min(n_pixels - base);
            let c = ctx.buffer_from("fit_image eval coords", &coords_of(base..base + n))?;
            eval_chunks.push((base, n, c));
            base += n;
        }
        let coords = f("fit_image batch coords", b * dims)?;
        let indices = f("fit_image batch pixels", b)?;
        if full_batch {
            ctx.upload(&coords, &coords_of(0..n_pixels))?;
            ctx.upload(&indices, &(0..n_pixels).collect::<Vec<u32>>())?;
        }
        let (out_scale, out_offset) = if method == Method::Siren {
            (0.5, 0.5)
        } else {
            (1.0, 0.0)
        };
        let mlp_adam = AdamConfig {
            learning_rate: mlp_lr,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            l2_reg: 0.0,
        };
        let table_adam = AdamConfig {
            learning_rate: opts.hash_lr,
            beta1: 0.9,
            beta2: 0.99,
            epsilon: 1e-15,
            l2_reg: 0.0,
        };
        let description = match &encoder {
            Encoder::Hash(..) => format!(
                "{description}; Adam lr {mlp_lr:e} (MLP), {:e} (table), decaying to {}x",
                opts.hash_lr, opts.lr_decay
            ),
            _ => format!(
                "{description}; Adam lr {mlp_lr:e}, decaying to {}x",
                opts.lr_decay
            ),
        };
        let n_params = cfg.n_params()
            + match &encoder {
                Encoder::Hash(_, t) => t.len as usize,
                _ => 0,
            };
        let fitter = Fitter {
            encoder,
            mlp,
            mlp_params,
            loss: FitImageLoss::new(ctx)?,
            adam: Adam::new(ctx)?,
            reduce: ReduceSum::new(ctx, n_pixels as u64)?,
            mlp_adam,
            table_adam,
            out_scale,
            out_offset,
            n_pixels,
            batch,
            full_batch,
            target: ctx.buffer_from("fit_image target", &target.rgb)?,
            coords,
            indices,
            enc,
            d_enc,
            out: f("fit_image out", 3 * b)?,
            d_out: f("fit_image d out", 3 * b)?,
            batch_err: f("fit_image batch sq err", b)?,
            eval_chunks,
            eval_err: f("fit_image eval sq err", n_pixels as u64)?,
            recon: f("fit_image reconstruction", 3 * n_pixels as u64)?,
            sums: f("fit_image eval sums", 2)?,
        };
        Ok((fitter, description, n_params))
    }

    /// The network's input buffer (the encoding, or the coordinates).
    fn net_input<'a>(&'a self, coords: &'a Buffer) -> &'a Buffer {
        self.enc.as_ref().unwrap_or(coords)
    }

    /// Encoding and network forward over `n` coordinates into `self.out`.
    fn record_forward<'a>(
        &'a self,
        rec: &mut Recorder<'a>,
        coords: &'a Buffer,
        n: u32,
    ) -> Result<()> {
        let input = self.net_input(coords);
        match &self.encoder {
            Encoder::Raw => {}
            Encoder::Fourier(f) => {
                rec.begin_scope("encode")?;
                f.record_forward(rec, coords, input, n)?;
                rec.end_scope()?;
            }
            Encoder::Hash(h, table) => {
                rec.begin_scope("encode")?;
                h.record_forward(rec, coords, &table.values, input, n)?;
                rec.end_scope()?;
            }
        }
        rec.begin_scope("MLP forward")?;
        self.mlp
            .record_forward(rec, input, &self.mlp_params.values, &self.out, n)?;
        rec.end_scope()
    }

    /// One training step (1-based) on the uploaded batch, learning rates
    /// scaled by `lr_factor`.
    fn record_step<'a>(&'a self, rec: &mut Recorder<'a>, step: u32, lr_factor: f32) -> Result<()> {
        let n = self.batch;
        self.record_forward(rec, &self.coords, n)?;
        rec.begin_scope("loss")?;
        self.loss.record_train(
            rec,
            &self.out,
            &self.indices,
            &self.target,
            &self.d_out,
            &self.batch_err,
            n,
            self.out_scale,
            self.out_offset,
            1.0 / n as f32,
        )?;
        rec.end_scope()?;
        let p = &self.mlp_params;
        rec.begin_scope("MLP backward")?;
        rec.fill(&p.grads, 0);
        let input = self.net_input(&self.coords);
        self.mlp.record_backward(
            rec,
            input,
            &p.values,
            &self.out,
            &self.d_out,
            self.d_enc.as_ref(),
            &p.grads,
            n,
        )?;
        rec.end_scope()?;
        if let (Encoder::Hash(h, t), Some(d_enc)) = (&self.encoder, &self.d_enc) {
            rec.begin_scope("encode backward")?;
            rec.fill(&t.grads, 0);
            h.record_backward_table(rec, &self.coords, d_enc, &t.grads, n)?;
            rec.end_scope()?;
        }
        rec.begin_scope("Adam")?;
        let mut cfg = self.mlp_adam;
        cfg.learning_rate *= lr_factor;
        self.adam
            .record(rec, &cfg, step, 1.0, p.len, &p.values, &p.grads, &p.m, &p.v)?;
        if let Encoder::Hash(_, t) = &self.encoder {
            let mut cfg = self.table_adam;
            cfg.learning_rate *= lr_factor;
            self.adam
                .record_sparse(rec, &cfg, step, 1.0, t.len, &t.values, &t.grads, &t.m, &t.v)?;
        }
        rec.end_scope()
    }

    /// The full-image evaluation: reconstruction, squared errors and their sum.
    fn record_eval<'a>(&'a self, rec: &mut Recorder<'a>) -> Result<()> {
        for (base, n, coords) in &self.eval_chunks {
            self.record_forward(rec, coords, *n)?;
            self.loss.record_eval(
                rec,
                &self.out,
                &self.target,
                &self.eval_err,
                &self.recon,
                *base,
                *n,
                self.out_scale,
                self.out_offset,
            )?;
        }
        self.reduce
            .record(rec, &self.eval_err, self.n_pixels, &self.sums)
    }

    /// Evaluates and returns the PSNR.
    fn evaluate(&self, ctx: &Context) -> Result<f64> {
        let mut rec = ctx.recorder();
        self.record_eval(&mut rec)?;
        ctx.submit(rec)?;
        let sums: Vec<f32> = ctx.download(&self.sums)?;
        let mse = sums[0] as f64 / (3.0 * self.n_pixels as f64);
        Ok(if mse > 0.0 {
            10.0 * (1.0 / mse).log10()
        } else {
            f64::INFINITY
        })
    }

    /// Draws and uploads a random batch (nothing to do for a full batch).
    fn upload_batch(&self, ctx: &Context, target: &FitTarget, rng: &mut Rng) -> Result<()> {
        if self.full_batch {
            return Ok(());
        }
        let pixels: Vec<u32> = (0..self.batch).map(|_| rng.below(self.n_pixels)).collect();
        let coords = match self.encoder {
            Encoder::Hash(..) => target.coords_grid(pixels.iter().copied()),
            _ => target.coords_ndc(pixels.iter().copied()),
        };
        ctx.upload(&self.coords, &coords)?;
        ctx.upload(&self.indices, &pixels)
    }

    /// Clears the Adam moments (after the warm-up step).
    fn reset_moments(&self, ctx: &Context) -> Result<()> {
        let mut rec = ctx.recorder();
        for p in std::iter::once(&self.mlp_params).chain(match &self.encoder {
            Encoder::Hash(_, t) => Some(&**t),
            _ => None,
        }) {
            rec.fill(&p.m, 0);
            rec.fill(&p.v, 0);
        }
        ctx.submit(rec)?;
        Ok(())
    }
}

/// Fits `target` with `method`; `on_eval` sees every evaluation as it happens.
pub fn fit(
    ctx: &Context,
    target: &FitTarget,
    method: Method,
    opts: &FitOptions,
    on_eval: &mut dyn FnMut(Method, &EvalPoint),
) -> Result<FitReport> {
    let warm_start = Instant::now();
    let (fitter, description, n_params) = Fitter::new(ctx, target, method, opts)?;
    let mut rng = Rng::new(opts.seed ^ 0x5A3F);
    // Warm-up: every pipeline's first dispatch (lavapipe compiles then), with a
    // zero learning rate, so the parameters stay as initialised.
    let mut eval_seconds = 0.0;
    let mut curve = Vec::new();
    fitter.upload_batch(ctx, target, &mut Rng::new(opts.seed ^ 0x77))?;
    {
        let mut rec = ctx.recorder();
        fitter.record_step(&mut rec, 1, 0.0)?;
        ctx.submit(rec)?;
    }
    fitter.reset_moments(ctx)?;
    let psnr0 = fitter.evaluate(ctx)?;
    let warmup_seconds = warm_start.elapsed().as_secs_f64();
    let p0 = EvalPoint {
        step: 0,
        seconds: 0.0,
        psnr: psnr0,
    };
    on_eval(method, &p0);
    curve.push(p0);
    let mut train_seconds = 0.0;
    let mut stage_ms: Vec<(String, f64)> = Vec::new();
    for step in 1..=opts.steps {
        let start = Instant::now();
        fitter.upload_batch(ctx, target, &mut rng)?;
        let mut rec = ctx.recorder();
        fitter.record_step(&mut rec, step, opts.lr_factor(step))?;
        let timings = ctx.submit(rec)?;
        train_seconds += start.elapsed().as_secs_f64();
        for t in timings {
            match stage_ms.iter_mut().find(|(name, _)| *name == t.name) {
                Some((_, ms)) => *ms += t.ms / opts.steps as f64,
                None => stage_ms.push((t.name, t.ms / opts.steps as f64)),
            }
        }
        let due = opts.eval_every > 0 && step.is_multiple_of(opts.eval_every);
        if due || step == opts.steps {
            let start = Instant::now();
            let psnr = fitter.evaluate(ctx)?;
            eval_seconds += start.elapsed().as_secs_f64();
            let p = EvalPoint {
                step,
                seconds: train_seconds,
                psnr,
            };
            on_eval(method, &p);
            curve.push(p);
        }
    }
    let reconstruction: Vec<f32> = ctx.download(&fitter.recon)?;
    Ok(FitReport {
        method,
        description,
        n_params,
        steps: opts.steps,
        batch: fitter.batch,
        final_psnr: curve.last().map_or(psnr0, |p| p.psnr),
        curve,
        train_seconds,
        ms_per_step: 1e3 * train_seconds / opts.steps as f64,
        warmup_seconds,
        eval_seconds,
        stage_ms,
        reconstruction,
    })
}

// ---------------------------------------------------------------------------
// Outputs
// ---------------------------------------------------------------------------

/// Writes `dir/<method>.png` (the reconstruction) and returns its path.
pub fn write_reconstruction(dir: &Path, target: &FitTarget, report: &FitReport) -> Result<PathBuf> {
    let path = dir.join(format!("{}.png", report.method));
    crate::eval::output::write_png_rgb(&path, target.width, target.height, &report.reconstruction)?;
    Ok(path)
}

/// The JSON document of `dir/fit_image.json`.
pub fn report_json(
    ctx: &Context,
    target: &FitTarget,
    opts: &FitOptions,
    reports: &[FitReport],
) -> serde_json::Value {
    let finite = |v: f64| crate::eval::metrics::json_f64(v);
    serde_json::json!({
        "suite": "fit-image",
        "created": crate::io::utc_now(),
        "commit": crate::io::GIT_COMMIT,
        "device": ctx.info().name,
        "driver": ctx.info().driver,
        "image": {
            "source": target.source,
            "width": target.width,
            "height": target.height,
            "mean_colour_psnr": finite(target.mean_colour_psnr()),
        },
        "options": opts,
        "methods": reports.iter().map(|r| serde_json::json!({
            "method": r.method,
            "description": r.description,
            "n_params": r.n_params,
            "steps": r.steps,
            "batch": r.batch,
            "final_psnr": finite(r.final_psnr),
            "train_seconds": r.train_seconds,
            "ms_per_step": r.ms_per_step,
            "warmup_seconds": r.warmup_seconds,
            "eval_seconds": r.eval_seconds,
            "stage_ms": r.stage_ms.iter().map(|(k, v)| (k.clone(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
            "curve": r.curve.iter().map(|p| serde_json::json!({
                "step": p.step,
                "seconds": p.seconds,
                "psnr": finite(p.psnr),
            })).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    })
}

/// Registers the chart font (as `bench::charts` does) once; its error says
/// what to install.
fn ensure_font() -> Result<()> {
    use std::sync::OnceLock;
    static FONT: OnceLock<std::result::Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let candidates: Vec<PathBuf> = std::env::var_os("VKNERF_FONT")
            .map(PathBuf::from)
            .into_iter()
            .chain(crate::bench::charts::FONT_PATHS.iter().map(PathBuf::from))
            .collect();
        let path = candidates.iter().find(|p| p.is_file()).ok_or_else(|| {
            "no chart font: install fonts-dejavu-core (tools/setup.sh) or set VKNERF_FONT \
             to a .ttf file"
                .to_string()
        })?;
        let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{}: not a TrueType font", path.display()))
    })
    .clone()
    .map_err(Error::Invalid)
}

/// PSNR against steps (left) and against training seconds (right).
fn curves_draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    reports: &[FitReport],
) -> std::result::Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let root = root.titled(title, ("sans-serif", 18)).map_err(e)?;
    let pts = reports
        .iter()
        .flat_map(|r| r.curve.iter())
        .filter(|p| p.psnr.is_finite());
    let y_min = pts.clone().map(|p| p.psnr).fold(f64::INFINITY, f64::min);
    let y_max = pts
        .clone()
        .map(|p| p.psnr)
        .fold(f64::NEG_INFINITY, f64::max);
    let (y_min, y_max) = if y_min.is_finite() {
        // Room below the curves for the legend.
        (
            (y_min - 0.35 * (y_max - y_min) - 1.0).floor(),
            (y_max + 1.0).ceil(),
        )
    } else {
        (0.0, 40.0)
    };
    let step_max = pts.clone().map(|p| p.step as f64).fold(1.0, f64::max) * 1.03;
    let sec_max = pts.map(|p| p.seconds).fold(1e-3, f64::max) * 1.05;
    let (left, right) = root.split_horizontally(root.dim_in_pixel().0 / 2);
    for (panel, by_seconds) in [(&left, false), (&right, true)] {
        let x_max = if by_seconds { sec_max } else { step_max };
        let mut chart = ChartBuilder::on(panel)
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, y_min..y_max)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(if by_seconds {
                "training time (s, evaluation excluded)"
            } else {
                "training step"
            })
            .y_desc("PSNR (dB)")
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()
            .map_err(e)?;
        for (i, r) in reports.iter().enumerate() {
            let c = crate::bench::charts::color(i);
            let points: Vec<(f64, f64)> = r
                .curve
                .iter()
                .filter(|p| p.psnr.is_finite())
                .map(|p| {
                    let x = if by_seconds { p.seconds } else { p.step as f64 };
                    (x, p.psnr)
                })
                .collect();
            chart
                .draw_series(LineSeries::new(points.iter().copied(), c.stroke_width(2)))
                .map_err(e)?
                .label(format!("{} ({:.2} dB)", r.method, r.final_psnr))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2))
                });
            chart
                .draw_series(points.iter().map(|&p| Circle::new(p, 3, c.filled())))
                .map_err(e)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .label_font(("sans-serif", 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

fn chart_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("chart {}: {e}", path.display()))
}

/// Encodes 8-bit RGB as PNG and writes it atomically.
fn write_png_u8(path: &Path, width: u32, height: u32, pixels: Vec<u8>) -> Result<()> {
    let img = image::RgbImage::from_raw(width, height, pixels)
        .ok_or_else(|| chart_err(path, "pixel buffer size"))?;
    let mut encoded = std::io::Cursor::new(Vec::new());
    img.write_to(&mut encoded, image::ImageFormat::Png)
        .map_err(|e| chart_err(path, e))?;
    crate::io::write_atomic(path, encoded.get_ref())
}

/// Writes `stem.png` and `stem.svg`: PSNR against steps and against seconds,
/// one line per method.
pub fn write_psnr_chart(
    stem: &Path,
    target: &FitTarget,
    reports: &[FitReport],
) -> Result<(PathBuf, PathBuf)> {
    ensure_font()?;
    let (png, svg) = (stem.with_extension("png"), stem.with_extension("svg"));
    let size = (1200u32, 520u32);
    let title = format!(
        "fit-image: {} ({}x{}), batch {} px",
        target.source,
        target.width,
        target.height,
        reports.first().map_or(0, |r| r.batch)
    );
    let mut pixels = vec![0u8; 3 * size.0 as usize * size.1 as usize];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        curves_draw(&root, &title, reports).map_err(|e| chart_err(&png, e))?;
        root.present().map_err(|e| chart_err(&png, e))?;
    }
    write_png_u8(&png, size.0, size.1, pixels)?;
    let mut text = String::new();
    {
        let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
        curves_draw(&root, &title, reports).map_err(|e| chart_err(&svg, e))?;
        root.present().map_err(|e| chart_err(&svg, e))?;
    }
    crate::io::write_atomic(&svg, text.as_bytes())?;
    Ok((png, svg))
}

/// Writes `path` (PNG): the target and every reconstruction side by side,
/// each under a label (method and PSNR); images narrower than 192 pixels are
/// enlarged by an integer factor (nearest neighbour). Without a font the
/// labels are left out.
pub fn write_compare_image(path: &Path, target: &FitTarget, reports: &[FitReport]) -> Result<()> {
    let scale = 192u32.div_ceil(target.width).clamp(1, 16);
    let (tw, th) = (target.width * scale, target.height * scale);
    let (gap, label_h) = (6u32, 28u32);
    let n = 1 + reports.len() as u32;
    let (w, h) = (n * tw + (n + 1) * gap, th + label_h + gap);
    let mut pixels = vec![255u8; 3 * (w * h) as usize];
    let mut tiles: Vec<(String, &[f32])> = vec![("target".to_string(), target.rgb.as_slice())];
    for r in reports {
        tiles.push((
            format!("{} {:.2} dB", r.method, r.final_psnr),
            r.reconstruction.as_slice(),
        ));
    }
    for (k, (_, rgb)) in tiles.iter().enumerate() {
        let x0 = gap + k as u32 * (tw + gap);
        for y in 0..th {
            for x in 0..tw {
                let src = 3 * ((y / scale) * target.width + x / scale) as usize;
                let dst = 3 * ((label_h + y) * w + x0 + x) as usize;
                for c in 0..3 {
                    let v = rgb.get(src + c).copied().unwrap_or(0.0);
                    pixels[dst + c] = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
                }
            }
        }
    }
    if ensure_font().is_ok() {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        for (k, (label, _)) in tiles.iter().enumerate() {
            let x0 = (gap + k as u32 * (tw + gap)) as i32;
            root.draw(&Text::new(
                label.clone(),
                (x0 + 2, 6),
                ("sans-serif", 16).into_font().color(&BLACK),
            ))
            .map_err(|e| chart_err(path, e))?;
        }
        root.present().map_err(|e| chart_err(path, e))?;
    }
    write_png_u8(path, w, h, pixels)
}

/// Every file of a finished fit in `dir`: `<method>.png` per report,
/// `fit_image.json`, and with `compare` `fit_image_psnr.{png,svg}` and
/// `fit_image_compare.png`. Returns the paths written.
pub fn write_outputs(
    ctx: &Context,
    dir: &Path,
    target: &FitTarget,
    opts: &FitOptions,
    reports: &[FitReport],
    compare: bool,
) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for r in reports {
        written.push(write_reconstruction(dir, target, r)?);
    }
    let json = dir.join("fit_image.json");
    crate::eval::output::write_metrics_json(&json, &report_json(ctx, target, opts, reports))?;
    written.push(json);
    if compare {
        let (png, svg) = write_psnr_chart(&dir.join("fit_image_psnr"), target, reports)?;
        written.extend([png, svg]);
        let cmp = dir.join("fit_image_compare.png");
        write_compare_image(&cmp, target, reports)?;
        written.push(cmp);
    }
    Ok(written)
}

// ---------------------------------------------------------------------------
// The command line
// ---------------------------------------------------------------------------

/// The flags of `vknerf fit-image`.
#[derive(Debug, Clone, clap::Args)]
pub struct FitImageArgs {
    /// The image to fit (PNG or JPEG; alpha is composited on white).
    #[arg(
        long,
        conflicts_with = "generated",
        required_unless_present = "generated"
    )]
    pub image: Option<PathBuf>,
    /// Fit the built-in procedural test image instead of --image.
    #[arg(long)]
    pub generated: bool,
    /// Resize so that the longer side has this many pixels (0: as loaded).
    #[arg(long, default_value_t = 256)]
    pub size: u32,
    /// relu, pe, fourier, siren or hash.
    #[arg(long, required_unless_present = "compare")]
    pub method: Option<String>,
    /// Run every method on the same image; chart and side-by-side image.
    #[arg(long, conflicts_with = "method")]
    pub compare: bool,
    /// Training steps per method.
    #[arg(long, default_value_t = FitOptions::default().steps)]
    pub steps: u32,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Random pixels per step (the whole image when it has fewer).
    #[arg(long, default_value_t = FitOptions::default().batch)]
    pub batch: u32,
    /// Hidden width of the relu, pe, fourier and siren networks.
    #[arg(long, default_value_t = FitOptions::default().width)]
    pub width: u32,
    /// Their hidden layers.
    #[arg(long, default_value_t = FitOptions::default().depth)]
    pub depth: u32,
    /// Evaluate the whole image every N steps.
    #[arg(long, default_value_t = FitOptions::default().eval_every)]
    pub eval_every: u32,
    /// Adam learning rate of the ReLU MLPs (relu, pe, fourier, hash).
    #[arg(long, default_value_t = FitOptions::default().lr)]
    pub lr: f32,
    /// Adam learning rate of SIREN.
    #[arg(long, default_value_t = FitOptions::default().siren_lr)]
    pub siren_lr: f32,
    /// Adam learning rate of the hash table.
    #[arg(long, default_value_t = FitOptions::default().hash_lr)]
    pub hash_lr: f32,
    /// Learning-rate factor reached at the last step (1: constant).
    #[arg(long, default_value_t = FitOptions::default().lr_decay)]
    pub lr_decay: f32,
    /// Octaves L of the positional encoding.
    #[arg(long, default_value_t = FitOptions::default().pe_frequencies)]
    pub pe_frequencies: u32,
    /// Gaussian Fourier features m.
    #[arg(long, default_value_t = FitOptions::default().fourier_features)]
    pub fourier_features: u32,
    /// Gaussian Fourier features' sigma.
    #[arg(long, default_value_t = FitOptions::default().fourier_sigma)]
    pub fourier_sigma: f32,
    /// SIREN's w0.
    #[arg(long, default_value_t = FitOptions::default().siren_w0)]
    pub siren_w0: f32,
    /// log2 of the hash table size per level.
    #[arg(long, default_value_t = FitOptions::default().hash_log2_size)]
    pub hash_log2_size: u32,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl FitImageArgs {
    /// The options these flags select.
    pub fn options(&self) -> FitOptions {
        FitOptions {
            steps: self.steps,
            batch: self.batch,
            eval_every: self.eval_every,
            seed: self.seed,
            width: self.width,
            depth: self.depth,
            lr: self.lr,
            siren_lr: self.siren_lr,
            hash_lr: self.hash_lr,
            lr_decay: self.lr_decay,
            pe_frequencies: self.pe_frequencies,
            fourier_features: self.fourier_features,
            fourier_sigma: self.fourier_sigma,
            siren_w0: self.siren_w0,
            hash_log2_size: self.hash_log2_size,
            ..FitOptions::default()
        }
    }

    /// The methods to run.
    pub fn methods(&self) -> Result<Vec<Method>> {
        match (&self.method, self.compare) {
            (_, true) => Ok(Method::ALL.to_vec()),
            (Some(m), false) => Ok(vec![m.parse()?]),
            (None, false) => Err(Error::Invalid(
                "fit-image: give --method relu|pe|fourier|siren|hash or --compare".into(),
            )),
        }
    }

    /// The target image.
    pub fn target(&self) -> Result<FitTarget> {
        match (&self.image, self.generated) {
            (_, true) => Ok(FitTarget::generated(if self.size == 0 {
                256
            } else {
                self.size
            })),
            (Some(path), false) => FitTarget::load(path, self.size),
            (None, false) => Err(Error::Invalid(
                "fit-image: give --image FILE or --generated".into(),
            )),
        }
    }
}

/// `vknerf fit-image`: checks the flags and the image before opening the
/// device, fits, prints the PSNR as it goes and writes the outputs.
pub fn run_cli(args: &FitImageArgs, device: &crate::vk::DeviceArgs) -> Result<bool> {
    let methods = args.methods()?;
    let opts = args.options();
    opts.validate()?;
    let target = args.target()?;
    let ctx = device.open()?;
    println!(
        "{}\nfit-image: {} ({}x{}), mean-colour PSNR {:.2} dB",
        ctx.info().name,
        target.source,
        target.width,
        target.height,
        target.mean_colour_psnr()
    );
    let mut reports = Vec::new();
    for &m in &methods {
        let mut show = |m: Method, p: &EvalPoint| {
            println!(
                "  {m:<8} step {:>6}  {:>8.2} s  PSNR {:6.2} dB",
                p.step, p.seconds, p.psnr
            )
        };
        let r = fit(&ctx, &target, m, &opts, &mut show)?;
        println!(
            "{m}: {:.2} dB after {} steps, {:.1} s training ({:.1} ms/step), {:.1} s warm-up, \
             {} parameters\n  {}",
            r.final_psnr,
            r.steps,
            r.train_seconds,
            r.ms_per_step,
            r.warmup_seconds,
            r.n_params,
            r.description
        );
        let stages: Vec<String> = r
            .stage_ms
            .iter()
            .map(|(k, v)| format!("{k} {v:.1}"))
            .collect();
        if !stages.is_empty() {
            println!("  device ms/step: {}", stages.join(", "));
        }
        reports.push(r);
    }
    let written = write_outputs(&ctx, &args.out, &target, &opts, &reports, args.compare)?;
    if args.compare {
        println!(
            "\n{:<8} {:>9} {:>10} {:>10}",
            "method", "PSNR dB", "train s", "ms/step"
        );
        for r in &reports {
            println!(
                "{:<8} {:>9.2} {:>10.1} {:>10.1}",
                r.method.name(),
                r.final_psnr,
                r.train_seconds,
                r.ms_per_step
            );
        }
    }
    for p in written {
        println!("wrote {}", p.display());
    }
    Ok(true)
}
