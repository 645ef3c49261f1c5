//! Oracle of the multiresolution hash encoding (Instant-NGP, matching
//! tiny-cuda-nn's `GridEncoding` with `type: "Hash"`, linear interpolation, 3-D
//! input): `glsl/hash_encode_fwd.comp`, `glsl/hash_encode_bwd_atomic.comp`,
//! `glsl/hash_encode_bwd_cas.comp` and `glsl/hash_encode_bwd_pos.comp`, whose
//! shared math is `glsl/common/hash_grid.glsl`.
//!
//! With a per-sample footprint (Zip-NeRF's anti-aliased grid, Barron et al.
//! 2023, section 2: [`HashGridConfig::footprint_weighting`]) each level's
//! features are multiplied by [`footprint_weight`] of the sample's Gaussian
//! standard deviation and the level's scale: the `*_footprint` functions. Only
//! the single-Gaussian form: Zip-NeRF also averages the grid over 6 points per
//! conical frustum (multisampling), which is left out here.
//!
//! This module is also the one place the level math lives: the host wrapper
//! ([`crate::kernels::hash_encode`]) uploads exactly the [`LevelInfo`]s that
//! [`levels`] returns, so kernel and oracle read the same `f32` scales.
//!
//! Every loop runs in the kernel's order (sample, level, corner, feature) with
//! the same `f32` operations, so the forward pass agrees with the kernel to
//! rounding of reordered or contracted operations only.

use crate::error::{Error, Result};

/// The hash grid's hyper-parameters, with tiny-cuda-nn's JSON key names
/// (`{"otype": "HashGrid", "n_levels": 16, ...}` deserializes; unknown keys
/// such as `otype` are ignored, missing keys take the [`Default`] values).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct HashGridConfig {
    /// Number of levels L (tcnn `n_levels`).
    #[serde(rename = "n_levels")]
    pub n_levels: u32,
    /// Features per level F: 1, 2, 4 or 8 (tcnn `n_features_per_level`).
    #[serde(rename = "n_features_per_level")]
    pub n_features_per_level: u32,
    /// log2 of the largest level's entry count T (tcnn `log2_hashmap_size`).
    #[serde(rename = "log2_hashmap_size")]
    pub log2_hashmap_size: u32,
    /// Coarsest resolution N_min (tcnn `base_resolution`).
    #[serde(rename = "base_resolution")]
    pub base_resolution: u32,
    /// Growth factor b between levels (tcnn `per_level_scale`).
    #[serde(rename = "per_level_scale")]
    pub per_level_scale: f32,
    /// Zip-NeRF's anti-aliasing (the `instant_ngp_mip` preset): each level's
    /// features are weighted by [`footprint_weight`] of the sample's
    /// footprint, a per-sample input of the kernels. Off by default (and
    /// then not written, so configurations without it read and write as
    /// before).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub footprint_weighting: bool,
}

impl HashGridConfig {
    /// A grid whose finest level has resolution `max_resolution` (N_max):
    /// `b = exp((ln N_max - ln N_min) / (L - 1))` (b = 1 for a single level).
    pub fn from_max_resolution(
        n_levels: u32,
        n_features_per_level: u32,
        log2_hashmap_size: u32,
        base_resolution: u32,
        max_resolution: u32,
    ) -> Self {
        let per_level_scale = if n_levels > 1 {
            (((max_resolution as f64).ln() - (base_resolution as f64).ln()) / (n_levels - 1) as f64)
                .exp() as f32
        } else {
            1.0
        };
        HashGridConfig {
            n_levels,
            n_features_per_level,
            log2_hashmap_size,
            base_resolution,
            per_level_scale,
            footprint_weighting: false,
        }
    }

    /// The finest level's resolution N_max = N_min * b^(L - 1), the inverse
    /// of [`Self::from_max_resolution`].
    pub fn max_resolution(&self) -> f32 {
        self.base_resolution as f32 * self.per_level_scale.powi(self.n_levels as i32 - 1)
    }

