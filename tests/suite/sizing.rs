//! The model's size (`config::sizing`): the parameters a configuration
//! counts are the ones the built model trains; the pixels the rule counts are
//! the ones with alpha; `vknerf train --size auto --max-mb` honours its cap
//! end to end (metrics.json and the checkpoint), and a fixed `--size` over
//! the cap is refused naming the flags. (The rule's monotonicity and its
//! caps on synthetic inputs are unit tests in `src/config/sizing.rs`.)

use crate::common;

use common::{assert_contains, TempDir};
use vknerf::config::sizing::{MemoryLimits, SceneStats, SizeRequest, TableSize};
use vknerf::nerf::checkpoint::Checkpoint;
use vknerf::nerf::model::Model;
use vknerf::nerf::trainer::Trainer;

#[test]
fn parameter_count_is_what_the_model_trains() {
    let dir = TempDir::new("sizing_count");
    let train = common::generated_train(dir.path(), 6, 16, 1);
    let ctx = common::context();
    let stats = SceneStats::of(&train);
    let auto = SizeRequest {
        table: Some(TableSize::Auto),
        max_params: None,
        ..Default::default()
    };
    let (sized, sizing) = common::tiny_config()
        .sized(&auto, &stats, &MemoryLimits::of(ctx.info()))
        .unwrap();
    let mut configs = vec![sized.clone(), sized.with_appearance(4, 6)];
    let mut nerfies = vknerf::nerf::config::ModelConfig::nerfies(128, 6);
    nerfies.encoding = common::tiny_config().encoding;
    nerfies.network.n_input = nerfies.encoding.n_output_dims() as u32;
    nerfies.batch_samples = 1 << 13;
    nerfies.sampling.grid_resolution = 16;
    configs.push(nerfies);
    assert_eq!(sizing.parameters, configs[0].parameter_count());
    for cfg in &configs {
        let trainer = Trainer::new(&ctx, &train, cfg, 1).unwrap();
        assert_eq!(
            Model::parameter_count(&trainer),
            cfg.parameter_count(),
            "{}",
            cfg.summary()
        );
    }
    common::finish(ctx);
}

/// `--size auto` with a time budget: the probe steps measure a rate and
/// the budget term reads it; the model handed back has not kept them (step
/// 0, and it trains as a fresh model of its size does); a step budget needs
/// no probe and has no budget term.
#[test]
fn the_budget_term_probes_and_leaves_a_fresh_model() {
    use vknerf::nerf::run::{new_sized_model, Budget};
    let dir = TempDir::new("sizing_budget");
    let train = common::generated_train(dir.path(), 6, 16, 1);
    let ctx = common::context();
    let auto = SizeRequest {
        table: Some(TableSize::Auto),
        ..Default::default()
    };
    let cfg = common::tiny_config();
    let (mut model, sizing) =
        new_sized_model(&ctx, &train, &cfg, &auto, Budget::Seconds(30.0), 1).unwrap();
    assert_eq!(model.step_count(), 0);
    let samples = sizing.budget_samples.expect("a time budget is probed");
    assert!(samples > 0, "{sizing:?}");
    let images = vknerf::config::sizing::auto_log2_table(
        &SceneStats::of(&train),
        cfg.encoding.n_levels,
        cfg.encoding.n_features_per_level,
        cfg.encoding.max_resolution().round() as u32,
    );
    let budget = vknerf::config::sizing::budget_log2_table(samples);
    assert_eq!(sizing.budget_log2_table, Some(budget));
    assert_eq!(sizing.rule_log2_table, Some(images.min(budget)));
    assert_eq!(
        model.config().encoding.log2_hashmap_size,
        images.min(budget)
    );
    // The probe left the parameters where a fresh model of the same seed
    // starts: their first steps' losses agree.
    let mut fresh = vknerf::nerf::model::new_model(&ctx, &train, model.config(), 1).unwrap();
    let a = model.step(true).unwrap().loss.unwrap();
    let b = fresh.step(true).unwrap().loss.unwrap();
    assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{a} against {b}");
    // A step budget: nothing probed, no budget term (a smaller table trains
    // no more steps of a fixed count), the images' table.
    let (m, sizing) = new_sized_model(&ctx, &train, &cfg, &auto, Budget::Steps(7), 1).unwrap();
    assert_eq!(m.step_count(), 0);
    assert_eq!(sizing.budget_samples, None);
    assert_eq!(sizing.budget_log2_table, None);
    assert_eq!(m.config().encoding.log2_hashmap_size, images);
    drop((model, fresh, m));
    common::finish(ctx);
}

