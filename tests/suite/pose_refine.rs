//! Camera pose refinement: the kernels (glsl/pose_refine*.comp) against
//! their oracle (src/oracle/pose_refine.rs) under validation, the oracle's
//! gradient against central differences, the alignment and pose error, and
//! training with perturbed poses on a tiny generated scene.

use crate::common;

use vknerf::compare::assert_close;
use vknerf::kernels::pose_refine::{PoseRays, PoseRefine, PoseSampleBuffers, POSE_PARAMS};
use vknerf::oracle::gradcheck::{assert_gradients, central_difference};
use vknerf::oracle::pose_refine::{
    pose_refine, pose_refine_backward, pose_refine_ray, PoseSamples,
};
use vknerf::rng::Rng;

/// A random batch: `cameras` poses (rotations up to ~0.3 rad, a few up to
/// 1 rad, translations up to 0.2), `n_rays` rays of random images (every
/// 50th of an image past the last camera, which the kernels leave alone),
/// 0 to 7 samples per ray with t in [1, 6] and position gradients in [-1, 1].
struct Batch {
    poses: Vec<f32>,
    pixel: Vec<u32>,
    origin: Vec<f32>,
    direction: Vec<f32>,
    rays: Vec<[u32; 2]>,
    t: Vec<f32>,
    d_positions: Vec<f32>,
    inv_size: [f32; 3],
}

fn batch(seed: u64, cameras: usize, n_rays: usize) -> Batch {
    let mut rng = Rng::new(seed);
    let mut poses = rng.vec(POSE_PARAMS * cameras, -0.2, 0.2);
    for c in 0..cameras {
        let scale = if c % 4 == 3 { 5.0 } else { 1.5 };
        for k in 0..3 {
            poses[POSE_PARAMS * c + k] *= scale;
        }
    }
    let mut pixel = Vec::new();
    for r in 0..n_rays {
        let image = if r % 50 == 49 {
            cameras as u32
        } else {
            rng.below(cameras as u32)
        };
        pixel.extend([image, rng.below(1000)]);
    }
    let origin = rng.vec(3 * n_rays, -4.0, 4.0);
    let direction = rng.unit_vectors(n_rays);
    let mut rays = Vec::new();
    let mut total = 0u32;
    for _ in 0..n_rays {
        let count = rng.below(8);
        rays.push([total, count]);
        total += count;
    }
    let t = rng.vec(total as usize, 1.0, 6.0);
    let d_positions = rng.vec(3 * total as usize, -1.0, 1.0);
    Batch {
        poses,
        pixel,
        origin,
        direction,
        rays,
        t,
        d_positions,
        inv_size: [0.25, 0.2, 1.0 / 3.0],
    }
}

impl Batch {
    fn samples(&self) -> PoseSamples<'_> {
        PoseSamples {
            rays: &self.rays,
            t: &self.t,
            d_positions: &self.d_positions,
            n_samples: self.t.len(),
            inv_size: self.inv_size,
        }
    }
}

#[test]
fn kernels_match_the_oracle() {
    let ctx = common::context();
    {
        let (cameras, n) = (13, 1001);
        let b = batch(7, cameras, n);
        let k = PoseRefine::new(&ctx).unwrap();
        let poses = ctx.buffer_from("poses", &b.poses).unwrap();
        let pixel = ctx.buffer_from("pixel", &b.pixel).unwrap();
        let origin = ctx.buffer_from("origin", &b.origin).unwrap();
        let direction = ctx.buffer_from("direction", &b.direction).unwrap();
        let flat: Vec<u32> = b.rays.iter().flatten().copied().collect();
        let rays = ctx.buffer_from("rays", &flat).unwrap();
        let t = ctx.buffer_from("t", &b.t).unwrap();
        let d_pos = ctx.buffer_from("d positions", &b.d_positions).unwrap();
        let o_out = ctx.create_buffer("origin out", 12 * n as u64).unwrap();
        let d_out = ctx.create_buffer("direction out", 12 * n as u64).unwrap();
        let ray_grads = ctx.create_buffer("ray grads", 24 * n as u64).unwrap();
        let d_poses = ctx.create_buffer("d poses", 24 * cameras as u64).unwrap();
        let pr = PoseRays {
            pixel: &pixel,
            origin: &origin,
            direction: &direction,
        };
        let mut rec = ctx.recorder();
        k.record_forward(&mut rec, &poses, &pr, (&o_out, &d_out), n as u32)
            .unwrap();
        k.record_backward(
            &mut rec,
            &poses,
            &pr,
            &PoseSampleBuffers {
                rays: &rays,
                t: &t,
                d_positions: &d_pos,
                n_samples: b.t.len() as u32,
                inv_size: b.inv_size,
            },
            &ray_grads,
            &d_poses,
            n as u32,
        )
        .unwrap();
        ctx.submit(rec).unwrap();
        let (want_o, want_d) = pose_refine(&b.poses, &b.pixel, &b.origin, &b.direction, n);
        assert_close(
            "origin",
            &ctx.download::<f32>(&o_out).unwrap(),
            &want_o,
            1e-5,
            1e-6,
        );
        assert_close(
            "direction",
            &ctx.download::<f32>(&d_out).unwrap(),
            &want_d,
            2e-5,
            1e-5,
        );
        // The images past the last camera are copied.
        let got_o: Vec<f32> = ctx.download(&o_out).unwrap();
        assert_eq!(got_o[3 * 49..3 * 50], b.origin[3 * 49..3 * 50]);
        let want = pose_refine_backward(&b.poses, &b.pixel, &b.direction, &b.samples(), n);
        // Sums of ~80 rays x 3.5 samples of order 1 in f32 (the oracle in f64).
        assert_close(
            "d_poses",
            &ctx.download::<f32>(&d_poses).unwrap(),
            &want,
            1e-3,
            1e-4,
        );
    }
    common::finish(ctx);
}

