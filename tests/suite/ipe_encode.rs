//! Mip-NeRF's integrated positional encoding (glsl/ipe_encode*.comp) against
//! its oracle (src/oracle/ipe_encode.rs), the oracle's backward against
//! finite differences, and the encoding against its closed form and against
//! NeRF's positional encoding at zero variance.
//!
//! Kernel tolerances. Kernel and oracle compute each phase and each phase
//! variance with the same f32 products and sums in the same order
//! (`precise`), so they agree bit for bit; `sin` and `cos` then differ by
//! the device's accuracy, which Vulkan bounds by 2^-11 absolute (on [-pi,
//! pi]), and `exp(-v/2)` by `3 + 2 |v/2|` ulp (under 2e-5 relative wherever
//! `exp(-v/2)` is not below f32's range). A feature `sin(x) e` is therefore
//! within `5e-4 e + 2e-5 e` of the oracle's, bounded here by `5e-4 e_r`
//! plus `1e-6` (the exp's ulp at `e <= 1`), per element. Each gradient is a
//! sum over the rows: `d_mean_j` within `sum_r 5e-4 |B_rj| e_r (|g_s| +
//! |g_c|)` and `d_var_j` within `sum_r 5e-4 B_rj^2 / 2 e_r (|g_s| + |g_c|)`,
//! each plus `1e-6` of its scale (f32 summation), checked per element: rows
//! a large variance switches off leave no slack. Measured on lavapipe:
//! printed by the test. A wrong column, frequency, sign or factor is off by
//! O(1) of the feature.

use crate::common;

use vknerf::compare::compare;
use vknerf::kernels::fourier_encode::FourierEncoding;
use vknerf::kernels::ipe_encode::{FourierConfig, GaussianBuffers, IpeEncoding};
use vknerf::oracle::fourier_encode::fourier_encode_forward;
use vknerf::oracle::gradcheck::{assert_gradients, central_difference, weighted_sum};
use vknerf::oracle::ipe_encode::{attenuation, ipe_encode_backward, ipe_encode_forward};
use vknerf::rng::Rng;
use vknerf::vk::Context;

fn configs() -> Vec<(&'static str, FourierConfig)> {
    vec![
        // Mip-NeRF's position encoding (L = 16) and a short one.
        ("positional L16", FourierConfig::positional(3, 16, false)),
        ("positional L4", FourierConfig::positional(3, 4, false)),
        // A general frequency matrix: every row mixes the axes.
        ("gaussian 3-D", FourierConfig::gaussian(3, 24, 2.0, 11)),
        ("gaussian 2-D", FourierConfig::gaussian(2, 7, 1.0, 12)),
    ]
}

/// Means in `[0, 1]^d` (the box's normalised coordinates) and variances
/// spanning no attenuation to total: per Gaussian a scale from 1e-9 to 1e1
/// (log-uniform) times U(0, 1) per axis; every 7th Gaussian has zero
/// variance, every 11th a huge one (1e3 to f32::MAX).
fn gaussians(rng: &mut Rng, n: usize, d: usize) -> (Vec<f32>, Vec<f32>) {
    let mean = rng.vec(n * d, 0.0, 1.0);
    let mut var = Vec::with_capacity(n * d);
    for i in 0..n {
        let scale = if i % 7 == 3 {
            0.0
        } else if i % 11 == 5 {
            [1e3f32, 1e20, f32::MAX][i % 3]
        } else {
            10f32.powf(rng.range(-9.0, 1.0))
        };
        for _ in 0..d {
            var.push(scale * rng.f32());
        }
    }
    (mean, var)
}

fn forward(ctx: &Context, enc: &IpeEncoding, mean: &[f32], var: &[f32], n: usize) -> Vec<f32> {
    let w = enc.config().n_output_dims();
    let m = ctx.buffer_from("mean", mean).unwrap();
    let v = ctx.buffer_from("var", var).unwrap();
    let out = ctx.buffer_from("out", &vec![f32::NAN; n * w]).unwrap();
    let mut rec = ctx.recorder();
    enc.record_forward(
        &mut rec,
        &GaussianBuffers { mean: &m, var: &v },
        &out,
        n as u32,
    )
    .unwrap();
    ctx.submit(rec).unwrap();
    ctx.download(&out).unwrap()
}

