//! The ray marcher (glsl/march_{count,scan,write}.comp) against its oracle
//! (src/oracle/march.rs), and the oracle against closed forms.
//!
//! Tolerances: the kernel performs the oracle's f32 operations in the same
//! order with no contraction (`precise`; llvmpipe has no FMA), so on lavapipe
//! the samples agree exactly; counts and ray ranges are compared exactly,
//! positions, dt and t to a relative 1e-5 of their magnitude (a few ulps of
//! headroom for a device whose division `1 / d` is not correctly rounded).
//! `VKNERF_MARCH_BITS=1 ... -- --nocapture` prints the bitwise differences
//! (0 on lavapipe).

use crate::common;

use vknerf::compare::assert_close;
use vknerf::data::Aabb;
use vknerf::kernels::march::{MarchBuffers, MarchParams, Marcher, RayBuffers, MAX_ITERATIONS};
use vknerf::oracle::march::{self as oracle, MarchOutput};
use vknerf::oracle::occupancy::{hash3, unit_float, GridLayout};
use vknerf::rng::Rng;
use vknerf::vk::{Buffer, Context};

fn scene_box() -> Aabb {
    Aabb::new(
        glam::Vec3::new(-1.5, -1.0, -0.5),
        glam::Vec3::new(1.5, 2.0, 1.0),
    )
}

/// A random bitfield: 4^3-cell blocks occupied with probability `p_block`,
/// cells in them with `p_cell` (empty blocks exercise the skip).
fn random_bitfield(layout: &GridLayout, seed: u32, p_block: f32, p_cell: f32) -> Vec<u32> {
    let mut bits = vec![0u32; layout.words() as usize];
    for i in 0..layout.cells() {
        let (c, xyz) = layout.cell_coords(i);
        let block = layout.cell_index(c, xyz.map(|v| v / 4));
        let on =
            unit_float(hash3(seed, block, 1)) < p_block && unit_float(hash3(seed, i, 2)) < p_cell;
        bits[(i / 32) as usize] |= (on as u32) << (i % 32);
    }
    bits
}

/// Rays from outside and inside the box towards random points of it, some
/// axis-aligned, some pointing away (missing).
fn random_rays(rng: &mut Rng, n: usize, aabb: &Aabb) -> (Vec<f32>, Vec<f32>) {
    let (c, size) = (aabb.center(), aabb.size());
    let mut origins = Vec::with_capacity(3 * n);
    let mut dirs = Vec::with_capacity(3 * n);
    for i in 0..n {
        let target = c + size
            * glam::Vec3::new(
                rng.range(-0.5, 0.5),
                rng.range(-0.5, 0.5),
                rng.range(-0.5, 0.5),
            );
        let o = match i % 5 {
            // Inside the box.
            0 => {
                c + 0.45
                    * size
                    * glam::Vec3::new(
                        rng.range(-1.0, 1.0),
                        rng.range(-1.0, 1.0),
                        rng.range(-1.0, 1.0),
                    )
            }
            _ => {
                let u = rng.unit_vectors(1);
                c + 2.5 * size.length() * glam::Vec3::new(u[0], u[1], u[2])
            }
        };
        let mut d = (target - o).normalize();
        match i % 7 {
            // Axis-aligned (zero direction components).
            3 => {
                let axis = rng.below(3) as usize;
                let mut a = glam::Vec3::ZERO;
                a[axis] = if rng.f32() < 0.5 { 1.0 } else { -1.0 };
                d = a;
            }
            // Away from the box.
            5 => d = -d,
            _ => {}
        }
        origins.extend(o.to_array());
        dirs.extend(d.to_array());
    }
    (origins, dirs)
}

struct Run {
    out: MarchOutput,
    offsets_total: u32,
}

