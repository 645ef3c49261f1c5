//! Volume compositing (glsl/composite*.comp) against its oracle
//! (src/oracle/composite.rs), the oracle against closed forms and central
//! finite differences.

mod common;

use vknerf::compare::assert_close;
use vknerf::kernels::composite::{
    Compositor, ForwardBuffers, GradientBuffers, Loss, SampleBuffers, DEFAULT_THRESHOLD,
};
use vknerf::oracle::composite::{
    composite_backward, composite_forward, sample_alpha, CompositeGradients, CompositeOutput,
    RaySamples,
};
use vknerf::oracle::gradcheck::{assert_gradients, central_difference};
use vknerf::rng::Rng;
use vknerf::vk::{Buffer, Context};

/// Packed per-ray samples plus per-ray background and target colours.
#[derive(Debug, Clone, Default)]
struct Scene {
    rays: Vec<[u32; 2]>,
    sigma: Vec<f32>,
    rgb: Vec<f32>,
    dt: Vec<f32>,
    t: Vec<f32>,
    background: Vec<f32>,
    target: Vec<f32>,
}

impl Scene {
    fn samples(&self) -> RaySamples<'_> {
        RaySamples {
            rays: &self.rays,
            sigma: &self.sigma,
            rgb: &self.rgb,
            dt: &self.dt,
            t: &self.t,
        }
    }
}

/// Transmittance before each sample of a ray (f32, as the oracle computes it).
fn transmittances(sigma: &[f32], dt: &[f32]) -> Vec<f32> {
    let mut t = 1.0f32;
    let mut out = Vec::with_capacity(sigma.len());
    for (&s, &d) in sigma.iter().zip(dt) {
        out.push(t);
        t *= 1.0 - sample_alpha(s, d);
    }
    out
}

/// A random scene: sample counts 0..=64 (one ray in 8 empty), densities from
/// sparse (never terminates) to dense (terminates after a few samples), rays
/// packed in a shuffled order so offsets are not monotone. A ray is redrawn
/// while any transmittance it reaches lies within relative `margin` of the
/// threshold, so rounding differences (exp() on the device, or a finite-
/// difference probe) cannot move its termination point.
fn random_scene(rng: &mut Rng, n_rays: usize, max_count: u32, margin: f32) -> Scene {
    struct Ray {
        sigma: Vec<f32>,
        rgb: Vec<f32>,
        dt: Vec<f32>,
        t: Vec<f32>,
    }
    let mut per_ray = Vec::with_capacity(n_rays);
    for _ in 0..n_rays {
        let count = if rng.below(8) == 0 {
            0
        } else {
            rng.below(max_count + 1) as usize
        };
        let max_sigma = [1.0, 20.0, 200.0][rng.below(3) as usize];
        let ray = loop {
            let sigma = rng.vec(count, 0.0, max_sigma);
            let dt = rng.vec(count, 0.01, 0.05);
            let near = rng.range(0.5, 2.0);
            let mut t = Vec::with_capacity(count);
            let mut at = near;
            for &d in &dt {
                t.push(at + 0.5 * d);
                at += d;
            }
            let tie = transmittances(&sigma, &dt)
                .iter()
                .any(|&tr| (tr - DEFAULT_THRESHOLD).abs() <= margin * DEFAULT_THRESHOLD);
            if !tie {
                break Ray {
                    sigma,
                    rgb: rng.vec(3 * count, 0.0, 1.0),
                    dt,
                    t,
                };
            }
        };
        per_ray.push(ray);
    }
    // Lay the rays out in a random order.
    let mut order: Vec<usize> = (0..n_rays).collect();
    for i in (1..n_rays).rev() {
        order.swap(i, rng.below(i as u32 + 1) as usize);
    }
    let mut scene = Scene {
        rays: vec![[0, 0]; n_rays],
        background: rng.vec(3 * n_rays, 0.0, 1.0),
        target: rng.vec(3 * n_rays, 0.0, 1.0),
        ..Scene::default()
    };
    for &r in &order {
        let ray = &per_ray[r];
        scene.rays[r] = [scene.sigma.len() as u32, ray.sigma.len() as u32];
        scene.sigma.extend(&ray.sigma);
        scene.rgb.extend(&ray.rgb);
        scene.dt.extend(&ray.dt);
        scene.t.extend(&ray.t);
    }
    scene
}

