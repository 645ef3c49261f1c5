//! The stage-by-stage oracle check of `vknerf-bench train`: it passes on an
//! honest step, fails on a stage whose device output is perturbed (library,
//! under validation), and the binary exits non-zero when a stage disagrees.

use crate::common;

use std::path::PathBuf;
use std::process::Command;

use vknerf::bench::step_check::{self, Perturb, STAGES};
use vknerf::data::{load_blender, Split};
use vknerf::nerf::trainer::Trainer;
use vknerf::scene::generator::{generate, GenerateOptions};

/// A small generated scene, made once per test binary.
fn scene() -> PathBuf {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("vknerf-bench-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        generate(
            &dir,
            &GenerateOptions {
                views: 12,
                size: 24,
                seed: 5,
                motion: None,
                specular: false,
            },
        )
        .unwrap();
        dir
    })
    .clone()
}

#[test]
fn the_step_check_passes_and_fails_on_each_perturbed_stage() {
    let train = load_blender(&scene(), Split::Train, 1).unwrap();
    let ctx = common::context();
    {
        let mut trainer = Trainer::new(&ctx, &train, &common::tiny_config(), 3).unwrap();
        for _ in 0..3 {
            trainer.step(false).unwrap();
        }
        // One device step and oracle scene for every run: each run is the
        // same batch from the state the previous run's Adam left.
        let (dev, scene) = step_check::prepare(&ctx, &train, &trainer, 64).unwrap();
        let check = |p: Option<&Perturb>| {
            step_check::check_step(
                &ctx,
                &dev,
                &trainer.field,
                trainer.march_params(),
                trainer.grid().bitfield(),
                &scene,
                step_check::CHECK_SEED,
                trainer.step_count() + 1,
                p,
            )
            .unwrap()
        };
        let checks = check(None);
        eprint!("{}", step_check::format_checks(&checks));
        assert_eq!(checks.len(), STAGES.len());
        for c in &checks {
            assert!(c.pass, "unperturbed {}: {}", c.stage, c.detail);
            assert!(c.elements > 0, "{}: nothing compared", c.stage);
        }
        // An offset of 1 is far beyond every tolerance.
        for stage in STAGES {
            let p = Perturb::parse(&format!("{stage}=1")).unwrap();
            let checks = check(Some(&p));
            let c = checks.iter().find(|c| c.stage == *stage).unwrap();
            assert!(!c.pass, "perturbed {stage} passed: {}", c.detail);
            assert!(c.detail.contains("[perturbed]"), "{stage}: {}", c.detail);
            // The others still pass: the check feeds each oracle the device's inputs.
            for o in checks.iter().filter(|c| c.stage != *stage) {
                assert!(
                    o.pass,
                    "perturbing {stage} failed {}: {}",
                    o.stage, o.detail
                );
            }
        }
        drop((dev, scene));
    }
    common::finish(ctx);
}

#[test]
fn perturb_names_an_unknown_stage() {
    let e = Perturb::parse("marchh=1").unwrap_err().to_string();
    assert!(
        e.contains("unknown stage 'marchh'") && e.contains("hash_encode"),
        "{e}"
    );
    let e = Perturb::parse("march=x").unwrap_err().to_string();
    assert!(e.contains("'x' is not a number"), "{e}");
}

/// Runs `vknerf-bench train` on the scene with the demo preset.
fn bench_train(extra: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_vknerf-bench"))
        .args(["train", "--data"])
        .arg(scene())
        .args([
            "--preset",
            "demo",
            "--batch-samples",
            "8192",
            "--warmup",
            "1",
            "--steps",
            "1",
            "--repeats",
            "1",
            "--check-rays",
            "32",
        ])
        .args(extra)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code(), text)
}

/// The perturbed run (no ceilings: they play no part in the exit code);
/// the honest run's passing table is checked by
/// `the_train_bench_reports_the_step_against_the_machine`.
#[test]
fn the_binary_exits_non_zero_when_a_stage_disagrees() {
    let (code, text) = bench_train(&["--perturb", "composite_bwd_loss=0.5", "--no-roofline"]);
    assert_eq!(code, Some(1), "perturbed run:\n{text}");
    let line = text
        .lines()
        .find(|l| l.starts_with("composite_bwd_loss "))
        .unwrap_or_else(|| panic!("no check line:\n{text}"));
    assert!(line.contains("FAIL"), "{line}");
    assert!(text.contains("disagree with their oracles"), "{text}");
}

