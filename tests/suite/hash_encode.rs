//! The multiresolution hash encoding: kernels against the oracle
//! (src/oracle/hash_encode.rs), and the oracle's gradients against central
//! finite differences on the CPU alone.

use crate::common;

use vknerf::compare::{assert_close, compare};
use vknerf::kernels::hash_encode::{HashEncoding, HashGridConfig, Mapping, TableGradVariant};
use vknerf::kernels::BatchLayout;
use vknerf::oracle::gradcheck::{assert_gradients, central_difference, weighted_sum};
use vknerf::oracle::hash_encode::{
    self as oracle, erf, footprint_weight, grid_hash, hash_encode_backward_position,
    hash_encode_backward_position_footprint, hash_encode_backward_table,
    hash_encode_backward_table_fixed, hash_encode_backward_table_footprint, hash_encode_forward,
    hash_encode_forward_footprint, levels,
};
use vknerf::rng::Rng;
use vknerf::vk::{Buffer, Context};

/// 8 levels from N_min 4 to N_max 256 with T = 2^14: levels 0-3 (resolutions
/// 4, 8, 14, 24) are dense, levels 4-7 are hashed.
fn test_config(features: u32) -> HashGridConfig {
    HashGridConfig::from_max_resolution(8, features, 14, 4, 256)
}

/// `n` positions in [0, 1]^3; the first two are the cube's corners (0,0,0) and
/// (1,1,1), where dense indices wrap past the last vertex.
fn positions(rng: &mut Rng, n: usize) -> Vec<f32> {
    let mut p = rng.vec(3 * n, 0.0, 1.0);
    for (i, v) in [0.0f32, 1.0].into_iter().enumerate().take(n) {
        p[3 * i..3 * i + 3].fill(v);
    }
    p
}

/// Every mapping the configuration supports, each with `variant`, the forward
/// writing in `output` layout: level per invocation always, lane per sample
/// (several level blocks) where F = 2; all run on lavapipe.
fn encodings_with(
    ctx: &Context,
    cfg: &HashGridConfig,
    variant: TableGradVariant,
    output: BatchLayout,
) -> Vec<HashEncoding> {
    let mut out = vec![HashEncoding::with_output_layout(
        ctx,
        cfg,
        variant,
        Mapping::LevelPerInvocation,
        output,
    )
    .unwrap()];
    if cfg.n_features_per_level == 2 {
        // Blocks of 1 level, of 3 (the last block short), and all levels in one.
        for block in [1, 3, cfg.n_levels] {
            let enc = HashEncoding::with_lane_block(ctx, cfg, variant, block, output).unwrap();
            assert_eq!(
                (enc.mapping(), enc.lane_block(), enc.output_layout()),
                (Mapping::LanePerSample, block, output)
            );
            out.push(enc);
        }
    }
    out
}

/// [`encodings_with`] in rows (the backward passes read `d_out` in rows).
fn encodings(ctx: &Context, cfg: &HashGridConfig, variant: TableGradVariant) -> Vec<HashEncoding> {
    encodings_with(ctx, cfg, variant, BatchLayout::Rows)
}

fn upload(ctx: &Context, name: &str, data: &[f32]) -> Buffer {
    ctx.buffer_from(name, data).unwrap()
}

/// The `d_table` a backward test starts from: non-zero for n = 37, so the
/// kernels are seen to accumulate; zero otherwise.
fn start_table(rng: &mut Rng, n: usize, n_params: usize) -> Vec<f32> {
    if n == 37 {
        rng.vec(n_params, -1.0, 1.0)
    } else {
        vec![0.0; n_params]
    }
}

#[test]
fn levels_follow_tiny_cuda_nn() {
    let cfg = test_config(2);
    let lv = levels(&cfg);
    assert_eq!(lv.len(), 8);
    let res: Vec<u32> = lv.iter().map(|l| l.resolution).collect();
    assert_eq!(&res[..4], &[4, 8, 14, 24]);
    assert_eq!(lv[0].scale, 3.0);
    // b^7 = 64 exactly, but in f32 the finest scale rounds to just above 255.
    assert!((lv[7].scale - 255.0).abs() < 1e-3, "{}", lv[7].scale);
    let dense: Vec<bool> = lv.iter().map(|l| l.is_dense()).collect();
    assert_eq!(dense, [true, true, true, true, false, false, false, false]);
    let mut offset = 0;
    for l in &lv {
        assert_eq!(l.offset, offset);
        let want = ((l.resolution as u64).pow(3).next_multiple_of(8)).min(1 << 14);
        assert_eq!(l.size as u64, want);
        assert_eq!(l.scale.ceil() as u32 + 1, l.resolution);
        offset += l.size;
    }
    assert_eq!(lv[0].size, 64);
    assert_eq!(lv[2].size, 2744);
    assert_eq!(cfg.n_entries(), offset as usize);
    assert_eq!(cfg.n_params(), 2 * offset as usize);
    assert_eq!(cfg.n_output_dims(), 16);
    // Dense indexing and the hash.
    assert_eq!(lv[1].entry([1, 2, 3]), 64 + 1 + 2 * 8 + 3 * 64);
    assert_eq!(grid_hash([1, 1, 1]), 1 ^ 2_654_435_761 ^ 805_459_861);
    assert_eq!(
        lv[4].entry([5, 6, 7]),
        lv[4].offset + grid_hash([5, 6, 7]) % (1 << 14)
    );
    // Instant-NGP's NeRF default: b = 128^(1/15).
    let d = HashGridConfig::default();
    assert_eq!(
        (
            d.n_levels,
            d.n_features_per_level,
            d.log2_hashmap_size,
            d.base_resolution
        ),
        (16, 2, 19, 16)
    );
    assert!(
        (d.per_level_scale - 1.381_912_8).abs() < 1e-6,
        "{}",
        d.per_level_scale
    );
    assert!((oracle::level_scale(&d, 15) - 2047.0).abs() < 1e-2);
}

#[test]
fn config_uses_tiny_cuda_nn_keys_and_validates() {
    let json = r#"{"otype": "HashGrid", "n_levels": 8, "n_features_per_level": 4,
        "log2_hashmap_size": 14, "base_resolution": 4, "per_level_scale": 1.5}"#;
    let cfg: HashGridConfig = serde_json::from_str(json).unwrap();
    assert_eq!(
        cfg,
        HashGridConfig {
            n_levels: 8,
            n_features_per_level: 4,
            log2_hashmap_size: 14,
            base_resolution: 4,
            per_level_scale: 1.5,
            footprint_weighting: false,
        }
    );
    let back: HashGridConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
    assert_eq!(back, cfg);
    let partial: HashGridConfig = serde_json::from_str(r#"{"n_levels": 16}"#).unwrap();
    assert_eq!(partial, HashGridConfig::default());
    assert!(cfg.validate().is_ok());
    for bad in [
        HashGridConfig {
            n_features_per_level: 3,
            ..cfg
        },
        HashGridConfig { n_levels: 0, ..cfg },
        HashGridConfig {
            base_resolution: 0,
            ..cfg
        },
        HashGridConfig {
            log2_hashmap_size: 31,
            ..cfg
        },
        HashGridConfig {
            per_level_scale: f32::NAN,
            ..cfg
        },
    ] {
        assert!(bad.validate().is_err(), "{bad:?} should be rejected");
    }
}

