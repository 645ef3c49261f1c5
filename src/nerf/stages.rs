//! The names of a training step's timing scopes, in one place: the trainer
//! and the field open them (`Recorder::begin_scope`), `StepStats::stages`
//! and `TrainReport::stage_ms` report them, and `bench::train_step` models
//! each one's useful work by its name.

/// The occupancy grid's refresh, on the steps that run it (several
/// submissions: wall time).
pub const OCCUPANCY_UPDATE: &str = "occupancy update (wall)";
/// The batch of training rays.
pub const RAY_BATCH: &str = "ray batch";
/// The march through the occupancy grid.
pub const MARCH: &str = "march";
/// Sample compaction: the field's inference over every marched sample, a
/// composite to find where each ray terminates and the re-march that keeps
/// the samples in front (the field's own scopes inside it are not reported).
pub const COMPACTION: &str = "compaction (inference + composite + re-march)";
/// The appearance codes' expand to the samples (models with codes).
pub const APPEARANCE_EXPAND: &str = "appearance (expand)";
/// The hash encoding (and the scene contraction before it, where the model
/// contracts).
pub const ENCODE_HASH: &str = "encode (hash)";
/// The density network's forward.
pub const DENSITY_MLP: &str = "density MLP";
/// The directions' spherical harmonics and the glue into the colour
/// network's input.
pub const ENCODE_SH_GLUE: &str = "encode (SH) + glue";
/// The colour network's forward.
pub const COLOR_MLP: &str = "colour MLP";
/// Compositing, the loss and their backward.
pub const COMPOSITE: &str = "composite + loss + backward";
/// The colour network's backward.
pub const COLOR_MLP_BACKWARD: &str = "colour MLP backward";
/// The appearance codes' gradient (models with codes).
pub const APPEARANCE_BACKWARD: &str = "appearance backward";
/// The glue's backward and the density network's.
pub const DENSITY_MLP_BACKWARD: &str = "density MLP backward (+ glue)";
/// The hash encoding's backward to the table.
pub const ENCODE_HASH_BACKWARD: &str = "encode backward (hash)";
/// The guard before Adam: every gradient (and, on the steps that read the
/// loss, every parameter) tested for infinite or NaN values.
pub const FINITE_CHECK: &str = "finite check";
/// Adam over every parameter group.
pub const ADAM: &str = "adam";
/// A deformable model's warp of the samples (their images, the windowed
/// encoding, the deformation MLP, the SE(3) warp).
pub const DEFORMATION: &str = "deformation (encode + MLP + warp)";
/// The warp's backward: SE(3), the deformation MLP, the codes.
pub const DEFORMATION_BACKWARD: &str = "deformation backward";
/// The elastic and background regularisers: their points, forward, losses
/// and backward.
pub const DEFORMATION_REGULARISERS: &str = "deformation regularisers (elastic + background)";
/// The training cameras' pose corrections: their gradient and Adam step
/// (`pose_refinement`; the correction of the rays is in [`RAY_BATCH`]).
pub const POSE_REFINE: &str = "pose refinement (backward + adam)";
