//! `cargo bench`: the per-kernel microbenchmarks of `vknerf-bench kernels`,
//! each checked against its oracle, on the device VKNERF_DEVICE selects.

use vknerf::bench::{self, BenchOptions};
use vknerf::vk::Context;

fn main() {
    // `cargo bench -- NAME` runs the stages whose name contains NAME.
    let filter = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let ctx = match Context::from_env() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("kernels bench: {e}");
            std::process::exit(2);
        }
    };
    println!("{}", ctx.info());
    let opts = BenchOptions::default();
    match bench::kernels::run_filtered(&ctx, &opts, filter.as_deref()) {
        Ok(rows) => {
            print!("{}", bench::format_table(&rows));
            if rows.iter().any(|r| !r.pass) {
                std::process::exit(1);
            }
        }
        Err(e) => {
            eprintln!("kernels bench: {e}");
            std::process::exit(2);
        }
    }
}
