//! The training watchdogs (`nerf::watchdog`): each one provoked on purpose
//! on a tiny generated scene fires with its message and its metrics entry,
//! and a healthy run leaves them all silent; the `finite_check` kernel
//! against its oracle; the rules on hand-made readings.

use crate::common;

use common::TempDir;
use vknerf::data::Dataset;
use vknerf::nerf::model::Model;
use vknerf::nerf::run::{self, Budget, StepEvent, TrainObserver};
use vknerf::nerf::trainer::{BatchStats, StepStats, Trainer};
use vknerf::nerf::watchdog::{ImageCoverage, WatchdogConfig, Watchdogs};
use vknerf::Error;

/// The thresholds `vknerf train` uses, read every 5 steps and watched
/// from step 40, so that a run of a few hundred tiny steps has enough
/// readings.
fn test_config() -> WatchdogConfig {
    WatchdogConfig {
        every: 5,
        grace_steps: 40,
        ..WatchdogConfig::default()
    }
}

/// 16 views of 32 pixels of the built-in scene.
fn scene(dir: &TempDir) -> Dataset {
    common::generated_train(dir.path(), 16, 32, 5)
}

/// The event `train_observed` would build from `st`.
fn event(st: &StepStats) -> StepEvent {
    StepEvent {
        step: st.step,
        run_steps: st.step,
        loss: st.loss,
        last_loss: st.loss,
        elapsed: 0.0,
        fraction: 0.0,
        samples_per_second: 0.0,
        rays_per_second: 0.0,
        samples_per_ray: 0.0,
        batch: st.batch,
        nonfinite_gradients: st.nonfinite_gradients,
        nonfinite_parameters: st.nonfinite_parameters,
    }
}

/// `train_observed` for `steps` steps with `w` watching, into `out`.
fn train_watched(
    model: &mut dyn Model,
    w: &mut Watchdogs,
    steps: u32,
    out: &std::path::Path,
) -> vknerf::Result<run::TrainReport> {
    let mut observers: Vec<&mut dyn TrainObserver> = vec![w];
    run::train_observed(model, Budget::Steps(steps), out, 1e9, false, &mut observers)
}

/// Sets every value of the checkpoint tensor `name` of `t` to `value`.
fn force(t: &mut Trainer, name: &str, value: f32) {
    let mut ck = t.checkpoint().unwrap();
    let tensor = ck.tensors.get_mut(name).unwrap();
    tensor.data.iter_mut().for_each(|v| *v = value);
    t.restore(&ck).unwrap();
}

fn firing(json: &serde_json::Value, name: &str) -> String {
    json[name]["detail"]
        .as_str()
        .unwrap_or_else(|| panic!("no {name} in {json:#}"))
        .to_string()
}

/// A healthy run: no watchdog fires, no step is skipped, the checkpoint is
/// written; the batch statistics are those of a field that learns (colour
/// spread near the targets', some rays opaque, not all).
#[test]
fn a_healthy_run_leaves_every_watchdog_silent() {
    let dir = TempDir::new("healthy");
    let ds = scene(&dir);
    let ctx = common::context();
    let mut t = Trainer::new(&ctx, &ds, &common::tiny_config(), 1).unwrap();
    let mut w = Watchdogs::new(&ds, test_config());
    let report = train_watched(&mut t, &mut w, 300, dir.path()).unwrap();
    let json = w.to_json();
    eprintln!("{json:#}");
    // The guard's share of a step (BENCHMARKS.md, "Watchdogs").
    let total: f64 = report.stage_ms_per_step.iter().map(|(_, ms)| ms).sum();
    for (name, ms) in &report.stage_ms_per_step {
        eprintln!("stage {name}: {ms:.3} ms per step of {total:.3}");
    }
    eprintln!(
        "{} steps in {:.2} s: {:.2} ms per step (wall)",
        report.run_steps,
        report.train_seconds,
        1e3 * report.train_seconds / report.run_steps as f64
    );
    assert!(w.silent(), "a watchdog fired on a healthy run: {json:#}");
    assert_eq!(json["skipped_steps"], 0);
    assert_eq!(json["colour_collapse"], serde_json::Value::Null);
    assert!(json["batch_readings"].as_u64().unwrap() >= 55, "{json:#}");
    assert!(report.checkpoint.is_file());
    // The last reading: the field has learnt colours and a silhouette.
    let st = t.step(true).unwrap();
    let b = st.batch.unwrap();
    eprintln!("{b:?}");
    assert!(b.color_spread > 0.3 * b.target_spread, "{b:?}");
    assert!(b.opaque_fraction > 0.05 && b.solid_fraction < 0.99, "{b:?}");
    assert_eq!(st.nonfinite_gradients | st.nonfinite_parameters, 0);
    drop(t);
    common::finish(ctx);
}