/// The encoding is linear in the table, so central differences are exact up to
/// the f32 rounding of the forward outputs (about 1e-7 per output, divided by
/// the step 2 eps = 0.02): relative 1e-3 of the largest gradient is ample.
#[test]
fn oracle_table_gradient_matches_finite_differences() {
    let mut rng = Rng::new(21);
    for features in [1, 2, 4] {
        let cfg = test_config(features);
        let n = 16;
        let pos = positions(&mut rng, n);
        let table = rng.vec(cfg.n_params(), -1.0, 1.0);
        let w = rng.vec(n * cfg.n_output_dims(), -1.0, 1.0);
        let mut analytic = vec![0.0; cfg.n_params()];
        hash_encode_backward_table(&cfg, &pos, &w, &mut analytic);
        // Every parameter sample 3 touches (all levels, corners and features),
        // plus random ones, most of which no sample touches (gradient 0).
        let f = features as usize;
        let mut probes = Vec::new();
        for level in levels(&cfg) {
            let mut grid = [0; 3];
            let mut frac = [0.0; 3];
            for d in 0..3 {
                (grid[d], frac[d]) = oracle::pos_fract(pos[9 + d], level.scale);
            }
            for c in 0..8 {
                let (g, _, _) = oracle::corner(grid, frac, c);
                let row = level.entry(g) as usize;
                probes.extend((0..f).map(|k| row * f + k));
            }
        }
        probes.extend((0..32).map(|_| rng.below(cfg.n_params() as u32) as usize));
        let numeric = central_difference(&table, &probes, 1e-2, |t| {
            weighted_sum(&hash_encode_forward(&cfg, &pos, t), &w)
        });
        let picked: Vec<f32> = probes.iter().map(|&i| analytic[i]).collect();
        assert!(picked.iter().any(|&g| g != 0.0));
        assert_gradients("d table", &picked, &numeric, 1e-4, 1e-3);
    }
}

/// Along one axis, inside a cell of every level, the encoding is exactly linear
/// in the coordinate, so central differences are exact up to rounding, as long
/// as no probe crosses a grid line: probes whose `pos = p * scale + 0.5` lies
/// within 2 eps scale of an integer at any level are skipped (about 20% of them
/// with eps = 1e-4). Rounding: the f32 outputs err by about 1e-7 and
/// `p * scale` by half an ulp of 256 (1.5e-5) against steps of 2 eps scale
/// (0.05 at the finest level), so relative 2e-3 of the largest gradient.
#[test]
fn oracle_position_gradient_matches_finite_differences() {
    let mut rng = Rng::new(22);
    let eps = 1e-4f32;
    for features in [1, 2, 4] {
        let cfg = test_config(features);
        let lv = levels(&cfg);
        let n = 48;
        let pos = rng.vec(3 * n, 0.0, 1.0);
        let table = rng.vec(cfg.n_params(), -1.0, 1.0);
        let w = rng.vec(n * cfg.n_output_dims(), -1.0, 1.0);
        let analytic = hash_encode_backward_position(&cfg, &pos, &table, &w);
        let probes: Vec<usize> = (0..3 * n)
            .filter(|&k| {
                lv.iter().all(|l| {
                    let x = pos[k] * l.scale + 0.5;
                    let margin = 2.0 * eps * l.scale;
                    let fr = x - x.floor();
                    fr > margin && fr < 1.0 - margin
                })
            })
            .collect();
        assert!(probes.len() >= 2 * n, "only {} probes kept", probes.len());
        let numeric = central_difference(&pos, &probes, eps, |p| {
            weighted_sum(&hash_encode_forward(&cfg, p, &table), &w)
        });
        let picked: Vec<f32> = probes.iter().map(|&i| analytic[i]).collect();
        assert_gradients("d positions", &picked, &numeric, 0.0, 2e-3);
    }
}

/// The kernel runs the oracle's f32 operations in the oracle's order (the cell
/// lookup is `precise`, so the same corners and fractions); each output is a
/// convex combination of 8 table values, so any reassociation or contraction a
/// driver applies costs a few ulps of the table's magnitude: relative 1e-5 of
/// the oracle's largest output.
#[test]
fn forward_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(31);
    for (features, sizes) in [
        (1, &common::ODD_SIZES[..]),
        (2, &common::ODD_SIZES[..]),
        (4, &common::ODD_SIZES[..]),
        (8, &[1000][..]),
    ] {
        let cfg = test_config(features);
        let variant = TableGradVariant::for_device(&ctx);
        let layouts = [BatchLayout::Rows, BatchLayout::Quads];
        for enc in layouts
            .iter()
            .flat_map(|&l| encodings_with(&ctx, &cfg, variant, l))
        {
            assert_eq!(enc.n_params(), cfg.n_params());
            let table = rng.vec(enc.n_params(), -1.0, 1.0);
            let table_buf = upload(&ctx, "table", &table);
            for &n in sizes {
                let pos = positions(&mut rng, n);
                let pos_buf = upload(&ctx, "positions", &pos);
                let out = ctx
                    .create_buffer("encoded", 4 * (n * enc.n_output_dims()) as u64)
                    .unwrap();
                let mut rec = ctx.recorder();
                enc.record_forward(&mut rec, &pos_buf, &table_buf, &out, n as u32)
                    .unwrap();
                ctx.submit(rec).unwrap();
                let want = hash_encode_forward(&cfg, &pos, &table);
                let width = enc.n_output_dims();
                let got = ctx.download::<f32>(&out).unwrap();
                let got = enc.output_layout().to_rows(&got[..n * width], n, width);
                let what = format!(
                    "forward {:?}/{} {:?} F={features} n={n}",
                    enc.mapping(),
                    enc.lane_block(),
                    enc.output_layout()
                );
                eprintln!("{what}: {}", compare(&got, &want));
                assert_close(&what, &got, &want, 0.0, 1e-5);
            }
        }
    }
    common::finish(ctx);
}

/// Checks a table gradient accumulated onto `start` against the oracle: each
/// entry within 1e-5 of its own sum of |terms| (see
/// `backward_table_matches_oracle_both_variants`).
fn check_table_gradient(
    what: &str,
    cfg: &HashGridConfig,
    pos: &[f32],
    d_out: &[f32],
    start: &[f32],
    got: &[f32],
) {
    check_table_gradient_footprint(what, cfg, pos, None, d_out, start, got)
}

