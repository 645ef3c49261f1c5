//! Volume compositing (glsl/composite*.comp) against its oracle
//! (src/oracle/composite.rs), the oracle against closed forms and central
//! finite differences.

use crate::common;

use vknerf::compare::assert_close;
use vknerf::kernels::composite::{
    Compositor, DistortionLoss, ForwardBuffers, GradientBuffers, Loss, SampleBuffers,
    DEFAULT_THRESHOLD,
};
use vknerf::oracle::composite::{
    composite_backward, composite_backward_with, composite_forward, distortion_loss, sample_alpha,
    CompositeGradients, CompositeOutput, RaySamples,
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
            let trs = transmittances(&sigma, &dt);
            let tie = trs
                .iter()
                .any(|&tr| (tr - DEFAULT_THRESHOLD).abs() <= margin * DEFAULT_THRESHOLD);
            // Nor may the accumulated weight (1 - T after each sample) come
            // within 1e-4 of 0.5, where the median depth is decided.
            let final_t = trs.last().map_or(1.0, |&tr| {
                tr * (1.0 - sample_alpha(sigma[count - 1], dt[count - 1]))
            });
            let median_tie = trs
                .iter()
                .skip(1)
                .chain(std::iter::once(&final_t))
                .any(|&tr| (0.5 - tr).abs() <= 1e-4);
            let tie = tie || median_tie;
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
    median: Buffer,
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
            median: ctx.buffer_from("median_depth", &nan(n)).unwrap(),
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

    /// Runs the median variant of the forward over `n` rays and downloads
    /// every output.
    fn forward_median(&self, ctx: &Context, comp: &Compositor, n: u32) -> CompositeOutput {
        let mut rec = ctx.recorder();
        comp.record_forward_median(
            &mut rec,
            &self.samples(),
            &self.background,
            &self.forward(),
            &self.median,
            n,
        )
        .unwrap();
        ctx.submit(rec).unwrap();
        self.download_forward(ctx)
    }

    fn download_forward(&self, ctx: &Context) -> CompositeOutput {
        CompositeOutput {
            color: ctx.download(&self.color).unwrap(),
            opacity: ctx.download(&self.opacity).unwrap(),
            depth: ctx.download(&self.depth).unwrap(),
            samples_used: ctx.download(&self.used).unwrap(),
            median_depth: ctx.download(&self.median).unwrap(),
        }
    }

    fn download_grads(&self, ctx: &Context) -> CompositeGradients {
        CompositeGradients {
            d_sigma: ctx.download(&self.d_sigma).unwrap(),
            d_rgb: ctx.download(&self.d_rgb).unwrap(),
            loss: ctx.download(&self.loss).unwrap(),
        }
    }

    /// `comp`'s forward then backward over the scene's `n` rays, in one
    /// submission; the gradients.
    fn forward_backward(
        &self,
        ctx: &Context,
        comp: &Compositor,
        loss: Loss,
        scale: f32,
        n: usize,
    ) -> CompositeGradients {
        let mut rec = ctx.recorder();
        comp.record_forward(
            &mut rec,
            &self.samples(),
            &self.background,
            &self.forward(),
            n as u32,
        )
        .unwrap();
        comp.record_backward(
            &mut rec,
            &self.samples(),
            &self.target,
            &self.forward(),
            loss,
            scale,
            &self.grads(),
            n as u32,
        )
        .unwrap();
        ctx.submit(rec).unwrap();
        self.download_grads(ctx)
    }
}

/// Central differences (step 1e-2) of `probe` in every density of `scene`.
fn sigma_difference(scene: &Scene, probe: &dyn Fn(&Scene) -> f64) -> Vec<f64> {
    let all: Vec<usize> = (0..scene.sigma.len()).collect();
    central_difference(&scene.sigma, &all, 1e-2, |x| {
        let mut s = scene.clone();
        s.sigma = x.to_vec();
        probe(&s)
    })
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
        // The plain kernel first (its median buffer stays NaN), then the
        // median variant over the same outputs: both must give the same
        // colour, opacity, depth and sample counts, bit for bit (one body).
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
        let plain = dev.download_forward(&ctx);
        assert!(plain.median_depth.iter().all(|m| m.is_nan()));
        let got = dev.forward_median(&ctx, &comp, n as u32);
        assert_eq!(plain.color, got.color, "n {n}: the variants differ");
        assert_eq!(plain.depth, got.depth, "n {n}: the variants differ");
        assert_eq!(plain.opacity, got.opacity, "n {n}: the variants differ");
        assert_eq!(plain.samples_used, got.samples_used);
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
        // The median is a sample's t, copied: exact once the crossing sample
        // agrees (the scenes keep the accumulated weight 1e-4 from 0.5).
        assert_eq!(got.median_depth, want.median_depth, "n {n}: median_depth");
        if n >= 1000 {
            let found = want.median_depth.iter().filter(|&&m| m > 0.0).count();
            assert!(found > n / 10 && found < n, "{found} of {n} rays reach 0.5");
        }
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
            let got = dev.forward_backward(&ctx, &comp, loss, scale, n);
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
        // Ray 0: a1 = 0.26 < 0.5; ray 1: a1 + (1 - a1) a2 = 0.48 < 0.5;
        // ray 2: the opaque first sample; ray 3: empty.
        median_depth: vec![0.0, 0.0, t1, 0.0],
    };
    assert!(opacity[1] < 0.5 && opacity[0] < 0.5);

    let oracle = composite_forward(&scene.samples(), &scene.background, DEFAULT_THRESHOLD);
    let dev = DeviceScene::new(&ctx, &scene);
    let device = dev.forward_median(&ctx, &comp, 4);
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
        assert_eq!(got.median_depth, want.median_depth, "{who}: median_depth");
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

            let numeric = sigma_difference(&scene, &probe);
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

