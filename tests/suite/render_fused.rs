//! The fused per-ray renderer (`render_fused`, generated around
//! glsl/common/render_fused.glsl) against its oracle (src/oracle/render_fused.rs:
//! the march, field and composite oracles chained), and against the trainer's
//! staged path.
//!
//! Tolerances. The march is the oracle's f32 arithmetic exactly (see
//! tests/suite/march.rs), so both visit the same samples. The field differs by
//! rounding only: the same sums in the same order, but the device's `exp`
//! (density, sigmoid) is not correctly rounded (a few ulps), so colours,
//! opacities and depths agree to 1e-4 (absolute; depth relative to the ray's
//! extent). Early termination and the median depth depend on a running sum
//! crossing a threshold, which a rounding difference can move by one sample
//! on a ray that sits on the edge: at most 1 % of the rays may differ there,
//! and then by one sample (samples used) or by one step (median depth).
//! A wrong kernel (a swapped weight, a missed level, a sample skipped) moves
//! colours by far more than 1e-4 on most rays.

use crate::common;

use vknerf::compare::assert_close;
use vknerf::data::Aabb;
use vknerf::kernels::march::{MarchParams, RayBuffers};
use vknerf::kernels::render_fused::{FieldBuffers, FusedFootprint, FusedRenderer, RenderBuffers};
use vknerf::kernels::sample_footprint::grid_units_per_world;
use vknerf::nerf::config::ModelConfig;
use vknerf::oracle::hash_encode::HashGridConfig;
use vknerf::oracle::mlp::{MlpConfig, OutputActivation};
use vknerf::oracle::occupancy::{hash3, unit_float, GridLayout};
use vknerf::oracle::render_fused::{
    render_fused, render_fused_footprint, FieldParams, RenderOutput,
};
use vknerf::rng::Rng;
use vknerf::vk::Context;

/// A model small enough to compile in seconds on lavapipe: 4 levels, SH
/// degree 2, 16-wide networks, an 8-wide density output, `colour_layers`
/// hidden layers in the colour network.
fn small_model(colour_layers: u32) -> ModelConfig {
    let mut cfg = ModelConfig::instant_ngp(64);
    cfg.encoding = HashGridConfig::from_max_resolution(4, 2, 12, 4, 48);
    cfg.network = MlpConfig::new(8, 16, 1, 8, OutputActivation::None);
    cfg.dir_encoding.degree = 2;
    cfg.rgb_network = MlpConfig::new(4 + 8, 16, colour_layers, 3, OutputActivation::Sigmoid);
    cfg
}

struct Params {
    table: Vec<f32>,
    density: Vec<f32>,
    color: Vec<f32>,
}

/// Parameters that make a field worth rendering: table features of order 1
/// and density weights scaled so the logits spread over a few units (opaque
/// and transparent regions, rays that terminate early and rays that pass).
fn params(cfg: &ModelConfig, seed: u64) -> Params {
    let mut rng = Rng::new(seed);
    let table = rng.vec(cfg.encoding.n_params(), -1.0, 1.0);
    let density = cfg
        .network
        .init_params(&mut rng)
        .into_iter()
        .map(|w| 4.0 * w)
        .collect();
    let color = cfg.rgb_network.init_params(&mut rng);
    Params {
        table,
        density,
        color,
    }
}

fn random_bitfield(layout: &GridLayout, seed: u32, p: f32) -> Vec<u32> {
    let mut bits = vec![0u32; layout.words() as usize];
    for i in 0..layout.cells() {
        let on = unit_float(hash3(seed, i, 7)) < p;
        bits[(i / 32) as usize] |= (on as u32) << (i % 32);
    }
    bits
}

/// Rays from a sphere around the box towards random points of it, and a few
/// that miss.
fn rays(rng: &mut Rng, n: usize, aabb: &Aabb) -> (Vec<f32>, Vec<f32>) {
    let (c, size) = (aabb.center(), aabb.size());
    let (mut origins, mut dirs) = (Vec::new(), Vec::new());
    for i in 0..n {
        let u = rng.unit_vectors(1);
        let o = c + 1.5 * size.length() * glam::Vec3::new(u[0], u[1], u[2]);
        let target = c + size
            * glam::Vec3::new(
                rng.range(-0.5, 0.5),
                rng.range(-0.5, 0.5),
                rng.range(-0.5, 0.5),
            );
        let d = if i % 11 == 5 {
            (o - c).normalize()
        } else {
            (target - o).normalize()
        };
        origins.extend(o.to_array());
        dirs.extend(d.to_array());
    }
    (origins, dirs)
}

