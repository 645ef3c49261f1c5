//! Adam and the sum reduction against their oracles (src/oracle/{adam,reduce}.rs).

use crate::common;

use vknerf::compare::assert_close;
use vknerf::kernels::adam::{Adam, AdamMapping};
use vknerf::kernels::reduce::ReduceSum;
use vknerf::oracle::{adam as adam_oracle, adam::AdamConfig, reduce as reduce_oracle};
use vknerf::rng::Rng;

/// Sizes for Adam: the odd sizes (70,001 is 68 whole workgroups of quads for
/// the lane mapping and a tail of 369 per parameter), and 4,096 (whole
/// workgroups only, no tail).
const ADAM_SIZES: [usize; 5] = [1, 37, 1000, 4096, 70_001];

/// Both mappings (every variant runs on lavapipe).
fn adams(ctx: &vknerf::vk::Context) -> Vec<Adam> {
    [AdamMapping::PerParameter, AdamMapping::LanePerQuad]
        .into_iter()
        .map(|m| {
            let adam = Adam::with_mapping(ctx, m).unwrap();
            assert_eq!(adam.mapping(), m);
            adam
        })
        .collect()
}

/// Device buffers params (holding `params`), grads, m and v (zero).
fn device_state(ctx: &vknerf::vk::Context, params: &[f32]) -> [vknerf::vk::Buffer; 4] {
    let bytes = 4 * params.len() as u64;
    let zero = |name: &str| ctx.create_buffer(name, bytes).unwrap();
    [
        ctx.buffer_from("params", params).unwrap(),
        zero("grads"),
        zero("m"),
        zero("v"),
    ]
}

/// Checks params, m and v on the device against the oracle's, each within
/// relative 1e-5 of its magnitude.
fn check_state(
    ctx: &vknerf::vk::Context,
    what: &str,
    state: [(&vknerf::vk::Buffer, &Vec<f32>); 3],
) {
    for ((buf, want), name) in state.into_iter().zip(["params", "m", "v"]) {
        let got = ctx.download::<f32>(buf).unwrap();
        assert_close(&format!("{what} {name}"), &got, want, 0.0, 1e-5);
    }
}

/// Adam is elementwise: a handful of f32 operations per element, so the kernel
/// agrees with the oracle to a few ulps (relative 1e-5 of the magnitude).
#[test]
fn adam_matches_oracle_over_several_steps() {
    let ctx = common::context();
    for adam in adams(&ctx) {
        let mut rng = Rng::new(7);
        for &n in &ADAM_SIZES {
            let cfg = AdamConfig {
                l2_reg: if n % 2 == 0 { 1e-3 } else { 0.0 },
                ..AdamConfig::default()
            };
            let mut params = rng.vec(n, -1.0, 1.0);
            let (mut m, mut v) = (vec![0.0; n], vec![0.0; n]);
            let [p_buf, g_buf, m_buf, v_buf] = device_state(&ctx, &params);
            for step in 1..=3 {
                let grads = rng.vec(n, -2.0, 2.0);
                ctx.upload(&g_buf, &grads).unwrap();
                let mut rec = ctx.recorder();
                adam.record(
                    &mut rec, &cfg, step, 0.5, n as u32, &p_buf, &g_buf, &m_buf, &v_buf,
                )
                .unwrap();
                ctx.submit(rec).unwrap();
                adam_oracle::adam(&cfg, step, 0.5, &mut params, &grads, &mut m, &mut v);
            }
            let what = format!("adam {:?} n={n}", adam.mapping());
            check_state(&ctx, &what, [(&p_buf, &params), (&m_buf, &m), (&v_buf, &v)]);
        }
    }
    common::finish(ctx);
}