/// Device copies of a scene's inputs and the outputs of both passes; outputs
/// start as NaN (f32) or 0xFFFFFFFF (u32) so anything unwritten is caught.
struct DeviceScene {
    rays: Buffer,
    sigma: Buffer,
    rgb: Buffer,
    dt: Buffer,
    t: Buffer,
    background: Buffer,
    target: Buffer,
    color: Buffer,
    opacity: Buffer,
    depth: Buffer,
    used: Buffer,
    d_sigma: Buffer,
    d_rgb: Buffer,
    loss: Buffer,
}

impl DeviceScene {
    fn new(ctx: &Context, s: &Scene) -> Self {
        let n = s.rays.len();
        let ns = s.sigma.len();
        let nan = |len: usize| vec![f32::NAN; len];
        DeviceScene {
            rays: ctx.buffer_from("rays", &s.rays).unwrap(),
            sigma: ctx.buffer_from("sigma", &s.sigma).unwrap(),
            rgb: ctx.buffer_from("rgb", &s.rgb).unwrap(),
            dt: ctx.buffer_from("dt", &s.dt).unwrap(),
            t: ctx.buffer_from("t", &s.t).unwrap(),
            background: ctx.buffer_from("background", &s.background).unwrap(),
            target: ctx.buffer_from("target", &s.target).unwrap(),
            color: ctx.buffer_from("color", &nan(3 * n)).unwrap(),
            opacity: ctx.buffer_from("opacity", &nan(n)).unwrap(),
            depth: ctx.buffer_from("depth", &nan(n)).unwrap(),
            used: ctx.buffer_from("samples_used", &vec![u32::MAX; n]).unwrap(),
            d_sigma: ctx.buffer_from("d_sigma", &nan(ns)).unwrap(),
            d_rgb: ctx.buffer_from("d_rgb", &nan(3 * ns)).unwrap(),
            loss: ctx.buffer_from("loss", &nan(n)).unwrap(),
        }
    }

    fn samples(&self) -> SampleBuffers<'_> {
        SampleBuffers {
            rays: &self.rays,
            sigma: &self.sigma,
            rgb: &self.rgb,
            dt: &self.dt,
            t: &self.t,
        }
    }

    fn forward(&self) -> ForwardBuffers<'_> {
        ForwardBuffers {
            color: &self.color,
            opacity: &self.opacity,
            depth: &self.depth,
            samples_used: &self.used,
        }
    }

    fn grads(&self) -> GradientBuffers<'_> {
        GradientBuffers {
            d_sigma: &self.d_sigma,
            d_rgb: &self.d_rgb,
            loss: &self.loss,
        }
    }

    fn download_forward(&self, ctx: &Context) -> CompositeOutput {
        CompositeOutput {
            color: ctx.download(&self.color).unwrap(),
            opacity: ctx.download(&self.opacity).unwrap(),
            depth: ctx.download(&self.depth).unwrap(),
            samples_used: ctx.download(&self.used).unwrap(),
        }
    }

    fn download_grads(&self, ctx: &Context) -> CompositeGradients {
        CompositeGradients {
            d_sigma: ctx.download(&self.d_sigma).unwrap(),
            d_rgb: ctx.download(&self.d_rgb).unwrap(),
            loss: ctx.download(&self.loss).unwrap(),
        }
    }
}

const SIZES: [usize; 4] = [1, 37, 1000, 20_001];

/// Forward against the oracle. The kernel performs the oracle's operations in
/// the oracle's order; the only difference is exp(): llvmpipe's exp2-based
/// polynomial against Rust's libm, a few ulps apart (Vulkan allows
/// 3 + 2|x| ulps). Its effect on T, w and C stays within relative 1e-5 of each
/// output's magnitude. Termination points agree exactly (the scenes avoid
/// transmittances within 1e-3 of the threshold).
#[test]
fn forward_matches_oracle() {
    let ctx = common::context();
    let comp = Compositor::new(&ctx, DEFAULT_THRESHOLD).unwrap();
    let mut rng = Rng::new(31);
    for &n in &SIZES {
        let scene = random_scene(&mut rng, n, 64, 1e-3);
        let dev = DeviceScene::new(&ctx, &scene);
        let mut rec = ctx.recorder();
        comp.record_forward(
            &mut rec,
            &dev.samples(),
            &dev.background,
            &dev.forward(),
            n as u32,
        )
        .unwrap();
        ctx.submit(rec).unwrap();
        let got = dev.download_forward(&ctx);
        let want = composite_forward(&scene.samples(), &scene.background, DEFAULT_THRESHOLD);
        if n >= 1000 {
            let terminated = (0..n)
                .filter(|&r| want.samples_used[r] < scene.rays[r][1])
                .count();
            let empty = scene.rays.iter().filter(|r| r[1] == 0).count();
            assert!(
                terminated > n / 10,
                "only {terminated} rays terminate early"
            );
            assert!(empty > 0, "no empty rays");
        }
        assert_eq!(got.samples_used, want.samples_used, "n {n}: samples_used");
        assert_close(&format!("n {n}: color"), &got.color, &want.color, 0.0, 1e-5);
        assert_close(
            &format!("n {n}: opacity"),
            &got.opacity,
            &want.opacity,
            0.0,
            1e-5,
        );
        assert_close(&format!("n {n}: depth"), &got.depth, &want.depth, 0.0, 1e-5);
        drop(dev);
    }
    drop(comp);
    common::finish(ctx);
}

