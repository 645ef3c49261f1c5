//! Each marched sample's footprint for the anti-aliased hash grid
//! (glsl/sample_footprint.comp) against its oracle
//! (src/oracle/sample_footprint.rs), and the oracle's world-to-grid factor
//! against the marcher's own positions.

use crate::common;

use glam::Vec3;
use vknerf::compare::assert_close;
use vknerf::data::Aabb;
use vknerf::kernels::sample_footprint::SampleFootprint;
use vknerf::oracle::march::{march, MarchParams};
use vknerf::oracle::occupancy::GridLayout;
use vknerf::oracle::sample_footprint::{grid_units_per_world, sample_footprint};
use vknerf::rng::Rng;

/// A marcher-like batch: `rays` `[R, 2]` (offset, count) packed in ray order
/// with 0 to 40 samples each (a fifth of the rays none); returns it and the
/// sample count.
fn batch(rng: &mut Rng, n_rays: usize) -> (Vec<u32>, usize) {
    let mut rays = Vec::with_capacity(2 * n_rays);
    let mut offset = 0u32;
    for _ in 0..n_rays {
        let count = if rng.below(5) == 0 { 0 } else { rng.below(41) };
        rays.extend([offset, count]);
        offset += count;
    }
    (rays, offset as usize)
}

/// The kernel writes `radius * scale * t` at every ray's samples, in the
/// oracle's f32 operations (one product, then another: exact agreement up to
/// a driver's contraction, 1 ulp), leaves the other entries alone and cuts
/// at `n_samples`; rays counts span many workgroups.
#[test]
fn sample_footprint_matches_oracle() {
    let ctx = common::context();
    let kernel = SampleFootprint::new(&ctx).unwrap();
    let mut rng = Rng::new(5);
    for &n_rays in &[1usize, 37, 1000, 4099] {
        let (rays, total) = batch(&mut rng, n_rays);
        let t = rng.vec(total.max(1), 0.0, 6.0);
        let radius = rng.vec(n_rays, 0.0, 2e-3);
        let scale = rng.range(0.1, 2.0);
        // Every other size cuts the last samples off.
        let n_samples = if n_rays % 2 == 0 {
            total
        } else {
            total * 3 / 4
        };
        let start: Vec<f32> = vec![-1.0; total.max(1)];
        let rays_buf = ctx.buffer_from("rays", &rays).unwrap();
        let t_buf = ctx.buffer_from("t", &t).unwrap();
        let radius_buf = ctx.buffer_from("radius", &radius).unwrap();
        let out = ctx.buffer_from("footprint", &start).unwrap();
        let mut rec = ctx.recorder();
        kernel
            .record(
                &mut rec,
                &rays_buf,
                &t_buf,
                &radius_buf,
                &out,
                scale,
                n_rays as u32,
                n_samples as u32,
            )
            .unwrap();
        ctx.submit(rec).unwrap();
        let got: Vec<f32> = ctx.download(&out).unwrap();
        let mut want = start.clone();
        sample_footprint(&rays, &t, &radius, scale, n_rays, &mut want[..n_samples]);
        assert_close(
            &format!("footprint R={n_rays} S={n_samples}/{total}"),
            &got,
            &want,
            0.0,
            2.4e-7,
        );
        // Past n_samples: untouched.
        assert!(got[n_samples..total].iter().all(|&v| v == -1.0));
    }
    let buf = ctx.create_buffer("any", 64).unwrap();
    let mut rec = ctx.recorder();
    for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
        let e = kernel
            .record(&mut rec, &buf, &buf, &buf, &buf, bad, 1, 1)
            .unwrap_err();
        assert!(e.to_string().contains("grid units per world unit"), "{e}");
    }
    // A radius buffer short of n_rays.
    assert!(kernel
        .record(&mut rec, &buf, &buf, &buf, &buf, 1.0, 17, 1)
        .is_err());
    drop(rec);
    drop((kernel, buf));
    common::finish(ctx);
}

/// grid_units_per_world against the marcher: consecutive samples of a ray
/// through a fully occupied grid lie `dt` apart in the world, and their
/// positions (the hash grid's input) `dt * grid_units_per_world` apart, for
/// a cubic box and 1 and 3 cascades; for a non-cubic box the factor is the
/// geometric mean of the per-axis ones.
#[test]
fn grid_units_follow_the_march_domain() {
    let mut rng = Rng::new(6);
    for cascades in [1, 3] {
        let layout = GridLayout::new(16, cascades).unwrap();
        let aabb = Aabb::new(Vec3::splat(-1.5), Vec3::splat(1.5));
        let params = MarchParams::new(&aabb, layout, 0.0, 64);
        let scale = grid_units_per_world(&params);
        let want = (1.0 / 3.0) * 2f32.powi(1 - cascades as i32);
        assert!((scale - want).abs() < 1e-6 * want, "{scale} vs {want}");
        let bitfield = vec![u32::MAX; layout.words() as usize];
        let origins = [0.1f32, -0.2, 0.05].repeat(8);
        let dirs = rng.unit_vectors(8);
        let out = march(&params, &bitfield, &origins, &dirs, None, u32::MAX);
        let mut checked = 0;
        for &[offset, count] in &out.rays {
            for s in offset as usize..(offset + count) as usize - 1 {
                let p = &out.positions[3 * s..3 * s + 6];
                let d = Vec3::new(p[3] - p[0], p[4] - p[1], p[5] - p[2]).length();
                let world = out.t[s + 1] - out.t[s];
                if p.iter().all(|&v| v > 0.0 && v < 1.0) {
                    assert!(
                        (d - world * scale).abs() < 1e-4 * d.max(1e-3),
                        "cascades {cascades}: step {d} in grid units, {world} in the world"
                    );
                    checked += 1;
                }
            }
        }
        assert!(checked > 50, "only {checked} steps checked");
    }
    let aabb = Aabb::new(Vec3::ZERO, Vec3::new(1.0, 2.0, 4.0));
    let params = MarchParams::new(&aabb, GridLayout::new(16, 1).unwrap(), 0.0, 64);
    let want = (1.0f32 * 0.5 * 0.25).cbrt();
    assert!((grid_units_per_world(&params) - want).abs() < 1e-6);
}
