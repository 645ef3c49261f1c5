//! The fully fused MLP (glsl/mlp_*.comp) against its oracle (src/oracle/mlp.rs),
//! and the oracle's gradients against central finite differences.
//!
//! Tolerances:
//! - Forward output, saved activations and d_input: relative 1e-5 of the
//!   oracle's largest magnitude. Each is a per-sample chain of dot products that
//!   the kernel sums in exactly the oracle's order (inputs in order, no FMA on
//!   either side), so the two differ only by the last-ulp behaviour of `exp` and
//!   such, a few ulps (about 1e-7) carried through a few layers.
//! - d_weights: relative 1e-4 of the oracle's largest magnitude. Each weight's
//!   gradient is a sum over up to 20001 samples of terms of random sign: the
//!   oracle sums them in order in f64; the kernel sums them in f32 along a
//!   different tree (8-lane subgroups, then up to 16 subgroups through shared
//!   memory, then up to 157 workgroups by atomics in arbitrary order or by the
//!   partials pass). The first-order f32 error bound is (additions along the
//!   longest chain, about 180) x 2^-24 x sum |terms|, and with random signs
//!   sum |terms| is about sqrt(n) times the result: a worst case near 1e-3 at
//!   n = 20001. Rounding errors are random, so the typical error is far
//!   smaller; lavapipe gives at most 5e-7 here. 1e-4 leaves room for other
//!   devices' orders and FMA contraction yet still catches one dropped sample
//!   (about 1e-2 of a typical gradient at n = 20001).

use crate::common;

use std::time::Instant;

use vknerf::compare::{assert_close, compare};
use vknerf::kernels::mlp::{FusedMlp, GradReduction, MlpConfig, OutputActivation};
use vknerf::oracle::gradcheck::{assert_gradients, central_difference, weighted_sum};
use vknerf::oracle::mlp::{mlp_backward, mlp_forward};
use vknerf::rng::Rng;
use vknerf::vk::Context;

const FORWARD_REL: f64 = 1e-5;
const D_WEIGHTS_REL: f64 = 1e-4;

/// Batch sizes: one sample, less than a workgroup, a few workgroups, many
/// workgroups (none a multiple of any workgroup size).
const SIZES: [usize; 4] = [1, 37, 1000, 20001];

/// The Instant-NGP density network.
fn density_net() -> MlpConfig {
    MlpConfig::new(32, 64, 1, 16, OutputActivation::None)
}

/// The Instant-NGP colour network.
fn colour_net() -> MlpConfig {
    MlpConfig::new(32, 64, 2, 3, OutputActivation::Sigmoid)
}

/// Narrow and deep, with an odd input width.
fn narrow_net() -> MlpConfig {
    MlpConfig::new(7, 16, 3, 4, OutputActivation::Exponential)
}

/// The widest hidden layer with the widest input and output.
fn wide_net() -> MlpConfig {
    MlpConfig::new(64, 128, 1, 64, OutputActivation::None)
}

fn reductions(ctx: &Context) -> Vec<GradReduction> {
    if ctx.info().float_atomic_add {
        vec![GradReduction::FloatAtomics, GradReduction::Partials]
    } else {
        eprintln!("device lacks f32 buffer atomics: testing GradReduction::Partials only");
        vec![GradReduction::Partials]
    }
}

