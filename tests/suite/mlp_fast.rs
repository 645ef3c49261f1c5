//! The generated MLP kernels (src/kernels/mlp_fast.rs, src/codegen/mlp.rs)
//! against the oracle (src/oracle/mlp.rs): forward output, d_input and d_weights,
//! both weight-gradient variants, at batch sizes that are not multiples of the
//! workgroup size and span many workgroups.

use crate::common;

use vknerf::codegen::compile::compile_glsl;
use vknerf::codegen::mlp::{GradVariant, Layout};
use vknerf::compare::compare;
use vknerf::kernels::mlp_fast::{GeneratedMlp, GradTuning, MlpBuffers};
use vknerf::kernels::BatchLayout;
use vknerf::oracle::mlp::{self as oracle, MlpConfig, OutputActivation};
use vknerf::rng::Rng;

const BATCHES: [usize; 4] = [1, 37, 1000, 20001];

/// Forward: the kernel does the oracle's multiply-adds in the oracle's order
/// (acc = w0 x0, then acc += w x for each input in order), so on lavapipe (no FMA
/// contraction) it is exact; a GPU may contract to FMA or compute exp and the
/// sigmoid's division to a few ulps: relative 1e-5 of the output's magnitude.
const FWD_TOL: f64 = 1e-5;
/// d_input: the same sums as the oracle in the same order, through one more
/// chain of layers: relative 1e-5 of the magnitude.
const DX_TOL: f64 = 1e-5;
/// d_weights: the oracle sums in f64; the kernel sums each lane's samples in f32
/// (up to ~n/8/groups terms), then a tree over 8 lanes, then across workgroups
/// (atomics: in any order). The f32 error grows like (terms) x 2^-24 of the sum of
/// |terms|, which for these inputs stays below 1e-4 of the largest gradient.
const DW_TOL: f64 = 1e-4;

fn check_shape(cfg: MlpConfig, seed: u64, fused: bool) {
    check_shape_with(cfg, seed, fused, None);
}

/// [`check_shape`] with the forward kernels generated in `layout` (`None`:
/// the device's default).
fn check_shape_with(cfg: MlpConfig, seed: u64, fused: bool, layout: Option<Layout>) {
    check_shape_input(cfg, seed, fused, layout, BatchLayout::Rows);
}

