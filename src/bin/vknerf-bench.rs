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