/// Runs forward and backward (every reduction) at every size and compares
/// with the oracle. `partial_groups` caps the partials variant's workgroups so
/// that each loops over several tiles.
fn check_against_oracle(cfg: &MlpConfig, sizes: &[usize], seed: u64, partial_groups: Option<u32>) {
    let ctx = common::context();
    let mut mlp = FusedMlp::new(&ctx, cfg).unwrap();
    let expected = if ctx.info().float_atomic_add {
        GradReduction::FloatAtomics
    } else {
        GradReduction::Partials
    };
    assert_eq!(mlp.grad_reduction(), expected, "default reduction");
    if let Some(g) = partial_groups {
        mlp.set_partial_groups(&ctx, g).unwrap();
    }
    let (n_in, n_out) = (cfg.n_input as usize, cfg.n_output as usize);
    let mut rng = Rng::new(seed);
    let weights = cfg.init_params(&mut rng);
    let w_buf = ctx.buffer_from("weights", &weights).unwrap();
    let mut first_dispatch = true;
    for &n in sizes {
        let input = rng.vec(n * n_in, -1.0, 1.0);
        let d_output = rng.vec(n * n_out, -1.0, 1.0);
        let x_buf = ctx.buffer_from("input", &input).unwrap();
        let y_buf = ctx.create_buffer("output", 4 * (n * n_out) as u64).unwrap();
        let act_buf = ctx
            .create_buffer("activations", 4 * cfg.activations_len(n) as u64)
            .unwrap();
        let dy_buf = ctx.buffer_from("d_output", &d_output).unwrap();

        let mut rec = ctx.recorder();
        mlp.record_forward(&mut rec, &x_buf, &w_buf, &y_buf, &act_buf, n as u32)
            .unwrap();
        let t = Instant::now();
        ctx.submit(rec).unwrap();
        let ms = t.elapsed().as_secs_f64() * 1e3;
        eprintln!(
            "{cfg:?} n={n}: forward {ms:.0} ms{}",
            if first_dispatch {
                " (first dispatch, compile included)"
            } else {
                ""
            }
        );
        let (want_y, want_act) = mlp_forward(cfg, &weights, &input, n);
        let got_y = ctx.download::<f32>(&y_buf).unwrap();
        let got_act = ctx.download::<f32>(&act_buf).unwrap();
        assert_close(&format!("n={n} output"), &got_y, &want_y, 0.0, FORWARD_REL);
        assert_close(
            &format!("n={n} activations"),
            &got_act,
            &want_act,
            0.0,
            FORWARD_REL,
        );

        let (want_dx, want_dw) =
            mlp_backward(cfg, &weights, &input, &want_act, &want_y, &d_output, n);
        for reduction in reductions(&ctx) {
            mlp.set_grad_reduction(&ctx, reduction).unwrap();
            // d_weights accumulates: start from non-zero values. d_input is
            // overwritten: start from NaN.
            let base = rng.vec(cfg.n_params(), -0.01, 0.01);
            let dw_buf = ctx.buffer_from("d_weights", &base).unwrap();
            let dx_buf = ctx
                .buffer_from("d_input", &vec![f32::NAN; n * n_in])
                .unwrap();
            let mut rec = ctx.recorder();
            mlp.record_backward(
                &mut rec, &x_buf, &w_buf, &act_buf, &y_buf, &dy_buf, &dx_buf, &dw_buf, n as u32,
            )
            .unwrap();
            let t = Instant::now();
            ctx.submit(rec).unwrap();
            let ms = t.elapsed().as_secs_f64() * 1e3;
            eprintln!(
                "{cfg:?} n={n}: backward {reduction:?} {ms:.0} ms{}",
                if first_dispatch {
                    " (first dispatch, compile included)"
                } else {
                    ""
                }
            );
            let got_dx = ctx.download::<f32>(&dx_buf).unwrap();
            assert_close(
                &format!("n={n} {reduction:?} d_input"),
                &got_dx,
                &want_dx,
                0.0,
                FORWARD_REL,
            );
            let got_dw = ctx.download::<f32>(&dw_buf).unwrap();
            let want: Vec<f32> = base.iter().zip(&want_dw).map(|(b, g)| b + g).collect();
            let stats = compare(&got_dw, &want);
            eprintln!("{cfg:?} n={n}: {reduction:?} d_weights {stats}");
            assert!(
                stats.within(0.0, D_WEIGHTS_REL),
                "n={n} {reduction:?} d_weights: {stats} exceeds relative {D_WEIGHTS_REL:e}"
            );
        }
        first_dispatch = false;
    }
    drop((mlp, w_buf));
    common::finish(ctx);
}

#[test]
fn density_net_matches_oracle() {
    check_against_oracle(&density_net(), &SIZES, 1, None);
}

