//! Nerfies' SE(3) warp (glsl/se3_warp*.comp) against its oracle
//! (src/oracle/se3_warp.rs), the oracle against an independent exponential
//! map and against central differences, and the translation field.
//!
//! Tolerances, per point. The kernel computes in f32 and the oracle in f64.
//! Below the Taylor threshold (theta < 0.5) the kernel uses no
//! transcendental function: its error is f32 rounding over a few dozen
//! operations on values of order 1, bounded here by 2e-5 (forward) and 1e-4
//! relative to the gradient's scale (backward). Above it the kernel calls
//! `sin`, whose error Vulkan bounds by 2^-11 absolute on [-pi, pi]; the
//! bound is propagated to first order through each coefficient (A = sin /
//! theta: 2^-11 / theta; B = 2 sin^2(theta / 2) / theta^2: 2 * 2^-11 /
//! theta; C = (1 - A) / theta^2, the derivatives likewise) and each term
//! that multiplies it (`warp_bound`, `gradient_bound`). Measured on
//! lavapipe: a few f32 ulps everywhere. A wrong sign, coefficient or column
//! is off by O(theta |u|), far above both.

use crate::common;

use vknerf::compare::compare;
use vknerf::kernels::se3_warp::{Se3Warp, WarpMode};
use vknerf::oracle::gradcheck::{assert_gradients, central_difference, weighted_sum};
use vknerf::oracle::se3_warp::{
    cross, dot, se3_apply, se3_apply_backward, se3_coefficients, se3_exp, se3_warp_backward,
    se3_warp_forward, KERNEL_TAYLOR_S, ORACLE_TAYLOR_S, V3,
};
use vknerf::rng::Rng;
use vknerf::vk::Context;

fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

/// Angles the tests visit: the series' domain near zero, both sides of the
/// kernel's threshold (0.5) and the oracle's (0.1), up to nearly pi.
const THETAS: [f32; 10] = [
    0.0, 1e-7, 1e-3, 0.0999, 0.1001, 0.3, 0.4999, 0.5001, 1.0, 3.0,
];

/// `n` params rows of `stride` columns: r = axis * theta (theta from
/// `THETAS` in turn, every third row uniform in [0, 3]), v in [-0.5, 0.5],
/// further columns random (the warp must ignore them).
fn random_params(rng: &mut Rng, n: usize, stride: usize) -> Vec<f32> {
    let axes = rng.unit_vectors(n);
    let mut p = rng.vec(n * stride, -0.5, 0.5);
    for i in 0..n {
        let theta = if i % 3 == 2 {
            rng.range(0.0, 3.0)
        } else {
            THETAS[i % THETAS.len()]
        };
        for k in 0..3 {
            p[i * stride + k] = axes[3 * i + k] * theta;
        }
    }
    p
}

/// First-order bounds on the kernel's error in A, B, C, dA, dB, dC at a row
/// with angle theta (f32's `s` decides the branch).
fn coefficient_bounds(r: V3) -> [f64; 6] {
    let s32 = (r[0] as f32).powi(2) + (r[1] as f32).powi(2) + (r[2] as f32).powi(2);
    if s32 < KERNEL_TAYLOR_S {
        return [0.0; 6];
    }
    let e = 2f64.powi(-11);
    let t = norm(r);
    let s = t * t;
    let (da, db) = (e / t, 2.0 * e / t);
    let dc = da / s;
    [
        da,
        db,
        dc,
        (dc + db) / 2.0,
        (da + 2.0 * db) / (2.0 * s),
        (db + 3.0 * dc) / (2.0 * s),
    ]
}

fn row(buf: &[f32], i: usize, stride: usize, col: usize) -> V3 {
    let o = i * stride + col;
    [buf[o] as f64, buf[o + 1] as f64, buf[o + 2] as f64]
}

/// The forward's allowed error at one point.
fn warp_bound(r: V3, v: V3, u: V3) -> f64 {
    let [ea, eb, ec, ..] = coefficient_bounds(r);
    let ru = cross(r, u);
    let rv = cross(r, v);
    2e-5 + ea * norm(ru) + eb * (norm(cross(r, ru)) + norm(rv)) + ec * norm(cross(r, rv))
}