/// [`check_table_gradient`] of a grid weighted by `footprint`, with one more
/// allowance where it is given: the kernel's weight and the oracle's may
/// differ by the f32 rounding of erf (absolute, under 6e-7: see
/// `erf_approximation_matches_reference`, and the GLSL exp may differ from
/// Rust's by a few ulps of 1), which is a large relative error on a faded
/// level's tiny weight; so each entry may also differ by 1e-6 of its sum of
/// unweighted |terms|.
fn check_table_gradient_footprint(
    what: &str,
    cfg: &HashGridConfig,
    pos: &[f32],
    footprint: Option<&[f32]>,
    d_out: &[f32],
    start: &[f32],
    got: &[f32],
) {
    let mut want = start.to_vec();
    hash_encode_backward_table_footprint(cfg, pos, footprint, d_out, &mut want);
    let abs_d_out: Vec<f32> = d_out.iter().map(|v| v.abs()).collect();
    let mut abs_sum: Vec<f32> = start.iter().map(|v| v.abs()).collect();
    hash_encode_backward_table_footprint(cfg, pos, footprint, &abs_d_out, &mut abs_sum);
    if footprint.is_some() {
        let mut unweighted = vec![0.0; start.len()];
        hash_encode_backward_table(cfg, pos, &abs_d_out, &mut unweighted);
        for (s, u) in abs_sum.iter_mut().zip(&unweighted) {
            *s += 0.1 * u;
        }
    }
    let mut worst = 0f64;
    for (i, ((&g, &w), &s)) in got.iter().zip(&want).zip(&abs_sum).enumerate() {
        let d = (g as f64 - w as f64).abs();
        assert!(
            d <= 1e-5 * s as f64,
            "{what}: [{i}] got {g}, want {w}, |diff| {d:.3e} > 1e-5 * {s}"
        );
        if s > 0.0 {
            worst = worst.max(d / s as f64);
        }
    }
    eprintln!(
        "{what}: {}; worst |diff| / sum|terms| {worst:.2e}",
        compare(got, &want)
    );
}

/// Both table-gradient kernels add with atomics, so the order of each entry's
/// additions differs from the oracle's sample order and varies from run to
/// run. Two f32 sums of the same k terms in different orders differ by at most
/// about 2 k u sum|terms| (u = 2^-24) and, in practice, by a few sqrt(k) u
/// sum|terms|; the coarsest level here takes up to about 9000 additions per
/// entry (sqrt(k) u = 6e-6). So each entry must be within 1e-5 of its own sum
/// of |terms| (the oracle run on |d_out|, plus any starting value): loose
/// enough for any order, tight enough to catch a lost contribution of
/// typical size (weight 1/8 times |d_out| 1/2, against 1e-5 of the coarsest
/// entries' sum|terms| of about 550 at n = 70001, F = 1).
#[test]
fn backward_table_matches_oracle_both_variants() {
    let ctx = common::context();
    assert!(ctx.info().float_atomic_add, "lavapipe has float atomics");
    let mut rng = Rng::new(41);
    for variant in [TableGradVariant::FloatAtomic, TableGradVariant::CompareSwap] {
        for features in [1, 2, 4] {
            let cfg = test_config(features);
            for enc in encodings(&ctx, &cfg, variant) {
                assert_eq!(enc.variant(), variant);
                for &n in &common::ODD_SIZES {
                    let pos = positions(&mut rng, n);
                    let d_out = rng.vec(n * enc.n_output_dims(), -1.0, 1.0);
                    let start = start_table(&mut rng, n, enc.n_params());
                    let pos_buf = upload(&ctx, "positions", &pos);
                    let d_out_buf = upload(&ctx, "d_encoded", &d_out);
                    let d_table = if n == 37 {
                        upload(&ctx, "d_table", &start)
                    } else {
                        ctx.create_buffer("d_table", 4 * enc.n_params() as u64)
                            .unwrap()
                    };
                    let mut rec = ctx.recorder();
                    if n != 37 {
                        // Dirty it first so the fill is what zeroes it.
                        rec.fill(&d_table, 0x7fc0_0000);
                        rec.fill(&d_table, 0);
                    }
                    enc.record_backward_table(&mut rec, &pos_buf, &d_out_buf, &d_table, n as u32)
                        .unwrap();
                    ctx.submit(rec).unwrap();
                    let got = ctx.download::<f32>(&d_table).unwrap();
                    let what = format!(
                        "d_table {variant:?} {:?}/{} F={features} n={n}",
                        enc.mapping(),
                        enc.lane_block()
                    );
                    check_table_gradient(&what, &cfg, &pos, &d_out, &start, &got);
                }
            }
        }
    }
    common::finish(ctx);
}

/// Runs `enc`'s backward pass to the table over `pos` and `d_out` onto a
/// d_table holding `start` and returns it.
fn backward_table(
    ctx: &Context,
    enc: &HashEncoding,
    pos: &[f32],
    d_out: &[f32],
    start: &[f32],
) -> Vec<f32> {
    let pos_buf = upload(ctx, "positions", pos);
    let d_out_buf = upload(ctx, "d_encoded", d_out);
    let d_table = upload(ctx, "d_table", start);
    let n = (pos.len() / 3) as u32;
    let mut rec = ctx.recorder();
    enc.record_backward_table(&mut rec, &pos_buf, &d_out_buf, &d_table, n)
        .unwrap();
    ctx.submit(rec).unwrap();
    ctx.download::<f32>(&d_table).unwrap()
}

/// The non-atomic variant ([`TableGradVariant::Partials`]) against the oracle
/// with the atomic variants' tolerance (its per-entry order differs from the
/// oracle's too: chunk by chunk, then the copies in order), over level blocks
/// of 1, 3 and all levels and several partial-copy counts, including one copy
/// and more copies than a small n has subgroups. Its result must not change
/// from run to run (a fixed order everywhere), and a second run must see the
/// partial copies zeroed again.
#[test]
fn backward_table_partials_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(42);
    let cfg = test_config(2);
    for (block, groups) in [(1, 4), (3, 1), (3, 7), (cfg.n_levels, 64)] {
        let enc = HashEncoding::with_partial_groups(&ctx, &cfg, block, groups).unwrap();
        assert_eq!(
            (enc.variant(), enc.mapping(), enc.lane_block()),
            (TableGradVariant::Partials, Mapping::LanePerSample, block)
        );
        assert_eq!(enc.partial_groups(), Some((groups, groups)));
        for &n in &common::ODD_SIZES {
            let pos = positions(&mut rng, n);
            let d_out = rng.vec(n * enc.n_output_dims(), -1.0, 1.0);
            let start = start_table(&mut rng, n, enc.n_params());
            let got = backward_table(&ctx, &enc, &pos, &d_out, &start);
            let what = format!("d_table Partials {block} levels x {groups} copies n={n}");
            check_table_gradient(&what, &cfg, &pos, &d_out, &start, &got);
            let again = backward_table(&ctx, &enc, &pos, &d_out, &start);
            common::assert_bits_equal(&format!("{what}: a second run"), &got, &again);
        }
    }
    common::finish(ctx);
}

