//! The moving built-in scene (`vknerf generate --motion`): the object
//! layout's scene with two parts that move over the capture, a monocular
//! moving camera for training and a second, rigidly offset camera at the same
//! instants for evaluation (Nerfies' validation rig), so a deformable NeRF's
//! gain is measured against exact geometry at every instant.
//!
//! **Time.** Train frame `i` of `N` is captured at `t_i = i / (N - 1)` (0 for
//! a single frame), an `f32` value; the geometry of a frame is
//! [`Scene::at_time`] at that exact value.
//!
//! **What moves** (amplitude `A`, from 0 to [`MAX_AMPLITUDE`]; `A = 0` is the
//! static built-in scene, and every `A` is the static scene at `t = 0`):
//! - **rigid**: the checkered box ([`RIGID`], primitive 3) translates by
//!   `A * s(t) * 0.25` units ([`RIGID_TRANSLATION`]) along the unit
//!   direction [`RIGID_DIRECTION`] (it lifts off the slab and slides away from
//!   the cylinder) and turns about its centre by `A * s(t) * 40` degrees
//!   ([`RIGID_ROTATION_DEG`]) about the world axis [`RIGID_AXIS`] (mostly
//!   vertical, so it also tilts), with `s(t) = (1 - cos(pi t)) / 2`
//!   ([`rigid_profile`]): at rest at `t = 0`, fully moved at `t = 1`, with no
//!   velocity at either end.
//! - **non-rigid**: the floating torus ([`NON_RIGID`], primitive 5) breathes:
//!   its major radius is `0.28 * exp(g)` and its tube's (minor) radius
//!   `0.08 * exp(-g)`, `g = A * 0.3 * sin(2 pi t)` ([`NON_RIGID_GROWTH`],
//!   [`non_rigid_profile`]): the ring widens and its tube thins over the first
//!   half of the capture, then the other way round. Its centre and
//!   orientation stay. The map from rest to posed shape keeps each point's
//!   angle around the ring and its place across the tube, which no rigid
//!   motion does (the elastic regulariser's case).
//! - The slab and the three other primitives (two spheres, the cylinder)
//!   stay still.
//!
//! Textures are evaluated in each primitive's local frame, at the rest-shape
//! point ([`super::Primitive::rest_point`]), so they move and stretch with
//! their primitive.
//!
//! **Cameras** (all at [`CAMERA_RADIUS`] from the origin, looking at it, world
//! +Z up, the generator's intrinsics): the train camera orbits once around
//! the scene over the capture, azimuth `-90 + 360 i / N` degrees, elevation
//! `35 + 25 sin(4 pi i / N)` degrees (10 to 60: a hand-held sweep that rises
//! and dips twice); the validation rig is the train camera turned by
//! [`RIG_ANGLE_DEG`] = 35 degrees about the world up axis through the origin,
//! at the same instant. The **test** split is the rig at every 4th time step
//! (`i = 0, 4, 8, ...`), the **val** split the rig at `i = 2, 6, 10, ...` (the
//! last time step when there is none), so `vknerf eval --split test` scores
//! novel views of the moving scene at training instants.
//!
//! **Background points** ([`background_points`]): [`BACKGROUND_POINTS`]
//! points drawn uniformly by area on the surfaces that never move (the slab,
//! the spheres, the cylinder; points inside another static primitive
//! rejected), keeping those at least [`BACKGROUND_MARGIN`] from either moving
//! primitive at every one of 65 instants over the capture (a point the box
//! sweeps over is not a point a static model may pin).

use glam::{DMat3, DVec3, Vec3};

use super::generator::{GenerateOptions, CAMERA_ANGLE_X, CAMERA_RADIUS};
use super::{Scene, Shape};
use crate::data::{Camera, Intrinsics, Split};
use crate::error::{Error, Result};
use crate::rng::Rng;

/// Index of the rigidly moving primitive (the checkered box) in
/// [`Scene::builtin`]'s primitives.
pub const RIGID: usize = 3;
/// Index of the non-rigidly deforming primitive (the torus).
pub const NON_RIGID: usize = 5;
/// The largest motion amplitude accepted.
pub const MAX_AMPLITUDE: f32 = 2.0;
/// The rigid part's translation at amplitude 1 and `s(t) = 1`, scene units.
pub const RIGID_TRANSLATION: f64 = 0.25;
/// Its rotation at amplitude 1 and `s(t) = 1`, degrees.
pub const RIGID_ROTATION_DEG: f64 = 40.0;
/// The direction of its translation (normalised before use).
pub const RIGID_DIRECTION: [f64; 3] = [0.6, -0.35, 0.72];
/// The world axis of its rotation through its centre (normalised before use).
pub const RIGID_AXIS: [f64; 3] = [0.4, 0.3, 1.0];
/// The non-rigid part's log growth of its major radius at amplitude 1 and
/// `sin(2 pi t) = 1` (its minor radius shrinks by the same factor).
pub const NON_RIGID_GROWTH: f64 = 0.3;
/// The validation rig's offset: a turn about world +Z through the origin,
/// degrees.
pub const RIG_ANGLE_DEG: f32 = 35.0;
/// Static background points drawn ([`background_points`]).
pub const BACKGROUND_POINTS: usize = 4096;
/// Least distance of a background point from a moving primitive at any
/// instant, scene units.
pub const BACKGROUND_MARGIN: f64 = 0.02;
/// Every [`RIG_EVERY`]-th time step (from 0) has a test view, those halfway
/// between (from `RIG_EVERY / 2`) a val view.
pub const RIG_EVERY: usize = 4;

