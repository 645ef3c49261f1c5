//! Mip-NeRF 360's scene contraction (glsl/scene_contract.comp) against its
//! oracle (src/oracle/scene_contract.rs), under validation, at odd sizes
//! spanning many workgroups, for several cascade counts.

use crate::common;

use vknerf::compare::assert_close;
use vknerf::kernels::scene_contract::SceneContract;
use vknerf::oracle::scene_contract::{contract_scale_with, scene_contract};
use vknerf::rng::Rng;

/// The kernel runs the oracle's f32 operations in its order, but llvmpipe's
/// division (1 / m) need not round as Rust's: a few ulps of values in [0, 1],
/// checked at 1e-6.
#[test]
fn contraction_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(301);
    // Uncontracted boxes of one scene box, of some cameras' reach, and of
    // the whole domain.
    for (cascades, inner) in [(2u32, 1.0f32), (5, 3.3), (8, 128.0)] {
        let k = SceneContract::new(&ctx, cascades, inner).unwrap();
        assert_eq!(k.scale(), contract_scale_with(cascades, inner));
        for &n in &common::ODD_SIZES {
            // Positions over the whole march domain, its faces and centre included.
            let mut v: Vec<f32> = (0..3 * n).map(|_| rng.range(0.0, 1.0)).collect();
            v[0] = 0.0;
            if n > 1 {
                v[3..6].copy_from_slice(&[0.5, 0.5, 1.0]);
            }
            let positions = ctx.buffer_from("positions", &v).unwrap();
            let out = ctx.create_buffer("contracted", 12 * n as u64).unwrap();
            let mut rec = ctx.recorder();
            k.record(&mut rec, &positions, &out, n as u32).unwrap();
            ctx.submit(rec).unwrap();
            let got: Vec<f32> = ctx.download(&out).unwrap();
            let want = scene_contract(&v, k.scale());
            assert_close(
                &format!("cascades {cascades} inner {inner} n {n}"),
                &got[..3 * n],
                &want,
                1e-6,
                0.0,
            );
            assert!(want.iter().all(|&u| (0.0..=1.0).contains(&u)));
        }
        drop(k);
    }
    // An uncontracted box smaller than the scene box or wider than the
    // domain (4 boxes with 3 cascades) is refused.
    for inner in [0.5f32, 4.5, f32::NAN] {
        let e = SceneContract::new(&ctx, 3, inner).err().expect("refused");
        assert!(e.to_string().contains("1 to 4"), "{e}");
    }
    common::finish(ctx);
}