/// [`check_shape_with`], the kernels reading the input in `input` layout.
fn check_shape_input(
    cfg: MlpConfig,
    seed: u64,
    fused: bool,
    layout: Option<Layout>,
    input: BatchLayout,
) {
    let ctx = common::context();
    let base = GradTuning::for_device(&ctx);
    let tuning = GradTuning {
        fused,
        layout: layout.unwrap_or(base.layout),
        ..base
    };
    let mut mlp = GeneratedMlp::with_input_layout(&ctx, &cfg, tuning, input).unwrap();
    assert_eq!(mlp.input_layout(), input);
    mlp.reserve(&ctx, *BATCHES.iter().max().unwrap() as u32)
        .unwrap();
    let mut variants = vec![GradVariant::Partials];
    if ctx.info().float_atomic_add {
        variants.push(GradVariant::Atomic);
    } else {
        assert!(mlp.set_grad_variant(GradVariant::Atomic).is_err());
    }
    let mut rng = Rng::new(seed);
    let weights = cfg.init_params(&mut rng);
    let w_buf = ctx.buffer_from("weights", &weights).unwrap();
    let (ni, no) = (cfg.n_input as usize, cfg.n_output as usize);
    for &n in &BATCHES {
        let x = rng.vec(n * ni, -1.0, 1.0);
        let dy = rng.vec(n * no, -1.0, 1.0);
        let (want_y, want_a) = oracle::mlp_forward(&cfg, &weights, &x, n);
        let (want_dx, want_dw) = oracle::mlp_backward(&cfg, &weights, &x, &want_a, &want_y, &dy, n);
        let x_buf = ctx
            .buffer_from("input", &input.from_rows(&x, n, ni))
            .unwrap();
        let dy_buf = ctx.buffer_from("d_output", &dy).unwrap();
        let y_buf = ctx.create_buffer("output", (n * no * 4) as u64).unwrap();
        let y2_buf = ctx
            .create_buffer("output (inference)", (n * no * 4) as u64)
            .unwrap();
        let a_buf = ctx
            .create_buffer("activations", (cfg.activations_len(n) * 4) as u64)
            .unwrap();
        let dx_buf = ctx.create_buffer("d_input", (n * ni * 4) as u64).unwrap();
        let dw_buf = ctx
            .create_buffer("d_weights", (weights.len() * 4) as u64)
            .unwrap();
        for &variant in &variants {
            mlp.set_grad_variant(variant).unwrap();
            let mut rec = ctx.recorder();
            rec.fill(&dw_buf, 0);
            rec.fill(&dx_buf, 0x7fc0_0000); // NaN: every element must be overwritten
            mlp.record_forward(&mut rec, &x_buf, &w_buf, &y_buf, Some(&a_buf), n as u32)
                .unwrap();
            mlp.record_forward(&mut rec, &x_buf, &w_buf, &y2_buf, None, n as u32)
                .unwrap();
            mlp.record_backward(
                &mut rec, &x_buf, &w_buf, &a_buf, &y_buf, &dy_buf, &dx_buf, &dw_buf, n as u32,
            )
            .unwrap();
            ctx.submit(rec).unwrap();
            let what = format!("{cfg:?} n={n} {variant:?}");
            let got = |b| ctx.download::<f32>(b).unwrap();
            let e = compare(&got(&y_buf), &want_y);
            assert!(e.within(0.0, FWD_TOL), "{what} output: {e}");
            let e = compare(&got(&y2_buf), &want_y);
            assert!(e.within(0.0, FWD_TOL), "{what} inference output: {e}");
            let e = compare(&got(&a_buf), &want_a);
            assert!(e.within(0.0, FWD_TOL), "{what} activations: {e}");
            let e = compare(&got(&dx_buf), &want_dx);
            assert!(e.within(0.0, DX_TOL), "{what} d_input: {e}");
            let e = compare(&got(&dw_buf), &want_dw);
            assert!(e.within(0.0, DW_TOL), "{what} d_weights: {e}");
        }
        // d_weights accumulates: a second backward pass doubles it.
        let mut rec = ctx.recorder();
        mlp.record_backward(
            &mut rec, &x_buf, &w_buf, &a_buf, &y_buf, &dy_buf, &dx_buf, &dw_buf, n as u32,
        )
        .unwrap();
        ctx.submit(rec).unwrap();
        let twice: Vec<f32> = want_dw.iter().map(|v| 2.0 * v).collect();
        let e = compare(&ctx.download::<f32>(&dw_buf).unwrap(), &twice);
        assert!(
            e.within(0.0, DW_TOL),
            "{cfg:?} n={n}: accumulated d_weights: {e}"
        );
    }
    drop(mlp);
    drop(w_buf);
    common::finish(ctx);
}

#[test]
fn sigmoid_8_16x2_4() {
    check_shape(
        MlpConfig::new(8, 16, 2, 4, OutputActivation::Sigmoid),
        1,
        false,
    );
}

#[test]
fn none_16_32x1_16() {
    check_shape(
        MlpConfig::new(16, 32, 1, 16, OutputActivation::None),
        2,
        false,
    );
}

#[test]
fn exponential_4_16x1_3() {
    check_shape(
        MlpConfig::new(4, 16, 1, 3, OutputActivation::Exponential),
        3,
        false,
    );
}

/// Every forward layout computes the same sums in the same order: the plain
/// one (GPUs), lavapipe's default for deep networks (two samples per lane,
/// the output activations tied across samples), and three samples per lane
/// with 5 outputs per chunk (remainder chunks, batches that are not a
/// multiple of the samples per lane) with and without based weights (the
/// lavapipe default for one hidden layer, one sample per lane with based
/// weights, is what the tests above use on lavapipe).
#[test]
fn layouts_sigmoid_8_16x2_4() {
    let cfg = MlpConfig::new(8, 16, 2, 4, OutputActivation::Sigmoid);
    check_shape_with(cfg, 7, false, Some(Layout::PLAIN));
    // The lavapipe default for networks of 2+ hidden layers (tied sigmoid outputs).
    check_shape_with(cfg, 11, false, Some(Layout::CPU_DEEP));
    for based_weights in [false, true] {
        let layout = Layout {
            samples_per_lane: 3,
            chunk: 5,
            based_weights,
        };
        check_shape_with(cfg, 8, false, Some(layout));
    }
}