/// The fixed-point variant ([`TableGradVariant::FixedPoint`], reproducible
/// training) on both mappings, against the float oracle with
/// the atomic variants' tolerance and against its own oracle
/// (`hash_encode_backward_table_fixed`: the same integer sums) within the
/// fixed-point rounding: the final f32 rounding of the sum and of its
/// addition to `d_table` (2 u of the entry's sum of |terms|), the lane
/// kernel's float merge of up to 8 lanes' terms (8 u) and the kernel's corner
/// weights against Rust's (a few u), so 2^-20 of the sum of |terms|, plus
/// 2^-49 for each term below 2^-25 (at most n * 8 terms per entry). The
/// result must not change from run to run, and a second run must find the
/// accumulators zeroed again.
#[test]
fn backward_table_fixed_point_matches_oracle() {
    let ctx = common::context();
    assert!(
        ctx.info().int64_atomics,
        "lavapipe has 64-bit buffer atomics"
    );
    let mut rng = Rng::new(44);
    // F = 2 on every mapping and size; F = 1 and 4 (level per invocation
    // only) on the smaller sizes, to keep the test short.
    for features in [1, 2, 4] {
        let cfg = test_config(features);
        let sizes: &[usize] = if features == 2 {
            &common::ODD_SIZES
        } else {
            &common::ODD_SIZES[..3]
        };
        for enc in encodings(&ctx, &cfg, TableGradVariant::FixedPoint) {
            assert_eq!(enc.variant(), TableGradVariant::FixedPoint);
            for &n in sizes {
                let pos = positions(&mut rng, n);
                let d_out = rng.vec(n * enc.n_output_dims(), -1.0, 1.0);
                let start = start_table(&mut rng, n, enc.n_params());
                let got = backward_table(&ctx, &enc, &pos, &d_out, &start);
                let what = format!(
                    "d_table FixedPoint {:?}/{} F={features} n={n}",
                    enc.mapping(),
                    enc.lane_block()
                );
                check_table_gradient(&what, &cfg, &pos, &d_out, &start, &got);
                let mut want = start.clone();
                hash_encode_backward_table_fixed(&cfg, &pos, None, &d_out, &mut want);
                let abs_d_out: Vec<f32> = d_out.iter().map(|v| v.abs()).collect();
                let mut abs_sum: Vec<f32> = start.iter().map(|v| v.abs()).collect();
                hash_encode_backward_table(&cfg, &pos, &abs_d_out, &mut abs_sum);
                let atol = 8.0 * n as f64 * 2f64.powi(-49);
                for (i, ((&g, &w), &s)) in got.iter().zip(&want).zip(&abs_sum).enumerate() {
                    let d = (g as f64 - w as f64).abs();
                    assert!(
                        d <= 2f64.powi(-20) * s as f64 + atol,
                        "{what}: [{i}] got {g}, fixed-point oracle {w}, |diff| {d:.3e} > \
                         2^-20 * {s} + {atol:.1e}"
                    );
                }
                let again = backward_table(&ctx, &enc, &pos, &d_out, &start);
                common::assert_bits_equal(&format!("{what}: a second run"), &got, &again);
            }
        }
    }
    common::finish(ctx);
}

/// Lanes of one subgroup that hit the same entry at the same time must be
/// merged before the read-modify-write, or all but one lose their term (the
/// Partials variant), and lanes whose samples share a cell merge before their
/// atomics (`MERGE_STEP` in glsl/common/hash_encode_bwd_table_lane.glsl), where
/// a term must not be counted twice. Here everything collides: a grid whose
/// finest levels hash into 16 entries (so corners of one sample collide too),
/// samples packed into one coarse cell, samples alternating between two points
/// (half the lanes agree), identical samples (every lane agrees at every
/// level), and samples marching along rays (runs of consecutive lanes in one
/// coarse cell, each lane its own cell at the fine levels); n = 4099 and 70001
/// are no multiple of the subgroup or of the chunk. With one point every term
/// of an entry lands in one f32 accumulator for the atomic variants, whose
/// running sum of k terms drifts by up to k u of itself (u = 2^-24): at k =
/// 70001 that measured about 9e-5 with or without the merge, beyond the 1e-5
/// check, so they take k = 4099 there.
#[test]
fn backward_table_lane_kernels_merge_collisions() {
    let ctx = common::context();
    let mut rng = Rng::new(43);
    // Levels of resolution 2 to 32, all but the coarsest hashed into 16 entries.
    let tiny = HashGridConfig::from_max_resolution(4, 2, 4, 2, 32);
    let cfg = test_config(2);
    let mut cases = Vec::new();
    for (cfg, block, groups) in [(tiny, 1, 3), (tiny, 4, 8), (cfg, 1, 5), (cfg, 3, 2)] {
        let enc = HashEncoding::with_partial_groups(&ctx, &cfg, block, groups).unwrap();
        cases.push((
            cfg,
            enc,
            format!("Partials {block} levels x {groups} copies"),
            70_001,
        ));
    }
    for variant in [TableGradVariant::FloatAtomic, TableGradVariant::CompareSwap] {
        for (cfg, block) in [(tiny, 1), (tiny, 4), (cfg, 1), (cfg, 3)] {
            let enc = HashEncoding::with_lane_block(&ctx, &cfg, variant, block, BatchLayout::Rows)
                .unwrap();
            cases.push((cfg, enc, format!("{variant:?} {block} levels"), 4099));
        }
    }
    for (cfg, enc, what, one_point_n) in &cases {
        check_collisions(&ctx, enc, cfg, what, *one_point_n, &mut rng);
    }
    drop(cases);
    common::finish(ctx);
}

/// `enc`'s table gradient against the oracle where lanes collide (see
/// `backward_table_lane_kernels_merge_collisions`); `one_point_n` samples in
/// the one-point case.
fn check_collisions(
    ctx: &Context,
    enc: &HashEncoding,
    cfg: &HashGridConfig,
    label: &str,
    one_point_n: usize,
    rng: &mut Rng,
) {
    for (case, n) in [
        ("one cell", 4099),
        ("two points", 4099),
        ("one point", one_point_n),
        ("rays", 4099),
    ] {
        let pos: Vec<f32> = match case {
            "one cell" => rng.vec(3 * n, 0.40, 0.41),
            "two points" => (0..n)
                .flat_map(|i| {
                    if i % 2 == 0 {
                        [0.3, 0.6, 0.2]
                    } else {
                        [0.7, 0.1, 0.9]
                    }
                })
                .collect(),
            // Rays of 37 samples 0.004 apart from random starts.
            "rays" => {
                let mut out = Vec::with_capacity(3 * n);
                let (mut o, mut dir) = ([0f32; 3], [0f32; 3]);
                for i in 0..n {
                    if i % 37 == 0 {
                        let r = rng.vec(6, 0.0, 1.0);
                        o = [0.2 + 0.6 * r[0], 0.2 + 0.6 * r[1], 0.2 + 0.6 * r[2]];
                        dir = [r[3] - 0.5, r[4] - 0.5, r[5] - 0.5];
                    }
                    let t = 0.004 * (i % 37) as f32;
                    out.extend((0..3).map(|d| (o[d] + t * dir[d]).clamp(0.0, 1.0)));
                }
                out
            }
            _ => [0.123f32, 0.456, 0.789].repeat(n),
        };
        // Positive gradients: a lost term cannot cancel against another.
        let d_out = rng.vec(n * enc.n_output_dims(), 0.5, 1.0);
        let start = vec![0.0; enc.n_params()];
        let got = backward_table(ctx, enc, &pos, &d_out, &start);
        let what = format!(
            "d_table {label} {case} L={} T=2^{} n={n}",
            cfg.n_levels, cfg.log2_hashmap_size
        );
        // Where samples repeat, the oracle's running f32 sum of thousands
        // of equal terms drifts by up to k u of the sum (about 1e-4 here),
        // which is the reference's error, not the kernel's: the oracle then
        // runs on each distinct point once with its d_out summed in f64,
        // the same gradient by linearity, rounded a few times only.
        let (pos, d_out) = match case {
            "one cell" | "rays" => (pos, d_out),
            _ => {
                let distinct = if case == "one point" { 1 } else { 2 };
                let dims = enc.n_output_dims();
                let mut sum = vec![0f64; distinct * dims];
                for (i, row) in d_out.chunks(dims).enumerate() {
                    for (s, &v) in sum[(i % distinct) * dims..].iter_mut().zip(row) {
                        *s += v as f64;
                    }
                }
                let sum: Vec<f32> = sum.iter().map(|&v| v as f32).collect();
                (pos[..3 * distinct].to_vec(), sum)
            }
        };
        check_table_gradient(&what, cfg, &pos, &d_out, &start, &got);
    }
}