/// The backward's allowed error at one point (both d_r and d_v), on top of
/// f32 rounding.
fn gradient_bound(r: V3, v: V3, u: V3, g: V3) -> f64 {
    let [ea, eb, ec, eda, edb, edc] = coefficient_bounds(r);
    let (nr, nu, nv, ng) = (norm(r), norm(u), norm(v), norm(g));
    let s = nr * nr;
    let ru = cross(r, u);
    let rv = cross(r, v);
    let g_rru = dot(g, r).abs() * dot(r, u).abs() + s * dot(g, u).abs();
    let g_rrv = dot(g, r).abs() * dot(r, v).abs() + s * dot(g, v).abs();
    let d_r = 2.0 * nr * (eda * dot(g, ru).abs() + edb * (g_rru + dot(g, rv).abs()) + edc * g_rrv)
        + ea * nu * ng
        + eb * (3.0 * ng * nr * nu + nv * ng)
        + ec * 3.0 * ng * nr * nv;
    let d_v = eb * nr * ng + ec * s * ng;
    d_r + d_v
}

struct Run {
    warped: Vec<f32>,
    d_params: Vec<f32>,
}

#[allow(clippy::too_many_arguments)]
fn run(
    ctx: &Context,
    warp: &Se3Warp,
    positions: &[f32],
    params: &[f32],
    stride: usize,
    d_warped: &[f32],
    n: usize,
) -> Run {
    let x = ctx.buffer_from("positions", positions).unwrap();
    let p = ctx.buffer_from("params", params).unwrap();
    let g = ctx.buffer_from("d_warped", d_warped).unwrap();
    let y = ctx.buffer_from("warped", &vec![f32::NAN; 3 * n]).unwrap();
    let dp = ctx
        .buffer_from("d_params", &vec![f32::NAN; n * stride])
        .unwrap();
    let mut rec = ctx.recorder();
    warp.record_forward(&mut rec, &x, &p, stride as u32, &y, n as u32)
        .unwrap();
    warp.record_backward(&mut rec, &x, &p, stride as u32, &g, &dp, n as u32)
        .unwrap();
    ctx.submit(rec).unwrap();
    Run {
        warped: ctx.download(&y).unwrap(),
        d_params: ctx.download(&dp).unwrap(),
    }
}

#[test]
fn se3_kernel_matches_the_oracle() {
    let ctx = common::context();
    let warp = Se3Warp::new(&ctx, WarpMode::Se3).unwrap();
    assert_eq!(warp.mode(), WarpMode::Se3);
    let mut rng = Rng::new(20);
    for &stride in &[6usize, 9] {
        for &n in &common::ODD_SIZES {
            let positions = rng.vec(3 * n, 0.0, 1.0);
            let params = random_params(&mut rng, n, stride);
            let d_warped = rng.vec(3 * n, -1.0, 1.0);
            let got = run(&ctx, &warp, &positions, &params, stride, &d_warped, n);
            let want = se3_warp_forward(WarpMode::Se3, &positions, &params, stride);
            let want_d = se3_warp_backward(WarpMode::Se3, &positions, &params, stride, &d_warped);
            eprintln!(
                "se3 stride {stride} n {n}: forward {}; backward {}",
                compare(&got.warped, &want),
                compare(&got.d_params, &want_d)
            );
            for i in 0..n {
                let u = row(&positions, i, 3, 0).map(|c| c - 0.5);
                let r = row(&params, i, stride, 0);
                let v = row(&params, i, stride, 3);
                let g = row(&d_warped, i, 3, 0);
                let fb = warp_bound(r, v, u);
                for k in 0..3 {
                    let (a, b) = (got.warped[3 * i + k] as f64, want[3 * i + k] as f64);
                    assert!(
                        (a - b).abs() <= fb,
                        "forward n {n} point {i} axis {k} (theta {}): kernel {a} vs oracle {b}, \
                         bound {fb:e}",
                        norm(r)
                    );
                }
                let scale = want_d[i * stride..i * stride + 6]
                    .iter()
                    .fold(0f64, |m, &x| m.max((x as f64).abs()));
                let gb = 1e-4 * scale.max(1.0) + gradient_bound(r, v, u, g);
                for k in 0..stride {
                    let (a, b) = (
                        got.d_params[i * stride + k] as f64,
                        want_d[i * stride + k] as f64,
                    );
                    if k >= 6 {
                        assert_eq!(a, 0.0, "d_params column {k} past the screw must be zero");
                    }
                    assert!(
                        (a - b).abs() <= gb,
                        "backward n {n} point {i} column {k} (theta {}): kernel {a} vs oracle \
                         {b}, bound {gb:e}",
                        norm(r)
                    );
                }
            }
        }
    }
    drop(warp);
    common::finish(ctx);
}