#[allow(clippy::too_many_arguments)]
fn march_on_device(
    ctx: &Context,
    marcher: &Marcher,
    params: &MarchParams,
    bitfield: &[u32],
    origins: &[f32],
    dirs: &[f32],
    seed: Option<u32>,
    capacity: u32,
) -> Run {
    let n = origins.len() / 3;
    let o = ctx.buffer_from("origins", origins).unwrap();
    let d = ctx.buffer_from("dirs", dirs).unwrap();
    let b = ctx.buffer_from("bitfield", bitfield).unwrap();
    let cap = capacity.max(1) as u64;
    let make = |name: &str, bytes: u64| -> Buffer {
        let buf = ctx.create_buffer(name, bytes).unwrap();
        ctx.upload(&buf, &vec![0xFFFF_FFFFu32; (bytes / 4) as usize])
            .unwrap();
        buf
    };
    let rays = make("rays", 8 * n as u64);
    let positions = make("positions", 12 * cap);
    let sdirs = make("sample dirs", 12 * cap);
    let dt = make("dt", 4 * cap);
    let t = make("t", 4 * cap);
    let totals = make("totals", 8);
    let out = MarchBuffers {
        rays: &rays,
        positions: &positions,
        dirs: &sdirs,
        dt: &dt,
        t: &t,
        totals: &totals,
    };
    let mut rec = ctx.recorder();
    marcher
        .record(
            &mut rec,
            params,
            &RayBuffers {
                origins: &o,
                dirs: &d,
            },
            &b,
            &out,
            n as u32,
            seed,
        )
        .unwrap();
    ctx.submit(rec).unwrap();
    let totals = ctx.download::<u32>(&totals).unwrap();
    let written = totals[0] as usize;
    let rays: Vec<[u32; 2]> = ctx.download::<[u32; 2]>(&rays).unwrap();
    let take = |buf: &Buffer, k: usize| {
        let mut v = ctx.download::<f32>(buf).unwrap();
        v.truncate(k * written.min(capacity as usize));
        v
    };
    let offsets = ctx.download::<u32>(marcher.offsets()).unwrap();
    Run {
        out: MarchOutput {
            rays,
            positions: take(&positions, 3),
            dirs: take(&sdirs, 3),
            dt: take(&dt, 1),
            t: take(&t, 1),
            written: totals[0],
            wanted: totals[1],
        },
        offsets_total: offsets[n],
    }
}

fn assert_same(what: &str, got: &MarchOutput, want: &MarchOutput) {
    if std::env::var_os("VKNERF_MARCH_BITS").is_some() {
        let differ = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .filter(|(x, y)| x.to_bits() != y.to_bits())
                .count()
        };
        println!(
            "{what}: bitwise differences t {} dt {} positions {}",
            differ(&got.t, &want.t),
            differ(&got.dt, &want.dt),
            differ(&got.positions, &want.positions)
        );
    }
    assert_eq!(got.wanted, want.wanted, "{what}: samples wanted");
    assert_eq!(got.written, want.written, "{what}: samples written");
    if let Some(r) = (0..want.rays.len()).find(|&r| got.rays[r] != want.rays[r]) {
        panic!(
            "{what}: ray {r}: (offset, count) {:?}, oracle {:?}",
            got.rays[r], want.rays[r]
        );
    }
    assert_close(&format!("{what}: t"), &got.t, &want.t, 0.0, 1e-5);
    assert_close(&format!("{what}: dt"), &got.dt, &want.dt, 0.0, 1e-5);
    assert_close(
        &format!("{what}: positions"),
        &got.positions,
        &want.positions,
        0.0,
        1e-5,
    );
    assert_close(&format!("{what}: dirs"), &got.dirs, &want.dirs, 0.0, 0.0);
}

#[test]
fn scan_matches_oracle() {
    let ctx = common::context();
    let marcher = Marcher::new(&ctx, 1_100_000).unwrap();
    let mut rng = Rng::new(3);
    // 1_100_001 elements need three levels (1075 blocks, then 2, then 1).
    for &n in &[1usize, 37, 1000, 1024, 1025, 20001, 1_100_001] {
        let data: Vec<u32> = (0..n).map(|_| rng.below(40)).collect();
        let buf = ctx.buffer_from("scan", &data).unwrap();
        let mut rec = ctx.recorder();
        marcher.record_scan(&mut rec, &buf, n as u32).unwrap();
        ctx.submit(rec).unwrap();
        let got = ctx.download::<u32>(&buf).unwrap();
        let want = oracle::exclusive_scan(&data);
        assert!(got[..] == want[..n], "scan of {n} differs");
    }
    drop(marcher);
    common::finish(ctx);
}

