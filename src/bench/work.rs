//! The useful work of each kernel, one formula each: the floating-point
//! operations and the bytes its job needs at the least, whatever the kernel
//! does besides (index arithmetic, hashing, bounds checks, re-reads a cache
//! serves, scratch it writes for itself). `vknerf-bench kernels` rates each
//! kernel by these; `vknerf-bench train` sums them over the stages of a
//! training step ([`super::train_step`]).
//!
//! What counts:
//! - ray batch: per ray, one texel gathered (4 bytes) and origin, direction,
//!   target, background and pixel written (56 bytes);
//! - march: per sample written, its position, direction, `dt` and `t` (32 bytes);
//! - hash encoding, forward and backward to the table: per sample, level and
//!   corner of the 8, one gather of the `F` features (the table entries
//!   touched: `4 F` bytes; the encoded output is not counted) and the
//!   interpolation: the corner's trilinear weight (2 multiplies) and `F`
//!   multiply-adds, `2 + 2 F` flop (backward: the weight and `F`
//!   multiply-adds into the gradient, the same count);
//! - MLP: `2 in out` flop per sample per layer forward (a multiply-add per
//!   weight), twice that backward (the data gradient and the weight
//!   gradient); bytes: the floats read and written per sample (input,
//!   output, stored activations; backward also `d_output` and `d_input`),
//!   not the weights, which stay in cache;
//! - spherical harmonics: 60 flop, the direction read and the coefficients
//!   written, forward; 150 flop, and the coefficients' gradient read,
//!   backward;
//! - the field glue: no arithmetic to speak of; the floats it reads and
//!   writes;
//! - compositing: 20 flop per sample each way; forward reads `sigma`, `rgb`,
//!   `dt`, `t` (24 bytes), backward also writes `d_sigma` and `d_rgb` (40);
//! - Adam: 14 flop per parameter; params, grads and both moments read and
//!   params and moments written (28 bytes), for every parameter (the hash
//!   table's sparse step reads every entry to find the untouched ones);
//! - the scene contraction: positions read and written (24 bytes a sample);
//! - appearance codes: the expand reads each ray's range and pixel (16
//!   bytes) and writes a row index per sample (4); the backward reads the
//!   code columns of `d_color_in` per sample and adds one float per column
//!   per ray (a flop per column per sample);
//! - sum reduction: a flop and 4 bytes per float.
//! - conical frustums: per sample, the closed form's 62 flop (moments 27,
//!   the normalised mean and variance 35, a division counted as one), `t`
//!   and `dt` read and the mean and variance written (32 bytes); per ray,
//!   origin, direction, radius and range read (36 bytes);
//! - integrated positional encoding of `d`-dimensional Gaussians with `m`
//!   rows: per row, the phase (`2 d`), its variance (`3 d`), the
//!   attenuation, `sin`, `cos` (one each) and two products, `5 d + 5` flop
//!   forward, with the mean and variance read and the `2 m` features written
//!   (`8 d + 8 m` bytes); backward `10 d + 13` flop per row (the same
//!   phase, variance and functions, the two chain factors and `5 d` for the
//!   two gradients), reading `d_out` and writing both gradients too (`16 d
//!   + 8 m` bytes).
//! - the deformation's windowed encoding with `L` frequencies and a
//!   `code_dims` code: per point `6 + 15 L` flop (`u = 2 x - 1`; per
//!   frequency and axis the phase, the window's two products, `sin` and
//!   `cos` counted one each), the position and image index read (16 bytes),
//!   the code row read and the row written (`4 code_dims + 4 width`); its
//!   code gradient a flop and 4 bytes read per code column per point (the
//!   table's adds stay in cache);
//! - the SE(3) warp: forward about 90 flop per point (the three
//!   coefficients 12, four cross products 36, six scaled sums 36, the
//!   centring 6), the position and the params row read and the warped
//!   point written (`24 + 4 stride` bytes); backward about 170 (the
//!   coefficients and their derivatives 20, five cross products 45, seven
//!   dot products 35, the scaled sums of the two gradients 70), reading
//!   `d_warped` too and writing the gradient row (`24 + 8 stride`);
//! - the elastic loss: about 800 flop per probe (the Jacobian 18, `J^T J`
//!   30, 15 Jacobi rotations of about 40, `M` and `J M` 90, the rest 60),
//!   four points read and written and the loss written (100 bytes).