#[test]
fn translation_kernel_is_exact() {
    let ctx = common::context();
    let warp = Se3Warp::new(&ctx, WarpMode::Translation).unwrap();
    let mut rng = Rng::new(21);
    for &stride in &[3usize, 6, 8] {
        let n = 1000;
        let positions = rng.vec(3 * n, 0.0, 1.0);
        let params = rng.vec(n * stride, -0.3, 0.3);
        let d_warped = rng.vec(3 * n, -1.0, 1.0);
        let got = run(&ctx, &warp, &positions, &params, stride, &d_warped, n);
        let want = se3_warp_forward(WarpMode::Translation, &positions, &params, stride);
        // x + t rounds once, in f32 on the device and from f64 here: equal.
        assert_eq!(got.warped, want, "translation forward, stride {stride}");
        for i in 0..n {
            assert_eq!(got.warped[3 * i], positions[3 * i] + params[i * stride]);
            for k in 0..stride {
                let want_k = if k < 3 { d_warped[3 * i + k] } else { 0.0 };
                assert_eq!(got.d_params[i * stride + k], want_k, "d_params [{i}, {k}]");
            }
        }
        let want_d = se3_warp_backward(
            WarpMode::Translation,
            &positions,
            &params,
            stride,
            &d_warped,
        );
        assert_eq!(got.d_params, want_d);
    }
    drop(warp);
    common::finish(ctx);
}

#[test]
fn bad_arguments_are_refused() {
    let ctx = common::context();
    let warp = Se3Warp::new(&ctx, WarpMode::Se3).unwrap();
    let x = ctx.create_buffer("positions", 12 * 10).unwrap();
    let p = ctx.create_buffer("params", 24 * 10).unwrap();
    let y = ctx.create_buffer("warped", 12 * 10).unwrap();
    let mut rec = ctx.recorder();
    let e = warp
        .record_forward(&mut rec, &x, &p, 5, &y, 10)
        .unwrap_err()
        .to_string();
    assert!(e.contains("needs at least 6"), "{e}");
    let e = warp
        .record_forward(&mut rec, &x, &p, 6, &y, 11)
        .unwrap_err()
        .to_string();
    assert!(e.contains("positions buffer 'positions'"), "{e}");
    let e = warp
        .record_backward(&mut rec, &x, &p, 7, &y, &p, 10)
        .unwrap_err()
        .to_string();
    assert!(e.contains("params buffer 'params'"), "{e}");
    // Zero points record nothing and need no buffers of any size.
    warp.record_forward(&mut rec, &x, &p, 6, &y, 0).unwrap();
    drop(rec);
    drop((x, p, y, warp));
    common::finish(ctx);
}

