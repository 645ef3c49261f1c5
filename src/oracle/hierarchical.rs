//! Oracle of `glsl/hierarchical_stratified.comp` and
//! `glsl/hierarchical_importance.comp` (shared code in
//! `glsl/common/hierarchical.glsl`): NeRF's hierarchical volume sampling
//! (Mildenhall et al. 2020, section 5.2), with the same f32 operations in the
//! same order as the kernels. Host side: [`crate::kernels::hierarchical`].
//!
//! # Per ray: `[near, far]`
//! Ray `o + t d` (world units, `d` unit length). In the box's normalised
//! coordinates `u = (p - min) * inv_size` (the marcher's normalisation,
//! [`crate::oracle::march`]) the ray is `o_n + t d_n` with `o_n = (o - min)
//! * inv_size`, `d_n = d * inv_size`, `t` still in world units. `[near, far]`
//! is the ray's intersection with the box `u in [0, 1]^3` by the slab method
//! (`idir = 1 / d_n`; an axis with `d_n = 0` misses unless `o_n` lies in
//! `[0, 1]` on it), `near` starting from `near_min` instead of 0. The ray hits
//! when `near < far`.
//!
//! **A ray that misses the box** (or whose box segment ends before
//! `near_min`) still gets its full, fixed-size range of samples, so the
//! layout stays `offset = r N`: it gets `near = far = near_min`, so every
//! sample sits at `t = near_min` with `dt = 0` (alpha 0: it contributes
//! nothing when composited, and the importance pass draws no fine sample
//! elsewhere either).
//!
//! # Stratified (coarse) samples
//! `N` samples, `t_i = near + ((i + u_i) inv_n) (far - near)` (`inv_n = 1 /
//! N` computed once on the host), clamped to `[near, far]`; `u_i = 0.5`
//! without jitter, else `unit_float(hash3(seed, ray, i))` (the occupancy
//! grid's PCG hash, [`crate::oracle::occupancy::hash3`]).
//!
//! # Importance (fine) samples
//! From the ray's coarse `t`, `dt` and `sigma` (at `offset = r N_c`, as the
//! stratified pass writes them; `t` sorted within `[near, far]`, `sigma >=
//! 0` finite):
//! - weights as the compositor computes them ([`crate::oracle::composite`]):
//!   `alpha_i = 1 - exp(-sigma_i dt_i)`, `w_i = T_i alpha_i`, `T_{i+1} = T_i
//!   (1 - alpha_i)`, `T_0 = 1`;
//! - **bins**: one per coarse sample, bin `i` between the edges `e_i` and
//!   `e_{i+1}`: `e_0 = near`, `e_i = 0.5 (t_{i-1} + t_i)` (the midpoints of
//!   consecutive samples, as NeRF's `z_vals_mid`), `e_{N_c} = far`. NeRF
//!   itself keeps only the `N_c - 2` interior bins between midpoints (and
//!   drops the first and last weights); closing the outer bins at `near` and
//!   `far` uses every weight and covers all of `[near, far]`;
//! - **padding**: bin `i` has mass `w_i + 1e-5` ([`WEIGHT_PADDING`], NeRF's
//!   `weights + 1e-5`), so every bin has positive mass and the CDF is
//!   strictly increasing; the unnormalised CDF is `C_0 = 0`, `C_{i+1} = C_i +
//!   (w_i + 1e-5)`, piecewise linear in `t` over each bin (a piecewise-
//!   constant PDF);
//! - `N_f` fine samples by inverse CDF: `u_k = (k + j_k) inv_n_f` with `j_k =
//!   0.5` without jitter, else `unit_float(hash3(seed, ray, FINE_STREAM +
//!   k))` (stratified jitter: sorted by construction), target `c = u_k
//!   C_{N_c}`; bin `j` = the last one with `C_j <= c`; `t = e_j + f (e_{j+1} -
//!   e_j)`, `f = clamp((c - C_j) / (C_{j+1} - C_j), 0, 1)`, clamped to
//!   `[e_j, e_{j+1}]` (so the fine `t` are sorted even after rounding);
//! - **merge**: the `N_c` coarse and `N_f` fine `t` merged into one sorted
//!   list of `N_c + N_f` (a coarse `t` goes first on a tie), written in the
//!   stratified layout with `offset = r (N_c + N_f)`. NeRF evaluates its fine
//!   network on all of them.
//!
//! # Output layout (both passes, the marcher's and the compositor's)
//! `rays [R]` (u32 offset, u32 count) with `offset = r N`, `count = N`;
//! `positions [S, 3]` `clamp(o_n + t d_n, 0, 1)`; `dirs [S, 3]` the ray's
//! direction; `t [S]`; **`dt [S]` = `t_{s+1} - t_s`, and `far - t_s` for
//! the ray's last sample** (world units, `>= 0`; the marcher's `dt` is also
//! the step to the next sample). The `dt` of a ray therefore sum to `far -
//! t_0` (the stretch `[near, t_0]` before the first sample gets none, as in
//! NeRF, which uses `t_{i+1} - t_i` and, for the last sample, 1e10 instead of
//! `far - t_last`).

