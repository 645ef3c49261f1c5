//! The stage-by-stage oracle check of `vknerf-bench train`: it passes on an
//! honest step, fails on a stage whose device output is perturbed (library,
//! under validation), and the binary exits non-zero when a stage disagrees.

mod common;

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

#[test]
fn the_binary_exits_non_zero_when_a_stage_disagrees() {
    let (code, text) = bench_train(&["--perturb", "composite_bwd_loss=0.5"]);
    assert_eq!(code, Some(1), "perturbed run:\n{text}");
    let line = text
        .lines()
        .find(|l| l.starts_with("composite_bwd_loss "))
        .unwrap_or_else(|| panic!("no check line:\n{text}"));
    assert!(line.contains("FAIL"), "{line}");
    assert!(text.contains("disagree with their oracles"), "{text}");

    let (code, text) = bench_train(&[]);
    assert_eq!(code, Some(0), "honest run:\n{text}");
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