    /// Checks the parameters and that every table index fits in a `u32`.
    pub fn validate(&self) -> Result<()> {
        if self.n_levels == 0 {
            return Err(Error::Invalid(
                "hash grid: n_levels must be at least 1".into(),
            ));
        }
        if !matches!(self.n_features_per_level, 1 | 2 | 4 | 8) {
            return Err(Error::Invalid(format!(
                "hash grid: n_features_per_level is {}, supported are 1, 2, 4 and 8",
                self.n_features_per_level
            )));
        }
        if !(1..=30).contains(&self.log2_hashmap_size) {
            return Err(Error::Invalid(format!(
                "hash grid: log2_hashmap_size is {}, supported are 1 to 30",
                self.log2_hashmap_size
            )));
        }
        if self.base_resolution == 0 {
            return Err(Error::Invalid(
                "hash grid: base_resolution must be at least 1".into(),
            ));
        }
        if !(self.per_level_scale.is_finite() && self.per_level_scale >= 1.0) {
            return Err(Error::Invalid(format!(
                "hash grid: per_level_scale is {}, it must be finite and at least 1",
                self.per_level_scale
            )));
        }
        let top = level_scale(self, self.n_levels - 1);
        if !(top.is_finite() && top < (1u32 << 24) as f32) {
            return Err(Error::Invalid(format!(
                "hash grid: the finest level's scale {top} is too large"
            )));
        }
        let entries = total_entries(&levels(self));
        let floats = entries * self.n_features_per_level as u64;
        if floats > u32::MAX as u64 {
            return Err(Error::Invalid(format!(
                "hash grid: {floats} parameters do not fit 32-bit indices"
            )));
        }
        Ok(())
    }

    /// Entries of all levels together (rows of the `[entries, F]` table).
    pub fn n_entries(&self) -> usize {
        total_entries(&levels(self)) as usize
    }

    /// Parameters of the table: entries times F.
    pub fn n_params(&self) -> usize {
        self.n_entries() * self.n_features_per_level as usize
    }

    /// Width of the encoding: L times F.
    pub fn n_output_dims(&self) -> usize {
        (self.n_levels * self.n_features_per_level) as usize
    }
}

impl Default for HashGridConfig {
    /// Instant-NGP's NeRF grid: 16 levels of 2 features, T = 2^19, N_min 16,
    /// N_max 2048 (so b = 128^(1/15), about 1.3819).
    fn default() -> Self {
        HashGridConfig::from_max_resolution(16, 2, 19, 16, 2048)
    }
}

/// One level of the grid, as the kernels read it: a std430 array element
/// `{ uint offset; uint size; uint res; float scale; }` (`Level` in
/// `glsl/common/hash_grid.glsl`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct LevelInfo {
    /// First entry of the level in the table (running sum of sizes).
    pub offset: u32,
    /// Entries of the level: `min(T, next multiple of 8 of res^3)`.
    pub size: u32,
    /// Grid vertices per axis: `ceil(scale) + 1`.
    pub resolution: u32,
    /// `exp2(l * log2(b)) * N_min - 1`, in `f32`.
    pub scale: f32,
}

impl LevelInfo {
    /// Whether the level is indexed densely (`res^3 <= size`) rather than hashed.
    pub fn is_dense(&self) -> bool {
        (self.resolution as u64).pow(3) <= self.size as u64
    }

    /// Table entry (row) of grid vertex `g`: dense `x + y res + z res^2` or the
    /// spatial hash, modulo the level size, plus the level offset. `u32`
    /// wrapping arithmetic, as in the kernel.
    pub fn entry(&self, g: [u32; 3]) -> u32 {
        let r = self.resolution;
        let index = if self.is_dense() {
            g[0].wrapping_add(g[1].wrapping_mul(r))
                .wrapping_add(g[2].wrapping_mul(r).wrapping_mul(r))
        } else {
            grid_hash(g)
        };
        self.offset + index % self.size
    }
}