/// Every stage of an honest run's oracle check passes, in `text`.
fn assert_check_passes(text: &str) {
    let (_, check) = text
        .split_once("oracle check of step")
        .unwrap_or_else(|| panic!("no check table:\n{text}"));
    for stage in STAGES {
        let line = check
            .lines()
            .find(|l| l.split_whitespace().next() == Some(stage))
            .unwrap_or_else(|| panic!("no line for {stage}:\n{text}"));
        assert!(line.contains("pass"), "{line}");
    }
}

/// `vknerf-bench kernels` holds each stage against ceilings re-measured after
/// every one of its timed runs: the probe's three rates come back for every
/// run, positive and finite, their medians land in the stage's timing, and
/// the stage's fraction is the median of its runs' fractions, each against
/// the probe run after it, rather than against the ceiling it is given
/// (under validation, at reduced sizes).
#[test]
fn the_probe_measures_its_ceilings_beside_every_timed_run() {
    use vknerf::bench::roofline::{Beside, Probe, RunByRun};
    use vknerf::bench::{time_stage, BenchOptions, StageReport, Work};

    let ctx = common::context();
    let small = BenchOptions {
        warmup: 0,
        repeats: 3,
        size_divisor: 64,
        probe: None,
    };
    let probe = Probe::new(&ctx, &small).unwrap();
    let one = probe.run(&ctx).unwrap();
    for (name, rate) in [
        ("fma", one.fma),
        ("gather_texel", one.gather_texel),
        ("stream_texel", one.stream_texel),
    ] {
        assert!(rate.is_finite() && rate > 0.0, "{name}: {rate}");
    }
    let buf = ctx.create_buffer("probe test", 1 << 20).unwrap();
    let opts = BenchOptions {
        probe: Some(&probe),
        ..small
    };
    let t = time_stage(&ctx, &opts, |rec| {
        rec.fill(&buf, 0);
        Ok(())
    })
    .unwrap();
    let beside = t.beside.expect("a probe run after every timed run");
    assert_eq!(beside.runs, 3);
    assert!(beside.fma > 0.0 && beside.gather_texel > 0.0);
    assert!(time_stage(&ctx, &small, |rec| {
        rec.fill(&buf, 0);
        Ok(())
    })
    .unwrap()
    .beside
    .is_none());

    // The fraction is the median of the run-by-run fractions against the
    // probe, not against the rate passed in; the ceiling shown is the
    // probe's median rate.
    let run_by_run = t
        .run_by_run
        .expect("each timed run paired with its probe run");
    assert_eq!(run_by_run.runs, 3);
    let flops = beside.fma * 1e9 * t.ms_median * 1e-3 / 2.0;
    let work = Work {
        elements: 1,
        flops: Some(flops),
        bytes: Some(1e6),
    };
    let row = StageReport::new("probe test", "items", t, work, &[], 0.0).with_roofline("fma", 1e6);
    assert!(row.roofline_beside);
    assert_eq!(row.roofline_ceiling, Some(beside.fma));
    let want = flops * 1e-9 * run_by_run.fma;
    assert!(
        (row.roofline_fraction.unwrap() - want).abs() < 1e-9 * want,
        "{row:?}"
    );
    // A ceiling the probe does not measure keeps the one given.
    let row = row.with_roofline("stream", 2.0);
    assert!(!row.roofline_beside);
    assert_eq!(row.roofline_ceiling, Some(2.0));

    // Medians per ceiling (the upper one of an even count).
    let b = |f: f64, g: f64, s: f64| Beside {
        fma: f,
        gather_texel: g,
        stream_texel: s,
        runs: 1,
    };
    let m = Beside::median(&[b(3.0, 1.0, 9.0), b(1.0, 2.0, 7.0), b(2.0, 3.0, 8.0)]).unwrap();
    assert_eq!(
        (m.fma, m.gather_texel, m.stream_texel, m.runs),
        (2.0, 2.0, 8.0, 3)
    );
    assert!(Beside::median(&[]).is_none());

    // Run by run: each run's time against the probe run after it. Here the
    // medians (500 ms, 2 GFLOP/s) would make 1 Gflop a run 100% of fma;
    // the runs themselves reached 50%, 200% and 50%.
    let runs = [
        (1000.0, b(2.0, 4.0, 1.0)),
        (500.0, b(1.0, 1.0, 1.0)),
        (250.0, b(8.0, 2.0, 1.0)),
    ];
    let r = RunByRun::of(&runs).unwrap();
    assert_eq!(
        (r.fma, r.gather_texel, r.stream_texel, r.runs),
        (0.5, 2.0, 2.0, 3)
    );
    assert_eq!(r.per_unit("gather_texel"), Some(2.0));
    assert_eq!(r.per_unit("stream"), None);
    assert!(RunByRun::of(&[]).is_none());
    drop((probe, buf));
    common::finish(ctx);
}