/// The partials variant exists for the lane-per-sample mapping only; other
/// combinations fail with an explanation instead of building something wrong.
#[test]
fn partials_need_the_lane_mapping() {
    let ctx = common::context();
    let cfg = test_config(2);
    let err = HashEncoding::with_options(
        &ctx,
        &cfg,
        TableGradVariant::Partials,
        Mapping::LevelPerInvocation,
    )
    .err()
    .expect("Partials on LevelPerInvocation must be refused");
    assert!(err.to_string().contains("LanePerSample"), "{err}");
    // F = 4 cannot use the lane mapping at all.
    assert!(HashEncoding::with_partial_groups(&ctx, &test_config(4), 1, 4).is_err());
    assert!(HashEncoding::with_partial_groups(&ctx, &cfg, 1, 0).is_err());
    common::finish(ctx);
}

/// The kernel runs the oracle's f32 operations in the oracle's order (corners,
/// then levels; the same cell, since the lookup is `precise`). Each component
/// sums 8 L F terms of size up to scale_l |d_out| |table|; any reassociation or
/// contraction a driver applies costs a few ulps of the largest terms, which
/// are of the order of the largest component: relative 1e-5 of the oracle's
/// largest component.
#[test]
fn backward_position_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(51);
    for features in [1, 2, 4] {
        let cfg = test_config(features);
        for enc in encodings(&ctx, &cfg, TableGradVariant::for_device(&ctx)) {
            let table = rng.vec(enc.n_params(), -1.0, 1.0);
            let table_buf = upload(&ctx, "table", &table);
            for &n in &common::ODD_SIZES {
                let pos = positions(&mut rng, n);
                let d_out = rng.vec(n * enc.n_output_dims(), -1.0, 1.0);
                let pos_buf = upload(&ctx, "positions", &pos);
                let d_out_buf = upload(&ctx, "d_encoded", &d_out);
                let d_pos = upload(&ctx, "d_pos", &vec![f32::NAN; 3 * n]);
                let mut rec = ctx.recorder();
                enc.record_backward_position(
                    &mut rec, &pos_buf, &table_buf, &d_out_buf, &d_pos, n as u32,
                )
                .unwrap();
                ctx.submit(rec).unwrap();
                let want = hash_encode_backward_position(&cfg, &pos, &table, &d_out);
                let got = ctx.download::<f32>(&d_pos).unwrap();
                let what = format!(
                    "d_pos {:?}/{} F={features} n={n}",
                    enc.mapping(),
                    enc.lane_block()
                );
                eprintln!("{what}: {}", compare(&got, &want));
                assert_close(&what, &got, &want, 0.0, 1e-5);
            }
        }
    }
    common::finish(ctx);
}

/// Inputs larger than one dispatch's workgroup count are split into several
/// dispatches (forced small here); all three passes in one recording, each
/// reading what the previous wrote, so the derived barriers are exercised too.
#[test]
fn chunked_dispatches_match_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(61);
    let cfg = test_config(2);
    // The device's variant, and the partials variant (whose sum kernel is
    // chunked over the entries and whose scatter gets at most 3 copies here).
    for partials in [false, true] {
        let mut enc = if partials {
            HashEncoding::with_partial_groups(&ctx, &cfg, 1, 8).unwrap()
        } else {
            HashEncoding::new(&ctx, &cfg).unwrap()
        };
        enc.limit_groups_for_test(3);
        let n = 5001;
        let pos = positions(&mut rng, n);
        let table = rng.vec(enc.n_params(), -1.0, 1.0);
        let pos_buf = upload(&ctx, "positions", &pos);
        let table_buf = upload(&ctx, "table", &table);
        let out = ctx
            .create_buffer("encoded", 4 * (n * enc.n_output_dims()) as u64)
            .unwrap();
        let d_table = ctx
            .create_buffer("d_table", 4 * enc.n_params() as u64)
            .unwrap();
        let d_pos = ctx.create_buffer("d_pos", 4 * 3 * n as u64).unwrap();
        // The encoding itself serves as d_out: a loss of 0.5 |encoded|^2.
        let mut rec = ctx.recorder();
        enc.record_forward(&mut rec, &pos_buf, &table_buf, &out, n as u32)
            .unwrap();
        rec.fill(&d_table, 0);
        enc.record_backward_table(&mut rec, &pos_buf, &out, &d_table, n as u32)
            .unwrap();
        enc.record_backward_position(&mut rec, &pos_buf, &table_buf, &out, &d_pos, n as u32)
            .unwrap();
        ctx.submit(rec).unwrap();
        let what = format!("chunked {:?}", enc.variant());
        let encoded = hash_encode_forward(&cfg, &pos, &table);
        assert_close(
            &format!("{what} forward"),
            &ctx.download::<f32>(&out).unwrap(),
            &encoded,
            0.0,
            1e-5,
        );
        let mut want = vec![0.0; enc.n_params()];
        hash_encode_backward_table(&cfg, &pos, &encoded, &mut want);
        // Few additions per entry here (n = 5001), so a relative 1e-5 of the magnitude holds.
        assert_close(
            &format!("{what} d_table"),
            &ctx.download::<f32>(&d_table).unwrap(),
            &want,
            0.0,
            1e-5,
        );
        let want = hash_encode_backward_position(&cfg, &pos, &table, &encoded);
        assert_close(
            &format!("{what} d_pos"),
            &ctx.download::<f32>(&d_pos).unwrap(),
            &want,
            0.0,
            1e-5,
        );
        drop((enc, pos_buf, table_buf, out, d_table, d_pos));
    }
    common::finish(ctx);
}