/// tiny-cuda-nn's `coherent_prime_hash` in 3-D: `x * 1 ^ y * 2654435761 ^ z * 805459861`.
pub fn grid_hash(g: [u32; 3]) -> u32 {
    g[0].wrapping_mul(1) ^ g[1].wrapping_mul(2_654_435_761) ^ g[2].wrapping_mul(805_459_861)
}

/// `scale_l = exp2(l * log2(b)) * N_min - 1` in `f32`, as tcnn's `grid_scale`.
/// The `- 1` makes `base_resolution` count grid vertices rather than cells.
pub fn level_scale(cfg: &HashGridConfig, level: u32) -> f32 {
    (level as f32 * cfg.per_level_scale.log2()).exp2() * cfg.base_resolution as f32 - 1.0
}

/// The levels of a (valid) config, coarsest first.
pub fn levels(cfg: &HashGridConfig) -> Vec<LevelInfo> {
    let t = 1u64 << cfg.log2_hashmap_size;
    let mut offset = 0u64;
    (0..cfg.n_levels)
        .map(|l| {
            let scale = level_scale(cfg, l);
            let resolution = scale.ceil() as u32 + 1;
            let dense = (resolution as u64).pow(3);
            let size = dense.next_multiple_of(8).min(t);
            let level = LevelInfo {
                offset: offset as u32,
                size: size as u32,
                resolution,
                scale,
            };
            offset += size;
            level
        })
        .collect()
}

/// Entries of all levels together.
pub fn total_entries(levels: &[LevelInfo]) -> u64 {
    levels.last().map_or(0, |l| l.offset as u64 + l.size as u64)
}

/// Where `p` (one coordinate, in [0, 1]) falls in a level: the grid vertex below
/// and the fraction past it. `pos = p * scale + 0.5`: tcnn's `pos_fract` offset,
/// which staggers the levels against each other so that their grid lines never
/// align at integer scales (Instant-NGP, appendix A). Multiply and add are
/// rounded separately, as the kernel's `precise` expression is.
pub fn pos_fract(p: f32, scale: f32) -> (u32, f32) {
    let pos = p * scale + 0.5;
    let floor = pos.floor();
    (floor as i32 as u32, pos - floor)
}

/// Grid vertex and interpolation weights of corner `c` (bit d set: the upper
/// vertex along axis d): the vertex, the weight `wx * wy * wz` and its
/// derivatives with respect to the three fractions.
pub fn corner(grid: [u32; 3], frac: [f32; 3], c: u32) -> ([u32; 3], f32, [f32; 3]) {
    let mut g = grid;
    let mut w = [0f32; 3];
    let mut sign = [0f32; 3];
    for d in 0..3 {
        if (c >> d) & 1 == 1 {
            g[d] += 1;
            w[d] = frac[d];
            sign[d] = 1.0;
        } else {
            w[d] = 1.0 - frac[d];
            sign[d] = -1.0;
        }
    }
    let weight = w[0] * w[1] * w[2];
    let dweight = [
        sign[0] * (w[1] * w[2]),
        sign[1] * (w[0] * w[2]),
        sign[2] * (w[0] * w[1]),
    ];
    (g, weight, dweight)
}

/// The error function for `x >= 0` by Abramowitz and Stegun's approximation
/// 7.1.26 (Handbook of Mathematical Functions, 1964): `erf(x) = 1 - (a1 t + a2
/// t^2 + a3 t^3 + a4 t^4 + a5 t^5) exp(-x^2)`, `t = 1 / (1 + p x)`, absolute
/// error at most 1.5e-7 in exact arithmetic. The same coefficients and
/// operations in `f32` as `erf_as` in `glsl/common/erf.glsl` (GLSL has no erf);
/// the literals here are the shortest that round to the same `f32` as the
/// book's 9-digit coefficients there (p = 0.3275911, a1..a5 = 0.254829592,
/// -0.284496736, 1.421413741, -1.453152027, 1.061405429).
pub fn erf(x: f32) -> f32 {
    let t = 1.0 / (1.0 + 0.3275911 * x);
    let poly = t
        * (0.254_829_6
            + t * (-0.284_496_72 + t * (1.421_413_8 + t * (-1.453_152_1 + t * 1.061_405_4))));
    1.0 - poly * (-(x * x)).exp()
}