#[test]
fn scene_pixels_are_the_ones_with_alpha() {
    let dir = TempDir::new("sizing_pixels");
    let train = common::generated_train(dir.path(), 4, 24, 2);
    let s = SceneStats::of(&train);
    assert_eq!((s.images, s.pixels, s.longest_side), (4, 4 * 24 * 24, 24));
    let by_hand: u64 = train
        .frames
        .iter()
        .map(|f| {
            assert_eq!(f.image.channels, 4);
            f.image
                .pixels
                .chunks_exact(4)
                .filter(|p| p[3] >= 128)
                .count() as u64
        })
        .sum();
    assert_eq!(s.scene_pixels, by_hand);
    // The generated scene's object fills part of each view, not all of it.
    assert!(
        s.scene_pixels > s.pixels / 20 && s.scene_pixels < s.pixels,
        "{s:?}"
    );
}

fn vknerf(args: &[&str]) -> (Option<i32>, String) {
    common::run_exe(env!("CARGO_BIN_EXE_vknerf"), args)
}

fn bench(args: &[&str]) -> (Option<i32>, String) {
    common::run_exe(env!("CARGO_BIN_EXE_vknerf-bench"), args)
}

/// The built-in scene, 8 views of `size` pixels from `seed`'s cameras,
/// under `dir/scene`.
fn generated(dir: &TempDir, size: u32, seed: u64) -> std::path::PathBuf {
    let scene = dir.path().join("scene");
    let gen = vknerf::scene::generator::GenerateOptions {
        views: 8,
        size,
        seed,
        motion: None,
        specular: false,
    };
    vknerf::scene::generator::generate(&scene, &gen).unwrap();
    scene
}

#[test]
fn train_honours_the_parameter_cap() {
    let dir = TempDir::new("sizing_cli");
    let scene = generated(&dir, 32, 5);
    let (s, o) = (scene.to_str().unwrap(), dir.path().join("run"));
    let out = o.to_str().unwrap();
    // 1 MiB of f32: 262,144 parameters; the auto table (2^14 here) has
    // more (16 levels), so the cap lowers it.
    let (code, text) = vknerf(&[
        "train",
        "--data",
        s,
        "--out",
        out,
        "--steps",
        "3",
        "--eval-every",
        "0",
        "--batch-samples",
        "4096",
        "--size",
        "auto",
        "--max-mb",
        "1",
    ]);
    assert_eq!(code, Some(0), "{text}");
    assert_contains(
        &text,
        &["size auto: table 2^", "for the cap of 262144 parameters"],
    );
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(o.join("metrics.json")).unwrap()).unwrap();
    let params = m["parameters"].as_u64().unwrap();
    assert!(params <= 262_144, "{params}");
    // A step budget has no budget term: the cap lowered the images' table.
    assert!(m["sizing"]["budget_samples"].is_null(), "{}", m["sizing"]);
    let t = m["sizing"]["log2_table"].as_u64().unwrap() as u32;
    assert!(t < m["sizing"]["rule_log2_table"].as_u64().unwrap() as u32);
    let ck = Checkpoint::load(&o.join("checkpoint.safetensors")).unwrap();
    assert_eq!(ck.config.encoding.log2_hashmap_size, t);
    assert_eq!(ck.config.parameter_count(), params);

    // A fixed table over the cap, and a table beyond any device: refused,
    // naming the flags, before anything is written.
    let o2 = dir.path().join("refused");
    for (args, want) in [
        (
            &["--size", "19", "--max-params", "100000"][..],
            "--size 19 gives",
        ),
        (&["--size", "25"][..], "--size '25'"),
        (&["--max-params", "10"][..], "raise the cap"),
    ] {
        let mut all = vec![
            "train",
            "--data",
            s,
            "--out",
            o2.to_str().unwrap(),
            "--steps",
            "1",
        ];
        all.extend_from_slice(args);
        let (code, text) = vknerf(&all);
        assert_eq!(code, Some(2), "{args:?}: {text}");
        assert_contains(&text, &[want]);
        assert!(!text.contains("panicked"), "{text}");
        assert!(!o2.join("checkpoint.safetensors").exists());
    }
}

