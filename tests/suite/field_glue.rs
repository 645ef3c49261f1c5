//! Density/colour glue (glsl/field_glue*.comp) against its oracle
//! (src/oracle/field_glue.rs), without and with appearance code columns, the
//! oracle's backward against central finite differences, and the truncated
//! exponential's clamp at and beyond +-15.

use crate::common;

use vknerf::kernels::field_glue::{
    CodeBuffers, ColorInputLayout, DensityActivation, FieldGlue, GlueConfig, DENSITY_CLAMP,
};
use vknerf::oracle::field_glue::{
    field_glue_backward, field_glue_forward, field_glue_forward_with_codes, GlueCodes,
};
use vknerf::oracle::gradcheck::{central_difference, weighted_sum};
use vknerf::rng::Rng;
use vknerf::vk::Context;

/// The default (16 SH | 16 density outputs, trunc_exp) and an odd one (9 SH
/// coefficients, 5 density outputs, NerfNetwork's density-first order,
/// clamped exp).
fn configs() -> [GlueConfig; 2] {
    [
        GlueConfig::default(),
        GlueConfig {
            n_sh: 9,
            n_density: 5,
            n_appearance: 0,
            layout: ColorInputLayout::DensityFirst,
            activation: DensityActivation::ClampedExp,
        },
    ]
}

/// Rows of the code table in the tests with appearance codes.
const CODE_ROWS: usize = 7;

/// Every config with the per-sample kernels, and those the lane kernels take
/// (widths of multiples of 4: the default, and it density-first with the
/// clamped exp) with them too; the lane kernels refuse the others. Each
/// config also with appearance codes: 16 columns after the default, 8 after
/// the others (the plain kernels' odd widths put the code at column 14).
fn glues(ctx: &Context) -> Vec<FieldGlue> {
    let lane_first = GlueConfig {
        layout: ColorInputLayout::DensityFirst,
        activation: DensityActivation::ClampedExp,
        ..GlueConfig::default()
    };
    let [default, odd] = configs();
    let mut all = vec![default, odd, lane_first];
    for (cfg, na) in [(default, 16), (odd, 8), (lane_first, 8)] {
        all.push(GlueConfig {
            n_appearance: na,
            ..cfg
        });
    }
    let mut out = Vec::new();
    for cfg in all {
        for lane in [false, true] {
            if lane && !FieldGlue::lane_supported(ctx, &cfg) {
                assert!(FieldGlue::with_lane_kernels(ctx, cfg, true).is_err());
                continue;
            }
            let glue = FieldGlue::with_lane_kernels(ctx, cfg, lane).unwrap();
            assert_eq!(glue.lane_kernels(), lane);
            out.push(glue);
        }
    }
    out
}

/// `[n, nd]` density outputs: column 0 (the density logit) in [-20, 20], so
/// both sides of the clamp are exercised; the others in [-2, 2].
fn density_outputs(rng: &mut Rng, n: usize, nd: usize) -> Vec<f32> {
    let mut v = rng.vec(n * nd, -2.0, 2.0);
    for s in 0..n {
        v[s * nd] = rng.range(-20.0, 20.0);
    }
    v
}

/// Element-wise `|got - want| <= rel |want| + abs` (inf equal to inf allowed).
#[track_caller]
fn assert_elementwise(what: &str, got: &[f32], want: &[f32], abs: f32, rel: f32) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        if g == w {
            continue;
        }
        assert!(
            (g - w).abs() <= rel * w.abs() + abs,
            "{what}: [{i}] got {g}, want {w}"
        );
    }
}

fn nan_buffer(ctx: &Context, name: &str, n: usize) -> vknerf::vk::Buffer {
    ctx.buffer_from(name, &vec![f32::NAN; n]).unwrap()
}

