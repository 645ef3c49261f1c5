//! Oracle of `glsl/march.comp` (count and write passes) and
//! `glsl/march_scan.comp`: Instant-NGP's ray marcher over the cascaded
//! occupancy bitfield ([`crate::oracle::occupancy`] for the grid layout),
//! with the same f32 operations in the same order as the kernel.
//!
//! # Per ray
//! Ray `o + t d` (world units, `d` unit length). In the box's normalised
//! coordinates `u = (p - min) * inv_size` the ray is `o_n + t d_n`, `t` still in
//! world units. `[t0, t1]`: the ray's intersection with the march domain (the
//! outermost cascade, `u` in `[0.5 - 2^(C-2), 0.5 + 2^(C-2)]^3`), `t0 >= 0`; a
//! ray missing it (or grazing it, `t0 >= t1`) gets no samples. First `t = t0`,
//! plus with jitter `calc_dt(t0) * unit_float(hash3(seed, ray, 0))`.
//!
//! Step rule (instant-ngp's `calc_dt`): `dt = clamp(t * cone_angle, dt_min,
//! dt_max)`, `dt_min = |box diagonal| / 1024`, `dt_max = |box diagonal|
//! 2^(C-1) / res` (one cell diagonal of the outermost cascade); cone angle 0
//! gives constant steps.
//!
//! Loop, while `t < t1`, `samples < max_samples` and `iterations <`
//! [`MAX_ITERATIONS`], with `dt = calc_dt(t)`:
//! - if `t >= t_skip` (not skipping): the cascade is `mip_from_dt(dt, u)`; if
//!   the cell of `u` in it is occupied, emit a sample at `t` (position `u`
//!   normalised to the march domain and clamped to `[0,1]`, direction `d`,
//!   `dt`, `t`). Else skip the empty cell (instant-ngp's
//!   `advance_to_next_voxel`), with `dist = distance_to_next_voxel` (the DDA
//!   distance to the nearest cell boundary of that cascade along the ray):
//!   with cone angle 0, jump whole steps at once, `t += ceil(max(dist / dt,
//!   0.5)) dt` (instant-ngp's analytic variant; one iteration per empty
//!   cell), and go to the next iteration; with a cone angle, `t_skip = t +
//!   dist` and step on one `dt` per iteration until `t >= t_skip` (instant-
//!   ngp's "regular stepping", flattened into this loop: the same `t`s);
//! - `t += dt`.
//!
//! So an iteration is one sample, one empty cell (cone angle 0) or one `dt`
//! step through an empty cell (cone angle > 0); the iteration cap bounds all
//! three.
//!
//! # Compaction (deterministic, two passes)
//! The count pass writes each ray's sample count; `march_scan` turns the
//! counts into exclusive offsets (`[n_rays + 1]`, the last one the total).
//! The write pass marches again and writes ray `i`'s samples at `offset[i]`
//! when `offset[i + 1] <= capacity`; rays beyond capacity get `(offset, 0)`.
//! Totals: `[written, wanted]`, `written` = the end of the last ray that fits.

use crate::data::Aabb;
use crate::oracle::occupancy::{hash3, is_occupied, min_step, pow2, unit_float, GridLayout};

/// Loop iterations per ray at most (each one sample, one empty cell jumped
/// with constant steps, or one `dt` step through an empty cell with a cone
/// angle): half of llvmpipe's 65535-iteration budget per invocation
/// (`LP_MAX_TGSI_LOOP_ITERATIONS`), past which llvmpipe silently ends loops.
/// A ray that needs more stops there, on every device.
pub const MAX_ITERATIONS: u32 = 32768;

