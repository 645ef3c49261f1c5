//! The regularisers' batch (glsl/deform_probe.comp) against its oracle
//! (src/oracle/deform_probe.rs), bit for bit: indices come from the same
//! integer hashes and the positions from the same f32 additions, so the
//! kernel must reproduce the oracle exactly. Also the draws' properties:
//! one probe per stratum of the sample batch, the probes' offsets, the
//! background's range and coverage.

use crate::common;

use vknerf::kernels::deform_probe::{DeformProbe, ProbeBatch, MAX_PROBES};
use vknerf::oracle::deform_probe::{deform_probe, probe_sample};
use vknerf::rng::Rng;
use vknerf::vk::Context;

struct Inputs {
    positions: Vec<f32>,
    image: Vec<u32>,
    pool: Vec<f32>,
}

fn inputs(rng: &mut Rng, batch: &ProbeBatch) -> Inputs {
    let n = batch.n.max(1) as usize;
    Inputs {
        positions: rng.vec(3 * n, 0.0, 1.0),
        image: (0..n).map(|_| rng.below(17)).collect(),
        pool: rng.vec(3 * batch.pool.max(1) as usize, 0.0, 1.0),
    }
}

fn run(
    ctx: &Context,
    kernel: &DeformProbe,
    batch: &ProbeBatch,
    inp: &Inputs,
) -> (Vec<f32>, Vec<u32>) {
    let rows = batch.rows().max(1) as usize;
    let sp = ctx.buffer_from("sample_positions", &inp.positions).unwrap();
    let si = ctx.buffer_from("sample_image", &inp.image).unwrap();
    let pool = ctx.buffer_from("pool", &inp.pool).unwrap();
    let points = ctx
        .buffer_from("points", &vec![f32::NAN; 3 * rows])
        .unwrap();
    let image = ctx.buffer_from("image", &vec![u32::MAX; rows]).unwrap();
    let mut rec = ctx.recorder();
    let b = batch;
    kernel
        .record(
            &mut rec, &sp, &si, b.n, b.m, b.h, &pool, b.pool, b.b, b.n_images, b.seed, &points,
            &image,
        )
        .unwrap();
    ctx.submit(rec).unwrap();
    (
        ctx.download(&points).unwrap(),
        ctx.download(&image).unwrap(),
    )
}

fn batch(n: u32, m: u32, b: u32, pool: u32, n_images: u32, seed: u32) -> ProbeBatch {
    ProbeBatch {
        n,
        m,
        h: 1e-3,
        pool,
        b,
        n_images,
        seed,
    }
}

#[test]
fn kernel_matches_the_oracle_bit_for_bit() {
    let ctx = common::context();
    let kernel = DeformProbe::new(&ctx).unwrap();
    let mut rng = Rng::new(80);
    let batches = [
        batch(70_001, 1000, 333, 50, 7, 3),
        batch(262_144, MAX_PROBES, 4096, 10_000, 100, 12345),
        // Fewer samples than probes: empty strata.
        batch(5, 12, 0, 1, 1, 9),
        // Background only, and probes only.
        batch(1000, 0, 77, 10, 3, 1),
        batch(999, 37, 0, 1, 1, 2),
        batch(1, 1, 1, 1, 1, 0),
    ];
    for bt in &batches {
        let inp = inputs(&mut rng, bt);
        let (points, image) = run(&ctx, &kernel, bt, &inp);
        let (want_p, want_i) = deform_probe(bt, &inp.positions, &inp.image, &inp.pool);
        let rows = bt.rows() as usize;
        assert_eq!(image[..rows], want_i[..], "{bt:?}: images");
        let same = points[..3 * rows]
            .iter()
            .zip(&want_p)
            .all(|(a, b)| a.to_bits() == b.to_bits());
        assert!(same, "{bt:?}: points differ from the oracle");
    }
    drop(kernel);
    common::finish(ctx);
}