/// The device's variant is the default; buffers too small for `n` samples are
/// refused before anything is recorded.
#[test]
fn small_buffers_are_rejected() {
    let ctx = common::context();
    let cfg = test_config(2);
    let enc = HashEncoding::new(&ctx, &cfg).unwrap();
    // lavapipe has float atomics, so the default is the float-atomic kernel.
    assert_eq!(enc.variant(), TableGradVariant::FloatAtomic);
    let n = 10u32;
    let pos = ctx.create_buffer("positions", 4 * 3 * n as u64).unwrap();
    let table = ctx
        .create_buffer("table", 4 * enc.n_params() as u64)
        .unwrap();
    let short = ctx.create_buffer("short", 4 * 3 * n as u64).unwrap();
    let mut rec = ctx.recorder();
    assert!(enc
        .record_forward(&mut rec, &pos, &table, &short, n)
        .is_err());
    assert!(enc
        .record_forward(&mut rec, &short, &short, &short, n)
        .is_err());
    assert!(enc
        .record_backward_table(&mut rec, &pos, &short, &table, n)
        .is_err());
    drop(rec);
    drop((enc, pos, table, short));
    common::finish(ctx);
}

/// Quads need L * F to be a multiple of 4: 3 levels of 1 feature are refused
/// with an error naming the rule, 3 levels of 4 features are taken.
#[test]
fn quads_need_a_width_of_a_multiple_of_4() {
    let ctx = common::context();
    let variant = TableGradVariant::for_device(&ctx);
    for (features, ok) in [(1, false), (4, true)] {
        let cfg = HashGridConfig::from_max_resolution(3, features, 12, 4, 32);
        let got = HashEncoding::with_output_layout(
            &ctx,
            &cfg,
            variant,
            Mapping::LevelPerInvocation,
            BatchLayout::Quads,
        );
        match got {
            Ok(_) => assert!(ok, "3 x {features} accepted"),
            Err(e) => {
                assert!(!ok, "3 x {features}: {e}");
                assert!(e.to_string().contains("multiple of 4"), "{e}");
            }
        }
    }
    common::finish(ctx);
}

// ---------------------------------------------------------------------------
// Footprint weighting (Zip-NeRF's anti-aliased grid, `instant_ngp_mip`).

/// erf(x) in f64 from the series erf(x) = 2/sqrt(pi) exp(-x^2) sum_n 2^n
/// x^(2n+1) / (1 3 5 ... (2n+1)) (Abramowitz and Stegun 7.1.6): every term is
/// positive, so it is accurate to f64 rounding for x >= 0, unlike the
/// alternating Taylor series; summed until the terms stop mattering.
fn erf_reference(x: f64) -> f64 {
    if x > 6.0 {
        // 1 - erf(6) = 2e-17: 1 in f64; the series' sum would overflow.
        return 1.0;
    }
    let mut term = x;
    let mut sum = x;
    let mut n = 0.0;
    while term > 1e-17 * sum || n < 2.0 * x * x {
        n += 1.0;
        term *= 2.0 * x * x / (2.0 * n + 1.0);
        sum += term;
    }
    2.0 / std::f64::consts::PI.sqrt() * (-x * x).exp() * sum
}

/// The reference itself against tabulated values (Abramowitz and Stegun
/// table 7.1), then the shared approximation (7.1.26, which the kernels run
/// in GLSL with the same coefficients) against it on [0, 6]: its stated bound
/// 1.5e-7 plus f32 rounding, worst near x = 0, where `1 - poly exp(-x^2)`
/// cancels (poly exp(-x^2) is about 1, and its Horner terms reach 1.45, each
/// rounded to half an ulp, 6e-8 to 1.2e-7): 6e-7 in all. The weights this
/// feeds are at most 1, so that is an absolute error of 6e-7 on a weight.
#[test]
fn erf_approximation_matches_reference() {
    for (x, want) in [
        (0.5, 0.520_499_877_8),
        (1.0, 0.842_700_792_9),
        (2.0, 0.995_322_265_0),
        (3.0, 0.999_977_909_5),
    ] {
        assert!((erf_reference(x) - want).abs() < 1e-10, "erf({x})");
    }
    assert_eq!(erf_reference(0.0), 0.0);
    let mut worst = 0f64;
    for k in 0..=6000 {
        let x = k as f32 * 1e-3;
        let d = (erf(x) as f64 - erf_reference(x as f64)).abs();
        assert!(
            d < 6e-7,
            "erf({x}): {} vs {}",
            erf(x),
            erf_reference(x as f64)
        );
        worst = worst.max(d);
    }
    eprintln!("erf approximation: worst |error| {worst:.2e} on [0, 6]");
    assert_eq!(erf(8.0), 1.0);
}

/// The oracle's level weights are Zip-NeRF's erf(1 / sqrt(8 sigma^2 n^2))
/// evaluated directly (in f64, from the reference erf), within the
/// approximation's error; sigma = 0 gives exactly 1, the weight falls with
/// sigma and with the level's resolution, and vanishes where the footprint
/// spans many cells.
#[test]
fn footprint_weights_match_direct_erf() {
    let lv = levels(&test_config(2));
    for l in &lv {
        assert_eq!(footprint_weight(0.0, l.scale), 1.0);
        let mut last = 1.0f32;
        for k in 0..200 {
            let sigma = 1e-5f32 * 1.1f32.powi(k);
            let w = footprint_weight(sigma, l.scale);
            let n = l.scale as f64;
            let s = sigma as f64;
            let direct = erf_reference(1.0 / (8.0 * s * s * n * n).sqrt());
            assert!(
                (w as f64 - direct).abs() < 6e-7,
                "sigma {sigma} scale {}: {w} vs {direct}",
                l.scale
            );
            assert!(w <= last, "not falling at sigma {sigma}");
            last = w;
        }
    }
    // A footprint of 100 cells: erf(1 / (sqrt(8) 100)) = 0.004.
    let fine = lv.last().unwrap().scale;
    assert!(footprint_weight(100.0 / fine, fine) < 5e-3);
    // A footprint of a tenth of a cell leaves the level alone.
    assert!(footprint_weight(0.1 / fine, fine) > 0.999_99);
    // Coarse levels keep more weight than fine ones.
    assert!(footprint_weight(0.01, lv[0].scale) > footprint_weight(0.01, fine));
}

/// Footprints for `n` samples: every fifth 0 (the unweighted grid), the
/// others log-uniform in [1e-4, 1] grid units, from well inside the finest
/// cell (1/255) to several times the coarsest (1/3), so every level is seen
/// kept, faded and gone.
fn footprints(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| {
            if i % 5 == 0 {
                0.0
            } else {
                10f32.powf(rng.range(-4.0, 0.0))
            }
        })
        .collect()
}