//!
//! # Mip-NeRF: samples are intervals ([`HierarchicalMode::MipNerf`])
//! Mip-NeRF casts a cone per pixel and encodes each *interval* `[t_i,
//! t_{i+1}]` of it (a conical frustum), so both passes produce `N` intervals
//! from `N + 1` sorted edges; a sample's `t` is its interval's midpoint `0.5
//! (e_i + e_{i+1})` and its `dt` the interval's width `e_{i+1} - e_i` (the
//! compositor's `alpha = 1 - exp(-sigma dt)` and depth at `t`, as Mip-NeRF's
//! `volumetric_rendering` with `t_mids` and `t_dists`); the layout is the
//! same (`offset = r N`), positions are the midpoints'. The intervals of a
//! ray tile `[e_0, e_N]`: `dt` sum to `e_N - e_0` and interval `s` ends
//! where `s + 1` starts (up to the rounding of the midpoint).
//! - **Coarse edges** (Mip-NeRF's `sample_along_rays`, `lindisp` off):
//!   `N_c + 1` edges at `x_i = i inv_n` of `[near, far]` (`linspace`; `x_N =
//!   1` exactly) without jitter; with jitter edge `i` is uniform within its
//!   cell between the midpoints of the `linspace` values, `lo_i = max(i -
//!   0.5, 0) inv_n`, `hi_i = min((i + 0.5) inv_n, 1)`, `x_i = clamp(lo_i +
//!   u_i (hi_i - lo_i), lo_i, hi_i)` with `u_i = unit_float(hash3(seed, ray,
//!   i))`; `e_i = clamp(near + x_i (far - near), near, far)`. Sorted by
//!   construction (the cells touch but do not overlap).
//! - **Edges back from the coarse samples** (the resampling pass reads the
//!   coarse `t` and `dt`): `e_0 = t_0 - 0.5 dt_0`, `e_{i+1} = max(e_i, t_i +
//!   0.5 dt_i)` (the `max` keeps them sorted where rounding would not).
//! - **Weights** as in NeRF mode (`dt` the widths), then **blurred** by
//!   Mip-NeRF's 2-tap max and 2-tap average filter ([`blur_weights`]):
//!   `w_pad = [w_0, w_0 .. w_{N-1}, w_{N-1}]` (`N + 2`), `w_max_i =
//!   max(w_pad_i, w_pad_{i+1})` (`N + 1`), `w_blur_i = 0.5 (w_max_i +
//!   w_max_{i+1})` (`N`); bin `i` (`[e_i, e_{i+1}]`) gets mass `w_blur_i +
//!   0.01` ([`RESAMPLE_PADDING`], Mip-NeRF's `resample_padding`). The bin
//!   masses then sum to at least `0.01 N`, so the `1e-5` floor of Mip-NeRF's
//!   `sorted_piecewise_constant_pdf` never applies and is left out. CDF `C_0
//!   = 0`, `C_{i+1} = C_i + (w_blur_i + 0.01)`, unnormalised.
//! - **Fine edges**: `N_f + 1` of them by the same inverse CDF as NeRF mode
//!   (the last bin with `C_j <= c`, linear within it, clamped to it) at `c =
//!   u_k C_N`: with jitter `u_k = (k + j_k) / (N_f + 1)`, `j_k =
//!   unit_float(hash3(seed, ray, FINE_STREAM + k))` (Mip-NeRF's stratified
//!   `u`); without, `u_k = k / N_f` (Mip-NeRF's `linspace(0, 1, N_f + 1)`;
//!   it stops at `1 - eps`, here the top is `1` up to the rounding of `k
//!   (1 / N_f)`, so the fine intervals span `[e_0, e_N]`). Sorted by
//!   construction (increasing targets, bins found by a forward scan,
//!   clamped to their bins; Mip-NeRF sorts them).
//! - **Fine samples**: the `N_f` intervals between consecutive fine edges,
//!   written at `offset = r N_f`, **replacing** the coarse ones (Mip-NeRF
//!   does not merge: its fine pass sees the resampled intervals alone).
use serde::{Deserialize, Serialize};