/// Compositing in rounds (glsl/composite_round.comp, the renderer's): each
/// ray's samples handed over in rounds of growing length give, round by
/// round, the oracle's `composite_round`, and over all rounds exactly
/// `composite_forward`'s colour, opacity, depth, median depth and samples
/// used. Terminated rays end their march (t_state = -1), the others keep it.
/// Same tolerances as the forward test: same operations in the same order,
/// the device's exp() a few ulps off.
#[test]
fn compositing_in_rounds_matches_the_oracle_and_the_one_pass_forward() {
    use vknerf::kernels::composite::{CompositeRound, ROUND_STATE};
    use vknerf::oracle::composite::{composite_round, RayState};
    let ctx = common::context();
    let mut rng = Rng::new(41);
    let scene = random_scene(&mut rng, 1000, 64, 1e-3);
    let n = scene.rays.len();
    let round = CompositeRound::new(&ctx, DEFAULT_THRESHOLD).unwrap();
    let up = |name: &str, v: &[f32]| ctx.buffer_from(name, v).unwrap();
    let (sigma, rgb, dt, t) = (
        up("sigma", &scene.sigma),
        up("rgb", &scene.rgb),
        up("dt", &scene.dt),
        up("t", &scene.t),
    );
    let state = up("state", &CompositeRound::initial_state(n));
    let t_state = up("t_state", &vec![0.5f32; n]);
    let mut want_state = CompositeRound::initial_state(n);
    let mut want_t = vec![0.5f32; n];
    let mut done = vec![0u32; n];
    for k in 0..8 {
        let len = 3u32 << k;
        let rays: Vec<[u32; 2]> = scene
            .rays
            .iter()
            .zip(&done)
            .map(|(&[o, c], &d)| [o + d, len.min(c - d)])
            .collect();
        let rays_buf = ctx.buffer_from("rays", &rays).unwrap();
        let samples = SampleBuffers {
            rays: &rays_buf,
            sigma: &sigma,
            rgb: &rgb,
            dt: &dt,
            t: &t,
        };
        let mut rec = ctx.recorder();
        round
            .record(&mut rec, &samples, &state, &t_state, n as u32)
            .unwrap();
        ctx.submit(rec).unwrap();
        let rs = RaySamples {
            rays: &rays,
            ..scene.samples()
        };
        composite_round(&rs, &mut want_state, &mut want_t, DEFAULT_THRESHOLD);
        let got: Vec<f32> = ctx.download(&state).unwrap();
        assert_close(&format!("round {k}: state"), &got, &want_state, 1e-5, 1e-5);
        let got_t: Vec<f32> = ctx.download(&t_state).unwrap();
        assert_eq!(got_t, want_t, "round {k}: t_state");
        for (d, r) in done.iter_mut().zip(&rays) {
            *d += r[1];
        }
    }
    assert!(done.iter().zip(&scene.rays).all(|(&d, r)| d == r[1]));
    let want = composite_forward(&scene.samples(), &scene.background, DEFAULT_THRESHOLD);
    let got: Vec<f32> = ctx.download(&state).unwrap();
    let got_t: Vec<f32> = ctx.download(&t_state).unwrap();
    let mut color = Vec::new();
    for (r, v) in got.chunks_exact(ROUND_STATE).enumerate() {
        let st = RayState::from_floats(v);
        for c in 0..3 {
            color.push(st.color[c] + st.transmittance * scene.background[3 * r + c]);
        }
        assert_eq!(st.samples, want.samples_used[r], "ray {r}: samples used");
        assert!((st.median - want.median_depth[r]).abs() <= 1e-5 * want.median_depth[r].abs());
        let terminated = st.transmittance < DEFAULT_THRESHOLD;
        assert_eq!(
            got_t[r] == -1.0,
            terminated,
            "ray {r}: t_state {}",
            got_t[r]
        );
    }
    assert_close("rounds: color", &color, &want.color, 1e-5, 1e-5);
    let terminated = want_t.iter().filter(|&&v| v == -1.0).count();
    assert!(
        terminated > n / 10 && terminated < n,
        "{terminated} of {n} rays terminated"
    );
    drop((sigma, rgb, dt, t, state, t_state, round));
    common::finish(ctx);
}

