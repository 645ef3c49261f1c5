//! Thin, explicit Vulkan compute: one object per file.

mod buffer;
mod context;
mod device;
mod pipeline;
mod profiler;
mod recorder;
mod reflect;
mod validation;

pub use buffer::{Buffer, BUFFER_PAD};
pub use context::{cache_dir, Context, ContextOptions, DeviceArgs, MemoryInUse, ValidationReport};
pub use device::{DeviceInfo, LimitOverrides};
pub use pipeline::{Descriptor, Pipeline, PipelineDesc, Spec};
pub use profiler::{ScopeTiming, MAX_SCOPES};
pub use recorder::{Bind, Recorder};
pub use reflect::{reflect, PushConstants, Reflection};
pub use validation::{ValidationCounts, MAX_KEPT_MESSAGES};