use super::Work;
use crate::oracle::field_glue::GlueConfig;
use crate::oracle::hash_encode::HashGridConfig;
use crate::oracle::mlp::MlpConfig;

/// `n` elements of `flops` (`None`: not counted) and `bytes` each.
fn each(n: u64, flops: Option<f64>, bytes: f64) -> Work {
    Work {
        elements: n,
        flops: flops.map(|f| f * n as f64),
        bytes: Some(bytes * n as f64),
    }
}

/// `rays` training rays drawn from the images.
pub fn ray_batch(rays: u64) -> Work {
    each(rays, None, 60.0)
}

/// `rays` marched into `samples` written samples.
pub fn march(rays: u64, samples: u64) -> Work {
    Work {
        elements: rays,
        ..each(samples, None, 32.0)
    }
}

/// Table gathers of a hash encoding of `n` samples: 8 corners per level.
pub fn hash_gathers(cfg: &HashGridConfig, n: u64) -> f64 {
    n as f64 * cfg.n_levels as f64 * 8.0
}

/// A hash encoding of `n` samples, forward or backward to the table.
pub fn hash_encode(cfg: &HashGridConfig, n: u64) -> Work {
    let corners = hash_gathers(cfg, 1);
    let f = cfg.n_features_per_level as f64;
    each(n, Some(corners * (2.0 + 2.0 * f)), corners * 4.0 * f)
}

/// An MLP forward over `n` samples; `activations`: it stores the hidden
/// activations for the backward (training), else inference.
pub fn mlp_forward(cfg: &MlpConfig, n: u64, activations: bool) -> Work {
    let stored = if activations {
        cfg.activations_len(1)
    } else {
        0
    };
    let floats = cfg.n_input as usize + cfg.n_output as usize + stored;
    Work {
        flops: Some(crate::kernels::mlp_fast::forward_flops(cfg, n)),
        ..each(n, None, 4.0 * floats as f64)
    }
}

/// An MLP backward over `n` samples (data and weight gradients): reads the
/// input, the activations, the output and its gradient, writes the input's
/// gradient.
pub fn mlp_backward(cfg: &MlpConfig, n: u64) -> Work {
    let floats = 2 * cfg.n_input as usize + 2 * cfg.n_output as usize + cfg.activations_len(1);
    Work {
        flops: Some(crate::kernels::mlp_fast::backward_flops(cfg, n)),
        ..each(n, None, 4.0 * floats as f64)
    }
}

/// Spherical harmonics of `n` directions, `degree^2` coefficients each.
pub fn sh_forward(degree: u32, n: u64) -> Work {
    each(n, Some(60.0), 12.0 + 4.0 * (degree * degree) as f64)
}

/// The directions' gradient from the coefficients' over `n` directions.
pub fn sh_backward(degree: u32, n: u64) -> Work {
    each(n, Some(150.0), 24.0 + 4.0 * (degree * degree) as f64)
}

/// The glue forward over `n` samples: density outputs and SH read, sigma
/// and the colour network's input written.
pub fn glue_forward(cfg: &GlueConfig, n: u64) -> Work {
    let floats = cfg.n_density + cfg.n_sh + 1 + cfg.n_color_in();
    each(n, None, 4.0 * floats as f64)
}

/// The glue backward over `n` samples: density outputs, `d_sigma` and
/// `d_color_in` read, `d_density_out` written, and with `d_sh` the SH's
/// gradient too (training does not need it: the directions are not learned).
pub fn glue_backward(cfg: &GlueConfig, n: u64, d_sh: bool) -> Work {
    let floats = 2 * cfg.n_density + 1 + cfg.n_color_in() + if d_sh { cfg.n_sh } else { 0 };
    each(n, None, 4.0 * floats as f64)
}