/// The copies are bit-exact (`color_in` must equal the oracle exactly). sigma
/// is llvmpipe's `exp`, which computes `exp2(x log2 e)` with a polynomial:
/// for |x| <= 20 the rounding of `x log2 e` alone is worth about
/// 20 * 1.44 * 2^-24 * ln 2 = 1.2e-6 relative, so sigma is checked element by
/// element to 1e-5 relative. Outputs start as NaN so a missed store fails.
#[test]
fn forward_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(101);
    for glue in glues(&ctx) {
        let cfg = *glue.config();
        let (ns, nd, nc) = (
            cfg.n_sh as usize,
            cfg.n_density as usize,
            cfg.n_color_in() as usize,
        );
        let na = cfg.n_appearance as usize;
        for &n in &common::ODD_SIZES {
            let density = density_outputs(&mut rng, n, nd);
            let sh = rng.vec(n * ns, -1.0, 1.0);
            let codes = rng.vec(CODE_ROWS * na, -1.0, 1.0);
            let sample_image: Vec<u32> = (0..n).map(|_| rng.below(CODE_ROWS as u32)).collect();
            let with_codes = (na > 0).then_some(GlueCodes {
                codes: &codes,
                sample_image: &sample_image,
            });
            let want = field_glue_forward_with_codes(&cfg, &density, &sh, with_codes);
            let density_buf = ctx.buffer_from("density_out", &density).unwrap();
            let sh_buf = ctx.buffer_from("sh", &sh).unwrap();
            let sigma_buf = nan_buffer(&ctx, "sigma", n);
            let color_buf = nan_buffer(&ctx, "color_in", n * nc);
            let code_bufs = (na > 0).then(|| {
                (
                    ctx.buffer_from("sample_image", &sample_image).unwrap(),
                    ctx.buffer_from("codes", &codes).unwrap(),
                )
            });
            let mut rec = ctx.recorder();
            glue.record_forward(
                &mut rec,
                &density_buf,
                &sh_buf,
                &sigma_buf,
                &color_buf,
                code_bufs.as_ref().map(|(img, c)| CodeBuffers {
                    sample_image: img,
                    codes: c,
                }),
                n as u32,
            )
            .unwrap();
            ctx.submit(rec).unwrap();
            let sigma = ctx.download::<f32>(&sigma_buf).unwrap();
            let color_in = ctx.download::<f32>(&color_buf).unwrap();
            let what = format!("{cfg:?} lane {} n {n}", glue.lane_kernels());
            assert_eq!(
                bytemuck::cast_slice::<f32, u32>(&color_in),
                bytemuck::cast_slice::<f32, u32>(&want.color_in),
                "{what}: color_in"
            );
            assert_elementwise(&format!("{what}: sigma"), &sigma, &want.sigma, 0.0, 1e-5);
            let worst = sigma
                .iter()
                .zip(&want.sigma)
                .map(|(&g, &w)| ((g - w) / w).abs())
                .fold(0f32, f32::max);
            eprintln!("{what}: sigma max relative error {worst:e}");
        }
    }
    common::finish(ctx);
}

