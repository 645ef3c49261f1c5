//! The library's one error type. Every message says what went wrong and, where a
//! user can act on it, what to change.

use std::path::PathBuf;

use ash::vk;

/// Every failure vknerf reports.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The Vulkan loader could not be opened.
    #[error("cannot load the Vulkan loader ({0}); run tools/setup.sh to install libvulkan1 and Mesa's lavapipe")]
    Loader(String),
    /// No usable Vulkan device was found (or `VKNERF_DEVICE` matched none).
    #[error("no usable Vulkan device: {0}; run tools/setup.sh to install Mesa's lavapipe (mesa-vulkan-drivers), or check VKNERF_DEVICE")]
    NoDevice(String),
    /// Validation was requested but the Khronos layer is not installed.
    #[error("the Khronos validation layer (VK_LAYER_KHRONOS_validation) is not installed; run tools/setup.sh (vulkan-validationlayers) or unset VKNERF_VALIDATION")]
    NoValidationLayer,
    /// A Vulkan call failed.
    #[error("Vulkan call {call} failed: {result}")]
    Vulkan {
        /// The Vulkan entry point.
        call: &'static str,
        /// What it returned.
        result: vk::Result,
    },
    /// gpu-allocator could not satisfy an allocation.
    #[error("allocating buffer '{name}' ({bytes} bytes): {source}")]
    Alloc {
        /// The buffer's debug name.
        name: String,
        /// Requested size.
        bytes: u64,
        /// The allocator's error.
        source: gpu_allocator::AllocationError,
    },
    /// A request the device cannot serve (a limit, a missing feature).
    #[error("device limit: {0}")]
    Limit(String),
    /// Arguments of inconsistent shape or an invalid parameter.
    #[error("invalid argument: {0}")]
    Invalid(String),
    /// ffmpeg, run to encode a video, failed: its exit status and what it
    /// printed on its standard error.
    #[error("{path}: encoding the video with {program} failed: {detail}")]
    Ffmpeg {
        /// The video file that was being written (nothing was left there).
        path: PathBuf,
        /// The ffmpeg program that ran.
        program: PathBuf,
        /// Its exit status and standard error, or why it could not run.
        detail: String,
    },
    /// Training stopped because a watchdog saw it fail (a collapse, a
    /// non-finite loss or parameter, a streak of skipped steps); the
    /// message says what failed and what to change (`nerf::watchdog`).
    #[error("training failed: {0}")]
    Training(String),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// Result with [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Turns a `VkResult` into [`Error::Vulkan`] naming the call.
pub(crate) trait VkCall<T> {
    fn call(self, name: &'static str) -> Result<T>;
}

impl<T> VkCall<T> for Result<T, vk::Result> {
    fn call(self, name: &'static str) -> Result<T> {
        self.map_err(|result| Error::Vulkan { call: name, result })
    }
}