/// Forward then the fused backward in one submission, both losses, against the
/// oracle chain (oracle forward -> oracle backward). The loss and d_rgb
/// (products of the forward's values) agree to relative 1e-5 of their
/// magnitude. d_sigma is looser, relative 3e-5: it is
/// dt * dot(g, T_{i+1} c_i - (C - A_i)), a difference of nearly equal terms,
/// so exp()'s few-ulp differences in T and w (and the absolute rounding of
/// C - A_i) are amplified relative to the result (measured on lavapipe: up to
/// 4.8e-6).
#[test]
fn backward_matches_oracle_both_losses() {
    let ctx = common::context();
    let comp = Compositor::new(&ctx, DEFAULT_THRESHOLD).unwrap();
    let mut rng = Rng::new(32);
    for &n in &SIZES {
        let scene = random_scene(&mut rng, n, 64, 1e-3);
        let want_fwd = composite_forward(&scene.samples(), &scene.background, DEFAULT_THRESHOLD);
        for loss in [Loss::L2, Loss::Huber { delta: 0.1 }] {
            let dev = DeviceScene::new(&ctx, &scene);
            let scale = 1.0 / n as f32;
            let mut rec = ctx.recorder();
            comp.record_forward(
                &mut rec,
                &dev.samples(),
                &dev.background,
                &dev.forward(),
                n as u32,
            )
            .unwrap();
            comp.record_backward(
                &mut rec,
                &dev.samples(),
                &dev.target,
                &dev.forward(),
                loss,
                scale,
                &dev.grads(),
                n as u32,
            )
            .unwrap();
            ctx.submit(rec).unwrap();
            let got = dev.download_grads(&ctx);
            let want = composite_backward(&scene.samples(), &scene.target, &want_fwd, loss, scale);
            let what = format!("n {n}, {loss:?}");
            assert_close(&format!("{what}: loss"), &got.loss, &want.loss, 0.0, 1e-5);
            assert_close(
                &format!("{what}: d_sigma"),
                &got.d_sigma,
                &want.d_sigma,
                0.0,
                3e-5,
            );
            assert_close(
                &format!("{what}: d_rgb"),
                &got.d_rgb,
                &want.d_rgb,
                0.0,
                1e-5,
            );
            // Samples after termination get exactly zero.
            for (r, &[off, count]) in scene.rays.iter().enumerate() {
                for s in (off + want_fwd.samples_used[r])..(off + count) {
                    let s = s as usize;
                    assert_eq!(got.d_sigma[s], 0.0, "{what}: d_sigma after termination");
                    assert_eq!(&got.d_rgb[3 * s..3 * s + 3], &[0.0; 3]);
                }
            }
            drop(dev);
        }
    }
    drop(comp);
    common::finish(ctx);
}

