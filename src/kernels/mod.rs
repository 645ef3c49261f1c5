//! Host wrappers: one per GLSL kernel under `glsl/`, named after it. Each builds
//! its pipelines from the device's properties and records dispatches that
//! declare what they read and write.

pub mod adam;
pub mod appearance;
pub mod composite;
pub mod conical_frustum;
pub mod deform_encode;
pub mod dense;
pub mod dense_field_glue;
pub mod density_grid;
pub mod field_glue;
pub mod fourier_encode;
pub mod hash_encode;
pub mod hierarchical;
pub mod ipe_encode;
pub mod march;
pub mod mlp;
pub mod mlp_fast;
pub mod occupancy;
pub mod ray_batch;
pub mod reduce;
pub mod render_fused;
pub mod sample_footprint;
pub mod scene_contract;
pub mod se3_warp;
pub mod sh_encode;

pub use crate::codegen::BatchLayout;
