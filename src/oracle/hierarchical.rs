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
}

impl SamplerParams {
    /// Parameters for sampling inside `aabb`, no nearer than `near_min`.
    pub fn new(aabb: &Aabb, near_min: f32) -> Self {
        SamplerParams {
            box_min: aabb.min.to_array(),
            inv_size: (1.0 / aabb.size()).to_array(),
            near_min,
        }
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
    let n_bins = edges.len() - 1;
    let total = cdf[n_bins];
    let inv_n = 1.0 / n_fine as f32;
    (0..n_fine)
        .map(|k| {
            let j_k = match seed {
                Some(s) => unit_float(hash3(s, ray, FINE_STREAM + k)),
                None => 0.5,
            };
            let u = (k as f32 + j_k) * inv_n;
            let c = u * total;
            // The last bin whose CDF starts at or below the target.
            let j = (0..n_bins).rev().find(|&j| cdf[j] <= c).unwrap_or(0);
            let (c0, c1) = (cdf[j], cdf[j + 1]);
            let (e0, e1) = (edges[j], edges[j + 1]);
            let f = ((c - c0) / (c1 - c0)).clamp(0.0, 1.0);
            (e0 + f * (e1 - e0)).max(e0).min(e1)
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
    /// `[S]` distances along the ray (world units).
    pub t: Vec<f32>,
    /// `[S]` steps to the next sample (`far - t` for a ray's last).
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
/// ray, jittered from `seed`.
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
        let t: Vec<f32> = (0..n)
            .map(|i| stratified_t(near, far, i, inv_n, seed, r as u32))
            .collect();
        out.push_ray(o_n, d_n, &dirs[3 * r..3 * r + 3], &t, far);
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
/// `r N_c`) -> `N_c + N_f` merged samples per ray, fine draws jittered from
/// `seed`.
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
        out.push_ray(
            o_n,
            d_n,
            &dirs[3 * r..3 * r + 3],
            &merge_sorted(t, &fine),
            far,
        );
    }
    out
}