/// `exp` of a 4x4 matrix by scaling and squaring a Taylor series (f64).
fn expm4(a: [[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mul = |x: &[[f64; 4]; 4], y: &[[f64; 4]; 4]| {
        let mut z = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                z[i][j] = (0..4).map(|k| x[i][k] * y[k][j]).sum();
            }
        }
        z
    };
    let norm = a.iter().flatten().fold(0f64, |m, v| m.max(v.abs()));
    let squarings = (norm.max(1e-300).log2().ceil().max(0.0) as i32) + 4;
    let scale = 2f64.powi(-squarings);
    let a: Vec<[f64; 4]> = a.iter().map(|r| r.map(|v| v * scale)).collect();
    let a = [a[0], a[1], a[2], a[3]];
    let mut sum = [[0.0; 4]; 4];
    let mut term = [[0.0; 4]; 4];
    for i in 0..4 {
        sum[i][i] = 1.0;
        term[i][i] = 1.0;
    }
    for k in 1..30 {
        term = mul(&term, &a).map(|r| r.map(|v| v / k as f64));
        for i in 0..4 {
            for j in 0..4 {
                sum[i][j] += term[i][j];
            }
        }
    }
    for _ in 0..squarings {
        sum = mul(&sum, &sum);
    }
    sum
}

#[test]
fn exp_map_is_the_matrix_exponential_of_the_twist() {
    let mut rng = Rng::new(22);
    let axes = rng.unit_vectors(64);
    for i in 0..64 {
        let theta = [1e-7, 1e-3, 0.05, 0.3, 0.5, 1.0, 2.0, 3.1][i % 8];
        let r: V3 = [0, 1, 2].map(|k| axes[3 * i + k] as f64 * theta);
        let v: V3 = [0, 1, 2].map(|_| rng.range(-0.5, 0.5) as f64);
        // The twist [[ [r]x, v ], [0, 0]]: exp gives [[R, p], [0, 1]].
        let twist = [
            [0.0, -r[2], r[1], v[0]],
            [r[2], 0.0, -r[0], v[1]],
            [-r[1], r[0], 0.0, v[2]],
            [0.0; 4],
        ];
        let e = expm4(twist);
        let (rot, p) = se3_exp(r, v);
        for a in 0..3 {
            for b in 0..3 {
                assert!(
                    (rot[a][b] - e[a][b]).abs() < 1e-12,
                    "theta {theta}: R[{a}][{b}] {} vs expm {}",
                    rot[a][b],
                    e[a][b]
                );
            }
            assert!(
                (p[a] - e[a][3]).abs() < 1e-12,
                "theta {theta}: p[{a}] {} vs expm {}",
                p[a],
                e[a][3]
            );
        }
        // Rodrigues on the point, with the unit axis k:
        // R u = u cos + (k x u) sin + k (k.u)(1 - cos).
        let u: V3 = [0, 1, 2].map(|_| rng.range(-0.5, 0.5) as f64);
        let t = norm(r);
        let k = r.map(|c| c / t);
        let ku = cross(k, u);
        let kdu = dot(k, u);
        let want: Vec<f64> = (0..3)
            .map(|a| u[a] * t.cos() + ku[a] * t.sin() + k[a] * kdu * (1.0 - t.cos()) + p[a])
            .collect();
        let got = se3_apply(r, v, u);
        for a in 0..3 {
            assert!(
                (got[a] - want[a]).abs() < 1e-12,
                "theta {theta}: warp[{a}] {} vs Rodrigues {}",
                got[a],
                want[a]
            );
        }
    }
}

#[test]
fn rotation_is_orthonormal_with_determinant_one() {
    let mut rng = Rng::new(23);
    let axes = rng.unit_vectors(50);
    for i in 0..50 {
        let theta = if i < 10 {
            [
                0.0,
                1e-9,
                1e-7,
                1e-3,
                0.0999,
                0.1001,
                0.5,
                1.0,
                3.0,
                std::f64::consts::PI,
            ][i]
        } else {
            rng.range(0.0, 6.0) as f64
        };
        let r: V3 = [0, 1, 2].map(|k| axes[3 * i + k] as f64 * theta);
        let (rot, _) = se3_exp(r, [0.0; 3]);
        for a in 0..3 {
            for b in 0..3 {
                let rrt: f64 = (0..3).map(|k| rot[a][k] * rot[b][k]).sum();
                let id = if a == b { 1.0 } else { 0.0 };
                assert!(
                    (rrt - id).abs() < 1e-13,
                    "theta {theta}: (R R^T)[{a}][{b}] = {rrt}"
                );
            }
        }
        let det = rot[0][0] * (rot[1][1] * rot[2][2] - rot[1][2] * rot[2][1])
            - rot[0][1] * (rot[1][0] * rot[2][2] - rot[1][2] * rot[2][0])
            + rot[0][2] * (rot[1][0] * rot[2][1] - rot[1][1] * rot[2][0]);
        assert!((det - 1.0).abs() < 1e-13, "theta {theta}: det R = {det}");
    }
}