/// Also caps the partials variant at 5 workgroups, so that each workgroup
/// loops over many tiles of samples (the grid-stride path).
#[test]
fn colour_net_matches_oracle() {
    check_against_oracle(&colour_net(), &SIZES, 2, Some(5));
}

#[test]
fn narrow_deep_exponential_net_matches_oracle() {
    check_against_oracle(&narrow_net(), &SIZES, 3, None);
}

#[test]
fn wide_net_matches_oracle() {
    check_against_oracle(&wide_net(), &SIZES, 4, None);
}

/// The largest network the kernels take: the most loop iterations per
/// invocation (lavapipe silently ends the loops of an invocation after 65535
/// iterations in all, see glsl/common/mlp_common.glsl) and the most weights.
#[test]
fn largest_net_matches_oracle() {
    let cfg = MlpConfig::new(64, 128, 8, 64, OutputActivation::Sigmoid);
    check_against_oracle(&cfg, &[1, 37, 300], 6, None);
}

/// The inference kernel writes the training forward's output bit for bit; the
/// partials reduction gives the same d_weights bits on every run.
#[test]
fn inference_matches_forward_and_partials_are_deterministic() {
    let cfg = colour_net();
    let ctx = common::context();
    let mut mlp = FusedMlp::new(&ctx, &cfg).unwrap();
    mlp.set_grad_reduction(&ctx, GradReduction::Partials)
        .unwrap();
    let n = 3001;
    let mut rng = Rng::new(5);
    let weights = cfg.init_params(&mut rng);
    let input = rng.vec(n * cfg.n_input as usize, -1.0, 1.0);
    let d_output = rng.vec(n * cfg.n_output as usize, -1.0, 1.0);
    let w_buf = ctx.buffer_from("weights", &weights).unwrap();
    let x_buf = ctx.buffer_from("input", &input).unwrap();
    let dy_buf = ctx.buffer_from("d_output", &d_output).unwrap();
    let out_bytes = 4 * (n * cfg.n_output as usize) as u64;
    let y_buf = ctx.create_buffer("output", out_bytes).unwrap();
    let y_inf = ctx.create_buffer("inference output", out_bytes).unwrap();
    let act_buf = ctx
        .create_buffer("activations", 4 * cfg.activations_len(n) as u64)
        .unwrap();
    let dx_buf = ctx
        .create_buffer("d_input", 4 * (n * cfg.n_input as usize) as u64)
        .unwrap();
    let dw = [
        ctx.create_buffer("d_weights a", 4 * cfg.n_params() as u64)
            .unwrap(),
        ctx.create_buffer("d_weights b", 4 * cfg.n_params() as u64)
            .unwrap(),
    ];
    let mut rec = ctx.recorder();
    mlp.record_forward(&mut rec, &x_buf, &w_buf, &y_buf, &act_buf, n as u32)
        .unwrap();
    mlp.record_inference(&mut rec, &x_buf, &w_buf, &y_inf, n as u32)
        .unwrap();
    for d in &dw {
        mlp.record_backward(
            &mut rec, &x_buf, &w_buf, &act_buf, &y_buf, &dy_buf, &dx_buf, d, n as u32,
        )
        .unwrap();
    }
    ctx.submit(rec).unwrap();
    let y = ctx.download::<f32>(&y_buf).unwrap();
    let yi = ctx.download::<f32>(&y_inf).unwrap();
    assert!(
        y.iter().zip(&yi).all(|(a, b)| a.to_bits() == b.to_bits()),
        "inference output differs from the training forward's"
    );
    let a = ctx.download::<f32>(&dw[0]).unwrap();
    let b = ctx.download::<f32>(&dw[1]).unwrap();
    assert!(
        a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
        "partials reduction is not deterministic"
    );
    assert!(a.iter().any(|&v| v != 0.0));
    drop((mlp, w_buf, x_buf, dy_buf, y_buf, y_inf, act_buf, dx_buf, dw));
    common::finish(ctx);
}