use crate::data::Aabb;
use crate::oracle::occupancy::{hash3, unit_float};

/// Coarse samples per ray at most in the importance pass (the kernel keeps
/// each ray's coarse `t` and CDF in private arrays of this size).
pub const MAX_COARSE: u32 = 128;

/// Fine samples per ray at most in the importance pass.
pub const MAX_FINE: u32 = 256;

/// Samples per ray at most in the stratified pass: half of llvmpipe's
/// 65535-iteration loop budget per invocation, as the marcher's
/// [`crate::oracle::march::MAX_ITERATIONS`].
pub const MAX_STRATIFIED: u32 = 32768;

/// NeRF's padding of the weights before they become a PDF (`weights + 1e-5`).
pub const WEIGHT_PADDING: f32 = 1e-5;

/// Mip-NeRF's `resample_padding`: added to every blurred weight before the
/// resampling pass draws from them (an `alpha` of 0.01 per bin, so that a
/// ray whose coarse pass found nothing still spreads its fine intervals).
pub const RESAMPLE_PADDING: f32 = 0.01;

/// How the two passes read and write their samples (see the module doc).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HierarchicalMode {
    /// NeRF: points; fine samples drawn from the weights padded by 1e-5
    /// over the midpoint bins and merged with the coarse ones (`N_c + N_f`
    /// per ray).
    #[default]
    Nerf,
    /// Mip-NeRF: intervals between `N + 1` edges; fine edges drawn from the
    /// blurred weights padded by 0.01, the `N_f` fine intervals replacing
    /// the coarse ones.
    MipNerf,
}

impl HierarchicalMode {
    /// Samples per ray the importance pass writes: `N_c + N_f` (NeRF) or
    /// `N_f` (Mip-NeRF).
    pub fn fine_per_ray(self, n_coarse: u32, n_fine: u32) -> u32 {
        match self {
            HierarchicalMode::Nerf => n_coarse + n_fine,
            HierarchicalMode::MipNerf => n_fine,
        }
    }

    /// Whether samples are intervals (midpoint `t`, width `dt`).
    pub fn intervals(self) -> bool {
        self == HierarchicalMode::MipNerf
    }
}

/// Fine sample `k` of ray `r` draws its jitter from hash stream
/// `FINE_STREAM + k` (coarse sample `i` from stream `i`), so one seed may
/// serve both passes without correlating them.
pub const FINE_STREAM: u32 = 1 << 16;

/// The box and the near plane, as the kernels' push constants carry them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SamplerParams {
    /// The box's minimum corner (world units).
    pub box_min: [f32; 3],
    /// `1 / (max - min)` per axis.
    pub inv_size: [f32; 3],
    /// `near` is at least this (world units, >= 0).
    pub near_min: f32,
    /// NeRF's points or Mip-NeRF's intervals (the kernels' `intervals` push
    /// constant).
    pub mode: HierarchicalMode,
}

impl SamplerParams {
    /// Parameters for sampling inside `aabb`, no nearer than `near_min`.
    pub fn new(aabb: &Aabb, near_min: f32) -> Self {
        SamplerParams {
            box_min: aabb.min.to_array(),
            inv_size: (1.0 / aabb.size()).to_array(),
            near_min,
            mode: HierarchicalMode::Nerf,
        }
    }

    /// These parameters with `mode`.
    pub fn with_mode(self, mode: HierarchicalMode) -> Self {
        SamplerParams { mode, ..self }
    }

    /// Why the parameters are unusable, if they are.
    pub fn validate(&self) -> Result<(), String> {
        if self.inv_size.iter().any(|&v| !(v.is_finite() && v > 0.0))
            || self.box_min.iter().any(|v| !v.is_finite())
        {
            return Err(format!(
                "hierarchical sampling: the box (min {:?}, 1 / size {:?}) must be finite with \
                 a positive size on every axis",
                self.box_min, self.inv_size
            ));
        }
        if !(self.near_min.is_finite() && self.near_min >= 0.0) {
            return Err(format!(
                "hierarchical sampling: near_min {} must be finite and >= 0",
                self.near_min
            ));
        }
        Ok(())
    }