/// The useful work `vknerf-bench train` counts in each stage of a step,
/// against hand-computed figures for a small model: hash grid L = 2, F = 2;
/// density network 4 -> 8 -> 16 (160 weights); SH degree 4 (16
/// coefficients); colour network 32 -> 8 -> 8 -> 3 (344 weights); a step of
/// 10 rays, 100 samples marched, 40 trained; 1000 parameters.
#[test]
fn the_step_model_counts_each_stages_useful_work() {
    use vknerf::bench::train_step::stage_work;
    use vknerf::nerf::config::ModelConfig;
    use vknerf::nerf::run::StepSizes;
    use vknerf::nerf::stages::*;
    use vknerf::oracle::hash_encode::HashGridConfig;
    use vknerf::oracle::mlp::{MlpConfig, OutputActivation};

    let mut cfg = ModelConfig::instant_ngp(128);
    cfg.encoding = HashGridConfig::from_max_resolution(2, 2, 10, 4, 16);
    cfg.network = MlpConfig::new(4, 8, 1, 16, OutputActivation::None);
    cfg.rgb_network = MlpConfig::new(32, 8, 2, 3, OutputActivation::Sigmoid);
    assert!(!cfg.contraction && cfg.appearance.is_none());
    let sizes = StepSizes {
        rays: 10.0,
        marched: 100.0,
        samples: 40.0,
    };
    // (stage, flops, bytes, a network's).
    let want: [(&str, Option<f64>, f64, bool); 13] = [
        // 60 bytes a ray.
        (RAY_BATCH, None, 600.0, false),
        // 32 bytes a marched sample.
        (MARCH, None, 3200.0, false),
        // Over the 100 marched: hash (1600 gathers, 6 flop and 8 bytes
        // each), density 2 x 160 flop and 20 floats a sample, SH 60 flop and
        // 76 bytes plus the glue's 65 floats, colour 2 x 344 flop and 35
        // floats; the composite of the 40 kept (20 flop, 24 bytes each) and
        // their re-march (32 bytes each).
        (
            COMPACTION,
            Some(9600.0 + 32000.0 + 6000.0 + 68800.0 + 800.0),
            12800.0 + 8000.0 + 7600.0 + 26000.0 + 14000.0 + 960.0 + 1280.0,
            false,
        ),
        // 40 x 2 levels x 8 corners, (2 + 2 F) flop and 4 F bytes each.
        (ENCODE_HASH, Some(3840.0), 5120.0, false),
        // Input 4, output 16, activations 8 floats a sample.
        (DENSITY_MLP, Some(12800.0), 4.0 * 28.0 * 40.0, true),
        (ENCODE_SH_GLUE, Some(2400.0), 3040.0 + 10400.0, false),
        // Input 32, output 3, activations 16.
        (COLOR_MLP, Some(27520.0), 4.0 * 51.0 * 40.0, true),
        // Forward 24 bytes a sample, backward 40; 20 flop each way.
        (COMPOSITE, Some(1600.0), 2560.0, false),
        // Twice the forward's flops; input and its gradient, output and its
        // gradient, activations: 64 + 6 + 16 floats.
        (COLOR_MLP_BACKWARD, Some(55040.0), 4.0 * 86.0 * 40.0, true),
        // The glue backward's 2 x 16 + 1 + 32 floats, the network's 8 + 32 + 8.
        (
            DENSITY_MLP_BACKWARD,
            Some(25600.0),
            4.0 * (65.0 + 48.0) * 40.0,
            true,
        ),
        (ENCODE_HASH_BACKWARD, Some(3840.0), 5120.0, false),
        // 14 flop and 28 bytes a parameter.
        (ADAM, Some(14000.0), 28000.0, false),
        (APPEARANCE_EXPAND, None, 16.0 * 10.0 + 4.0 * 40.0, false),
    ];
    for (stage, flops, bytes, network) in want {
        let got =
            stage_work(&cfg, 1000, &sizes, stage).unwrap_or_else(|| panic!("{stage}: no model"));
        assert_eq!(got.work.flops, flops, "{stage} flops");
        assert_eq!(got.work.bytes, Some(bytes), "{stage} bytes");
        assert_eq!(got.network, network, "{stage}");
    }
    assert!(stage_work(&cfg, 1000, &sizes, OCCUPANCY_UPDATE).is_none());
    assert!(stage_work(&cfg, 1000, &sizes, "no such stage").is_none());
    // The scene contraction adds its 24 bytes a sample to the hash stage.
    cfg.contraction = true;
    let hash = stage_work(&cfg, 1000, &sizes, ENCODE_HASH).unwrap();
    assert_eq!(hash.work.bytes, Some(5120.0 + 960.0));
}