/// Buffers too small for n are refused with an error naming the buffer; an
/// empty batch is no error.
#[test]
fn wrong_buffer_sizes_are_clear_errors() {
    let cfg = narrow_net();
    let ctx = common::context();
    let mlp = FusedMlp::new(&ctx, &cfg).unwrap();
    let n = 10u32;
    let w_buf = ctx
        .create_buffer("weights", 4 * cfg.n_params() as u64)
        .unwrap();
    let x_buf = ctx.create_buffer("input", 4 * 7 * n as u64).unwrap();
    let y_buf = ctx
        .create_buffer("small output", 4 * 4 * (n as u64 - 1))
        .unwrap();
    let act_buf = ctx
        .create_buffer("activations", 4 * cfg.activations_len(n as usize) as u64)
        .unwrap();
    let mut rec = ctx.recorder();
    let err = mlp
        .record_forward(&mut rec, &x_buf, &w_buf, &y_buf, &act_buf, n)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("small output") && err.contains("[n, out]"),
        "{err}"
    );
    // An empty batch records nothing and succeeds.
    mlp.record_forward(&mut rec, &x_buf, &w_buf, &y_buf, &act_buf, 0)
        .unwrap();
    ctx.submit(rec).unwrap();
    drop((mlp, w_buf, x_buf, y_buf, act_buf));
    common::finish(ctx);
}

#[test]
fn config_reads_tiny_cuda_nn_json_and_validates() {
    let cfg: MlpConfig = serde_json::from_str(
        r#"{"otype": "FullyFusedMLP", "activation": "ReLU", "output_activation": "Sigmoid",
            "n_neurons": 64, "n_hidden_layers": 2, "n_input_dims": 32, "n_output_dims": 3}"#,
    )
    .unwrap();
    assert_eq!(cfg, colour_net());
    cfg.validate().unwrap();
    let defaults: MlpConfig = serde_json::from_str(
        r#"{"n_neurons": 64, "n_hidden_layers": 1, "n_input_dims": 32, "n_output_dims": 16}"#,
    )
    .unwrap();
    assert_eq!(defaults, density_net());
    assert!(serde_json::from_str::<MlpConfig>(
        r#"{"activation": "Tanh", "n_neurons": 64, "n_hidden_layers": 1, "n_input_dims": 32, "n_output_dims": 16}"#
    )
    .is_err());
    let bad = |f: fn(&mut MlpConfig), needle: &str| {
        let mut c = density_net();
        f(&mut c);
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains(needle), "{e}");
    };
    bad(|c| c.n_neurons = 48, "16, 32, 64 or 128");
    bad(|c| c.n_hidden_layers = 0, "between 1 and 8");
    bad(|c| c.n_hidden_layers = 9, "between 1 and 8");
    bad(|c| c.n_input = 65, "n_input_dims");
    bad(|c| c.n_output = 0, "n_output_dims");
}

#[test]
fn weight_layout_and_init() {
    let cfg = colour_net();
    assert_eq!(cfg.n_layers(), 3);
    assert_eq!(cfg.layer_shape(0), (64, 32));
    assert_eq!(cfg.layer_shape(1), (64, 64));
    assert_eq!(cfg.layer_shape(2), (3, 64));
    assert_eq!(cfg.layer_offset(1), 64 * 32);
    assert_eq!(cfg.layer_offset(2), 64 * 32 + 64 * 64);
    assert_eq!(cfg.n_params(), 64 * 32 + 64 * 64 + 3 * 64);
    let w = cfg.init_params(&mut Rng::new(9));
    assert_eq!(w.len(), cfg.n_params());
    for l in 0..cfg.n_layers() {
        let (rows, cols) = cfg.layer_shape(l);
        let bound = if l + 1 == cfg.n_layers() {
            (6.0 / (rows + cols) as f32).sqrt()
        } else {
            (6.0 / cols as f32).sqrt()
        };
        let layer = &w[cfg.layer_offset(l)..cfg.layer_offset(l + 1)];
        let max = layer.iter().fold(0f32, |m, v| m.max(v.abs()));
        assert!(
            max <= bound && max > 0.9 * bound,
            "layer {l}: max {max}, bound {bound}"
        );
    }
}