/// `vknerf-bench frontier` on a tiny scene: the automatic size, a fixed one
/// and a narrower network, each trained and scored; the JSON, the table and
/// the three charts written; the check of the automatic size stated; a
/// redraw with peers from the JSON; a peers file with a bad field refused
/// naming the entry and the field.
#[test]
fn the_frontier_bench_marks_auto_and_the_front() {
    let dir = TempDir::new("frontier");
    let scene = generated(&dir, 16, 6);
    let out = dir.path().join("out");
    let (s, o) = (scene.to_str().unwrap(), out.to_str().unwrap());
    let peers = dir.path().join("peers.json");
    std::fs::write(
        &peers,
        r#"[{"name": "peer", "seconds": 3, "psnr": 12.5, "parameters": 5000000}]"#,
    )
    .unwrap();
    let common_args = [
        "--seconds",
        "1.5",
        "--fractions",
        "0.5,1",
        "--eval-views",
        "1",
        "--batch-samples",
        "4096",
        "--sizes",
        "12",
        "--levels",
        "16",
        "--widths",
        "32",
    ];
    let mut args = vec!["frontier", "--data", s, "--out", o, "--name", "tiny"];
    args.extend_from_slice(&common_args);
    let (code, text) = bench(&args);
    assert_eq!(code, Some(0), "{text}");
    assert_contains(
        &text,
        &[
            "instant_ngp auto (2^14) **(auto)**",
            "instant_ngp 2^12 |",
            "w=32 |",
        ],
    );
    for f in ["tiny.json", "tiny.md"]
        .into_iter()
        .map(String::from)
        .chain(
            ["time", "params", "render"]
                .iter()
                .flat_map(|c| [format!("tiny_psnr_{c}.png"), format!("tiny_psnr_{c}.svg")]),
        )
    {
        assert!(out.join(&f).is_file(), "{f} missing:\n{text}");
    }
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("tiny.json")).unwrap()).unwrap();
    let points = doc["frontier"]["points"].as_array().unwrap();
    assert_eq!(points.len(), 3, "{points:?}");
    // The fewest parameters is always on the parameters' front.
    let fewest = points
        .iter()
        .min_by_key(|p| p["parameters"].as_u64().unwrap())
        .unwrap();
    assert_eq!(fewest["front_parameters"], true);
    let check = &doc["frontier"]["auto_checks"][0];
    assert!(
        check["verdict"].as_str().unwrap().starts_with("auto ("),
        "{check}"
    );
    // The redraw with peers: no training, the peer in the table.
    let json = out.join("tiny.json");
    let redraw = || {
        bench(&[
            "frontier",
            "--from",
            json.to_str().unwrap(),
            "--peers",
            peers.to_str().unwrap(),
        ])
    };
    let (code, text) = redraw();
    assert_eq!(code, Some(0), "{text}");
    assert_contains(&text, &["| peer: peer | 5000000 |"]);
    assert!(!text.contains("quality:"), "trained again:\n{text}");
    // A peer with a negative time: the file, the entry and the field named.
    std::fs::write(
        &peers,
        r#"[{"name": "x", "seconds": 3, "psnr": 1}, {"name": "y", "seconds": -1, "psnr": 1}]"#,
    )
    .unwrap();
    let (code, text) = redraw();
    assert_eq!(code, Some(2), "{text}");
    assert_contains(&text, &["peers.json: entry 1 ('y'): seconds is -1"]);
}
