//! The dense field's wiring for Mip-NeRF (src/nerf/dense_field.rs), under
//! validation: the integrated positional encoding reads each sample's
//! Gaussian, and a second backward through the same network adds to the
//! gradients (the `mip_nerf` preset's one network for both passes).
//!
//! Tolerances. At zero variance the integrated encoding is NeRF's
//! positional encoding (without the identity) to 3 ulps
//! (tests/suite/ipe_encode.rs), so the two fields' outputs, through the same
//! networks, agree to 1e-5 (f32 through three small layers of sums of
//! values of order 1). Gradients are sums over samples, reduced in an order
//! that may differ between two dispatches: two accumulated passes must
//! equal twice one to 1e-4 of the gradient's largest magnitude.

use crate::common;

use vknerf::nerf::config::{DenseModelConfig, DenseShape, ModelConfig, PositionEncoding};
use vknerf::nerf::dense_field::DenseField;
use vknerf::oracle::fourier_encode::FourierConfig;
use vknerf::rng::Rng;
use vknerf::vk::{Buffer, Context};

const SHAPE: DenseShape = DenseShape {
    width: 32,
    depth: 3,
    color_width: 16,
    coarse_samples: 8,
    fine_samples: 8,
    rays_per_batch: 16,
};

/// Samples: odd, so the last workgroup is partial.
const N: u32 = 1001;

fn mip_dense() -> DenseModelConfig {
    ModelConfig::mip_nerf_with(SHAPE).dense.unwrap()
}

/// Random positions in the box's `[0, 1]^3` and unit directions.
fn samples(ctx: &Context, rng: &mut Rng) -> (Buffer, Buffer) {
    let positions = ctx
        .buffer_from("positions", &rng.vec(3 * N as usize, 0.0, 1.0))
        .unwrap();
    let dirs = ctx
        .buffer_from("dirs", &rng.unit_vectors(N as usize))
        .unwrap();
    (positions, dirs)
}

/// `(sigma, rgb)` of `field` at the samples, with variances `var`.
fn forward(
    ctx: &Context,
    field: &DenseField,
    positions: &Buffer,
    var: Option<&Buffer>,
    dirs: &Buffer,
) -> (Vec<f32>, Vec<f32>) {
    let mut rec = ctx.recorder();
    field
        .record_forward(&mut rec, positions, var, dirs, N)
        .unwrap();
    ctx.submit(rec).unwrap();
    let n = N as usize;
    let sigma: Vec<f32> = ctx.download(&field.scratch.sigma).unwrap();
    let rgb: Vec<f32> = ctx.download(&field.scratch.rgb).unwrap();
    (sigma[..n].to_vec(), rgb[..3 * n].to_vec())
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn integrated_encoding_at_zero_variance_is_the_positional_one() {
    let ctx = common::context();
    let mut rng = Rng::new(5);
    let ipe = mip_dense();
    // The same network on NeRF's encoding of the same 16 octaves.
    let pe = DenseModelConfig {
        position_encoding: PositionEncoding::Fourier(FourierConfig::positional(3, 16, false)),
        ..ipe.clone()
    };
    let ipe_field = DenseField::new(&ctx, &ipe, N, 3).unwrap();
    let pe_field = DenseField::new(&ctx, &pe, N, 3).unwrap();
    assert!(ipe_field.needs_variance() && !pe_field.needs_variance());
    let (positions, dirs) = samples(&ctx, &mut rng);
    let zero = ctx
        .buffer_from("zero var", &vec![0f32; 3 * N as usize])
        .unwrap();
    let (s_ipe, c_ipe) = forward(&ctx, &ipe_field, &positions, Some(&zero), &dirs);
    let (s_pe, c_pe) = forward(&ctx, &pe_field, &positions, None, &dirs);
    let (ds, dc) = (max_abs_diff(&s_ipe, &s_pe), max_abs_diff(&c_ipe, &c_pe));
    let scale = s_pe.iter().fold(1f32, |m, v| m.max(v.abs()));
    assert!(
        ds <= 1e-5 * scale && dc <= 1e-5,
        "zero variance: sigma differs by {ds} (scale {scale}), rgb by {dc}"
    );
    // A footprint wide against the finer octaves (standard deviation 0.1
    // of the box: exp(-(2^k pi)^2 0.01 / 2) < 0.01 from k = 2 on) changes
    // the field's input, so its output.
    let wide = ctx
        .buffer_from("wide var", &vec![0.01f32; 3 * N as usize])
        .unwrap();
    let (s_wide, c_wide) = forward(&ctx, &ipe_field, &positions, Some(&wide), &dirs);
    let moved = max_abs_diff(&s_wide, &s_ipe).max(max_abs_diff(&c_wide, &c_ipe));
    assert!(
        moved > 1e-3,
        "the variance changed the outputs by {moved} only"
    );
    // The integrated encoding cannot run without the variances.
    let mut rec = ctx.recorder();
    let err = ipe_field
        .record_forward(&mut rec, &positions, None, &dirs, N)
        .unwrap_err()
        .to_string();
    assert!(err.contains("variance"), "{err}");
    drop(rec);
    drop((ipe_field, pe_field, positions, dirs, zero, wide));
    common::finish(ctx);
}

#[test]
fn accumulating_backward_adds_to_the_gradients() {
    let ctx = common::context();
    let mut rng = Rng::new(6);
    let field = DenseField::new(&ctx, &mip_dense(), N, 4).unwrap();
    let (positions, dirs) = samples(&ctx, &mut rng);
    let var = ctx
        .buffer_from("var", &rng.vec(3 * N as usize, 0.0, 1e-4))
        .unwrap();
    let mut rec = ctx.recorder();
    field
        .record_forward(&mut rec, &positions, Some(&var), &dirs, N)
        .unwrap();
    ctx.submit(rec).unwrap();
    let s = &field.scratch;
    ctx.upload(&s.d_sigma, &rng.vec(N as usize, -1.0, 1.0))
        .unwrap();
    ctx.upload(&s.d_rgb, &rng.vec(3 * N as usize, -1.0, 1.0))
        .unwrap();
    let backward = |accumulate: bool| -> Vec<f32> {
        let mut rec = ctx.recorder();
        field
            .record_backward(&mut rec, &positions, N, accumulate)
            .unwrap();
        ctx.submit(rec).unwrap();
        let mut g: Vec<f32> = ctx.download(&field.trunk_params.grads).unwrap();
        g.extend(ctx.download::<f32>(&field.color_params.grads).unwrap());
        g
    };
    let once = backward(false);
    let twice = backward(true);
    let again = backward(false);
    let scale = once.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.0, "no gradient at all");
    let doubled: Vec<f32> = once.iter().map(|v| 2.0 * v).collect();
    let d2 = max_abs_diff(&twice, &doubled);
    assert!(
        d2 <= 1e-4 * scale,
        "an accumulated second pass is off twice the first by {d2} (scale {scale})"
    );
    let d1 = max_abs_diff(&again, &once);
    assert!(
        d1 <= 1e-4 * scale,
        "a backward without accumulate does not start from zero: off by {d1}"
    );
    drop((field, positions, dirs, var));
    common::finish(ctx);
}
