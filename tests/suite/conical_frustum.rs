//! Mip-NeRF's conical frustums as Gaussians (glsl/conical_frustum.comp)
//! against their oracle (src/oracle/conical_frustum.rs), and the oracle
//! against a Monte Carlo estimate over the frustum's volume.
//!
//! Kernel tolerance. Kernel and oracle evaluate the same f32 expressions in
//! the same order (`precise`: no contraction); they may differ only where
//! Vulkan lets the device round differently: division (2.5 ulp), of which
//! there are three per sample. Each output is a short expression (about 20
//! operations) of terms that do not cancel badly for `t >= 0`, except for
//! the mean's `o + t_mean d - box_min`, which may cancel to near 0. So the
//! bound is per element, relative to the size of the terms that make it:
//! `1e-5 (|o| + |t_mean d| + |box_min|) inv_size` for the mean and `1e-5
//! (t_var d^2 + r_var) inv_size^2` for the variance (about 80 ulp of the
//! terms: room for the divisions, far below the effect of any wrong
//! coefficient or term, which is at least 1e-4 relative here). Measured on
//! lavapipe: printed by the test.
//!
//! Monte Carlo tolerance. `N = 400,000` points drawn uniformly from the
//! frustum (f64); the empirical mean and per-axis variance of the
//! normalised point must lie within 5 standard errors of the closed form
//! (`sqrt(m2 / N)` for the mean, `sqrt((m4 - m2^2) / N)` for the variance,
//! from the sample's own central moments), plus the oracle's f32 rounding
//! (`1e-6` relative). The seed is fixed, so the test is deterministic; 5
//! standard errors would be exceeded by chance with probability about 6e-7
//! per comparison. For the wide frustums the closed form's corrections to
//! the naive `mu`, `hw^2 / 3`, `r^2 mu^2 / 4` are 10 to 50 % of the
//! moments, 10 to 100 times the tolerance.

use crate::common;

use vknerf::kernels::conical_frustum::{
    ConeRays, ConicalFrustum, FrustumParams, FrustumSamples, GaussianBuffers, MAX_SAMPLES_PER_RAY,
};
use vknerf::oracle::conical_frustum::{conical_frustum, frustum_gaussian, frustum_moments};
use vknerf::rng::Rng;
use vknerf::vk::Context;

fn test_box() -> FrustumParams {
    // An anisotropic box, so the per-axis normalisation is exercised.
    FrustumParams {
        box_min: [-1.5, -2.0, -1.0],
        inv_size: [1.0 / 3.0, 0.25, 0.5],
    }
}

/// Random rays and samples: `count` per ray from 0 to 40 (contiguous), the
/// edge cases at the first ray's samples.
struct Inputs {
    origins: Vec<f32>,
    dirs: Vec<f32>,
    radius: Vec<f32>,
    rays: Vec<[u32; 2]>,
    t: Vec<f32>,
    dt: Vec<f32>,
}

fn inputs(rng: &mut Rng, n_rays: usize) -> Inputs {
    let origins = rng.vec(3 * n_rays, -2.0, 2.0);
    let dirs = rng.unit_vectors(n_rays);
    // Pixel footprints (radius ~ 1e-3) and a few wide cones.
    let radius: Vec<f32> = (0..n_rays)
        .map(|r| match r % 4 {
            0 => 0.0,
            3 => rng.range(0.0, 0.5),
            _ => rng.range(0.0, 0.01),
        })
        .collect();
    let mut rays = Vec::with_capacity(n_rays);
    let (mut t, mut dt) = (Vec::new(), Vec::new());
    for _ in 0..n_rays {
        let count = rng.below(41);
        rays.push([t.len() as u32, count]);
        for _ in 0..count {
            t.push(rng.range(0.0, 6.0));
            dt.push(rng.range(0.0, 1.0));
        }
    }
    if !t.is_empty() {
        // A zero-width sample at the origin, and one of zero width elsewhere.
        t[0] = 0.0;
        dt[0] = 0.0;
        if t.len() > 1 {
            dt[1] = 0.0;
        }
    }
    Inputs {
        origins,
        dirs,
        radius,
        rays,
        t,
        dt,
    }
}

