//! Nerfies' elastic regulariser (glsl/elastic_loss.comp) against its oracle
//! (src/oracle/elastic_loss.rs), the oracle's residual against closed forms
//! (identity, rigid, uniform scale), the Jacobi eigen-decomposition's
//! accuracy after its fixed sweeps, and the gradient against central
//! differences.
//!
//! Tolerances (kernel against the f64 oracle, per probe, first order, in
//! `bounds`): the f32 Jacobian is off by at most 3 ulps relative (a
//! difference, a reciprocal and a product), `J^T J` and 15 f32 Jacobi
//! rotations move each eigenvalue by at most `64 eps |S|_F` (`eps` =
//! 2^-24), Vulkan's `log` is within 2^-21 absolute on [0.5, 2] and 3 ulps
//! elsewhere; these propagate to `r^2` (`1/2 sum |log l| d(log l)`), to the
//! loss (`d loss / d r^2 <= weight / 2`), to `M` (by the largest divided
//! difference of `log l / l` over the spectrum, `|1 - log l| / l^2` and
//! `|log l| / l^2`) and to the gradient. Measured on lavapipe: far inside.
//! A wrong kernel (a transposed product, a wrong sign or factor, a missing
//! sweep) is off by O(1) relative.
// 3x3 matrix code reads best with indices.
#![allow(clippy::needless_range_loop)]

use crate::common;

use vknerf::kernels::elastic_loss::{ElasticLoss, ELASTIC_LAMBDA_FLOOR, NERFIES_ELASTIC_SCALE};
use vknerf::oracle::elastic_loss::{
    elastic_loss, elastic_probe, elastic_residual, geman_mcclure, sym3_eigen, JACOBI_SWEEPS,
};
use vknerf::oracle::gradcheck::{assert_gradients, central_difference};
use vknerf::oracle::se3_warp::se3_exp;
use vknerf::rng::Rng;
use vknerf::vk::{Buffer, Context};

type M3 = [[f64; 3]; 3];
const EPS: f64 = 1.0 / 16_777_216.0;

fn matmul(a: &M3, b: &M3) -> M3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

/// `J^T J`.
fn gram(j: &M3) -> M3 {
    let mut s = [[0.0; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            s[a][b] = (0..3).map(|i| j[i][a] * j[i][b]).sum();
        }
    }
    s
}

fn frobenius(a: &M3) -> f64 {
    a.iter().flatten().map(|v| v * v).sum::<f64>().sqrt()
}

/// A random rotation (the exp map of a random axis-angle).
fn rotation(rng: &mut Rng) -> M3 {
    let r = [0; 3].map(|_| rng.range(-2.0, 2.0) as f64);
    se3_exp(r, [0.0; 3]).0
}

/// The kinds of Jacobian the tests visit.
fn jacobian(rng: &mut Rng, kind: usize) -> M3 {
    match kind {
        // Near the identity.
        0 => {
            let mut j = [[0.0; 3]; 3];
            for (i, row) in j.iter_mut().enumerate() {
                for (k, v) in row.iter_mut().enumerate() {
                    *v = if i == k { 1.0 } else { 0.0 } + 0.05 * rng.normal() as f64;
                }
            }
            j
        }
        // Strongly deformed: U diag(sigma) W, sigma in [0.2, 3].
        1 => {
            let (u, w) = (rotation(rng), rotation(rng));
            let mut d = [[0.0; 3]; 3];
            for (i, row) in d.iter_mut().enumerate() {
                row[i] = rng.range(0.2, 3.0) as f64;
            }
            matmul(&matmul(&u, &d), &w)
        }
        // Repeated singular values: s R.
        2 => {
            let s = rng.range(0.5, 2.0) as f64;
            rotation(rng).map(|r| r.map(|v| s * v))
        }
        // Near-singular: one singular value 1e-4 (lambda 1e-8, clamped).
        _ => {
            let (u, w) = (rotation(rng), rotation(rng));
            let d = [
                [1.0, 0.0, 0.0],
                [0.0, rng.range(0.7, 1.4) as f64, 0.0],
                [0.0, 0.0, 1e-4],
            ];
            matmul(&matmul(&u, &d), &w)
        }
    }
}