/// The backward is the gradient of `sum_i g_i . x_i` (x_i = (o' + t_i d' -
/// min) * inv_size, the march domain's coordinates) with respect to every
/// pose parameter, by central differences in f64 on the oracle's forward.
#[test]
fn oracle_gradient_matches_finite_differences() {
    let (cameras, n) = (4, 60);
    let b = batch(11, cameras, n);
    let loss = |poses: &[f32]| -> f64 {
        let mut sum = 0.0;
        for r in 0..n {
            let cam = b.pixel[2 * r] as usize;
            if cam >= cameras {
                continue;
            }
            let p = &poses[POSE_PARAMS * cam..];
            let f = |i: usize| p[i] as f64;
            let row = |v: &[f32]| [v[3 * r] as f64, v[3 * r + 1] as f64, v[3 * r + 2] as f64];
            let (o, d) = pose_refine_ray(
                [f(0), f(1), f(2)],
                [f(3), f(4), f(5)],
                row(&b.origin),
                row(&b.direction),
            );
            let [offset, count] = b.rays[r];
            for i in offset as usize..(offset + count) as usize {
                for (k, ((ok, dk), inv)) in o.iter().zip(d).zip(b.inv_size).enumerate() {
                    let x = (ok + b.t[i] as f64 * dk) * inv as f64;
                    sum += b.d_positions[3 * i + k] as f64 * x;
                }
            }
        }
        sum
    };
    let analytic = pose_refine_backward(&b.poses, &b.pixel, &b.direction, &b.samples(), n);
    let all: Vec<usize> = (0..analytic.len()).collect();
    let numeric = central_difference(&b.poses, &all, 1e-3, loss);
    assert_gradients("d_poses", &analytic, &numeric, 1e-4, 2e-3);
}

use vknerf::data::perturb_cameras;
use vknerf::data::{Camera, Dataset};
use vknerf::eval::metrics::psnr;
use vknerf::nerf::config::PoseRefineConfig;
use vknerf::nerf::poses::{align_similarity, pose_error, Similarity};
use vknerf::nerf::trainer::Trainer;

/// The alignment recovers a known similarity exactly (up to f32), and the
/// pose error of cameras moved by a similarity is zero while that of
/// perturbed cameras is the perturbation.
#[test]
fn alignment_and_pose_error() {
    use glam::{Mat3, Vec3};
    let mut rng = Rng::new(5);
    let points: Vec<Vec3> = (0..20)
        .map(|_| {
            Vec3::new(
                rng.range(-3.0, 3.0),
                rng.range(-3.0, 3.0),
                rng.range(-3.0, 3.0),
            )
        })
        .collect();
    let sim = Similarity {
        rotation: Mat3::from_axis_angle(Vec3::new(1.0, 2.0, -0.5).normalize(), 0.7),
        scale: 1.3,
        translation: Vec3::new(0.3, -1.0, 2.0),
    };
    let moved: Vec<Vec3> = points.iter().map(|&p| sim.apply(p)).collect();
    let got = align_similarity(&points, &moved);
    assert!((got.scale - sim.scale).abs() < 1e-4, "scale {}", got.scale);
    assert!((got.translation - sim.translation).length() < 1e-4);
    assert!(
        (got.rotation - sim.rotation)
            .to_cols_array()
            .iter()
            .all(|d| d.abs() < 1e-4),
        "rotation {:?}",
        got.rotation
    );
    // Cameras on a sphere of radius 4 looking at the origin.
    let k = vknerf::data::camera::Intrinsics::from_fov_x(32, 32, 0.7);
    let cams: Vec<Camera> = points
        .iter()
        .map(|p| Camera::look_at(k, p.normalize() * 4.0, Vec3::ZERO, Vec3::new(0.3, 0.1, 1.0)))
        .collect();
    let moved: Vec<Camera> = cams.iter().map(|c| sim.apply_camera(c)).collect();
    let e = pose_error(&moved, &cams, Vec3::ZERO).unwrap();
    assert!(
        e.max_rotation_degrees < 0.05 && e.max_translation_percent < 0.01,
        "{e:?}"
    );
    let mut noisy = cams.clone();
    perturb_cameras(&mut noisy, 3.0, 3.0, Vec3::ZERO, 1);
    let e = pose_error(&noisy, &cams, Vec3::ZERO).unwrap();
    // Random directions: the alignment absorbs a little of the noise.
    assert!((2.0..=3.05).contains(&e.rotation_degrees), "{e:?}");
    assert!((2.0..=3.05).contains(&e.translation_percent), "{e:?}");
}