/// The weighted oracle forward is the plain one with each level's features
/// times the directly evaluated erf weight; sigma = 0 everywhere is exactly
/// the plain grid.
#[test]
fn oracle_footprint_forward_weights_each_level() {
    let mut rng = Rng::new(71);
    let cfg = test_config(2);
    let lv = levels(&cfg);
    let n = 500;
    let pos = positions(&mut rng, n);
    let table = rng.vec(cfg.n_params(), -1.0, 1.0);
    let fp = footprints(&mut rng, n);
    let plain = hash_encode_forward(&cfg, &pos, &table);
    let zero = hash_encode_forward_footprint(&cfg, &pos, Some(&vec![0.0; n]), &table);
    assert_eq!(zero, plain);
    let got = hash_encode_forward_footprint(&cfg, &pos, Some(&fp), &table);
    let width = cfg.n_output_dims();
    let (mut faded, mut kept) = (0, 0);
    for (i, &sigma) in fp.iter().enumerate() {
        for (l, level) in lv.iter().enumerate() {
            let s = sigma as f64;
            let n_l = level.scale as f64;
            let w = if s == 0.0 {
                1.0
            } else {
                erf_reference(1.0 / (8.0 * s * s * n_l * n_l).sqrt())
            };
            faded += (w < 0.01) as usize;
            kept += (w > 0.99) as usize;
            for f in 0..2 {
                let k = i * width + 2 * l + f;
                let want = plain[k] as f64 * w;
                assert!(
                    (got[k] as f64 - want).abs() <= 1e-6 * (1.0 + want.abs()),
                    "sample {i} level {l}: {} vs {want}",
                    got[k]
                );
            }
        }
    }
    assert!(
        faded > n / 10 && kept > n,
        "{faded} level weights below 0.01 and {kept} above 0.99"
    );
}

/// The weighted backward passes against central differences of the weighted
/// forward (the footprint held fixed: it gets no gradient), as the plain
/// tests above do: the encoding stays linear in the table and, inside a
/// cell, in the position.
#[test]
fn oracle_footprint_gradients_match_finite_differences() {
    let mut rng = Rng::new(72);
    let eps = 1e-4f32;
    for features in [1, 2] {
        let cfg = test_config(features);
        let lv = levels(&cfg);
        let n = 48;
        let pos = rng.vec(3 * n, 0.0, 1.0);
        let fp = footprints(&mut rng, n);
        let table = rng.vec(cfg.n_params(), -1.0, 1.0);
        let w = rng.vec(n * cfg.n_output_dims(), -1.0, 1.0);
        // The table: every parameter, most untouched (0), all touched ones seen.
        let mut analytic = vec![0.0; cfg.n_params()];
        hash_encode_backward_table_footprint(&cfg, &pos, Some(&fp), &w, &mut analytic);
        let mut probes: Vec<usize> = (0..cfg.n_params())
            .filter(|&i| analytic[i] != 0.0)
            .step_by(7)
            .collect();
        probes.extend((0..32).map(|_| rng.below(cfg.n_params() as u32) as usize));
        let numeric = central_difference(&table, &probes, 1e-2, |t| {
            weighted_sum(&hash_encode_forward_footprint(&cfg, &pos, Some(&fp), t), &w)
        });
        let picked: Vec<f32> = probes.iter().map(|&i| analytic[i]).collect();
        assert!(picked.iter().filter(|&&g| g != 0.0).count() > 50);
        assert_gradients("d table (footprint)", &picked, &numeric, 1e-4, 1e-3);
        // The positions, away from grid lines (see the plain test).
        let analytic = hash_encode_backward_position_footprint(&cfg, &pos, Some(&fp), &table, &w);
        let probes: Vec<usize> = (0..3 * n)
            .filter(|&k| {
                lv.iter().all(|l| {
                    let x = pos[k] * l.scale + 0.5;
                    let margin = 2.0 * eps * l.scale;
                    let fr = x - x.floor();
                    fr > margin && fr < 1.0 - margin
                })
            })
            .collect();
        assert!(probes.len() >= 2 * n, "only {} probes kept", probes.len());
        let numeric = central_difference(&pos, &probes, eps, |p| {
            weighted_sum(
                &hash_encode_forward_footprint(&cfg, p, Some(&fp), &table),
                &w,
            )
        });
        let picked: Vec<f32> = probes.iter().map(|&i| analytic[i]).collect();
        assert_gradients("d positions (footprint)", &picked, &numeric, 0.0, 2e-3);
        // Weighting changes the gradient (a test that could not fail otherwise).
        let plain = hash_encode_backward_position(&cfg, &pos, &table, &w);
        assert!(plain
            .iter()
            .zip(&analytic)
            .any(|(a, b)| (a - b).abs() > 1e-3));
    }
}

/// Sizes for the footprint kernel tests: odd, spanning many workgroups.
const FOOTPRINT_SIZES: [usize; 3] = [1, 37, 4099];

/// The weighted kernels, every mapping (level per invocation; lane per
/// sample in blocks of 1, 3 and all levels) and output layout, against the
/// weighted oracle, with the plain tests' tolerances (the weight is one more
/// factor of at most 1, computed by the same erf approximation in f32; the
/// GLSL exp may differ from Rust's by a few ulps, which the weight carries as
/// relative error of about 1e-7). Also: the weighted kernel with all
/// footprints 0 gives the plain kernel's encoding to the bit.
#[test]
fn footprint_forward_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(73);
    for features in [1, 2, 4] {
        let plain_cfg = test_config(features);
        let cfg = HashGridConfig {
            footprint_weighting: true,
            ..plain_cfg
        };
        let variant = TableGradVariant::for_device(&ctx);
        for layout in [BatchLayout::Rows, BatchLayout::Quads] {
            let plain_encs = encodings_with(&ctx, &plain_cfg, variant, layout);
            for (enc, plain) in encodings_with(&ctx, &cfg, variant, layout)
                .iter()
                .zip(&plain_encs)
            {
                assert!(enc.footprint_weighting() && !plain.footprint_weighting());
                let table = rng.vec(enc.n_params(), -1.0, 1.0);
                let table_buf = upload(&ctx, "table", &table);
                let width = enc.n_output_dims();
                for &n in &FOOTPRINT_SIZES {
                    let pos = positions(&mut rng, n);
                    let fp = footprints(&mut rng, n);
                    let pos_buf = upload(&ctx, "positions", &pos);
                    let fp_buf = upload(&ctx, "footprint", &fp);
                    let zero_buf = upload(&ctx, "zero footprint", &vec![0.0; n]);
                    let bytes = 4 * (n * width) as u64;
                    let out = ctx.create_buffer("encoded", bytes).unwrap();
                    let out0 = ctx.create_buffer("encoded sigma 0", bytes).unwrap();
                    let out_plain = ctx.create_buffer("encoded plain", bytes).unwrap();
                    let mut rec = ctx.recorder();
                    let m = n as u32;
                    enc.record_forward_footprint(
                        &mut rec,
                        &pos_buf,
                        Some(&fp_buf),
                        &table_buf,
                        &out,
                        m,
                    )
                    .unwrap();
                    enc.record_forward_footprint(
                        &mut rec,
                        &pos_buf,
                        Some(&zero_buf),
                        &table_buf,
                        &out0,
                        m,
                    )
                    .unwrap();
                    plain
                        .record_forward(&mut rec, &pos_buf, &table_buf, &out_plain, m)
                        .unwrap();
                    ctx.submit(rec).unwrap();
                    let rows = |b: &Buffer| {
                        let v = ctx.download::<f32>(b).unwrap();
                        enc.output_layout().to_rows(&v[..n * width], n, width)
                    };
                    let want = hash_encode_forward_footprint(&cfg, &pos, Some(&fp), &table);
                    let what = format!(
                        "footprint forward {:?}/{} {layout:?} F={features} n={n}",
                        enc.mapping(),
                        enc.lane_block()
                    );
                    let got = rows(&out);
                    eprintln!("{what}: {}", compare(&got, &want));
                    assert_close(&what, &got, &want, 0.0, 1e-5);
                    let (zero, plain_out) = (rows(&out0), rows(&out_plain));
                    common::assert_bits_equal(
                        &format!("{what}: sigma = 0 against the plain grid"),
                        &zero,
                        &plain_out,
                    );
                }
            }
        }
    }
    common::finish(ctx);
}

