//! vknerf: neural radiance fields on Vulkan compute.
//!
//! Layout: `vk` holds thin Vulkan wrappers (context, buffers, pipelines, the
//! barrier-deriving recorder, the timestamp profiler); `kernels` holds one host
//! wrapper per GLSL kernel under `glsl/`; `oracle` holds the plain-Rust CPU
//! implementation of every kernel, forward and backward, under the same name.

pub mod bench;
pub mod compare;
pub mod data;
pub mod error;
pub mod eval;
pub mod fit_image;
pub mod geometry;
pub mod io;
pub mod kernels;
pub mod nerf;
pub mod oracle;
pub mod rng;
pub mod scene;
pub mod vk;

pub use error::{Error, Result};

#[doc = include_str!("../README.md")]
#[cfg(doctest)]
pub struct ReadmeDoctests;

/// SPIR-V of every kernel, compiled from `glsl/*.comp` by `build.rs`.
pub mod shaders {
    include!(concat!(env!("OUT_DIR"), "/shaders.rs"));
}
