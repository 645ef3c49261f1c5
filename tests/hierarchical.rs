//! NeRF's hierarchical sampling (glsl/hierarchical_{stratified,importance}.comp)
//! against its oracle (src/oracle/hierarchical.rs), and the oracle against
//! the properties the method needs.
//!
//! Tolerances. Both kernels perform the oracle's f32 operations in the same
//! order with no contraction (`precise`; llvmpipe has no FMA), so counts,
//! ranges and directions are compared exactly, and within the kernel's own
//! output `dt` must be exactly the difference of consecutive `t` and each
//! position exactly `clamp(o_n + t d_n, 0, 1)` of its `t` (to 4 ulps of the
//! box's unit, for a device whose `1 / d` is not correctly rounded).
//! - Stratified `t`: only the slab division `1 / d_n` may round differently
//!   on another device, which moves `near`/`far` by an ulp or two: 8 ulps of
//!   the ray's largest `t` (lavapipe: exact).
//! - Importance `t`: the weights go through the device's `exp`, which Vulkan
//!   bounds by `3 + 2|x|` ulps, not bit for bit. Coarse `t` are inputs
//!   (exact); a fine `t` moves by (the error of its target minus its bin's
//!   CDF start) / (its bin's mass) times the bin's width. `alpha = 1 -
//!   exp(-x)` is off by at most 3 ulps of 1 (and `T <= 1`), so the CDF and
//!   the target `u C_N` each by at most `3 N_c` ulps of 1 ([`cdf_error`];
//!   lavapipe: 3.3e-6 with 128 bins, 28x below). Each ray's bound is 8 ulps
//!   of its scale plus that error times the largest `width_j / mass_j` over
//!   the bins its fine samples fall into ([`cdf_sensitivity`]), and never
//!   more than its widest bin (a target at a CDF step may pick the
//!   neighbouring bin, but then lands near their shared edge). Where the
//!   fine samples fall in bins of real weight the bound is a few ulps; where
//!   the padding (1e-5) alone sets a bin's mass it reaches a bin. A wrong
//!   kernel (a bin off by one, the padding missing, a wrong weight) moves
//!   most samples by whole bins. Sorting both lists makes ties and swapped
//!   coarse/fine pairs harmless (sorting is 1-Lipschitz in the max norm, and
//!   the bound is per ray). With opaque-or-empty densities (`sigma` 0 or
//!   1e30) the weights are exactly 0 or 1, `exp` is exact, and the tight
//!   bound must hold for every sample (lavapipe: bit for bit).
//!
//! `VKNERF_HIER_STATS=1 ... -- --nocapture` prints the measured differences.

mod common;

use vknerf::data::Aabb;
use vknerf::kernels::hierarchical::{
    CoarseSamples, HierarchicalSampler, RayBuffers, SampleOutBuffers, SamplerParams, MAX_COARSE,
    MAX_FINE,
};
use vknerf::oracle::hierarchical::{
    self as oracle, bin_edges, padded_cdf, position, weights, SampleOutput, FINE_STREAM,
};
use vknerf::oracle::occupancy::{hash3, unit_float};
use vknerf::rng::Rng;
use vknerf::vk::Context;

fn scene_box() -> Aabb {
    Aabb::new(
        glam::Vec3::new(-1.5, -1.0, -0.5),
        glam::Vec3::new(1.5, 2.0, 1.0),
    )
}

const NEAR_MIN: f32 = 0.05;