/// The weighted backward to the table, every variant (float atomics,
/// compare-and-swap, the non-atomic partial copies) and mapping, against the
/// weighted oracle with the plain tests' per-entry bound.
#[test]
fn footprint_backward_table_matches_oracle_every_variant() {
    let ctx = common::context();
    let mut rng = Rng::new(74);
    for features in [1, 2] {
        let cfg = HashGridConfig {
            footprint_weighting: true,
            ..test_config(features)
        };
        let mut encs = Vec::new();
        for variant in [TableGradVariant::FloatAtomic, TableGradVariant::CompareSwap] {
            encs.extend(encodings(&ctx, &cfg, variant));
        }
        if features == 2 {
            encs.push(HashEncoding::with_partial_groups(&ctx, &cfg, 3, 2).unwrap());
        }
        for enc in &encs {
            for &n in &FOOTPRINT_SIZES {
                let pos = positions(&mut rng, n);
                let fp = footprints(&mut rng, n);
                let d_out = rng.vec(n * enc.n_output_dims(), -1.0, 1.0);
                let start = start_table(&mut rng, n, enc.n_params());
                let pos_buf = upload(&ctx, "positions", &pos);
                let fp_buf = upload(&ctx, "footprint", &fp);
                let d_out_buf = upload(&ctx, "d_encoded", &d_out);
                let d_table = upload(&ctx, "d_table", &start);
                let mut rec = ctx.recorder();
                enc.record_backward_table_footprint(
                    &mut rec,
                    &pos_buf,
                    Some(&fp_buf),
                    &d_out_buf,
                    &d_table,
                    n as u32,
                )
                .unwrap();
                ctx.submit(rec).unwrap();
                let got = ctx.download::<f32>(&d_table).unwrap();
                let what = format!(
                    "footprint d_table {:?} {:?}/{} F={features} n={n}",
                    enc.variant(),
                    enc.mapping(),
                    enc.lane_block()
                );
                check_table_gradient_footprint(&what, &cfg, &pos, Some(&fp), &d_out, &start, &got);
            }
        }
    }
    common::finish(ctx);
}

/// The weighted backward to the positions, both mappings, against the
/// weighted oracle (the plain test's tolerance).
#[test]
fn footprint_backward_position_matches_oracle() {
    let ctx = common::context();
    let mut rng = Rng::new(75);
    for features in [1, 2] {
        let cfg = HashGridConfig {
            footprint_weighting: true,
            ..test_config(features)
        };
        for enc in encodings(&ctx, &cfg, TableGradVariant::for_device(&ctx)) {
            let table = rng.vec(enc.n_params(), -1.0, 1.0);
            let table_buf = upload(&ctx, "table", &table);
            for &n in &FOOTPRINT_SIZES {
                let pos = positions(&mut rng, n);
                let fp = footprints(&mut rng, n);
                let d_out = rng.vec(n * enc.n_output_dims(), -1.0, 1.0);
                let pos_buf = upload(&ctx, "positions", &pos);
                let fp_buf = upload(&ctx, "footprint", &fp);
                let d_out_buf = upload(&ctx, "d_encoded", &d_out);
                let d_pos = upload(&ctx, "d_pos", &vec![f32::NAN; 3 * n]);
                let mut rec = ctx.recorder();
                enc.record_backward_position_footprint(
                    &mut rec,
                    &pos_buf,
                    Some(&fp_buf),
                    &table_buf,
                    &d_out_buf,
                    &d_pos,
                    n as u32,
                )
                .unwrap();
                ctx.submit(rec).unwrap();
                let want =
                    hash_encode_backward_position_footprint(&cfg, &pos, Some(&fp), &table, &d_out);
                let got = ctx.download::<f32>(&d_pos).unwrap();
                let what = format!(
                    "footprint d_pos {:?}/{} F={features} n={n}",
                    enc.mapping(),
                    enc.lane_block()
                );
                eprintln!("{what}: {}", compare(&got, &want));
                assert_close(&what, &got, &want, 0.0, 1e-5);
            }
        }
    }
    common::finish(ctx);
}

/// A weighted grid recorded without footprints, a plain grid given one, and
/// a footprint buffer shorter than n are all errors that say what to do,
/// before anything is recorded: weights are never silently dropped.
#[test]
fn footprint_mismatches_are_rejected() {
    let ctx = common::context();
    let plain_cfg = test_config(2);
    let cfg = HashGridConfig {
        footprint_weighting: true,
        ..plain_cfg
    };
    let n = 10u32;
    let pos = ctx.create_buffer("positions", 12 * n as u64).unwrap();
    let fp = ctx.create_buffer("footprint", 4 * n as u64).unwrap();
    let short = ctx.create_buffer("short footprint", 4).unwrap();
    let d_out = ctx
        .create_buffer("d_out", 4 * (n as u64) * plain_cfg.n_output_dims() as u64)
        .unwrap();
    let d_pos = ctx.create_buffer("d_pos", 12 * n as u64).unwrap();
    for mapping in [Mapping::LevelPerInvocation, Mapping::LanePerSample] {
        let variant = TableGradVariant::for_device(&ctx);
        let enc = HashEncoding::with_options(&ctx, &cfg, variant, mapping).unwrap();
        let plain = HashEncoding::with_options(&ctx, &plain_cfg, variant, mapping).unwrap();
        let table = ctx
            .create_buffer("table", 4 * enc.n_params() as u64)
            .unwrap();
        let out = &d_out;
        let mut rec = ctx.recorder();
        let e = enc
            .record_forward(&mut rec, &pos, &table, out, n)
            .unwrap_err();
        assert!(e.to_string().contains("footprint"), "{e}");
        assert!(enc
            .record_backward_table(&mut rec, &pos, &d_out, &table, n)
            .is_err());
        assert!(enc
            .record_backward_position(&mut rec, &pos, &table, &d_out, &d_pos, n)
            .is_err());
        assert!(enc
            .record_forward_footprint(&mut rec, &pos, Some(&short), &table, out, n)
            .is_err());
        let e = plain
            .record_forward_footprint(&mut rec, &pos, Some(&fp), &table, out, n)
            .unwrap_err();
        assert!(e.to_string().contains("footprint_weighting"), "{e}");
        assert!(plain
            .record_backward_table_footprint(&mut rec, &pos, Some(&fp), &d_out, &table, n)
            .is_err());
        drop(rec);
    }
    drop((pos, fp, short, d_out, d_pos));
    common::finish(ctx);
}