/// Everything the kernel's push constants carry about the march, computed once
/// on the host (so kernel and oracle use the same f32 values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarchParams {
    /// Grid shape.
    pub layout: GridLayout,
    /// The scene box's (cascade 0) minimum corner, world units.
    pub box_min: [f32; 3],
    /// `1 / (max - min)` per axis.
    pub inv_size: [f32; 3],
    /// Smallest step (world units).
    pub dt_min: f32,
    /// Largest step (world units).
    pub dt_max: f32,
    /// `dt = clamp(t * cone_angle, dt_min, dt_max)`; 0: constant steps.
    pub cone_angle: f32,
    /// `2 res sqrt(3) / |diagonal|`: turns a world `dt` into instant-ngp's
    /// `dt * 2 * NERF_GRIDSIZE` (unit-cube units) for `mip_from_dt`.
    pub dt_to_cells: f32,
    /// Samples per ray at most (<= [`MAX_ITERATIONS`]).
    pub max_samples: u32,
    /// Distance from the origin before which rays take no samples
    /// (Instant-NGP's `near_distance`, world units; 0 by default).
    pub near: f32,
}

impl MarchParams {
    /// Parameters for a scene box (cascade 0) and grid; `max_samples` is
    /// clamped to 1..=[`MAX_ITERATIONS`].
    pub fn new(aabb: &Aabb, layout: GridLayout, cone_angle: f32, max_samples: u32) -> Self {
        let size = aabb.size();
        let diag = size.length();
        let dt_min = min_step(aabb);
        let dt_max = diag * pow2(layout.cascades as i32 - 1) / layout.res as f32;
        MarchParams {
            layout,
            box_min: aabb.min.to_array(),
            inv_size: (1.0 / size).to_array(),
            dt_min,
            dt_max: dt_max.max(dt_min),
            cone_angle: cone_angle.max(0.0),
            dt_to_cells: 2.0 * layout.res as f32 * 3f32.sqrt() / diag,
            max_samples: max_samples.clamp(1, MAX_ITERATIONS),
            near: 0.0,
        }
    }

    /// The same with rays starting `near` (world units, >= 0) from their
    /// origins.
    pub fn with_near(mut self, near: f32) -> Self {
        self.near = near.max(0.0);
        self
    }

    /// `clamp(t * cone_angle, dt_min, dt_max)`.
    pub fn calc_dt(&self, t: f32) -> f32 {
        (t * self.cone_angle).max(self.dt_min).min(self.dt_max)
    }

    /// `u = (p - min) * inv_size` per axis.
    pub fn normalise(&self, p: [f32; 3]) -> [f32; 3] {
        std::array::from_fn(|k| (p[k] - self.box_min[k]) * self.inv_size[k])
    }

    /// `0.5 + (u - 0.5) / 2^(C-1)`, clamped to `[0, 1]`.
    pub fn to_domain(&self, u: [f32; 3]) -> [f32; 3] {
        let s = pow2(1 - self.layout.cascades as i32);
        std::array::from_fn(|k| ((u[k] - 0.5) * s + 0.5).clamp(0.0, 1.0))
    }
}

/// `frexp`'s exponent of a positive float (`x = m 2^e`, `m` in [0.5, 1)),
/// from its bits; 0 and subnormals give -126.
pub fn exponent(x: f32) -> i32 {
    ((x.to_bits() >> 23) & 0xff) as i32 - 126
}

/// instant-ngp's `mip_from_pos`: the smallest cascade containing `u`.
pub fn mip_from_pos(p: &MarchParams, u: [f32; 3]) -> u32 {
    let m = (u[0] - 0.5)
        .abs()
        .max((u[1] - 0.5).abs())
        .max((u[2] - 0.5).abs());
    (exponent(m) + 1).clamp(0, p.layout.cascades as i32 - 1) as u32
}

/// instant-ngp's `mip_from_dt`: at least `mip_from_pos`, coarser where the
/// step exceeds half a cell.
pub fn mip_from_dt(p: &MarchParams, dt: f32, u: [f32; 3]) -> u32 {
    let mip = mip_from_pos(p, u) as i32;
    let x = dt * p.dt_to_cells;
    if x < 1.0 {
        return mip as u32;
    }
    exponent(x).max(mip).min(p.layout.cascades as i32 - 1) as u32
}