/// A colour network with every weight zero outputs 0 for every sample (it
/// has no biases), sigmoid(0) = 0.5 grey, and gets no gradient: the field
/// keeps learning its density but renders one grey, as nerfstudio's run on
/// lego did. The watchdog stops training with its message.
#[test]
fn a_grey_field_fires_the_colour_collapse_watchdog() {
    let dir = TempDir::new("grey");
    let ds = scene(&dir);
    let ctx = common::context();
    let mut t = Trainer::new(&ctx, &ds, &common::tiny_config(), 1).unwrap();
    force(&mut t, "color_weights", 0.0);
    let mut w = Watchdogs::new(&ds, test_config()).verbose(false);
    let err = train_watched(&mut t, &mut w, 300, dir.path()).unwrap_err();
    let json = w.to_json();
    let detail = firing(&json, "colour_collapse");
    assert!(matches!(&err, Error::Training(m) if *m == detail), "{err}");
    common::assert_contains(
        &detail,
        &["colour collapse at step", "spread is 0.0", "--lr"],
    );
    let step = json["colour_collapse"]["step"].as_u64().unwrap();
    // Watched from step 40, fired on the 4th reading in a row.
    assert!((55..=100).contains(&step), "{json:#}");
    assert_eq!(json["density_collapse"], serde_json::Value::Null);
    drop(t);
    common::finish(ctx);
}

/// Cameras turned to look away from the scene (the failure of poses in the
/// wrong convention): no ray enters the scene box, every ray stays empty
/// while the images are a third opaque. The density watchdog fires; with
/// `stop_on_collapse` off it warns and training goes on to the end.
#[test]
fn cameras_that_look_away_fire_the_density_collapse_watchdog() {
    let dir = TempDir::new("empty");
    let mut ds = scene(&dir);
    let coverage = ImageCoverage::of(&ds);
    assert!(coverage.opaque > 0.1, "{coverage:?}");
    for f in &mut ds.frames {
        let c = &mut f.camera.c2w;
        c.z_axis = -c.z_axis;
        c.x_axis = -c.x_axis;
    }
    let ctx = common::context();
    let mut t = Trainer::new(&ctx, &ds, &common::tiny_config(), 1).unwrap();
    let cfg = WatchdogConfig {
        stop_on_collapse: false,
        ..test_config()
    };
    let mut w = Watchdogs::with_coverage(coverage, cfg).verbose(false);
    let report = train_watched(&mut t, &mut w, 80, dir.path()).unwrap();
    assert_eq!(report.run_steps, 80);
    let json = w.to_json();
    let detail = firing(&json, "density_collapse");
    common::assert_contains(
        &detail,
        &[
            "density collapse at step",
            "the field is empty: 0.00%",
            "scene box",
        ],
    );
    assert_eq!(json["policy"], "warn");
    drop(t);
    common::finish(ctx);
}

