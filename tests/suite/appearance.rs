//! Per-image appearance codes: the expand (glsl/appearance_expand.comp) and
//! the codes' gradient (glsl/appearance_backward*.comp, float atomics and
//! compare-and-swap) against their oracle (src/oracle/appearance.rs), the
//! oracle chain's code gradient against central finite differences, and the
//! fused renderer's refusal. The glue's code columns: tests/suite/field_glue.rs.

use crate::common;

use vknerf::kernels::appearance::{AppearanceKernels, CodeGradVariant};
use vknerf::kernels::field_glue::{ColorInputLayout, GlueConfig};
use vknerf::kernels::render_fused::check_supported;
use vknerf::nerf::config::ModelConfig;
use vknerf::oracle::appearance::{appearance_backward, appearance_expand, refresh_mean_code};
use vknerf::oracle::field_glue::{field_glue_forward_with_codes, GlueCodes};
use vknerf::oracle::gradcheck::central_difference;
use vknerf::rng::Rng;
use vknerf::vk::Context;

/// Training images in these tests (the code table has one more row).
const IMAGES: u32 = 11;

/// A marcher-like batch: `rays` `[R, 2]` (offset, count) packed in ray order
/// with 0 to 12 samples each (a fifth of the rays none), `pixel` `[R, 2]`
/// (image below `images`, pixel); returns them and the sample count.
fn batch(rng: &mut Rng, n_rays: usize, images: u32) -> (Vec<u32>, Vec<u32>, usize) {
    let mut rays = Vec::with_capacity(2 * n_rays);
    let mut pixel = Vec::with_capacity(2 * n_rays);
    let mut offset = 0u32;
    for _ in 0..n_rays {
        let count = if rng.below(5) == 0 { 0 } else { rng.below(13) };
        rays.extend([offset, count]);
        pixel.extend([rng.below(images), rng.below(1 << 20)]);
        offset += count;
    }
    (rays, pixel, offset as usize)
}

/// The glue shapes: Instant-NGP's (16 SH | 16 density | 16 code columns:
/// the backward reads whole quads) and an odd one (9 | 5 | 8: the code
/// starts at column 14, read one float at a time).
fn shapes() -> [GlueConfig; 2] {
    [
        GlueConfig {
            n_appearance: 16,
            ..GlueConfig::default()
        },
        GlueConfig {
            n_sh: 9,
            n_density: 5,
            n_appearance: 8,
            layout: ColorInputLayout::DensityFirst,
            ..GlueConfig::default()
        },
    ]
}

/// The variants this device runs: compare-and-swap always, float atomics
/// where it has them (lavapipe does).
fn variants(ctx: &Context) -> Vec<CodeGradVariant> {
    let mut v = vec![CodeGradVariant::CompareSwap];
    if ctx.info().float_atomic_add {
        v.insert(0, CodeGradVariant::FloatAtomic);
    }
    assert_eq!(CodeGradVariant::for_device(ctx), v[0]);
    v
}

/// Exact: each ray's samples get its image, the samples of rays beyond
/// `n_samples` (cut at a third from the end in the second run of each size)
/// and the slots past the last sample keep their sentinel.
#[test]
fn expand_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(201);
    let kernels = AppearanceKernels::new(&ctx, &shapes()[0]).unwrap();
    for &n_rays in &common::ODD_SIZES {
        let (rays, pixel, total) = batch(&mut rng, n_rays, IMAGES);
        for cut in [false, true] {
            let n_samples = if cut { total - total / 3 } else { total };
            if n_samples == 0 {
                continue;
            }
            let mut want = vec![u32::MAX; n_samples + 5];
            appearance_expand(&rays, &pixel, n_rays, &mut want[..n_samples]);
            let rays_buf = ctx.buffer_from("rays", &rays).unwrap();
            let pixel_buf = ctx.buffer_from("pixel", &pixel).unwrap();
            let out = ctx
                .buffer_from("sample_image", &vec![u32::MAX; n_samples + 5])
                .unwrap();
            let mut rec = ctx.recorder();
            kernels
                .record_expand(
                    &mut rec,
                    &rays_buf,
                    &pixel_buf,
                    &out,
                    n_rays as u32,
                    n_samples as u32,
                )
                .unwrap();
            ctx.submit(rec).unwrap();
            let got: Vec<u32> = ctx.download(&out).unwrap();
            assert_eq!(got, want, "{n_rays} rays, {n_samples} of {total} samples");
        }
    }
    drop(kernels);
    common::finish(ctx);
}