    /// The ray in normalised coordinates: `(o_n, d_n)`.
    pub fn normalised_ray(&self, origin: [f32; 3], dir: [f32; 3]) -> ([f32; 3], [f32; 3]) {
        let o_n = std::array::from_fn(|k| (origin[k] - self.box_min[k]) * self.inv_size[k]);
        let d_n = std::array::from_fn(|k| dir[k] * self.inv_size[k]);
        (o_n, d_n)
    }

    /// `[near, far]` of a ray that hits the box (`near >= near_min`), or `None`.
    pub fn hit(&self, o_n: [f32; 3], d_n: [f32; 3]) -> Option<(f32, f32)> {
        let mut near = self.near_min;
        let mut far = f32::INFINITY;
        for k in 0..3 {
            if d_n[k] == 0.0 {
                if o_n[k] < 0.0 || o_n[k] > 1.0 {
                    return None;
                }
                continue;
            }
            let idir = 1.0 / d_n[k];
            let a = -o_n[k] * idir;
            let b = (1.0 - o_n[k]) * idir;
            near = near.max(a.min(b));
            far = far.min(a.max(b));
        }
        (near < far).then_some((near, far))
    }

    /// `[near, far]` of any ray: [`SamplerParams::hit`], or `(near_min,
    /// near_min)` for a ray that misses (all its samples get `dt = 0`).
    pub fn bounds(&self, o_n: [f32; 3], d_n: [f32; 3]) -> (f32, f32) {
        self.hit(o_n, d_n).unwrap_or((self.near_min, self.near_min))
    }
}

/// A sample's position: `clamp(o_n + t d_n, 0, 1)` per axis.
pub fn position(o_n: [f32; 3], d_n: [f32; 3], t: f32) -> [f32; 3] {
    std::array::from_fn(|k| (o_n[k] + t * d_n[k]).clamp(0.0, 1.0))
}

/// The stratified `t` of sample `i` of `n`: `near + ((i + u) inv_n) (far -
/// near)`, clamped to `[near, far]`; `u` is 0.5 or `unit_float(hash3(seed,
/// ray, i))`.
pub fn stratified_t(near: f32, far: f32, i: u32, inv_n: f32, seed: Option<u32>, ray: u32) -> f32 {
    let u = match seed {
        Some(s) => unit_float(hash3(s, ray, i)),
        None => 0.5,
    };
    let x = (i as f32 + u) * inv_n;
    (near + x * (far - near)).max(near).min(far)
}

/// `dt` of sorted `t`: `t_{s+1} - t_s`, and `far - t_last` for the last.
pub fn steps(t: &[f32], far: f32) -> Vec<f32> {
    (0..t.len())
        .map(|s| t.get(s + 1).copied().unwrap_or(far) - t[s])
        .collect()
}

/// Compositing weights `w_i = T_i (1 - exp(-sigma_i dt_i))`, as the
/// compositor computes them (no early termination).
pub fn weights(sigma: &[f32], dt: &[f32]) -> Vec<f32> {
    let mut transmittance = 1.0f32;
    sigma
        .iter()
        .zip(dt)
        .map(|(&s, &d)| {
            let alpha = 1.0 - (-(s * d)).exp();
            let w = transmittance * alpha;
            transmittance *= 1.0 - alpha;
            w
        })
        .collect()
}

/// The `N_c + 1` bin edges: `near`, the midpoints `0.5 (t_{i-1} + t_i)`, `far`.
pub fn bin_edges(t: &[f32], near: f32, far: f32) -> Vec<f32> {
    let mut edges = vec![near];
    edges.extend(t.windows(2).map(|w| 0.5 * (w[0] + w[1])));
    edges.push(far);
    edges
}

/// The unnormalised CDF of the padded weights: `C_0 = 0`, `C_{i+1} = C_i +
/// (w_i + 1e-5)` (`N_c + 1` values).
pub fn padded_cdf(weights: &[f32]) -> Vec<f32> {
    let mut cdf = vec![0.0f32];
    let mut c = 0.0f32;
    for &w in weights {
        c += w + WEIGHT_PADDING;
        cdf.push(c);
    }
    cdf
}