/// Rays from outside and inside the box towards random points of it, some
/// axis-aligned (zero direction components), some pointing away (missing).
fn random_rays(rng: &mut Rng, n: usize, aabb: &Aabb) -> (Vec<f32>, Vec<f32>) {
    let (c, size) = (aabb.center(), aabb.size());
    let mut origins = Vec::with_capacity(3 * n);
    let mut dirs = Vec::with_capacity(3 * n);
    for i in 0..n {
        let target = c + size
            * glam::Vec3::new(
                rng.range(-0.5, 0.5),
                rng.range(-0.5, 0.5),
                rng.range(-0.5, 0.5),
            );
        let o = if i % 5 == 0 {
            c + 0.45
                * size
                * glam::Vec3::new(
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                    rng.range(-1.0, 1.0),
                )
        } else {
            let u = rng.unit_vectors(1);
            c + 2.5 * size.length() * glam::Vec3::new(u[0], u[1], u[2])
        };
        let mut d = (target - o).normalize();
        match i % 7 {
            3 => {
                let mut a = glam::Vec3::ZERO;
                a[rng.below(3) as usize] = if rng.f32() < 0.5 { 1.0 } else { -1.0 };
                d = a;
            }
            5 => d = -d,
            _ => {}
        }
        origins.extend(o.to_array());
        dirs.extend(d.to_array());
    }
    (origins, dirs)
}

/// Densities along each ray's coarse samples: mostly a dense slab (a
/// surface) over a thin haze, some uniformly random, some empty.
fn random_sigma(rng: &mut Rng, n_rays: usize, n_coarse: usize) -> Vec<f32> {
    let mut sigma = Vec::with_capacity(n_rays * n_coarse);
    for r in 0..n_rays {
        match r % 4 {
            0 | 1 => {
                let start = rng.below(n_coarse as u32) as usize;
                let width = 1 + rng.below((n_coarse as u32 / 4).max(1)) as usize;
                let density = rng.range(1.0, 50.0);
                for i in 0..n_coarse {
                    let in_slab = (start..start + width).contains(&i);
                    sigma.push(if in_slab {
                        density
                    } else {
                        rng.range(0.0, 0.3)
                    });
                }
            }
            2 => sigma.extend(rng.vec(n_coarse, 0.0, 5.0)),
            _ => sigma.extend(std::iter::repeat_n(0.0, n_coarse)),
        }
    }
    sigma
}

struct Outputs {
    rays: vknerf::vk::Buffer,
    positions: vknerf::vk::Buffer,
    dirs: vknerf::vk::Buffer,
    t: vknerf::vk::Buffer,
    dt: vknerf::vk::Buffer,
}

impl Outputs {
    fn new(ctx: &Context, n_rays: usize, per_ray: usize) -> Outputs {
        let s = n_rays * per_ray;
        Outputs {
            rays: ctx
                .buffer_from("rays", &vec![u32::MAX; 2 * n_rays])
                .unwrap(),
            positions: ctx
                .buffer_from("positions", &vec![f32::NAN; 3 * s])
                .unwrap(),
            dirs: ctx
                .buffer_from("sample dirs", &vec![f32::NAN; 3 * s])
                .unwrap(),
            t: ctx.buffer_from("t", &vec![f32::NAN; s]).unwrap(),
            dt: ctx.buffer_from("dt", &vec![f32::NAN; s]).unwrap(),
        }
    }

    fn buffers(&self) -> SampleOutBuffers<'_> {
        SampleOutBuffers {
            rays: &self.rays,
            positions: &self.positions,
            dirs: &self.dirs,
            t: &self.t,
            dt: &self.dt,
        }
    }

    fn download(&self, ctx: &Context) -> SampleOutput {
        let rays: Vec<u32> = ctx.download(&self.rays).unwrap();
        SampleOutput {
            rays: rays.chunks(2).map(|c| [c[0], c[1]]).collect(),
            positions: ctx.download(&self.positions).unwrap(),
            dirs: ctx.download(&self.dirs).unwrap(),
            t: ctx.download(&self.t).unwrap(),
            dt: ctx.download(&self.dt).unwrap(),
        }
    }
}

fn stratified_on_device(
    ctx: &Context,
    sampler: &HierarchicalSampler,
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    n: u32,
    seed: Option<u32>,
) -> SampleOutput {
    let n_rays = origins.len() / 3;
    let o = ctx.buffer_from("origins", origins).unwrap();
    let d = ctx.buffer_from("dirs", dirs).unwrap();
    let out = Outputs::new(ctx, n_rays, n as usize);
    let rays = RayBuffers {
        origins: &o,
        dirs: &d,
    };
    let mut rec = ctx.recorder();
    sampler
        .record_stratified(&mut rec, p, &rays, &out.buffers(), n_rays as u32, n, seed)
        .unwrap();
    ctx.submit(rec).unwrap();
    out.download(ctx)
}

