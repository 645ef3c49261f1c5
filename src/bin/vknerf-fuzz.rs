//! `vknerf-fuzz`: runs the fuzz targets of [`vknerf::fuzz`] (a seeded
//! mutation loop over every file parser, on stable Rust).
//!
//! ```text
//! vknerf-fuzz list
//! vknerf-fuzz run TARGET|all [--execs N] [--seed S] [--hang-seconds T] [--out DIR]
//! vknerf-fuzz replay TARGET FILE
//! ```
//!
//! On top of the library's crashes (panics, errors not naming their file)
//! it catches two more: an execution taking more than `--hang-seconds` of
//! CPU time (a watchdog thread; CPU time, not wall time, so a starved run on
//! a loaded machine is no hang) and a single allocation over [`ALLOC_CAP`] (a global
//! allocator that parks the thread asking for it). Both abort the process after writing the
//! input to `DIR/TARGET-hang.bin` or `DIR/TARGET-alloc.bin`; panics are
//! written to `DIR/TARGET-crash-N.bin`. It prints one line per target:
//! executions, seconds, executions per second, crashes.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The largest single allocation allowed: 256 MiB.
const ALLOC_CAP: usize = 256 << 20;

/// Set when an allocation over the cap was refused.
static OVER_CAP: AtomicBool = AtomicBool::new(false);

/// The system allocator, refusing any single allocation over
/// [`ALLOC_CAP`]: the thread asking for it is parked for good, so the
/// watchdog can write the input out before it exits the process.
struct Capped;

fn refuse() -> ! {
    OVER_CAP.store(true, Ordering::SeqCst);
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}

unsafe impl GlobalAlloc for Capped {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > ALLOC_CAP {
            refuse();
        }
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > ALLOC_CAP {
            refuse();
        }
        System.alloc_zeroed(layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > ALLOC_CAP {
            refuse();
        }
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static ALLOCATOR: Capped = Capped;

fn usage() -> ! {
    eprintln!(
        "usage: vknerf-fuzz list\n       vknerf-fuzz run TARGET|all [--execs N] [--seed S] \
         [--hang-seconds T] [--out DIR]\n       vknerf-fuzz replay TARGET FILE"
    );
    std::process::exit(2)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let targets = vknerf::fuzz::targets();
    match args.first().map(String::as_str) {
        Some("list") => {
            for t in &targets {
                println!("{:<14} {}", t.name, t.about);
            }
        }
        Some("replay") => {
            let (Some(which), Some(file)) = (args.get(1), args.get(2)) else {
                usage()
            };
            match targets.iter().find(|t| t.name == which) {
                Some(t) => replay(t, file),
                None => usage(),
            }
        }
        Some("run") => {
            let Some(which) = args.get(1) else { usage() };
            let mut opts = vknerf::fuzz::Options::default();
            let mut hang = 10.0f64;
            let mut out = PathBuf::from("fuzz-out");
            let mut rest = args[2..].iter();
            while let Some(flag) = rest.next() {
                let value = rest.next().unwrap_or_else(|| usage());
                let bad = || -> ! {
                    eprintln!("{flag}: cannot read {value:?}");
                    std::process::exit(2)
                };
                match flag.as_str() {
                    "--execs" => opts.execs = value.parse().unwrap_or_else(|_| bad()),
                    "--seed" => opts.seed = value.parse().unwrap_or_else(|_| bad()),
                    "--hang-seconds" => hang = value.parse().unwrap_or_else(|_| bad()),
                    "--out" => out = PathBuf::from(value),
                    _ => usage(),
                }
            }
            let chosen: Vec<&vknerf::fuzz::Target> = targets
                .iter()
                .filter(|t| which == "all" || t.name == which)
                .collect();
            if chosen.is_empty() {
                eprintln!("no target {which:?}; `vknerf-fuzz list` names them");
                std::process::exit(2);
            }
            let mut total = 0;
            for t in chosen {
                total += run_one(t, &opts, hang, &out);
            }
            if total > 0 {
                std::process::exit(1);
            }
        }
        _ => usage(),
    }
}

/// The CPU time this process has used, seconds (user + system, from
/// `/proc/self/stat`; 0 where it cannot be read).
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // The fields after the command name's closing parenthesis: utime and
    // stime are the 12th and 13th of them, in clock ticks (100 a second).
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .skip(11)
        .take(2)
        .map(|x| x.parse().unwrap_or(0.0))
        .collect();
    f.iter().sum::<f64>() / 100.0
}

/// Parses the file `path` with `t` once, printing the outcome and the time
/// it took (to look at a crash's input).
fn replay(t: &vknerf::fuzz::Target, path: &str) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| {
        eprintln!("{path}: {e}");
        std::process::exit(2)
    });
    let start = Instant::now();
    let r = (t.parse)(&bytes);
    println!(
        "{}: {:?} in {:.3} s",
        t.name,
        r,
        start.elapsed().as_secs_f64()
    );
}

