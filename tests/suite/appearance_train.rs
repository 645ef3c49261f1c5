//! End to end, under validation: per-image appearance codes on a tiny
//! generated scene whose training photos are each scaled by their own
//! brightness factor (an exposure change between photos), held-out views
//! unscaled. With codes the held-out PSNR must beat the same run without
//! them; the codes survive a checkpoint round trip.

use crate::common;

use vknerf::data::{load_blender, Dataset, Split};
use vknerf::eval::metrics::psnr;
use vknerf::nerf::checkpoint::Checkpoint;
use vknerf::nerf::config::ModelConfig;
use vknerf::nerf::trainer::Trainer;
use vknerf::scene::generator::{generate, GenerateOptions};
use vknerf::vk::Context;

/// Code width of the test (8: a brightness needs one; every width is its own
/// colour-network kernel to compile).
const DIMS: u32 = 8;

/// Training steps of each run.
const STEPS: u32 = 500;

/// tests/suite/train.rs's small model with 32-wide networks and 2^13 samples per
/// batch, so that two runs fit the test's time (building the 64-wide colour
/// network's generated kernels alone takes about 13 s under validation).
fn tiny_config() -> ModelConfig {
    let mut cfg = ModelConfig::instant_ngp(256);
    cfg.encoding =
        vknerf::oracle::hash_encode::HashGridConfig::from_max_resolution(8, 2, 15, 8, 256);
    cfg.network.n_input = cfg.encoding.n_output_dims() as u32;
    cfg.network.n_neurons = 32;
    cfg.rgb_network.n_neurons = 32;
    cfg.batch_samples = 1 << 13;
    cfg.sampling.grid_resolution = 32;
    cfg.sampling.warmup_steps = 64;
    cfg
}

/// Image `i` of `n`'s brightness factor: the values 0.4 + 1.2 (j + 0.5) / n,
/// evenly spread over [0.4, 1.6] (mean 1), dealt out of order (j = 7 i mod n).
fn factor(i: usize, n: usize) -> f32 {
    0.4 + 1.2 * (((7 * i) % n) as f32 + 0.5) / n as f32
}

/// Mean PSNR of `trainer`'s renders of `test` over white.
fn score(trainer: &Trainer<'_>, test: &Dataset) -> f64 {
    let mut sum = 0.0;
    for (i, frame) in test.frames.iter().enumerate() {
        let out = trainer.render(&frame.camera, [1.0; 3]).unwrap();
        sum += psnr(&out.rgb, &test.rgb_f32(i));
    }
    sum / test.frames.len() as f64
}

/// Trains `cfg` on `train` for [`STEPS`] steps.
fn train<'c>(ctx: &'c Context, train: &Dataset, cfg: &ModelConfig) -> Trainer<'c> {
    let mut trainer = Trainer::new(ctx, train, cfg, 7).unwrap();
    for i in 0..STEPS {
        let stats = trainer.step(i % 100 == 99).unwrap();
        assert!(stats.samples > 0, "step {}: no samples marched", stats.step);
        if let Some(l) = stats.loss {
            assert!(l.is_finite(), "loss {l} at step {}", stats.step);
        }
    }
    trainer
}