#[allow(clippy::too_many_arguments)]
fn importance_on_device(
    ctx: &Context,
    sampler: &HierarchicalSampler,
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    coarse: &SampleOutput,
    sigma: &[f32],
    n_coarse: u32,
    n_fine: u32,
    seed: Option<u32>,
) -> SampleOutput {
    let n_rays = origins.len() / 3;
    let o = ctx.buffer_from("origins", origins).unwrap();
    let d = ctx.buffer_from("dirs", dirs).unwrap();
    let ct = ctx.buffer_from("coarse t", &coarse.t).unwrap();
    let cdt = ctx.buffer_from("coarse dt", &coarse.dt).unwrap();
    let cs = ctx.buffer_from("sigma", sigma).unwrap();
    let out = Outputs::new(ctx, n_rays, (n_coarse + n_fine) as usize);
    let rays = RayBuffers {
        origins: &o,
        dirs: &d,
    };
    let coarse = CoarseSamples {
        t: &ct,
        dt: &cdt,
        sigma: &cs,
    };
    let mut rec = ctx.recorder();
    sampler
        .record_importance(
            &mut rec,
            p,
            &rays,
            &coarse,
            &out.buffers(),
            n_rays as u32,
            n_coarse,
            n_fine,
            seed,
        )
        .unwrap();
    ctx.submit(rec).unwrap();
    out.download(ctx)
}

fn ulps(x: f32) -> f64 {
    8.0 * f32::EPSILON as f64 * (1.0 + x.abs() as f64)
}

/// How the kernel's `t` may differ from the oracle's on one ray.
#[derive(Clone, Copy)]
enum TTolerance<'a> {
    /// 8 ulps of the ray's scale for every sample.
    Tight,
    /// 8 ulps plus [`cdf_error`] times the ray's CDF sensitivity (from
    /// [`cdf_sensitivity`], one per ray), at most its widest bin.
    Importance(u32, &'a [(f64, f64)]),
}

/// Bound on the absolute error of the device's CDF and of its targets with
/// `n_coarse` bins (see the module doc): 3 ulps of 1 per weight (`1 -
/// exp(-x)` with `exp` within `3 + 2x` ulps of `exp(-x)` is off by at most 3
/// ulps of 1, and `T <= 1`), accumulated over the bins, twice (the CDF at a
/// bin's start and the target `u C_N`).
fn cdf_error(n_coarse: u32) -> f64 {
    2.0 * 3.0 * n_coarse as f64 * f32::EPSILON as f64
}

/// Per ray, how far an absolute CDF error of 1 moves its fine samples at
/// most: the largest `width_j / m_j` over the bins `j` (mass `m_j`) its fine
/// samples fall into; and its widest bin.
#[allow(clippy::too_many_arguments)]
fn cdf_sensitivity(
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    coarse: &SampleOutput,
    sigma: &[f32],
    nc: u32,
    nf: u32,
    seed: Option<u32>,
) -> Vec<(f64, f64)> {
    (0..origins.len() / 3)
        .map(|r| {
            let (near, far, t, dt) = ray_samples(p, origins, dirs, coarse, r);
            let sig = &sigma[r * nc as usize..(r + 1) * nc as usize];
            let edges = bin_edges(t, near, far);
            let cdf = padded_cdf(&weights(sig, dt));
            let fine = oracle::fine_t(near, far, t, dt, sig, nf, seed, r as u32);
            let width = |j: usize| (edges[j + 1] - edges[j]) as f64;
            let mut sens = 0f64;
            for &tk in &fine {
                for j in 0..nc as usize {
                    if edges[j] <= tk && tk <= edges[j + 1] {
                        let m = (cdf[j + 1] - cdf[j]) as f64;
                        sens = sens.max(width(j) / m);
                    }
                }
            }
            let widest = (0..nc as usize).map(width).fold(0.0, f64::max);
            (sens, widest)
        })
        .collect()
}