/// Rows of `m` probes (f32) with Jacobians of `kind` (cycling if `None`),
/// step `h`: w0 in [0, 1]^3, w_{k+1} = w0 + h J[:, k].
fn probes(rng: &mut Rng, m: usize, h: f64, kind: Option<usize>) -> Vec<f32> {
    let mut rows = Vec::with_capacity(12 * m);
    for p in 0..m {
        let j = jacobian(rng, kind.unwrap_or(p % 4));
        let w0 = [0; 3].map(|_| rng.range(0.0, 1.0) as f64);
        rows.extend(w0.iter().map(|&v| v as f32));
        for k in 0..3 {
            rows.extend((0..3).map(|i| (w0[i] + h * j[i][k]) as f32));
        }
    }
    rows
}

fn probe_rows(warped: &[f32], base: usize) -> [[f64; 3]; 4] {
    let mut w = [[0.0; 3]; 4];
    for (k, wk) in w.iter_mut().enumerate() {
        for (i, v) in wk.iter_mut().enumerate() {
            *v = warped[3 * (base + k) + i] as f64;
        }
    }
    w
}

/// First-order bounds on the kernel's (loss, d_warped) error at a probe.
fn bounds(w: [[f64; 3]; 4], h: f64, c: f64, weight: f64) -> (f64, f64) {
    let mut j = [[0.0; 3]; 3];
    for i in 0..3 {
        for k in 0..3 {
            j[i][k] = (w[k + 1][i] - w[0][i]) / h;
        }
    }
    let s = gram(&j);
    let (lambda, _, _) = sym3_eigen(s, JACOBI_SWEEPS);
    let d_lambda = 64.0 * EPS * frobenius(&s);
    let (r2, _) = elastic_residual(j);
    let (loss, _) = geman_mcclure(r2, c, weight);
    let (mut d_r2, mut lip, mut d_m_log, mut m_max) = (4.0 * EPS * r2, 0.03, 0.0f64, 0.0f64);
    for &l in &lambda {
        if l < ELASTIC_LAMBDA_FLOOR {
            continue;
        }
        let lg = l.ln();
        let d_log = d_lambda / l + 2f64.powi(-21) + 3.0 * EPS * lg.abs();
        d_r2 += 0.5 * lg.abs() * d_log;
        lip = f64::max(lip, ((1.0 - lg).abs() + lg.abs()) / (l * l));
        d_m_log = d_m_log.max(d_log / l);
        m_max = m_max.max((lg / l).abs());
    }
    let d_loss = 0.5 * weight * d_r2 + 4.0 * EPS * loss;
    let y = r2 / (c * c);
    let coef = 8.0 * weight / (y + 4.0).powi(2);
    let d_coef = 16.0 * weight * d_r2 / (c * c * (y + 4.0).powi(3));
    let (nj, nm) = (frobenius(&j), 3f64.sqrt() * m_max);
    let d_m = lip * d_lambda + d_m_log;
    let d_g = coef * (3.0 * EPS * nj * nm + nj * d_m) + d_coef * nj * nm;
    let g_max = coef * nj * nm;
    (d_loss, 3.0 * d_g / h + 8.0 * EPS * 3.0 * g_max / h)
}

struct Out {
    loss: Vec<f32>,
    d_warped: Vec<f32>,
}

#[allow(clippy::too_many_arguments)]
fn run(
    ctx: &Context,
    kernel: &ElasticLoss,
    warped: &Buffer,
    rows: usize,
    first: usize,
    m: usize,
    (h, c, weight): (f32, f32, f32),
) -> Out {
    let loss = ctx.buffer_from("loss", &vec![f32::NAN; m.max(1)]).unwrap();
    let d = ctx
        .buffer_from("d_warped", &vec![f32::NAN; 3 * rows])
        .unwrap();
    let mut rec = ctx.recorder();
    kernel
        .record(
            &mut rec,
            warped,
            first as u32,
            m as u32,
            h,
            c,
            weight,
            &loss,
            &d,
        )
        .unwrap();
    ctx.submit(rec).unwrap();
    Out {
        loss: ctx.download(&loss).unwrap(),
        d_warped: ctx.download(&d).unwrap(),
    }
}

