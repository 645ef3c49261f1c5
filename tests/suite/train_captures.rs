//! End to end on the generator's real-capture layouts, under validation: a
//! forward-facing rig (rays in normalised device coordinates) and an
//! unbounded 360-degree walk (occupancy cascades out to the surroundings,
//! steps growing with distance) train to held-out PSNR floors; the forward
//! rig's renders report world depths that agree with the exact depth maps.
//! A model rebuilt from each checkpoint alone renders bit for bit the same.

use crate::common;

use vknerf::data::{load, SceneKind, Split};
use vknerf::eval::metrics::psnr;
use vknerf::nerf::config::{cone_angle_for, ModelConfig, UNBOUNDED_CONE_ANGLE_MAX};
use vknerf::nerf::trainer::Trainer;
use vknerf::scene::generator::{generate_layout, GenerateOptions};

/// The tiny model of tests/suite/train.rs (8 levels, T = 2^15, a 32^3 grid),
/// sized to the dataset by `preset_for` (cascades, cone angle, N_max).
fn tiny_config(dataset: &vknerf::data::Dataset) -> ModelConfig {
    let mut cfg = ModelConfig::preset_for("instant_ngp", dataset).unwrap();
    // As preset_for sizes N_max: the box spans half a contracted grid.
    let n_max = if cfg.contraction { 512 } else { 256 };
    cfg.encoding =
        vknerf::oracle::hash_encode::HashGridConfig::from_max_resolution(8, 2, 15, 8, n_max);
    cfg.network.n_input = cfg.encoding.n_output_dims() as u32;
    cfg.batch_samples = 1 << 15;
    cfg.sampling.grid_resolution = 32;
    cfg.sampling.warmup_steps = 64;
    cfg
}

/// The checkpoint alone rebuilds a model (its scene and cameras stored) that
/// renders what the trainer renders, bit for bit, with no dataset.
fn check_render_only(
    ctx: &vknerf::vk::Context,
    trainer: &Trainer<'_>,
    camera: &vknerf::data::Camera,
) {
    let ck = trainer.checkpoint().unwrap();
    let scene = vknerf::nerf::scene::SceneInfo::from_metadata(&ck.metadata)
        .unwrap()
        .unwrap();
    assert_eq!(scene, trainer.scene);
    let alone = vknerf::nerf::model::model_for_rendering(ctx, &ck).unwrap();
    let a = trainer.render(camera, scene.background).unwrap();
    let b = alone.render(camera, scene.background).unwrap();
    assert!(
        a.rgb
            .iter()
            .zip(&b.rgb)
            .all(|(x, y)| x.to_bits() == y.to_bits()),
        "a model rebuilt from its checkpoint alone renders differently"
    );
    assert_eq!(a.median_depth, b.median_depth);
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
            // The exact depth is in the capture's units; the model's in the
            // normalised frame's.
            let dist = z / d.dot(frame.camera.forward()) * test.transform.scale;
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
            size: 40,
            seed: 5,
            motion: None,
            specular: false,
        },
        kind,
    )
    .unwrap();
    let train = load(&dir.0, Split::Train, 1).unwrap();
    let test = load(&dir.0, Split::Test, 1).unwrap();
    assert_eq!(train.kind, kind);
    let ctx = common::context();
    let cfg = tiny_config(&train);
    if train.cascades > 1 {
        // Steps of about 5 pixel footprints: at 40 pixels, the cap.
        assert_eq!(cfg.sampling.cone_angle, cone_angle_for(&train));
        assert_eq!(cfg.sampling.cone_angle, UNBOUNDED_CONE_ANGLE_MAX);
    }
    let mut trainer = Trainer::new(&ctx, &train, &cfg, 11).unwrap();
    let mut cut_steps = 0;
    for i in 0..steps {
        let stats = trainer.step(i % 50 == 49).unwrap();
        assert!(stats.samples > 0, "step {}: no samples marched", stats.step);
        // The marcher writes what fits of what the rays ask for.
        assert!(
            stats.wanted >= stats.marched,
            "step {}: {} samples marched of {} wanted",
            stats.step,
            stats.marched,
            stats.wanted
        );
        cut_steps += (stats.wanted > stats.marched) as u32;
        if let Some(l) = stats.loss {
            assert!(l.is_finite(), "loss {l} at step {}", stats.step);
        }
    }
    let s = score(&trainer, &train, &test);
    check_render_only(&ctx, &trainer, &test.frames[0].camera);
    eprintln!(
        "{kind}: held-out PSNR {:.2} dB, mean-colour baseline {:.2} dB, median relative depth \
         error {:.3}; {cut_steps} of {steps} steps cut rays at the marcher's capacity",
        s.0, s.1, s.2
    );
    drop(trainer);
    common::finish(ctx);
    s
}

/// The forward rig trains in NDC. Floors: predicting the mean colour scores
/// the baseline (19.3 dB here: the wall behind the objects is most of every
/// view); the model reached 25.03 and 25.10 dB in two runs (+5.7 dB), with
/// a median depth error of 0.148 to 0.151. The floors, baseline + 4 dB and a
/// depth error under 25 %, leave 1.7 dB and 10 points for the atomics'
/// run-to-run noise (about 0.5 dB) and stay far above a model that learned
/// only the mean colour or a flat backdrop (whose depth error against the
/// objects in front of the wall is over 50 %).
#[test]
fn forward_facing_rig_trains_in_ndc() {
    let (psnr, base, depth) = train_layout(SceneKind::Forward, 20, 300);
    assert!(
        psnr > base + 4.0,
        "PSNR {psnr:.2} dB, baseline {base:.2} dB"
    );
    assert!(depth < 0.25, "median relative depth error {depth:.3}");
}