/// Compares a kernel's samples with the oracle's: layout and directions
/// exactly, `t` per ray as `tol` says, and the kernel's `dt` and positions
/// against its own `t`.
fn assert_matches(
    what: &str,
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    got: &SampleOutput,
    want: &SampleOutput,
    tol: TTolerance,
) {
    let mut measured = 0f64;
    assert_eq!(got.rays, want.rays, "{what}: rays");
    assert_eq!(got.dirs, want.dirs, "{what}: dirs");
    let (mut worst, mut loose, mut total) = (0f64, 0usize, 0usize);
    for (r, &[off, count]) in want.rays.iter().enumerate() {
        let range = off as usize..(off + count) as usize;
        let (o_n, d_n) = p.normalised_ray(
            origins[3 * r..3 * r + 3].try_into().unwrap(),
            dirs[3 * r..3 * r + 3].try_into().unwrap(),
        );
        let (near, far) = p.bounds(o_n, d_n);
        let (gt, wt) = (&got.t[range.clone()], &want.t[range.clone()]);
        let scale = ulps(far.abs().max(near.abs()));
        let bound = match tol {
            TTolerance::Tight => scale,
            TTolerance::Importance(nc, sens) => scale + (cdf_error(nc) * sens[r].0).min(sens[r].1),
        };
        for (s, (&g, &w)) in gt.iter().zip(wt).enumerate() {
            let diff = (g as f64 - w as f64).abs();
            if let TTolerance::Importance(_, sens) = tol {
                measured = measured.max((diff - scale).max(0.0) / sens[r].0);
            }
            worst = worst.max(diff / scale);
            total += 1;
            if diff > scale {
                loose += 1;
            }
            assert!(
                diff <= bound,
                "{what}: ray {r} sample {s}: t {g} vs the oracle's {w} (bound {bound:e}; \
                 near {near}, far {far})"
            );
        }
        // The kernel's own dt and positions from its own t.
        let gdt = &got.dt[range.clone()];
        for s in 0..gt.len() {
            let want_dt = if s + 1 < gt.len() {
                gt[s + 1] - gt[s]
            } else {
                far - gt[s]
            };
            let ok = if s + 1 < gt.len() {
                gdt[s] == want_dt
            } else {
                (gdt[s] as f64 - want_dt as f64).abs() <= 2.0 * scale
            };
            assert!(
                ok && gdt[s] >= 0.0,
                "{what}: ray {r} sample {s}: dt {} vs {want_dt}",
                gdt[s]
            );
            let pos = position(o_n, d_n, gt[s]);
            for k in 0..3 {
                let g = got.positions[3 * (off as usize + s) + k];
                assert!(
                    (g as f64 - pos[k] as f64).abs() <= ulps(1.0 + (gt[s] * d_n[k]).abs()) / 2.0,
                    "{what}: ray {r} sample {s}: position[{k}] {g} vs {} from its t",
                    pos[k]
                );
            }
        }
    }
    if std::env::var_os("VKNERF_HIER_STATS").is_some() {
        eprintln!(
            "{what}: worst t difference {worst:.3} x 8 ulps; {loose} of {total} samples beyond \
             8 ulps; absolute CDF error {measured:.3e}"
        );
    }
}

#[test]
fn stratified_matches_the_oracle() {
    let ctx = common::context();
    let sampler = HierarchicalSampler::new(&ctx).unwrap();
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    let mut rng = Rng::new(11);
    for &n_rays in &common::ODD_SIZES {
        let (origins, dirs) = random_rays(&mut rng, n_rays, &scene_box());
        let counts: &[u32] = if n_rays > 10_000 { &[8] } else { &[1, 64, 128] };
        for &n in counts {
            for seed in [None, Some(17u32)] {
                let got = stratified_on_device(&ctx, &sampler, &p, &origins, &dirs, n, seed);
                let want = oracle::stratified(&p, &origins, &dirs, n, seed);
                let what = format!("stratified {n_rays} rays x {n}, seed {seed:?}");
                assert_matches(&what, &p, &origins, &dirs, &got, &want, TTolerance::Tight);
            }
        }
    }
    drop(sampler);
    common::finish(ctx);
}

