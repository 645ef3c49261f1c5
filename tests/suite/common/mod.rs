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
        },
    )
    .unwrap();
    vknerf::data::load_blender(dir, vknerf::data::Split::Train, 1).unwrap()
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