/// Runs one target with the watchdog and the allocation cap; returns its
/// crash count.
fn run_one(t: &vknerf::fuzz::Target, opts: &vknerf::fuzz::Options, hang: f64, out: &Path) -> u64 {
    // The input now running and its index.
    let current: Arc<Mutex<Vec<u8>>> = Arc::new(Mutex::new(Vec::new()));
    let started = Arc::new(AtomicU64::new(u64::MAX));
    let done = Arc::new(AtomicBool::new(false));
    let watchdog = {
        let (current, started, done, out) = (
            current.clone(),
            started.clone(),
            done.clone(),
            out.to_path_buf(),
        );
        let name = t.name;
        std::thread::spawn(move || {
            // The CPU time the process spent on the execution now running
            // (the loop is its only busy thread), so that a run starved by
            // a loaded machine is not taken for a hang.
            let (mut seen, mut cpu_at_start) = (u64::MAX, cpu_seconds());
            while !done.load(Ordering::SeqCst) {
                std::thread::sleep(Duration::from_millis(200));
                let s = started.load(Ordering::SeqCst);
                let cpu = cpu_seconds();
                if s != seen {
                    (seen, cpu_at_start) = (s, cpu);
                }
                let over = OVER_CAP.load(Ordering::SeqCst);
                if over || (s != u64::MAX && cpu - cpu_at_start > hang) {
                    let what = if over { "alloc" } else { "hang" };
                    let input = current.lock().map(|c| c.clone()).unwrap_or_default();
                    let _ = std::fs::create_dir_all(&out);
                    let file = out.join(format!("{name}-{what}.bin"));
                    let _ = std::fs::write(&file, &input);
                    eprintln!(
                        "{name}: {} (input written to {})",
                        if over {
                            format!("an allocation over {ALLOC_CAP} bytes")
                        } else {
                            format!("an execution took over {hang} s of CPU time")
                        },
                        file.display()
                    );
                    std::process::exit(3);
                }
            }
        })
    };
    let start = Instant::now();
    let report = vknerf::fuzz::run(t, opts, |exec, input| {
        if let Ok(mut c) = current.lock() {
            c.clear();
            c.extend_from_slice(input);
        }
        started.store(exec, Ordering::SeqCst);
    });
    let secs = start.elapsed().as_secs_f64();
    done.store(true, Ordering::SeqCst);
    let _ = watchdog.join();
    for (k, c) in report.crashes.iter().enumerate() {
        let _ = std::fs::create_dir_all(out);
        let file = out.join(format!("{}-crash-{k}.bin", t.name));
        let _ = std::fs::write(&file, &c.input);
        eprintln!(
            "{}: exec {}: {} ({})",
            t.name,
            c.exec,
            c.reason,
            file.display()
        );
    }
    println!(
        "{:<14} execs {:>10}  seconds {:>8.1}  exec/s {:>8.0}  crashes {}  accepted {}  distinct errors {}  pool {}  seed {}",
        t.name,
        report.execs,
        secs,
        report.execs as f64 / secs.max(1e-9),
        report.crash_count,
        report.accepted,
        report.distinct_errors,
        report.pool,
        opts.seed
    );
    report.crash_count
}