/// The cell of cascade `mip` holding `u` (clamped into the cascade).
pub fn cell_at(p: &MarchParams, u: [f32; 3], mip: u32) -> u32 {
    let res = p.layout.res;
    let s = pow2(-(mip as i32));
    let xyz: [u32; 3] = std::array::from_fn(|k| {
        let uc = (u[k] - 0.5) * s + 0.5;
        ((uc * res as f32).floor().max(0.0) as u32).min(res - 1)
    });
    p.layout.cell_index(mip, xyz)
}

/// instant-ngp's `distance_to_next_voxel` (a DDA step) in world `t`: the
/// distance to the nearest cell boundary of cascade `mip` ahead of `u` along
/// `d_n` (`idir = 1 / d_n`; axes with `d_n = 0` never cross one).
pub fn distance_to_next_voxel(
    p: &MarchParams,
    u: [f32; 3],
    d_n: [f32; 3],
    idir: [f32; 3],
    mip: u32,
) -> f32 {
    // Cascade `mip` has `res / 2^mip` cells per cascade-0 unit, boundaries at
    // the integers of `q = res_mip (u - 0.5)`.
    let res_mip = p.layout.res as f32 * pow2(-(mip as i32));
    let mut t = f32::INFINITY;
    for k in 0..3 {
        if d_n[k] == 0.0 {
            continue;
        }
        let q = res_mip * (u[k] - 0.5);
        let sign = if d_n[k] > 0.0 { 1.0 } else { -1.0 };
        let boundary = (q + 0.5 + 0.5 * sign).floor();
        t = t.min((boundary - q) * idir[k]);
    }
    (t * (1.0 / res_mip)).max(0.0)
}

/// The ray's `[t0, t1]` within the march domain (`t0 >= near`), or `None`.
pub fn ray_domain(
    p: &MarchParams,
    o_n: [f32; 3],
    d_n: [f32; 3],
    idir: [f32; 3],
) -> Option<(f32, f32)> {
    let half = 0.5 * pow2(p.layout.cascades as i32 - 1);
    let (lo, hi) = (0.5 - half, 0.5 + half);
    let mut t0 = p.near;
    let mut t1 = f32::INFINITY;
    for k in 0..3 {
        if d_n[k] == 0.0 {
            if o_n[k] < lo || o_n[k] > hi {
                return None;
            }
            continue;
        }
        let a = (lo - o_n[k]) * idir[k];
        let b = (hi - o_n[k]) * idir[k];
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    (t0 < t1).then_some((t0, t1))
}

/// One sample of a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Position normalised to the march domain, in `[0, 1]^3`.
    pub position: [f32; 3],
    /// Step length (world units).
    pub dt: f32,
    /// Distance along the ray (world units).
    pub t: f32,
}

/// Marches one ray; `jitter`: the first sample's offset in steps, in [0, 1).
pub fn march_ray(
    p: &MarchParams,
    bitfield: &[u32],
    origin: [f32; 3],
    dir: [f32; 3],
    jitter: Option<f32>,
) -> Vec<Sample> {
    march_ray_from(p, bitfield, origin, dir, jitter, 0.0, p.max_samples).0
}