#[test]
fn probes_cover_the_strata_and_step_along_the_axes() {
    let mut rng = Rng::new(81);
    let bt = batch(10_007, 300, 0, 1, 1, 5);
    let inp = inputs(&mut rng, &bt);
    let (points, image) = deform_probe(&bt, &inp.positions, &inp.image, &inp.pool);
    for j in 0..bt.m {
        let s = probe_sample(&bt, j) as u64;
        let (n, m) = (bt.n as u64, bt.m as u64);
        let (lo, hi) = (j as u64 * n / m, (j as u64 + 1) * n / m);
        assert!(
            lo <= s && s < hi,
            "probe {j}: sample {s} outside [{lo}, {hi})"
        );
        let r = 4 * j as usize;
        let x = &inp.positions[3 * s as usize..3 * s as usize + 3];
        assert_eq!(&points[3 * r..3 * r + 3], x);
        for k in 0..3 {
            let row = &points[3 * (r + 1 + k)..3 * (r + 2 + k)];
            for a in 0..3 {
                let want = if a == k { x[a] + bt.h } else { x[a] };
                assert_eq!(row[a], want, "probe {j} row {k} axis {a}");
            }
        }
        assert!(image[r..r + 4].iter().all(|&i| i == inp.image[s as usize]));
    }
    // Another seed draws other samples.
    let other = ProbeBatch { seed: 6, ..bt };
    let moved = (0..bt.m)
        .filter(|&j| probe_sample(&bt, j) != probe_sample(&other, j))
        .count();
    assert!(
        moved > 250,
        "only {moved} of 300 probes moved with the seed"
    );
}

#[test]
fn background_points_come_from_the_pool_with_random_codes() {
    let mut rng = Rng::new(82);
    let bt = batch(10, 0, 20_000, 40, 6, 7);
    let inp = inputs(&mut rng, &bt);
    let (points, image) = deform_probe(&bt, &inp.positions, &inp.image, &inp.pool);
    let mut used = [0usize; 40];
    let mut per_image = [0usize; 6];
    for k in 0..bt.b as usize {
        let x = &points[3 * k..3 * k + 3];
        let q = (0..40)
            .find(|&q| inp.pool[3 * q..3 * q + 3] == *x)
            .expect("a background point is a pool point");
        used[q] += 1;
        per_image[image[k] as usize] += 1;
    }
    // 20000 draws over 40 points (500 expected each) and 6 images (3333):
    // a count off by 30 % is many standard deviations (22 and 53) away.
    assert!(used.iter().all(|&c| (350..650).contains(&c)), "{used:?}");
    assert!(
        per_image.iter().all(|&c| (2333..4333).contains(&c)),
        "{per_image:?}"
    );
}

#[test]
fn bad_batches_are_refused() {
    let e = batch(100, MAX_PROBES + 1, 0, 1, 1, 0)
        .validate()
        .unwrap_err();
    assert!(e.contains("at most 65535"), "{e}");
    let e = batch(0, 3, 0, 1, 1, 0).validate().unwrap_err();
    assert!(e.contains("empty sample batch"), "{e}");
    let e = batch(10, 3, 5, 0, 1, 0).validate().unwrap_err();
    assert!(
        e.contains("5 background points asked of 0 static points"),
        "{e}"
    );
    let e = ProbeBatch {
        h: 0.0,
        ..batch(10, 3, 0, 1, 1, 0)
    }
    .validate()
    .unwrap_err();
    assert!(e.contains("step h = 0"), "{e}");

    let ctx = common::context();
    let kernel = DeformProbe::new(&ctx).unwrap();
    let small = ctx.create_buffer("small", 12).unwrap();
    let mut rec = ctx.recorder();
    let e = kernel
        .record(
            &mut rec, &small, &small, 2, 1, 1e-3, &small, 1, 0, 1, 0, &small, &small,
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("sample_positions buffer 'small'"), "{e}");
    let e = kernel
        .record(
            &mut rec, &small, &small, 1, 1, 1e-3, &small, 1, 0, 1, 0, &small, &small,
        )
        .unwrap_err()
        .to_string();
    assert!(e.contains("points buffer 'small'"), "{e}");
    // An empty batch records nothing.
    kernel
        .record(
            &mut rec, &small, &small, 0, 0, 1e-3, &small, 0, 0, 0, 0, &small, &small,
        )
        .unwrap();
    drop(rec);
    drop((small, kernel));
    common::finish(ctx);
}