#[allow(clippy::too_many_arguments)]
fn run_kernel(
    ctx: &Context,
    cfg: &ModelConfig,
    p: &Params,
    mp: &MarchParams,
    bits: &[u32],
    origins: &[f32],
    dirs: &[f32],
    bg: [f32; 3],
    threshold: f32,
) -> RenderOutput {
    run_kernel_footprint(ctx, cfg, p, mp, bits, origins, dirs, None, bg, threshold)
}

/// [`run_kernel`] with the rays' cones `radius` for a footprint-weighted grid.
#[allow(clippy::too_many_arguments)]
fn run_kernel_footprint(
    ctx: &Context,
    cfg: &ModelConfig,
    p: &Params,
    mp: &MarchParams,
    bits: &[u32],
    origins: &[f32],
    dirs: &[f32],
    radius: Option<&[f32]>,
    bg: [f32; 3],
    threshold: f32,
) -> RenderOutput {
    let n = (origins.len() / 3) as u32;
    let radius = radius.map(|r| ctx.buffer_from("radius", r).unwrap());
    let renderer = FusedRenderer::new(ctx, cfg).expect("fused renderer");
    let o = ctx.buffer_from("origins", origins).unwrap();
    let d = ctx.buffer_from("dirs", dirs).unwrap();
    let b = ctx.buffer_from("bitfield", bits).unwrap();
    let table = ctx.buffer_from("table", &p.table).unwrap();
    let dens = ctx.buffer_from("density", &p.density).unwrap();
    let col = ctx.buffer_from("color", &p.color).unwrap();
    let f = |name: &str, k: u64| ctx.create_buffer(name, 4 * k * n as u64).unwrap();
    let (color, opacity, depth, median, used) = (
        f("color", 3),
        f("opacity", 1),
        f("depth", 1),
        f("median", 1),
        f("used", 1),
    );
    let mut rec = ctx.recorder();
    renderer
        .record_footprint(
            &mut rec,
            mp,
            &RayBuffers {
                origins: &o,
                dirs: &d,
            },
            radius.as_ref().map(|radius| FusedFootprint {
                radius,
                scale: grid_units_per_world(mp),
            }),
            &b,
            &FieldBuffers {
                table: &table,
                density: &dens,
                color: &col,
            },
            &RenderBuffers {
                color: &color,
                opacity: &opacity,
                depth: &depth,
                median_depth: &median,
                samples_used: &used,
            },
            n,
            bg,
            threshold,
        )
        .unwrap();
    ctx.submit(rec).unwrap();
    RenderOutput {
        color: ctx.download(&color).unwrap(),
        opacity: ctx.download(&opacity).unwrap(),
        depth: ctx.download(&depth).unwrap(),
        median_depth: ctx.download(&median).unwrap(),
        samples_used: ctx.download(&used).unwrap(),
    }
}

fn check(got: &RenderOutput, want: &RenderOutput, extent: f32, dt_max: f32) {
    let n = want.opacity.len();
    assert_close("color", &got.color, &want.color, 1e-4, 0.0);
    assert_close("opacity", &got.opacity, &want.opacity, 1e-4, 0.0);
    assert_close("depth", &got.depth, &want.depth, 1e-4 * extent as f64, 0.0);
    let mut edge = 0;
    for r in 0..n {
        let du = got.samples_used[r].abs_diff(want.samples_used[r]);
        let dm = (got.median_depth[r] - want.median_depth[r]).abs();
        assert!(
            du <= 1 && dm <= dt_max * 1.001,
            "ray {r}: samples {} vs {}, median {} vs {}",
            got.samples_used[r],
            want.samples_used[r],
            got.median_depth[r],
            want.median_depth[r]
        );
        edge += (du != 0 || dm != 0.0) as usize;
    }
    assert!(
        edge * 100 <= n,
        "{edge} of {n} rays differ in samples used or median depth"
    );
    // The test must exercise what it checks.
    let terminated = want.samples_used.iter().filter(|&&u| u > 0).count();
    let opaque = want.opacity.iter().filter(|&&a| a > 0.99).count();
    let clear = want.opacity.iter().filter(|&&a| a < 0.5).count();
    assert!(
        terminated > n / 2 && opaque > n / 20 && clear > n / 20,
        "a degenerate test field: {terminated} rays with samples, {opaque} opaque, {clear} clear"
    );
}

