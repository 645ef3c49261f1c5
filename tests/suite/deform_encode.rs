//! Nerfies' windowed positional encoding with warp codes
//! (glsl/deform_encode*.comp) against its oracle
//! (src/oracle/deform_encode.rs), the oracle against NeRF's positional
//! encoding (`oracle::fourier_encode`) and the window's closed form, and
//! the gradients against finite differences.
//!
//! Tolerances. `u = 2 x - 1`, the phases `(2^j pi) u` and the codes are
//! computed with the same f32 operations on both sides, so those columns
//! and the phases agree bit for bit; `sin`, `cos` (and the window's `cos`)
//! differ by the device's accuracy, which Vulkan bounds by 2^-11 absolute
//! on [-pi, pi] (GPUs reduce larger phases with an error that grows with
//! them), and the window is at most 1, so the bound is 5e-4 absolute as for
//! `fourier_encode`. The codes' gradient sums K values per table entry with
//! atomics in any order: f32 summation is off the exact (f64) sum by at
//! most K 2^-24 (|initial| + sum |values|) to first order, the bound used
//! per entry.

use crate::common;

use vknerf::compare::{assert_close, compare};
use vknerf::kernels::deform_encode::{CodeGradVariant, DeformEncode, DeformEncodeConfig};
use vknerf::oracle::deform_encode::{
    deform_encode_backward_codes, deform_encode_backward_positions, deform_encode_forward,
    deform_window,
};
use vknerf::oracle::fourier_encode::{fourier_encode_forward, FourierConfig};
use vknerf::oracle::gradcheck::{assert_gradients, central_difference, weighted_sum};
use vknerf::rng::Rng;
use vknerf::vk::Context;

fn configs() -> Vec<DeformEncodeConfig> {
    vec![
        DeformEncodeConfig::nerfies(),
        DeformEncodeConfig {
            n_freqs: 4,
            code_dims: 3,
        },
        DeformEncodeConfig {
            n_freqs: 0,
            code_dims: 1,
        },
    ]
}

/// `n` image indices over `rows` rows, and one past the table (clamped).
fn images(rng: &mut Rng, n: usize, rows: u32) -> Vec<u32> {
    (0..n).map(|_| rng.below(rows + 1)).collect()
}

fn forward(
    ctx: &Context,
    enc: &DeformEncode,
    (positions, image, codes): (&[f32], &[u32], &[f32]),
    alpha: f32,
    n: usize,
) -> Vec<f32> {
    let w = enc.config().width() as usize;
    let p = ctx.buffer_from("positions", positions).unwrap();
    let i = ctx.buffer_from("image", image).unwrap();
    let c = ctx.buffer_from("codes", codes).unwrap();
    let out = ctx.buffer_from("out", &vec![f32::NAN; n * w]).unwrap();
    let mut rec = ctx.recorder();
    enc.record_forward(&mut rec, &p, &i, &c, alpha, &out, n as u32)
        .unwrap();
    ctx.submit(rec).unwrap();
    ctx.download(&out).unwrap()
}

#[test]
fn forward_matches_the_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(40);
    let rows = 7;
    for cfg in configs() {
        let enc = DeformEncode::new(&ctx, &cfg).unwrap();
        let (w, col) = (cfg.width() as usize, cfg.code_col() as usize);
        let l = cfg.n_freqs as f32;
        for &n in &common::ODD_SIZES {
            let positions = rng.vec(3 * n, 0.0, 1.0);
            let image = images(&mut rng, n, rows);
            let codes = rng.vec(rows as usize * cfg.code_dims as usize, -1.0, 1.0);
            for alpha in [0.0, 0.3 * l, l - 0.5, l, l + 2.0] {
                let got = forward(&ctx, &enc, (&positions, &image, &codes), alpha, n);
                let want = deform_encode_forward(&cfg, &positions, &image, &codes, alpha);
                let what = format!("L {} alpha {alpha} n {n}", cfg.n_freqs);
                eprintln!("{what}: {}", compare(&got, &want));
                assert_close(&what, &got, &want, 5e-4, 0.0);
                // u and the code: the same f32 operations, bit for bit.
                for i in 0..n {
                    assert_eq!(got[i * w..i * w + 3], want[i * w..i * w + 3], "{what}: u");
                    assert_eq!(
                        got[i * w + col..(i + 1) * w],
                        want[i * w + col..(i + 1) * w]
                    );
                }
            }
        }
    }
    common::finish(ctx);
}