/// The input in quads (what the lane-per-sample hash encoding writes for the
/// density network): forward, inference, split and fused backward read it so.
#[test]
fn quads_input_sigmoid_8_16x2_4() {
    let cfg = MlpConfig::new(8, 16, 2, 4, OutputActivation::Sigmoid);
    for fused in [false, true] {
        check_shape_input(cfg, 9, fused, None, BatchLayout::Quads);
    }
    // Three samples per lane: each sample's row expression in the quad index.
    let layout = Layout {
        samples_per_lane: 3,
        chunk: 5,
        based_weights: true,
    };
    check_shape_input(cfg, 10, false, Some(layout), BatchLayout::Quads);
    // An input width that is not a multiple of 4 cannot be in quads.
    let ctx = common::context();
    let odd = MlpConfig::new(3, 16, 1, 1, OutputActivation::None);
    let err = GeneratedMlp::with_input_layout(
        &ctx,
        &odd,
        GradTuning::for_device(&ctx),
        BatchLayout::Quads,
    )
    .unwrap_err();
    assert!(err.to_string().contains("multiple of 4"), "{err}");
    common::finish(ctx);
}

/// The fused backward (one kernel: data and weight gradients, weights preloaded
/// before the sample loop), the alternative to the default split one.
#[test]
fn fused_sigmoid_8_16x2_4() {
    check_shape(
        MlpConfig::new(8, 16, 2, 4, OutputActivation::Sigmoid),
        5,
        true,
    );
}

#[test]
fn fused_exponential_4_16x1_3() {
    check_shape(
        MlpConfig::new(4, 16, 1, 3, OutputActivation::Exponential),
        6,
        true,
    );
}

/// Odd widths (input 3, output 1: scalar loads and stores) and weight blocks
/// split by rows across several weight-gradient kernels, with 1 sample per
/// loop iteration of the weight gradient (the GPU default) and 3 (not a
/// divisor of the lavapipe default's 4, nor of the batch).
#[test]
fn split_blocks_3_16x1_1() {
    for unroll in [1, 3] {
        split_blocks_case(unroll);
    }
}

fn split_blocks_case(unroll: usize) {
    let cfg = MlpConfig::new(3, 16, 1, 1, OutputActivation::None);
    let ctx = common::context();
    let tuning = GradTuning {
        max_weights_per_kernel: 64,
        min_samples_per_lane: 4,
        max_groups: 16,
        unroll,
        fused: false,
        layout: GradTuning::for_device(&ctx).layout,
    };
    let mut mlp = GeneratedMlp::with_tuning(&ctx, &cfg, tuning).unwrap();
    mlp.reserve(&ctx, 1000).unwrap();
    mlp.set_grad_variant(GradVariant::Partials).unwrap();
    let mut rng = Rng::new(4);
    let weights = cfg.init_params(&mut rng);
    let n = 999;
    let x = rng.vec(n * 3, -1.0, 1.0);
    let dy = rng.vec(n, -1.0, 1.0);
    let (want_y, want_a) = oracle::mlp_forward(&cfg, &weights, &x, n);
    let (want_dx, want_dw) = oracle::mlp_backward(&cfg, &weights, &x, &want_a, &want_y, &dy, n);
    let bufs = (
        ctx.buffer_from("weights", &weights).unwrap(),
        ctx.buffer_from("input", &x).unwrap(),
        ctx.buffer_from("d_output", &dy).unwrap(),
        ctx.create_buffer("output", (n * 4) as u64).unwrap(),
        ctx.create_buffer("activations", (cfg.activations_len(n) * 4) as u64)
            .unwrap(),
        ctx.create_buffer("d_input", (n * 12) as u64).unwrap(),
        ctx.create_buffer("d_weights", (weights.len() * 4) as u64)
            .unwrap(),
    );
    let (w, xb, dyb, y, a, dx, dw) = (
        &bufs.0, &bufs.1, &bufs.2, &bufs.3, &bufs.4, &bufs.5, &bufs.6,
    );
    let mut rec = ctx.recorder();
    mlp.record_forward(&mut rec, xb, w, y, Some(a), n as u32)
        .unwrap();
    mlp.record_backward(&mut rec, xb, w, a, y, dyb, dx, dw, n as u32)
        .unwrap();
    ctx.submit(rec).unwrap();
    let e = compare(&ctx.download::<f32>(y).unwrap(), &want_y);
    assert!(e.within(0.0, FWD_TOL), "output: {e}");
    let e = compare(&ctx.download::<f32>(dx).unwrap(), &want_dx);
    assert!(e.within(0.0, DX_TOL), "d_input: {e}");
    let e = compare(&ctx.download::<f32>(dw).unwrap(), &want_dw);
    assert!(e.within(0.0, DW_TOL), "d_weights (unroll {unroll}): {e}");
    drop((mlp, bufs));
    common::finish(ctx);
}