#[test]
fn kernel_matches_the_oracle() {
    let ctx = common::context();
    let kernel = ElasticLoss::new(&ctx).unwrap();
    let mut rng = Rng::new(60);
    let (h, c, weight) = (0.01f32, NERFIES_ELASTIC_SCALE, 0.7f32);
    for &m in &common::ODD_SIZES {
        let first = 5;
        let mut rows_f = rng.vec(3 * first, 0.0, 1.0);
        rows_f.extend(probes(&mut rng, m, h as f64, None));
        rows_f.extend(rng.vec(3 * 2, 0.0, 1.0));
        let rows = rows_f.len() / 3;
        let warped = ctx.buffer_from("warped", &rows_f).unwrap();
        let got = run(&ctx, &kernel, &warped, rows, first, m, (h, c, weight));
        let mut want_d = vec![f32::NAN; 3 * rows];
        let want = elastic_loss(&rows_f, first, m, (h, c, weight), &mut want_d);
        let (mut worst_loss, mut worst_grad) = (0f64, 0f64);
        for p in 0..m {
            let base = first + 4 * p;
            let (lb, gb) = bounds(probe_rows(&rows_f, base), h as f64, c as f64, weight as f64);
            let dl = (got.loss[p] as f64 - want[p] as f64).abs();
            assert!(
                dl <= lb,
                "m {m} probe {p} (kind {}): loss {} vs oracle {} (bound {lb:e})",
                p % 4,
                got.loss[p],
                want[p]
            );
            worst_loss = worst_loss.max(dl / lb);
            for e in 3 * base..3 * (base + 4) {
                let dg = (got.d_warped[e] as f64 - want_d[e] as f64).abs();
                assert!(
                    dg <= gb,
                    "m {m} probe {p} (kind {}) entry {e}: d_warped {} vs oracle {} (bound {gb:e})",
                    p % 4,
                    got.d_warped[e],
                    want_d[e]
                );
                worst_grad = worst_grad.max(dg / gb);
            }
        }
        eprintln!("m {m}: worst error / bound: loss {worst_loss:.2e}, gradient {worst_grad:.2e}");
        // Rows outside the probes are not written.
        let outside = (0..3 * first).chain(3 * (first + 4 * m)..3 * rows);
        assert!(outside.into_iter().all(|e| got.d_warped[e].is_nan()));
    }
    drop(kernel);
    common::finish(ctx);
}

#[test]
fn identity_warp_gives_zero_loss_and_gradient() {
    let ctx = common::context();
    let kernel = ElasticLoss::new(&ctx).unwrap();
    let mut rng = Rng::new(61);
    // x on a grid of 2^-12 and h = 2^-8: x + h e_k and the differences
    // are exact in f32, so J = I exactly.
    let h = 1.0 / 256.0;
    let m = 300;
    let mut rows = Vec::new();
    for _ in 0..m {
        let x = [0; 3].map(|_| rng.below(3600) as f32 / 4096.0);
        rows.extend_from_slice(&x);
        for k in 0..3 {
            let mut y = x;
            y[k] += h;
            rows.extend_from_slice(&y);
        }
    }
    let mut d = vec![0.0; rows.len()];
    let loss = elastic_loss(&rows, 0, m, (h, 0.03, 1.0), &mut d);
    assert!(loss.iter().all(|&l| l == 0.0) && d.iter().all(|&v| v == 0.0));
    let buf = ctx.buffer_from("warped", &rows).unwrap();
    let got = run(&ctx, &kernel, &buf, 4 * m, 0, m, (h, 0.03, 1.0));
    // Vulkan's log(1) may be off by 2^-21: r^2 <= 3/4 2^-42, and
    // |d w| <= 3 (weight / 2) 2^-21 / h.
    let grad_bound = 1.5 * 2f64.powi(-21) / h as f64;
    for p in 0..m {
        assert!(
            got.loss[p] as f64 <= 1e-12,
            "probe {p}: loss {}",
            got.loss[p]
        );
    }
    for (e, &v) in got.d_warped.iter().enumerate() {
        assert!((v as f64).abs() <= grad_bound, "entry {e}: {v}");
    }
    drop((buf, kernel));
    common::finish(ctx);
}