#[test]
fn full_window_is_nerfs_positional_encoding() {
    let mut rng = Rng::new(41);
    let cfg = DeformEncodeConfig::nerfies();
    let l = cfg.n_freqs as usize;
    let n = 50;
    let positions = rng.vec(3 * n, 0.0, 1.0);
    let image: Vec<u32> = (0..n as u32).map(|i| i % 3).collect();
    let codes = rng.vec(3 * 8, -1.0, 1.0);
    let got = deform_encode_forward(&cfg, &positions, &image, &codes, l as f32);
    // NeRF's encoding of u = 2 x - 1: [u | sin (freq-major, then axis) | cos].
    let u: Vec<f32> = positions.iter().map(|&x| 2.0 * x - 1.0).collect();
    let pe = FourierConfig::positional(3, l as u32, true);
    let want = fourier_encode_forward(&pe, &u);
    let (w, pw) = (cfg.width() as usize, pe.n_output_dims());
    for i in 0..n {
        let (row, pr) = (&got[i * w..(i + 1) * w], &want[i * pw..(i + 1) * pw]);
        assert_eq!(row[..3], pr[..3]);
        for j in 0..l {
            for a in 0..3 {
                let c = cfg.sin_column(j as u32, a as u32) as usize;
                let r = j * 3 + a;
                assert_eq!(row[c], pr[pe.sin_column(r)], "point {i} sin j {j} axis {a}");
                assert_eq!(
                    row[c + 3],
                    pr[pe.sin_column(r) + 3 * l],
                    "point {i} cos j {j}"
                );
            }
        }
        let k = image[i] as usize;
        assert_eq!(row[cfg.code_col() as usize..], codes[k * 8..(k + 1) * 8]);
    }
}

#[test]
fn window_zero_and_fractional() {
    let mut rng = Rng::new(42);
    let cfg = DeformEncodeConfig {
        n_freqs: 6,
        code_dims: 4,
    };
    let n = 20;
    let positions = rng.vec(3 * n, 0.0, 1.0);
    let image = vec![1u32; n];
    let codes = rng.vec(2 * 4, -1.0, 1.0);
    let w = cfg.width() as usize;
    // alpha = 0: only u and the code remain; every sin/cos column is 0.
    let zero = deform_encode_forward(&cfg, &positions, &image, &codes, 0.0);
    for i in 0..n {
        let row = &zero[i * w..(i + 1) * w];
        for (a, &ua) in row[..3].iter().enumerate() {
            assert_eq!(ua, 2.0 * positions[3 * i + a] - 1.0);
        }
        assert!(row[3..3 + 36].iter().all(|&v| v == 0.0), "alpha 0: {row:?}");
        assert_eq!(row[39..], codes[4..8]);
    }
    // alpha = 2.3: w_0 = w_1 = 1, w_2 = (1 - cos(0.3 pi)) / 2, w_3.. = 0.
    let alpha = 2.3f32;
    let got = deform_encode_forward(&cfg, &positions, &image, &codes, alpha);
    let w2 = (1.0 - (0.3f64 * std::f64::consts::PI).cos()) / 2.0;
    let want_w = [1.0, 1.0, w2, 0.0, 0.0, 0.0];
    for (j, &wj) in want_w.iter().enumerate() {
        assert!((deform_window(alpha, j as u32) as f64 - wj).abs() < 1e-6);
    }
    for i in 0..n {
        for (j, &wj) in want_w.iter().enumerate() {
            for a in 0..3 {
                let u = 2.0 * positions[3 * i + a] as f64 - 1.0;
                let phase = 2f64.powi(j as i32) * std::f64::consts::PI * u;
                let c = i * w + cfg.sin_column(j as u32, a as u32) as usize;
                // f32 phase: 2^j pi u rounds within ~1e-7 relative.
                let tol = 1e-6 * (1.0 + phase.abs());
                assert!((got[c] as f64 - wj * phase.sin()).abs() < tol, "sin j {j}");
                assert!(
                    (got[c + 3] as f64 - wj * phase.cos()).abs() < tol,
                    "cos j {j}"
                );
            }
        }
    }
    // The window is monotone in alpha and within [0, 1].
    let mut last = 0.0;
    for k in 0..=100 {
        let v = deform_window(k as f32 / 100.0 + 3.0, 3);
        assert!((0.0..=1.0).contains(&v) && v >= last, "window at {k}: {v}");
        last = v;
    }
    assert_eq!(last, 1.0);
}

fn code_grads(
    ctx: &Context,
    enc: &DeformEncode,
    d_out: &[f32],
    image: &[u32],
    initial: &[f32],
) -> Vec<f32> {
    let g = ctx.buffer_from("d_out", d_out).unwrap();
    let i = ctx.buffer_from("image", image).unwrap();
    let d = ctx.buffer_from("code_grads", initial).unwrap();
    let mut rec = ctx.recorder();
    enc.record_backward_codes(&mut rec, &g, &i, &d, image.len() as u32)
        .unwrap();
    ctx.submit(rec).unwrap();
    ctx.download(&d).unwrap()
}