/// The codes as bits.
fn code_bits(ctx: &Context, trainer: &Trainer<'_>) -> Vec<u32> {
    let a = trainer
        .field
        .appearance
        .as_ref()
        .expect("the model has codes");
    let v: Vec<f32> = ctx.download(&a.codes.values).unwrap();
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn appearance_codes_absorb_per_image_exposure() {
    let dir = std::env::temp_dir().join(format!("vknerf-appearance-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    generate(
        &dir,
        &GenerateOptions {
            views: 24,
            size: 40,
            seed: 5,
            motion: None,
            specular: false,
        },
    )
    .unwrap();
    let mut train_set = load_blender(&dir, Split::Train, 1).unwrap();
    let test = load_blender(&dir, Split::Test, 1).unwrap();
    // Each photo's colour scaled by its factor, in 8 bits as a camera
    // would write it (clipped at 255, as an overexposed photo is).
    let n = train_set.frames.len();
    let factors: Vec<f32> = (0..n).map(|i| factor(i, n)).collect();
    vknerf::data::scale_exposures(&mut train_set, &factors).unwrap();
    let ctx = common::context();
    let plain = tiny_config();
    let coded = plain
        .clone()
        .with_appearance(DIMS, train_set.frames.len() as u32);
    let start = std::time::Instant::now();
    let without = score(&train(&ctx, &train_set, &plain), &test);
    let mut trainer = train(&ctx, &train_set, &coded);
    let with = score(&trainer, &test);
    eprintln!(
        "held-out PSNR without codes {without:.2} dB, with {with:.2} dB ({:.1} s)",
        start.elapsed().as_secs_f64()
    );
    // Without codes the network can only fit each photo's exposure through
    // the view dependence of its colour, which held-out directions then get
    // wrong; with them it learns one colour per point and renders novel views
    // with the mean code (the mean exposure, 1). The gain grows with training
    // (the baseline needs long to bake the exposures in). Measured on
    // lavapipe under validation: exposures over [0.6, 1.4], 400 steps gave
    // +0.49 dB and 800 steps +1.56 and +1.77 dB; over [0.4, 1.6] (kept: a
    // wider spread shows the gain sooner), 500 steps gave +1.13 dB (21.31
    // against 22.44 dB, 2026-12-24). Runs of one seed differ by up to 0.5 dB
    // (the atomics' order), so 0.5 dB is the floor: a gain a model with
    // working codes clears and that noise alone does not reach.
    assert!(
        with > without + 0.5,
        "with codes {with:.2} dB, without {without:.2} dB"
    );

    // The codes come back from a checkpoint bit for bit, with Adam's moments:
    // save, train on, load and restore, and the codes and a render are those
    // of the saved model.
    let ckpt = dir.join("out/checkpoint.safetensors");
    let saved = trainer.checkpoint().unwrap();
    let stored = saved.tensor("appearance_codes").unwrap();
    assert_eq!(
        stored.data.len(),
        (train_set.frames.len() + 1) * DIMS as usize
    );
    assert!(saved.tensor("appearance_codes.adam_m").is_ok());
    saved.save(&ckpt).unwrap();
    let codes_before = code_bits(&ctx, &trainer);
    let before = trainer.render(&test.frames[0].camera, [1.0; 3]).unwrap();
    trainer.step(false).unwrap();
    assert_ne!(
        code_bits(&ctx, &trainer),
        codes_before,
        "a step moves the codes"
    );
    let loaded = Checkpoint::load(&ckpt).unwrap();
    assert_eq!(loaded.config, coded);
    trainer.restore(&loaded).unwrap();
    assert_eq!(code_bits(&ctx, &trainer), codes_before);
    let after = trainer.render(&test.frames[0].camera, [1.0; 3]).unwrap();
    assert!(
        before
            .rgb
            .iter()
            .zip(&after.rgb)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "a restored checkpoint renders differently"
    );
    assert_eq!(trainer.checkpoint().unwrap(), saved);
    // Rendering needs no training images (the mean code), training needs the
    // split the codes were made for.
    let mut on_test = Trainer::new(&ctx, &test, &coded, 7).unwrap();
    on_test.restore(&loaded).unwrap();
    on_test.render(&test.frames[0].camera, [1.0; 3]).unwrap();
    let err = on_test.step(false).unwrap_err().to_string();
    assert!(err.contains("appearance codes for"), "{err}");
    eprintln!("test done in {:.1} s", start.elapsed().as_secs_f64());
    drop((trainer, on_test));
    common::finish(ctx);
    std::fs::remove_dir_all(&dir).unwrap();
}