/// Hidden-unit on/off pattern of a forward pass.
fn relu_pattern(activations: &[f32]) -> Vec<bool> {
    activations.iter().map(|&a| a > 0.0).collect()
}

/// The oracle's d_input and d_weights against central differences of the loss
/// `sum(w * output)` (gradient `w` with respect to the output).
///
/// ReLU kinks: a probe is skipped when the hidden on/off pattern at x + eps
/// or x - eps differs from the one at x. With the pattern fixed at both ends,
/// each layer's pre-activations are linear along the probe, so the pattern is
/// fixed along it and the loss is smooth there. At most a small share of the
/// probes may be skipped.
///
/// Tolerance: the forward pass runs in f32, so each loss value carries a
/// rounding error of about 1e-7 of its terms' size; divided by 2 eps = 2e-3
/// that is about 1e-4 of the gradient scale; the truncation error of central
/// differences is O(eps^2) = 1e-6 times third derivatives (the exponential
/// output's are of the order of the output). Hence abs 1e-3, relative 1e-2.
#[test]
fn oracle_gradients_match_finite_differences() {
    let eps = 1e-3;
    for (k, act) in [
        OutputActivation::None,
        OutputActivation::Sigmoid,
        OutputActivation::Exponential,
    ]
    .into_iter()
    .enumerate()
    {
        let cfg = MlpConfig::new(5, 16, 2, 3, act);
        let n = 4;
        let mut rng = Rng::new(100 + k as u64);
        let weights = cfg.init_params(&mut rng);
        let input = rng.vec(n * 5, -1.0, 1.0);
        let d_output = rng.vec(n * 3, -1.0, 1.0);
        let (y, act_saved) = mlp_forward(&cfg, &weights, &input, n);
        let (d_input, d_weights) =
            mlp_backward(&cfg, &weights, &input, &act_saved, &y, &d_output, n);
        let pattern = relu_pattern(&act_saved);

        // With respect to the input.
        let mut smooth = Vec::new();
        let all: Vec<usize> = (0..input.len()).collect();
        let numeric = central_difference(&input, &all, eps, |x| {
            let (y, a) = mlp_forward(&cfg, &weights, x, n);
            smooth.push(relu_pattern(&a) == pattern);
            weighted_sum(&y, &d_output)
        });
        check_probes(
            &format!("{act:?} d_input"),
            &all,
            &d_input,
            &numeric,
            &smooth,
        );

        // With respect to every weight.
        let mut smooth = Vec::new();
        let all: Vec<usize> = (0..weights.len()).collect();
        let numeric = central_difference(&weights, &all, eps, |w| {
            let (y, a) = mlp_forward(&cfg, w, &input, n);
            smooth.push(relu_pattern(&a) == pattern);
            weighted_sum(&y, &d_output)
        });
        check_probes(
            &format!("{act:?} d_weights"),
            &all,
            &d_weights,
            &numeric,
            &smooth,
        );
    }
}

/// Compares the probes whose up and down evaluations were both smooth.
fn check_probes(what: &str, idx: &[usize], analytic: &[f32], numeric: &[f64], smooth: &[bool]) {
    assert_eq!(smooth.len(), 2 * idx.len());
    let keep: Vec<usize> = (0..idx.len())
        .filter(|&p| smooth[2 * p] && smooth[2 * p + 1])
        .collect();
    let skipped = idx.len() - keep.len();
    assert!(
        skipped * 10 <= idx.len(),
        "{what}: {skipped} of {} probes crossed a ReLU kink",
        idx.len()
    );
    let a: Vec<f32> = keep.iter().map(|&p| analytic[idx[p]]).collect();
    let num: Vec<f64> = keep.iter().map(|&p| numeric[p]).collect();
    let worst = a
        .iter()
        .zip(&num)
        .fold(0f64, |m, (&x, &y)| m.max((x as f64 - y).abs()));
    eprintln!(
        "{what}: {} probes, {skipped} skipped at ReLU kinks, worst |diff| {worst:.2e}",
        idx.len()
    );
    assert_gradients(what, &a, &num, 1e-3, 1e-2);
}