fn run_kernel(
    ctx: &Context,
    k: &ConicalFrustum,
    params: &FrustumParams,
    inp: &Inputs,
    n_samples: u32,
    capacity: usize,
) -> (Vec<f32>, Vec<f32>) {
    let buf = |name: &str, v: &[f32]| ctx.buffer_from(name, v).unwrap();
    let origins = buf("origins", &inp.origins);
    let dirs = buf("dirs", &inp.dirs);
    let radius = buf("radius", &inp.radius);
    let rays = ctx.buffer_from("rays", &inp.rays).unwrap();
    let t = buf("t", &inp.t);
    let dt = buf("dt", &inp.dt);
    let mean = buf("mean", &vec![f32::NAN; 3 * capacity]);
    let var = buf("var", &vec![f32::NAN; 3 * capacity]);
    let mut rec = ctx.recorder();
    k.record(
        &mut rec,
        params,
        &ConeRays {
            origins: &origins,
            dirs: &dirs,
            radius: &radius,
        },
        &FrustumSamples {
            rays: &rays,
            t: &t,
            dt: &dt,
        },
        &GaussianBuffers {
            mean: &mean,
            var: &var,
        },
        inp.rays.len() as u32,
        n_samples,
    )
    .unwrap();
    ctx.submit(rec).unwrap();
    (ctx.download(&mean).unwrap(), ctx.download(&var).unwrap())
}

#[test]
fn kernel_matches_the_oracle() {
    let ctx = common::context();
    let k = ConicalFrustum::new(&ctx).unwrap();
    let params = test_box();
    let mut rng = Rng::new(19);
    for &n_rays in &[1usize, 37, 1000, 5003] {
        let inp = inputs(&mut rng, n_rays);
        let s = inp.t.len();
        let (got_mean, got_var) = run_kernel(&ctx, &k, &params, &inp, s as u32, s);
        let (want_mean, want_var) = conical_frustum(
            &params,
            &inp.origins,
            &inp.dirs,
            &inp.radius,
            &inp.rays,
            &inp.t,
            &inp.dt,
        )
        .unwrap();
        let (mut worst_mean, mut worst_var) = (0f64, 0f64);
        for (r, &[offset, count]) in inp.rays.iter().enumerate() {
            let o = &inp.origins[3 * r..3 * r + 3];
            let d = &inp.dirs[3 * r..3 * r + 3];
            for i in offset as usize..(offset + count) as usize {
                let (t_mean, t_var, r_var) =
                    frustum_moments(inp.t[i], 0.5 * inp.dt[i], inp.radius[r]);
                for kk in 0..3 {
                    let inv = params.inv_size[kk] as f64;
                    let j = 3 * i + kk;
                    let (g, w) = (got_mean[j] as f64, want_mean[j] as f64);
                    let scale = (o[kk].abs() + (t_mean * d[kk]).abs() + params.box_min[kk].abs())
                        as f64
                        * inv;
                    let err = (g - w).abs();
                    worst_mean = worst_mean.max(err / scale);
                    assert!(
                        g.is_finite() && err <= 1e-5 * scale,
                        "n_rays {n_rays}: mean [{i}, {kk}] kernel {g} vs oracle {w} (scale {scale})"
                    );
                    let (g, w) = (got_var[j] as f64, want_var[j] as f64);
                    let scale = (t_var.abs() * d[kk] * d[kk] + r_var.abs()) as f64 * inv * inv;
                    let err = (g - w).abs();
                    if scale > 0.0 {
                        worst_var = worst_var.max(err / scale);
                    }
                    assert!(
                        g.is_finite() && err <= 1e-5 * scale,
                        "n_rays {n_rays}: var [{i}, {kk}] kernel {g} vs oracle {w} (scale {scale})"
                    );
                }
            }
        }
        eprintln!(
            "n_rays {n_rays}, {s} samples: worst error / term scale: mean {worst_mean:.2e}, \
             var {worst_var:.2e}"
        );
        if s > 0 {
            // The zero-width sample at the origin: the ray's origin, no spread.
            assert_eq!(&got_var[..3], &[0.0; 3]);
            assert_eq!(&got_mean[..3], &want_mean[..3]);
        }
    }
    drop(k);
    common::finish(ctx);
}