/// Columns 1.. of d_density_out and all of d_sh are copies (bit-exact);
/// column 0 is `g + d_sigma * exp(..)`, one product and one sum after the
/// `exp` of the forward test: 1e-5 relative to `|g| + |d_sigma exp(..)|`.
/// Run with and without d_sh; without it the d_sh buffer stays untouched.
/// With code columns only the row stride changes (they are not read here).
#[test]
fn backward_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(102);
    for glue in glues(&ctx) {
        let cfg = *glue.config();
        let (ns, nd, nc) = (
            cfg.n_sh as usize,
            cfg.n_density as usize,
            cfg.n_color_in() as usize,
        );
        for &n in &common::ODD_SIZES {
            let density = density_outputs(&mut rng, n, nd);
            let d_sigma = rng.vec(n, -1.0, 1.0);
            let d_color = rng.vec(n * nc, -1.0, 1.0);
            let want = field_glue_backward(&cfg, &density, &d_sigma, &d_color);
            let density_buf = ctx.buffer_from("density_out", &density).unwrap();
            let d_sigma_buf = ctx.buffer_from("d_sigma", &d_sigma).unwrap();
            let d_color_buf = ctx.buffer_from("d_color_in", &d_color).unwrap();
            for with_sh in [false, true] {
                let d_density_buf = nan_buffer(&ctx, "d_density_out", n * nd);
                let d_sh_buf = nan_buffer(&ctx, "d_sh", n * ns);
                let mut rec = ctx.recorder();
                glue.record_backward(
                    &mut rec,
                    &density_buf,
                    &d_sigma_buf,
                    &d_color_buf,
                    &d_density_buf,
                    with_sh.then_some(&d_sh_buf),
                    n as u32,
                )
                .unwrap();
                ctx.submit(rec).unwrap();
                let got = ctx.download::<f32>(&d_density_buf).unwrap();
                let d_sh = ctx.download::<f32>(&d_sh_buf).unwrap();
                let what = format!("{cfg:?} n {n} d_sh {with_sh}");
                for s in 0..n {
                    let row = s * nd;
                    let bound = 1e-5
                        * (d_color[s * nc + cfg.density_col() as usize].abs()
                            + (d_sigma[s] * cfg.activation.derivative(density[row])).abs());
                    assert!(
                        (got[row] - want.d_density_out[row]).abs() <= bound,
                        "{what}: d_density_out[{s}, 0] got {} want {}",
                        got[row],
                        want.d_density_out[row]
                    );
                    assert_eq!(
                        got[row + 1..row + nd],
                        want.d_density_out[row + 1..row + nd],
                        "{what}: d_density_out[{s}, 1..]"
                    );
                }
                if with_sh {
                    assert_eq!(d_sh, want.d_sh, "{what}: d_sh");
                } else {
                    assert!(d_sh.iter().all(|v| v.is_nan()), "{what}: d_sh was written");
                }
            }
        }
    }
    common::finish(ctx);
}

/// The oracle's backward against central differences of its forward, through
/// the scalar loss `sum w_sigma sigma + sum w_c color_in` (whose gradients
/// are `d_sigma = w_sigma`, `d_color_in = w_c`). Logits are kept at least 0.5
/// from the clamp at +-15 so no probe crosses it. Step 1e-2: the truncation
/// error of a central difference of exp is exp(x) eps^2 / 6, 1.7e-5 relative;
/// the f32 rounding of sigma (6e-8 relative) over the 2e-2 step adds about
/// 3e-6 relative; the loss is linear in every other input (exact up to f64
/// rounding). Tolerance: 1e-3 relative to each gradient, plus 1e-5 absolute.
/// trunc_exp is only differentiable in the usual sense inside the clamp (its
/// backward is a deliberate surrogate outside it), so its logits stay inside;
/// the clamped exp also gets logits beyond the clamp, where the gradient is 0.
#[test]
fn oracle_backward_matches_finite_differences() {
    let mut rng = Rng::new(103);
    // The second shape with 4 code columns (held fixed: their gradient is
    // the appearance backward's, tests/suite/appearance.rs).
    let shapes = [
        (16u32, 16u32, 0u32, ColorInputLayout::ShFirst),
        (3, 4, 4, ColorInputLayout::DensityFirst),
    ];
    for activation in [DensityActivation::TruncExp, DensityActivation::ClampedExp] {
        for &(n_sh, n_density, n_appearance, layout) in &shapes {
            let cfg = GlueConfig {
                n_sh,
                n_density,
                n_appearance,
                layout,
                activation,
            };
            let (ns, nd, nc) = (n_sh as usize, n_density as usize, cfg.n_color_in() as usize);
            let n = 24;
            let mut density = rng.vec(n * nd, -2.0, 2.0);
            for s in 0..n {
                let inside = activation == DensityActivation::TruncExp || s % 3 != 0;
                density[s * nd] = if inside {
                    rng.range(-14.5, 14.5)
                } else {
                    let m = rng.range(15.5, 25.0);
                    if s % 2 == 0 {
                        m
                    } else {
                        -m
                    }
                };
            }
            let sh = rng.vec(n * ns, -1.0, 1.0);
            let w_sigma = rng.vec(n, -1.0, 1.0);
            let w_color = rng.vec(n * nc, -1.0, 1.0);
            let codes = rng.vec(CODE_ROWS * n_appearance as usize, -1.0, 1.0);
            let sample_image: Vec<u32> = (0..n).map(|s| (s % CODE_ROWS) as u32).collect();
            let with_codes = (n_appearance > 0).then_some(GlueCodes {
                codes: &codes,
                sample_image: &sample_image,
            });
            let loss = |d: &[f32], h: &[f32]| {
                let f = field_glue_forward_with_codes(&cfg, d, h, with_codes);
                weighted_sum(&f.sigma, &w_sigma) + weighted_sum(&f.color_in, &w_color)
            };
            let grads = field_glue_backward(&cfg, &density, &w_sigma, &w_color);
            let all: Vec<usize> = (0..density.len()).collect();
            let numeric = central_difference(&density, &all, 1e-2, |d| loss(d, &sh));
            let check = |what: &str, analytic: &[f32], numeric: &[f64]| {
                for (i, (&a, &b)) in analytic.iter().zip(numeric).enumerate() {
                    let d = (a as f64 - b).abs();
                    assert!(
                        d <= 1e-3 * (a as f64).abs() + 1e-5,
                        "{cfg:?} {what}[{i}]: analytic {a} vs finite difference {b}"
                    );
                }
            };
            check("d_density_out", &grads.d_density_out, &numeric);
            let all: Vec<usize> = (0..sh.len()).collect();
            let numeric = central_difference(&sh, &all, 1e-2, |h| loss(&density, h));
            check("d_sh", &grads.d_sh, &numeric);
        }
    }
}