/// The unbounded walk trains with cascades out to its sky, the scene
/// contraction, a near distance and steps of a few pixel footprints
/// (`cone_angle_for`: at 40 pixels its cap, 1/64). Floor: the model reached
/// 22.40 dB against the mean colour's 16.27 dB (+6.1 dB; 20.76 dB with rays
/// starting at half the nearest depth instead of `near_for`'s 0.8, 19.74 dB
/// with Instant-NGP's 1/256 as well, 18.70 and 18.71 dB with the
/// contraction's box the scene box and no near distance, 18.96 dB with the
/// box grown to hold the cameras); baseline + 2 dB leaves 4 dB for noise and
/// fails a model that learned only the mean colour or the sky. No depth
/// floor: at 40 pixels and 32 views this tiny model still puts some haze
/// between the near distance and the surfaces (median relative depth error,
/// printed: 0.32 here, 0.50 with the near distance at half the nearest
/// depth, 0.63 with steps of 1/256 as well, 0.84 before the near
/// distance). Every step's rays ask for more samples than its batch of 2^15
/// holds (the progress line's "rays cut", printed).
#[test]
fn unbounded_walk_trains_with_cascades() {
    let (psnr, base, _depth) = train_layout(SceneKind::Unbounded, 32, 300);
    assert!(
        psnr > base + 2.0,
        "PSNR {psnr:.2} dB, baseline {base:.2} dB"
    );
}

/// `vknerf train --cone-angle` and `--near` set the march's cone angle and
/// near distance (printed and stored in the checkpoint); without them an
/// unbounded scene takes `cone_angle_for`'s angle and `near_for`'s distance;
/// a value out of range is refused naming the flag, before anything is
/// written.
#[test]
fn train_takes_the_cone_angle_and_the_near_distance_from_flags() {
    let dir = common::TempDir::new("cone-angle-cli");
    let scene = dir.path().join("scene");
    generate_layout(
        &scene,
        &GenerateOptions {
            views: 8,
            size: 24,
            seed: 3,
            motion: None,
            specular: false,
        },
        SceneKind::Unbounded,
    )
    .unwrap();
    let train = load(&scene, Split::Train, 1).unwrap();
    let run = |extra: &[&str], out: &str| {
        let out = dir.path().join(out);
        let mut args = vec!["train", "--data", scene.to_str().unwrap(), "--steps", "2"];
        args.extend([
            "--eval-every",
            "0",
            "--batch-samples",
            "4096",
            "--size",
            "12",
        ]);
        args.extend(["--out", out.to_str().unwrap()]);
        args.extend(extra);
        common::run_exe(env!("CARGO_BIN_EXE_vknerf"), &args)
    };
    let stored = |out: &str| {
        vknerf::nerf::checkpoint::Checkpoint::load(
            &dir.path().join(out).join("checkpoint.safetensors"),
        )
        .unwrap()
        .config
        .sampling
    };
    let (code, text) = run(&["--cone-angle", "0.02", "--near", "0.3"], "set");
    assert_eq!(code, Some(0), "{text}");
    common::assert_contains(
        &text,
        &["cone angle 0.02", "rays start 0.300 from the camera"],
    );
    assert_eq!(stored("set").cone_angle, 0.02);
    assert_eq!(stored("set").near, 0.3);
    let (code, text) = run(&[], "default");
    assert_eq!(code, Some(0), "{text}");
    assert_eq!(stored("default").cone_angle, cone_angle_for(&train));
    // The default near distance: 0.8 of the nearest z-depth any training
    // view sees (the generator writes exact bounds), so no ray starts
    // behind a surface, and every view keeps its own nearest surface.
    let nearest = train
        .frames
        .iter()
        .map(|f| f.bounds.expect("the generator writes bounds")[0])
        .fold(f32::INFINITY, f32::min);
    let near = stored("default").near;
    assert!(nearest.is_finite() && nearest > 0.0, "{nearest}");
    assert!(
        (near - 0.8 * nearest).abs() <= 1e-6 * nearest,
        "{near} against {nearest}"
    );
    for bad in ["--cone-angle=2", "--cone-angle=-0.1", "--cone-angle=NaN"] {
        let (code, text) = run(&[bad], "refused");
        assert_ne!(code, Some(0), "{text}");
        common::assert_contains(&text, &["--cone-angle must be a number from 0 to 1"]);
        assert!(!dir.path().join("refused").exists(), "{bad}: wrote output");
    }
    for bad in ["--near=-1", "--near=NaN", "--near=inf"] {
        let (code, text) = run(&[bad], "refused");
        assert_ne!(code, Some(0), "{text}");
        common::assert_contains(&text, &["--near must be a distance of 0 or more"]);
        assert!(!dir.path().join("refused").exists(), "{bad}: wrote output");
    }
}
