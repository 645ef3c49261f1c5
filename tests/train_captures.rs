//! End to end on the generator's real-capture layouts, under validation: a
//! forward-facing rig (rays in normalised device coordinates) and an
//! unbounded 360-degree walk (occupancy cascades out to the surroundings,
//! steps growing with distance) train to held-out PSNR floors, and their
//! renders report world depths that agree with the exact depth maps.

mod common;

use vknerf::data::{load, SceneKind, Split};
use vknerf::eval::metrics::psnr;
use vknerf::nerf::config::ModelConfig;
use vknerf::nerf::trainer::Trainer;
use vknerf::scene::generator::{generate_layout, GenerateOptions};

/// The tiny model of tests/train.rs (8 levels, T = 2^15, a 32^3 grid),
/// sized to the dataset by `preset_for` (cascades, cone angle, N_max).
fn tiny_config(dataset: &vknerf::data::Dataset) -> ModelConfig {
    let mut cfg = ModelConfig::preset_for("instant_ngp", dataset).unwrap();
    let n_max = 256 * (1 << (dataset.cascades - 1));
    cfg.encoding =
        vknerf::oracle::hash_encode::HashGridConfig::from_max_resolution(8, 2, 15, 8, n_max);
    cfg.network.n_input = cfg.encoding.n_output_dims() as u32;
    cfg.batch_samples = 1 << 15;
    cfg.sampling.grid_resolution = 32;
    cfg.sampling.warmup_steps = 64;
    cfg
}

/// Mean held-out PSNR of `trainer`, the PSNR of predicting every pixel as
/// the training images' mean colour (the floor's baseline), and the median
/// relative error of the rendered median depth against the exact depth
/// (z-depth converted to distance along each pixel's ray), over pixels the
/// model finds opaque.
fn score(
    trainer: &Trainer<'_>,
    train: &vknerf::data::Dataset,
    test: &vknerf::data::Dataset,
) -> (f64, f64, f64) {
    let mut mean_rgb = [0f64; 3];
    let mut count = 0f64;
    for i in 0..train.len() {
        for p in train.rgb_f32(i).chunks_exact(3) {
            for k in 0..3 {
                mean_rgb[k] += p[k] as f64;
            }
            count += 1.0;
        }
    }
    let mean_rgb = mean_rgb.map(|v| (v / count) as f32);
    let (mut sum, mut base) = (0.0, 0.0);
    let mut rel = Vec::new();
    for (i, frame) in test.frames.iter().enumerate() {
        let r = trainer.render(&frame.camera, test.background).unwrap();
        let truth = test.rgb_f32(i);
        sum += psnr(&r.rgb, &truth);
        let flat: Vec<f32> = (0..truth.len() / 3).flat_map(|_| mean_rgb).collect();
        base += psnr(&flat, &truth);
        let depth =
            vknerf::scene::generator::read_depth_exr(frame.depth_file.as_ref().unwrap()).unwrap();
        let k = frame.camera.intrinsics;
        for (p, z) in depth.2.iter().enumerate() {
            let (x, y) = (
                (p as u32 % k.width) as f32 + 0.5,
                (p as u32 / k.width) as f32 + 0.5,
            );
            let (_, d) = frame.camera.ray(x, y);
            let dist = z / d.dot(frame.camera.forward());
            if z.is_finite() && r.opacity[p] > 0.95 && r.median_depth[p].is_finite() {
                rel.push(((r.median_depth[p] - dist) / dist).abs() as f64);
            }
        }
    }
    rel.sort_by(f64::total_cmp);
    let n = test.len() as f64;
    (sum / n, base / n, rel[rel.len() / 2])
}

fn train_layout(kind: SceneKind, views: usize, steps: u32) -> (f64, f64, f64) {
    let dir = common::TempDir::new(&format!("train-{kind}"));
    generate_layout(
        &dir.0,
        &GenerateOptions {
            views,
            size: 48,
            seed: 5,
        },
        kind,
    )
    .unwrap();
    let train = load(&dir.0, Split::Train, 1).unwrap();
    let test = load(&dir.0, Split::Test, 1).unwrap();
    assert_eq!(train.kind, kind);
    let ctx = common::context();
    let cfg = tiny_config(&train);
    let mut trainer = Trainer::new(&ctx, &train, &cfg, 11).unwrap();
    for i in 0..steps {
        let stats = trainer.step(i % 50 == 49).unwrap();
        assert!(stats.samples > 0, "step {}: no samples marched", stats.step);
        if let Some(l) = stats.loss {
            assert!(l.is_finite(), "loss {l} at step {}", stats.step);
        }
    }
    let s = score(&trainer, &train, &test);
    eprintln!(
        "{kind}: held-out PSNR {:.2} dB, mean-colour baseline {:.2} dB, median relative depth \
         error {:.3}",
        s.0, s.1, s.2
    );
    drop(trainer);
    common::finish(ctx);
    s
}

/// The forward rig trains in NDC. Floors: predicting the mean colour scores
/// the baseline (about 12 dB here); the model reached MEASURED dB. The floor
/// of baseline + 6 dB and a median depth error under 15 % are far beyond a
/// model that learned only the mean colour or a flat backdrop (whose depth
/// error against the objects in front of the wall is over 50 %).
#[test]
fn forward_facing_rig_trains_in_ndc() {
    let (psnr, base, depth) = train_layout(SceneKind::Forward, 24, 300);
    assert!(
        psnr > base + 6.0,
        "PSNR {psnr:.2} dB, baseline {base:.2} dB"
    );
    assert!(depth < 0.15, "median relative depth error {depth:.3}");
}

/// The unbounded walk trains with cascades out to its sky. Floors as above.
#[test]
fn unbounded_walk_trains_with_cascades() {
    let (psnr, base, depth) = train_layout(SceneKind::Unbounded, 48, 300);
    assert!(
        psnr > base + 6.0,
        "PSNR {psnr:.2} dB, baseline {base:.2} dB"
    );
    assert!(depth < 0.15, "median relative depth error {depth:.3}");
}
