//! The generator's layouts, one per [`SceneKind`]: what surrounds the
//! built-in objects and where the cameras of each split stand. Each layout is
//! an analytic [`Scene`] in its own frame (world +Z up, the built-in objects
//! inside `[-1, 1]^3`), the cameras of every split in that frame, and a
//! [`place`]ment that moves them into the dataset's world.
//!
//! - **object**: the built-in objects alone on a transparent background,
//!   cameras on a sphere around them ([`super::generator::cameras`]); the
//!   world is the scene's frame, box `[-1, 1]^3`, 1 cascade.
//! - **forward** (as an LLFF capture): a rig of parallel-looking cameras in
//!   front of the objects, which stand in a room: a floor (its top at
//!   [`FLOOR_TOP`], the slab's bottom face, 80 x 80 units) and a wall across
//!   the view [`FORWARD_WALL_DISTANCE`] beyond the objects (80 wide, 40 high),
//!   so every ray meets a surface. The rig's centre is [`FORWARD_DISTANCE`]
//!   from [`FORWARD_TARGET`], at azimuth [`FORWARD_AZIMUTH_DEG`] and
//!   elevation [`FORWARD_ELEVATION_DEG`]; the cameras lie on the square of
//!   side [`FORWARD_RIG_SIDE`] across the rig's axis (train views on a
//!   jittered grid of `ceil(sqrt(n))` columns, held-out views anywhere on the
//!   square) and all look at the point [`FORWARD_LOOK_DISTANCE`] ahead of the
//!   rig's centre, so their directions differ by under 2 degrees. Depths run
//!   from about 1.7 (the floor at the bottom of the view) to 29 (the wall's
//!   top corners). [`place`] puts them where NeRF's LLFF loader would ([`fit`]
//!   with every view's true depth bounds): the average camera's frame
//!   (cameras look down -Z, +Y up), scaled so that the nearest depth any view
//!   sees becomes `1 / 0.75` (depths 1.33 to about 22); rays in NDC (near
//!   plane 1), box [`NDC_AABB`](crate::data::normalize::NDC_AABB), 1 cascade.
//! - **unbounded** (a 360-degree walk): the objects on a ground disc of
//!   radius [`SKY_RADIUS`] (top at [`FLOOR_TOP`]) under a sky
//!   ([`super::Shape::Shell`]) of the same radius about the origin, so every
//!   ray meets a surface. Cameras at [`UNBOUNDED_CAMERA_DISTANCE`] from the
//!   origin, looking at it, at elevations from [`UNBOUNDED_ELEVATION_DEG`]
//!   (uniform by area); train azimuths evenly spread with jitter (a walk
//!   around), held-out ones uniform. Depths run from about 2 to 24. The
//!   world is the scene's frame (what [`fit`] gives such a capture: centred
//!   on the cameras' focus, cameras at a mean distance of 4), box
//!   `[-1.5, 1.5]^3`, and the fewest cascades whose field holds the sky
//!   ([`cascades_holding`]: 5, out to 24).
//!
//! Surroundings use [`Texture::Mottled`] (checker cells of 0.8 to 2.5 units
//! with noise at a few scales).

use glam::{DMat3, DVec3, Mat4, Vec3};

use super::generator::GenerateOptions;
use super::generator::{cameras as object_cameras, split_rng, CAMERA_ANGLE_X, SCENE_AABB};
use super::{Material, Primitive, Scene, Shape, Texture};
use crate::data::normalize::{
    fit, CaptureGeometry, Normalization, UNBOUNDED_BOX_HALF, UNBOUNDED_CAMERA_DISTANCE,
};
use crate::data::{Aabb, Camera, Intrinsics, SceneKind, SceneTransform, Split};