/// A learning rate raised far too high (1.0, after 60 good steps at the
/// preset's 0.01) on a forward-facing capture (opaque images: a field that
/// falls apart renders the random background, far from the targets): the
/// loss climbs above twice its minimum and stays there; the loss watchdog
/// warns (its policy) and names --lr.
#[test]
fn a_learning_rate_far_too_high_fires_the_rising_loss_watchdog() {
    use vknerf::scene::generator::{generate_layout, GenerateOptions};
    let dir = TempDir::new("rising");
    let opts = GenerateOptions {
        views: 12,
        size: 32,
        seed: 5,
        motion: None,
        specular: false,
    };
    generate_layout(dir.path(), &opts, vknerf::data::SceneKind::Forward).unwrap();
    let ds = vknerf::data::load_blender(dir.path(), vknerf::data::Split::Train, 1).unwrap();
    let mut cfg = vknerf::nerf::config::ModelConfig::preset_for("instant_ngp", &ds).unwrap();
    let tiny = common::tiny_config();
    cfg.encoding = tiny.encoding;
    cfg.network.n_input = tiny.network.n_input;
    cfg.batch_samples = tiny.batch_samples;
    cfg.sampling.grid_resolution = tiny.sampling.grid_resolution;
    cfg.sampling.warmup_steps = tiny.sampling.warmup_steps;
    let ctx = common::context();
    let mut t = Trainer::new(&ctx, &ds, &cfg, 1).unwrap();
    let wcfg = WatchdogConfig {
        stop_on_collapse: false,
        ..test_config()
    };
    let mut w = Watchdogs::new(&ds, wcfg).verbose(false);
    let names = t.parameter_group_names();
    let mut losses = Vec::new();
    for i in 0..130 {
        if i == 60 {
            t.field.config.optimizer.learning_rate = 1.0;
        }
        let st = t.step(w.wants_readback(t.step_count() + 1)).unwrap();
        losses.extend(st.loss);
        if let Err(e) = w.observe(&names, &event(&st)) {
            panic!("stopped at step {}: {e}", st.step);
        }
    }
    eprintln!("losses {losses:?}");
    let json = w.to_json();
    let detail = firing(&json, "loss_rising");
    common::assert_contains(&detail, &["the loss has risen for 8 readings", "--lr"]);
    assert!(json["loss_rising"]["step"].as_u64().unwrap() > 60);
    assert_eq!(json["loss_not_finite"], serde_json::Value::Null);
    drop(t);
    common::finish(ctx);
}

/// NaN written into the hash table's gradient after the backward pass
/// (`Trainer::inject_gradient_fault`): that step is skipped (the table is
/// unchanged by it, Adam not applied) and counted, and training goes on;
/// the same fault on `max_skipped_in_a_row` steps in a row stops it with
/// an error.
#[test]
fn nan_gradients_skip_the_step_and_a_streak_stops_training() {
    let dir = TempDir::new("nan-grad");
    let ds = scene(&dir);
    let ctx = common::context();
    let mut t = Trainer::new(&ctx, &ds, &common::tiny_config(), 1).unwrap();
    let mut w = Watchdogs::new(&ds, test_config()).verbose(false);
    let names = t.parameter_group_names();
    for _ in 0..5 {
        let st = t.step(false).unwrap();
        assert_eq!(st.nonfinite_gradients, 0);
        w.observe(&names, &event(&st)).unwrap();
    }
    let before: Vec<f32> = ctx.download(&t.field.table.values).unwrap();
    t.inject_gradient_fault("hash_table").unwrap();
    let st = t.step(true).unwrap();
    assert_eq!(st.nonfinite_gradients, 1, "the hash table is group 0");
    let after: Vec<f32> = ctx.download(&t.field.table.values).unwrap();
    assert!(
        before
            .iter()
            .zip(&after)
            .all(|(a, b)| a.to_bits() == b.to_bits()),
        "Adam moved the table on a skipped step"
    );
    assert_eq!(st.nonfinite_parameters, 0);
    w.observe(&names, &event(&st)).unwrap();
    // Training goes on, and the next step moves the table again.
    let st = t.step(false).unwrap();
    assert_eq!(st.nonfinite_gradients, 0);
    w.observe(&names, &event(&st)).unwrap();
    let moved: Vec<f32> = ctx.download(&t.field.table.values).unwrap();
    assert!(moved != after);
    assert_eq!(w.skipped_steps(), 1);
    let detail = firing(&w.to_json(), "nonfinite_gradients");
    common::assert_contains(
        &detail,
        &["non-finite gradients at step 6 in hash_table", "skipped"],
    );
    // A streak of them: the 10th in a row stops training.
    let limit = test_config().max_skipped_in_a_row;
    for k in 1..=limit {
        t.inject_gradient_fault("color_weights").unwrap();
        let st = t.step(false).unwrap();
        assert_eq!(st.nonfinite_gradients, 1 << 2);
        match (k < limit, w.observe(&names, &event(&st))) {
            (true, Ok(_)) => {}
            (false, Err(Error::Training(m))) => {
                common::assert_contains(&m, &["10 steps in a row", "color_weights", "--lr"])
            }
            (_, r) => panic!("skip {k} of {limit}: {:?}", r.map(|_| ())),
        }
    }
    let json = w.to_json();
    assert_eq!(json["skipped_steps"], 11);
    assert_eq!(json["max_skipped_in_a_row"], 10);
    assert!(json["skipped_streak"]["detail"].is_string());
    drop(t);
    common::finish(ctx);
}