/// The step's fractions: each stage's work at its median time against the
/// ceilings (each the mean of its passes; the faster streaming form), and
/// the whole step's sums against the stages' summed time.
#[test]
fn the_step_report_holds_the_work_against_the_mean_ceilings() {
    use vknerf::bench::roofline::{Ceiling, Roofline};
    use vknerf::bench::train_step::{report, stage_work, StepCeilings};
    use vknerf::bench::Timing;
    use vknerf::nerf::run::{StepSizes, TrainReport};
    use vknerf::nerf::stages::{ADAM, DENSITY_MLP, OCCUPANCY_UPDATE};

    let timing = Timing {
        ms_first: 1.0,
        ms_median: 1.0,
        ms_min: 1.0,
        ms_max: 1.0,
        beside: None,
        run_by_run: None,
    };
    let pass = |fma: f64, stream: f64, texel: f64| Roofline {
        ceilings: [
            ("fma", fma),
            ("fma_bcast", fma / 4.0),
            ("stream", stream),
            ("stream_texel", texel),
        ]
        .iter()
        .map(|&(name, rate)| Ceiling {
            name: name.into(),
            rate,
            unit: "-".into(),
            timing,
            what: String::new(),
        })
        .collect(),
    };
    // fma 100 and 300 (mean 200), fma_bcast mean 50; stream_texel (mean 8)
    // beats stream (mean 2).
    let c = StepCeilings::from_passes(vec![pass(100.0, 1.0, 6.0), pass(300.0, 3.0, 10.0)]).unwrap();
    assert_eq!((c.fma, c.fma_bcast, c.stream), (200.0, 50.0, 8.0));
    assert_eq!(c.stream_kind, "stream_texel");
    assert!(StepCeilings::from_passes(Vec::new()).is_none());

    let cfg = common::tiny_config();
    let sizes = StepSizes {
        rays: 256.0,
        marched: 9000.0,
        samples: 8192.0,
    };
    let run = |adam_ms: f64| TrainReport {
        steps: 10,
        train_seconds: 0.05,
        held: Default::default(),
        compile_seconds: 0.0,
        wall_seconds: 0.0,
        samples_per_second: 0.0,
        rays_per_second: 0.0,
        last_loss: None,
        checkpoint: PathBuf::new(),
        stage_ms: Vec::new(),
        run_steps: 10,
        step_sizes: sizes,
        stage_ms_per_step: vec![
            (DENSITY_MLP.into(), 2.0),
            (ADAM.into(), adam_ms),
            (OCCUPANCY_UPDATE.into(), 0.5),
        ],
    };
    let r = report(&[run(1.0), run(3.0), run(2.0)], &cfg, 5000, Some(c));
    let mlp = stage_work(&cfg, 5000, &sizes, DENSITY_MLP).unwrap().work;
    let adam = stage_work(&cfg, 5000, &sizes, ADAM).unwrap().work;
    let close = |a: Option<f64>, b: f64| {
        let a = a.unwrap_or(f64::NAN);
        assert!((a - b).abs() <= 1e-12 * b.abs(), "{a} against {b}");
    };
    let [d, a, o] = &r.stages[..] else {
        panic!("{:?}", r.stages)
    };
    // The density network at 2 ms: against fma, fma_bcast and the stream.
    let gflops = mlp.flops.unwrap() / 2e-3 * 1e-9;
    close(d.rates.gflops, gflops);
    close(d.rates.of_fma, gflops / 200.0);
    close(d.rates.of_fma_bcast, gflops / 50.0);
    close(d.rates.of_stream, mlp.bytes.unwrap() / 2e-3 * 1e-9 / 8.0);
    // Adam at its median 2 ms, not a network's.
    assert_eq!((a.ms.median, a.ms.min, a.ms.max), (2.0, 1.0, 3.0));
    close(a.rates.of_stream, adam.bytes.unwrap() / 2e-3 * 1e-9 / 8.0);
    assert!(a.rates.of_fma_bcast.is_none());
    // The occupancy update: time, no work.
    assert!(o.flops.is_none() && o.rates.of_fma.is_none());
    // The whole step: both stages' work over 4.5 ms (device) and 5 ms (wall).
    let flops = mlp.flops.unwrap() + adam.flops.unwrap();
    assert_eq!(r.step.device_ms.median, 4.5);
    close(r.step.device.of_fma, flops / 4.5e-3 * 1e-9 / 200.0);
    close(r.step.wall.of_fma, flops / 5e-3 * 1e-9 / 200.0);
    close(
        r.step.device.of_stream,
        (mlp.bytes.unwrap() + adam.bytes.unwrap()) / 4.5e-3 * 1e-9 / 8.0,
    );
}

