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
//!
//! Mip-NeRF mode (intervals; the last section) has the same tolerances: its
//! stratified edges are the same few f32 operations (tight), its resampled
//! edges move as the importance `t` do, by the CDF error times the bins'
//! `width / mass` (the blur takes maxima and averages of weights: it adds
//! no error of its own beyond what each weight carries; its masses sum to
//! up to `1 + 0.01 N_c` rather than 1, so the CDF error scales with that);
//! a midpoint moves by the larger of its two edges' errors, a width by
//! their sum.
//!
//! `VKNERF_HIER_STATS=1 ... -- --nocapture` prints the measured differences.

use crate::common;

use vknerf::data::Aabb;
use vknerf::kernels::hierarchical::{
    CoarseSamples, HierarchicalMode, HierarchicalSampler, RayBuffers, SampleOutBuffers,
    SamplerParams, MAX_COARSE, MAX_FINE, RESAMPLE_PADDING,
};
use vknerf::oracle::hierarchical::{
    self as oracle, bin_edges, blur_weights, blurred_cdf, interval_edges, padded_cdf, position,
    weights, SampleOutput, FINE_STREAM,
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
    let per_ray = p.mode.fine_per_ray(n_coarse, n_fine);
    let out = Outputs::new(ctx, n_rays, per_ray as usize);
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

/// Ray `r` in the box's normalised coordinates and its bounds: `(o_n, d_n,
/// near, far)`.
fn ray_frame(
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    r: usize,
) -> ([f32; 3], [f32; 3], f32, f32) {
    let (o_n, d_n) = p.normalised_ray(
        origins[3 * r..3 * r + 3].try_into().unwrap(),
        dirs[3 * r..3 * r + 3].try_into().unwrap(),
    );
    let (near, far) = p.bounds(o_n, d_n);
    (o_n, d_n, near, far)
}

/// The kernel's position of sample `so` (ray `r`) must be its `t`'s on the
/// ray `(o_n, d_n)`, to 4 ulps of the box's unit.
fn assert_position_of_t(
    what: &str,
    got: &SampleOutput,
    (o_n, d_n): ([f32; 3], [f32; 3]),
    r: usize,
    so: usize,
    t: f32,
) {
    let pos = position(o_n, d_n, t);
    for k in 0..3 {
        let g = got.positions[3 * so + k];
        assert!(
            (g as f64 - pos[k] as f64).abs() <= ulps(1.0 + (t * d_n[k]).abs()) / 2.0,
            "{what}: ray {r} sample {so}: position[{k}] {g} vs {} from its t {t}",
            pos[k]
        );
    }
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
        let (o_n, d_n, near, far) = ray_frame(p, origins, dirs, r);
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
            assert_position_of_t(what, got, (o_n, d_n), r, off as usize + s, gt[s]);
        }
    }
    if std::env::var_os("VKNERF_HIER_STATS").is_some() {
        eprintln!(
            "{what}: worst t difference {worst:.3} x 8 ulps; {loose} of {total} samples beyond \
             8 ulps; absolute CDF error {measured:.3e}"
        );
    }
}

/// Runs the stratified pass on the device and in the oracle for
/// `ODD_SIZES` random rays, several counts, with and without jitter, and
/// hands each pair to `check(what, origins, dirs, got, want)`.
fn each_stratified_case(
    p: &SamplerParams,
    rng_seed: u64,
    check: impl Fn(&str, &[f32], &[f32], &SampleOutput, &SampleOutput),
) {
    let ctx = common::context();
    let sampler = HierarchicalSampler::new(&ctx).unwrap();
    let mut rng = Rng::new(rng_seed);
    for &n_rays in &common::ODD_SIZES {
        let (origins, dirs) = random_rays(&mut rng, n_rays, &scene_box());
        let counts: &[u32] = if n_rays > 10_000 { &[8] } else { &[1, 64, 128] };
        for &n in counts {
            for seed in [None, Some(17u32)] {
                let got = stratified_on_device(&ctx, &sampler, p, &origins, &dirs, n, seed);
                let want = oracle::stratified(p, &origins, &dirs, n, seed);
                let what = format!("{:?} stratified {n_rays} rays x {n}, seed {seed:?}", p.mode);
                check(&what, &origins, &dirs, &got, &want);
            }
        }
    }
    drop(sampler);
    common::finish(ctx);
}