#[test]
fn importance_matches_the_oracle() {
    let ctx = common::context();
    let sampler = HierarchicalSampler::new(&ctx).unwrap();
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    let mut rng = Rng::new(12);
    for &n_rays in &common::ODD_SIZES {
        let (origins, dirs) = random_rays(&mut rng, n_rays, &scene_box());
        let counts: &[(u32, u32)] = if n_rays > 10_000 {
            &[(8, 16)]
        } else {
            &[(64, 128), (MAX_COARSE, MAX_FINE), (1, 3)]
        };
        for &(nc, nf) in counts {
            for seed in [None, Some(23u32)] {
                let coarse = oracle::stratified(&p, &origins, &dirs, nc, seed);
                let sigma = random_sigma(&mut rng, n_rays, nc as usize);
                let got = importance_on_device(
                    &ctx, &sampler, &p, &origins, &dirs, &coarse, &sigma, nc, nf, seed,
                );
                let want = oracle::importance(
                    &p, &origins, &dirs, &coarse.t, &coarse.dt, &sigma, nc, nf, seed,
                );
                let what = format!("importance {n_rays} rays x ({nc} + {nf}), seed {seed:?}");
                let sens = cdf_sensitivity(&p, &origins, &dirs, &coarse, &sigma, nc, nf, seed);
                let tol = TTolerance::Importance(nc, &sens);
                assert_matches(&what, &p, &origins, &dirs, &got, &want, tol);

                // Opaque-or-empty densities: exact weights, tight everywhere.
                let binary: Vec<f32> = sigma
                    .iter()
                    .map(|&s| if s > 1.0 { 1e30 } else { 0.0 })
                    .collect();
                let got = importance_on_device(
                    &ctx, &sampler, &p, &origins, &dirs, &coarse, &binary, nc, nf, seed,
                );
                let want = oracle::importance(
                    &p, &origins, &dirs, &coarse.t, &coarse.dt, &binary, nc, nf, seed,
                );
                let what = format!("{what}, opaque-or-empty");
                assert_matches(&what, &p, &origins, &dirs, &got, &want, TTolerance::Tight);
            }
        }
    }
    drop(sampler);
    common::finish(ctx);
}

#[test]
fn bad_counts_and_buffers_are_refused() {
    let ctx = common::context();
    let sampler = HierarchicalSampler::new(&ctx).unwrap();
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    let n_rays = 5u32;
    let (origins, dirs) = random_rays(&mut Rng::new(1), n_rays as usize, &scene_box());
    let o = ctx.buffer_from("origins", &origins).unwrap();
    let d = ctx.buffer_from("dirs", &dirs).unwrap();
    let rays = RayBuffers {
        origins: &o,
        dirs: &d,
    };
    let out = Outputs::new(&ctx, n_rays as usize, 4);
    let coarse = CoarseSamples {
        t: &out.t,
        dt: &out.dt,
        sigma: &out.t,
    };
    let mut rec = ctx.recorder();
    let err = |e: vknerf::error::Result<()>| e.unwrap_err().to_string();
    let msg = err(sampler.record_stratified(&mut rec, &p, &rays, &out.buffers(), n_rays, 0, None));
    assert!(msg.contains("0 coarse samples"), "{msg}");
    let msg = err(sampler.record_stratified(&mut rec, &p, &rays, &out.buffers(), n_rays, 5, None));
    assert!(msg.contains("positions"), "{msg}");
    let msg = err(sampler.record_importance(
        &mut rec,
        &p,
        &rays,
        &coarse,
        &out.buffers(),
        n_rays,
        MAX_COARSE + 1,
        1,
        None,
    ));
    assert!(msg.contains("129 coarse samples"), "{msg}");
    let msg = err(sampler.record_importance(
        &mut rec,
        &p,
        &rays,
        &coarse,
        &out.buffers(),
        n_rays,
        2,
        MAX_FINE + 1,
        None,
    ));
    assert!(msg.contains("257 fine samples"), "{msg}");
    let msg = err(sampler.record_importance(
        &mut rec,
        &p,
        &rays,
        &coarse,
        &out.buffers(),
        n_rays,
        2,
        3,
        None,
    ));
    assert!(msg.contains("positions"), "{msg}");
    let bad = SamplerParams {
        near_min: -1.0,
        ..p
    };
    let msg =
        err(sampler.record_stratified(&mut rec, &bad, &rays, &out.buffers(), n_rays, 4, None));
    assert!(msg.contains("near_min"), "{msg}");
    // A valid recording still works after the refusals.
    sampler
        .record_stratified(&mut rec, &p, &rays, &out.buffers(), n_rays, 4, None)
        .unwrap();
    ctx.submit(rec).unwrap();
    drop((sampler, out, o, d));
    common::finish(ctx);
}