/// The clamp, on the device and in the oracle, at the ends and beyond:
/// trunc_exp's forward is the plain exp (e^20, e^50 finite; e^100 = +inf in
/// f32) while its derivative saturates at e^+-15; the clamped exp saturates
/// its forward and has derivative 0 strictly outside [-15, 15] and e^+-15 at
/// the ends. Expected values in f64, compared at 1e-5 relative (see the
/// forward test), plus 1e-37 absolute: e^-100 is an f32 denormal, which
/// llvmpipe flushes to zero.
#[test]
fn clamp_at_and_beyond_fifteen() {
    let ctx = common::context();
    let xs: [f32; 15] = [
        -100.0, -50.0, -20.0, -15.5, -15.0, -14.999, -3.0, 0.0, 3.0, 14.999, 15.0, 15.001, 20.0,
        50.0, 100.0,
    ];
    let n = xs.len();
    let c = DENSITY_CLAMP as f64;
    for activation in [DensityActivation::TruncExp, DensityActivation::ClampedExp] {
        let cfg = GlueConfig {
            n_sh: 1,
            n_density: 1,
            n_appearance: 0,
            layout: ColorInputLayout::ShFirst,
            activation,
        };
        let glue = FieldGlue::new(&ctx, cfg).unwrap();
        let (want_sigma, want_deriv): (Vec<f64>, Vec<f64>) = xs
            .iter()
            .map(|&x| {
                let x = x as f64;
                let inside = (-c..=c).contains(&x);
                match activation {
                    DensityActivation::TruncExp => (x.exp(), x.clamp(-c, c).exp()),
                    DensityActivation::ClampedExp => {
                        (x.clamp(-c, c).exp(), if inside { x.exp() } else { 0.0 })
                    }
                }
            })
            .unzip();
        let density_buf = ctx.buffer_from("density_out", &xs).unwrap();
        let sh_buf = ctx.buffer_from("sh", &vec![0.25f32; n]).unwrap();
        let sigma_buf = nan_buffer(&ctx, "sigma", n);
        let color_buf = nan_buffer(&ctx, "color_in", 2 * n);
        // d_sigma = 1 and d_color_in = 0: d_density_out is dsigma/dx itself.
        let d_sigma_buf = ctx.buffer_from("d_sigma", &vec![1.0f32; n]).unwrap();
        let d_color_buf = ctx.buffer_from("d_color_in", &vec![0.0f32; 2 * n]).unwrap();
        let d_density_buf = nan_buffer(&ctx, "d_density_out", n);
        let mut rec = ctx.recorder();
        glue.record_forward(
            &mut rec,
            &density_buf,
            &sh_buf,
            &sigma_buf,
            &color_buf,
            None,
            n as u32,
        )
        .unwrap();
        glue.record_backward(
            &mut rec,
            &density_buf,
            &d_sigma_buf,
            &d_color_buf,
            &d_density_buf,
            None,
            n as u32,
        )
        .unwrap();
        ctx.submit(rec).unwrap();
        let dev_sigma = ctx.download::<f32>(&sigma_buf).unwrap();
        let dev_deriv = ctx.download::<f32>(&d_density_buf).unwrap();
        let oracle_sigma = field_glue_forward(&cfg, &xs, &vec![0.25f32; n]).sigma;
        let oracle_deriv =
            field_glue_backward(&cfg, &xs, &vec![1.0; n], &vec![0.0; 2 * n]).d_density_out;
        for i in 0..n {
            for (who, sigma, deriv) in [
                ("device", dev_sigma[i], dev_deriv[i]),
                ("oracle", oracle_sigma[i], oracle_deriv[i]),
            ] {
                let close = |got: f32, want: f64| {
                    let want32 = want as f32; // +inf where f32 overflows
                    got == want32 || ((got as f64 - want).abs() <= 1e-5 * want.abs() + 1e-37)
                };
                assert!(
                    close(sigma, want_sigma[i]),
                    "{activation:?} {who}: sigma({}) = {sigma}, want {}",
                    xs[i],
                    want_sigma[i]
                );
                assert!(
                    close(deriv, want_deriv[i]),
                    "{activation:?} {who}: dsigma/dx({}) = {deriv}, want {}",
                    xs[i],
                    want_deriv[i]
                );
            }
        }
    }
    common::finish(ctx);
}