/// Zip-NeRF's weight (Barron et al. 2023, equation 6 with a single
/// Gaussian) of a level with `scale` cells per unit ([`LevelInfo::scale`])
/// for a sample whose footprint is an isotropic Gaussian of standard
/// deviation `sigma`, both in the grid's `[0, 1]` units:
/// `erf(1 / sqrt(8 sigma^2 n^2))`, n = scale. The argument `1 / (sqrt(8) sigma
/// n)` is clamped to at most 8 (where erf is 1 in `f32`): `sigma = 0` (or
/// negative) gives exactly 1, the unweighted grid. As `footprint_weight` in
/// `glsl/common/hash_grid.glsl`.
pub fn footprint_weight(sigma: f32, scale: f32) -> f32 {
    let u = 2.828_427 * sigma * scale;
    erf(1.0 / u.max(0.125))
}

/// Each level's [`footprint_weight`] for sample `i` (all 1 without a footprint).
fn level_weights(levels: &[LevelInfo], footprint: Option<&[f32]>, i: usize) -> Vec<f32> {
    levels
        .iter()
        .map(|l| footprint.map_or(1.0, |f| footprint_weight(f[i], l.scale)))
        .collect()
}

/// Panics unless a footprint, if given, has one value per sample.
fn check_footprint(footprint: Option<&[f32]>, n: usize) {
    if let Some(f) = footprint {
        assert_eq!(f.len(), n, "footprint size");
    }
}

/// Grid vertex below and fractions of sample `p` in `level`.
fn locate(p: [f32; 3], level: &LevelInfo) -> ([u32; 3], [f32; 3]) {
    let mut grid = [0u32; 3];
    let mut frac = [0f32; 3];
    for d in 0..3 {
        (grid[d], frac[d]) = pos_fract(p[d], level.scale);
    }
    (grid, frac)
}

fn sample(positions: &[f32], i: usize) -> [f32; 3] {
    [positions[3 * i], positions[3 * i + 1], positions[3 * i + 2]]
}

/// Forward pass. `positions`: [n, 3] f32 in [0, 1]; `table`: [entries, F] f32.
/// Returns `encoded`: [n, L * F] f32, `encoded[i, l * F + f] = sum over the 8
/// corners of weight * table[entry, f]`.
pub fn hash_encode_forward(cfg: &HashGridConfig, positions: &[f32], table: &[f32]) -> Vec<f32> {
    hash_encode_forward_footprint(cfg, positions, None, table)
}

/// [`hash_encode_forward`] with each level's features times
/// [`footprint_weight`]`(footprint[i], scale_l)` where `footprint` (`[n]` f32,
/// each sample's Gaussian standard deviation in the grid's units) is given.
pub fn hash_encode_forward_footprint(
    cfg: &HashGridConfig,
    positions: &[f32],
    footprint: Option<&[f32]>,
    table: &[f32],
) -> Vec<f32> {
    let levels = levels(cfg);
    let f_count = cfg.n_features_per_level as usize;
    let width = levels.len() * f_count;
    let n = positions.len() / 3;
    assert_eq!(
        table.len(),
        total_entries(&levels) as usize * f_count,
        "table size"
    );
    check_footprint(footprint, n);
    let mut out = vec![0f32; n * width];
    for i in 0..n {
        let p = sample(positions, i);
        let lw = level_weights(&levels, footprint, i);
        for (l, level) in levels.iter().enumerate() {
            let (grid, frac) = locate(p, level);
            let mut acc = vec![0f32; f_count];
            for c in 0..8 {
                let (g, weight, _) = corner(grid, frac, c);
                let row = level.entry(g) as usize * f_count;
                for f in 0..f_count {
                    acc[f] += weight * table[row + f];
                }
            }
            if footprint.is_some() {
                acc.iter_mut().for_each(|a| *a *= lw[l]);
            }
            out[i * width + l * f_count..][..f_count].copy_from_slice(&acc);
        }
    }
    out
}