#[test]
fn march_matches_oracle() {
    let ctx = common::context();
    let aabb = scene_box();
    let marcher = Marcher::new(&ctx, 20001).unwrap();
    let mut rng = Rng::new(17);
    let l128 = GridLayout::new(128, 1).unwrap();
    let l32x3 = GridLayout::new(32, 3).unwrap();
    // (layout, p_block, p_cell, cone angle, max samples, jitter seed, near)
    let cases = [
        (l128, 0.1, 0.3, 0.0, 1024, None, 0.0),
        (l128, 0.9, 0.8, 0.0, 1024, Some(5), 0.0),
        (l128, 0.3, 0.5, 1.0 / 256.0, 1024, Some(6), 0.0),
        (l128, 1.0, 1.0, 0.02, 64, None, 0.0),
        (l32x3, 0.2, 0.5, 0.0, 4096, Some(7), 0.0),
        (l32x3, 0.6, 0.7, 1.0 / 256.0, 1024, None, 0.0),
        (l32x3, 0.6, 0.7, 1.0 / 256.0, 1024, Some(8), 0.7),
    ];
    let mut total_samples = 0;
    for (case, &(layout, p_block, p_cell, cone, max_samples, seed, near)) in
        cases.iter().enumerate()
    {
        let bitfield = random_bitfield(&layout, case as u32, p_block, p_cell);
        let params = MarchParams::new(&aabb, layout, cone, max_samples).with_near(near);
        for &n in &[1usize, 37, 1000, 20001] {
            let (origins, dirs) = random_rays(&mut rng, n, &aabb);
            let want = oracle::march(&params, &bitfield, &origins, &dirs, seed, u32::MAX);
            let cap = want.wanted.max(1);
            let got = march_on_device(
                &ctx, &marcher, &params, &bitfield, &origins, &dirs, seed, cap,
            );
            let what = format!("case {case} ({layout:?}, cone {cone}, seed {seed:?}), {n} rays");
            assert_same(&what, &got.out, &want);
            assert_eq!(got.offsets_total, want.wanted);
            total_samples += want.wanted;
            if n == 20001 {
                assert!(want.wanted > 0, "{what}: no samples at all");
                // Which cascades the samples looked up, and how often the
                // step (not the position) chose it.
                let (mut coarse, mut by_dt) = (0, 0);
                for s in 0..want.t.len() {
                    let v: [f32; 3] = std::array::from_fn(|k| want.positions[3 * s + k]);
                    // Back from the domain to cascade-0 coordinates.
                    let scale = (1u32 << (layout.cascades - 1)) as f32;
                    let u = v.map(|x| (x - 0.5) * scale + 0.5);
                    let by_pos = oracle::mip_from_pos(&params, u);
                    let mip = oracle::mip_from_dt(&params, want.dt[s], u);
                    coarse += (mip > 0) as u32;
                    by_dt += (mip > by_pos) as u32;
                }
                if layout.cascades > 1 {
                    assert!(coarse > 1000, "{what}: {coarse} samples in outer cascades");
                }
                if layout.cascades > 1 && cone > 0.0 {
                    assert!(
                        by_dt > 100,
                        "{what}: {by_dt} samples in cascades chosen by dt"
                    );
                }
                let max = want.rays.iter().map(|r| r[1]).max().unwrap();
                assert!(max <= max_samples);
                // No sample before the near distance; with it, rays that
                // start inside the domain lose their first samples.
                assert!(
                    want.t.iter().all(|&t| t >= near),
                    "{what}: a sample before near"
                );
                if near > 0.0 {
                    let p0 = MarchParams::new(&aabb, layout, cone, max_samples);
                    let all = oracle::march(&p0, &bitfield, &origins, &dirs, seed, u32::MAX);
                    assert!(all.t.iter().any(|&t| t < near), "{what}: near cut nothing");
                }
            }
        }
    }
    assert!(
        total_samples > 1_000_000,
        "too few samples: {total_samples}"
    );
    drop(marcher);
    common::finish(ctx);
}

