//! The integration tests, one binary (one link, one process whose two test
//! threads keep both cores busy across files): each module was a file of its
//! own under `tests/` and keeps its own doc comment. Run one module with
//! `cargo test --release --test suite MODULE::` (a filter on test paths).

mod common;

mod adam_reduce;
mod appearance;
mod appearance_train;
mod background_loss;
mod bench;
mod charts;
mod checkpoint;
mod composite;
mod conical_frustum;
mod corpus;
mod datasets;
mod deform_encode;
mod deform_probe;
mod dense;
mod dense_field;
mod dense_field_glue;
mod determinism;
mod elastic_loss;
mod eval;
mod field_glue;
mod fit_image;
mod formats;
mod fourier_encode;
mod generator;
mod geometry;
mod hash_encode;
mod hierarchical;
mod ipe_encode;
mod layers;
mod layouts;
mod limits;
mod march;
mod mlp;
mod mlp_fast;
mod multiscale;
mod nerfies;
mod nerfies_format;
mod occupancy;
mod pose_refine;
mod presets;
mod ray_batch;
mod render_cli;
mod render_fused;
mod resume;
mod sample_footprint;
mod scene_contract;
mod se3_warp;
mod sh_encode;
mod sizing;
mod stability_bench;
mod stability_edits;
mod stability_views;
mod train;
mod train_captures;
mod viewer;
mod vk_framework;
mod watchdog;