/// One draw by inverse CDF: the `t` at target `c` (in `[0, C_N]`) over the
/// bins `edges` (`N + 1`) with the unnormalised CDF `cdf` (`N + 1`): bin `j`
/// the last with `C_j <= c`, `t = e_j + f (e_{j+1} - e_j)`, `f = clamp((c -
/// C_j) / (C_{j+1} - C_j), 0, 1)`, clamped to `[e_j, e_{j+1}]`.
pub fn invert_cdf(edges: &[f32], cdf: &[f32], c: f32) -> f32 {
    let n_bins = edges.len() - 1;
    let j = (0..n_bins).rev().find(|&j| cdf[j] <= c).unwrap_or(0);
    let (c0, c1) = (cdf[j], cdf[j + 1]);
    let (e0, e1) = (edges[j], edges[j + 1]);
    let f = ((c - c0) / (c1 - c0)).clamp(0.0, 1.0);
    (e0 + f * (e1 - e0)).max(e0).min(e1)
}

/// `n_fine` samples by inverse CDF over the bins `edges` (`N_c + 1`) with
/// the CDF `cdf` (`N_c + 1`, from [`padded_cdf`]): sorted, in `[e_0,
/// e_{N_c}]`. `seed`: stratified jitter (else `u_k = (k + 0.5) / n_fine`).
pub fn inverse_cdf(
    edges: &[f32],
    cdf: &[f32],
    n_fine: u32,
    seed: Option<u32>,
    ray: u32,
) -> Vec<f32> {
    let total = cdf[edges.len() - 1];
    let inv_n = 1.0 / n_fine as f32;
    (0..n_fine)
        .map(|k| {
            let j_k = match seed {
                Some(s) => unit_float(hash3(s, ray, FINE_STREAM + k)),
                None => 0.5,
            };
            let u = (k as f32 + j_k) * inv_n;
            invert_cdf(edges, cdf, u * total)
        })
        .collect()
}

/// Mip-NeRF's blur of a ray's weights (`N`, from [`weights`]): a 2-tap max
/// filter over the weights padded by repeating the end ones, then a 2-tap
/// average, `w_blur_i = 0.5 (max(w_{i-1}, w_i) + max(w_i, w_{i+1}))` with
/// `w_{-1} = w_0`, `w_N = w_{N-1}` (`N` values; Mip-NeRF's
/// `resample_along_rays`). A lone spike keeps its height and spreads half
/// of it to each neighbour, so the fine pass also covers the intervals
/// beside a surface the coarse pass found.
pub fn blur_weights(w: &[f32]) -> Vec<f32> {
    let n = w.len();
    (0..n)
        .map(|i| {
            let prev = w[i.saturating_sub(1)];
            let next = w[(i + 1).min(n - 1)];
            0.5 * (prev.max(w[i]) + w[i].max(next))
        })
        .collect()
}

/// The unnormalised CDF of the blurred weights padded by
/// [`RESAMPLE_PADDING`]: `C_0 = 0`, `C_{i+1} = C_i + (w_blur_i + 0.01)`
/// (`N + 1` values).
pub fn blurred_cdf(weights: &[f32]) -> Vec<f32> {
    let mut cdf = vec![0.0f32];
    let mut c = 0.0f32;
    for b in blur_weights(weights) {
        c += b + RESAMPLE_PADDING;
        cdf.push(c);
    }
    cdf
}

/// Mip-NeRF's coarse edge `i` (`0..=n`) of `n` intervals of `[near, far]`
/// (`inv_n = 1 / n`): `linspace` without jitter (edge `n` at `far`
/// exactly), else uniform within its cell (see the module doc).
#[allow(clippy::too_many_arguments)]
pub fn stratified_edge(
    near: f32,
    far: f32,
    i: u32,
    n: u32,
    inv_n: f32,
    seed: Option<u32>,
    ray: u32,
) -> f32 {
    let fi = i as f32;
    let x = match seed {
        Some(s) => {
            let u = unit_float(hash3(s, ray, i));
            let lo = ((fi - 0.5) * inv_n).max(0.0);
            let hi = ((fi + 0.5) * inv_n).min(1.0);
            (lo + u * (hi - lo)).max(lo).min(hi)
        }
        None if i >= n => 1.0,
        None => fi * inv_n,
    };
    (near + x * (far - near)).max(near).min(far)
}