/// The sparse variant (the hash table's): parameters whose gradient is
/// exactly zero keep value and moments bit for bit; the others follow the
/// oracle as in the dense test.
#[test]
fn adam_sparse_skips_zero_gradients() {
    let ctx = common::context();
    for adam in adams(&ctx) {
        let mut rng = Rng::new(9);
        for &n in &ADAM_SIZES {
            let cfg = AdamConfig {
                l2_reg: 1e-3,
                ..AdamConfig::default()
            };
            let mut params = rng.vec(n, -1.0, 1.0);
            let (mut m, mut v) = (vec![0.0; n], vec![0.0; n]);
            let [p_buf, g_buf, m_buf, v_buf] = device_state(&ctx, &params);
            for step in 1..=3 {
                // About a third of the gradients are zero, a different third each step.
                let grads: Vec<f32> = rng
                    .vec(n, -2.0, 2.0)
                    .into_iter()
                    .enumerate()
                    .map(|(i, g)| {
                        if (i + step as usize).is_multiple_of(3) {
                            0.0
                        } else {
                            g
                        }
                    })
                    .collect();
                ctx.upload(&g_buf, &grads).unwrap();
                let before = params.clone();
                let mut rec = ctx.recorder();
                adam.record_sparse(
                    &mut rec, &cfg, step, 0.5, n as u32, &p_buf, &g_buf, &m_buf, &v_buf,
                )
                .unwrap();
                ctx.submit(rec).unwrap();
                adam_oracle::adam_sparse(&cfg, step, 0.5, &mut params, &grads, &mut m, &mut v);
                for i in (0..n).filter(|&i| grads[i] == 0.0) {
                    assert_eq!(params[i].to_bits(), before[i].to_bits(), "oracle moved {i}");
                }
                let got = ctx.download::<f32>(&p_buf).unwrap();
                for i in (0..n).filter(|&i| grads[i] == 0.0) {
                    assert_eq!(
                        got[i].to_bits(),
                        params[i].to_bits(),
                        "{:?} moved {i}",
                        adam.mapping()
                    );
                }
            }
            let what = format!("adam_sparse {:?} n={n}", adam.mapping());
            check_state(&ctx, &what, [(&p_buf, &params), (&m_buf, &m), (&v_buf, &v)]);
        }
    }
    common::finish(ctx);
}

/// The kernel sums in f32 along a tree; the oracle sums in f64. The f32 tree
/// sum of n values of magnitude <= 1 errs by about log2(n) ulps of the sum of
/// magnitudes, so the tolerance is relative to the sum of |x| (1e-5 of it).
#[test]
fn reduce_sum_matches_oracle() {
    let ctx = common::context();
    let reduce = ReduceSum::new(&ctx, 1 << 21).unwrap();
    let out = ctx.create_buffer("sum", 8).unwrap();
    let mut rng = Rng::new(11);
    for &n in &[1usize, 37, 1000, 70_001, 1 << 21] {
        let x = rng.vec(n, -1.0, 1.0);
        let input = ctx.buffer_from("x", &x).unwrap();
        let mut rec = ctx.recorder();
        reduce.record(&mut rec, &input, n as u32, &out).unwrap();
        ctx.submit(rec).unwrap();
        let got = ctx.download::<f32>(&out).unwrap();
        let (sum, mean) = reduce_oracle::reduce_sum(&x);
        let magnitude: f64 = x.iter().map(|v| v.abs() as f64).sum();
        let tol = 1e-5 * magnitude;
        assert!(
            ((got[0] - sum) as f64).abs() <= tol,
            "n={n}: sum {} vs {sum}",
            got[0]
        );
        assert!(
            ((got[1] - mean) as f64).abs() <= tol / n as f64,
            "n={n}: mean {} vs {mean}",
            got[1]
        );
    }
    drop((reduce, out));
    common::finish(ctx);
}

/// The reduction of an empty input is zero (one pass over no data).
#[test]
fn reduce_sum_of_nothing_is_zero() {
    let ctx = common::context();
    let reduce = ReduceSum::new(&ctx, 16).unwrap();
    let input = ctx.create_buffer("x", 4).unwrap();
    let out = ctx.buffer_from("sum", &[5.0f32, 5.0]).unwrap();
    let mut rec = ctx.recorder();
    reduce.record(&mut rec, &input, 0, &out).unwrap();
    ctx.submit(rec).unwrap();
    assert_eq!(ctx.download::<f32>(&out).unwrap(), vec![0.0, 0.0]);
    drop((reduce, input, out));
    common::finish(ctx);
}
