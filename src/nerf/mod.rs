//! The radiance-field model: its configuration (presets with tiny-cuda-nn's
//! key names) and its checkpoint format.

pub mod checkpoint;
pub mod config;
pub mod dense_field;
pub mod dense_trainer;
pub mod field;
pub mod model;
pub mod run;
pub mod scene;
pub mod stages;
pub mod trainer;