/// Widths outside 1..=64 (codes: 0..=64), lane kernels for code widths
/// that are not multiples of 4, codes missing or unexpected, and undersized
/// buffers are refused.
#[test]
fn refuses_bad_arguments() {
    let ctx = common::context();
    for (n_sh, n_density, n_appearance) in [
        (0, 16, 0),
        (16, 0, 0),
        (65, 16, 0),
        (16, 65, 0),
        (16, 16, 65),
    ] {
        let cfg = GlueConfig {
            n_sh,
            n_density,
            n_appearance,
            ..GlueConfig::default()
        };
        assert!(
            FieldGlue::new(&ctx, cfg).is_err(),
            "{n_sh} {n_density} {n_appearance}"
        );
    }
    let odd_codes = GlueConfig {
        n_appearance: 6,
        ..GlueConfig::default()
    };
    assert!(!FieldGlue::lane_supported(&ctx, &odd_codes));
    assert!(FieldGlue::with_lane_kernels(&ctx, odd_codes, true).is_err());
    let glue = FieldGlue::new(&ctx, GlueConfig::default()).unwrap();
    let small = ctx.create_buffer("small", 4 * 16 * 9).unwrap();
    let big = ctx.create_buffer("big", 4 * 32 * 10).unwrap();
    let mut rec = ctx.recorder();
    // 10 samples, density_out holds 9.
    assert!(glue
        .record_forward(&mut rec, &small, &big, &big, &big, None, 10)
        .is_err());
    // Codes given to a glue without code columns.
    let codes = CodeBuffers {
        sample_image: &big,
        codes: &big,
    };
    assert!(glue
        .record_forward(&mut rec, &big, &big, &big, &big, Some(codes), 10)
        .is_err());
    assert!(glue
        .record_backward(&mut rec, &big, &big, &big, &small, None, 10)
        .is_err());
    assert!(glue
        .record_backward(&mut rec, &big, &big, &big, &big, Some(&small), 10)
        .is_err());
    assert_eq!(rec.barrier_count(), 0);
    drop(rec);
    // Codes missing for a glue with code columns (no pipeline compiles: the
    // call fails before recording).
    let glue_codes = FieldGlue::with_lane_kernels(
        &ctx,
        GlueConfig {
            n_appearance: 8,
            ..GlueConfig::default()
        },
        false,
    )
    .unwrap();
    let mut rec = ctx.recorder();
    let err = glue_codes
        .record_forward(&mut rec, &big, &big, &big, &big, None, 10)
        .unwrap_err()
        .to_string();
    assert!(err.contains("code columns"), "{err}");
    drop(rec);
    drop((small, big, glue, glue_codes));
    common::finish(ctx);
}