#[test]
fn capacity_drops_whole_rays() {
    let ctx = common::context();
    let aabb = scene_box();
    let marcher = Marcher::new(&ctx, 1000).unwrap();
    let layout = GridLayout::new(64, 1).unwrap();
    let bitfield = random_bitfield(&layout, 1, 0.5, 0.5);
    let params = MarchParams::new(&aabb, layout, 0.0, 1024);
    let (origins, dirs) = random_rays(&mut Rng::new(2), 1000, &aabb);
    let full = oracle::march(&params, &bitfield, &origins, &dirs, Some(1), u32::MAX);
    for cap in [1, full.wanted / 3, full.wanted - 1, full.wanted] {
        let want = oracle::march(&params, &bitfield, &origins, &dirs, Some(1), cap);
        let got = march_on_device(
            &ctx,
            &marcher,
            &params,
            &bitfield,
            &origins,
            &dirs,
            Some(1),
            cap,
        );
        assert_same(&format!("capacity {cap}"), &got.out, &want);
        assert!(want.written <= cap);
        assert_eq!(want.wanted, full.wanted);
        // The rays that fit are a prefix and keep their samples.
        for (r, (a, b)) in want.rays.iter().zip(&full.rays).enumerate() {
            if b[0] + b[1] <= cap {
                assert_eq!(a, b, "ray {r} fits");
            } else {
                assert_eq!(a[1], 0, "ray {r} beyond capacity");
            }
        }
    }
    drop(marcher);
    common::finish(ctx);
}

#[test]
fn empty_grid_and_missing_rays_give_no_samples() {
    let ctx = common::context();
    let aabb = scene_box();
    let marcher = Marcher::new(&ctx, 1000).unwrap();
    let layout = GridLayout::new(128, 1).unwrap();
    let params = MarchParams::new(&aabb, layout, 0.0, 1024);
    let (origins, dirs) = random_rays(&mut Rng::new(4), 1000, &aabb);
    let empty = vec![0u32; layout.words() as usize];
    let got = march_on_device(
        &ctx,
        &marcher,
        &params,
        &empty,
        &origins,
        &dirs,
        Some(3),
        16,
    );
    assert_eq!((got.out.written, got.out.wanted), (0, 0));
    assert!(got.out.rays.iter().all(|r| *r == [0, 0]));
    // Rays pointing away from the box, or passing beside it, on a full grid.
    let full = vec![u32::MAX; layout.words() as usize];
    let mut o = Vec::new();
    let mut d = Vec::new();
    for k in 0..100 {
        let x = k as f32 * 0.1;
        o.extend([5.0 + x, 0.0, 0.0]);
        d.extend([1.0, 0.0, 0.0]); // away
        o.extend([-5.0, 2.5 + x, 0.0]);
        d.extend([1.0, 0.0, 0.0]); // beside, parallel
        o.extend([0.0, 0.5, 3.0]);
        let v = glam::Vec3::new(1.0, 1.0, 1.0 + x).normalize();
        d.extend(v.to_array()); // starts outside, leaves
    }
    let got = march_on_device(&ctx, &marcher, &params, &full, &o, &d, None, 16);
    assert_eq!((got.out.written, got.out.wanted), (0, 0));
    assert!(oracle::march(&params, &full, &o, &d, None, 16).wanted == 0);
    drop(marcher);
    common::finish(ctx);
}