/// A NaN in the parameters: the watchdog stops training at the next
/// reading naming the group, and without a watchdog the run's checkpoint
/// is refused (the file is never written with the NaN); an earlier, finite
/// checkpoint stays as it was.
#[test]
fn nan_parameters_stop_training_and_are_never_checkpointed() {
    let dir = TempDir::new("nan-param");
    let ds = scene(&dir);
    let ctx = common::context();
    let mut t = Trainer::new(&ctx, &ds, &common::tiny_config(), 1).unwrap();
    let ckpt = dir.path().join("checkpoint.safetensors");
    run::save_finite(&t.checkpoint().unwrap(), &ckpt).unwrap();
    let good = std::fs::read(&ckpt).unwrap();
    let mut ck = t.checkpoint().unwrap();
    ck.tensors.get_mut("density_weights").unwrap().data[7] = f32::NAN;
    t.restore(&ck).unwrap();
    let err = ck.check_finite().unwrap_err().to_string();
    common::assert_contains(&err, &["'density_weights'", "1 non-finite", "index 7"]);
    // Watched: stops at the first reading (step 5) with the group's name.
    let mut w = Watchdogs::new(&ds, test_config()).verbose(false);
    let err = train_watched(&mut t, &mut w, 50, dir.path()).unwrap_err();
    let json = w.to_json();
    let detail = firing(&json, "nonfinite_parameters");
    assert!(matches!(&err, Error::Training(m) if *m == detail), "{err}");
    common::assert_contains(
        &detail,
        &["at step 5 in density_weights", "last checkpoint"],
    );
    assert_eq!(std::fs::read(&ckpt).unwrap(), good);
    // Unwatched: the final save refuses, the good checkpoint stays.
    t.restore(&ck).unwrap();
    let err = run::train_observed(&mut t, Budget::Steps(3), dir.path(), 1e9, false, &mut [])
        .unwrap_err()
        .to_string();
    common::assert_contains(
        &err,
        &["not writing", "checkpoint.safetensors", "non-finite"],
    );
    assert_eq!(std::fs::read(&ckpt).unwrap(), good);
    drop(t);
    common::finish(ctx);
}

/// `finite_check` against its oracle: buffers of odd sizes, each finite or
/// with one NaN, +inf or -inf at a random place (the last element, the
/// first), into one flag word; one buffer spread over several dispatches'
/// worth of workgroups is not needed on lavapipe (65535 groups hold 67 M
/// values), so the dispatch loop is checked by its `first` offset instead.
#[test]
fn finite_check_matches_its_oracle() {
    use vknerf::kernels::finite_check::FiniteCheck;
    use vknerf::oracle::finite_check::finite_check;
    let ctx = common::context();
    let mut rng = vknerf::rng::Rng::new(11);
    let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -f32::NAN];
    let mut data: Vec<Vec<f32>> = Vec::new();
    // The odd sizes, and sizes past whole workgroups of quads (the lane
    // kernel's part) with the bad value in the lane part or the tail.
    let sizes: Vec<usize> = common::ODD_SIZES
        .iter()
        .copied()
        .chain([4 * 256 * 3, 4 * 256 * 3 + 5, 4 * 256 * 70 + 3])
        .collect();
    for (i, &n) in sizes.iter().enumerate() {
        for case in 0..3 {
            let mut v = rng.vec(n, -1e30, 1e30);
            match case {
                0 => {}
                1 => v[rng.below(n as u32) as usize] = bad[i % 4],
                _ => v[n - 1] = bad[(i + 1) % 4],
            }
            data.push(v);
        }
    }
    // f32::MAX and the smallest subnormal are finite.
    data.push(vec![f32::MAX, -f32::MAX, f32::from_bits(1), 0.0, -0.0]);
    let buffers: Vec<_> = data
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let b = ctx
                .create_buffer(&format!("values {i}"), 4 * v.len() as u64)
                .unwrap();
            ctx.upload(&b, v).unwrap();
            b
        })
        .collect();
    let flag = ctx.create_buffer("flag", 4).unwrap();
    let list: Vec<_> = buffers
        .iter()
        .zip(&data)
        .map(|(b, v)| (b, v.len() as u32))
        .collect();
    let slices: Vec<&[f32]> = data.iter().map(|v| v.as_slice()).collect();
    // Flag words of 32 buffers each.
    for lanes in [false, true] {
        let check = FiniteCheck::with_lanes(&ctx, lanes).unwrap();
        for (chunk, want_chunk) in list.chunks(32).zip(slices.chunks(32)) {
            let mut rec = ctx.recorder();
            check.record_all(&mut rec, chunk, &flag).unwrap();
            ctx.submit(rec).unwrap();
            let got = ctx.download::<u32>(&flag).unwrap()[0];
            let want = finite_check(want_chunk);
            assert_eq!(got, want, "lanes {lanes}: flag {got:#b}, oracle {want:#b}");
            assert_ne!(want, 0);
        }
    }
    drop((buffers, flag));
    common::finish(ctx);
}

