//! Reproducible training (`ModelConfig::deterministic`, `vknerf train
//! --deterministic`): two runs of the same steps from the same seed on this
//! device give bit-identical checkpoints, every tensor compared bit by bit;
//! a run resumed from a checkpoint continues bit-identically; the models
//! whose kernels have no fixed-order reduction are refused by name.

use crate::common;

use vknerf::nerf::checkpoint::Checkpoint;
use vknerf::nerf::config::ModelConfig;
use vknerf::nerf::trainer::Trainer;

/// Steps per run: past the occupancy grid's warm-up (every step refreshes
/// it) and over a refresh of the grid's random cells after it.
const STEPS: u32 = 6;

fn deterministic_config() -> ModelConfig {
    let mut cfg = common::tiny_config();
    cfg.deterministic = true;
    cfg
}

/// Trains [`STEPS`] steps of `cfg` from `seed`, reading the loss back every
/// step (a read must not change the result either), and returns the
/// checkpoints before the first step, after half the steps and after the last.
fn run(
    ctx: &vknerf::vk::Context,
    train: &vknerf::data::Dataset,
    cfg: &ModelConfig,
    seed: u64,
) -> [Checkpoint; 3] {
    let mut trainer = Trainer::new(ctx, train, cfg, seed).unwrap();
    let before = trainer.checkpoint().unwrap();
    let mut half = None;
    for i in 0..STEPS {
        if i == STEPS / 2 {
            half = Some(trainer.checkpoint().unwrap());
        }
        let st = trainer.step(true).unwrap();
        assert!(st.samples > 0, "step {}: no samples", st.step);
        assert!(
            st.loss.is_some_and(f32::is_finite),
            "step {}: loss {:?}",
            st.step,
            st.loss
        );
    }
    [before, half.unwrap(), trainer.checkpoint().unwrap()]
}

/// Panics unless `a` and `b` hold the same tensors with the same bits,
/// naming the first tensor that differs, how many values and by how much.
fn assert_bit_identical(a: &Checkpoint, b: &Checkpoint, what: &str) {
    assert_eq!(a.config, b.config, "{what}: configurations differ");
    assert_eq!(a.step, b.step, "{what}: step counts differ");
    assert_eq!(a.metadata, b.metadata, "{what}: metadata differs");
    let names: Vec<_> = a.tensors.keys().collect();
    assert_eq!(
        names,
        b.tensors.keys().collect::<Vec<_>>(),
        "{what}: tensor names"
    );
    for (name, ta) in &a.tensors {
        let tb = &b.tensors[name];
        assert_eq!(ta.shape, tb.shape, "{what}: {name}: shapes");
        let differ: Vec<(f32, f32)> = ta
            .data
            .iter()
            .zip(&tb.data)
            .filter(|(x, y)| x.to_bits() != y.to_bits())
            .map(|(x, y)| (*x, *y))
            .collect();
        let worst = differ
            .iter()
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            differ.is_empty(),
            "{what}: {name}: {} of {} values differ (largest difference {worst:e}, first {:?})",
            differ.len(),
            ta.data.len(),
            differ[0]
        );
    }
    // And the file bytes, as `vknerf train` writes them.
    assert_eq!(
        a.to_bytes().unwrap(),
        b.to_bytes().unwrap(),
        "{what}: bytes"
    );
}

/// How many values of `name` training changed from `before` to `after`.
fn changed(before: &Checkpoint, after: &Checkpoint, name: &str) -> usize {
    let (x, y) = (&before.tensors[name].data, &after.tensors[name].data);
    x.iter()
        .zip(y)
        .filter(|(p, q)| p.to_bits() != q.to_bits())
        .count()
}

#[test]
fn two_deterministic_runs_give_bit_identical_checkpoints_and_resume_continues_them() {
    let dir = common::TempDir::new("scene");
    let train = common::generated_train(dir.path(), 12, 24, 3);
    let ctx = common::context();
    let cfg = deterministic_config();
    let [initial, half, first] = run(&ctx, &train, &cfg, 11);
    let [initial2, _, second] = run(&ctx, &train, &cfg, 11);
    assert_bit_identical(&initial, &initial2, "initial checkpoints");
    assert_bit_identical(&first, &second, "two runs");

    // The runs trained: every parameter group and its moments moved (a
    // comparison of two untouched models would pass trivially), in many
    // entries of the table (the scatter whose order is at stake).
    for name in first.tensors.keys() {
        let n = changed(&initial, &first, name);
        assert!(n > 0, "{name}: unchanged by {STEPS} steps");
        eprintln!(
            "{name}: {n} of {} values trained",
            first.tensors[name].data.len()
        );
    }
    assert!(
        changed(&initial, &first, "hash_table") > 1000,
        "too few table entries trained to test the scatter's order"
    );
    assert_eq!(first.step, STEPS as u64);

    // The option is stored in the checkpoint and read back from the file.
    let bytes = half.to_bytes().unwrap();
    let loaded = Checkpoint::from_bytes(dir.path(), &bytes).unwrap();
    assert!(
        loaded.config.deterministic,
        "the option did not survive the file"
    );

    // A run restored from the file's checkpoint after half the steps, in a
    // fresh trainer, ends where the straight run ends.
    let mut resumed = Trainer::new(&ctx, &train, &cfg, 11).unwrap();
    resumed.restore(&loaded).unwrap();
    for _ in STEPS / 2..STEPS {
        resumed.step(true).unwrap();
    }
    assert_bit_identical(&first, &resumed.checkpoint().unwrap(), "resumed run");
    drop(resumed);
    common::finish(ctx);
}

/// A preset, a change to it, and what the refusal must name.
type Refusal = (&'static str, fn(&mut ModelConfig), &'static str);

#[test]
fn deterministic_refuses_the_models_whose_gradients_only_have_float_atomics() {
    let cases: [Refusal; 3] = [
        ("nerf", |_| {}, "dense MLP's weight gradient"),
        ("nerfies", |_| {}, "warp codes' gradient"),
        (
            "instant_ngp",
            |c| *c = c.clone().with_appearance(8, 10),
            "appearance codes' gradient",
        ),
    ];
    for (preset, change, want) in cases {
        let mut cfg = ModelConfig::preset(preset).unwrap();
        change(&mut cfg);
        assert!(cfg.validate().is_ok(), "{preset}: valid without the option");
        cfg.deterministic = true;
        let err = cfg.validate().unwrap_err().to_string();
        common::assert_contains(&err, &["deterministic", want, "without --deterministic"]);
    }
    // The hash-grid presets are accepted.
    for preset in ["instant_ngp", "instant_ngp_mip"] {
        let mut cfg = ModelConfig::preset(preset).unwrap();
        cfg.deterministic = true;
        cfg.validate().unwrap();
    }
}
