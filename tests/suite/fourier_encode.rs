//! Fourier-feature encodings (glsl/fourier_encode*.comp) against their oracle
//! (src/oracle/fourier_encode.rs), the oracle's backward against finite
//! differences, and the positional encoding against its closed form.
//!
//! Tolerances. Kernel and oracle compute each phase with the same f32
//! products and sums in the same order (`precise`, no contraction), so the
//! phases agree bit for bit; `sin` and `cos` then differ by the device's
//! accuracy, which Vulkan bounds by 2^-11 absolute (on [-pi, pi]; GPUs reduce
//! larger arguments with an error that grows with them). The bound is
//! therefore 5e-4 absolute for the forward, and for the backward, a sum of M
//! such terms weighted by B, 5e-4 |B|_max M. Measured on lavapipe: 6e-8 (one
//! ulp) for phases up to 2^9 pi. A wrong kernel (a wrong column, frequency or
//! sign) is off by O(1).

use crate::common;

use vknerf::compare::{assert_close, compare};
use vknerf::kernels::fourier_encode::{FourierConfig, FourierEncoding};
use vknerf::oracle::fourier_encode::{fourier_encode_backward, fourier_encode_forward};
use vknerf::oracle::gradcheck::{assert_gradients, central_difference, weighted_sum};
use vknerf::rng::Rng;
use vknerf::vk::Context;

fn configs() -> Vec<(&'static str, FourierConfig)> {
    vec![
        // NeRF's position encoding (L = 10, with p) and direction encoding (L = 4).
        ("positional L10", FourierConfig::positional(3, 10, true)),
        ("positional L4", FourierConfig::positional(3, 4, false)),
        // Fourier features for a 2-D image, sigma 10 (Tancik et al.'s best for images).
        ("gaussian 2-D", FourierConfig::gaussian(2, 64, 10.0, 7)),
        ("gaussian 4-D", FourierConfig::gaussian(4, 5, 1.0, 8)),
    ]
}

fn forward(ctx: &Context, enc: &FourierEncoding, positions: &[f32], n: usize) -> Vec<f32> {
    let w = enc.config().n_output_dims();
    let p = ctx.buffer_from("positions", positions).unwrap();
    let out = ctx.buffer_from("out", &vec![f32::NAN; n * w]).unwrap();
    let mut rec = ctx.recorder();
    enc.record_forward(&mut rec, &p, &out, n as u32).unwrap();
    ctx.submit(rec).unwrap();
    ctx.download(&out).unwrap()
}

#[test]
fn forward_and_backward_match_the_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(31);
    for (name, cfg) in configs() {
        let enc = FourierEncoding::new(&ctx, &cfg).unwrap();
        let d = cfg.n_dims as usize;
        let w = cfg.n_output_dims();
        for &n in &common::ODD_SIZES {
            let positions = rng.vec(n * d, -1.0, 1.0);
            let got = forward(&ctx, &enc, &positions, n);
            let want = fourier_encode_forward(&cfg, &positions);
            eprintln!("{name} forward n {n}: {}", compare(&got, &want));
            assert_close(&format!("{name} forward n {n}"), &got, &want, 5e-4, 0.0);

            let d_out = rng.vec(n * w, -1.0, 1.0);
            let p = ctx.buffer_from("positions", &positions).unwrap();
            let g = ctx.buffer_from("d_out", &d_out).unwrap();
            let dp = ctx.buffer_from("d_pos", &vec![f32::NAN; n * d]).unwrap();
            let mut rec = ctx.recorder();
            enc.record_backward(&mut rec, &p, &g, &dp, n as u32)
                .unwrap();
            ctx.submit(rec).unwrap();
            let got: Vec<f32> = ctx.download(&dp).unwrap();
            let want = fourier_encode_backward(&cfg, &positions, &d_out);
            // Each of the M terms carries the sin/cos error times |B|.
            let b_max = cfg.matrix.iter().fold(0f32, |m, v| m.max(v.abs())) as f64;
            let abs = 5e-4 * b_max * cfg.n_features() as f64;
            let s = compare(&got, &want);
            assert!(
                s.within(abs, 1e-5),
                "{name} backward n {n}: {s} (abs {abs:e})"
            );
        }
    }
    common::finish(ctx);
}

