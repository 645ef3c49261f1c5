//! End to end: train the Instant-NGP field on a tiny generated scene and check
//! held-out views, under validation.

use crate::common;

use vknerf::data::Dataset;
use vknerf::eval::metrics::psnr;
use vknerf::nerf::config::ModelConfig;
use vknerf::nerf::trainer::Trainer;

/// Mean PSNR of `trainer`'s renders of every test view, and of the white
/// background, on white.
fn mean_test_psnr(trainer: &Trainer, test: &Dataset) -> (f64, f64) {
    let (mut sum, mut baseline) = (0.0, 0.0);
    for (i, frame) in test.frames.iter().enumerate() {
        let out = trainer.render(&frame.camera, [1.0; 3]).unwrap();
        let truth = test.rgb_f32(i);
        let p = psnr(&out.rgb, &truth);
        baseline += psnr(&vec![1.0f32; truth.len()], &truth);
        eprintln!("test view {i}: {p:.2} dB");
        sum += p;
    }
    let n = test.frames.len() as f64;
    (sum / n, baseline / n)
}

/// The shared tiny model ([`common::trained_tiny`], 300 steps, every loss
/// finite): its held-out PSNR floor and its checkpoint round trip.
#[test]
fn training_a_tiny_scene_reaches_a_psnr_floor_on_held_out_views() {
    let t = common::trained_tiny();
    assert_eq!(t.losses.len(), 6, "a loss read every 50 steps");
    let (train, test) = (&t.train, &t.test);
    let dir = common::TempDir::new("train-test");
    let ctx = common::context();
    let mut trainer = common::trained_tiny_trainer(&ctx);
    let (mean, baseline) = mean_test_psnr(&trainer, test);
    eprintln!("mean test PSNR {mean:.2} dB, white-background baseline {baseline:.2} dB");
    // The floor: predicting the white background everywhere scores about
    // 13 dB here; this model reached 26 dB at this seed on lavapipe. 22 dB
    // leaves 4 dB for run-to-run differences (atomic summation order on other
    // devices) and is still 9 dB above the baseline, far beyond what a model
    // that learned only the silhouette or the mean colour can reach.
    assert!(
        baseline < 16.0,
        "baseline {baseline}: the test scene changed"
    );
    assert!(
        mean > 22.0,
        "mean test PSNR {mean:.2} dB (baseline {baseline:.2} dB)"
    );
    // A checkpoint saved and loaded renders the same image, bit for bit: the
    // parameters and the grid are stored exactly (f32), the bitfield is
    // rebuilt from the grid by the same kernel, and rendering is deterministic.
    let ckpt = dir.path().join("out/checkpoint.safetensors");
    trainer.checkpoint().unwrap().save(&ckpt).unwrap();
    let before = trainer.render(&test.frames[0].camera, [1.0; 3]).unwrap();
    let restored = vknerf::nerf::run::trainer_from_checkpoint(&ctx, train, &ckpt).unwrap();
    assert_eq!(restored.step_count(), trainer.step_count());
    let after = restored.render(&test.frames[0].camera, [1.0; 3]).unwrap();
    assert!(
        before
            .rgb
            .iter()
            .zip(&after.rgb)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "a restored checkpoint renders differently"
    );
    assert_eq!(before.depth, after.depth);
    // Resuming continues the same run: parameters, Adam moments, step and
    // batch size come back, so one more step on each gives the same table (up
    // to the summation order of the atomic gradient scatter).
    let mut restored = restored;
    trainer.step(false).unwrap();
    restored.step(false).unwrap();
    let a: Vec<f32> = ctx.download(&trainer.field.table.values).unwrap();
    let b: Vec<f32> = ctx.download(&restored.field.table.values).unwrap();
    vknerf::compare::assert_close("table after a resumed step", &b, &a, 0.0, 1e-4);
    drop((trainer, restored));
    common::finish(ctx);
}

/// `run::warm_up` dispatches a training step and a render to compile their
/// kernels, then undoes the step: every tensor of the checkpoint (parameters,
/// Adam's moments, the occupancy grid), the step count and the batch size
/// come back bit for bit, so a timed run after it is the run without it.
#[test]
fn warm_up_leaves_the_model_as_it_was() {
    let dir = common::TempDir::new("warm-up");
    let train = common::generated_train(dir.path(), 8, 24, 5);
    let ctx = common::context();
    let mut trainer = Trainer::new(&ctx, &train, &common::small_config(), 3).unwrap();
    // A few steps first, so that the moments and the grid are not all zero.
    for _ in 0..3 {
        trainer.step(false).unwrap();
    }
    let before = trainer.checkpoint().unwrap();
    let seconds = vknerf::nerf::run::warm_up(&mut trainer).unwrap();
    assert!(seconds > 0.0);
    let after = trainer.checkpoint().unwrap();
    assert_eq!(after.step, before.step);
    assert_eq!(after.metadata, before.metadata);
    assert_eq!(
        after.tensors.keys().collect::<Vec<_>>(),
        before.tensors.keys().collect::<Vec<_>>()
    );
    for (name, t) in &before.tensors {
        common::assert_bits_equal(
            &format!("tensor {name} after the warm-up"),
            &t.data,
            &after.tensors[name].data,
        );
    }
    // The step it took did change the model (so the comparison above can fail).
    trainer.step(false).unwrap();
    let stepped = trainer.checkpoint().unwrap();
    assert_ne!(
        stepped.tensors["hash_table"].data,
        before.tensors["hash_table"].data
    );
    drop(trainer);
    common::finish(ctx);
}