/// Compositing forward over `samples` composited samples.
pub fn composite_forward(samples: u64) -> Work {
    each(samples, Some(20.0), 24.0)
}

/// The loss and compositing backward over `samples` composited samples.
pub fn composite_backward(samples: u64) -> Work {
    each(samples, Some(20.0), 40.0)
}

/// One Adam step over `params` parameters.
pub fn adam(params: u64) -> Work {
    each(params, Some(14.0), 28.0)
}

/// The finite check of `params` gradients: each read once and tested (no
/// flops counted; an isinf/isnan test is a compare).
pub fn finite_check(params: u64) -> Work {
    each(params, None, 4.0)
}

/// The scene contraction of `n` positions.
pub fn scene_contract(n: u64) -> Work {
    each(n, None, 24.0)
}

/// Each of `samples` samples of `rays` rays given its image's code row.
pub fn appearance_expand(rays: u64, samples: u64) -> Work {
    Work {
        elements: samples,
        ..each(rays, None, 16.0) + each(samples, None, 4.0)
    }
}

/// The codes' gradient (`dims` columns) summed over `samples` samples of
/// `rays` rays.
pub fn appearance_backward(dims: u32, rays: u64, samples: u64) -> Work {
    let d = dims as f64;
    Work {
        elements: samples,
        ..each(samples, Some(d), 4.0 * d) + each(rays, None, 4.0 * d + 16.0)
    }
}

/// A sum (and mean) of `n` floats.
pub fn reduce_sum(n: u64) -> Work {
    each(n, Some(1.0), 4.0)
}

/// Flop of one conical frustum's Gaussian (see the module doc).
const FRUSTUM_FLOPS: f64 = 62.0;

/// Conical frustums of `samples` samples on `rays` rays.
pub fn conical_frustum(rays: u64, samples: u64) -> Work {
    let mut w = each(samples, Some(FRUSTUM_FLOPS), 32.0);
    w.bytes = w.bytes.map(|b| b + 36.0 * rays as f64);
    w
}

/// An integrated positional encoding of `n` Gaussians of `d` dimensions
/// with `m` rows, forward.
pub fn ipe_forward(d: u64, m: u64, n: u64) -> Work {
    let (d, m) = (d as f64, m as f64);
    each(n, Some(m * (5.0 * d + 5.0)), 8.0 * d + 8.0 * m)
}

/// Its backward to the mean and the variance.
pub fn ipe_backward(d: u64, m: u64, n: u64) -> Work {
    let (d, m) = (d as f64, m as f64);
    each(n, Some(m * (10.0 * d + 13.0)), 16.0 * d + 8.0 * m)
}

/// The deformation's windowed encoding of `n` points, forward.
pub fn deform_encode(n_freqs: u32, code_dims: u32, n: u64) -> Work {
    let (l, cd) = (n_freqs as f64, code_dims as f64);
    let width = 3.0 + 6.0 * l + cd;
    each(n, Some(6.0 + 15.0 * l), 16.0 + 4.0 * cd + 4.0 * width)
}

/// Its code gradient.
pub fn deform_encode_backward_codes(code_dims: u32, n: u64) -> Work {
    each(n, Some(code_dims as f64), 4.0 + 4.0 * code_dims as f64)
}

/// The SE(3) warp of `n` points with params rows of `stride` floats.
pub fn se3_warp_forward(stride: u32, n: u64) -> Work {
    each(n, Some(90.0), 24.0 + 4.0 * stride as f64)
}

/// Its gradient to the params rows.
pub fn se3_warp_backward(stride: u32, n: u64) -> Work {
    each(n, Some(170.0), 24.0 + 8.0 * stride as f64)
}

/// The elastic loss of `m` probes.
pub fn elastic_loss(m: u64) -> Work {
    each(m, Some(800.0), 100.0)
}
