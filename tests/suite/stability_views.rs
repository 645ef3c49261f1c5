//! `data::perturb_poses` and `data::subset_views` (`vknerf train
//! --perturb-poses DEG,PCT`, `--train-views N`): every camera's measured
//! rotation and translation error is the one asked for, the subset has its
//! count and even spread, and both are fixed by the seed. No device.

use crate::common;

use common::TempDir;
use glam::{Mat3, Quat, Vec3};
use vknerf::data::views::{scene_centre, subset_indices};
use vknerf::data::{perturb_poses, subset_views, Dataset};

fn scene(dir: &TempDir) -> Dataset {
    common::generated_train(dir.path(), 24, 8, 5)
}

/// The rotation angle (degrees) from `a` to `b`.
fn angle_between(a: Mat3, b: Mat3) -> f32 {
    let (_, angle) = Quat::from_mat3(&(b * a.transpose())).to_axis_angle();
    angle.to_degrees()
}

#[test]
fn perturbed_poses_have_exactly_the_asked_errors() {
    let dir = TempDir::new("perturb");
    let clean = scene(&dir);
    let centre = scene_centre(&clean);
    for (deg, pct) in [(3.0f32, 3.0f32), (1.0, 0.5), (5.0, 5.0), (0.0, 0.0)] {
        let mut noisy = clean.clone();
        perturb_poses(&mut noisy, deg, pct, 7).unwrap();
        let mut axes = Vec3::ZERO;
        for (a, b) in clean.frames.iter().zip(&noisy.frames) {
            let (ra, rb) = (Mat3::from_mat4(a.camera.c2w), Mat3::from_mat4(b.camera.c2w));
            // Still a rotation.
            let i = rb * rb.transpose();
            assert!(i.abs_diff_eq(Mat3::IDENTITY, 1e-5), "{i}");
            assert!((rb.determinant() - 1.0).abs() < 1e-5);
            let got = angle_between(ra, rb);
            assert!((got - deg).abs() < 0.02, "asked {deg} degrees, got {got}");
            let (pa, pb) = (
                a.camera.c2w.w_axis.truncate(),
                b.camera.c2w.w_axis.truncate(),
            );
            let frac = 100.0 * (pb - pa).length() / (pa - centre).length();
            assert!(
                (frac - pct).abs() < 1e-3 * pct.max(1.0),
                "asked {pct}%, got {frac}%"
            );
            if deg > 0.0 {
                let (axis, _) = Quat::from_mat3(&(rb * ra.transpose())).to_axis_angle();
                axes += axis;
            }
            assert_eq!(a.camera.intrinsics, b.camera.intrinsics);
            assert_eq!(a.file, b.file);
        }
        // 24 random unit axes: their mean is far from any one axis.
        assert!(axes.length() / 24.0 < 0.5, "axes not spread: {axes}");
        // The same seed gives the same poses, another seed others.
        let mut again = clean.clone();
        perturb_poses(&mut again, deg, pct, 7).unwrap();
        let mut other = clean.clone();
        perturb_poses(&mut other, deg, pct, 8).unwrap();
        for ((n, a), o) in noisy.frames.iter().zip(&again.frames).zip(&other.frames) {
            assert_eq!(n.camera.c2w, a.camera.c2w);
            if deg > 0.0 {
                assert_ne!(n.camera.c2w, o.camera.c2w);
            }
        }
    }
    let mut ds = clean.clone();
    let err = perturb_poses(&mut ds, 200.0, 1.0, 0)
        .unwrap_err()
        .to_string();
    common::assert_contains(
        &err,
        &["transforms_train.json", "perturb-poses", "0 to 180"],
    );
    let err = perturb_poses(&mut ds, 1.0, f32::NAN, 0)
        .unwrap_err()
        .to_string();
    common::assert_contains(&err, &["perturb-poses", "NaN%"]);
}

#[test]
fn a_view_subset_is_evenly_spread_and_fixed_by_the_seed() {
    for (m, n) in [
        (100usize, 25usize),
        (100, 4),
        (24, 8),
        (7, 3),
        (10, 10),
        (5, 1),
    ] {
        for seed in 0..5 {
            let k = subset_indices(m, n, seed);
            assert_eq!(k.len(), n);
            assert!(k.windows(2).all(|w| w[0] < w[1]), "{k:?}");
            assert!(*k.last().unwrap() < m);
            // Consecutive picks floor(m / n) or ceil(m / n) apart, and the
            // first within the first gap.
            let (lo, hi) = (m / n, m.div_ceil(n));
            assert!(
                k.windows(2).all(|w| (lo..=hi).contains(&(w[1] - w[0]))),
                "{k:?}"
            );
            assert!(k[0] < hi, "{k:?}");
            assert_eq!(k, subset_indices(m, n, seed));
        }
        if m % n != 0 || m / n > 1 {
            let picks: std::collections::BTreeSet<Vec<usize>> =
                (0..8).map(|s| subset_indices(m, n, s)).collect();
            assert!(picks.len() > 1, "{m} views, {n}: every seed picks the same");
        }
    }
    let dir = TempDir::new("subset");
    let clean = scene(&dir);
    let mut ds = clean.clone();
    let kept = subset_views(&mut ds, 8, 3).unwrap();
    assert_eq!(kept, subset_indices(24, 8, 3));
    assert_eq!(ds.frames.len(), 8);
    for (f, &i) in ds.frames.iter().zip(&kept) {
        assert_eq!(f.file, clean.frames[i].file);
    }
    let err = subset_views(&mut clean.clone(), 25, 0)
        .unwrap_err()
        .to_string();
    common::assert_contains(
        &err,
        &["transforms_train.json", "train-views", "has 24", "1 to 24"],
    );
    assert!(subset_views(&mut clean.clone(), 0, 0).is_err());
}