/// The rules on hand-made readings (no device): a loss that falls with
/// noise never fires; one that doubles fires after exactly 8 readings; a
/// field opaque everywhere over images with a transparent background fires
/// the density watchdog, over opaque images it does not; readings in the
/// grace period never count.
#[test]
fn the_rules_fire_where_documented_on_hand_made_readings() {
    let cfg = WatchdogConfig::default();
    let reading = |step: u32, loss: f32, batch: Option<BatchStats>| StepEvent {
        step,
        run_steps: step,
        loss: Some(loss),
        last_loss: Some(loss),
        elapsed: 0.0,
        fraction: 0.0,
        samples_per_second: 0.0,
        rays_per_second: 0.0,
        samples_per_ray: 0.0,
        batch,
        nonfinite_gradients: 0,
        nonfinite_parameters: 0,
    };
    let half = ImageCoverage {
        opaque: 0.5,
        transparent: 0.5,
    };
    // Falling with +-30% noise: silent.
    let mut w = Watchdogs::with_coverage(half, cfg).verbose(false);
    let mut rng = vknerf::rng::Rng::new(3);
    for k in 1..400 {
        let loss = 0.1 / (1.0 + k as f32 / 20.0) * rng.range(0.7, 1.3);
        w.observe(&[], &reading(25 * k, loss, None)).unwrap();
    }
    assert!(w.silent(), "{:#}", w.to_json());
    // Flat at 0.01 past the grace period, then 0.1: the smoothed loss
    // (0.037 at the first high reading) passes 2x its minimum at once and
    // fires on the 8th high reading.
    let mut w = Watchdogs::with_coverage(half, cfg).verbose(false);
    let mut fired = None;
    for k in 1..60u32 {
        let loss = if k < 20 { 0.01 } else { 0.1 };
        w.observe(&[], &reading(25 * k, loss, None)).unwrap();
        if fired.is_none() && w.loss_rising.is_some() {
            fired = Some(k);
        }
    }
    assert_eq!(fired, Some(20 + 7), "{:#}", w.to_json());
    // Opaque everywhere.
    let solid = BatchStats {
        rays: 4096,
        opaque_rays: 4096,
        color_spread: 0.2,
        target_spread: 0.2,
        mean_opacity: 1.0,
        opaque_fraction: 1.0,
        solid_fraction: 1.0,
    };
    let mut w = Watchdogs::with_coverage(half, cfg).verbose(false);
    let mut result = Ok(());
    for k in 1..=12 {
        result = w
            .observe(&[], &reading(25 * k, 0.01, Some(solid)))
            .map(|_| ());
        if result.is_err() {
            assert_eq!(25 * k, cfg.grace_steps + 25 * (cfg.collapse_readings - 1));
            break;
        }
    }
    let msg = result.unwrap_err().to_string();
    common::assert_contains(&msg, &["opaque everywhere", "100.00%", "50% of the images"]);
    let opaque_images = ImageCoverage {
        opaque: 1.0,
        transparent: 0.0,
    };
    let mut w = Watchdogs::with_coverage(opaque_images, cfg).verbose(false);
    for k in 1..=12 {
        w.observe(&[], &reading(25 * k, 0.01, Some(solid))).unwrap();
    }
    assert!(w.silent());
}