fn backward(
    ctx: &Context,
    enc: &IpeEncoding,
    mean: &[f32],
    var: &[f32],
    d_out: &[f32],
    n: usize,
) -> (Vec<f32>, Vec<f32>) {
    let d = enc.config().n_dims as usize;
    let m = ctx.buffer_from("mean", mean).unwrap();
    let v = ctx.buffer_from("var", var).unwrap();
    let g = ctx.buffer_from("d_out", d_out).unwrap();
    let dm = ctx.buffer_from("d_mean", &vec![f32::NAN; n * d]).unwrap();
    let dv = ctx.buffer_from("d_var", &vec![f32::NAN; n * d]).unwrap();
    let mut rec = ctx.recorder();
    enc.record_backward(
        &mut rec,
        &GaussianBuffers { mean: &m, var: &v },
        &g,
        &GaussianBuffers {
            mean: &dm,
            var: &dv,
        },
        n as u32,
    )
    .unwrap();
    ctx.submit(rec).unwrap();
    (ctx.download(&dm).unwrap(), ctx.download(&dv).unwrap())
}

/// Panics unless every `got[i]` is finite and within `bound[i]` of `want[i]`;
/// returns the worst `|got - want| / bound`.
#[track_caller]
fn assert_within(what: &str, got: &[f32], want: &[f32], bound: &[f64]) -> f64 {
    let mut worst = 0f64;
    for i in 0..got.len() {
        let err = (got[i] as f64 - want[i] as f64).abs();
        assert!(
            got[i].is_finite() && want[i].is_finite() && err <= bound[i],
            "{what}: [{i}] kernel {} vs oracle {} (|diff| {err:e}, bound {:e})",
            got[i],
            want[i],
            bound[i]
        );
        worst = worst.max(err / bound[i]);
    }
    worst
}

#[test]
fn forward_and_backward_match_the_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(41);
    for (name, cfg) in configs() {
        let enc = IpeEncoding::new(&ctx, &cfg).unwrap();
        let d = cfg.n_dims as usize;
        let (m, w) = (cfg.n_features(), cfg.n_output_dims());
        for &n in &common::ODD_SIZES {
            let (mean, var) = gaussians(&mut rng, n, d);
            let got = forward(&ctx, &enc, &mean, &var, n);
            let want = ipe_encode_forward(&cfg, &mean, &var);
            let mut bound = vec![0f64; n * w];
            for i in 0..n {
                for r in 0..m {
                    let e = attenuation(&cfg, r, &var[i * d..(i + 1) * d]) as f64;
                    bound[i * w + r] = 5e-4 * e + 1e-6;
                    bound[i * w + m + r] = 5e-4 * e + 1e-6;
                }
            }
            let worst = assert_within(&format!("{name} forward n {n}"), &got, &want, &bound);
            eprintln!(
                "{name} forward n {n}: {} (worst / bound {worst:.2e})",
                compare(&got, &want)
            );

            let d_out = rng.vec(n * w, -1.0, 1.0);
            let (got_m, got_v) = backward(&ctx, &enc, &mean, &var, &d_out, n);
            let (want_m, want_v) = ipe_encode_backward(&cfg, &mean, &var, &d_out);
            let (mut bound_m, mut bound_v) = (vec![0f64; n * d], vec![0f64; n * d]);
            for i in 0..n {
                for r in 0..m {
                    let e = attenuation(&cfg, r, &var[i * d..(i + 1) * d]) as f64;
                    let g = (d_out[i * w + r].abs() + d_out[i * w + m + r].abs()) as f64;
                    for j in 0..d {
                        let b = cfg.matrix[r * d + j].abs() as f64;
                        bound_m[i * d + j] += 5e-4 * b * e * g + 1e-6 * b * g;
                        bound_v[i * d + j] += 5e-4 * 0.5 * b * b * e * g + 1e-6 * b * b * g;
                    }
                }
            }
            let wm = assert_within(
                &format!("{name} backward d_mean n {n}"),
                &got_m,
                &want_m,
                &bound_m,
            );
            let wv = assert_within(
                &format!("{name} backward d_var n {n}"),
                &got_v,
                &want_v,
                &bound_v,
            );
            eprintln!(
                "{name} backward n {n}: d_mean {} (worst / bound {wm:.2e}), d_var {} (worst / \
                 bound {wv:.2e})",
                compare(&got_m, &want_m),
                compare(&got_v, &want_v)
            );
        }
        drop(enc);
    }
    common::finish(ctx);
}