#[test]
fn fused_renderer_matches_the_oracle() {
    let ctx = common::context();
    let aabb = Aabb::new(glam::Vec3::splat(-1.0), glam::Vec3::new(1.0, 1.5, 1.0));
    let mut rng = Rng::new(3);
    // 1000 rays: 16 workgroups of 64 and a partial one.
    let (origins, dirs) = rays(&mut rng, 1000, &aabb);
    let cases = [
        // Constant steps, one cascade, early termination at 1e-4.
        (
            small_model(2),
            GridLayout::new(16, 1).unwrap(),
            0.0,
            1024,
            1e-4,
        ),
        // Cone steps, two cascades, a sample cap and an earlier termination.
        (
            small_model(1),
            GridLayout::new(16, 2).unwrap(),
            1.0 / 64.0,
            96,
            1e-2,
        ),
    ];
    for (i, (cfg, layout, cone, cap, threshold)) in cases.into_iter().enumerate() {
        let p = params(&cfg, 10 + i as u64);
        let bits = random_bitfield(&layout, 5 + i as u32, 0.6);
        let mp = MarchParams::new(&aabb, layout, cone, cap);
        let bg = [0.25, 0.5, 1.0];
        let got = run_kernel(&ctx, &cfg, &p, &mp, &bits, &origins, &dirs, bg, threshold);
        let fp = FieldParams {
            table: &p.table,
            density: &p.density,
            color: &p.color,
        };
        let want = render_fused(&cfg, &fp, &mp, &bits, &origins, &dirs, bg, threshold);
        let extent = 1.5 * aabb.size().length() * 2.0;
        check(&got, &want, extent, mp.dt_max);
    }
    common::finish(ctx);
}

#[test]
fn unsupported_models_are_refused_with_a_reason() {
    let mut cfg = small_model(2);
    cfg.rgb_network = MlpConfig::new(7, 16, 1, 3, OutputActivation::Sigmoid);
    let err = vknerf::kernels::render_fused::check_supported(&cfg).unwrap_err();
    assert!(err.contains("colour network takes 7 inputs"), "{err}");
    let mut cfg = small_model(2);
    cfg.encoding = HashGridConfig::from_max_resolution(4, 4, 12, 4, 48);
    let err = vknerf::kernels::render_fused::check_supported(&cfg).unwrap_err();
    assert!(err.contains("2 features per level"), "{err}");
}

/// The trainer renders the same view through both paths: after a few steps
/// of training (a field with structure, a grid with empty cells), the fused
/// kernel and the staged kernels (march + compaction, batched field kernels,
/// composite) agree within the tolerances above.
#[test]
fn trainer_renders_the_same_view_fused_and_staged() {
    trainer_fused_and_staged(false);
}

/// As above for a footprint-weighted grid (`instant_ngp_mip`'s weighting):
/// both paths take each sample's footprint from the rays' cones.
#[test]
fn trainer_renders_the_same_view_fused_and_staged_with_footprints() {
    trainer_fused_and_staged(true);
}