/// A distortion loss with weight 0.5 (far above training's, so that it
/// dominates the gradient) and scale 1.5.
const DISTORTION: DistortionLoss = DistortionLoss {
    weight: 0.5,
    scale: 1.5,
};

/// The fused backward with Mip-NeRF 360's distortion loss, against the
/// oracle: d_rgb is untouched by it (relative 1e-5, as without it); d_sigma
/// carries both gradients, relative 1e-4 of its largest magnitude (the
/// distortion part sums O(n) products of weights in three passes, so
/// exp()'s few-ulp differences in the weights add up along a ray of up to 64
/// samples). A zero weight gives exactly the gradient without the loss.
#[test]
fn backward_with_distortion_matches_oracle() {
    let ctx = common::context();
    let plain = Compositor::new(&ctx, DEFAULT_THRESHOLD).unwrap();
    let comp = Compositor::new(&ctx, DEFAULT_THRESHOLD)
        .unwrap()
        .with_distortion(Some(DISTORTION))
        .unwrap();
    let zero = Compositor::new(&ctx, DEFAULT_THRESHOLD)
        .unwrap()
        .with_distortion(Some(DistortionLoss {
            weight: 0.0,
            scale: 1.0,
        }))
        .unwrap();
    let mut rng = Rng::new(36);
    let loss = Loss::Huber { delta: 0.1 };
    for &n in &SIZES {
        let scene = random_scene(&mut rng, n, 64, 1e-3);
        let want_fwd = composite_forward(&scene.samples(), &scene.background, DEFAULT_THRESHOLD);
        let scale = 1.0 / n as f32;
        let run = |c: &Compositor| {
            DeviceScene::new(&ctx, &scene).forward_backward(&ctx, c, loss, scale, n)
        };
        let got = run(&comp);
        let want = composite_backward_with(
            &scene.samples(),
            &scene.target,
            &want_fwd,
            loss,
            scale,
            Some(DISTORTION),
        );
        let what = format!("n {n}, distortion");
        assert_close(
            &format!("{what}: d_sigma"),
            &got.d_sigma,
            &want.d_sigma,
            0.0,
            1e-4,
        );
        assert_close(
            &format!("{what}: d_rgb"),
            &got.d_rgb,
            &want.d_rgb,
            0.0,
            1e-5,
        );
        // It changes the gradient where rays have several weighted samples.
        let plain_want =
            composite_backward(&scene.samples(), &scene.target, &want_fwd, loss, scale);
        if n >= 1000 {
            let moved = want
                .d_sigma
                .iter()
                .zip(&plain_want.d_sigma)
                .filter(|(a, b)| (*a - *b).abs() > 1e-3 * b.abs().max(1e-6))
                .count();
            assert!(moved > want.d_sigma.len() / 4, "{moved} gradients moved");
        }
        let (got_plain, got_zero) = (run(&plain), run(&zero));
        assert_eq!(got_zero.d_sigma, got_plain.d_sigma, "weight 0");
        assert_eq!(got_zero.d_rgb, got_plain.d_rgb, "weight 0");
    }
    drop((plain, comp, zero));
    common::finish(ctx);
}

/// The oracle's distortion gradient against central differences of
/// `distortion_loss` (plus the photometric loss) on sigma, on scenes that
/// terminate and that do not. Step 1e-2, tolerance as for the photometric
/// gradient (1e-3 of the largest gradient, or 1e-5 absolute).
#[test]
fn oracle_distortion_gradient_matches_finite_differences() {
    let mut rng = Rng::new(37);
    let scale = 0.5f32;
    let loss = Loss::L2;
    for round in 0..6 {
        let (scene, fwd) = gradcheck_scene(&mut rng, loss);
        let grads = composite_backward_with(
            &scene.samples(),
            &scene.target,
            &fwd,
            loss,
            scale,
            Some(DISTORTION),
        );
        let probe = |s: &Scene| -> f64 {
            let f = composite_forward(&s.samples(), &s.background, DEFAULT_THRESHOLD);
            assert_eq!(
                f.samples_used, fwd.samples_used,
                "a probe moved a termination point"
            );
            let d: f64 = distortion_loss(&s.samples(), &f, &DISTORTION, scale)
                .iter()
                .map(|&x| x as f64)
                .sum();
            total_loss(s, &f, loss, scale) + d
        };
        let numeric = sigma_difference(&scene, &probe);
        assert_gradients(
            &format!("round {round}: d_sigma with distortion"),
            &grads.d_sigma,
            &numeric,
            1e-5,
            1e-3,
        );
        // The loss is not zero on these scenes (the check has teeth).
        let d: f32 = distortion_loss(&scene.samples(), &fwd, &DISTORTION, scale)
            .iter()
            .sum();
        assert!(d > 1e-4, "round {round}: distortion {d}");
    }
}