/// The SPIR-V cache: a second compile of the same source comes from memory.
#[test]
fn spirv_is_cached() {
    let src = vknerf::codegen::mlp::generate_sum_partials();
    let (a, _, _) = compile_glsl("sum", &src).unwrap();
    let (b, how, ms) = compile_glsl("sum", &src).unwrap();
    assert_eq!(a, b);
    assert_eq!(how, "memory");
    assert_eq!(ms, 0.0);
}

/// `precompile` dispatches each kernel the gradient variant uses once, under
/// validation (split and fused backward, both variants), and refuses an index
/// past them. The partials variant has one more kernel (its sum).
#[test]
fn precompile_dispatches_each_kernel_once() {
    let ctx = common::context();
    let cfg = MlpConfig::new(8, 16, 2, 4, OutputActivation::Sigmoid);
    for fused in [false, true] {
        let tuning = GradTuning {
            fused,
            max_weights_per_kernel: 256,
            ..GradTuning::for_device(&ctx)
        };
        let mut m = GeneratedMlp::with_tuning(&ctx, &cfg, tuning).unwrap();
        let n = 8;
        let buf = |name: &str, floats: usize| ctx.create_buffer(name, 4 * floats as u64).unwrap();
        let (x, w, y) = (buf("x", n * 8), buf("w", cfg.n_params()), buf("y", n * 4));
        let (a, dy, dx, dw) = (
            buf("a", cfg.activations_len(n)),
            buf("dy", n * 4),
            buf("dx", n * 8),
            buf("dw", cfg.n_params()),
        );
        let b = MlpBuffers {
            input: &x,
            weights: &w,
            output: &y,
            activations: &a,
            d_output: &dy,
            d_input: &dx,
            d_weights: &dw,
        };
        assert!(
            m.precompile(&ctx, 0, &b).is_err(),
            "precompile before reserve(8)"
        );
        m.reserve(&ctx, 8).unwrap();
        let mut counts = Vec::new();
        for variant in [GradVariant::Atomic, GradVariant::Partials] {
            if m.set_grad_variant(variant).is_err() {
                continue;
            }
            let k = m.precompile_kernels();
            for i in 0..k {
                m.precompile(&ctx, i, &b)
                    .unwrap_or_else(|e| panic!("fused {fused} {variant:?} kernel {i}: {e}"));
            }
            assert!(m.precompile(&ctx, k, &b).is_err());
            counts.push(k);
        }
        // forward, inference, then the backward: one fused kernel, or the
        // data gradient and a kernel per block of at most 256 of the 448
        // weights (two blocks or more); the partials variant adds its sum.
        let partials = *counts.last().unwrap();
        if fused {
            assert_eq!(partials, 2 + 1 + 1);
        } else {
            assert!(partials >= 6, "{partials} kernels");
        }
        if counts.len() == 2 {
            assert_eq!(counts[0] + 1, partials);
        }
    }
    common::finish(ctx);
}