fn trainer_fused_and_staged(footprint: bool) {
    use vknerf::data::{load_blender, Split};
    use vknerf::kernels::render_fused::RenderPath;
    use vknerf::nerf::trainer::Trainer;
    use vknerf::scene::generator::{generate, GenerateOptions};

    let dir = std::env::temp_dir().join(format!(
        "vknerf-render-fused-{footprint}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    generate(
        &dir,
        &GenerateOptions {
            views: 8,
            size: 32,
            seed: 1,
            motion: None,
            specular: false,
        },
    )
    .unwrap();
    let train = load_blender(&dir, Split::Train, 1).unwrap();
    let test = load_blender(&dir, Split::Test, 1).unwrap();
    let ctx = common::context();
    let mut cfg = small_model(2);
    cfg.encoding.footprint_weighting = footprint;
    cfg.batch_samples = 1 << 14;
    cfg.sampling.grid_resolution = 32;
    cfg.sampling.warmup_steps = 16;
    let mut trainer = Trainer::new(&ctx, &train, &cfg, 2).unwrap();
    for _ in 0..40 {
        trainer.step(false).unwrap();
    }
    let camera = &test.frames[0].camera;
    let bg = [1.0, 1.0, 1.0];
    trainer.set_render_path(RenderPath::Staged).unwrap();
    let staged = trainer.render(camera, bg).unwrap();
    trainer.set_render_path(RenderPath::Fused).unwrap();
    let fused = trainer.render(camera, bg).unwrap();
    assert_close("rgb", &fused.rgb, &staged.rgb, 1e-4, 0.0);
    assert_close("opacity", &fused.opacity, &staged.opacity, 1e-4, 0.0);
    assert_close("depth", &fused.depth, &staged.depth, 1e-3, 0.0);
    let n = staged.opacity.len();
    let differ = (0..n)
        .filter(|&i| fused.median_depth[i] != staged.median_depth[i])
        .count();
    assert!(differ * 100 <= n, "{differ} of {n} median depths differ");
    assert!(staged.samples > 0 && fused.samples.abs_diff(staged.samples) * 100 <= staged.samples);
    // Something was rendered: not all background, not all opaque.
    let covered = staged.opacity.iter().filter(|&&a| a > 0.5).count();
    assert!(
        covered > 0 && covered < n,
        "{covered} of {n} pixels covered"
    );
    drop(trainer);
    common::finish(ctx);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The fused kernel with a footprint-weighted grid (`instant_ngp_mip`'s
/// weighting on the small model) against the oracle chain (march, each
/// sample's footprint from its ray's cone, the weighted hash encoding,
/// networks, composite), with the tolerances above. The cones are wide
/// enough (radius up to 0.04 per unit distance, footprints of up to a few
/// of the finest level's cells) that the weighting changes the image: the
/// unweighted oracle differs from the weighted one by far more than the
/// tolerance on some rays, so a kernel that dropped the weights would fail.
#[test]
fn fused_renderer_matches_the_oracle_with_footprints() {
    let ctx = common::context();
    let aabb = Aabb::new(glam::Vec3::splat(-1.0), glam::Vec3::new(1.0, 1.5, 1.0));
    let mut rng = Rng::new(4);
    let (origins, dirs) = rays(&mut rng, 1000, &aabb);
    let radius: Vec<f32> = (0..1000)
        .map(|i| {
            if i % 7 == 0 {
                0.0
            } else {
                rng.range(0.0, 0.04)
            }
        })
        .collect();
    let mut cfg = small_model(2);
    cfg.preset = "instant_ngp_mip".into();
    cfg.encoding.footprint_weighting = true;
    let layout = GridLayout::new(16, 1).unwrap();
    let p = params(&cfg, 12);
    let bits = random_bitfield(&layout, 6, 0.6);
    let mp = MarchParams::new(&aabb, layout, 0.0, 1024);
    let (bg, threshold) = ([0.25, 0.5, 1.0], 1e-4);
    let got = run_kernel_footprint(
        &ctx,
        &cfg,
        &p,
        &mp,
        &bits,
        &origins,
        &dirs,
        Some(&radius),
        bg,
        threshold,
    );
    let fp = FieldParams {
        table: &p.table,
        density: &p.density,
        color: &p.color,
    };
    let want = render_fused_footprint(
        &cfg,
        &fp,
        &mp,
        &bits,
        &origins,
        &dirs,
        Some(&radius),
        bg,
        threshold,
    );
    let extent = 1.5 * aabb.size().length() * 2.0;
    check(&got, &want, extent, mp.dt_max);
    let plain = render_fused(&cfg, &fp, &mp, &bits, &origins, &dirs, bg, threshold);
    let moved = want
        .color
        .iter()
        .zip(&plain.color)
        .filter(|(a, b)| (*a - *b).abs() > 1e-2)
        .count();
    assert!(
        moved > 100,
        "the weighting moved only {moved} colour values"
    );
    // Cones for a plain model, or none for a weighted one: refused.
    let renderer = FusedRenderer::new(&ctx, &cfg).unwrap();
    let buf = ctx.create_buffer("any", 64).unwrap();
    let mut rec = ctx.recorder();
    let e = renderer
        .record(
            &mut rec,
            &mp,
            &RayBuffers {
                origins: &buf,
                dirs: &buf,
            },
            &buf,
            &FieldBuffers {
                table: &buf,
                density: &buf,
                color: &buf,
            },
            &RenderBuffers {
                color: &buf,
                opacity: &buf,
                depth: &buf,
                median_depth: &buf,
                samples_used: &buf,
            },
            1,
            bg,
            threshold,
        )
        .unwrap_err();
    assert!(e.to_string().contains("footprint"), "{e}");
    drop(rec);
    drop((renderer, buf));
    common::finish(ctx);
}