// ---- Oracle properties ----

/// Ray `r`'s `(near, far)` and its samples' `t` and `dt`.
fn ray_samples<'a>(
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    out: &'a SampleOutput,
    r: usize,
) -> (f32, f32, &'a [f32], &'a [f32]) {
    let (o_n, d_n) = p.normalised_ray(
        origins[3 * r..3 * r + 3].try_into().unwrap(),
        dirs[3 * r..3 * r + 3].try_into().unwrap(),
    );
    let (near, far) = p.bounds(o_n, d_n);
    let [off, count] = out.rays[r];
    let range = off as usize..(off + count) as usize;
    (near, far, &out.t[range.clone()], &out.dt[range])
}

/// Sorted, within `[near, far]`, `dt >= 0` and summing to `far - t_0`,
/// positions in the box and on the ray.
fn assert_well_formed(
    what: &str,
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    out: &SampleOutput,
    n: u32,
) {
    let aabb = scene_box();
    for r in 0..origins.len() / 3 {
        assert_eq!(out.rays[r], [r as u32 * n, n], "{what}: ray {r}");
        let (near, far, t, dt) = ray_samples(p, origins, dirs, out, r);
        assert!(
            near >= NEAR_MIN && near <= far,
            "{what}: ray {r}: [{near}, {far}]"
        );
        for s in 0..t.len() {
            assert!(
                t[s] >= near && t[s] <= far,
                "{what}: ray {r}: t {} outside",
                t[s]
            );
            assert!(dt[s] >= 0.0, "{what}: ray {r}: dt {}", dt[s]);
            if s > 0 {
                assert!(t[s] >= t[s - 1], "{what}: ray {r}: t not sorted");
            }
            let off = out.rays[r][0] as usize + s;
            let o = glam::Vec3::from_slice(&origins[3 * r..]);
            let d = glam::Vec3::from_slice(&dirs[3 * r..]);
            let want = (o + t[s] * d - aabb.min) / aabb.size();
            for k in 0..3 {
                let got = out.positions[3 * off + k];
                assert!(
                    (0.0..=1.0).contains(&got),
                    "{what}: ray {r}: position {got}"
                );
                assert!(
                    (got - want[k].clamp(0.0, 1.0)).abs() < 1e-5,
                    "{what}: ray {r}: position {got} vs {}",
                    want[k]
                );
            }
        }
        let sum: f64 = dt.iter().map(|&v| v as f64).sum();
        let want = (far - t[0]) as f64;
        assert!(
            (sum - want).abs() <= 1e-6 * (1.0 + far as f64) * n as f64,
            "{what}: ray {r}: sum dt {sum} vs far - t_0 = {want}"
        );
    }
}