/// Rotation noise (degrees) and translation noise (% of the camera
/// distance) of the perturbed runs.
const NOISE: (f32, f32) = (3.0, 3.0);
/// Training steps of every run.
const STEPS: u32 = 200;

/// Trains on `train` (its cameras replaced by `cameras`) with or without
/// refinement; returns the mean test PSNR and, with refinement, the refined
/// cameras' error against `truth`.
fn run(
    ctx: &vknerf::vk::Context,
    train: &Dataset,
    cameras: &[Camera],
    truth: &[Camera],
    test: &Dataset,
    refine: bool,
) -> (f64, Option<vknerf::nerf::poses::PoseError>) {
    let mut data = train.clone();
    for (f, c) in data.frames.iter_mut().zip(cameras) {
        f.camera = *c;
    }
    let mut cfg = common::small_config();
    cfg.batch_samples = 1 << 14;
    if refine {
        let mut p = PoseRefineConfig::new(cameras.len() as u32);
        p.coarse_to_fine = [10, 100];
        p.decay_steps = STEPS;
        cfg.pose_refinement = Some(p);
    }
    let mut trainer = Trainer::new(ctx, &data, &cfg, 7).unwrap();
    for i in 0..STEPS {
        let st = trainer.step(i == STEPS - 1).unwrap();
        if let Some(l) = st.loss {
            assert!(l.is_finite());
        }
    }
    let mut sum = 0.0;
    for (i, frame) in test.frames.iter().enumerate() {
        let out = trainer.render(&frame.camera, [1.0; 3]).unwrap();
        sum += psnr(&out.rgb, &test.rgb_f32(i));
    }
    let err = trainer.pose_refinement().map(|p| {
        let refined = p.refined(ctx).unwrap();
        pose_error(&refined, truth, vknerf::data::scene_centre(train)).unwrap()
    });
    (sum / test.frames.len() as f64, err)
}

#[test]
fn refinement_recovers_perturbed_poses() {
    let (_dir, train, test) = common::tiny_scene("poserefine");
    let truth: Vec<Camera> = train.frames.iter().map(|f| f.camera).collect();
    let centre = vknerf::data::scene_centre(&train);
    let mut noisy = truth.clone();
    perturb_cameras(&mut noisy, NOISE.0, NOISE.1, centre, 11);
    let before = pose_error(&noisy, &truth, centre).unwrap();
    let ctx = common::context();
    {
        let (noisy_plain, _) = run(&ctx, &train, &noisy, &truth, &test, false);
        let (noisy_refined, err) = run(&ctx, &train, &noisy, &truth, &test, true);
        let err = err.unwrap();
        eprintln!(
            "noisy {noisy_plain:.2} dB, refined {noisy_refined:.2} dB; pose error given \
             {before:?}, refined {err:?}"
        );
        // The floors, from the measured run (2026-12-24, lavapipe under
        // validation: 18.25 dB noisy, 19.44 dB refined; rotation error 2.99
        // to 2.49 degrees, translation 2.96 to 2.80 %). Rotation: a tenth of
        // the error gone in STEPS steps. Translation, which trades against
        // depth along the view axis and moves slowest: smaller than given.
        // Held-out views: the refined run beats the unrefined one by 0.5 dB.
        // What refining clean poses costs is the stability bench's cell
        // (vknerf-bench stability, poses 0,0 with refinement), not a test:
        // it needs two more runs.
        assert!(
            err.rotation_degrees < 0.9 * before.rotation_degrees,
            "{err:?} vs {before:?}"
        );
        assert!(
            err.translation_percent < before.translation_percent,
            "{err:?} vs {before:?}"
        );
        assert!(
            noisy_refined > noisy_plain + 0.5,
            "{noisy_refined} vs {noisy_plain}"
        );
    }
    common::finish(ctx);
}