/// `Field::precompile_parallel` dispatches each network kernel once, however
/// many threads (each on a device of its own) share the list.
#[test]
fn precompiling_on_threads_dispatches_each_kernel_once() {
    let dir = common::TempDir::new("precompile");
    let train = common::generated_train(dir.path(), 4, 16, 5);
    let ctx = common::context();
    let trainer = Trainer::new(&ctx, &train, &common::small_config(), 3).unwrap();
    let total = trainer.field.precompile_kernels();
    assert_eq!(trainer.precompile(1).unwrap(), total);
    assert_eq!(trainer.precompile(2).unwrap(), total);
    assert!(trainer.field.precompile(&ctx, total).is_err());
    if ctx.info().device_type == "CPU" {
        // forward, inference, data gradient and weight-gradient blocks of
        // each of the two networks.
        assert!(total >= 2 * 4, "{total} kernels");
    } else {
        assert_eq!(total, 0, "only the generated networks precompile");
    }
    drop(trainer);
    common::finish(ctx);
}

/// The `instant_ngp_mip` preset (Zip-NeRF's footprint-weighted hash grid)
/// end to end, as the plain preset above: sized by `preset_for` like
/// `instant_ngp` (the same N_max), shrunk to the same tiny grid with the
/// weighting kept, trained 300 steps on the tiny scene; every step's
/// footprints are written (positive, finite: the cones reach the field), the
/// held-out views must clear the plain test's floor, and a checkpoint
/// restores the preset and its weighting and renders the same image bit for
/// bit.
///
/// The floor: the plain preset's, 22 dB (13 dB for the white background).
/// At the training resolution the footprint is a pixel's, and the levels it
/// fades are those finer than a pixel, which a 48-pixel view cannot show:
/// the weighting must cost the model no more than the plain run's 4 dB
/// margin. Measured on lavapipe at this seed: 26.24 dB (baseline 12.97 dB),
/// as the plain model's 26 dB; the footprints ran 1.2e-2 to 2.7e-2 grid
/// units, fading the finest level (N_max 256) to weights of 0.06 to 0.12.
#[test]
fn instant_ngp_mip_trains_and_round_trips_a_checkpoint() {
    let (dir, train, test) = common::tiny_scene("train-mip");
    let sized = ModelConfig::preset_for("instant_ngp_mip", &train).unwrap();
    let plain = ModelConfig::preset_for("instant_ngp", &train).unwrap();
    assert_eq!(sized.preset, "instant_ngp_mip");
    assert!(sized.encoding.footprint_weighting && !plain.encoding.footprint_weighting);
    assert_eq!(
        sized.encoding.per_level_scale,
        plain.encoding.per_level_scale
    );
    let mut cfg = common::small_config();
    cfg.preset = sized.preset.clone();
    cfg.encoding.footprint_weighting = true;
    let ctx = common::context();
    let mut trainer = Trainer::new(&ctx, &train, &cfg, 7).unwrap();
    let mut last = None;
    for i in 0..300 {
        let stats = trainer.step(i % 50 == 49).unwrap();
        assert!(stats.samples > 0, "step {}: no samples marched", stats.step);
        if let Some(l) = stats.loss {
            assert!(l.is_finite(), "loss {l} at step {}", stats.step);
            eprintln!("mip step {} samples {} loss {l}", stats.step, stats.samples);
            last = Some(l);
        }
        if i == 0 || i == 299 {
            let fp: Vec<f32> = ctx
                .download(trainer.field.scratch.footprint.as_ref().unwrap())
                .unwrap();
            let n = stats.samples as usize;
            assert!(fp[..n].iter().all(|v| v.is_finite() && *v > 0.0));
            eprintln!(
                "step {}: footprints {:.2e} to {:.2e} grid units",
                stats.step,
                fp[..n].iter().cloned().fold(f32::MAX, f32::min),
                fp[..n].iter().cloned().fold(0.0, f32::max)
            );
        }
    }
    assert!(last.is_some());
    let (mean, baseline) = mean_test_psnr(&trainer, &test);
    eprintln!("instant_ngp_mip: mean test PSNR {mean:.2} dB, white baseline {baseline:.2} dB");
    assert!(
        baseline < 16.0,
        "baseline {baseline}: the test scene changed"
    );
    assert!(
        mean > 22.0,
        "mean test PSNR {mean:.2} dB (baseline {baseline:.2} dB)"
    );
    let ckpt = dir.path().join("out/checkpoint.safetensors");
    trainer.checkpoint().unwrap().save(&ckpt).unwrap();
    let before = trainer.render(&test.frames[0].camera, [1.0; 3]).unwrap();
    let restored = vknerf::nerf::run::trainer_from_checkpoint(&ctx, &train, &ckpt).unwrap();
    assert_eq!(restored.field.config.preset, "instant_ngp_mip");
    assert!(restored.field.config.encoding.footprint_weighting);
    let after = restored.render(&test.frames[0].camera, [1.0; 3]).unwrap();
    assert!(
        before
            .rgb
            .iter()
            .zip(&after.rgb)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "a restored checkpoint renders differently"
    );
    drop((trainer, restored));
    common::finish(ctx);
}
