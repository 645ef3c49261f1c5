//! Oracle of `glsl/deform_probe.comp`: the batch of points the deformation
//! field's regularisers read (Nerfies, Park et al. 2021, section 3.3-3.4),
//! in one `points [4 m + b, 3]` / `image [4 m + b]` pair:
//!
//! - rows `[0, 4 m)`: `m` elastic probes ([`super::elastic_loss`]). Probe
//!   `j` takes the training sample `s_j = lo_j + below(draw(key_j, 0),
//!   hi_j - lo_j)`, `lo_j = floor(j n / m)`, `hi_j = floor((j + 1) n / m)`:
//!   one sample drawn uniformly from each of `m` equal strata of `[0, n)`,
//!   so the probes spread over the whole batch (rays are contiguous in it)
//!   and differ from step to step. Its rows `4 j + k` are `x_s`, `x_s + h
//!   e_x`, `x_s + h e_y`, `x_s + h e_z` (box units, f32 additions, not
//!   clamped to the box), each with the sample's image. (With `n < m`
//!   some strata are empty and their probe takes `s_j = lo_j`.)
//! - rows `[4 m, 4 m + b)`: `b` background points
//!   ([`super::background_loss`]). Row `4 m + k` is
//!   `pool[below(draw(key_k, 0), P)]` with the image
//!   `below(draw(key_k, 1), n_images)`: Nerfies draws a random warp code
//!   for each static point (`compute_background_loss` in its `train.py`),
//!   since every frame must leave the background in place.
//!
//! Random numbers are [`super::ray_batch`]'s: `key = H(H(H(seed) ^ t) ^ i)`
//! ([`ray_key`] with the stream `t` (0 for probes, 1 for background
//! points) as its step), [`draw`], [`below`].

use super::ray_batch::{below, draw, ray_key};

/// The most probes per batch: the kernel's 32-bit `floor(j n / m)` needs
/// `m^2 < 2^32`.
pub const MAX_PROBES: u32 = 65535;

/// The batch's shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProbeBatch {
    /// Training samples to draw from (`n`).
    pub n: u32,
    /// Elastic probes (`m`).
    pub m: u32,
    /// The probes' finite-difference step (box units).
    pub h: f32,
    /// Static points in the pool (`P`).
    pub pool: u32,
    /// Background points (`b`).
    pub b: u32,
    /// Images (rows of the warp-code table) to draw background codes from.
    pub n_images: u32,
    /// Seed (the trainer's step, say).
    pub seed: u32,
}

impl ProbeBatch {
    /// Rows of the batch, `4 m + b`.
    pub fn rows(&self) -> u64 {
        4 * self.m as u64 + self.b as u64
    }

    /// Why the batch cannot be drawn, if it cannot.
    pub fn validate(&self) -> Result<(), String> {
        if self.m > MAX_PROBES {
            return Err(format!(
                "deform_probe: {} probes, at most {MAX_PROBES}; draw fewer",
                self.m
            ));
        }
        if self.m > 0 && self.n == 0 {
            return Err("deform_probe: elastic probes asked of an empty sample batch".into());
        }
        if !(self.h.is_finite() && self.h > 0.0) {
            return Err(format!(
                "deform_probe: step h = {}, must be positive and finite",
                self.h
            ));
        }
        if self.b > 0 && (self.pool == 0 || self.n_images == 0) {
            return Err(format!(
                "deform_probe: {} background points asked of {} static points and {} images; \
                 both must be positive",
                self.b, self.pool, self.n_images
            ));
        }
        Ok(())
    }
}

/// `floor(j n / m)`.
fn stratum_start(j: u32, n: u32, m: u32) -> u32 {
    (j as u64 * n as u64 / m as u64) as u32
}

/// The training sample of probe `j`.
pub fn probe_sample(batch: &ProbeBatch, j: u32) -> u32 {
    let lo = stratum_start(j, batch.n, batch.m);
    let hi = stratum_start(j + 1, batch.n, batch.m);
    lo + below(draw(ray_key(batch.seed, 0, j), 0), hi - lo)
}

/// The batch: `(points [4 m + b, 3], image [4 m + b])`. `sample_positions`:
/// `[n, 3]`; `sample_image`: `[n]`; `pool`: `[P, 3]`.
pub fn deform_probe(
    batch: &ProbeBatch,
    sample_positions: &[f32],
    sample_image: &[u32],
    pool: &[f32],
) -> (Vec<f32>, Vec<u32>) {
    let rows = batch.rows() as usize;
    let (mut points, mut image) = (Vec::with_capacity(3 * rows), Vec::with_capacity(rows));
    for j in 0..batch.m {
        let s = probe_sample(batch, j) as usize;
        for k in 0..4 {
            let mut x = [
                sample_positions[3 * s],
                sample_positions[3 * s + 1],
                sample_positions[3 * s + 2],
            ];
            if k > 0 {
                x[k - 1] += batch.h;
            }
            points.extend_from_slice(&x);
            image.push(sample_image[s]);
        }
    }
    for k in 0..batch.b {
        let key = ray_key(batch.seed, 1, k);
        let q = below(draw(key, 0), batch.pool) as usize;
        points.extend_from_slice(&pool[3 * q..3 * q + 3]);
        image.push(below(draw(key, 1), batch.n_images));
    }
    (points, image)
}
