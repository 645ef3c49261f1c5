//! The radiance-field model: its configuration (presets with tiny-cuda-nn's
//! key names) and its checkpoint format.

pub mod checkpoint;
pub mod deformation;
pub mod dense_field;
pub mod dense_trainer;
pub mod depth;
pub mod field;
pub mod model;
pub mod poses;
pub mod run;
pub mod scene;
pub mod stages;
pub mod train_log;
pub mod trainer;
pub mod watchdog;

/// The model's configuration, [`crate::config`]: it lies below the kernels,
/// which generate the fused renderer from it, and is re-exported here.
pub use crate::config;
