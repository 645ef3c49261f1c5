//! vknerf-bench: the performance benchmarking binary.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use vknerf::bench::{self, BenchOptions};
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
    /// samples/s and rays/s, after warm-up steps.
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
        /// Write the results as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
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
            json,
        } => {
            let ctx = open(cli)?;
            println!("{}", ctx.info());
            let dataset = vknerf::data::load(data, vknerf::data::Split::Train, *downscale)?;
            let mut cfg = vknerf::nerf::config::ModelConfig::preset(preset)?;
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
            let report = train(
                &mut trainer,
                Budget::Steps(*steps),
                &scratch,
                f64::INFINITY,
                false,
            )?;
            let _ = std::fs::remove_dir_all(&scratch);
            println!("{} timed steps after {} warm-up: {:.0} samples/s, {:.0} rays/s, {:.1} ms per step (wall)",
                steps, warmup, report.samples_per_second, report.rays_per_second,
                report.train_seconds * 1e3 / *steps as f64);
            println!("{:<34} {:>10}", "stage", "ms/step");
            for (name, ms) in &report.stage_ms {
                println!("{name:<34} {ms:>10.2}");
            }
            if let Some(path) = json {
                let body = serde_json::json!({
                    "data": data, "preset": preset, "downscale": downscale, "batch_samples": cfg.batch_samples,
                    "warmup_steps": warmup, "steps": steps,
                    "samples_per_second": report.samples_per_second, "rays_per_second": report.rays_per_second,
                    "ms_per_step": report.train_seconds * 1e3 / *steps as f64,
                    "stages": report.stage_ms.iter().map(|(n, ms)| serde_json::json!({"name": n, "ms": ms})).collect::<Vec<_>>(),
                });
                write_json(path, &ctx, "train", body)?;
            }
            Ok(ctx.validation_messages().is_empty())
        }
        Command::Roofline { json, repeats } => {
            let ctx = open(cli)?;
            println!("{}", ctx.info());
            let opts = BenchOptions {
                warmup: 2,
                repeats: *repeats,
                size_divisor: 1,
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
            };
            let roof = if *no_roofline {
                None
            } else {
                let r = bench::roofline::measure(&ctx, &BenchOptions { repeats: 5, ..opts })?;
                print!("{}", bench::roofline::format_table(&r));
                Some(r)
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

/// Writes a suite's JSON with the fields every suite shares: device, driver,
/// version, git commit, date.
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