/// The rigid part's motion profile `s(t) = (1 - cos(pi t)) / 2`, from 0 at
/// `t = 0` to 1 at `t = 1`.
pub fn rigid_profile(t: f64) -> f64 {
    0.5 - 0.5 * (std::f64::consts::PI * t).cos()
}

/// The non-rigid part's profile `sin(2 pi t)`.
pub fn non_rigid_profile(t: f64) -> f64 {
    (std::f64::consts::TAU * t).sin()
}

/// Refuses an amplitude that is not finite or outside `[0, MAX_AMPLITUDE]`.
pub fn check_amplitude(amplitude: f32) -> Result<()> {
    if !(amplitude.is_finite() && (0.0..=MAX_AMPLITUDE).contains(&amplitude)) {
        return Err(Error::Invalid(format!(
            "generate: motion amplitude {amplitude} must be from 0 to {MAX_AMPLITUDE} (1 moves \
             the box by {RIGID_TRANSLATION} units and {RIGID_ROTATION_DEG} degrees)"
        )));
    }
    Ok(())
}

impl Scene {
    /// The built-in scene posed at time `t` (in `[0, 1]`) of a capture whose
    /// motion has amplitude `amplitude` (see the [module
    /// documentation](self)); `amplitude = 0` or `t = 0` gives
    /// [`Scene::builtin`].
    pub fn at_time(t: f64, amplitude: f64) -> Scene {
        let mut scene = Scene::builtin();
        let s = amplitude * rigid_profile(t);
        if s != 0.0 {
            let rigid = &mut scene.primitives[RIGID];
            rigid.center += DVec3::from(RIGID_DIRECTION).normalize() * (RIGID_TRANSLATION * s);
            let turn = DMat3::from_axis_angle(
                DVec3::from(RIGID_AXIS).normalize(),
                (RIGID_ROTATION_DEG * s).to_radians(),
            );
            rigid.rotation = turn * rigid.rotation;
        }
        let soft = &mut scene.primitives[NON_RIGID];
        let growth = amplitude * NON_RIGID_GROWTH * non_rigid_profile(t);
        if let (Shape::Torus { major, minor }, true) = (soft.shape, growth != 0.0) {
            let g = growth.exp();
            soft.rest = Some(soft.shape);
            soft.shape = Shape::Torus {
                major: major * g,
                minor: minor / g,
            };
        }
        scene
    }
}

/// The capture time of time step `i` of `n`: `i / (n - 1)` (0 when `n` is 1).
pub fn step_time(i: usize, n: usize) -> f32 {
    if n <= 1 {
        0.0
    } else {
        i as f32 / (n - 1) as f32
    }
}

/// The time steps (train frame indices) of `split` among `n` train frames:
/// every one for train; `0, 4, 8, ...` for test; `2, 6, 10, ...` for val, or
/// the last step when that is empty.
pub fn steps(n: usize, split: Split) -> Vec<usize> {
    match split {
        Split::Train => (0..n).collect(),
        Split::Test => (0..n).step_by(RIG_EVERY).collect(),
        Split::Val => {
            let v: Vec<usize> = (RIG_EVERY / 2..n).step_by(RIG_EVERY).collect();
            if v.is_empty() {
                vec![n.saturating_sub(1)]
            } else {
                v
            }
        }
    }
}

/// The train camera at time step `i` of `n` (see the module documentation).
fn train_camera(k: Intrinsics, i: usize, n: usize) -> Camera {
    let u = i as f32 / n.max(1) as f32;
    let az = (-90f32).to_radians() + std::f32::consts::TAU * u;
    let el = (35.0 + 25.0 * (2.0 * std::f32::consts::TAU * u).sin()).to_radians();
    let eye = CAMERA_RADIUS * Vec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
    Camera::look_at(k, eye, Vec3::ZERO, Vec3::Z)
}

/// The cameras of `split` with their time step: the train camera at each
/// step, or the validation rig (the train camera turned by
/// [`RIG_ANGLE_DEG`] about world +Z) at [`steps`]. `opts.views` is the
/// number of train frames (time steps).
pub fn cameras(opts: &GenerateOptions, split: Split) -> Vec<(Camera, usize)> {
    let n = opts.views;
    let k = Intrinsics::from_fov_x(opts.size, opts.size, CAMERA_ANGLE_X);
    let turn = glam::Mat3::from_rotation_z(RIG_ANGLE_DEG.to_radians());
    steps(n, split)
        .into_iter()
        .map(|i| {
            let c = train_camera(k, i, n);
            let cam = if split == Split::Train {
                c
            } else {
                Camera::look_at(k, turn * c.origin(), Vec3::ZERO, Vec3::Z)
            };
            (cam, i)
        })
        .collect()
}