/// One importance-pass case: its rays, coarse samples and densities.
struct Case<'a> {
    what: String,
    origins: &'a [f32],
    dirs: &'a [f32],
    coarse: &'a SampleOutput,
    sigma: &'a [f32],
    nc: u32,
    nf: u32,
    seed: Option<u32>,
}

/// Runs the importance pass on the device and in the oracle for
/// `ODD_SIZES` random rays and `counts` (`(N_c, N_f)`; the largest size
/// takes (8, 16)), with and without jitter, on random densities and on
/// their opaque-or-empty version (`sigma` 0 or 1e30: exact weights), and
/// hands each to `check(case, got, want, opaque_or_empty)`.
fn each_importance_case(
    p: &SamplerParams,
    rng_seed: u64,
    counts: &[(u32, u32)],
    check: impl Fn(&Case, &SampleOutput, &SampleOutput, bool),
) {
    let ctx = common::context();
    let sampler = HierarchicalSampler::new(&ctx).unwrap();
    let mut rng = Rng::new(rng_seed);
    for &n_rays in &common::ODD_SIZES {
        let (origins, dirs) = random_rays(&mut rng, n_rays, &scene_box());
        let counts = if n_rays > 10_000 { &[(8, 16)] } else { counts };
        for &(nc, nf) in counts {
            for seed in [None, Some(23u32)] {
                let coarse = oracle::stratified(p, &origins, &dirs, nc, seed);
                let sigma = random_sigma(&mut rng, n_rays, nc as usize);
                let binary: Vec<f32> = sigma
                    .iter()
                    .map(|&s| if s > 1.0 { 1e30 } else { 0.0 })
                    .collect();
                for (sigma, exact) in [(&sigma, false), (&binary, true)] {
                    let got = importance_on_device(
                        &ctx, &sampler, p, &origins, &dirs, &coarse, sigma, nc, nf, seed,
                    );
                    let want = oracle::importance(
                        p, &origins, &dirs, &coarse.t, &coarse.dt, sigma, nc, nf, seed,
                    );
                    let kind = if exact { ", opaque-or-empty" } else { "" };
                    let case = Case {
                        what: format!(
                            "{:?} importance {n_rays} rays x ({nc}, {nf}), seed {seed:?}{kind}",
                            p.mode
                        ),
                        origins: &origins,
                        dirs: &dirs,
                        coarse: &coarse,
                        sigma,
                        nc,
                        nf,
                        seed,
                    };
                    check(&case, &got, &want, exact);
                }
            }
        }
    }
    drop(sampler);
    common::finish(ctx);
}

#[test]
fn stratified_matches_the_oracle() {
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    each_stratified_case(&p, 11, |what, origins, dirs, got, want| {
        assert_matches(what, &p, origins, dirs, got, want, TTolerance::Tight)
    });
}

#[test]
fn importance_matches_the_oracle() {
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    let counts = [(64, 128), (MAX_COARSE, MAX_FINE), (1, 3)];
    each_importance_case(&p, 12, &counts, |c, got, want, exact| {
        let sens = cdf_sensitivity(&p, c.origins, c.dirs, c.coarse, c.sigma, c.nc, c.nf, c.seed);
        let tol = if exact {
            TTolerance::Tight
        } else {
            TTolerance::Importance(c.nc, &sens)
        };
        assert_matches(&c.what, &p, c.origins, c.dirs, got, want, tol);
    });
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
    let (_, _, near, far) = ray_frame(p, origins, dirs, r);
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
    assert_jitter_is_seeded(&p, &origins, &dirs);
}

