//! Shared by the tests: for the Vulkan ones, a context with the validation
//! layer and synchronization validation on, and a teardown that fails the
//! test on any validation message (leaked objects included); for the file
//! ones, a temporary folder and a listing of the files under a folder.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use vknerf::vk::{Context, ContextOptions};

/// Every file under `dir`, relative to it, sorted.
pub fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

/// A validated context. Fails (never skips) when no Vulkan device is present.
pub fn context() -> Context {
    let options = ContextOptions {
        validation: true,
        ..ContextOptions::from_env()
    };
    match Context::new(&options) {
        Ok(ctx) => ctx,
        Err(e) => panic!(
            "cannot open a validated Vulkan context: {e}\n\
             The Vulkan tests need a Vulkan device (Mesa's lavapipe will do) and the \
             Khronos validation layer: run tools/setup.sh"
        ),
    }
}

/// Tears the context down and panics on any validation warning or error.
pub fn finish(ctx: Context) {
    let report = ctx
        .finish()
        .expect("all buffers and pipelines dropped before finish");
    assert!(report.enabled, "validation layer was not enabled");
    assert!(
        report.messages.is_empty(),
        "{} validation message(s):\n{}",
        report.messages.len(),
        report.messages.join("\n")
    );
}

/// A small Instant-NGP model (4 hash levels, 2^12 table, 16^3 occupancy
/// grid), so a test builds its kernels in seconds on lavapipe.
pub fn tiny_config() -> vknerf::nerf::config::ModelConfig {
    use vknerf::oracle::hash_encode::HashGridConfig;
    let mut cfg = vknerf::nerf::config::ModelConfig::instant_ngp(128);
    cfg.encoding = HashGridConfig::from_max_resolution(4, 2, 12, 8, 128);
    cfg.network.n_input = cfg.encoding.n_output_dims() as u32;
    cfg.batch_samples = 1 << 13;
    cfg.sampling.grid_resolution = 16;
    cfg.sampling.warmup_steps = 4;
    cfg
}

/// The built-in scene generated into `dir` (`views` training views of
/// `size` pixels, cameras from `seed`), its training split loaded.
pub fn generated_train(dir: &Path, views: usize, size: u32, seed: u64) -> vknerf::data::Dataset {
    use vknerf::scene::generator::{generate, GenerateOptions};
    generate(
        dir,
        &GenerateOptions {
            views,
            size,
            seed,
            motion: None,
            specular: false,
        },
    )
    .unwrap();
    vknerf::data::load_blender(dir, vknerf::data::Split::Train, 1).unwrap()
}

/// The small model of the end-to-end tests (8 hash levels, 2^15 table,
/// 32^3 occupancy grid, 2^15 samples a batch) on the tiny scene (40 views
/// of 48 px, cameras from seed 3), trained once per test process and shared
/// by the tests that need a trained model (`train::`, `geometry::`).
pub struct TrainedTiny {
    /// The scene's folder, kept for the process (a static is never dropped,
    /// so it stays in the temp dir after the run).
    pub dir: TempDir,
    /// The scene's training split.
    pub train: vknerf::data::Dataset,
    /// Its held-out split.
    pub test: vknerf::data::Dataset,
    /// The model's configuration.
    pub config: vknerf::nerf::config::ModelConfig,
    /// Its state after [`TRAINED_TINY_STEPS`] steps from seed 7.
    pub checkpoint: vknerf::nerf::checkpoint::Checkpoint,
    /// The losses read back (every 50th step), each checked finite.
    pub losses: Vec<f32>,
}

/// The steps of [`trained_tiny`].
pub const TRAINED_TINY_STEPS: u32 = 300;

/// The configuration of [`TrainedTiny`].
pub fn small_config() -> vknerf::nerf::config::ModelConfig {
    let mut cfg = vknerf::nerf::config::ModelConfig::instant_ngp(256);
    cfg.encoding =
        vknerf::oracle::hash_encode::HashGridConfig::from_max_resolution(8, 2, 15, 8, 256);
    cfg.network.n_input = cfg.encoding.n_output_dims() as u32;
    cfg.batch_samples = 1 << 15;
    cfg.sampling.grid_resolution = 32;
    cfg.sampling.warmup_steps = 64;
    cfg
}

