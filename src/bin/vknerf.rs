//! vknerf: the command-line tool.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use vknerf::bench::{self, BenchOptions};
use vknerf::vk::{Context, ContextOptions};

#[derive(Parser)]
#[command(
    name = "vknerf",
    version,
    about = "Neural radiance fields on Vulkan compute"
)]
struct Cli {
    /// Device index or name substring (overrides VKNERF_DEVICE).
    #[arg(long, global = true)]
    device: Option<String>,
    /// Load the Khronos validation layer (also VKNERF_VALIDATION=1).
    #[arg(long, global = true)]
    validation: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job. For now: the kernel check (every kernel against its CPU
    /// oracle on the selected device); the training demo replaces it.
    Demo {
        /// Where to write the results.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
    },
    /// Render the built-in procedural scene into a posed dataset (Blender
    /// format: transforms_{train,val,test}.json, RGBA PNGs, exact depth as EXR).
    Generate {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Training views (validation and test get a quarter each).
        #[arg(long, default_value_t = vknerf::scene::generator::GenerateOptions::default().views)]
        views: usize,
        /// Image side in pixels.
        #[arg(long, default_value_t = vknerf::scene::generator::GenerateOptions::default().size)]
        size: u32,
        /// Random seed for the cameras.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Print the chosen device and its limits.
    Info,
    /// List the Vulkan devices vknerf can use, best first.
    Devices,
}

fn open(cli: &Cli) -> vknerf::Result<Context> {
    let mut options = ContextOptions::from_env();
    options.validation |= cli.validation;
    if cli.device.is_some() {
        options.device = cli.device.clone();
    }
    Context::new(&options)
}

fn run(cli: &Cli) -> vknerf::Result<bool> {
    match &cli.command {
        Command::Devices => {
            for info in Context::list_devices()? {
                println!("{info}");
            }
            Ok(true)
        }
        Command::Generate {
            out,
            views,
            size,
            seed,
        } => {
            let opts = vknerf::scene::generator::GenerateOptions {
                views: *views,
                size: *size,
                seed: *seed,
            };
            let start = std::time::Instant::now();
            let g = vknerf::scene::generator::generate(out, &opts)?;
            println!(
                "wrote {} ({} train, {} val, {} test views at {}x{} px, depth EXR under depth/) in {:.1} s",
                g.dir.display(),
                g.train,
                g.val,
                g.test,
                g.size,
                g.size,
                start.elapsed().as_secs_f64()
            );
            Ok(true)
        }
        Command::Info => {
            println!("{}", open(cli)?.info());
            Ok(true)
        }
        Command::Demo { out } => {
            let ctx = open(cli)?;
            println!("{}\n", ctx.info());
            println!("kernel check: every kernel against its CPU oracle (reduced sizes)");
            let opts = BenchOptions {
                warmup: 1,
                repeats: 3,
                size_divisor: 16,
            };
            let rows = bench::kernels::run_all(&ctx, &opts)?;
            print!("{}", bench::format_table(&rows));
            let path = out.join("kernels.json");
            let doc = serde_json::json!({
                "suite": "kernel-check",
                "device": ctx.info().name,
                "driver": ctx.info().driver,
                "stages": rows,
            });
            let text = serde_json::to_string_pretty(&doc).expect("JSON of plain data");
            vknerf::io::write_atomic(&path, text.as_bytes())?;
            let pass = rows.iter().all(|r| r.pass);
            println!(
                "\n{} of {} stages within tolerance; results in {}",
                rows.iter().filter(|r| r.pass).count(),
                rows.len(),
                path.display()
            );
            Ok(pass)
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(&cli) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("vknerf: {e}");
            ExitCode::from(2)
        }
    }
}