/// Each ray's sums are the oracle's to the bit (one loop in sample order,
/// as the oracle); the adds of the rays of one image run in another order
/// (atomics), so each element is held to 1e-5 of the sum of the absolute
/// values added into it (`bound`): each add rounds by at most 2^-24 of a
/// partial sum, itself at most `bound`, and with random signs these
/// roundings partly cancel, so two orders of m adds differ by far less than
/// the worst case m 2^-24 `bound` (m up to 70001 / 11 = 6400 rays here;
/// lavapipe: at most 5e-8 `bound`).
/// `d_codes` starts random (the kernel adds); one batch sends every ray to
/// one image (all lanes of every subgroup on the same addresses).
#[test]
fn backward_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(202);
    for cfg in shapes() {
        let (na, nc) = (cfg.n_appearance as usize, cfg.n_color_in() as usize);
        let rows = (IMAGES as usize + 1) * na;
        for variant in variants(&ctx) {
            let kernels = AppearanceKernels::with_variant(&ctx, &cfg, variant).unwrap();
            assert_eq!(kernels.variant(), variant);
            for (i, &n_rays) in common::ODD_SIZES.iter().chain(&[1000]).enumerate() {
                let (rays, mut pixel, total) = batch(&mut rng, n_rays, IMAGES);
                if i == common::ODD_SIZES.len() {
                    for r in 0..n_rays {
                        pixel[2 * r] = 3;
                    }
                }
                let n_samples = total.max(1);
                let d_color = rng.vec(n_samples * nc, -1.0, 1.0);
                let init = rng.vec(rows, -1.0, 1.0);
                let mut want = init.clone();
                appearance_backward(&cfg, &rays, &pixel, n_rays, &d_color, n_samples, &mut want);
                let abs: Vec<f32> = d_color.iter().map(|v| v.abs()).collect();
                let mut bound: Vec<f32> = init.iter().map(|v| v.abs()).collect();
                appearance_backward(&cfg, &rays, &pixel, n_rays, &abs, n_samples, &mut bound);
                let rays_buf = ctx.buffer_from("rays", &rays).unwrap();
                let pixel_buf = ctx.buffer_from("pixel", &pixel).unwrap();
                let d_color_buf = ctx.buffer_from("d_color_in", &d_color).unwrap();
                let d_codes = ctx.buffer_from("d_codes", &init).unwrap();
                let mut rec = ctx.recorder();
                kernels
                    .record_backward(
                        &mut rec,
                        &rays_buf,
                        &pixel_buf,
                        &d_color_buf,
                        &d_codes,
                        n_rays as u32,
                        n_samples as u32,
                    )
                    .unwrap();
                ctx.submit(rec).unwrap();
                let got: Vec<f32> = ctx.download(&d_codes).unwrap();
                let mut worst = 0f32;
                for (j, ((&g, &w), &b)) in got.iter().zip(&want).zip(&bound).enumerate() {
                    let err = (g - w).abs();
                    worst = worst.max(err / b.max(f32::MIN_POSITIVE));
                    assert!(
                        err <= 1e-5 * b,
                        "{cfg:?} {variant:?} {n_rays} rays: d_codes[{j}] got {g}, want {w} \
                         (bound {b})"
                    );
                }
                eprintln!("{variant:?} na {na} {n_rays} rays: worst error / bound {worst:e}");
            }
        }
    }
    common::finish(ctx);
}