#[test]
fn code_gradient_matches_the_oracle_in_both_variants() {
    let ctx = common::context();
    let mut rng = Rng::new(43);
    let mut variants = vec![CodeGradVariant::CompareSwap];
    if ctx.info().float_atomic_add {
        variants.push(CodeGradVariant::FloatAtomic);
    }
    for variant in variants {
        for cfg in configs() {
            let enc = DeformEncode::with_variant(&ctx, &cfg, variant).unwrap();
            assert_eq!(enc.variant(), variant);
            let (w, cd, col) = (
                cfg.width() as usize,
                cfg.code_dims as usize,
                cfg.code_col() as usize,
            );
            for &n in &common::ODD_SIZES {
                let rows = 1 + (n as u32 % 11);
                let image = images(&mut rng, n, rows);
                let d_out = rng.vec(n * w, -1.0, 1.0);
                let initial = rng.vec(rows as usize * cd, -1.0, 1.0);
                let got = code_grads(&ctx, &enc, &d_out, &image, &initial);
                let mut want = initial.clone();
                deform_encode_backward_codes(&cfg, &d_out, &image, &mut want);
                eprintln!(
                    "{variant:?} L {} n {n}: {}",
                    cfg.n_freqs,
                    compare(&got, &want)
                );
                // Per entry: K terms in any order.
                let mut count = vec![0usize; rows as usize];
                let mut abs_sum = initial.iter().map(|v| v.abs() as f64).collect::<Vec<_>>();
                for (i, &img) in image.iter().enumerate() {
                    let r = (img as usize).min(rows as usize - 1);
                    count[r] += 1;
                    for k in 0..cd {
                        abs_sum[r * cd + k] += d_out[i * w + col + k].abs() as f64;
                    }
                }
                for e in 0..want.len() {
                    let k = count[e / cd] as f64 + 1.0;
                    let bound = k * 2f64.powi(-24) * abs_sum[e] + 1e-7;
                    let d = (got[e] as f64 - want[e] as f64).abs();
                    assert!(
                        d <= bound,
                        "{variant:?} L {} n {n} entry {e}: kernel {} vs oracle {} (bound {bound:e})",
                        cfg.n_freqs,
                        got[e],
                        want[e]
                    );
                }
            }
        }
    }
    common::finish(ctx);
}

#[test]
fn oracle_gradients_match_finite_differences() {
    let mut rng = Rng::new(44);
    for cfg in configs() {
        let n = 13;
        let rows = 4;
        let w = cfg.width() as usize;
        let positions = rng.vec(3 * n, 0.0, 1.0);
        let image = images(&mut rng, n, rows);
        let codes = rng.vec(rows as usize * cfg.code_dims as usize, -1.0, 1.0);
        let wts = rng.vec(n * w, -1.0, 1.0);
        let alpha = cfg.n_freqs as f32 * 0.7;
        let mut analytic = vec![0.0f32; codes.len()];
        deform_encode_backward_codes(&cfg, &wts, &image, &mut analytic);
        let idx: Vec<usize> = (0..codes.len()).collect();
        let numeric = central_difference(&codes, &idx, 1e-2, |c| {
            weighted_sum(
                &deform_encode_forward(&cfg, &positions, &image, c, alpha),
                &wts,
            )
        });
        assert_gradients("codes", &analytic, &numeric, 1e-3, 1e-4);
        // Positions: the highest frequency 2^(L-1) pi needs a step well
        // below its period 2 / 2^(L-1) in x.
        let analytic = deform_encode_backward_positions(&cfg, &positions, alpha, &wts);
        let idx: Vec<usize> = (0..3 * n).collect();
        let eps = 0.02 / 2f32.powi(cfg.n_freqs as i32);
        let numeric = central_difference(&positions, &idx, eps, |x| {
            weighted_sum(&deform_encode_forward(&cfg, x, &image, &codes, alpha), &wts)
        });
        assert_gradients("positions", &analytic, &numeric, 2e-2, 2e-2);
    }
}

#[test]
fn bad_configurations_and_arguments_are_refused() {
    let wide = DeformEncodeConfig {
        n_freqs: 10,
        code_dims: 8,
    };
    let e = wide.validate().unwrap_err();
    assert!(
        e.contains("rows of 71 columns") && e.contains("at most 64"),
        "{e}"
    );
    let e = DeformEncodeConfig {
        n_freqs: 8,
        code_dims: 0,
    }
    .validate()
    .unwrap_err();
    assert!(e.contains("code_dims is 0"), "{e}");
    assert_eq!(DeformEncodeConfig::nerfies().width(), 59);

    let ctx = common::context();
    assert!(DeformEncode::new(&ctx, &wide).is_err());
    let cfg = DeformEncodeConfig::nerfies();
    let enc = DeformEncode::new(&ctx, &cfg).unwrap();
    let p = ctx.create_buffer("positions", 12 * 4).unwrap();
    let i = ctx.create_buffer("image", 4 * 4).unwrap();
    let c = ctx.create_buffer("codes", 4 * 4).unwrap();
    let out = ctx.create_buffer("out", 4 * 4 * 59).unwrap();
    let mut rec = ctx.recorder();
    let e = enc
        .record_forward(&mut rec, &p, &i, &c, f32::NAN, &out, 4)
        .unwrap_err()
        .to_string();
    assert!(e.contains("not finite"), "{e}");
    // A table smaller than one code row.
    let e = enc
        .record_forward(&mut rec, &p, &i, &c, 1.0, &out, 4)
        .unwrap_err()
        .to_string();
    assert!(e.contains("codes buffer 'codes'"), "{e}");
    let e = enc
        .record_backward_codes(&mut rec, &out, &i, &c, 4)
        .unwrap_err()
        .to_string();
    assert!(e.contains("codes"), "{e}");
    drop(rec);
    drop((p, i, c, out, enc));
    common::finish(ctx);
}
