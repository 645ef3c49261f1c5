//! The dense fields' trunk/colour glue (glsl/dense_field_glue*.comp) against
//! its oracle (src/oracle/dense_field_glue.rs), for each density activation,
//! at sizes that are not multiples of the workgroup and, at NeRF's widths,
//! one batch of more elements than one row of workgroups may hold (the
//! kernels then run on a 2-D grid).
//!
//! Tolerances: the copies are exact; the activations are one `exp` / `log`
//! each, which the device may compute to a few ulps (Vulkan allows 3 + 2|x|
//! ulp for exp): 1e-5 relative. A wrong column or activation is off by O(1).

use crate::common;

use vknerf::compare::compare;
use vknerf::kernels::dense_field_glue::{DenseFieldGlue, DenseGlueConfig, SigmaActivation};
use vknerf::oracle::dense_field_glue::{dense_field_glue_backward, dense_field_glue_forward};
use vknerf::rng::Rng;

#[test]
fn glue_matches_the_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(5);
    let cases = [
        (3, 5, SigmaActivation::Softplus, vec![1usize, 37, 1000]),
        (7, 4, SigmaActivation::ReLU, vec![1, 333]),
        (2, 3, SigmaActivation::TruncExp, vec![1000]),
        // NeRF: 256 features + 27 direction values; 70,001 samples are 19.8M
        // colour-input elements, over 65,535 workgroups of 256.
        (256, 27, SigmaActivation::Softplus, vec![70_001]),
    ];
    for (f, d, activation, sizes) in cases {
        let cfg = DenseGlueConfig {
            n_feature: f,
            n_dir: d,
            activation,
        };
        let glue = DenseFieldGlue::new(&ctx, cfg).unwrap();
        let (fu, du) = (f as usize, d as usize);
        for n in sizes {
            let trunk = rng.vec(n * (1 + fu), -4.0, 4.0);
            let dir = rng.vec(n * du, -1.0, 1.0);
            let d_sigma = rng.vec(n, -1.0, 1.0);
            let d_color = rng.vec(n * (fu + du), -1.0, 1.0);
            let (want_sigma, want_color) = dense_field_glue_forward(&cfg, &trunk, &dir, n);
            let want_dt = dense_field_glue_backward(&cfg, &trunk, &d_sigma, &d_color, n);
            let b = |name: &str, v: &[f32]| ctx.buffer_from(name, v).unwrap();
            let (tb, db, dsb, dcb) = (
                b("trunk", &trunk),
                b("dir", &dir),
                b("d_sigma", &d_sigma),
                b("d_color_in", &d_color),
            );
            let sigma = b("sigma", &vec![f32::NAN; n]);
            let color = b("color_in", &vec![f32::NAN; n * (fu + du)]);
            let dt = b("d_trunk", &vec![f32::NAN; n * (1 + fu)]);
            let mut rec = ctx.recorder();
            glue.record_forward(&mut rec, &tb, &db, &sigma, &color, n as u32)
                .unwrap();
            glue.record_backward(&mut rec, &tb, &dsb, &dcb, &dt, n as u32)
                .unwrap();
            ctx.submit(rec).unwrap();
            let what = format!("{activation:?} F={f} D={d} n={n}");
            for (name, got, want) in [
                ("sigma", &sigma, &want_sigma),
                ("color_in", &color, &want_color),
                ("d_trunk", &dt, &want_dt),
            ] {
                let e = compare(&ctx.download::<f32>(got).unwrap(), want);
                eprintln!("{what} {name}: {e}");
                assert!(e.within(0.0, 1e-5), "{what} {name}: {e}");
            }
        }
    }
    common::finish(ctx);
}