#[test]
fn kernel_writes_only_the_samples_rays_cover_within_s() {
    let ctx = common::context();
    let k = ConicalFrustum::new(&ctx).unwrap();
    let params = test_box();
    let mut rng = Rng::new(3);
    let mut inp = inputs(&mut rng, 3);
    // Ray 0 covers [0, 4), ray 1 nothing, ray 2 [6, 12): sample 4, 5 are in
    // no ray, and S = 10 cuts ray 2 short.
    inp.rays = vec![[0, 4], [4, 0], [6, 6]];
    inp.t = rng.vec(12, 0.5, 4.0);
    inp.dt = rng.vec(12, 0.0, 0.3);
    let (mean, var) = run_kernel(&ctx, &k, &params, &inp, 10, 12);
    for i in 0..12 {
        let written = !(4..6).contains(&i) && i < 10;
        for v in [&mean, &var] {
            assert_eq!(
                v[3 * i].is_finite(),
                written,
                "sample {i}: written {}, expected {written}",
                v[3 * i].is_finite()
            );
        }
    }
    // The oracle refuses what the kernel clamps.
    let err = conical_frustum(
        &params,
        &inp.origins,
        &inp.dirs,
        &inp.radius,
        &inp.rays,
        &inp.t[..10],
        &inp.dt[..10],
    )
    .unwrap_err();
    assert!(err.contains("run past the 10 samples"), "{err}");
    let err = conical_frustum(
        &params,
        &inp.origins[..3],
        &inp.dirs[..3],
        &inp.radius[..1],
        &[[0, MAX_SAMPLES_PER_RAY + 1]],
        &inp.t,
        &inp.dt,
    )
    .unwrap_err();
    assert!(err.contains("at most"), "{err}");
    drop(k);
    common::finish(ctx);
}

#[test]
fn bad_input_is_refused() {
    let ctx = common::context();
    let k = ConicalFrustum::new(&ctx).unwrap();
    let small = ctx.create_buffer("small", 8).unwrap();
    let big = ctx.create_buffer("big", 1 << 12).unwrap();
    let mut rec = ctx.recorder();
    let rays = ConeRays {
        origins: &big,
        dirs: &big,
        radius: &big,
    };
    let samples = FrustumSamples {
        rays: &big,
        t: &big,
        dt: &big,
    };
    // An output too small for S = 10 samples.
    let err = k
        .record(
            &mut rec,
            &test_box(),
            &rays,
            &samples,
            &GaussianBuffers {
                mean: &small,
                var: &big,
            },
            4,
            10,
        )
        .unwrap_err();
    assert!(err.to_string().contains("mean"), "{err}");
    // A box of zero size.
    let mut flat = test_box();
    flat.inv_size[1] = f32::INFINITY;
    let out = GaussianBuffers {
        mean: &big,
        var: &big,
    };
    let err = k
        .record(&mut rec, &flat, &rays, &samples, &out, 4, 10)
        .unwrap_err();
    assert!(err.to_string().contains("positive size"), "{err}");
    drop(rec);
    drop((small, big, k));
    common::finish(ctx);
}

#[test]
fn degenerate_frustums_are_finite_and_have_their_limits() {
    let params = FrustumParams {
        box_min: [0.0; 3],
        inv_size: [1.0; 3],
    };
    let d = [0.6f32, 0.0, 0.8];
    // Zero width at the origin: the guard gives q = 0, an all-zero Gaussian.
    let (m, v) = frustum_gaussian(&params, [0.1, 0.2, 0.3], d, 0.5, 0.0, 0.0);
    assert_eq!(m, [0.1, 0.2, 0.3]);
    assert_eq!(v, [0.0; 3]);
    // Zero width at t: a point on the axis with the disc's variance r^2 t^2 / 4
    // across it.
    let (t_mean, t_var, r_var) = frustum_moments(2.0, 0.0, 0.1);
    assert_eq!((t_mean, t_var), (2.0, 0.0));
    assert!((r_var - 0.01).abs() < 1e-9, "r_var {r_var}");
    // Tiny widths and radii (the squares underflow): finite, never negative.
    for (mu, hw, r) in [
        (1e-20f32, 1e-20, 1e-20),
        (0.0, 1e-30, 1.0),
        (1e-3, 0.0, 0.0),
    ] {
        let (t_mean, t_var, r_var) = frustum_moments(mu, hw, r);
        assert!(
            [t_mean, t_var, r_var]
                .iter()
                .all(|x| x.is_finite() && *x >= 0.0),
            "mu {mu} hw {hw} r {r}: {t_mean} {t_var} {r_var}"
        );
    }
}