/// Height of the floor's and the ground's top face: the built-in slab's
/// bottom face, so the slab rests on it.
pub const FLOOR_TOP: f64 = -0.62;
/// Forward: the point the rig's axis passes through.
pub const FORWARD_TARGET: Vec3 = Vec3::new(0.0, 0.0, -0.15);
/// Forward: distance of the rig's centre from [`FORWARD_TARGET`].
pub const FORWARD_DISTANCE: f32 = 3.2;
/// Forward: azimuth of the rig's centre seen from the target (degrees from
/// +X towards +Y).
pub const FORWARD_AZIMUTH_DEG: f32 = -75.0;
/// Forward: elevation of the rig's centre seen from the target (degrees).
pub const FORWARD_ELEVATION_DEG: f32 = 15.0;
/// Forward: side of the square the cameras lie on (about a fifth of the
/// nearest depth).
pub const FORWARD_RIG_SIDE: f32 = 0.5;
/// Forward: every camera looks at the point this far ahead of the rig's
/// centre along its axis.
pub const FORWARD_LOOK_DISTANCE: f32 = 12.0;
/// Forward: distance of the wall's face beyond the origin, along the rig's
/// horizontal viewing direction.
pub const FORWARD_WALL_DISTANCE: f64 = 26.0;
/// Unbounded: radius of the sky and of the ground disc.
pub const SKY_RADIUS: f64 = 20.0;
/// Unbounded: the cameras' elevation band, degrees.
pub const UNBOUNDED_ELEVATION_DEG: [f32; 2] = [5.0, 30.0];

/// The layout's analytic scene, in its own frame: the built-in scene, plus
/// the surroundings for forward and unbounded.
pub fn scene(kind: SceneKind) -> Scene {
    let mut scene = Scene::builtin();
    let mottled = |a, b, scale, specular| Material {
        texture: Texture::Mottled { a, b, scale },
        specular,
        shininess: 8.0,
    };
    let floor_z = FLOOR_TOP - 0.05;
    match kind {
        SceneKind::Object => {}
        SceneKind::Forward => {
            // Local +X along the rig's horizontal viewing direction.
            let (_, axis) = forward_axis();
            let h = DVec3::new(axis.x as f64, axis.y as f64, 0.0).normalize();
            let yaw = DMat3::from_rotation_z(h.y.atan2(h.x));
            scene.primitives.push(Primitive {
                shape: Shape::Cuboid {
                    half: DVec3::new(40.0, 40.0, 0.05),
                },
                center: DVec3::new(0.0, 0.0, floor_z),
                rotation: yaw,
                material: mottled([0.55, 0.5, 0.4], [0.3, 0.36, 0.25], 1.25, 0.05),
                rest: None,
            });
            scene.primitives.push(Primitive {
                shape: Shape::Cuboid {
                    half: DVec3::new(0.5, 40.0, 20.0),
                },
                center: h * (FORWARD_WALL_DISTANCE + 0.5) + DVec3::new(0.0, 0.0, 19.0),
                rotation: yaw,
                material: mottled([0.78, 0.62, 0.5], [0.42, 0.3, 0.28], 0.5, 0.0),
                rest: None,
            });
        }
        SceneKind::Unbounded => {
            scene.primitives.push(Primitive {
                shape: Shape::Cylinder {
                    radius: SKY_RADIUS,
                    half_height: 0.05,
                },
                center: DVec3::new(0.0, 0.0, floor_z),
                rotation: DMat3::IDENTITY,
                material: mottled([0.5, 0.45, 0.33], [0.28, 0.34, 0.22], 1.0, 0.05),
                rest: None,
            });
            scene.primitives.push(Primitive {
                shape: Shape::Shell { radius: SKY_RADIUS },
                center: DVec3::ZERO,
                rotation: DMat3::IDENTITY,
                material: mottled([0.6, 0.72, 0.9], [0.88, 0.88, 0.84], 0.4, 0.0),
                rest: None,
            });
        }
    }
    scene
}

/// The forward rig's centre and unit axis (its mean viewing direction).
fn forward_axis() -> (Vec3, Vec3) {
    let (az, el) = (
        FORWARD_AZIMUTH_DEG.to_radians(),
        FORWARD_ELEVATION_DEG.to_radians(),
    );
    let out = Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
    (FORWARD_TARGET + FORWARD_DISTANCE * out, -out)
}