#[test]
fn rigid_motion_gives_almost_zero_loss() {
    let ctx = common::context();
    let kernel = ElasticLoss::new(&ctx).unwrap();
    let mut rng = Rng::new(62);
    let (h, c) = (0.05, 0.03);
    let m = 200;
    let mut rows = Vec::new();
    for _ in 0..m {
        let r = [0; 3].map(|_| rng.range(-2.0, 2.0) as f64);
        let v = [0; 3].map(|_| rng.range(-0.2, 0.2) as f64);
        let x = [0; 3].map(|_| rng.range(0.1, 0.9) as f64);
        let (rot, p) = se3_exp(r, v);
        let warp = |y: [f64; 3]| -> [f64; 3] {
            [0, 1, 2].map(|i| (0..3).map(|k| rot[i][k] * y[k]).sum::<f64>() + p[i])
        };
        let mut w = [[0.0; 3]; 4];
        w[0] = warp(x);
        for k in 0..3 {
            let mut y = x;
            y[k] += h;
            w[k + 1] = warp(y);
        }
        // In f64 the Jacobian is the rotation: r^2 at rounding level.
        let (loss, _) = elastic_probe(w, h, c, 1.0);
        assert!(loss < 1e-24, "f64 rigid probe: loss {loss:e}");
        rows.extend(w.iter().flatten().map(|&v| v as f32));
    }
    // In f32 the points' rounding (6e-8 over h = 0.05) perturbs J by about
    // 2e-6: r^2 ~ 1e-11, loss ~ r^2 / 2.
    let buf = ctx.buffer_from("warped", &rows).unwrap();
    let got = run(&ctx, &kernel, &buf, 4 * m, 0, m, (h as f32, c as f32, 1.0));
    let mut d = vec![0.0; rows.len()];
    let want = elastic_loss(&rows, 0, m, (h as f32, c as f32, 1.0), &mut d);
    for p in 0..m {
        assert!(
            got.loss[p] < 1e-9 && want[p] < 1e-9,
            "probe {p}: {} {}",
            got.loss[p],
            want[p]
        );
    }
    drop((buf, kernel));
    common::finish(ctx);
}