/// `vknerf-bench train` on the generated scene (a warm-up step, a timed
/// one, the oracle check): every stage passes the check, the JSON
/// holds every stage's work and fractions (finite, positive), the whole
/// step's and the ceilings; every stage the trainer reported has a model but
/// the occupancy update (a renamed scope fails here).
#[test]
fn the_train_bench_reports_the_step_against_the_machine() {
    let dir = common::TempDir::new("train-json");
    let json = dir.0.join("train.json");
    let (code, text) = bench_train(&["--json", json.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{text}");
    assert_check_passes(&text);
    assert!(text.contains("whole step (device time)"), "{text}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let positive = |v: &serde_json::Value, what: &str| {
        let x = v.as_f64().unwrap_or_else(|| panic!("{what}: {v}"));
        assert!(x.is_finite() && x > 0.0, "{what}: {x}");
    };
    let c = &doc["ceilings"];
    for k in ["fma", "fma_bcast", "stream"] {
        positive(&c[k], k);
    }
    assert_eq!(c["passes"].as_array().unwrap().len(), 2);
    for k in ["rays", "marched", "samples"] {
        positive(&doc[k]["median"], k);
    }
    positive(&doc["parameters"], "parameters");
    let stages = doc["stages"].as_array().unwrap();
    let names: Vec<&str> = stages.iter().map(|s| s["name"].as_str().unwrap()).collect();
    use vknerf::nerf::stages::*;
    for want in [
        RAY_BATCH,
        MARCH,
        ENCODE_HASH,
        DENSITY_MLP,
        COLOR_MLP,
        COLOR_MLP_BACKWARD,
        ADAM,
    ] {
        assert!(names.contains(&want), "no {want} in {names:?}");
    }
    for s in stages {
        let name = s["name"].as_str().unwrap();
        positive(&s["ms"]["median"], name);
        if name == OCCUPANCY_UPDATE {
            assert!(s["bytes"].is_null(), "{s}");
            continue;
        }
        let r = &s["rates"];
        positive(&s["bytes"], name);
        positive(&r["gbps"], name);
        positive(&r["of_stream"], name);
        if !s["flops"].is_null() {
            positive(&r["of_fma"], name);
        }
        assert_eq!(
            s["network"].as_bool(),
            Some(r["of_fma_bcast"].is_number()),
            "{s}"
        );
        if s["network"].as_bool() == Some(true) {
            positive(&r["of_fma_bcast"], name);
        }
    }
    let step = &doc["step"];
    positive(&step["flops"], "step flops");
    positive(&step["bytes"], "step bytes");
    for t in ["device", "wall"] {
        for k in ["gflops", "gbps", "of_fma", "of_stream", "of_fma_bcast"] {
            positive(&step[t][k], &format!("step {t} {k}"));
        }
    }
}
