//! Spherical-harmonics encoding (glsl/sh_encode*.comp) against its oracle
//! (src/oracle/sh_encode.rs), and the oracle against finite differences and
//! the basis's defining properties.

use crate::common;

use vknerf::compare::assert_close;
use vknerf::kernels::sh_encode::SphericalHarmonics;
use vknerf::oracle::gradcheck::{assert_gradients, central_difference, weighted_sum};
use vknerf::oracle::sh_encode::{
    n_coefficients, sh_basis, sh_encode_backward, sh_encode_forward, MAX_DEGREE,
};
use vknerf::rng::Rng;

/// The kernel evaluates the same polynomials in the same order of operations
/// as the oracle (llvmpipe has no FMA to contract them), so outputs agree to a
/// few ulps: relative 1e-5 of the oracle's magnitude. The output buffer starts
/// as NaN so an unwritten element fails the comparison.
#[test]
fn forward_matches_oracle_every_degree() {
    let ctx = common::context();
    let mut rng = Rng::new(21);
    for degree in 1..=MAX_DEGREE {
        let sh = SphericalHarmonics::new(&ctx, degree).unwrap();
        let nc = n_coefficients(degree);
        for &n in &common::ODD_SIZES {
            let dirs = rng.unit_vectors(n);
            let dirs_buf = ctx.buffer_from("dirs", &dirs).unwrap();
            let out_buf = ctx.buffer_from("sh", &vec![f32::NAN; n * nc]).unwrap();
            let mut rec = ctx.recorder();
            sh.record_forward(&mut rec, &dirs_buf, &out_buf, n as u32)
                .unwrap();
            ctx.submit(rec).unwrap();
            let got = ctx.download::<f32>(&out_buf).unwrap();
            let want = sh_encode_forward(degree, &dirs);
            assert_close(
                &format!("sh forward degree {degree} n {n}"),
                &got,
                &want,
                0.0,
                1e-5,
            );
        }
    }
    common::finish(ctx);
}

/// Same order of operations as the oracle (a sum of up to 15 products per
/// component), so relative 1e-5 of the oracle's magnitude.
#[test]
fn backward_matches_oracle_every_degree() {
    let ctx = common::context();
    let mut rng = Rng::new(22);
    for degree in 1..=MAX_DEGREE {
        let sh = SphericalHarmonics::new(&ctx, degree).unwrap();
        let nc = n_coefficients(degree);
        for &n in &common::ODD_SIZES {
            let dirs = rng.unit_vectors(n);
            let d_out = rng.vec(n * nc, -1.0, 1.0);
            let dirs_buf = ctx.buffer_from("dirs", &dirs).unwrap();
            let d_out_buf = ctx.buffer_from("d_sh", &d_out).unwrap();
            let d_dir_buf = ctx.buffer_from("d_dir", &vec![f32::NAN; 3 * n]).unwrap();
            let mut rec = ctx.recorder();
            sh.record_backward(&mut rec, &dirs_buf, &d_out_buf, &d_dir_buf, n as u32)
                .unwrap();
            ctx.submit(rec).unwrap();
            let got = ctx.download::<f32>(&d_dir_buf).unwrap();
            let want = sh_encode_backward(degree, &dirs, &d_out);
            if degree == 1 {
                // The only coefficient is a constant.
                assert!(want.iter().all(|&v| v == 0.0));
                assert!(got.iter().all(|&v| v == 0.0), "degree 1 gradient not zero");
            } else {
                assert_close(
                    &format!("sh backward degree {degree} n {n}"),
                    &got,
                    &want,
                    0.0,
                    1e-5,
                );
            }
        }
    }
    common::finish(ctx);
}

/// Forward then backward in one recording: the recorder's barrier between
/// them satisfies synchronization validation, and `n = 0` records nothing.
#[test]
fn forward_then_backward_in_one_submission() {
    let ctx = common::context();
    let sh = SphericalHarmonics::new(&ctx, 4).unwrap();
    let n = 300;
    let mut rng = Rng::new(23);
    let dirs = rng.unit_vectors(n);
    let dirs_buf = ctx.buffer_from("dirs", &dirs).unwrap();
    let out_buf = ctx.create_buffer("sh", 4 * 16 * n as u64).unwrap();
    let d_dir_buf = ctx.create_buffer("d_dir", 12 * n as u64).unwrap();
    let mut rec = ctx.recorder();
    sh.record_forward(&mut rec, &dirs_buf, &out_buf, n as u32)
        .unwrap();
    // Feed the encoding back as its own gradient: d_out = out.
    sh.record_backward(&mut rec, &dirs_buf, &out_buf, &d_dir_buf, n as u32)
        .unwrap();
    sh.record_forward(&mut rec, &dirs_buf, &out_buf, 0).unwrap();
    assert!(rec.barrier_count() >= 1);
    ctx.submit(rec).unwrap();
    let out = sh_encode_forward(4, &dirs);
    let want = sh_encode_backward(4, &dirs, &out);
    assert_close(
        "sh forward->backward",
        &ctx.download::<f32>(&d_dir_buf).unwrap(),
        &want,
        0.0,
        1e-5,
    );
    // Undersized buffers and bad degrees are refused before recording.
    let mut rec = ctx.recorder();
    assert!(sh
        .record_forward(&mut rec, &dirs_buf, &d_dir_buf, n as u32)
        .is_err());
    drop(rec);
    assert!(SphericalHarmonics::new(&ctx, 0).is_err());
    assert!(SphericalHarmonics::new(&ctx, 5).is_err());
    drop((sh, dirs_buf, out_buf, d_dir_buf));
    common::finish(ctx);
}