#[test]
fn zero_variance_is_the_positional_encoding() {
    let ctx = common::context();
    let mut rng = Rng::new(7);
    for l in [4u32, 10, 16] {
        let cfg = FourierConfig::positional(3, l, false);
        let n = 1000;
        let mean = rng.vec(3 * n, 0.0, 1.0);
        let var = vec![0.0f32; 3 * n];
        // The oracles: exactly equal (exp(-0) = 1).
        let want = fourier_encode_forward(&cfg, &mean);
        assert_eq!(ipe_encode_forward(&cfg, &mean, &var), want, "L {l}");
        // The kernels: the same phases and sin / cos; Vulkan bounds exp(0)
        // to 3 ulp of 1, so each feature is within 3 * 2^-23 of its value.
        let pe = FourierEncoding::new(&ctx, &cfg).unwrap();
        let ipe = IpeEncoding::new(&ctx, &cfg).unwrap();
        let p = ctx.buffer_from("mean", &mean).unwrap();
        let out = ctx
            .buffer_from("pe out", &vec![f32::NAN; n * cfg.n_output_dims()])
            .unwrap();
        let mut rec = ctx.recorder();
        pe.record_forward(&mut rec, &p, &out, n as u32).unwrap();
        ctx.submit(rec).unwrap();
        let pe_out: Vec<f32> = ctx.download(&out).unwrap();
        let ipe_out = forward(&ctx, &ipe, &mean, &var, n);
        let bound: Vec<f64> = pe_out
            .iter()
            .map(|v| 3.0 * f32::EPSILON as f64 * v.abs() as f64)
            .collect();
        let worst = assert_within(&format!("L {l} kernels"), &ipe_out, &pe_out, &bound);
        eprintln!("L {l}: ipe_encode vs fourier_encode kernels, worst / bound {worst:.2e}");
        drop((pe, ipe, p, out));
    }
    common::finish(ctx);
}

#[test]
fn features_are_mip_nerfs_closed_form() {
    // Mip-NeRF eq. 14: sin(s mu_j) exp(-s^2 var_j / 2), s = 2^l pi, in f64.
    let cfg = FourierConfig::positional(3, 16, false);
    assert_eq!(cfg.n_output_dims(), 2 * 48);
    let mean = [0.3f32, 0.71, 0.05];
    let var = [1e-6f32, 2.5e-4, 0.0];
    let out = ipe_encode_forward(&cfg, &mean, &var);
    for l in 0..16 {
        for j in 0..3 {
            let s = 2f64.powi(l) * std::f64::consts::PI;
            let x = s * mean[j] as f64;
            let e = (-0.5 * s * s * var[j] as f64).exp();
            let r = l as usize * 3 + j;
            // f32 phase: s mu rounds to within ~1e-7 relative; the variance
            // term likewise.
            let tol = 1e-6 * (1.0 + x.abs() + 0.5 * s * s * var[j] as f64);
            for (got, want) in [(out[r], x.sin() * e), (out[48 + r], x.cos() * e)] {
                assert!(
                    (got as f64 - want).abs() < tol,
                    "l {l} axis {j}: {got} vs {want} (tol {tol:e})"
                );
            }
        }
    }
}

#[test]
fn large_variances_switch_features_off_without_nan() {
    let ctx = common::context();
    let cfg = FourierConfig::positional(3, 16, false);
    let enc = IpeEncoding::new(&ctx, &cfg).unwrap();
    let w = cfg.n_output_dims();
    let n = 5;
    let mean = vec![0.37f32; 3 * n];
    // Variance beyond every frequency (exp(-pi^2 1e3 / 2) underflows), up to
    // f32::MAX (whose phase variance overflows to infinity).
    let var: Vec<f32> = [1e3f32, 1e10, 1e30, f32::MAX, 5e2]
        .iter()
        .flat_map(|&v| [v; 3])
        .collect();
    let d_out = vec![1.0f32; n * w];
    let got = forward(&ctx, &enc, &mean, &var, n);
    let (gm, gv) = backward(&ctx, &enc, &mean, &var, &d_out, n);
    let want = ipe_encode_forward(&cfg, &mean, &var);
    let (wm, wv) = ipe_encode_backward(&cfg, &mean, &var, &d_out);
    for (what, v) in [
        ("kernel features", &got),
        ("kernel d_mean", &gm),
        ("kernel d_var", &gv),
        ("oracle features", &want),
        ("oracle d_mean", &wm),
        ("oracle d_var", &wv),
    ] {
        // exp(-v/2) <= exp(-pi^2 500 / 2) underflows to 0 in f32 (and
        // flushes to 0 where the device flushes denormals).
        assert!(
            v.iter().all(|x| *x == 0.0),
            "{what}: not all zero: {:?}",
            v.iter().find(|x| **x != 0.0)
        );
    }
    drop(enc);
    common::finish(ctx);
}