/// One round of a march in rounds (`march_*_resume.comp`): marches one ray
/// on from `t_resume` (0 at first; the march starts at `max(t0, t_resume)`)
/// for at most `limit` samples. Returns the samples and where the next round
/// goes on: `None` when the march is over (fewer than `limit` samples). The
/// rounds together give [`march_ray`]'s samples (up to the iteration budget,
/// which each round has afresh).
pub fn march_ray_from(
    p: &MarchParams,
    bitfield: &[u32],
    origin: [f32; 3],
    dir: [f32; 3],
    jitter: Option<f32>,
    t_resume: f32,
    limit: u32,
) -> (Vec<Sample>, Option<f32>) {
    let o_n = p.normalise(origin);
    let d_n: [f32; 3] = std::array::from_fn(|k| dir[k] * p.inv_size[k]);
    let idir: [f32; 3] = std::array::from_fn(|k| 1.0 / d_n[k]);
    let mut samples = Vec::new();
    let Some((t0, t1)) = ray_domain(p, o_n, d_n, idir) else {
        return (samples, None);
    };
    let mut t = t0;
    if let Some(j) = jitter {
        t += p.calc_dt(t) * j;
    }
    t = t.max(t_resume);
    let mut t_skip = t;
    let mut iterations = 0;
    while t < t1 && (samples.len() as u32) < limit && iterations < MAX_ITERATIONS {
        iterations += 1;
        let dt = p.calc_dt(t);
        if t >= t_skip {
            let u: [f32; 3] = std::array::from_fn(|k| o_n[k] + t * d_n[k]);
            let mip = mip_from_dt(p, dt, u);
            if is_occupied(bitfield, cell_at(p, u, mip)) {
                samples.push(Sample {
                    position: p.to_domain(u),
                    dt,
                    t,
                });
            } else {
                let dist = distance_to_next_voxel(p, u, d_n, idir, mip);
                if p.cone_angle == 0.0 {
                    // Constant steps: jump the whole steps at once.
                    t += (dist / dt).max(0.5).ceil() * dt;
                    continue;
                }
                t_skip = t + dist;
            }
        }
        t += dt;
    }
    let next = ((samples.len() as u32) >= limit).then_some(t);
    (samples, next)
}

/// Exclusive prefix sum: `[n + 1]`, the last element the total.
pub fn exclusive_scan(counts: &[u32]) -> Vec<u32> {
    let mut out = Vec::with_capacity(counts.len() + 1);
    let mut acc = 0u32;
    for &c in counts {
        out.push(acc);
        acc += c;
    }
    out.push(acc);
    out
}

/// All rays, packed as the kernel packs them.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MarchOutput {
    /// `[n_rays]` (offset, count); count 0 for rays beyond capacity.
    pub rays: Vec<[u32; 2]>,
    /// `[written, 3]` positions normalised to the march domain.
    pub positions: Vec<f32>,
    /// `[written, 3]` ray directions.
    pub dirs: Vec<f32>,
    /// `[written]` step lengths.
    pub dt: Vec<f32>,
    /// `[written]` distances along the ray.
    pub t: Vec<f32>,
    /// Samples written (the end of the last ray that fits).
    pub written: u32,
    /// Samples all rays wanted (the total count).
    pub wanted: u32,
}

/// Marches `origins`/`dirs` (`[n, 3]`); `seed` jitters the first samples;
/// `capacity`: sample slots available.
pub fn march(
    p: &MarchParams,
    bitfield: &[u32],
    origins: &[f32],
    dirs: &[f32],
    seed: Option<u32>,
    capacity: u32,
) -> MarchOutput {
    let n = origins.len() / 3;
    let per_ray: Vec<Vec<Sample>> = (0..n)
        .map(|r| {
            let o = [origins[3 * r], origins[3 * r + 1], origins[3 * r + 2]];
            let d = [dirs[3 * r], dirs[3 * r + 1], dirs[3 * r + 2]];
            let jitter = seed.map(|s| unit_float(hash3(s, r as u32, 0)));
            march_ray(p, bitfield, o, d, jitter)
        })
        .collect();
    let counts: Vec<u32> = per_ray.iter().map(|s| s.len() as u32).collect();
    let offsets = exclusive_scan(&counts);
    let mut out = MarchOutput {
        wanted: offsets[n],
        ..MarchOutput::default()
    };
    for (r, samples) in per_ray.iter().enumerate() {
        let fits = offsets[r + 1] <= capacity;
        out.rays
            .push([offsets[r], if fits { counts[r] } else { 0 }]);
        if !fits {
            continue;
        }
        out.written = offsets[r + 1];
        for s in samples {
            out.positions.extend(s.position);
            out.dirs.extend(&dirs[3 * r..3 * r + 3]);
            out.dt.push(s.dt);
            out.t.push(s.t);
        }
    }
    out
}
