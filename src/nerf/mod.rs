//! The radiance-field model: its configuration (presets with tiny-cuda-nn's
//! key names) and its checkpoint format.

pub mod checkpoint;
pub mod config;
pub mod field;
pub mod run;
pub mod trainer;