/// Closed forms, on the device and in the oracle: one sample gives
/// C = alpha c + (1 - alpha) bg, opacity alpha, depth alpha t; two samples
/// C = a1 c1 + (1 - a1) a2 c2 + (1 - a1)(1 - a2) bg; an opaque first sample
/// terminates the ray after one sample; an empty ray shows the background.
/// Each closed form is evaluated in f64 (tolerance 1e-6 absolute: a handful
/// of f32 operations on values <= 1).
#[test]
fn forward_matches_closed_forms() {
    let ctx = common::context();
    let comp = Compositor::new(&ctx, DEFAULT_THRESHOLD).unwrap();
    let (s1, dt1, t1) = (3.0f32, 0.1f32, 1.5f32);
    let (s2, dt2, t2) = (7.0f32, 0.05f32, 1.6f32);
    let c1 = [0.9f32, 0.2, 0.4];
    let c2 = [0.1f32, 0.8, 0.3];
    let bg = [0.25f32, 0.5, 0.75];
    let scene = Scene {
        // Ray 0: sample 0; ray 1: samples 1, 2; ray 2: opaque sample 3, then 4..7;
        // ray 3: empty.
        rays: vec![[0, 1], [1, 2], [3, 5], [8, 0]],
        sigma: vec![s1, s1, s2, 1e4, 1.0, 1.0, 1.0, 1.0],
        rgb: [c1, c1, c2, c2, c1, c1, c1, c1].concat(),
        dt: vec![dt1, dt1, dt2, dt1, dt1, dt1, dt1, dt1],
        t: vec![t1, t1, t2, t1, t2, t2, t2, t2],
        background: [bg, bg, bg, bg].concat(),
        target: vec![0.0; 12],
    };
    let a1 = 1.0 - (-(s1 as f64) * dt1 as f64).exp();
    let a2 = 1.0 - (-(s2 as f64) * dt2 as f64).exp();
    let mut color = Vec::new();
    for k in 0..3 {
        color.push(a1 * c1[k] as f64 + (1.0 - a1) * bg[k] as f64);
    }
    for k in 0..3 {
        color.push(
            a1 * c1[k] as f64
                + (1.0 - a1) * a2 * c2[k] as f64
                + (1.0 - a1) * (1.0 - a2) * bg[k] as f64,
        );
    }
    color.extend(c2.iter().map(|&c| c as f64)); // alpha = 1 - exp(-1000) = 1
    color.extend(bg.iter().map(|&c| c as f64));
    let opacity = [a1, a1 + (1.0 - a1) * a2, 1.0, 0.0];
    let depth = [
        a1 * t1 as f64,
        a1 * t1 as f64 + (1.0 - a1) * a2 * t2 as f64,
        t1 as f64,
        0.0,
    ];
    let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let want = CompositeOutput {
        color: f32s(&color),
        opacity: f32s(&opacity),
        depth: f32s(&depth),
        samples_used: vec![1, 2, 1, 0],
    };

    let oracle = composite_forward(&scene.samples(), &scene.background, DEFAULT_THRESHOLD);
    let dev = DeviceScene::new(&ctx, &scene);
    let mut rec = ctx.recorder();
    comp.record_forward(&mut rec, &dev.samples(), &dev.background, &dev.forward(), 4)
        .unwrap();
    ctx.submit(rec).unwrap();
    let device = dev.download_forward(&ctx);
    for (who, got) in [("oracle", &oracle), ("device", &device)] {
        assert_eq!(got.samples_used, want.samples_used, "{who}: samples_used");
        assert_close(&format!("{who}: color"), &got.color, &want.color, 1e-6, 0.0);
        assert_close(
            &format!("{who}: opacity"),
            &got.opacity,
            &want.opacity,
            1e-6,
            0.0,
        );
        assert_close(&format!("{who}: depth"), &got.depth, &want.depth, 1e-6, 0.0);
    }
    drop((dev, comp));
    common::finish(ctx);
}

/// Invalid arguments are refused before anything is recorded.
#[test]
fn refuses_bad_arguments() {
    let ctx = common::context();
    assert!(Compositor::new(&ctx, -1.0).is_err());
    let comp = Compositor::new(&ctx, 0.0).unwrap();
    let mut rng = Rng::new(33);
    let scene = random_scene(&mut rng, 10, 8, 0.0);
    let dev = DeviceScene::new(&ctx, &scene);
    let mut rec = ctx.recorder();
    // 11 rays, buffers for 10.
    assert!(comp
        .record_forward(
            &mut rec,
            &dev.samples(),
            &dev.background,
            &dev.forward(),
            11
        )
        .is_err());
    assert!(comp
        .record_backward(
            &mut rec,
            &dev.samples(),
            &dev.target,
            &dev.forward(),
            Loss::Huber { delta: 0.0 },
            1.0,
            &dev.grads(),
            10,
        )
        .is_err());
    // Zero rays record nothing.
    comp.record_forward(&mut rec, &dev.samples(), &dev.background, &dev.forward(), 0)
        .unwrap();
    assert_eq!(rec.barrier_count(), 0);
    drop(rec);
    drop((dev, comp));
    common::finish(ctx);
}