/// Backward pass to the table, accumulating (`+=`, as the kernels do; zero
/// `d_table` first for a plain gradient): `d_table[entry, f] += weight *
/// d_out[i, l * F + f]`. `positions`: [n, 3]; `d_out`: [n, L * F]; `d_table`:
/// [entries, F]. Samples are added in order, in `f32`.
pub fn hash_encode_backward_table(
    cfg: &HashGridConfig,
    positions: &[f32],
    d_out: &[f32],
    d_table: &mut [f32],
) {
    hash_encode_backward_table_footprint(cfg, positions, None, d_out, d_table)
}

/// [`hash_encode_backward_table`] of [`hash_encode_forward_footprint`]: each
/// level's `d_out` times its [`footprint_weight`] first (the footprint gets
/// no gradient: it is an input from the cone, not a parameter).
pub fn hash_encode_backward_table_footprint(
    cfg: &HashGridConfig,
    positions: &[f32],
    footprint: Option<&[f32]>,
    d_out: &[f32],
    d_table: &mut [f32],
) {
    for_each_table_term(
        cfg,
        positions,
        footprint,
        d_out,
        d_table.len(),
        |k, term| d_table[k] += term,
    );
}

/// The terms of the table gradient in sample order: `add(k, weight * d)`
/// for each sample, level, corner and feature, `k` the index into
/// `d_table` (`d_table_len` values, checked), `d` the sample's `d_out`
/// times its level's [`footprint_weight`] where there is a footprint.
fn for_each_table_term(
    cfg: &HashGridConfig,
    positions: &[f32],
    footprint: Option<&[f32]>,
    d_out: &[f32],
    d_table_len: usize,
    mut add: impl FnMut(usize, f32),
) {
    let levels = levels(cfg);
    let f_count = cfg.n_features_per_level as usize;
    let width = levels.len() * f_count;
    let n = positions.len() / 3;
    assert_eq!(d_out.len(), n * width, "d_out size");
    assert_eq!(
        d_table_len,
        total_entries(&levels) as usize * f_count,
        "d_table size"
    );
    check_footprint(footprint, n);
    for i in 0..n {
        let p = sample(positions, i);
        let lw = level_weights(&levels, footprint, i);
        for (l, level) in levels.iter().enumerate() {
            let (grid, frac) = locate(p, level);
            let d: Vec<f32> = d_out[i * width + l * f_count..][..f_count]
                .iter()
                .map(|&v| if footprint.is_some() { v * lw[l] } else { v })
                .collect();
            for c in 0..8 {
                let (g, weight, _) = corner(grid, frac, c);
                let row = level.entry(g) as usize * f_count;
                for (f, &df) in d.iter().enumerate() {
                    add(row + f, weight * df);
                }
            }
        }
    }
}

/// Scale of the fixed-point table gradient (`TableGradVariant::FixedPoint`,
/// glsl/common/fixed_point.glsl): a value is stored as `round(v * 2^48)`.
pub const FIXED_BITS: u32 = 48;

/// Largest magnitude [`to_fixed`] converts (larger values are clamped), 2^14.
pub const FIXED_MAX: f32 = 16384.0;

/// `v` as a fixed-point integer, as `to_fixed` in glsl/common/fixed_point.glsl:
/// clamped to +-[`FIXED_MAX`], times 2^[`FIXED_BITS`], rounded to nearest
/// (ties to even). Exact for |v| >= 2^-25; smaller values are rounded by at
/// most 2^-49.
pub fn to_fixed(v: f32) -> i64 {
    let scaled = v.clamp(-FIXED_MAX, FIXED_MAX) * (1u64 << FIXED_BITS) as f32;
    scaled.round_ties_even() as i64
}