/// The tiny scene generated under a fresh folder named by `tag`: the folder
/// (removed on drop; the splits read their depth maps from it) and its train
/// and test splits.
pub fn tiny_scene(tag: &str) -> (TempDir, vknerf::data::Dataset, vknerf::data::Dataset) {
    let dir = TempDir::new(tag);
    let train = generated_train(dir.path(), 40, 48, 3);
    let test = vknerf::data::load_blender(dir.path(), vknerf::data::Split::Test, 1).unwrap();
    (dir, train, test)
}

/// [`TrainedTiny`], trained (under validation, in a context of its own) by
/// the first test that asks; every step must march samples and every loss
/// read back be finite.
pub fn trained_tiny() -> &'static TrainedTiny {
    static MODEL: std::sync::OnceLock<TrainedTiny> = std::sync::OnceLock::new();
    MODEL.get_or_init(|| {
        let (dir, train, test) = tiny_scene("trained-tiny");
        let config = small_config();
        let ctx = context();
        let mut trainer = vknerf::nerf::trainer::Trainer::new(&ctx, &train, &config, 7).unwrap();
        let mut losses = Vec::new();
        for i in 0..TRAINED_TINY_STEPS {
            let stats = trainer.step(i % 50 == 49).unwrap();
            assert!(stats.samples > 0, "step {}: no samples marched", stats.step);
            if let Some(l) = stats.loss {
                assert!(l.is_finite(), "loss {l} at step {}", stats.step);
                eprintln!(
                    "trained_tiny step {} rays {} samples {} loss {l}",
                    stats.step, stats.rays, stats.samples
                );
                losses.push(l);
            }
        }
        let checkpoint = trainer.checkpoint().unwrap();
        drop(trainer);
        finish(ctx);
        TrainedTiny {
            dir,
            train,
            test,
            config,
            checkpoint,
            losses,
        }
    })
}

/// A trainer on `ctx` holding [`trained_tiny`]'s model.
pub fn trained_tiny_trainer(ctx: &Context) -> vknerf::nerf::trainer::Trainer<'_> {
    let t = trained_tiny();
    let mut trainer = vknerf::nerf::trainer::Trainer::new(ctx, &t.train, &t.config, 7).unwrap();
    trainer.restore(&t.checkpoint).unwrap();
    assert_eq!(trainer.step_count(), TRAINED_TINY_STEPS);
    trainer
}

/// Runs the binary `exe` with `args` under validation; its exit code and
/// its stdout and stderr.
pub fn run_exe(exe: &str, args: &[&str]) -> (Option<i32>, String) {
    let o = std::process::Command::new(exe)
        .env("VKNERF_VALIDATION", "1")
        .args(args)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    (o.status.code(), text)
}

/// Panics unless `text` contains every one of `wants`, naming the first
/// missing one and printing `text`.
pub fn assert_contains(text: &str, wants: &[&str]) {
    for want in wants {
        assert!(text.contains(want), "'{want}' not in:\n{text}");
    }
}

/// Panics unless `a` and `b` hold the same f32 values bit for bit,
/// with `what` and the first index that differs.
pub fn assert_bits_equal(what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths differ");
    if let Some(i) = a
        .iter()
        .zip(b)
        .position(|(x, y)| x.to_bits() != y.to_bits())
    {
        panic!("{what}: [{i}] {} against {}", a[i], b[i]);
    }
}

/// Sizes that are not multiples of any workgroup size and span many workgroups.
pub const ODD_SIZES: [usize; 4] = [1, 37, 1000, 70_001];

/// A fresh folder under the temp dir, named after the test binary and
/// `name`, removed on drop.
pub struct TempDir(pub PathBuf);

impl TempDir {
    pub fn new(name: &str) -> Self {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let exe = std::env::current_exe().ok();
        let test = exe
            .as_deref()
            .and_then(Path::file_stem)
            .and_then(|s| s.to_str())
            .and_then(|s| s.split('-').next())
            .unwrap_or("test");
        let p = std::env::temp_dir().join(format!(
            "vknerf-test-{test}-{name}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

pub mod video;