/// The edges of intervals given by midpoint `t` and width `dt` (`N` each):
/// `e_0 = t_0 - 0.5 dt_0`, `e_{i+1} = max(e_i, t_i + 0.5 dt_i)` (`N + 1`).
pub fn interval_edges(t: &[f32], dt: &[f32]) -> Vec<f32> {
    let mut edges = vec![t[0] - 0.5 * dt[0]];
    for (&ti, &d) in t.iter().zip(dt) {
        let last = edges[edges.len() - 1];
        edges.push(last.max(ti + 0.5 * d));
    }
    edges
}

/// The intervals between sorted `edges` (`N + 1`): midpoints `0.5 (e_i +
/// e_{i+1})` and widths `e_{i+1} - e_i` (`N` each).
pub fn intervals(edges: &[f32]) -> (Vec<f32>, Vec<f32>) {
    edges
        .windows(2)
        .map(|e| (0.5 * (e[0] + e[1]), e[1] - e[0]))
        .unzip()
}

/// Mip-NeRF's `N_f + 1` fine edges of one ray from its coarse intervals
/// (midpoints `t`, widths `dt`, `N_c` each) and densities.
pub fn resampled_edges(
    t: &[f32],
    dt: &[f32],
    sigma: &[f32],
    n_fine: u32,
    seed: Option<u32>,
    ray: u32,
) -> Vec<f32> {
    let edges = interval_edges(t, dt);
    let cdf = blurred_cdf(&weights(sigma, dt));
    let total = cdf[edges.len() - 1];
    let inv_n = match seed {
        Some(_) => 1.0 / (n_fine + 1) as f32,
        None => 1.0 / n_fine as f32,
    };
    (0..=n_fine)
        .map(|k| {
            let j_k = match seed {
                Some(s) => unit_float(hash3(s, ray, FINE_STREAM + k)),
                None => 0.0,
            };
            let u = (k as f32 + j_k) * inv_n;
            invert_cdf(&edges, &cdf, u * total)
        })
        .collect()
}

/// Merges two sorted lists; on a tie the element of `a` goes first.
pub fn merge_sorted(a: &[f32], b: &[f32]) -> Vec<f32> {
    let mut out = Vec::with_capacity(a.len() + b.len());
    let (mut i, mut k) = (0, 0);
    while i < a.len() || k < b.len() {
        if k >= b.len() || (i < a.len() && a[i] <= b[k]) {
            out.push(a[i]);
            i += 1;
        } else {
            out.push(b[k]);
            k += 1;
        }
    }
    out
}

/// All rays' samples, in the kernels' layout.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampleOutput {
    /// `[R]` (offset, count) = `(r N, N)`.
    pub rays: Vec<[u32; 2]>,
    /// `[S, 3]` positions normalised to the box, in `[0, 1]^3`.
    pub positions: Vec<f32>,
    /// `[S, 3]` ray directions.
    pub dirs: Vec<f32>,
    /// `[S]` distances along the ray (world units; Mip-NeRF: the
    /// intervals' midpoints).
    pub t: Vec<f32>,
    /// `[S]` steps to the next sample (`far - t` for a ray's last;
    /// Mip-NeRF: the intervals' widths).
    pub dt: Vec<f32>,
}

impl SampleOutput {
    /// Appends ray `r`'s samples at sorted `t` (offset = the current length).
    fn push_ray(&mut self, o_n: [f32; 3], d_n: [f32; 3], dir: &[f32], t: &[f32], far: f32) {
        self.rays.push([self.t.len() as u32, t.len() as u32]);
        for &ts in t {
            self.positions.extend(position(o_n, d_n, ts));
            self.dirs.extend(dir);
        }
        self.dt.extend(steps(t, far));
        self.t.extend(t);
    }

    /// Appends a ray's intervals between sorted `edges` (Mip-NeRF mode).
    fn push_intervals(&mut self, o_n: [f32; 3], d_n: [f32; 3], dir: &[f32], edges: &[f32]) {
        let (t, dt) = intervals(edges);
        self.rays.push([self.t.len() as u32, t.len() as u32]);
        for &ts in &t {
            self.positions.extend(position(o_n, d_n, ts));
            self.dirs.extend(dir);
        }
        self.dt.extend(dt);
        self.t.extend(t);
    }
}