#[test]
fn coefficients_are_continuous_at_the_thresholds() {
    // Series and closed forms agree where the branches meet: the oracle's
    // (f64) at ORACLE_TAYLOR_S, and at the kernel's threshold (in f64 here,
    // where both forms are accurate).
    for s in [ORACLE_TAYLOR_S, KERNEL_TAYLOR_S as f64] {
        let below = se3_coefficients(s * (1.0 - 1e-12));
        let above = se3_coefficients(s * (1.0 + 1e-12));
        let pairs = [
            (below.a, above.a),
            (below.b, above.b),
            (below.c, above.c),
            (below.da, above.da),
            (below.db, above.db),
            (below.dc, above.dc),
        ];
        for (k, (x, y)) in pairs.iter().enumerate() {
            assert!((x - y).abs() < 1e-11, "s {s}: coefficient {k}: {x} vs {y}");
        }
    }
    // The limits at zero.
    let z = se3_coefficients(0.0);
    assert_eq!([z.a, z.b, z.c], [1.0, 0.5, 1.0 / 6.0]);
    // The closed forms at theta = 1.
    let one = se3_coefficients(1.0);
    assert!((one.a - 1f64.sin()).abs() < 1e-15);
    assert!((one.b - (1.0 - 1f64.cos())).abs() < 1e-15);
    assert!((one.c - (1.0 - 1f64.sin())).abs() < 1e-15);
}

#[test]
fn oracle_backward_matches_finite_differences() {
    let mut rng = Rng::new(24);
    let axes = rng.unit_vectors(40);
    for i in 0..40 {
        let theta = [0.0, 1e-7, 1e-3, 0.0999, 0.1001, 0.5, 1.0, 3.0][i % 8];
        let r: V3 = [0, 1, 2].map(|k| axes[3 * i + k] as f64 * theta);
        let v: V3 = [0, 1, 2].map(|_| rng.range(-0.5, 0.5) as f64);
        let u: V3 = [0, 1, 2].map(|_| rng.range(-0.5, 0.5) as f64);
        let g: V3 = [0, 1, 2].map(|_| rng.range(-1.0, 1.0) as f64);
        let (d_r, d_v) = se3_apply_backward(r, v, u, g);
        let loss = |r: V3, v: V3| dot(g, se3_apply(r, v, u));
        let h = 1e-5;
        for k in 0..6 {
            let mut up = [r, v];
            let mut down = [r, v];
            up[k / 3][k % 3] += h;
            down[k / 3][k % 3] -= h;
            let fd = (loss(up[0], up[1]) - loss(down[0], down[1])) / (2.0 * h);
            let an = if k < 3 { d_r[k] } else { d_v[k - 3] };
            assert!(
                (fd - an).abs() < 1e-8,
                "theta {theta}, column {k}: analytic {an} vs finite difference {fd}"
            );
        }
    }
    // Through the f32 interface, both modes, with the repository's helper.
    for (mode, stride) in [(WarpMode::Se3, 7usize), (WarpMode::Translation, 4)] {
        let n = 9;
        let positions = rng.vec(3 * n, 0.0, 1.0);
        let params = random_params(&mut rng, n, stride);
        let w = rng.vec(3 * n, -1.0, 1.0);
        let analytic = se3_warp_backward(mode, &positions, &params, stride, &w);
        let idx: Vec<usize> = (0..n * stride).collect();
        let numeric = central_difference(&params, &idx, 1e-3, |p| {
            weighted_sum(&se3_warp_forward(mode, &positions, p, stride), &w)
        });
        // f32 outputs: rounding 6e-8 over a 2e-3 step is ~3e-5 per point.
        assert_gradients(&format!("{mode:?}"), &analytic, &numeric, 2e-4, 2e-4);
    }
}