#[test]
fn positional_encoding_is_nerfs_closed_form() {
    let cfg = FourierConfig::positional(3, 10, true);
    assert_eq!(cfg.n_output_dims(), 3 + 2 * 30);
    let p = [0.3f32, -0.7, 0.05];
    let out = fourier_encode_forward(&cfg, &p);
    assert_eq!(&out[..3], &p);
    for k in 0..10 {
        for (j, &pj) in p.iter().enumerate() {
            let x = 2f64.powi(k) * std::f64::consts::PI * pj as f64;
            let r = k as usize * 3 + j;
            let (s, c) = (out[3 + r] as f64, out[3 + 30 + r] as f64);
            // f32 phase: 2^k pi p rounds to within ~1e-7 relative.
            let tol = 1e-6 * (1.0 + x.abs());
            assert!(
                (s - x.sin()).abs() < tol,
                "sin(2^{k} pi p_{j}): {s} vs {}",
                x.sin()
            );
            assert!(
                (c - x.cos()).abs() < tol,
                "cos(2^{k} pi p_{j}): {c} vs {}",
                x.cos()
            );
        }
    }
}

#[test]
fn gaussian_features_have_the_requested_scale_and_are_seeded() {
    let cfg = FourierConfig::gaussian(2, 4096, 3.0, 1);
    assert_eq!(cfg, FourierConfig::gaussian(2, 4096, 3.0, 1));
    assert_ne!(cfg, FourierConfig::gaussian(2, 4096, 3.0, 2));
    // Rows are 2 pi b, b ~ N(0, sigma^2): the sample std of 8192 values is
    // within 5 % of 2 pi sigma with overwhelming probability.
    let n = cfg.matrix.len() as f64;
    let mean = cfg.matrix.iter().map(|&v| v as f64).sum::<f64>() / n;
    let var = cfg
        .matrix
        .iter()
        .map(|&v| (v as f64 - mean).powi(2))
        .sum::<f64>()
        / n;
    let want = 2.0 * std::f64::consts::PI * 3.0;
    assert!(
        (var.sqrt() / want - 1.0).abs() < 0.05,
        "std {} vs {want}",
        var.sqrt()
    );
}

#[test]
fn oracle_backward_matches_finite_differences() {
    let mut rng = Rng::new(5);
    for (name, cfg) in configs() {
        let d = cfg.n_dims as usize;
        let n = 7;
        // Low frequencies keep central differences accurate: scale the
        // positions so the largest phase stays below ~20 rad.
        let b_max = cfg.matrix.iter().fold(0f32, |m, v| m.max(v.abs()));
        let positions: Vec<f32> = rng
            .vec(n * d, -1.0, 1.0)
            .into_iter()
            .map(|v| v * (20.0 / (b_max * d as f32)).min(1.0))
            .collect();
        let w = rng.vec(n * cfg.n_output_dims(), -1.0, 1.0);
        let analytic = fourier_encode_backward(&cfg, &positions, &w);
        let idx: Vec<usize> = (0..n * d).collect();
        // A step small against the shortest period (2 pi / |B|).
        let eps = 0.01 / b_max;
        let numeric = central_difference(&positions, &idx, eps, |x| {
            weighted_sum(&fourier_encode_forward(&cfg, x), &w)
        });
        assert_gradients(name, &analytic, &numeric, 1e-2, 1e-2);
    }
}

#[test]
fn bad_configurations_are_refused() {
    let mut cfg = FourierConfig::positional(3, 4, true);
    cfg.n_dims = 5;
    assert!(cfg.validate().unwrap_err().contains("5 input dimensions"));
    let mut cfg = FourierConfig::gaussian(2, 3, 1.0, 0);
    cfg.matrix.pop();
    assert!(cfg
        .validate()
        .unwrap_err()
        .contains("not a positive multiple"));
}