/// The oracle's backward against central differences of its forward, every
/// degree, on random unit directions (the polynomials are defined off the
/// sphere too, so each coordinate is probed independently). The loss is
/// sum_k w_k SH_k with random w. Step 4e-3: the truncation error of a cubic
/// (about eps^2/6 * |f'''| <= 1e-5 * 40) and the f32 rounding of the forward
/// (about 16 * 6e-8 / 8e-3 = 1.2e-4) both stay under the tolerance of 1e-3
/// of the largest gradient (or 1e-3 absolute).
#[test]
fn oracle_backward_matches_finite_differences() {
    let mut rng = Rng::new(24);
    for degree in 1..=MAX_DEGREE {
        let nc = n_coefficients(degree);
        for _ in 0..20 {
            let dir = rng.unit_vectors(1);
            let w = rng.vec(nc, -1.0, 1.0);
            let analytic = sh_encode_backward(degree, &dir, &w);
            let numeric = central_difference(&dir, &[0, 1, 2], 4e-3, |d| {
                weighted_sum(&sh_encode_forward(degree, d), &w)
            });
            assert_gradients(
                &format!("sh degree {degree} at {dir:?}"),
                &analytic,
                &numeric,
                1e-3,
                1e-3,
            );
        }
    }
}

/// Closed forms at the poles and on the axes, from the real-SH definitions
/// (tiny-cuda-nn's signs: Y_1^{-1} = -c y, Y_1^0 = c z, Y_1^1 = -c x).
#[test]
fn oracle_matches_closed_form_on_axes() {
    let pi = std::f64::consts::PI;
    let c0 = (0.5 / pi.sqrt()) as f32;
    let c1 = (3f64.sqrt() / (2.0 * pi.sqrt())) as f32;
    let b = sh_basis(0.0, 0.0, 1.0);
    let y20 = (5f64.sqrt() * 2.0 / (4.0 * pi.sqrt())) as f32; // sqrt(5)(3-1)/(4 sqrt(pi))
    let y30 = (7f64.sqrt() * 2.0 / (4.0 * pi.sqrt())) as f32; // sqrt(7)(5-3)/(4 sqrt(pi))
    let mut want = [0.0f32; 16];
    want[0] = c0;
    want[2] = c1;
    want[6] = y20;
    want[12] = y30;
    assert_close("sh at +z", &b, &want, 0.0, 1e-6);
    let b = sh_basis(1.0, 0.0, 0.0);
    assert!((b[3] + c1).abs() < 1e-6 && b[1] == 0.0 && b[2] == 0.0);
    let b = sh_basis(0.0, 1.0, 0.0);
    assert!((b[1] + c1).abs() < 1e-6 && b[3] == 0.0 && b[2] == 0.0);
}

/// The 16 functions are orthonormal over the sphere: a Fibonacci-lattice
/// quadrature of 200 000 points integrates products of degree <= 6 to about
/// 1e-5; the tolerance is 1e-3. Catches a wrong constant or sign pattern that
/// the oracle and the kernel would otherwise share.
#[test]
fn oracle_basis_is_orthonormal() {
    let n = 200_000;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut gram = [[0f64; 16]; 16];
    for i in 0..n {
        let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
        let r = (1.0 - z * z).sqrt();
        let phi = golden * i as f64;
        let b = sh_basis((r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32);
        for k in 0..16 {
            for l in 0..16 {
                gram[k][l] += b[k] as f64 * b[l] as f64;
            }
        }
    }
    let scale = 4.0 * std::f64::consts::PI / n as f64;
    for (k, row) in gram.iter().enumerate() {
        for (l, &g) in row.iter().enumerate() {
            let want = if k == l { 1.0 } else { 0.0 };
            assert!(
                (g * scale - want).abs() < 1e-3,
                "<Y_{k}, Y_{l}> = {} (want {want})",
                g * scale
            );
        }
    }
}