/// Empirical mean, variance and their standard errors, per axis, of `n`
/// points drawn uniformly from the frustum `[mu - hw, mu + hw]` of the cone
/// `o + t d`, radius `r t`, normalised to `params`' box.
#[allow(clippy::too_many_arguments)]
fn monte_carlo(
    rng: &mut Rng,
    params: &FrustumParams,
    o: [f32; 3],
    d: [f32; 3],
    r: f32,
    mu: f32,
    hw: f32,
    n: usize,
) -> [[f64; 4]; 3] {
    let d: [f64; 3] = std::array::from_fn(|k| d[k] as f64);
    // An orthonormal basis across d.
    let a = if d[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let cross = |u: [f64; 3], v: [f64; 3]| {
        [
            u[1] * v[2] - u[2] * v[1],
            u[2] * v[0] - u[0] * v[2],
            u[0] * v[1] - u[1] * v[0],
        ]
    };
    let e1 = cross(d, a);
    let l = (e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2]).sqrt();
    let e1 = e1.map(|x| x / l);
    let e2 = cross(d, e1);
    let (t0, t1) = (mu as f64 - hw as f64, mu as f64 + hw as f64);
    let (c0, c1) = (t0.powi(3), t1.powi(3));
    let mut points = Vec::with_capacity(n);
    for _ in 0..n {
        // t with density proportional to t^2 on [t0, t1], by its inverse CDF.
        let t = (c0 + rng.f32() as f64 * (c1 - c0)).cbrt();
        // Uniform over the disc of radius r t.
        let rho = r as f64 * t * (rng.f32() as f64).sqrt();
        let theta = std::f64::consts::TAU * rng.f32() as f64;
        let (c, s) = (rho * theta.cos(), rho * theta.sin());
        let p: [f64; 3] = std::array::from_fn(|k| {
            let x = o[k] as f64 + t * d[k] + c * e1[k] + s * e2[k];
            (x - params.box_min[k] as f64) * params.inv_size[k] as f64
        });
        points.push(p);
    }
    std::array::from_fn(|k| {
        let mean = points.iter().map(|p| p[k]).sum::<f64>() / n as f64;
        let m2 = points.iter().map(|p| (p[k] - mean).powi(2)).sum::<f64>() / n as f64;
        let m4 = points.iter().map(|p| (p[k] - mean).powi(4)).sum::<f64>() / n as f64;
        [
            mean,
            m2,
            (m2 / n as f64).sqrt(),
            ((m4 - m2 * m2).max(0.0) / n as f64).sqrt(),
        ]
    })
}

#[test]
fn oracle_matches_monte_carlo_over_the_frustum() {
    let params = test_box();
    let n = 400_000;
    let mut rng = Rng::new(2021);
    let norm = |v: [f32; 3]| {
        let l = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        v.map(|x| x / l)
    };
    // (name, origin, unit direction, radius, mu, hw)
    let cases = [
        (
            "pixel footprint, narrow",
            [0.3, -0.2, 0.1],
            norm([0.3, -0.5, 0.8]),
            0.002,
            2.0,
            0.1,
        ),
        (
            "wide, axis-aligned",
            [0.0, 0.0, -1.0],
            [0.0, 0.0, 1.0],
            0.3,
            1.5,
            1.0,
        ),
        (
            "wide, from the apex",
            [-0.5, 0.5, 0.0],
            norm([-1.0, 2.0, 0.5]),
            1.0,
            0.5,
            0.5,
        ),
        (
            "far",
            [1.0, 1.0, 1.0],
            norm([-0.2, -0.9, 0.1]),
            0.01,
            50.0,
            5.0,
        ),
        (
            "wide cone, thin slab",
            [0.2, 0.1, -0.3],
            norm([1.0, 1.0, 1.0]),
            0.8,
            3.0,
            0.05,
        ),
    ];
    for (name, o, d, r, mu, hw) in cases {
        let (mean, var) = frustum_gaussian(&params, o, d, r, mu, 2.0 * hw);
        let mc = monte_carlo(&mut rng, &params, o, d, r, mu, hw, n);
        for k in 0..3 {
            let [m, v, se_m, se_v] = mc[k];
            let (cm, cv) = (mean[k] as f64, var[k] as f64);
            let tol_m = 5.0 * se_m + 1e-6 * (1.0 + cm.abs());
            let tol_v = 5.0 * se_v + 1e-6 * cv.abs();
            eprintln!(
                "{name} axis {k}: mean {cm:.6} vs MC {m:.6} ({:.2} se), var {cv:.4e} vs MC \
                 {v:.4e} ({:.2} se)",
                (cm - m) / se_m.max(1e-300),
                (cv - v) / se_v.max(1e-300)
            );
            assert!(
                (cm - m).abs() <= tol_m,
                "{name}: mean[{k}] closed form {cm} vs Monte Carlo {m} (tol {tol_m:e})"
            );
            assert!(
                (cv - v).abs() <= tol_v,
                "{name}: var[{k}] closed form {cv} vs Monte Carlo {v} (tol {tol_v:e})"
            );
        }
    }
}