#[test]
fn stratified_samples_fill_their_strata() {
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    let mut rng = Rng::new(3);
    let (origins, dirs) = random_rays(&mut rng, 300, &scene_box());
    for n in [1u32, 7, 64] {
        for seed in [None, Some(5u32)] {
            let out = oracle::stratified(&p, &origins, &dirs, n, seed);
            let what = format!("stratified x {n}, seed {seed:?}");
            assert_well_formed(&what, &p, &origins, &dirs, &out, n);
            for r in 0..300 {
                let (near, far, t, _) = ray_samples(&p, &origins, &dirs, &out, r);
                let span = (far - near) as f64;
                // The first sample lies in the first stratum: the dt miss at
                // most one stratum of [near, far].
                assert!((t[0] - near) as f64 <= span / n as f64 * (1.0 + 1e-5) + 1e-6);
                for (i, &ti) in t.iter().enumerate() {
                    let x = (ti - near) as f64 / span.max(1e-30) * n as f64 - i as f64;
                    let ok = match seed {
                        None => (x - 0.5).abs() < 1e-3,
                        Some(_) => (-1e-3..1.0 + 1e-3).contains(&x),
                    };
                    assert!(
                        span < 1e-2 || ok,
                        "{what}: ray {r} sample {i} at {x} of its stratum"
                    );
                }
            }
        }
    }
    // Jitter is seeded: the same seed gives the same samples, another seed others.
    let a = oracle::stratified(&p, &origins, &dirs, 16, Some(1));
    assert_eq!(a, oracle::stratified(&p, &origins, &dirs, 16, Some(1)));
    assert_ne!(a.t, oracle::stratified(&p, &origins, &dirs, 16, Some(2)).t);
}

#[test]
fn rays_missing_the_box_get_samples_with_zero_dt() {
    let aabb = scene_box();
    let p = SamplerParams::new(&aabb, NEAR_MIN);
    let c = aabb.center();
    let rays = [
        // Away from the box.
        (c + glam::Vec3::new(10.0, 0.0, 0.0), glam::Vec3::X),
        // Parallel to a face, outside it.
        (glam::Vec3::new(-5.0, 3.0, 0.0), glam::Vec3::X),
        // Through the box, but it ends before near_min.
        (glam::Vec3::new(1.49, 0.0, 0.0), glam::Vec3::X),
    ];
    let origins: Vec<f32> = rays.iter().flat_map(|r| r.0.to_array()).collect();
    let dirs: Vec<f32> = rays.iter().flat_map(|r| r.1.to_array()).collect();
    let coarse = oracle::stratified(&p, &origins, &dirs, 8, Some(3));
    assert_well_formed("missing, stratified", &p, &origins, &dirs, &coarse, 8);
    let sigma = vec![10.0; coarse.t.len()];
    let fine = oracle::importance(
        &p,
        &origins,
        &dirs,
        &coarse.t,
        &coarse.dt,
        &sigma,
        8,
        16,
        Some(4),
    );
    assert_well_formed("missing, importance", &p, &origins, &dirs, &fine, 24);
    for out in [&coarse, &fine] {
        assert!(out.dt.iter().all(|&v| v == 0.0), "dt {:?}", out.dt);
        assert!(out.t.iter().all(|&v| v == NEAR_MIN), "t {:?}", out.t);
    }
}

/// Ray along +x through the box's centre: `(origins, dirs)`.
fn axis_ray() -> (Vec<f32>, Vec<f32>) {
    let c = scene_box().center();
    (vec![-4.0, c.y, c.z], vec![1.0, 0.0, 0.0])
}

#[test]
fn fine_samples_concentrate_in_a_dense_slab() {
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    let (origins, dirs) = axis_ray();
    let (nc, nf) = (64u32, 128u32);
    for seed in [None, Some(9u32)] {
        let coarse = oracle::stratified(&p, &origins, &dirs, nc, seed);
        let (near, far, _, _) = ray_samples(&p, &origins, &dirs, &coarse, 0);
        let (a, b) = (near + 0.6 * (far - near), near + 0.7 * (far - near));
        let sigma: Vec<f32> = coarse
            .t
            .iter()
            .map(|&t| if (a..b).contains(&t) { 20.0 } else { 0.0 })
            .collect();
        let out = oracle::importance(
            &p, &origins, &dirs, &coarse.t, &coarse.dt, &sigma, nc, nf, seed,
        );
        assert_well_formed("slab", &p, &origins, &dirs, &out, nc + nf);
        // Bins reach half a coarse spacing beyond the samples in the slab.
        let margin = (far - near) / nc as f32;
        let inside = |t: &f32| (a - margin..=b + margin).contains(t);
        let fine_inside = out.t.iter().filter(|t| inside(t)).count()
            - coarse.t.iter().filter(|t| inside(t)).count();
        assert!(
            fine_inside as f32 >= 0.95 * nf as f32,
            "seed {seed:?}: {fine_inside} of {nf} fine samples in the slab"
        );
        // The merged list holds every coarse sample.
        for t in &coarse.t {
            assert!(out.t.contains(t), "coarse t {t} missing from the merge");
        }
    }
}

