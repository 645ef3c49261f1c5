//! The occupancy grid's kernels (glsl/occupancy_*.comp) against their oracle
//! (src/oracle/occupancy.rs): cell sampling, the EMA update, the threshold
//! rule and the bitfield, with one and several cascades.
//!
//! Tolerances: sampling and the update are a few correctly rounded f32
//! operations (add, multiply by powers of two, multiply, max) in the oracle's
//! order, so they agree exactly (compared bit for bit). The mean of cascade 0
//! is a tree sum in f32 on the device against an f64 sum, so it is compared to
//! a relative 1e-5, and grids are drawn with no cell within a relative 1e-3
//! of the threshold, so the bits compare exactly.

use crate::common;

use vknerf::data::Aabb;
use vknerf::kernels::occupancy::{CellSelection, GridLayout, OccupancyConfig, OccupancyGrid};
use vknerf::oracle::occupancy as oracle;
use vknerf::rng::Rng;
use vknerf::vk::Context;

fn scene_box() -> Aabb {
    Aabb::new(
        glam::Vec3::new(-1.5, -1.0, -0.5),
        glam::Vec3::new(1.5, 2.0, 1.0),
    )
}

fn layouts() -> [GridLayout; 3] {
    [
        GridLayout::new(128, 1).unwrap(),
        GridLayout::new(16, 1).unwrap(),
        GridLayout::new(8, 3).unwrap(),
    ]
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn sample_on_device(
    ctx: &Context,
    grid: &OccupancyGrid,
    sel: CellSelection,
    n: u32,
    jitter: Option<u32>,
) -> (Vec<f32>, Vec<u32>) {
    let positions = ctx.create_buffer("positions", 12 * n as u64).unwrap();
    let indices = ctx.create_buffer("indices", 4 * n as u64).unwrap();
    let mut rec = ctx.recorder();
    grid.record_sample(&mut rec, sel, n, jitter, &positions, &indices)
        .unwrap();
    ctx.submit(rec).unwrap();
    (
        ctx.download::<f32>(&positions).unwrap(),
        ctx.download::<u32>(&indices).unwrap(),
    )
}

#[test]
fn sample_matches_oracle_and_lands_in_its_cell() {
    let ctx = common::context();
    for layout in layouts() {
        let grid =
            OccupancyGrid::new(&ctx, &scene_box(), layout, OccupancyConfig::default()).unwrap();
        let mut cases = vec![(CellSelection::Range { first: 0 }, layout.cells(), None)];
        for (k, &n) in [1u32, 37, 1000, 20001].iter().enumerate() {
            let seed = 11 + k as u32;
            cases.push((CellSelection::Random { seed }, n, Some(seed * 7)));
            cases.push((CellSelection::Random { seed }, n, None));
        }
        let m = (layout.cells() / 3).min(4097);
        let first = layout.cells() - m;
        cases.push((CellSelection::Range { first }, m, Some(3)));
        for (sel, n, jitter) in cases {
            let (pos, idx) = sample_on_device(&ctx, &grid, sel, n, jitter);
            let (want_pos, want_idx) = oracle::sample_cells(&layout, sel, n, jitter);
            assert_eq!(idx, want_idx, "{layout:?} {sel:?} n {n}: indices");
            assert_eq!(
                bits(&pos),
                bits(&want_pos),
                "{layout:?} {sel:?} n {n}: positions"
            );
            // Each position lies in its cell of its cascade.
            let scale_out = (1u32 << (layout.cascades - 1)) as f32;
            for (i, &index) in idx.iter().enumerate() {
                let (c, xyz) = layout.cell_coords(index);
                for k in 0..3 {
                    let v = pos[3 * i + k];
                    assert!((0.0..=1.0).contains(&v));
                    // Back to the cascade's own [0, 1] coordinates.
                    let in_c = (v - 0.5) * scale_out / (1u32 << c) as f32 + 0.5;
                    let cell = in_c * layout.res as f32;
                    assert!(
                        cell >= xyz[k] as f32 - 1e-3 && cell <= xyz[k] as f32 + 1.0 + 1e-3,
                        "{layout:?}: item {i} cell {index} axis {k}: {cell} outside {}",
                        xyz[k]
                    );
                    if jitter.is_none() {
                        assert!((cell - xyz[k] as f32 - 0.5).abs() < 1e-3);
                    }
                }
            }
        }
        drop(grid);
    }
    common::finish(ctx);
}

#[test]
fn update_matches_oracle_over_several_steps() {
    let ctx = common::context();
    let mut rng = Rng::new(5);
    for layout in layouts() {
        let grid =
            OccupancyGrid::new(&ctx, &scene_box(), layout, OccupancyConfig::default()).unwrap();
        let dt_min = grid.dt_min();
        assert_eq!(dt_min, oracle::min_step(&scene_box()));
        let mut want = rng.vec(layout.cells() as usize, 0.0, 0.05);
        ctx.upload(grid.grid(), &want).unwrap();
        for (step, &n) in [1u32, 37, 1000, 20001].iter().enumerate() {
            // Random cells repeat (n = 20001 over 1536 cells of the 8^3 x 3
            // grid), so the splat's max reduction is exercised.
            let sel = CellSelection::Random {
                seed: 100 + step as u32,
            };
            let (_, idx) = oracle::sample_cells(&layout, sel, n, None);
            let mut densities = rng.vec(n as usize, -5.0, 20.0);
            densities[0] = f32::NAN;
            let idx_buf = ctx.buffer_from("indices", &idx).unwrap();
            let d_buf = ctx.buffer_from("densities", &densities).unwrap();
            let mut rec = ctx.recorder();
            grid.record_update(&mut rec, &idx_buf, &d_buf, n).unwrap();
            ctx.submit(rec).unwrap();
            check_one_update(
                &ctx,
                &grid,
                &mut want,
                (&idx, &densities),
                &format!("{layout:?} step {step}"),
            );
        }
        // The rule itself, on one cell: max(old * 0.95, sigma dt_min 2^c).
        let (c, _) = layout.cell_coords(layout.cells() - 1);
        let v = oracle::thickness(3.0, c, dt_min);
        assert_eq!(v, 3.0 * dt_min * (1u32 << c) as f32);
        drop(grid);
    }
    common::finish(ctx);
}

/// Applies one oracle update of `cells` (indices, densities) to `want`, the
/// grid before the device's update, and checks the device's grid against it
/// bit for bit.
fn check_one_update(
    ctx: &Context,
    grid: &OccupancyGrid,
    want: &mut [f32],
    (idx, densities): (&[u32], &[f32]),
    label: &str,
) {
    oracle::update(
        &grid.layout(),
        want,
        idx,
        densities,
        oracle::DEFAULT_DECAY,
        grid.dt_min(),
    );
    let got = ctx.download::<f32>(grid.grid()).unwrap();
    assert_eq!(bits(&got), bits(want), "{label}: grid");
}

/// An update whose cells come in batches (as the trainer evaluates them: a
/// batch per scratch-full of cells, each its own submission) is one oracle
/// update over all of them: the splat keeps each cell's maximum across
/// batches, and the grid decays once, not once per batch.
#[test]
fn an_update_in_batches_is_one_update() {
    let ctx = common::context();
    let mut rng = Rng::new(9);
    for layout in layouts() {
        let grid =
            OccupancyGrid::new(&ctx, &scene_box(), layout, OccupancyConfig::default()).unwrap();
        let mut want = rng.vec(layout.cells() as usize, 0.0, 0.05);
        ctx.upload(grid.grid(), &want).unwrap();
        // Repeated cells, within and across batches.
        let n = 3000u32;
        let (_, idx) = oracle::sample_cells(&layout, CellSelection::Random { seed: 77 }, n, None);
        let densities = rng.vec(n as usize, -5.0, 20.0);
        let mut rec = ctx.recorder();
        grid.record_update_begin(&mut rec);
        ctx.submit(rec).unwrap();
        let mut bufs = Vec::new();
        for (a, b) in [(0usize, 1000usize), (1000, 1001), (1001, 3000)] {
            bufs.push((
                ctx.buffer_from("indices", &idx[a..b]).unwrap(),
                ctx.buffer_from("densities", &densities[a..b]).unwrap(),
                (b - a) as u32,
            ));
        }
        for (i, d, m) in &bufs {
            let mut rec = ctx.recorder();
            grid.record_update_splat(&mut rec, i, d, *m).unwrap();
            ctx.submit(rec).unwrap();
        }
        let mut rec = ctx.recorder();
        grid.record_update_finish(&mut rec).unwrap();
        ctx.submit(rec).unwrap();
        check_one_update(
            &ctx,
            &grid,
            &mut want,
            (&idx, &densities),
            &format!("{layout:?}, three batches"),
        );
        drop((bufs, grid));
    }
    common::finish(ctx);
}

/// A grid whose values avoid a relative 1e-3 band around its threshold.
fn grid_without_ties(
    rng: &mut Rng,
    layout: &GridLayout,
    occupied: f32,
    hi: f32,
    user: f32,
) -> Vec<f32> {
    let mut g: Vec<f32> = (0..layout.cells())
        .map(|_| {
            if rng.f32() < occupied {
                rng.range(0.0, hi)
            } else {
                rng.range(0.0, 1e-4)
            }
        })
        .collect();
    loop {
        let thr = oracle::threshold(layout, &g, user);
        let mut moved = false;
        for v in &mut g {
            if (*v - thr).abs() <= 1e-3 * thr {
                *v = thr * 1.01;
                moved = true;
            }
        }
        if !moved {
            return g;
        }
    }
}

#[test]
fn bitfield_matches_oracle_with_the_threshold_rule() {
    let ctx = common::context();
    let mut rng = Rng::new(9);
    for layout in layouts() {
        let user = oracle::DEFAULT_THRESHOLD;
        let config = OccupancyConfig::default();
        let grid = OccupancyGrid::new(&ctx, &scene_box(), layout, config).unwrap();
        // Sparse with small values: mean < 0.01, so the mean is the threshold;
        // dense with large values: the user threshold 0.01 wins.
        for (occupied, hi, mean_wins) in [(0.05, 0.1, true), (0.7, 1.0, false), (0.3, 0.02, true)] {
            let g = grid_without_ties(&mut rng, &layout, occupied, hi, user);
            ctx.upload(grid.grid(), &g).unwrap();
            let mut rec = ctx.recorder();
            grid.record_bitfield(&mut rec).unwrap();
            ctx.submit(rec).unwrap();
            let mean_got = ctx.download::<f32>(grid.mean()).unwrap()[1];
            let cascade0 = &g[..layout.cells_per_cascade() as usize];
            let (_, mean_want) = vknerf::oracle::reduce::reduce_sum(cascade0);
            assert!(
                (mean_got - mean_want).abs() <= 1e-5 * mean_want,
                "mean {mean_got} vs {mean_want}"
            );
            let thr = oracle::threshold(&layout, &g, user);
            assert_eq!(
                thr == mean_want,
                mean_wins,
                "threshold {thr}, mean {mean_want}"
            );
            assert_eq!(thr, user.min(mean_want));
            let want = oracle::pooled_bitfield(&layout, &g, thr);
            let got = ctx.download::<u32>(grid.bitfield()).unwrap();
            assert_eq!(got.len(), layout.words() as usize);
            assert!(
                got == want,
                "{layout:?} occupied {occupied}: bitfield differs"
            );
            let ones: u32 = got.iter().map(|w| w.count_ones()).sum();
            assert!(ones > 0 && ones < layout.cells());
            // Cells of the outer cascades count for the bits, not the mean.
            if layout.cascades > 1 {
                let last = layout.cells() - 1;
                assert_eq!(oracle::is_occupied(&got, last), g[last as usize] > thr);
                let plain = oracle::bitfield(&g, thr);
                let pooled: u32 = want
                    .iter()
                    .zip(&plain)
                    .map(|(a, b)| (a & !b).count_ones())
                    .sum();
                assert!(pooled > 0, "max pooling set no bit");
            }
        }
        // An all-zero grid: nothing is occupied (0 > min(0.01, 0) is false).
        ctx.upload(grid.grid(), &vec![0.0f32; layout.cells() as usize])
            .unwrap();
        let mut rec = ctx.recorder();
        grid.record_bitfield(&mut rec).unwrap();
        ctx.submit(rec).unwrap();
        assert!(ctx
            .download::<u32>(grid.bitfield())
            .unwrap()
            .iter()
            .all(|&w| w == 0));
        drop(grid);
    }
    common::finish(ctx);
}

#[test]
fn layout_and_cascade_geometry() {
    let l = GridLayout::new(8, 3).unwrap();
    assert_eq!(l.cells(), 3 * 512);
    assert_eq!(l.cell_coords(l.cell_index(2, [1, 2, 3])), (2, [1, 2, 3]));
    assert!(GridLayout::new(12, 1).is_none());
    assert!(GridLayout::new(128, 9).is_none());
    // Cascade 2 of 3 is the march domain: its corner cells reach 0 and 1.
    let lo = oracle::cell_position(&l, l.cell_index(2, [0, 0, 0]), 0, None);
    assert_eq!(lo, [0.5 / 8.0; 3]);
    // Cascade 0 is the box, a quarter of the domain around its centre.
    let c0 = oracle::cell_position(&l, l.cell_index(0, [0, 0, 0]), 0, None);
    assert_eq!(c0, [0.375 + 0.25 * 0.5 / 8.0; 3]);
    let c1 = oracle::cell_position(&l, l.cell_index(1, [7, 7, 7]), 0, None);
    assert_eq!(c1, [0.75 - 0.5 * 0.5 / 8.0; 3]);
}

/// Max pooling: one occupied cell of cascade 0 turns on the cascade-1 cell
/// over it, and that one the cascade-2 cell over it; nothing else.
#[test]
fn max_pool_propagates_outwards() {
    let ctx = common::context();
    let layout = GridLayout::new(8, 3).unwrap();
    let grid = OccupancyGrid::new(&ctx, &scene_box(), layout, OccupancyConfig::default()).unwrap();
    let mut g = vec![0.0f32; layout.cells() as usize];
    g[layout.cell_index(0, [7, 0, 3]) as usize] = 1.0;
    ctx.upload(grid.grid(), &g).unwrap();
    let mut rec = ctx.recorder();
    grid.record_bitfield(&mut rec).unwrap();
    ctx.submit(rec).unwrap();
    let got = ctx.download::<u32>(grid.bitfield()).unwrap();
    let on: Vec<u32> = (0..layout.cells())
        .filter(|&i| oracle::is_occupied(&got, i))
        .collect();
    // Cascade 1 cell: 2 + (7, 0, 3) / 2 = (5, 2, 3); cascade 2: 2 + (5, 2, 3) / 2 = (4, 3, 3).
    let want = vec![
        layout.cell_index(0, [7, 0, 3]),
        layout.cell_index(1, [5, 2, 3]),
        layout.cell_index(2, [4, 3, 3]),
    ];
    assert_eq!(on, want);
    drop(grid);
    common::finish(ctx);
}