#[test]
fn uniform_scale_gives_three_log_squared() {
    let mut rng = Rng::new(63);
    for s in [0.5f64, 0.9, 1.1, 2.0, 0.01] {
        for rotated in [false, true] {
            let r = if rotated {
                rotation(&mut rng)
            } else {
                [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
            };
            let j = r.map(|row| row.map(|v| s * v));
            let (r2, _) = elastic_residual(j);
            let want = 3.0 * s.ln().powi(2);
            assert!(
                (r2 - want).abs() <= 1e-12 * want,
                "s {s}: r^2 {r2} vs {want}"
            );
            let c = 0.03;
            let (loss, _) = geman_mcclure(r2, c, 2.0);
            let y = want / (c * c);
            assert!((loss - 2.0 * c * c * 2.0 * y / (y + 4.0)).abs() < 1e-12);
        }
    }
    // Below the floor: lambda = 1e-8 counts as 1e-6.
    let j = [[1e-4, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let (r2, g) = elastic_residual(j);
    assert!((r2 - 0.25 * ELASTIC_LAMBDA_FLOOR.ln().powi(2)).abs() < 1e-12);
    assert_eq!(g[0][0], 0.0, "a clamped eigenvalue has no gradient");
    // Geman-McClure: rho(4 c^2) = 1, and the small-residual limit r^2 / 2.
    let (l, _) = geman_mcclure(4.0 * 0.03 * 0.03, 0.03, 1.0);
    assert!((l - 0.03 * 0.03).abs() < 1e-15);
    let (l, d) = geman_mcclure(1e-12, 0.03, 1.0);
    assert!((l / 1e-12 - 0.5).abs() < 1e-6 && (d - 0.5).abs() < 1e-6);
}

#[test]
fn jacobi_sweeps_diagonalise() {
    let mut rng = Rng::new(64);
    let mut worst = 0f64;
    for t in 0..400 {
        let s = gram(&jacobian(&mut rng, t % 4));
        let (lambda, v, rotated) = sym3_eigen(s, JACOBI_SWEEPS);
        let off =
            (2.0 * (rotated[0][1].powi(2) + rotated[0][2].powi(2) + rotated[1][2].powi(2))).sqrt();
        let norm = frobenius(&s);
        worst = worst.max(off / norm);
        assert!(
            off <= 1e-15 * norm,
            "kind {}: off-diagonal {off:e} of |S| {norm:e}",
            t % 4
        );
        // V is orthonormal and V diag(lambda) V^T = S.
        for a in 0..3 {
            for b in 0..3 {
                let vvt: f64 = (0..3).map(|k| v[a][k] * v[b][k]).sum();
                let id = if a == b { 1.0 } else { 0.0 };
                assert!((vvt - id).abs() < 1e-14);
                let back: f64 = (0..3).map(|k| v[a][k] * lambda[k] * v[b][k]).sum();
                assert!((back - s[a][b]).abs() <= 1e-14 * norm);
            }
        }
    }
    // Fewer sweeps leave more: the fixed count is not slack.
    let mut three = 0f64;
    for t in 0..400 {
        let s = gram(&jacobian(&mut rng, t % 4));
        let (_, _, r) = sym3_eigen(s, 2);
        three = three.max((r[0][1].abs() + r[0][2].abs() + r[1][2].abs()) / frobenius(&s));
    }
    eprintln!("off-diagonal / |S| after {JACOBI_SWEEPS} sweeps: {worst:e}; after 2: {three:e}");
    assert!(three > 1e-15, "2 sweeps already converge: {three:e}");
}

#[test]
fn oracle_gradient_matches_finite_differences() {
    let mut rng = Rng::new(65);
    let h = 0.01;
    for kind in 0..4 {
        for _ in 0..6 {
            let j = jacobian(&mut rng, kind);
            let x = [0; 3].map(|_| rng.range(0.0, 1.0) as f64);
            let mut w = [[0.0; 3]; 4];
            w[0] = x;
            for k in 0..3 {
                w[k + 1] = [0, 1, 2].map(|i| x[i] + h * j[i][k]);
            }
            // A scale c at which the loss is not saturated for these J.
            let c = [0.03, 1.0, 0.3, 3.0][kind];
            let (_, grad) = elastic_probe(w, h, c, 1.3);
            let step = 1e-7;
            let scale = grad.iter().flatten().fold(0f64, |m, v| m.max(v.abs()));
            for k in 0..4 {
                for i in 0..3 {
                    let (mut up, mut down) = (w, w);
                    up[k][i] += step;
                    down[k][i] -= step;
                    let fd = (elastic_probe(up, h, c, 1.3).0 - elastic_probe(down, h, c, 1.3).0)
                        / (2.0 * step);
                    assert!(
                        (fd - grad[k][i]).abs() <= 1e-6 * scale.max(1e-3),
                        "kind {kind} point {k} axis {i}: analytic {} vs finite difference {fd}",
                        grad[k][i]
                    );
                }
            }
        }
    }
    // Through the f32 interface with the repository's helper.
    let m = 8;
    let rows = probes(&mut rng, m, 0.05, Some(0));
    let mut analytic = vec![0.0; rows.len()];
    elastic_loss(&rows, 0, m, (0.05, 0.3, 1.0), &mut analytic);
    let idx: Vec<usize> = (0..rows.len()).collect();
    let numeric = central_difference(&rows, &idx, 1e-3, |x| {
        let mut d = vec![0.0; x.len()];
        elastic_loss(x, 0, m, (0.05, 0.3, 1.0), &mut d)
            .iter()
            .map(|&l| l as f64)
            .sum()
    });
    assert_gradients("elastic_loss", &analytic, &numeric, 1e-4, 2e-2);
}

#[test]
fn bad_arguments_are_refused() {
    let ctx = common::context();
    let kernel = ElasticLoss::new(&ctx).unwrap();
    let w = ctx.create_buffer("warped", 12 * 8).unwrap();
    let l = ctx.create_buffer("loss", 8).unwrap();
    let mut rec = ctx.recorder();
    let e = kernel
        .record(&mut rec, &w, 0, 2, 0.0, 0.03, 1.0, &l, &w)
        .unwrap_err()
        .to_string();
    assert!(e.contains("step h = 0"), "{e}");
    let e = kernel
        .record(&mut rec, &w, 0, 2, 0.01, -1.0, 1.0, &l, &w)
        .unwrap_err()
        .to_string();
    assert!(e.contains("scale c = -1"), "{e}");
    let e = kernel
        .record(&mut rec, &w, 0, 2, 0.01, 0.03, f32::NAN, &l, &w)
        .unwrap_err()
        .to_string();
    assert!(e.contains("weight NaN"), "{e}");
    let e = kernel
        .record(&mut rec, &w, 1, 2, 0.01, 0.03, 1.0, &l, &w)
        .unwrap_err()
        .to_string();
    assert!(e.contains("warped buffer 'warped'"), "{e}");
    let e = kernel
        .record(&mut rec, &w, 0, 3, 0.01, 0.03, 1.0, &l, &w)
        .unwrap_err()
        .to_string();
    assert!(e.contains("buffer"), "{e}");
    drop(rec);
    drop((w, l, kernel));
    common::finish(ctx);
}