/// The cameras of one split of the layout (its scene's frame),
/// deterministic from `opts.seed`; see the module documentation.
pub fn cameras(kind: SceneKind, opts: &GenerateOptions, split: Split) -> Vec<Camera> {
    let k = Intrinsics::from_fov_x(opts.size, opts.size, CAMERA_ANGLE_X);
    let n = opts.count(split);
    let mut rng = split_rng(opts.seed, split);
    match kind {
        SceneKind::Object => object_cameras(opts, split),
        SceneKind::Forward => {
            let (centre, axis) = forward_axis();
            let right = axis.cross(Vec3::Z).normalize();
            let up = right.cross(axis);
            let look = centre + FORWARD_LOOK_DISTANCE * axis;
            let cols = (n as f32).sqrt().ceil().max(1.0) as usize;
            let rows = n.div_ceil(cols);
            (0..n)
                .map(|i| {
                    let (u, v) = match split {
                        Split::Train => (
                            ((i % cols) as f32 + 0.5 + rng.range(-0.35, 0.35)) / cols as f32,
                            ((i / cols) as f32 + 0.5 + rng.range(-0.35, 0.35)) / rows as f32,
                        ),
                        Split::Val | Split::Test => (rng.f32(), rng.f32()),
                    };
                    let eye = centre + FORWARD_RIG_SIDE * ((u - 0.5) * right + (v - 0.5) * up);
                    Camera::look_at(k, eye, look, Vec3::Z)
                })
                .collect()
        }
        SceneKind::Unbounded => {
            let [lo, hi] = UNBOUNDED_ELEVATION_DEG.map(|d| d.to_radians().sin());
            let phase = rng.range(0.0, std::f32::consts::TAU);
            (0..n)
                .map(|i| {
                    let az = match split {
                        Split::Train => {
                            phase
                                + (i as f32 + 0.5 + rng.range(-0.4, 0.4)) * std::f32::consts::TAU
                                    / n as f32
                        }
                        Split::Val | Split::Test => rng.range(0.0, std::f32::consts::TAU),
                    };
                    let el = rng.range(lo, hi).asin();
                    let eye = UNBOUNDED_CAMERA_DISTANCE
                        * Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
                    Camera::look_at(k, eye, Vec3::ZERO, Vec3::Z)
                })
                .collect()
        }
    }
}

/// The fewest cascades (1 to 8) whose field, a box of half side `half`
/// doubled `cascades - 1` times, reaches `radius`; 8 when none does.
pub fn cascades_holding(half: f64, radius: f64) -> u32 {
    (1..=8u32)
        .find(|c| half * (1u64 << (c - 1)) as f64 >= radius)
        .unwrap_or(8)
}

/// Where the layout's views go in the dataset's world: the similarity from
/// the scene's frame, the box, cascades and NDC. `c2w` and `bounds` are
/// every view's camera-to-world (scene frame) and its near / far z-depth
/// (`None` where it sees nothing), all splits; `ndc_focal` is
/// `(fx / (W / 2), fy / (H / 2))`.
pub fn place(
    kind: SceneKind,
    c2w: &[Mat4],
    bounds: &[Option<[f32; 2]>],
    ndc_focal: (f32, f32),
) -> Normalization {
    let fixed = |aabb: Aabb, cascades: u32, summary: String| Normalization {
        transform: SceneTransform::IDENTITY,
        kind,
        aabb,
        cascades,
        ndc: None,
        summary,
    };
    match kind {
        SceneKind::Object => fixed(SCENE_AABB, 1, "the scene's frame".into()),
        SceneKind::Unbounded => {
            let half = UNBOUNDED_BOX_HALF as f64;
            let cascades = cascades_holding(half, SKY_RADIUS);
            fixed(
                Aabb::cube(Vec3::ZERO, 2.0 * UNBOUNDED_BOX_HALF),
                cascades,
                format!(
                    "the scene's frame, box [-{half}, {half}]^3 with {cascades} cascades (out to \
                     {}, the sky at {SKY_RADIUS})",
                    half * (1u64 << (cascades - 1)) as f64
                ),
            )
        }
        SceneKind::Forward => {
            let known: Vec<[f32; 2]> = bounds.iter().flatten().copied().collect();
            fit(&CaptureGeometry {
                c2w,
                ndc_focal,
                points: &[],
                bounds: Some(&known),
                kind: Some(SceneKind::Forward),
            })
        }
    }
}
