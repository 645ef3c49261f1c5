//! CPU oracles: a plain, readable Rust implementation of every kernel, forward
//! and backward, under the kernel's name, over the same flat buffers.

pub mod adam;
pub mod appearance;
pub mod background_loss;
pub mod composite;
pub mod conical_frustum;
pub mod deform_encode;
pub mod deform_probe;
pub mod dense;
pub mod dense_field_glue;
pub mod density_grid;
pub mod elastic_loss;
pub mod field_glue;
pub mod finite_check;
pub mod fourier_encode;
pub mod gradcheck;
pub mod hash_encode;
pub mod hierarchical;
pub mod ipe_encode;
pub mod march;
pub mod mlp;
pub mod occupancy;
pub mod pose_refine;
pub mod ray_batch;
pub mod reduce;
pub mod render_fused;
pub mod sample_footprint;
pub mod scene_contract;
pub mod se3_warp;
pub mod sh_encode;