/// A fixed-point sum back as a float (one rounding), as `from_fixed` in the GLSL.
pub fn from_fixed(x: i64) -> f32 {
    x as f32 * (1.0 / (1u64 << FIXED_BITS) as f32)
}

/// [`hash_encode_backward_table_footprint`] as the fixed-point kernels add it
/// (`glsl/hash_encode_bwd_fixed{,_lane}.comp`, then
/// `glsl/hash_encode_bwd_fixed_sum.comp`): each term `weight * d` converted
/// by [`to_fixed`] and summed as integers (so in any order), the sum converted
/// back by [`from_fixed`] and added to `d_table`. (The lane kernel adds the
/// terms of lanes sharing a cell as floats before converting them, which
/// this oracle does not: up to 8 terms, a few f32 roundings.)
pub fn hash_encode_backward_table_fixed(
    cfg: &HashGridConfig,
    positions: &[f32],
    footprint: Option<&[f32]>,
    d_out: &[f32],
    d_table: &mut [f32],
) {
    let mut acc = vec![0i64; d_table.len()];
    for_each_table_term(
        cfg,
        positions,
        footprint,
        d_out,
        d_table.len(),
        |k, term| acc[k] = acc[k].wrapping_add(to_fixed(term)),
    );
    for (t, a) in d_table.iter_mut().zip(acc) {
        if a != 0 {
            *t += from_fixed(a);
        }
    }
}

/// Backward pass to the positions. `positions`: [n, 3]; `table`: [entries, F];
/// `d_out`: [n, L * F]. Returns `d_pos`: [n, 3], `d_pos[i, d] = sum over levels
/// of scale_l * sum over corners of (sum over f of d_out * table) * d weight /
/// d frac_d`. Undefined exactly on a grid line, where the encoding has a kink.
pub fn hash_encode_backward_position(
    cfg: &HashGridConfig,
    positions: &[f32],
    table: &[f32],
    d_out: &[f32],
) -> Vec<f32> {
    hash_encode_backward_position_footprint(cfg, positions, None, table, d_out)
}

/// [`hash_encode_backward_position`] of [`hash_encode_forward_footprint`]:
/// each level's term times its [`footprint_weight`] (which does not depend
/// on the position).
pub fn hash_encode_backward_position_footprint(
    cfg: &HashGridConfig,
    positions: &[f32],
    footprint: Option<&[f32]>,
    table: &[f32],
    d_out: &[f32],
) -> Vec<f32> {
    let levels = levels(cfg);
    let f_count = cfg.n_features_per_level as usize;
    let width = levels.len() * f_count;
    let n = positions.len() / 3;
    assert_eq!(d_out.len(), n * width, "d_out size");
    assert_eq!(
        table.len(),
        total_entries(&levels) as usize * f_count,
        "table size"
    );
    check_footprint(footprint, n);
    let mut d_pos = vec![0f32; 3 * n];
    for i in 0..n {
        let p = sample(positions, i);
        let lw = level_weights(&levels, footprint, i);
        let mut acc = [0f32; 3];
        for (l, level) in levels.iter().enumerate() {
            let (grid, frac) = locate(p, level);
            let mut grad = [0f32; 3];
            for c in 0..8 {
                let (g, _, dweight) = corner(grid, frac, c);
                let row = level.entry(g) as usize * f_count;
                let mut dot = 0f32;
                for f in 0..f_count {
                    dot += d_out[i * width + l * f_count + f] * table[row + f];
                }
                for d in 0..3 {
                    grad[d] += dot * dweight[d];
                }
            }
            for d in 0..3 {
                if footprint.is_some() {
                    grad[d] *= lw[l];
                }
                acc[d] += level.scale * grad[d];
            }
        }
        d_pos[3 * i..3 * i + 3].copy_from_slice(&acc);
    }
    d_pos
}
