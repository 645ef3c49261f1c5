//! Nerfies' background regulariser (glsl/background_loss.comp) against its
//! oracle (src/oracle/background_loss.rs), its closed form and central
//! differences.
//!
//! Tolerances. The kernel computes `d = x' - x` (one rounding, relative to
//! `d`), `|d|^2`, the Geman-McClure loss and its derivative in f32: about
//! ten roundings on the way, so the loss is within 1e-6 of its value
//! relative and each gradient component within 1e-6 of the point's
//! largest (Vulkan's division is within 2.5 ulps; no transcendental
//! function is involved). The oracle computes in f64 from the same f32
//! points. A wrong factor or sign is off by O(1).

use crate::common;

use vknerf::kernels::background_loss::{BackgroundLoss, NERFIES_BACKGROUND_SCALE};
use vknerf::oracle::background_loss::background_loss;
use vknerf::oracle::gradcheck::{assert_gradients, central_difference};
use vknerf::rng::Rng;
use vknerf::vk::Context;

struct Out {
    loss: Vec<f32>,
    d_warped: Vec<f32>,
}

fn run(
    ctx: &Context,
    kernel: &BackgroundLoss,
    (points, warped): (&[f32], &[f32]),
    first: usize,
    b: usize,
    (c, weight): (f32, f32),
) -> Out {
    let p = ctx.buffer_from("points", points).unwrap();
    let w = ctx.buffer_from("warped", warped).unwrap();
    let loss = ctx.buffer_from("loss", &vec![f32::NAN; b.max(1)]).unwrap();
    let d = ctx
        .buffer_from("d_warped", &vec![f32::NAN; warped.len()])
        .unwrap();
    let mut rec = ctx.recorder();
    kernel
        .record(
            &mut rec,
            &p,
            &w,
            first as u32,
            b as u32,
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
    let kernel = BackgroundLoss::new(&ctx).unwrap();
    let mut rng = Rng::new(70);
    let (c, weight) = (NERFIES_BACKGROUND_SCALE, 0.4);
    for &b in &common::ODD_SIZES {
        let first = 9;
        let rows = first + b + 3;
        let points = rng.vec(3 * rows, 0.0, 1.0);
        // Displacements from far below the scale to far above it.
        let warped: Vec<f32> = points
            .iter()
            .enumerate()
            .map(|(e, &x)| x + [1e-4, 0.01, 0.03, 0.3][(e / 3) % 4] * rng.range(-1.0, 1.0))
            .collect();
        let got = run(&ctx, &kernel, (&points, &warped), first, b, (c, weight));
        let mut want_d = vec![f32::NAN; 3 * rows];
        let want = background_loss(&points, &warped, first, b, (c, weight), &mut want_d);
        for (k, (&g, &w)) in got.loss.iter().zip(&want).enumerate() {
            let (g, w) = (g as f64, w as f64);
            assert!(
                (g - w).abs() <= 1e-6 * w + 1e-30,
                "b {b} point {k}: loss {g} vs {w}"
            );
            let row = 3 * (first + k);
            let (got_row, want_row) = (&got.d_warped[row..row + 3], &want_d[row..row + 3]);
            let scale = want_row.iter().fold(0f64, |m, &v| m.max((v as f64).abs()));
            for (a, (&g, &w)) in got_row.iter().zip(want_row).enumerate() {
                let (g, w) = (g as f64, w as f64);
                assert!(
                    (g - w).abs() <= 1e-6 * scale + 1e-30,
                    "b {b} point {k} axis {a}: {g} vs {w}"
                );
            }
        }
        let outside = (0..3 * first).chain(3 * (first + b)..3 * rows);
        assert!(outside.into_iter().all(|e| got.d_warped[e].is_nan()));
    }
    drop(kernel);
    common::finish(ctx);
}

#[test]
fn static_points_that_stay_put_cost_nothing() {
    let ctx = common::context();
    let kernel = BackgroundLoss::new(&ctx).unwrap();
    let points = Rng::new(71).vec(3 * 500, 0.0, 1.0);
    let got = run(&ctx, &kernel, (&points, &points), 0, 500, (0.03, 1.0));
    assert!(got.loss.iter().all(|&l| l == 0.0));
    assert!(got.d_warped.iter().all(|&v| v == 0.0));
    // The closed form: |d| = 2 c gives rho = 1, loss = weight c^2.
    let c = 0.03f32;
    let x = [0.5f32, 0.5, 0.5];
    let y = [0.5 + 2.0 * c, 0.5, 0.5];
    let mut d = vec![0.0; 3];
    let l = background_loss(&x, &y, 0, 1, (c, 3.0), &mut d)[0];
    assert!(
        (l as f64 / (3.0 * c as f64 * c as f64) - 1.0).abs() < 1e-5,
        "{l}"
    );
    // d loss / d r^2 = 8 w / (4 + 4)^2 = w / 8, times 2 d.
    assert!(
        (d[0] as f64 - 3.0 / 8.0 * 2.0 * 2.0 * c as f64).abs() < 1e-6,
        "{}",
        d[0]
    );
    drop(kernel);
    common::finish(ctx);
}

#[test]
fn oracle_gradient_matches_finite_differences() {
    let mut rng = Rng::new(72);
    let b = 12;
    let points = rng.vec(3 * b, 0.0, 1.0);
    for scale in [0.003f32, 0.03, 0.3] {
        let warped: Vec<f32> = points
            .iter()
            .map(|&x| x + scale * rng.range(-1.0, 1.0))
            .collect();
        let mut analytic = vec![0.0; 3 * b];
        background_loss(&points, &warped, 0, b, (0.03, 1.0), &mut analytic);
        let idx: Vec<usize> = (0..3 * b).collect();
        let numeric = central_difference(&warped, &idx, 1e-4, |w| {
            let mut d = vec![0.0; 3 * b];
            background_loss(&points, w, 0, b, (0.03, 1.0), &mut d)
                .iter()
                .map(|&l| l as f64)
                .sum()
        });
        assert_gradients(
            &format!("displacement {scale}"),
            &analytic,
            &numeric,
            1e-5,
            1e-2,
        );
    }
}

#[test]
fn bad_arguments_are_refused() {
    let ctx = common::context();
    let kernel = BackgroundLoss::new(&ctx).unwrap();
    let p = ctx.create_buffer("points", 12 * 4).unwrap();
    let l = ctx.create_buffer("loss", 16).unwrap();
    let mut rec = ctx.recorder();
    let e = kernel
        .record(&mut rec, &p, &p, 0, 4, 0.0, 1.0, &l, &p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("scale c = 0"), "{e}");
    let e = kernel
        .record(&mut rec, &p, &p, 1, 4, 0.03, 1.0, &l, &p)
        .unwrap_err()
        .to_string();
    assert!(e.contains("points buffer 'points'"), "{e}");
    drop(rec);
    drop((p, l, kernel));
    common::finish(ctx);
}