/// The static background points of a capture with `amplitude`,
/// deterministic from `seed` (see the module documentation): world
/// coordinates of the object layout, `count` of them (fewer only if 16
/// rounds of draws leave too few away from the moving parts).
pub fn background_points(amplitude: f64, seed: u64, count: usize) -> Vec<Vec3> {
    let rest = Scene::builtin();
    let still = Scene {
        primitives: rest
            .primitives
            .iter()
            .enumerate()
            .filter(|(k, _)| *k != RIGID && *k != NON_RIGID)
            .map(|(_, p)| *p)
            .collect(),
        ..rest.clone()
    };
    let instants = if amplitude == 0.0 { 1 } else { 65 };
    let moving: Vec<_> = (0..instants)
        .flat_map(|k| {
            let t = k as f64 / (instants.max(2) - 1) as f64;
            let s = Scene::at_time(t, amplitude);
            [s.primitives[RIGID], s.primitives[NON_RIGID]]
        })
        .collect();
    let mut rng = Rng::new(seed ^ 0x6267_5f70_6f69_6e74);
    let mut out = Vec::with_capacity(count);
    for _ in 0..16 {
        if out.len() >= count {
            break;
        }
        for p in still.sample_surface(count, &mut rng) {
            if out.len() < count && moving.iter().all(|m| m.sdf(p) as f64 >= BACKGROUND_MARGIN) {
                out.push(p);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// At amplitude 1 and t = 1 the box has moved by exactly the stated
    /// translation and turn, the torus is at rest again (sin 2 pi = 0), and
    /// at t = 1/4 the torus has its largest ring; the rest never moves.
    #[test]
    fn the_motion_is_what_the_documentation_states() {
        let rest = Scene::builtin();
        let end = Scene::at_time(1.0, 1.0);
        let (b0, b1) = (&rest.primitives[RIGID], &end.primitives[RIGID]);
        let moved = b1.center - b0.center;
        assert!((moved.length() - RIGID_TRANSLATION).abs() < 1e-12);
        assert!(
            moved
                .normalize()
                .dot(DVec3::from(RIGID_DIRECTION).normalize())
                > 1.0 - 1e-12
        );
        let turn = b1.rotation * b0.rotation.transpose();
        let angle = ((turn.x_axis.x + turn.y_axis.y + turn.z_axis.z - 1.0) / 2.0).acos();
        assert!(
            (angle.to_degrees() - RIGID_ROTATION_DEG).abs() < 1e-9,
            "{angle}"
        );
        let axis = DVec3::from(RIGID_AXIS).normalize();
        assert!(
            (turn * axis - axis).length() < 1e-12,
            "the turn is about RIGID_AXIS"
        );
        let quarter = Scene::at_time(0.25, 1.0);
        let Shape::Torus { major, minor } = quarter.primitives[NON_RIGID].shape else {
            panic!("the torus stays a torus");
        };
        let g = NON_RIGID_GROWTH.exp();
        assert!((major - 0.28 * g).abs() < 1e-12 && (minor - 0.08 / g).abs() < 1e-12);
        for s in [&end, &quarter, &Scene::at_time(0.6, 2.0)] {
            for (k, (p, q)) in s.primitives.iter().zip(&rest.primitives).enumerate() {
                if k != RIGID && k != NON_RIGID {
                    assert_eq!(p, q, "primitive {k} moved");
                }
            }
        }
        // Half the amplitude moves the box half as far.
        let half = Scene::at_time(1.0, 0.5);
        let d = (half.primitives[RIGID].center - b0.center).length();
        assert!((d - 0.5 * RIGID_TRANSLATION).abs() < 1e-12);
    }

    /// Splits: test every 4th step from 0, val halfway between, and the
    /// background points keep clear of both moving parts at all times.
    #[test]
    fn splits_and_background_points() {
        assert_eq!(steps(10, Split::Test), [0, 4, 8]);
        assert_eq!(steps(10, Split::Val), [2, 6]);
        assert_eq!(steps(2, Split::Val), [1]);
        assert_eq!(steps(1, Split::Test), [0]);
        assert_eq!(
            (step_time(0, 5), step_time(4, 5), step_time(0, 1)),
            (0.0, 1.0, 0.0)
        );
        let pts = background_points(1.0, 3, 500);
        assert_eq!(pts.len(), 500);
        let rest = Scene::builtin();
        for t in [0.0, 0.37, 0.5, 0.81, 1.0] {
            let s = Scene::at_time(t, 1.0);
            for p in &pts {
                assert!(rest.sdf(*p).abs() < 1e-5, "{p} is on the static surface");
                for k in [RIGID, NON_RIGID] {
                    assert!(s.primitives[k].sdf(*p) > 0.015, "{p} near part {k} at {t}");
                }
            }
        }
    }
}