#[test]
fn oracle_backward_matches_finite_differences() {
    let mut rng = Rng::new(5);
    for (name, cfg) in configs() {
        let d = cfg.n_dims as usize;
        let n = 7;
        // Central differences in f32 need the phases resolved: scale the
        // means so the largest phase stays below ~20 rad (for L = 16 the
        // top octave's 2^15 pi would otherwise put them near 1e5 rad, where
        // f32 resolves a phase only to 4e-3).
        let b_max = cfg.matrix.iter().fold(0f32, |m, v| m.max(v.abs()));
        let mean: Vec<f32> = rng
            .vec(n * d, -1.0, 1.0)
            .into_iter()
            .map(|v| v * (20.0 / (b_max * d as f32)).min(1.0))
            .collect();
        // Variances where the attenuation of the top rows is between 1 and
        // e^-2: the gradient with respect to them is far from 0 and from
        // saturation.
        let var = rng.vec(n * d, 0.0, 4.0 / (b_max * b_max));
        let w = rng.vec(n * cfg.n_output_dims(), -1.0, 1.0);
        let (d_mean, d_var) = ipe_encode_backward(&cfg, &mean, &var, &w);
        let idx: Vec<usize> = (0..n * d).collect();
        // Steps small against the shortest period (2 pi / |B|) and against
        // the variance scale (1 / |B|^2).
        let numeric = central_difference(&mean, &idx, 0.01 / b_max, |x| {
            weighted_sum(&ipe_encode_forward(&cfg, x, &var), &w)
        });
        assert_gradients(&format!("{name} d_mean"), &d_mean, &numeric, 1e-2, 1e-2);
        let numeric = central_difference(&var, &idx, 0.01 / (b_max * b_max), |x| {
            weighted_sum(&ipe_encode_forward(&cfg, &mean, x), &w)
        });
        assert_gradients(&format!("{name} d_var"), &d_var, &numeric, 1e-2, 1e-2);
    }
}

#[test]
fn an_identity_is_refused() {
    let ctx = common::context();
    let cfg = FourierConfig::positional(3, 4, true);
    let err = IpeEncoding::new(&ctx, &cfg).err().unwrap().to_string();
    assert!(err.contains("include_identity must be false"), "{err}");
    let mut bad = FourierConfig::positional(3, 4, false);
    bad.matrix.pop();
    let err = IpeEncoding::new(&ctx, &bad).err().unwrap().to_string();
    assert!(err.contains("not a positive multiple"), "{err}");
    common::finish(ctx);
}

#[test]
fn integrated_position_encoding_config_has_the_ipe_width_and_round_trips() {
    use vknerf::nerf::config::{HierarchicalMode, ModelConfig, PositionEncoding};
    // NeRF's preset with Mip-NeRF's encoding swapped in: L = 16, 96 features.
    let mut cfg = ModelConfig::preset("nerf").unwrap();
    let dense = cfg.dense.as_mut().unwrap();
    let ipe = PositionEncoding::Integrated(FourierConfig::positional(3, 16, false));
    assert_eq!(ipe.n_output_dims(), 96);
    // The same width as the positional encoding without the identity.
    assert_eq!(
        ipe.n_output_dims(),
        PositionEncoding::Fourier(FourierConfig::positional(3, 16, false)).n_output_dims()
    );
    dense.position_encoding = ipe;
    dense.trunk.n_input = 96;
    // Intervals are what the encoding reads: NeRF's point samples are refused.
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("mip_nerf"), "{err}");
    cfg.dense.as_mut().unwrap().hierarchical = HierarchicalMode::MipNerf;
    cfg.validate().unwrap();
    let json = serde_json::to_string(&cfg).unwrap();
    let back: ModelConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, cfg);
    // An identity is refused with a message that says what to change.
    let dense = cfg.dense.as_mut().unwrap();
    dense.position_encoding = PositionEncoding::Integrated(FourierConfig::positional(3, 16, true));
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("include_identity must be false"), "{err}");
}