/// Finite-difference scene: small, every ray's transmittances at least 5%
/// (relative) away from the threshold, so no probe moves a termination point
/// (checked in the probe), and targets set from the colour so that every
/// residual is at least `0.5 delta` away from the Huber kink (also checked).
fn gradcheck_scene(rng: &mut Rng, loss: Loss) -> (Scene, CompositeOutput) {
    let mut scene = random_scene(rng, 8, 12, 5e-2);
    let fwd = composite_forward(&scene.samples(), &scene.background, DEFAULT_THRESHOLD);
    let delta = match loss {
        Loss::Huber { delta } => delta,
        Loss::L2 => 0.2,
    };
    for (i, target) in scene.target.iter_mut().enumerate() {
        let magnitude = if rng.below(2) == 0 {
            rng.range(0.0, 0.5) * delta
        } else {
            rng.range(1.5, 3.0) * delta
        };
        let sign = if rng.below(2) == 0 { 1.0 } else { -1.0 };
        *target = fwd.color[i] - sign * magnitude;
    }
    (scene, fwd)
}

fn total_loss(scene: &Scene, fwd: &CompositeOutput, loss: Loss, scale: f32) -> f64 {
    fwd.color
        .iter()
        .zip(&scene.target)
        .map(|(&c, &t)| (scale * loss.value(c - t)) as f64)
        .sum()
}

/// The oracle's d_sigma and d_rgb against central differences of the oracle's
/// forward plus loss, for L2 and Huber, on scenes where rays terminate early
/// and where they do not. Step 1e-2 on sigma (|sigma dt| changes by <= 5e-4;
/// the truncation error is below 1e-8) and on rgb (the loss is piecewise
/// quadratic in rgb: exact up to rounding). f32 rounding of the loss, about
/// 1e-7, divided by the 2e-2 step, gives about 5e-6: the tolerance is 1e-3 of
/// the largest gradient, or 1e-5 absolute.
#[test]
fn oracle_backward_matches_finite_differences() {
    let mut rng = Rng::new(34);
    let scale = 0.5f32;
    for loss in [Loss::L2, Loss::Huber { delta: 0.1 }] {
        let mut saw_termination = false;
        for round in 0..6 {
            let (scene, fwd) = gradcheck_scene(&mut rng, loss);
            saw_termination |=
                (0..scene.rays.len()).any(|r| fwd.samples_used[r] < scene.rays[r][1]);
            let grads = composite_backward(&scene.samples(), &scene.target, &fwd, loss, scale);
            let huber_side = |f: &CompositeOutput| -> Vec<bool> {
                match loss {
                    Loss::Huber { delta } => f
                        .color
                        .iter()
                        .zip(&scene.target)
                        .map(|(&c, &t)| (c - t).abs() <= delta)
                        .collect(),
                    Loss::L2 => Vec::new(),
                }
            };
            let base_side = huber_side(&fwd);
            let probe = |s: &Scene| -> f64 {
                let f = composite_forward(&s.samples(), &s.background, DEFAULT_THRESHOLD);
                assert_eq!(
                    f.samples_used, fwd.samples_used,
                    "a probe moved a termination point"
                );
                assert_eq!(huber_side(&f), base_side, "a probe crossed the Huber kink");
                total_loss(s, &f, loss, scale)
            };
            let what = format!("{loss:?} round {round}");

            let all: Vec<usize> = (0..scene.sigma.len()).collect();
            let numeric = central_difference(&scene.sigma, &all, 1e-2, |x| {
                let mut s = scene.clone();
                s.sigma = x.to_vec();
                probe(&s)
            });
            assert_gradients(
                &format!("{what}: d_sigma"),
                &grads.d_sigma,
                &numeric,
                1e-5,
                1e-3,
            );

            let all: Vec<usize> = (0..scene.rgb.len()).collect();
            let numeric = central_difference(&scene.rgb, &all, 1e-2, |x| {
                let mut s = scene.clone();
                s.rgb = x.to_vec();
                probe(&s)
            });
            assert_gradients(
                &format!("{what}: d_rgb"),
                &grads.d_rgb,
                &numeric,
                1e-5,
                1e-3,
            );

            // The loss the backward reports is the loss the probe differentiates.
            let reported: f64 = grads.loss.iter().map(|&l| l as f64).sum();
            let direct = total_loss(&scene, &fwd, loss, scale);
            assert!((reported - direct).abs() <= 1e-5 * direct.abs().max(1.0));
        }
        assert!(
            saw_termination,
            "{loss:?}: no finite-difference scene terminates early"
        );
    }
}