/// The oracle chain expand -> glue forward -> loss and its backward (the
/// loss's gradient of `color_in` -> appearance backward) against central
/// differences of the loss in every code, the mean row included (its
/// gradient is 0: no training sample reads it). Loss `sum w sin(color_in)`
/// (smooth, not linear, so the probes see a changing gradient), in f64; the
/// codes enter color_in as exact copies, so the only errors are the
/// truncation of the central difference, |sin'''| eps^2 / 6 <= 1.7e-5 per
/// term at eps = 1e-2 (about 40 samples per code here: under 1e-3), and
/// f64 rounding. Tolerance 1e-3 relative plus 1e-3 absolute.
#[test]
fn oracle_code_gradient_matches_finite_differences() {
    let mut rng = Rng::new(203);
    let images = 5u32;
    for cfg in [
        GlueConfig {
            n_sh: 3,
            n_density: 4,
            n_appearance: 4,
            ..GlueConfig::default()
        },
        shapes()[1],
    ] {
        let (ns, nd, na, nc) = (
            cfg.n_sh as usize,
            cfg.n_density as usize,
            cfg.n_appearance as usize,
            cfg.n_color_in() as usize,
        );
        let n_rays = 40;
        let (rays, pixel, n) = batch(&mut rng, n_rays, images);
        let mut sample_image = vec![u32::MAX; n];
        appearance_expand(&rays, &pixel, n_rays, &mut sample_image);
        assert!(sample_image.iter().all(|&i| i < images));
        let density = rng.vec(n * nd, -2.0, 2.0);
        let sh = rng.vec(n * ns, -1.0, 1.0);
        let w = rng.vec(n * nc, -1.0, 1.0);
        let codes = rng.vec((images as usize + 1) * na, -1.5, 1.5);
        let forward = |codes: &[f32]| {
            let with = GlueCodes {
                codes,
                sample_image: &sample_image,
            };
            field_glue_forward_with_codes(&cfg, &density, &sh, Some(with)).color_in
        };
        let loss = |codes: &[f32]| -> f64 {
            forward(codes)
                .iter()
                .zip(&w)
                .map(|(&c, &w)| w as f64 * (c as f64).sin())
                .sum()
        };
        let d_color: Vec<f32> = forward(&codes)
            .iter()
            .zip(&w)
            .map(|(&c, &w)| (w as f64 * (c as f64).cos()) as f32)
            .collect();
        let mut analytic = vec![0.0; codes.len()];
        appearance_backward(&cfg, &rays, &pixel, n_rays, &d_color, n, &mut analytic);
        let all: Vec<usize> = (0..codes.len()).collect();
        let numeric = central_difference(&codes, &all, 1e-2, loss);
        for (i, (&a, &b)) in analytic.iter().zip(&numeric).enumerate() {
            assert!(
                (a as f64 - b).abs() <= 1e-3 * b.abs() + 1e-3,
                "{cfg:?} d_codes[{i}]: analytic {a} vs finite difference {b}"
            );
        }
        assert!(analytic[images as usize * na..].iter().all(|&g| g == 0.0));
    }
}

/// The mean row is the mean of the image rows.
#[test]
fn mean_code_is_the_mean_of_the_image_codes() {
    let mut codes = vec![1.0, -2.0, 3.0, 0.0, 5.0, 4.0, 9.0, 9.0, 9.0];
    refresh_mean_code(&mut codes, 3);
    assert_eq!(&codes[6..], &[0.5, 1.5, 3.5]);
    assert_eq!(&codes[..6], &[1.0, -2.0, 3.0, 0.0, 5.0, 4.0]);
}

/// A model with codes is refused by the fused renderer with a message that
/// says what to do; without codes the same model is accepted.
#[test]
fn fused_renderer_refuses_models_with_codes() {
    let cfg = ModelConfig::demo();
    check_supported(&cfg).unwrap();
    let err = check_supported(&cfg.clone().with_appearance(16, 20)).unwrap_err();
    assert!(
        err.contains("appearance") && err.contains("staged"),
        "{err}"
    );
}

/// Code widths and rows the kernels cannot take are refused.
#[test]
fn refuses_bad_arguments() {
    let ctx = common::context();
    for n_appearance in [0, 36] {
        let cfg = GlueConfig {
            n_appearance,
            ..GlueConfig::default()
        };
        assert!(
            AppearanceKernels::new(&ctx, &cfg).is_err(),
            "{n_appearance}"
        );
    }
    let kernels = AppearanceKernels::new(&ctx, &shapes()[0]).unwrap();
    let small = ctx.create_buffer("small", 8 * 9).unwrap();
    let big = ctx.create_buffer("big", 4 * 48 * 100).unwrap();
    let mut rec = ctx.recorder();
    // 10 rays, rays holds 9.
    assert!(kernels
        .record_expand(&mut rec, &small, &big, &big, 10, 10)
        .is_err());
    // d_color_in for 100 samples of 48 columns, 101 asked.
    assert!(kernels
        .record_backward(&mut rec, &big, &big, &big, &big, 10, 101)
        .is_err());
    assert_eq!(rec.barrier_count(), 0);
    drop(rec);
    drop((small, big, kernels));
    common::finish(ctx);
}