/// Why sample counts are unusable, if they are (`n_fine = None`: the
/// stratified pass).
pub fn check_counts(n_coarse: u32, n_fine: Option<u32>) -> Result<(), String> {
    let max_coarse = if n_fine.is_some() {
        MAX_COARSE
    } else {
        MAX_STRATIFIED
    };
    if !(1..=max_coarse).contains(&n_coarse) {
        return Err(format!(
            "hierarchical sampling: {n_coarse} coarse samples per ray, must be 1 to {max_coarse}"
        ));
    }
    if let Some(n_fine) = n_fine {
        if !(1..=MAX_FINE).contains(&n_fine) {
            return Err(format!(
                "hierarchical sampling: {n_fine} fine samples per ray, must be 1 to {MAX_FINE}"
            ));
        }
    }
    Ok(())
}

fn ray(v: &[f32], r: usize) -> [f32; 3] {
    [v[3 * r], v[3 * r + 1], v[3 * r + 2]]
}

/// The stratified pass over `origins`/`dirs` (`[R, 3]`): `n` samples per
/// ray (NeRF: points; Mip-NeRF: the intervals between `n + 1` edges),
/// jittered from `seed`.
pub fn stratified(
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    n: u32,
    seed: Option<u32>,
) -> SampleOutput {
    let inv_n = 1.0 / n as f32;
    let mut out = SampleOutput::default();
    for r in 0..origins.len() / 3 {
        let (o_n, d_n) = p.normalised_ray(ray(origins, r), ray(dirs, r));
        let (near, far) = p.bounds(o_n, d_n);
        let dir = &dirs[3 * r..3 * r + 3];
        if p.mode.intervals() {
            let edges: Vec<f32> = (0..=n)
                .map(|i| stratified_edge(near, far, i, n, inv_n, seed, r as u32))
                .collect();
            out.push_intervals(o_n, d_n, dir, &edges);
        } else {
            let t: Vec<f32> = (0..n)
                .map(|i| stratified_t(near, far, i, inv_n, seed, r as u32))
                .collect();
            out.push_ray(o_n, d_n, dir, &t, far);
        }
    }
    out
}

/// The fine `t` of one ray (before the merge) from its coarse `t`, `dt`
/// and `sigma` (`N_c` each).
#[allow(clippy::too_many_arguments)]
pub fn fine_t(
    near: f32,
    far: f32,
    t: &[f32],
    dt: &[f32],
    sigma: &[f32],
    n_fine: u32,
    seed: Option<u32>,
    ray: u32,
) -> Vec<f32> {
    let edges = bin_edges(t, near, far);
    let cdf = padded_cdf(&weights(sigma, dt));
    inverse_cdf(&edges, &cdf, n_fine, seed, ray)
}

/// The importance pass: coarse `t`, `dt`, `sigma` (`[R N_c]`, ray `r` at
/// `r N_c`) -> NeRF: `N_c + N_f` merged samples per ray; Mip-NeRF: the `N_f`
/// resampled intervals; fine draws jittered from `seed`.
#[allow(clippy::too_many_arguments)]
pub fn importance(
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    coarse_t: &[f32],
    coarse_dt: &[f32],
    sigma: &[f32],
    n_coarse: u32,
    n_fine: u32,
    seed: Option<u32>,
) -> SampleOutput {
    let nc = n_coarse as usize;
    let mut out = SampleOutput::default();
    for r in 0..origins.len() / 3 {
        let (o_n, d_n) = p.normalised_ray(ray(origins, r), ray(dirs, r));
        let (near, far) = p.bounds(o_n, d_n);
        let range = r * nc..(r + 1) * nc;
        let t = &coarse_t[range.clone()];
        let dir = &dirs[3 * r..3 * r + 3];
        if p.mode.intervals() {
            let edges = resampled_edges(
                t,
                &coarse_dt[range.clone()],
                &sigma[range],
                n_fine,
                seed,
                r as u32,
            );
            out.push_intervals(o_n, d_n, dir, &edges);
            continue;
        }
        let fine = fine_t(
            near,
            far,
            t,
            &coarse_dt[range.clone()],
            &sigma[range],
            n_fine,
            seed,
            r as u32,
        );
        out.push_ray(o_n, d_n, dir, &merge_sorted(t, &fine), far);
    }
    out
}