/// On a full grid with constant steps a ray gets `ceil(length / dt_min)`
/// samples (up to the cap), at `t0 + k dt`; rays whose `length / dt` lies
/// within 1e-2 of an integer are skipped (the sum of `k` f32 steps may round
/// either way there).
#[test]
fn full_grid_gives_ceil_length_over_dt() {
    let ctx = common::context();
    let aabb = scene_box();
    let marcher = Marcher::new(&ctx, 1000).unwrap();
    let layout = GridLayout::new(128, 1).unwrap();
    let full = vec![u32::MAX; layout.words() as usize];
    let (origins, dirs) = random_rays(&mut Rng::new(8), 1000, &aabb);
    for max_samples in [MAX_ITERATIONS, 300] {
        let params = MarchParams::new(&aabb, layout, 0.0, max_samples);
        let got = march_on_device(
            &ctx,
            &marcher,
            &params,
            &full,
            &origins,
            &dirs,
            None,
            1 << 20,
        );
        let want = oracle::march(&params, &full, &origins, &dirs, None, 1 << 20);
        assert_same("full grid", &got.out, &want);
        let mut checked = 0;
        for (r, ray) in got.out.rays.iter().enumerate() {
            let o = glam::Vec3::from_slice(&origins[3 * r..]);
            let d = glam::Vec3::from_slice(&dirs[3 * r..]);
            // Slab intersection in f64.
            let (mut t0, mut t1) = (0f64, f64::INFINITY);
            let mut miss = false;
            for k in 0..3 {
                let (lo, hi) = (aabb.min[k] as f64, aabb.max[k] as f64);
                if d[k] == 0.0 {
                    miss |= (o[k] as f64) < lo || (o[k] as f64) > hi;
                    continue;
                }
                let a = (lo - o[k] as f64) / d[k] as f64;
                let b = (hi - o[k] as f64) / d[k] as f64;
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
            if miss || t0 >= t1 {
                assert_eq!(ray[1], 0, "ray {r} misses");
                continue;
            }
            let steps = (t1 - t0) / params.dt_min as f64;
            if (steps - steps.round()).abs() < 1e-2 {
                continue;
            }
            let want = (steps.ceil() as u32).min(max_samples);
            assert_eq!(
                ray[1],
                want,
                "ray {r}: length {} dt {}",
                t1 - t0,
                params.dt_min
            );
            let first = ray[0] as usize;
            assert!((got.out.t[first] as f64 - t0).abs() < 1e-5);
            for s in first..first + ray[1] as usize {
                assert_eq!(got.out.dt[s], params.dt_min);
            }
            checked += 1;
        }
        assert!(checked > 400, "only {checked} rays checked");
    }
    drop(marcher);
    common::finish(ctx);
}

/// The oracle's step rule and skip on hand-made cases.
#[test]
fn step_rule_and_skip_by_hand() {
    let aabb = Aabb::new(glam::Vec3::ZERO, glam::Vec3::ONE);
    let layout = GridLayout::new(128, 1).unwrap();
    let p = MarchParams::new(&aabb, layout, 1.0 / 256.0, 1024);
    let dt_min = 3f32.sqrt() / 1024.0;
    assert!((p.dt_min - dt_min).abs() < 1e-9);
    assert!((p.dt_max - 3f32.sqrt() / 128.0).abs() < 1e-8);
    assert_eq!(p.calc_dt(0.1), p.dt_min);
    assert_eq!(p.calc_dt(1.0), 1.0 / 256.0);
    assert_eq!(p.calc_dt(100.0), p.dt_max);
    // Only cell (64, 64, 64) occupied; a ray along +x through its centre row
    // skips to it in one DDA jump per cell and samples only inside it.
    let mut bits = vec![0u32; layout.words() as usize];
    let cell = layout.cell_index(0, [64, 64, 64]);
    bits[(cell / 32) as usize] |= 1 << (cell % 32);
    let p0 = MarchParams::new(&aabb, layout, 0.0, 1024);
    let y = 64.5 / 128.0;
    let s = oracle::march_ray(&p0, &bits, [-1.0, y, y], [1.0, 0.0, 0.0], None);
    assert!(!s.is_empty());
    for x in &s {
        let u = x.t - 1.0;
        assert!(
            (64.0 / 128.0..65.0 / 128.0).contains(&u),
            "sample at x = {u}"
        );
        assert!(x.t >= 1.0);
    }
    // The cell is 1/128 long: ceil((1/128) / dt_min) - 1 or so samples.
    let per_cell = (1.0 / 128.0) / dt_min;
    assert!(
        (s.len() as f32 - per_cell).abs() <= 1.0,
        "{} samples",
        s.len()
    );
    // DDA distance from the middle of a cell along +x is half a cell.
    let u = [64.5 / 128.0, 0.3, 0.3];
    let dist = oracle::distance_to_next_voxel(
        &p0,
        u,
        [1.0, 0.0, 0.0],
        [1.0, f32::INFINITY, f32::INFINITY],
        0,
    );
    assert!((dist - 0.5 / 128.0).abs() < 1e-7);
}

/// Eight cascades with constant steps: the march domain is 128 boxes across,
/// 131072 minimum steps along its diagonal, so long rays stop at
/// [`MAX_ITERATIONS`] (half llvmpipe's 65535-iteration loop budget) in kernel
/// and oracle alike; on a full grid every iteration emits a sample.
#[test]
fn iteration_cap_with_eight_cascades() {
    let ctx = common::context();
    let aabb = scene_box();
    let layout = GridLayout::new(4, 8).unwrap();
    let marcher = Marcher::new(&ctx, 37).unwrap();
    let params = MarchParams::new(&aabb, layout, 0.0, MAX_ITERATIONS);
    let full = vec![u32::MAX; layout.words() as usize];
    // Rays from deep inside the domain, outwards along diagonals-ish.
    let mut rng = Rng::new(12);
    let mut origins = Vec::new();
    let mut dirs = Vec::new();
    for _ in 0..37 {
        origins.extend(aabb.center().to_array());
        let mut d = glam::Vec3::new(
            rng.range(0.5, 1.0),
            rng.range(0.5, 1.0),
            rng.range(0.5, 1.0),
        );
        d = d.normalize();
        dirs.extend(d.to_array());
    }
    let want = oracle::march(&params, &full, &origins, &dirs, None, u32::MAX);
    let got = march_on_device(
        &ctx,
        &marcher,
        &params,
        &full,
        &origins,
        &dirs,
        None,
        want.wanted,
    );
    assert_same("eight cascades, full", &got.out, &want);
    let capped = want.rays.iter().filter(|r| r[1] == MAX_ITERATIONS).count();
    assert!(capped > 30, "only {capped} rays reached the cap");
    // A sparse grid: empty cells are jumped (one iteration each).
    let sparse = random_bitfield(&layout, 4, 0.3, 0.3);
    let want = oracle::march(&params, &sparse, &origins, &dirs, Some(2), u32::MAX);
    let got = march_on_device(
        &ctx,
        &marcher,
        &params,
        &sparse,
        &origins,
        &dirs,
        Some(2),
        want.wanted.max(1),
    );
    assert_same("eight cascades, sparse", &got.out, &want);
    drop(marcher);
    common::finish(ctx);
}

/// A march in rounds (`Marcher::record_round`, the renderer's): each round
/// gives the oracle's round (`march_ray_from`) exactly, rays that do not fit
/// are left at their first sample and retried from there, and the rounds
/// together give the one-shot march's samples.
#[test]
fn march_in_rounds_matches_the_oracle_and_the_one_shot_march() {
    let ctx = common::context();
    let mut rng = Rng::new(77);
    let aabb = scene_box();
    let n = 700;
    let (origins, dirs) = random_rays(&mut rng, n, &aabb);
    for (layout, cone) in [
        (GridLayout::new(32, 1).unwrap(), 0.0),
        (GridLayout::new(16, 2).unwrap(), 1.0 / 128.0),
    ] {
        let bitfield = random_bitfield(&layout, 4, 0.5, 0.7);
        let params = MarchParams::new(&aabb, layout, cone, 512);
        let marcher = Marcher::new(&ctx, n as u32).unwrap();
        // A capacity some rounds overflow, so that rays are retried.
        let capacity = 3000u32;
        let o = ctx.buffer_from("origins", &origins).unwrap();
        let d = ctx.buffer_from("dirs", &dirs).unwrap();
        let b = ctx.buffer_from("bitfield", &bitfield).unwrap();
        let t_state = ctx.buffer_from("t_state", &vec![0f32; n]).unwrap();
        let f = |name: &str, k: u64| ctx.create_buffer(name, 4 * k * capacity as u64).unwrap();
        let (positions, sdirs, dt, t) = (f("positions", 3), f("dirs", 3), f("dt", 1), f("t", 1));
        let rays = ctx.create_buffer("rays", 8 * n as u64).unwrap();
        let totals = ctx.create_buffer("totals", 8).unwrap();
        let out = MarchBuffers {
            rays: &rays,
            positions: &positions,
            dirs: &sdirs,
            dt: &dt,
            t: &t,
            totals: &totals,
        };
        let mut state = vec![0f32; n];
        let mut gathered: Vec<Vec<f32>> = vec![Vec::new(); n];
        let mut retried = 0;
        for round in 0.. {
            assert!(round < 200, "the rounds do not end");
            let limit = 5 + 4 * round as u32;
            let mut rec = ctx.recorder();
            let rb = RayBuffers {
                origins: &o,
                dirs: &d,
            };
            marcher
                .record_round(&mut rec, &params, &rb, &b, &out, n as u32, limit, &t_state)
                .unwrap();
            ctx.submit(rec).unwrap();
            let tot: Vec<u32> = ctx.download(&totals).unwrap();
            if tot[1] == 0 {
                break;
            }
            let got_rays: Vec<[u32; 2]> = ctx.download(&rays).unwrap();
            let got_t: Vec<f32> = ctx.download(&t).unwrap();
            let got_state: Vec<f32> = ctx.download(&t_state).unwrap();
            let mut offset = 0u32;
            for r in 0..n {
                if state[r] < 0.0 {
                    assert_eq!(got_rays[r][1], 0, "round {round}: finished ray {r} marched");
                    continue;
                }
                let o3 = [origins[3 * r], origins[3 * r + 1], origins[3 * r + 2]];
                let d3 = [dirs[3 * r], dirs[3 * r + 1], dirs[3 * r + 2]];
                let (want, next) =
                    oracle::march_ray_from(&params, &bitfield, o3, d3, None, state[r], limit);
                let count = want.len() as u32;
                if offset + count > capacity {
                    // Did not fit: no samples, the state left at the ray's
                    // first sample by the count pass (-1 if it has none),
                    // from where the next round marches the same samples.
                    assert_eq!(got_rays[r][1], 0, "round {round} ray {r}");
                    let first = want.first().map_or(-1.0, |s| s.t);
                    assert_eq!(got_state[r], first, "round {round} ray {r}: state");
                    state[r] = got_state[r];
                    retried += 1;
                } else {
                    assert_eq!(got_rays[r], [offset, count], "round {round} ray {r}");
                    for (k, s) in want.iter().enumerate() {
                        assert_eq!(got_t[(offset as usize) + k], s.t, "round {round} ray {r}");
                        gathered[r].push(s.t);
                    }
                    assert_eq!(got_state[r], next.unwrap_or(-1.0), "round {round} ray {r}");
                    state[r] = got_state[r];
                }
                offset += count;
            }
        }
        assert!(
            retried > 0,
            "the capacity never overflowed: rays were not retried"
        );
        let mut total = 0;
        for r in 0..n {
            let o3 = [origins[3 * r], origins[3 * r + 1], origins[3 * r + 2]];
            let d3 = [dirs[3 * r], dirs[3 * r + 1], dirs[3 * r + 2]];
            let one_shot: Vec<f32> = oracle::march_ray(&params, &bitfield, o3, d3, None)
                .iter()
                .map(|s| s.t)
                .collect();
            assert_eq!(gathered[r], one_shot, "ray {r}: rounds vs one march");
            total += one_shot.len();
        }
        assert!(total > 10 * n, "too few samples ({total}) to test anything");
        drop((
            o, d, b, t_state, positions, sdirs, dt, t, rays, totals, marcher,
        ));
    }
    common::finish(ctx);
}

/// The limited re-march (training's compaction): after a jittered march,
/// `record_limited` with limits below, at and down to zero of each ray's
/// count gives, packed anew, each ray's first `limits[r]` samples of that
/// march, bit for bit (t, dt, positions, directions), and the totals of the
/// kept samples.
#[test]
fn limited_march_keeps_each_rays_first_samples() {
    let ctx = common::context();
    let aabb = scene_box();
    let n = 3000;
    let marcher = Marcher::new(&ctx, n as u32).unwrap();
    let mut rng = Rng::new(23);
    let layout = GridLayout::new(128, 1).unwrap();
    let bitfield = random_bitfield(&layout, 3, 0.6, 0.7);
    for (cone, seed) in [(0.0, Some(9)), (1.0 / 256.0, None)] {
        let params = MarchParams::new(&aabb, layout, cone, 1024);
        let (origins, dirs) = random_rays(&mut rng, n, &aabb);
        let full = oracle::march(&params, &bitfield, &origins, &dirs, seed, u32::MAX);
        let limits: Vec<u32> = full
            .rays
            .iter()
            .enumerate()
            .map(|(r, &[_, count])| match r % 3 {
                0 => 0,
                1 => count / 3,
                _ => count,
            })
            .collect();
        // The expected packing: each ray's first samples of the full march.
        let mut want = MarchOutput::default();
        for (r, &[offset, _]) in full.rays.iter().enumerate() {
            let (o, k) = (offset as usize, limits[r] as usize);
            want.rays.push([want.written, limits[r]]);
            want.positions.extend(&full.positions[3 * o..3 * (o + k)]);
            want.dirs.extend(&full.dirs[3 * o..3 * (o + k)]);
            want.dt.extend(&full.dt[o..o + k]);
            want.t.extend(&full.t[o..o + k]);
            want.written += limits[r];
        }
        want.wanted = want.written;
        assert!(want.written > 20_000 && want.written < full.wanted);
        let cap = full.wanted as u64;
        let o = ctx.buffer_from("origins", &origins).unwrap();
        let d = ctx.buffer_from("dirs", &dirs).unwrap();
        let b = ctx.buffer_from("bitfield", &bitfield).unwrap();
        // One entry more than n_rays, not zero: it must be ignored.
        let mut padded = limits.clone();
        padded.push(12345);
        let l = ctx.buffer_from("limits", &padded).unwrap();
        let f = |name: &str, k: u64| ctx.create_buffer(name, 4 * k * cap).unwrap();
        let (positions, sdirs, dt, t) = (f("positions", 3), f("dirs", 3), f("dt", 1), f("t", 1));
        let rays = ctx.create_buffer("rays", 8 * n as u64).unwrap();
        let totals = ctx.create_buffer("totals", 8).unwrap();
        let out = MarchBuffers {
            rays: &rays,
            positions: &positions,
            dirs: &sdirs,
            dt: &dt,
            t: &t,
            totals: &totals,
        };
        let rb = RayBuffers {
            origins: &o,
            dirs: &d,
        };
        let mut rec = ctx.recorder();
        marcher
            .record(&mut rec, &params, &rb, &b, &out, n as u32, seed)
            .unwrap();
        marcher
            .record_limited(
                &mut rec,
                &params,
                &rb,
                &b,
                &out,
                n as u32,
                seed,
                &l,
                u32::MAX,
            )
            .unwrap();
        ctx.submit(rec).unwrap();
        let tot: Vec<u32> = ctx.download(&totals).unwrap();
        let k = want.written as usize;
        let take = |buf: &Buffer, w: usize| ctx.download::<f32>(buf).unwrap()[..w * k].to_vec();
        let got = MarchOutput {
            rays: ctx.download::<[u32; 2]>(&rays).unwrap(),
            positions: take(&positions, 3),
            dirs: take(&sdirs, 3),
            dt: take(&dt, 1),
            t: take(&t, 1),
            written: tot[0],
            wanted: tot[1],
        };
        let what = format!("limited march, cone {cone}, seed {seed:?}");
        assert_same(&what, &got, &want);
        for (name, g, w) in [("t", &got.t, &want.t), ("dt", &got.dt, &want.dt)] {
            let differ = g
                .iter()
                .zip(w.iter())
                .filter(|(a, b)| a.to_bits() != b.to_bits());
            assert_eq!(differ.count(), 0, "{what}: {name} not bit for bit");
        }
        drop((o, d, b, l, positions, sdirs, dt, t, rays, totals));
    }
    drop(marcher);
    common::finish(ctx);
}
