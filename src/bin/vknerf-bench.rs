//! vknerf-bench: the performance benchmarking binary.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use vknerf::bench::step_check::{self, Perturb};
use vknerf::bench::{self, BenchOptions, Spread};
use vknerf::vk::{Context, DeviceArgs};

#[derive(Parser)]
#[command(
    name = "vknerf-bench",
    version,
    about = "Benchmarks vknerf's kernels and checks them against the CPU oracles"
)]
struct Cli {
    #[command(flatten)]
    device: DeviceArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Every kernel at a fixed size: timings, throughput, error against the oracle.
    Kernels {
        /// Write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Timed runs per stage (median, min and max are reported).
        #[arg(long, default_value_t = 10)]
        repeats: usize,
        /// Untimed runs after the first.
        #[arg(long, default_value_t = 2)]
        warmup: usize,
        /// Only stages whose name contains this.
        #[arg(long)]
        filter: Option<String>,
        /// Also print the table as Markdown.
        #[arg(long)]
        markdown: bool,
        /// Skip measuring the roofline first (no fractions of a ceiling).
        #[arg(long)]
        no_roofline: bool,
    },
    /// Measured ceilings: multiply-add rate, streaming bandwidth, random gathers.
    Roofline {
        /// Write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Timed runs per microkernel.
        #[arg(long, default_value_t = 10)]
        repeats: usize,
    },
    /// Steady-state training profile: device milliseconds per step by stage,
    /// samples/s and rays/s, after warm-up steps; each stage's and the whole
    /// step's useful GFLOP/s and GB/s against ceilings measured in the same
    /// run (fma, the streaming rate, and fma_bcast for the networks).
    Train {
        /// Dataset folder (or transforms.json).
        #[arg(long)]
        data: PathBuf,
        /// Timed steps.
        #[arg(long, default_value_t = 50)]
        steps: u32,
        /// Untimed steps first (compiles, occupancy warm-up).
        #[arg(long, default_value_t = 20)]
        warmup: u32,
        /// Model preset.
        #[arg(long, default_value = "instant_ngp")]
        preset: String,
        /// Average N x N pixel blocks when loading.
        #[arg(long, default_value_t = 1)]
        downscale: u32,
        /// Samples per batch.
        #[arg(long)]
        batch_samples: Option<u32>,
        /// Timed runs of `steps` steps each (median, min and max are reported).
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Rays of the batch checked stage by stage against the oracles.
        #[arg(long, default_value_t = 256)]
        check_rays: u32,
        /// Skip the oracle check.
        #[arg(long)]
        no_check: bool,
        /// Skip measuring the ceilings (no fractions of a ceiling).
        #[arg(long)]
        no_roofline: bool,
        /// Also print the stage table as Markdown.
        #[arg(long)]
        markdown: bool,
        /// Testing the check: add an offset to one stage's device output
        /// before it is compared (STAGE or STAGE=OFFSET).
        #[arg(long, hide = true)]
        perturb: Option<String>,
        /// Write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// The training step through the CPU oracles against the same step on the
    /// device, on the same batch: samples/s of each.
    Oracle {
        /// Dataset folder (or transforms.json).
        #[arg(long)]
        data: PathBuf,
        /// Model preset.
        #[arg(long, default_value = "instant_ngp")]
        preset: String,
        /// Average N x N pixel blocks when loading.
        #[arg(long, default_value_t = 1)]
        downscale: u32,
        /// Training steps first (so the occupancy grid is the trained one).
        #[arg(long, default_value_t = 20)]
        train_steps: u32,
        /// Rays in the compared batch.
        #[arg(long, default_value_t = 512)]
        rays: u32,
        /// Untimed device steps.
        #[arg(long, default_value_t = 2)]
        warmup: usize,
        /// Timed device steps.
        #[arg(long, default_value_t = 10)]
        repeats: usize,
        /// Timed oracle steps.
        #[arg(long, default_value_t = 3)]
        oracle_repeats: usize,
        /// Write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Milliseconds per frame of a trained model at 200x200 and 800x800.
    Render {
        /// Checkpoint (checkpoint.safetensors).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Dataset the checkpoint was trained on (cameras, box).
        #[arg(long)]
        data: PathBuf,
        /// Average N x N pixel blocks when loading.
        #[arg(long, default_value_t = 4)]
        downscale: u32,
        /// Frame widths (square for the synthetic scenes).
        #[arg(long, value_delimiter = ',', default_values_t = [200u32, 800])]
        sizes: Vec<u32>,
        /// Untimed frames per size.
        #[arg(long, default_value_t = 1)]
        warmup: usize,
        /// Timed frames per size.
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// auto (fused kernel on GPUs, staged kernels on CPU devices), fused or staged.
        #[arg(long, default_value = "auto")]
        render_path: String,
        /// Write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Speed against accuracy: held-out PSNR against training time per
    /// preset and hash table size, with charts.
    Quality {
        /// Dataset folder (train split trained, val split scored).
        #[arg(long)]
        data: PathBuf,
        /// Presets, comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = [String::from("instant_ngp")])]
        presets: Vec<String>,
        /// log2 hash table sizes, comma-separated (default: each preset's).
        #[arg(long, value_delimiter = ',')]
        sizes: Vec<u32>,
        /// Training seconds per run.
        #[arg(long, default_value_t = 120.0)]
        seconds: f64,
        /// Average N x N pixel blocks when loading.
        #[arg(long, default_value_t = 1)]
        downscale: u32,
        /// Held-out views scored at each point.
        #[arg(long, default_value_t = 5)]
        eval_views: usize,
        /// Runs per configuration (seeds 0, 1, ...).
        #[arg(long, default_value_t = 1)]
        repeats: usize,
        /// Samples per training batch (default: each preset's).
        #[arg(long)]
        batch_samples: Option<u32>,
        /// Charts go to PREFIX_psnr_time.{png,svg} and PREFIX_stages.{png,svg}.
        #[arg(long, default_value = "quality")]
        charts: PathBuf,
        /// Write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Fractions of --seconds at which the clock stops and the held-out
        /// views are scored, increasing, the last one 1.
        #[arg(long, value_delimiter = ',', default_values_t = [0.125, 0.25, 0.5, 1.0])]
        fractions: Vec<f64>,
        /// Mip-NeRF's multiscale protocol: train and score every image at
        /// full, 1/2, 1/4 and 1/8 resolution; PSNR and SSIM per scale.
        #[arg(long)]
        multiscale: bool,
    },
    /// Speed against accuracy against size: a sweep of hash-table sizes
    /// (and, at `--size auto`'s size, level counts and network widths) and
    /// presets, each trained for the same --seconds; held-out PSNR against
    /// training time, parameters and render ms per view, with the automatic
    /// size and the Pareto front marked and peer figures beside them.
    /// Writes OUT/NAME.{json,md} and OUT/NAME_psnr_{time,params,render}.{png,svg}.
    Frontier {
        /// Dataset folder (train split trained, val split scored).
        #[arg(long, required_unless_present = "from")]
        data: Option<PathBuf>,
        /// Average N x N pixel blocks when loading.
        #[arg(long, default_value_t = 1)]
        downscale: u32,
        /// Presets, comma-separated (hash-grid ones get the size sweep).
        #[arg(long, value_delimiter = ',', default_values_t = [String::from("instant_ngp")])]
        presets: Vec<String>,
        /// log2 hash table sizes of the sweep, comma-separated.
        #[arg(long, value_delimiter = ',', default_values_t = [13u32, 15, 17, 19])]
        sizes: Vec<u32>,
        /// Level counts tried at the automatic size, comma-separated (its own, 16:
        /// none).
        #[arg(long, value_delimiter = ',', default_values_t = [8u32])]
        levels: Vec<u32>,
        /// Network widths (16, 32, 64, 128) tried at the automatic size (its own,
        /// 64: none).
        #[arg(long, value_delimiter = ',', default_values_t = [32u32])]
        widths: Vec<u32>,
        /// Training seconds per configuration.
        #[arg(long, default_value_t = 300.0)]
        seconds: f64,
        /// Fractions of --seconds at which the clock stops and the held-out
        /// views are scored, increasing, the last one 1.
        #[arg(long, value_delimiter = ',', default_values_t = [0.125, 0.25, 0.5, 1.0])]
        fractions: Vec<f64>,
        /// Held-out views scored at each point.
        #[arg(long, default_value_t = 10)]
        eval_views: usize,
        /// Runs per configuration (seeds 0, 1, ...).
        #[arg(long, default_value_t = 1)]
        repeats: usize,
        /// Samples per training batch (default: what `vknerf train` picks).
        #[arg(long)]
        batch_samples: Option<u32>,
        /// Peer figures to draw beside the sweep: a JSON list of {"name",
        /// "seconds", "psnr", "parameters", "render_ms", "source"} (the last
        /// three optional).
        #[arg(long)]
        peers: Option<PathBuf>,
        /// Output folder.
        #[arg(long, default_value = "docs/frontier")]
        out: PathBuf,
        /// File stem (default: the dataset folder's name).
        #[arg(long)]
        name: Option<String>,
        /// Redraw the charts and the table of this frontier JSON (with
        /// --peers, the peers replaced) without training; its fronts and
        /// checks are recomputed and written back.
        #[arg(long)]
        from: Option<PathBuf>,
        /// With --from: add this frontier JSON's runs (repeatable); a run
        /// with a label already there replaces it. The merged sweep is
        /// written back to --from's JSON, with each file's command and commit.
        #[arg(long, requires = "from")]
        merge: Vec<PathBuf>,
    },
    /// Redraw the charts of a `quality --json` file without training again.
    Charts {
        /// The JSON `quality` wrote.
        #[arg(long)]
        from: PathBuf,
        /// Charts go to PREFIX_psnr_time.{png,svg} and PREFIX_stages.{png,svg}.
        #[arg(long, default_value = "quality")]
        charts: PathBuf,
    },
    /// The soak's report from a long run's `train_log.csv` (`vknerf train
    /// --seconds 3600` writes one): the resident set's and the device
    /// memory's slope after warm-up, whether the loss stayed finite, the
    /// validation messages over the run, and charts of memory and loss.
    /// Fails if a loss was not finite or the layer said anything.
    SoakReport {
        /// The `train_log.csv` of one run.
        #[arg(long)]
        log: PathBuf,
        /// Seconds of warm-up left out of the slopes.
        #[arg(long, default_value_t = 300.0)]
        warmup_seconds: f64,
        /// Charts go to PREFIX_memory.{png,svg} and PREFIX_loss.{png,svg}.
        #[arg(long, default_value = "soak")]
        charts: PathBuf,
        /// The charts' title.
        #[arg(long, default_value = "soak")]
        title: String,
    },
    /// Where each method breaks: a table of held-out PSNR and SSIM, every
    /// cell one `vknerf train` run (a child process of the recorded command)
    /// with the same budget, seed and held-out views, over training views,
    /// pose noise (with and without --refine-poses), a shiny scene, image
    /// noise and exposure, and the presets, on lego and the generated
    /// scene (docs/stability.md). Writes OUT/stability.{json,md,png,svg}.
    Stability {
        /// Lego's folder (NeRF synthetic).
        #[arg(long, default_value = "../shared/data/nerf_synthetic/lego")]
        lego: PathBuf,
        /// Training seconds of every cell.
        #[arg(long, default_value_t = 40.0)]
        seconds: f64,
        /// Lego's --downscale (8: 100 x 100 pixels).
        #[arg(long, default_value_t = 8)]
        downscale: u32,
        /// The generated scene's image side in pixels.
        #[arg(long, default_value_t = 64)]
        size: u32,
        /// --seed of every run and of the generated scene's cameras.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Axes, comma-separated: views, poses, specular, appearance, presets.
        #[arg(long, value_delimiter = ',', default_values_t = vknerf::bench::stability::Axis::ALL.map(|a| a.name().to_string()))]
        axes: Vec<String>,
        /// Scenes, comma-separated: lego, generated.
        #[arg(long, value_delimiter = ',', default_values_t = vknerf::bench::stability::Scene::ALL.map(|a| a.name().to_string()))]
        scenes: Vec<String>,
        /// Where stability.json, .md, .png and .svg go.
        #[arg(long, default_value = "docs/stability")]
        out: PathBuf,
        /// Where the generated scenes and the runs (checkpoints, logs,
        /// metrics.json) go [default: a folder in the temp dir].
        #[arg(long)]
        work: Option<PathBuf>,
        /// Only the cells whose setting contains this (e.g. "refined", or
        /// "4" with --axes views).
        #[arg(long)]
        filter: Option<String>,
        /// The presets axis' presets, comma-separated [default: every one
        /// that applies]; those left out are named in the notes.
        #[arg(long, value_delimiter = ',')]
        presets: Vec<String>,
        /// Reuse the runs of --work that already have a metrics.json (made
        /// with the same options: use a fresh --work after changing them),
        /// to finish a study that was stopped.
        #[arg(long)]
        resume: bool,
        /// Re-render stability.md and the chart from this stability.json
        /// (no training).
        #[arg(long)]
        markdown_only: Option<PathBuf>,
        /// With --markdown-only: first add this study's rows (another
        /// stability.json, e.g. of the presets left out), replacing rows of
        /// the same scene, axis and setting; repeat for several. The merged
        /// stability.json goes to --out with the table and chart.
        #[arg(long, requires = "markdown_only")]
        merge: Vec<PathBuf>,
    },
    /// List the Vulkan devices vknerf can use, best first.
    Devices,
}

fn open(cli: &Cli) -> vknerf::Result<Context> {
    cli.device.open()
}

fn run(cli: &Cli) -> vknerf::Result<bool> {
    match &cli.command {
        Command::Devices => {
            for info in Context::list_devices()? {
                println!("{info}");
            }
            Ok(true)
        }
        Command::Train {
            data,
            steps,
            warmup,
            preset,
            downscale,
            batch_samples,
            repeats,
            check_rays,
            no_check,
            no_roofline,
            markdown,
            perturb,
            json,
        } => {
            let perturb = perturb.as_deref().map(Perturb::parse).transpose()?;
            let ctx = open(cli)?;
            println!("{}", ctx.info());
            let dataset = vknerf::data::load(data, vknerf::data::Split::Train, *downscale)?;
            let mut cfg = vknerf::nerf::config::ModelConfig::preset_for(preset, &dataset)?;
            if let Some(b) = batch_samples {
                cfg.batch_samples = *b;
            }
            let mut trainer = vknerf::nerf::trainer::Trainer::new(&ctx, &dataset, &cfg, 0)?;
            let scratch =
                std::env::temp_dir().join(format!("vknerf-bench-train-{}", std::process::id()));
            use vknerf::nerf::run::{train, Budget};
            train(
                &mut trainer,
                Budget::Steps(*warmup),
                &scratch,
                f64::INFINITY,
                false,
            )?;
            // The ceilings the step is held against: a pass before the timed
            // runs and one after them (the rates drift on a shared machine).
            let roof_opts = BenchOptions {
                warmup: 1,
                repeats: 3,
                size_divisor: 1,
                probe: None,
            };
            let mut passes = Vec::new();
            if !*no_roofline {
                passes.push(bench::roofline::measure_step(&ctx, &roof_opts)?);
            }
            let mut reports = Vec::new();
            for _ in 0..(*repeats).max(1) {
                reports.push(train(
                    &mut trainer,
                    Budget::Steps(*steps),
                    &scratch,
                    f64::INFINITY,
                    false,
                )?);
            }
            let _ = std::fs::remove_dir_all(&scratch);
            if !*no_roofline {
                passes.push(bench::roofline::measure_step(&ctx, &roof_opts)?);
            }
            let spread = |f: &dyn Fn(&vknerf::nerf::run::TrainReport) -> f64| {
                Spread::of(&reports.iter().map(f).collect::<Vec<_>>())
            };
            let sps = spread(&|r| r.samples_per_second);
            let rps = spread(&|r| r.rays_per_second);
            let msps = spread(&|r| r.train_seconds * 1e3 / *steps as f64);
            println!(
                "{} runs of {} timed steps after {} warm-up: samples/s {:.0} (min {:.0}, max {:.0}), \
                 rays/s {:.0}, {:.1} ms per step (wall; min {:.1}, max {:.1})",
                reports.len(), steps, warmup, sps.median, sps.min, sps.max, rps.median,
                msps.median, msps.min, msps.max
            );
            use bench::train_step::{self, StepCeilings};
            let step = train_step::report(
                &reports,
                &cfg,
                trainer.field.parameter_count(),
                StepCeilings::from_passes(passes),
            );
            print!("{}", train_step::format_table(&step));
            if *markdown {
                print!("\n{}", train_step::format_markdown(&step));
            }
            let checks = if *no_check {
                Vec::new()
            } else {
                let c = step_check::check_trainer(
                    &ctx,
                    &dataset,
                    &trainer,
                    *check_rays,
                    perturb.as_ref(),
                )?;
                println!(
                    "\noracle check of step {} on {} rays (each stage's oracle on the device's inputs):",
                    trainer.step_count(),
                    check_rays
                );
                print!("{}", step_check::format_checks(&c));
                c
            };
            let pass = checks.iter().all(|c| c.pass);
            if let Some(path) = json {
                let body = serde_json::json!({
                    "data": data, "preset": preset, "downscale": downscale, "batch_samples": cfg.batch_samples,
                    "warmup_steps": warmup, "steps": steps, "repeats": repeats,
                    "samples_per_second": sps, "rays_per_second": rps, "ms_per_step": msps,
                    "stages": step.stages, "step": step.step, "ceilings": step.ceilings,
                    "rays": step.rays, "marched": step.marched, "samples": step.samples,
                    "parameters": step.parameters,
                    "check_rays": check_rays, "check": checks, "check_pass": pass,
                });
                write_json(path, &ctx, "train", body)?;
            }
            if !pass {
                eprintln!("vknerf-bench: stages disagree with their oracles beyond tolerance");
            }
            Ok(no_messages(&ctx) && pass)
        }
        Command::Oracle {
            data,
            preset,
            downscale,
            train_steps,
            rays,
            warmup,
            repeats,
            oracle_repeats,
            json,
        } => {
            let ctx = open(cli)?;
            println!("{}", ctx.info());
            let dataset = vknerf::data::load(data, vknerf::data::Split::Train, *downscale)?;
            let cfg = vknerf::nerf::config::ModelConfig::preset_for(preset, &dataset)?;
            let mut trainer = vknerf::nerf::trainer::Trainer::new(&ctx, &dataset, &cfg, 0)?;
            for _ in 0..*train_steps {
                trainer.step(false)?;
            }
            let r = step_check::compare_speed(
                &ctx,
                &dataset,
                &trainer,
                *rays,
                *warmup,
                *repeats,
                *oracle_repeats,
            )?;
            println!(
                "step {} on {} rays, {} samples ({:.1} per ray)",
                trainer.step_count() + 1,
                r.rays,
                r.samples,
                r.samples as f64 / r.rays as f64
            );
            println!(
                "{:<26} {:>10} {:>10} {:>10} {:>12}",
                "path", "ms median", "min", "max", "samples/s"
            );
            for (name, ms, rate) in [
                (
                    "vulkan (device step)",
                    r.device_ms,
                    r.device_samples_per_second,
                ),
                (
                    "cpu oracles (1 core)",
                    r.oracle_ms,
                    r.oracle_samples_per_second,
                ),
            ] {
                println!(
                    "{name:<26} {:>10.1} {:>10.1} {:>10.1} {:>12.0}",
                    ms.median, ms.min, ms.max, rate
                );
            }
            println!("vulkan / oracle speed: {:.1}x", r.speedup);
            for (name, ms) in &r.oracle_stage_ms {
                println!("  oracle {name:<34} {ms:>10.1} ms");
            }
            if let Some(path) = json {
                let body = serde_json::json!({
                    "data": data, "preset": preset, "downscale": downscale,
                    "train_steps": train_steps, "warmup": warmup, "repeats": repeats,
                    "oracle_repeats": oracle_repeats, "result": r,
                });
                write_json(path, &ctx, "oracle", body)?;
            }
            Ok(no_messages(&ctx))
        }
        Command::Render {
            checkpoint,
            data,
            downscale,
            sizes,
            warmup,
            repeats,
            render_path,
            json,
        } => {
            let ctx = open(cli)?;
            println!("{}", ctx.info());
            let dataset = vknerf::data::load(data, vknerf::data::Split::Train, *downscale)?;
            let trainer = vknerf::nerf::run::trainer_from_checkpoint(&ctx, &dataset, checkpoint)?;
            use vknerf::kernels::render_fused::RenderPath;
            trainer.set_render_path(RenderPath::parse(
                &ctx,
                &trainer.field.config,
                render_path,
            )?)?;
            println!("render path: {:?}", trainer.render_path());
            let rows = bench::render::run(&trainer, &dataset, sizes, *warmup, *repeats)?;
            println!(
                "{} (step {}), {} timed frames per size after {} warm-up:",
                checkpoint.display(),
                trainer.step_count(),
                repeats,
                warmup
            );
            print!("{}", bench::render::format_table(&rows));
            if let Some(path) = json {
                let body = serde_json::json!({
                    "checkpoint": checkpoint, "data": data, "downscale": downscale,
                    "step": trainer.step_count(), "warmup": warmup, "repeats": repeats,
                    "render_path": trainer.render_path(), "sizes": rows,
                });
                write_json(path, &ctx, "render", body)?;
            }
            Ok(no_messages(&ctx))
        }
        Command::SoakReport {
            log,
            warmup_seconds,
            charts,
            title,
        } => {
            let rows = vknerf::nerf::train_log::read_train_log(log)?;
            let s = bench::soak::summarize(log, &rows, *warmup_seconds)?;
            println!(
                "{:.2} h, {} steps, {} rows; after {:.0} s of warm-up:",
                s.hours, s.steps, s.rows, s.warmup_seconds
            );
            match (s.rss_mib, s.rss_slope_mib_per_hour) {
                (Some((a, b)), Some(k)) => {
                    println!("  resident set {a:.1} -> {b:.1} MiB, slope {k:+.2} MiB/h")
                }
                _ => println!("  resident set: not in the log"),
            }
            println!(
                "  device memory allocated {:.1} -> {:.1} MiB, slope {:+.2} MiB/h",
                s.device_allocated_mib.0,
                s.device_allocated_mib.1,
                s.device_slope_mib_per_hour.unwrap_or(0.0)
            );
            println!(
                "  loss: {} readings, {}{}",
                s.losses,
                if s.loss_finite {
                    "all finite"
                } else {
                    "NOT all finite"
                },
                s.loss_first_last
                    .map(|(a, b)| format!(", {a:.5} -> {b:.5}"))
                    .unwrap_or_default()
            );
            match s.validation_messages {
                Some(n) => println!("  validation messages over the run: {n}"),
                None => println!("  validation: off in this run (VKNERF_VALIDATION=1 turns it on)"),
            }
            println!(
                "{}",
                serde_json::to_string(&s).map_err(|e| vknerf::Error::Invalid(e.to_string()))?
            );
            for f in bench::soak::write_charts(charts, title, &rows)? {
                println!("wrote {}", f.display());
            }
            Ok(s.loss_finite && s.validation_messages.unwrap_or(0) == 0)
        }
        Command::Stability {
            lego,
            seconds,
            downscale,
            size,
            seed,
            axes,
            scenes,
            out,
            work,
            filter,
            presets,
            resume,
            markdown_only,
            merge,
        } => {
            use vknerf::bench::stability as st;
            if let Some(from) = markdown_only {
                let read = |path: &PathBuf| -> vknerf::Result<st::StabilityReport> {
                    let text =
                        std::fs::read_to_string(path).map_err(|source| vknerf::Error::Io {
                            path: path.clone(),
                            source,
                        })?;
                    st::StabilityReport::from_json(path, &text)
                };
                let mut report = read(from)?;
                for m in merge {
                    report.merge(read(m)?);
                    println!("merged {}", m.display());
                }
                for f in st::write_outputs(out, &report)? {
                    println!("wrote {}", f.display());
                }
                return Ok(true);
            }
            if !(seconds.is_finite() && *seconds > 0.0) {
                return Err(vknerf::Error::Invalid(format!(
                    "--seconds must be a positive number, not {seconds}"
                )));
            }
            let work = work.clone().unwrap_or_else(|| {
                std::env::temp_dir().join(format!("vknerf-stability-{}", std::process::id()))
            });
            let mut opts = st::StabilityOptions::new(lego.clone(), work, *seconds);
            opts.lego_downscale = *downscale;
            opts.generated_size = *size;
            opts.seed = *seed;
            opts.filter = filter.clone();
            opts.resume = *resume;
            if let Some(p) = presets.iter().find(|p| !st::PRESETS.contains(&p.as_str())) {
                return Err(vknerf::Error::Invalid(format!(
                    "--presets: '{p}' is not one of the study's presets ({})",
                    st::PRESETS.join(", ")
                )));
            }
            opts.presets = presets.clone();
            opts.axes = axes
                .iter()
                .map(|a| st::Axis::parse(a.trim()))
                .collect::<vknerf::Result<_>>()?;
            opts.scenes = scenes
                .iter()
                .map(|a| st::Scene::parse(a.trim()))
                .collect::<vknerf::Result<_>>()?;
            let exe = std::env::current_exe().map_err(|e| {
                vknerf::Error::Invalid(format!("cannot find vknerf-bench's own path: {e}"))
            })?;
            let vknerf_bin = exe.with_file_name(format!("vknerf{}", std::env::consts::EXE_SUFFIX));
            if !vknerf_bin.is_file() {
                return Err(vknerf::Error::Invalid(format!(
                    "{}: no vknerf binary beside vknerf-bench (cargo build --release --bin vknerf)",
                    vknerf_bin.display()
                )));
            }
            let plan = st::plan(&opts);
            println!(
                "{} cells, {} runs of {seconds} s each; work folder {}",
                plan.len(),
                st::distinct_runs(&opts, &plan),
                opts.work.display()
            );
            let report = st::run(&vknerf_bin, &opts, |i, n, r| {
                let what = match (&r.error, r.psnr) {
                    (Some(e), _) => format!("FAILED: {e}"),
                    (None, Some(p)) => format!(
                        "{p:.2} dB, SSIM {:.4}, {} steps",
                        r.ssim.unwrap_or(f64::NAN),
                        r.steps.unwrap_or(0)
                    ),
                    (None, None) => "-".into(),
                };
                println!(
                    "[{i}/{n}] {} {} {}: {what} ({:.0} s)",
                    r.cell.scene.name(),
                    r.cell.axis.name(),
                    r.cell.setting,
                    r.wall_seconds
                );
            })?;
            for f in st::write_outputs(out, &report)? {
                println!("wrote {}", f.display());
            }
            let failed = report.cells.iter().filter(|c| c.error.is_some()).count();
            println!(
                "{} cells ({failed} failed) in {:.1} min",
                report.cells.len(),
                report.wall_seconds / 60.0
            );
            Ok(true)
        }
        Command::Charts { from, charts } => {
            let text = std::fs::read_to_string(from).map_err(|e| {
                vknerf::Error::Invalid(format!("{}: cannot read: {e}", from.display()))
            })?;
            let doc: serde_json::Value = serde_json::from_str(&text).map_err(|e| {
                vknerf::Error::Invalid(format!("{}: not JSON: {e}", from.display()))
            })?;
            let runs: Vec<bench::quality::QualityRun> = serde_json::from_value(doc["runs"].clone())
                .map_err(|e| {
                    vknerf::Error::Invalid(format!(
                        "{}: field 'runs' is not a quality run list: {e}",
                        from.display()
                    ))
                })?;
            let scene = doc["data"]
                .as_str()
                .and_then(|d| std::path::Path::new(d).file_name())
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default();
            let title = format!(
                "{scene} at 1/{} ({})",
                doc["downscale"].as_u64().unwrap_or(1),
                doc["device"].as_str().unwrap_or("?")
            );
            for f in bench::quality::write_charts(charts, &title, &runs)? {
                println!("wrote {}", f.display());
            }
            Ok(true)
        }
        Command::Quality {
            data,
            presets,
            sizes,
            seconds,
            downscale,
            eval_views,
            repeats,
            batch_samples,
            charts,
            json,
            fractions,
            multiscale,
        } => {
            let ctx = open(cli)?;
            println!("{}", ctx.info());
            use vknerf::data::{load, Split};
            let train = load(data, Split::Train, *downscale)?;
            let val = load(data, Split::Val, *downscale)?;
            let opts = bench::quality::QualityOptions {
                presets: presets.clone(),
                sizes: sizes.clone(),
                seconds: *seconds,
                fractions: fractions.clone(),
                eval_views: *eval_views,
                repeats: *repeats,
                batch_samples: *batch_samples,
                multiscale: *multiscale,
            };
            let runs = bench::quality::run(&ctx, &train, &val, &opts)?;
            print!("{}", bench::quality::format_table(&runs));
            let scene = data
                .file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default();
            let title = format!("{scene} at 1/{downscale} ({})", ctx.info().name);
            for f in bench::quality::write_charts(charts, &title, &runs)? {
                println!("wrote {}", f.display());
            }
            if let Some(path) = json {
                let body = serde_json::json!({
                    "data": data, "downscale": downscale, "seconds": seconds,
                    "eval_views": eval_views, "repeats": repeats, "fractions": opts.fractions,
                    "batch_samples": batch_samples, "multiscale": multiscale,
                    "runs": runs,
                });
                write_json(path, &ctx, "quality", body)?;
            }
            Ok(no_messages(&ctx))
        }
        Command::Frontier {
            data,
            downscale,
            presets,
            sizes,
            levels,
            widths,
            seconds,
            fractions,
            eval_views,
            repeats,
            batch_samples,
            peers,
            out,
            name,
            from,
            merge,
        } => {
            let peer_list = match peers {
                Some(p) => Some(bench::frontier::read_peers(p)?),
                None => None,
            };
            if let Some(from) = from {
                let read = |path: &PathBuf| -> vknerf::Result<_> {
                    let bytes = std::fs::read(path).map_err(|source| vknerf::Error::Io {
                        path: path.clone(),
                        source,
                    })?;
                    let doc: serde_json::Value = serde_json::from_slice(&bytes).map_err(|e| {
                        vknerf::Error::Invalid(format!("{}: not JSON: {e}", path.display()))
                    })?;
                    let frontier: bench::frontier::Frontier =
                        serde_json::from_value(doc["frontier"].clone()).map_err(|e| {
                            vknerf::Error::Invalid(format!(
                                "{}: field 'frontier': {e} (is it a `vknerf-bench frontier` JSON?)",
                                path.display()
                            ))
                        })?;
                    Ok((doc, frontier))
                };
                let (mut doc, mut frontier) = read(from)?;
                let mut command = doc["command"].as_str().unwrap_or("").to_string();
                if !merge.is_empty() {
                    let mut sources = doc["merged"].as_array().cloned().unwrap_or_else(|| {
                        vec![serde_json::json!({
                            "command": doc["command"], "git_commit": doc["git_commit"],
                            "date": doc["date"],
                            "labels": frontier.points.iter().map(|p| &p.label).collect::<Vec<_>>(),
                        })]
                    });
                    for m in merge {
                        let (other_doc, other) = read(m)?;
                        sources.push(serde_json::json!({
                            "command": other_doc["command"], "git_commit": other_doc["git_commit"],
                            "date": other_doc["date"],
                            "labels": other.points.iter().map(|p| &p.label).collect::<Vec<_>>(),
                        }));
                        frontier = frontier.merge(other);
                        println!("merged {}", m.display());
                    }
                    command = sources
                        .iter()
                        .map(|s| {
                            format!(
                                "{}   # commit {}: {}",
                                s["command"].as_str().unwrap_or("?"),
                                s["git_commit"].as_str().unwrap_or("?"),
                                s["labels"]
                                    .as_array()
                                    .map(|l| {
                                        l.iter()
                                            .filter_map(|v| v.as_str())
                                            .collect::<Vec<_>>()
                                            .join(", ")
                                    })
                                    .unwrap_or_default()
                            )
                        })
                        .collect::<Vec<_>>()
                        .join("\n");
                    doc["merged"] = serde_json::json!(sources);
                }
                // The fronts and checks are derived: recomputed on every
                // redraw, so a file written before a change to them reads anew.
                let peers = peer_list.unwrap_or_else(|| frontier.peers.clone());
                frontier =
                    bench::frontier::Frontier::from_points(frontier.runs, frontier.points, peers);
                doc["frontier"] = serde_json::json!(frontier);
                let text = serde_json::to_string_pretty(&doc).expect("JSON of plain data");
                vknerf::io::write_atomic(from, text.as_bytes())?;
                println!("wrote {}", from.display());
                let stem = from.with_extension("");
                let title = doc["title"].as_str().unwrap_or("frontier").to_string();
                write_frontier(&stem, &title, &command, &frontier)?;
                return Ok(true);
            }
            let data = data.as_ref().expect("clap requires --data without --from");
            let ctx = open(cli)?;
            println!("{}", ctx.info());
            use vknerf::data::{load, Split};
            let train = load(data, Split::Train, *downscale)?;
            let val = load(data, Split::Val, *downscale)?;
            let opts = bench::frontier::FrontierOptions {
                presets: presets.clone(),
                sizes: sizes.clone(),
                levels: levels.clone(),
                widths: widths.clone(),
                quality: bench::quality::QualityOptions {
                    presets: Vec::new(),
                    sizes: Vec::new(),
                    seconds: *seconds,
                    fractions: fractions.clone(),
                    eval_views: *eval_views,
                    repeats: *repeats,
                    batch_samples: *batch_samples,
                    multiscale: false,
                },
            };
            let frontier =
                bench::frontier::run(&ctx, &train, &val, &opts, peer_list.unwrap_or_default())?;
            let scene = data
                .file_name()
                .map(|f| f.to_string_lossy().into_owned())
                .unwrap_or_default();
            let stem = out.join(name.clone().unwrap_or_else(|| scene.clone()));
            let title = format!(
                "{scene} at 1/{downscale}, {seconds} s ({})",
                ctx.info().name
            );
            let command = std::env::args()
                .map(|a| if a.contains(' ') { format!("'{a}'") } else { a })
                .collect::<Vec<_>>()
                .join(" ");
            std::fs::create_dir_all(out).map_err(|source| vknerf::Error::Io {
                path: out.clone(),
                source,
            })?;
            let body = serde_json::json!({
                "data": data, "downscale": downscale, "seconds": seconds,
                "eval_views": eval_views, "repeats": repeats, "fractions": fractions,
                "batch_samples": batch_samples, "title": title, "command": command,
                "frontier": frontier,
            });
            write_json(&stem.with_extension("json"), &ctx, "frontier", body)?;
            write_frontier(&stem, &title, &command, &frontier)?;
            Ok(no_messages(&ctx))
        }
        Command::Roofline { json, repeats } => {
            let ctx = open(cli)?;
            println!("{}", ctx.info());
            let opts = BenchOptions {
                warmup: 2,
                repeats: *repeats,
                size_divisor: 1,
                probe: None,
            };
            let roof = bench::roofline::measure(&ctx, &opts)?;
            print!("{}", bench::roofline::format_table(&roof));
            if let Some(path) = json {
                write_json(
                    path,
                    &ctx,
                    "roofline",
                    serde_json::json!({ "ceilings": roof.ceilings }),
                )?;
            }
            Ok(ctx.validation_messages().is_empty())
        }
        Command::Kernels {
            json,
            repeats,
            warmup,
            filter,
            markdown,
            no_roofline,
        } => {
            let ctx = open(cli)?;
            println!("{}", ctx.info());
            let opts = BenchOptions {
                warmup: *warmup,
                repeats: *repeats,
                size_divisor: 1,
                probe: None,
            };
            let roof = if *no_roofline {
                None
            } else {
                let r = bench::roofline::measure(&ctx, &BenchOptions { repeats: 5, ..opts })?;
                print!("{}", bench::roofline::format_table(&r));
                Some(r)
            };
            // With the roofline, its fma, gather_texel and stream_texel
            // ceilings again after every timed run of every stage.
            let probe = match &roof {
                Some(_) => Some(bench::roofline::Probe::new(&ctx, &opts)?),
                None => None,
            };
            let opts = BenchOptions {
                probe: probe.as_ref(),
                ..opts
            };
            let mut rows = bench::kernels::run_filtered(&ctx, &opts, filter.as_deref())?;
            if let Some(r) = &roof {
                bench::annotate_roofline(&mut rows, r);
            }
            print!("{}", bench::format_table(&rows));
            if *markdown {
                print!("\n{}", bench::format_markdown(&rows));
            }
            let pass = rows.iter().all(|r| r.pass);
            if let Some(path) = json {
                let body =
                    serde_json::json!({ "warmup": warmup, "repeats": repeats, "stages": rows });
                write_json(path, &ctx, "kernels", body)?;
            }
            let messages = ctx.validation_messages();
            if !messages.is_empty() {
                eprintln!(
                    "{} validation message(s):\n{}",
                    messages.len(),
                    messages.join("\n")
                );
                return Ok(false);
            }
            if !pass {
                eprintln!("vknerf-bench: some kernels are out of tolerance against their oracles");
            }
            Ok(pass)
        }
    }
}

/// Whether the run raised no validation message (printing any).
fn no_messages(ctx: &Context) -> bool {
    let messages = ctx.validation_messages();
    if !messages.is_empty() {
        eprintln!(
            "{} validation message(s):\n{}",
            messages.len(),
            messages.join("\n")
        );
    }
    messages.is_empty()
}

/// Writes a suite's JSON with the fields every suite shares: device, driver,
/// version, git commit, date.
/// Writes `stem.md` and the frontier's charts beside it.
fn write_frontier(
    stem: &std::path::Path,
    title: &str,
    command: &str,
    f: &bench::frontier::Frontier,
) -> vknerf::Result<()> {
    let md = f.markdown(command);
    print!("{md}");
    vknerf::io::write_atomic(&stem.with_extension("md"), md.as_bytes())?;
    println!("wrote {}", stem.with_extension("md").display());
    for file in f.write_charts(stem, title)? {
        println!("wrote {}", file.display());
    }
    Ok(())
}

fn write_json(
    path: &std::path::Path,
    ctx: &Context,
    suite: &str,
    body: serde_json::Value,
) -> vknerf::Result<()> {
    let mut doc = serde_json::json!({
        "suite": suite,
        "device": ctx.info().name,
        "driver": ctx.info().driver,
        "device_info": ctx.info(),
        "vknerf_version": env!("CARGO_PKG_VERSION"),
        "git_commit": vknerf::io::GIT_COMMIT,
        "date": vknerf::io::utc_now(),
        "validation": ctx.validation_enabled(),
    });
    if let (Some(d), serde_json::Value::Object(b)) = (doc.as_object_mut(), body) {
        d.extend(b);
    }
    let text = serde_json::to_string_pretty(&doc).expect("JSON of plain data");
    vknerf::io::write_atomic(path, text.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("vknerf-bench: {e}");
            ExitCode::from(2)
        }
    }
}
