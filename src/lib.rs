//! vknerf: neural radiance fields on Vulkan compute.
//!
//! Layout: `vk` holds thin Vulkan wrappers (context, buffers, pipelines, the
//! barrier-deriving recorder, the timestamp profiler); `kernels` holds one host
//! wrapper per GLSL kernel under `glsl/`, and `codegen` the GLSL generated at
//! run time for a network's shape (and its compile to SPIR-V); `oracle` holds
//! the plain-Rust CPU implementation of every kernel, forward and backward,
//! under the same name.
//!
//! # Layers
//!
//! The modules in layers, lowest first. A module uses only modules of the
//! layers below its own; the modules of one layer do not use each other. A
//! submodule named on its own line (`vk::profiler`, `oracle::render_fused`)
//! has that layer instead of its parent's. `tests/suite/layers.rs` reads this list
//! and checks every `crate::` path (and every `super::` path to a sibling
//! file) in `src/` against it, naming the file and line that breaks it; the
//! binaries, tests and benches use the library from above all of them.
//!
//! 1. `error`, `rng`, `hash`, `compare`, `shaders`: the error type, the seeded
//!    RNG, FNV-1a for cache keys, error statistics, the SPIR-V `build.rs`
//!    compiled from `glsl/`
//! 2. `io`, `vk::profiler`: atomic writes and timestamps; the timestamp
//!    profiler, which the context owns (it takes the device, not the context)
//! 3. `data`, `vk`: dataset loaders and cameras; the Vulkan wrappers
//! 4. `scene`, `oracle`: the procedural scene and its dataset writers; the
//!    CPU oracles, each stage's config with it
//! 5. `eval`, `config`, `codegen`: metrics and image / depth writers; the
//!    model's configuration and presets, over the stages' configs; the GLSL
//!    generators and the run-time shaderc compile
//! 6. `kernels`, `oracle::render_fused`: the host wrappers; the fused
//!    renderer's oracle, which composes the stages' oracles by a `ModelConfig`
//! 7. `nerf`: fields, trainers, renderers, checkpoints, the train / eval /
//!    render jobs
//! 8. `geometry`, `viewer`: depth maps, point clouds and meshes of a
//!    trained field; the browser viewer (its HTTP server, page and training
//!    observer)
//! 9. `bench`: the timing harness behind `vknerf-bench`
//! 10. `fit_image`: `vknerf fit-image` (it draws with `bench::charts`)
//! 11. `fuzz`: the fuzz targets (every file parser, fed bytes) and the
//!     mutation loop behind `vknerf-fuzz`

pub mod bench;
pub mod codegen;
pub mod compare;
pub mod config;
pub mod data;
pub mod error;
pub mod eval;
pub mod fit_image;
pub mod fuzz;
pub mod geometry;
pub mod hash;
pub mod io;
pub mod kernels;
pub mod nerf;
pub mod oracle;
pub mod rng;
pub mod scene;
pub mod viewer;
pub mod vk;

pub use error::{Error, Result};

#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;

/// SPIR-V of every kernel, compiled from `glsl/*.comp` by `build.rs`.
pub mod shaders {
    include!(concat!(env!("OUT_DIR"), "/shaders.rs"));
}