#[test]
fn empty_space_spreads_fine_samples_evenly() {
    // Zero density: all weights 0, padded to the same mass; with centred
    // coarse samples the bins are equal, so the CDF is linear in t and fine
    // sample k lands at near + (k + 0.5) / N_f (far - near).
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    let (origins, dirs) = axis_ray();
    let (nc, nf) = (16u32, 40u32);
    let coarse = oracle::stratified(&p, &origins, &dirs, nc, None);
    let (near, far, _, _) = ray_samples(&p, &origins, &dirs, &coarse, 0);
    let sigma = vec![0.0; nc as usize];
    let fine = oracle::fine_t(near, far, &coarse.t, &coarse.dt, &sigma, nf, None, 0);
    for (k, &t) in fine.iter().enumerate() {
        let want = near + (k as f32 + 0.5) / nf as f32 * (far - near);
        assert!((t - want).abs() < 1e-5, "fine sample {k}: {t} vs {want}");
    }
}

#[test]
fn fine_samples_invert_the_cdf_within_their_strata() {
    // An independent f64 CDF of the padded weights over the midpoint bins:
    // jittered fine sample k must sit at a CDF value in [k, k + 1) / N_f, and
    // at (k + 0.5) / N_f without jitter.
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    let mut rng = Rng::new(8);
    let (origins, dirs) = random_rays(&mut rng, 200, &scene_box());
    let (nc, nf) = (32u32, 48u32);
    for seed in [None, Some(77u32)] {
        let coarse = oracle::stratified(&p, &origins, &dirs, nc, seed);
        let sigma = random_sigma(&mut rng, 200, nc as usize);
        for r in 0..200 {
            let (near, far, t, dt) = ray_samples(&p, &origins, &dirs, &coarse, r);
            if far - near < 1e-3 {
                continue;
            }
            let range = r * nc as usize..(r + 1) * nc as usize;
            let w = weights(&sigma[range.clone()], dt);
            let edges = bin_edges(t, near, far);
            let mass: Vec<f64> = w.iter().map(|&v| v as f64 + 1e-5).collect();
            let total: f64 = mass.iter().sum();
            let cdf_at = |x: f32| -> f64 {
                let mut acc = 0.0;
                for j in 0..nc as usize {
                    let (e0, e1) = (edges[j] as f64, edges[j + 1] as f64);
                    if (x as f64) >= e1 {
                        acc += mass[j];
                    } else if (x as f64) > e0 {
                        acc += mass[j] * (x as f64 - e0) / (e1 - e0);
                    }
                }
                acc / total
            };
            let fine = oracle::fine_t(near, far, t, dt, &sigma[range], nf, seed, r as u32);
            // The oracle's own padded CDF agrees with the f64 one.
            let c = padded_cdf(&w);
            assert!((c[nc as usize] as f64 - total).abs() < 1e-5 * total);
            for (k, &tk) in fine.iter().enumerate() {
                let u = cdf_at(tk) * nf as f64;
                let jk = match seed {
                    Some(s) => unit_float(hash3(s, r as u32, FINE_STREAM + k as u32)) as f64,
                    None => 0.5,
                };
                // f32 targets, CDF and interpolation: errors of ~1e-6 of
                // the total mass; 1e-4 of it is a 200th of a stratum.
                assert!(
                    (u - (k as f64 + jk)).abs() < 1e-4 * nf as f64,
                    "ray {r}, fine sample {k}: at CDF {u} / {nf}, want {}",
                    k as f64 + jk
                );
            }
        }
    }
}