/// The same seed gives the same stratified samples, another seed others.
fn assert_jitter_is_seeded(p: &SamplerParams, origins: &[f32], dirs: &[f32]) {
    let a = oracle::stratified(p, origins, dirs, 16, Some(1));
    assert_eq!(a, oracle::stratified(p, origins, dirs, 16, Some(1)));
    assert_ne!(a.t, oracle::stratified(p, origins, dirs, 16, Some(2)).t);
}

#[test]
fn rays_missing_the_box_get_samples_with_zero_dt() {
    let p = SamplerParams::new(&scene_box(), NEAR_MIN);
    let (origins, dirs) = missing_rays();
    let (coarse, fine) = missing_samples(&p);
    assert_well_formed("missing, stratified", &p, &origins, &dirs, &coarse, 8);
    assert_well_formed("missing, importance", &p, &origins, &dirs, &fine, 24);
}

/// Rays that miss the box, or whose box segment ends before `near_min`:
/// `(origins, dirs)`.
fn missing_rays() -> (Vec<f32>, Vec<f32>) {
    let c = scene_box().center();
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
    (origins, dirs)
}

/// Both passes over [`missing_rays`] (8 coarse, 16 fine, dense `sigma`),
/// checked to put every sample at `near_min` with `dt = 0`.
fn missing_samples(p: &SamplerParams) -> (SampleOutput, SampleOutput) {
    let (origins, dirs) = missing_rays();
    let coarse = oracle::stratified(p, &origins, &dirs, 8, Some(3));
    let sigma = vec![10.0; coarse.t.len()];
    let (ct, cdt) = (&coarse.t, &coarse.dt);
    let fine = oracle::importance(p, &origins, &dirs, ct, cdt, &sigma, 8, 16, Some(4));
    for out in [&coarse, &fine] {
        assert!(out.dt.iter().all(|&v| v == 0.0), "dt {:?}", out.dt);
        assert!(out.t.iter().all(|&v| v == NEAR_MIN), "t {:?}", out.t);
    }
    (coarse, fine)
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

// ---- Mip-NeRF mode: intervals, blurred weights, resampling ----

fn mip_params() -> SamplerParams {
    SamplerParams::new(&scene_box(), NEAR_MIN).with_mode(HierarchicalMode::MipNerf)
}

/// Per ray, how far an absolute CDF error of 1 moves its resampled edges at
/// most (the largest `width_j / m_j` over the bins its fine edges fall
/// into), its widest bin and its total mass `C_N`.
fn mip_sensitivity(
    coarse: &SampleOutput,
    sigma: &[f32],
    nc: u32,
    nf: u32,
    seed: Option<u32>,
) -> Vec<(f64, f64, f64)> {
    (0..coarse.rays.len())
        .map(|r| {
            let range = r * nc as usize..(r + 1) * nc as usize;
            let (t, dt, sig) = (
                &coarse.t[range.clone()],
                &coarse.dt[range.clone()],
                &sigma[range],
            );
            let edges = interval_edges(t, dt);
            let cdf = blurred_cdf(&weights(sig, dt));
            let fine = oracle::resampled_edges(t, dt, sig, nf, seed, r as u32);
            let width = |j: usize| (edges[j + 1] - edges[j]) as f64;
            let mut sens = 0f64;
            for &e in &fine {
                for j in 0..nc as usize {
                    if edges[j] <= e && e <= edges[j + 1] {
                        sens = sens.max(width(j) / (cdf[j + 1] - cdf[j]) as f64);
                    }
                }
            }
            let widest = (0..nc as usize).map(width).fold(0.0, f64::max);
            (sens, widest, cdf[nc as usize] as f64)
        })
        .collect()
}

/// Compares a Mip-NeRF pass's intervals with the oracle's: layout and
/// directions exactly, each edge's error `edge_bound[r]` (plus 8 ulps of the
/// ray's scale) on `t` and twice that on `dt`; the kernel's own intervals
/// must tile (each starts where the previous ends, to rounding) and its
/// positions be its midpoints'.
fn assert_intervals_match(
    what: &str,
    p: &SamplerParams,
    origins: &[f32],
    dirs: &[f32],
    got: &SampleOutput,
    want: &SampleOutput,
    edge_bound: &dyn Fn(usize) -> f64,
) {
    assert_eq!(got.rays, want.rays, "{what}: rays");
    assert_eq!(got.dirs, want.dirs, "{what}: dirs");
    let mut worst = 0f64;
    for (r, &[off, count]) in want.rays.iter().enumerate() {
        let range = off as usize..(off + count) as usize;
        let (o_n, d_n, near, far) = ray_frame(p, origins, dirs, r);
        let scale = ulps(far.abs().max(near.abs()));
        let bound = scale + edge_bound(r);
        let (gt, gdt) = (&got.t[range.clone()], &got.dt[range.clone()]);
        let (wt, wdt) = (&want.t[range.clone()], &want.dt[range.clone()]);
        for s in 0..gt.len() {
            let (dt_err, t_err) = (
                (gdt[s] as f64 - wdt[s] as f64).abs(),
                (gt[s] as f64 - wt[s] as f64).abs(),
            );
            worst = worst.max(t_err.max(dt_err) / scale);
            assert!(
                t_err <= bound && dt_err <= 2.0 * bound && gdt[s] >= 0.0,
                "{what}: ray {r} interval {s}: t {} dt {} vs the oracle's {} {} (bound {bound:e})",
                gt[s],
                gdt[s],
                wt[s],
                wdt[s]
            );
            if s > 0 {
                let end = gt[s - 1] as f64 + 0.5 * gdt[s - 1] as f64;
                let start = gt[s] as f64 - 0.5 * gdt[s] as f64;
                assert!(
                    (end - start).abs() <= 2.0 * scale,
                    "{what}: ray {r}: interval {} ends at {end}, {s} starts at {start}",
                    s - 1
                );
            }
            assert_position_of_t(what, got, (o_n, d_n), r, off as usize + s, gt[s]);
        }
    }
    if std::env::var_os("VKNERF_HIER_STATS").is_some() {
        eprintln!("{what}: worst difference {worst:.3} x 8 ulps");
    }
}

#[test]
fn mip_stratified_matches_the_oracle() {
    let p = mip_params();
    each_stratified_case(&p, 21, |what, origins, dirs, got, want| {
        assert_intervals_match(what, &p, origins, dirs, got, want, &|_| 0.0)
    });
}

#[test]
fn mip_resampling_matches_the_oracle() {
    let p = mip_params();
    let counts = [(128, 128), (MAX_COARSE, MAX_FINE), (1, 3), (17, 5)];
    each_importance_case(&p, 22, &counts, |c, got, want, exact| {
        assert_eq!(
            want.t.len(),
            got.rays.len() * c.nf as usize,
            "the fine pass replaces"
        );
        let sens = mip_sensitivity(c.coarse, c.sigma, c.nc, c.nf, c.seed);
        let bound = |r: usize| {
            let (s, widest, total) = sens[r];
            if exact {
                0.0
            } else {
                (cdf_error(c.nc) * total.max(1.0) * s).min(widest)
            }
        };
        assert_intervals_match(&c.what, &p, c.origins, c.dirs, got, want, &bound);
    });
}

#[test]
fn blur_is_mip_nerfs_two_tap_max_then_average() {
    // Worked by hand from Mip-NeRF's resample_along_rays: w = [0, 1, 0, 0,
    // 0.5] -> w_pad = [0, 0, 1, 0, 0, 0.5, 0.5] -> w_max = [0, 1, 1, 0, 0.5,
    // 0.5] -> w_blur = [0.5, 1, 0.5, 0.25, 0.5].
    assert_eq!(
        blur_weights(&[0.0, 1.0, 0.0, 0.0, 0.5]),
        vec![0.5, 1.0, 0.5, 0.25, 0.5]
    );
    // A lone spike keeps its height and spreads half of it to each
    // neighbour; nothing reaches further.
    assert_eq!(
        blur_weights(&[0.0, 0.0, 0.8, 0.0, 0.0]),
        vec![0.0, 0.4, 0.8, 0.4, 0.0]
    );
    // The ends repeat their weight: a spike at the end stays whole there.
    assert_eq!(blur_weights(&[0.6, 0.0, 0.0]), vec![0.6, 0.3, 0.0]);
    assert_eq!(blur_weights(&[0.25]), vec![0.25]);
    // Against a literal transcription on random weights.
    let mut rng = Rng::new(4);
    for n in [1usize, 2, 3, 17, 128] {
        let w = rng.vec(n, 0.0, 1.0);
        let mut pad = vec![w[0]];
        pad.extend(&w);
        pad.push(w[n - 1]);
        let wmax: Vec<f32> = pad.windows(2).map(|p| p[0].max(p[1])).collect();
        let want: Vec<f32> = wmax.windows(2).map(|m| 0.5 * (m[0] + m[1])).collect();
        assert_eq!(blur_weights(&w), want, "{n} weights");
        // The blurred CDF adds the 0.01 padding to every bin.
        let cdf = blurred_cdf(&w);
        assert_eq!(cdf.len(), n + 1);
        for i in 0..n {
            let mass = cdf[i + 1] - cdf[i];
            assert!(
                (mass - (want[i] + RESAMPLE_PADDING)).abs() <= 4.0 * f32::EPSILON * cdf[i + 1],
                "bin {i}: mass {mass}"
            );
        }
    }
}

/// Ray `r`'s intervals as edges (from `t -+ dt / 2`), from an output.
fn ray_edges(out: &SampleOutput, r: usize) -> Vec<f32> {
    let [off, count] = out.rays[r];
    let range = off as usize..(off + count) as usize;
    interval_edges(&out.t[range.clone()], &out.dt[range])
}

#[test]
fn mip_coarse_intervals_tile_the_ray() {
    let p = mip_params();
    let mut rng = Rng::new(31);
    let (origins, dirs) = random_rays(&mut rng, 300, &scene_box());
    for n in [1u32, 7, 128] {
        for seed in [None, Some(5u32)] {
            let out = oracle::stratified(&p, &origins, &dirs, n, seed);
            let what = format!("mip stratified x {n}, seed {seed:?}");
            for r in 0..300 {
                assert_eq!(out.rays[r], [r as u32 * n, n], "{what}");
                let (near, far, t, dt) = ray_samples(&p, &origins, &dirs, &out, r);
                let span = (far - near) as f64;
                let edges = ray_edges(&out, r);
                let tol = 1e-5 * (1.0 + far.abs() as f64);
                for (i, &e) in edges.iter().enumerate() {
                    assert!(
                        e >= near - 1e-6 && e <= far + 1e-6,
                        "{what}: ray {r}: edge {e}"
                    );
                    // Edge i: at i / n of [near, far] (linspace), or within
                    // its cell between the linspace midpoints with jitter.
                    // In units of 1 / n of the span: the edge's rounding
                    // when rebuilt from a midpoint and a width (a few ulps
                    // of far) and 1e-4.
                    let x = (e - near) as f64 / span.max(1e-30) * n as f64;
                    let slack = 1e-4 + 8.0 * tol / 1e-5 * f32::EPSILON as f64 / span * n as f64;
                    let ok = match seed {
                        None => (x - i as f64).abs() < slack,
                        Some(_) => {
                            x >= (i as f64 - 0.5).max(0.0) - slack
                                && x <= (i as f64 + 0.5).min(n as f64) + slack
                        }
                    };
                    assert!(span < 1e-2 || ok, "{what}: ray {r} edge {i} at {x} / {n}");
                }
                if seed.is_none() {
                    assert!(((edges[0] - near) as f64).abs() <= tol, "{what}: ray {r}");
                    assert!(
                        ((edges[n as usize] - far) as f64).abs() <= tol,
                        "{what}: ray {r}"
                    );
                }
                for s in 0..t.len() {
                    assert!(dt[s] >= 0.0, "{what}: ray {r}: dt {}", dt[s]);
                    assert!(
                        t[s] >= edges[s] && t[s] <= edges[s + 1],
                        "{what}: ray {r}: midpoint {} outside [{}, {}]",
                        t[s],
                        edges[s],
                        edges[s + 1]
                    );
                }
                let sum: f64 = dt.iter().map(|&v| v as f64).sum();
                let want = (edges[n as usize] - edges[0]) as f64;
                assert!(
                    (sum - want).abs() <= tol * n as f64,
                    "{what}: ray {r}: sum dt {sum}"
                );
            }
        }
    }
    assert_jitter_is_seeded(&p, &origins, &dirs);
}

#[test]
fn mip_resampling_inverts_the_blurred_cdf() {
    // An independent f64 transcription of Mip-NeRF's resample_along_rays:
    // blur the weights, pad by 0.01, normalise; fine edge k must sit at CDF
    // value k / N_f without jitter (linspace) and (k + j_k) / (N_f + 1)
    // with it; the fine intervals are the ones between the edges.
    let p = mip_params();
    let mut rng = Rng::new(32);
    let (origins, dirs) = random_rays(&mut rng, 200, &scene_box());
    let (nc, nf) = (32u32, 48u32);
    for seed in [None, Some(77u32)] {
        let coarse = oracle::stratified(&p, &origins, &dirs, nc, seed);
        let sigma = random_sigma(&mut rng, 200, nc as usize);
        let fine = oracle::importance(
            &p, &origins, &dirs, &coarse.t, &coarse.dt, &sigma, nc, nf, seed,
        );
        for r in 0..200 {
            let (near, far, t, dt) = ray_samples(&p, &origins, &dirs, &coarse, r);
            if far - near < 1e-3 {
                continue;
            }
            let edges: Vec<f64> = ray_edges(&coarse, r).iter().map(|&e| e as f64).collect();
            let range = r * nc as usize..(r + 1) * nc as usize;
            // Weights in f64 from the compositing recurrence.
            let mut tr = 1f64;
            let w: Vec<f64> = sigma[range.clone()]
                .iter()
                .zip(dt)
                .map(|(&s, &d)| {
                    let a = 1.0 - (-(s as f64) * d as f64).exp();
                    let w = tr * a;
                    tr *= 1.0 - a;
                    w
                })
                .collect();
            let n = w.len();
            let mut pad = vec![w[0]];
            pad.extend(&w);
            pad.push(w[n - 1]);
            let wmax: Vec<f64> = pad.windows(2).map(|p| p[0].max(p[1])).collect();
            let mass: Vec<f64> = wmax
                .windows(2)
                .map(|m| 0.5 * (m[0] + m[1]) + 0.01)
                .collect();
            let total: f64 = mass.iter().sum();
            let cdf_at = |x: f64| -> f64 {
                let mut acc = 0.0;
                for j in 0..n {
                    let (e0, e1) = (edges[j], edges[j + 1]);
                    if x >= e1 {
                        acc += mass[j];
                    } else if x > e0 && e1 > e0 {
                        acc += mass[j] * (x - e0) / (e1 - e0);
                    }
                }
                acc / total
            };
            let fe = oracle::resampled_edges(t, dt, &sigma[range], nf, seed, r as u32);
            assert_eq!(fe.len(), nf as usize + 1);
            let (_, _, ft, fdt) = ray_samples(&p, &origins, &dirs, &fine, r);
            // The fine samples are the intervals between the fine edges.
            assert_eq!(
                (ft.to_vec(), fdt.to_vec()),
                oracle::intervals(&fe),
                "ray {r}"
            );
            for (k, &e) in fe.iter().enumerate() {
                let want = match seed {
                    Some(s) => {
                        let jk = unit_float(hash3(s, r as u32, FINE_STREAM + k as u32)) as f64;
                        (k as f64 + jk) / (nf + 1) as f64
                    }
                    None => k as f64 / nf as f64,
                };
                // f32 targets, CDF, interpolation and the edges rebuilt
                // from midpoints: errors of ~1e-6 of the mass; 1e-4 is a
                // 100th of a stratum.
                // and the CDF's slope times 4 ulps of the f32 edge (a
                // heavy bin narrower than 1e-3 rises steeply).
                let slope = (0..n)
                    .filter(|&j| edges[j] <= e as f64 && e as f64 <= edges[j + 1])
                    .map(|j| mass[j] / total / (edges[j + 1] - edges[j]).max(1e-30))
                    .fold(0.0, f64::max);
                let tol = 1e-4 + slope * 4.0 * f32::EPSILON as f64 * (e.abs() as f64);
                assert!(
                    (cdf_at(e as f64) - want).abs() < tol,
                    "ray {r}, fine edge {k}: at CDF {}, want {want} (tolerance {tol})",
                    cdf_at(e as f64)
                );
                if k > 0 {
                    assert!(e >= fe[k - 1], "ray {r}: fine edges not sorted");
                }
            }
            for s in 0..nf as usize {
                assert!(fdt[s] >= 0.0 && ft[s] >= near - 1e-6 && ft[s] <= far + 1e-6);
            }
            if seed.is_none() {
                // linspace: the fine intervals span the coarse ones.
                let tol = 1e-5 * (1.0 + far.abs());
                assert!((fe[0] - edges[0] as f32).abs() <= tol, "ray {r}: {}", fe[0]);
                assert!(
                    (fe[nf as usize] - edges[n] as f32).abs() <= tol,
                    "ray {r}: {} vs {}",
                    fe[nf as usize],
                    edges[n]
                );
            }
        }
    }
}

#[test]
fn mip_fine_intervals_cover_a_surface_and_its_neighbours() {
    // One opaque coarse interval: the blur gives its neighbours half its
    // weight, so the fine pass puts intervals on both sides of it as well;
    // the padding keeps some everywhere else.
    let p = mip_params();
    let (origins, dirs) = axis_ray();
    let (nc, nf) = (64u32, 128u32);
    for seed in [None, Some(9u32)] {
        let coarse = oracle::stratified(&p, &origins, &dirs, nc, seed);
        let hit = 40usize;
        let mut sigma = vec![0.0f32; nc as usize];
        sigma[hit] = 1e4;
        let fine = oracle::importance(
            &p, &origins, &dirs, &coarse.t, &coarse.dt, &sigma, nc, nf, seed,
        );
        let edges = ray_edges(&coarse, 0);
        let in_bin = |j: usize| {
            fine.t
                .iter()
                .filter(|&&t| t >= edges[j] && t < edges[j + 1])
                .count()
        };
        // Masses: 1.01 at the surface, 0.51 beside it, 0.01 elsewhere
        // (total 2.03 + 0.61 = 2.64): 128 * 1.01 / 2.64 ~ 49 fine intervals
        // in the surface's bin, ~25 in each neighbour, ~0.5 per other bin.
        let (at, before, after) = (in_bin(hit), in_bin(hit - 1), in_bin(hit + 1));
        assert!(
            at >= 40,
            "seed {seed:?}: {at} fine intervals on the surface"
        );
        assert!(
            before >= 18 && after >= 18,
            "seed {seed:?}: {before} / {after} beside the surface"
        );
        assert!(
            at + before + after <= 110,
            "seed {seed:?}: the padding lost"
        );
        let far_bins: usize = (0..hit - 2).map(in_bin).sum();
        assert!(far_bins >= 10, "seed {seed:?}: {far_bins} in empty space");
    }
}

#[test]
fn mip_rays_missing_the_box_get_empty_intervals() {
    let (_, fine) = missing_samples(&mip_params());
    assert_eq!(
        fine.rays,
        vec![[0, 16], [16, 16], [32, 16]],
        "the fine pass replaces"
    );
}
