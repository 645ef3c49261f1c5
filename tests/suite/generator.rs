//! The built-in scene generator: determinism, the Blender round trip, exact
//! depth, and the camera convention end to end (rays from the loaded cameras
//! hit the analytic scene exactly where the images are opaque).

use crate::common;

use std::time::Instant;

use common::{files_under, TempDir};
use vknerf::data::{load_blender, Dataset, Split};
use vknerf::rng::Rng;
use vknerf::scene::generator::{cameras, CAMERA_ANGLE_X, SCENE_AABB};
use vknerf::scene::{generate, read_depth_exr, GenerateOptions, Ray, Scene};

#[test]
fn generator_is_deterministic_from_the_seed() {
    let (a, b, c) = (TempDir::new("a"), TempDir::new("b"), TempDir::new("c"));
    let opts = GenerateOptions {
        views: 8,
        size: 40,
        seed: 7,
        motion: None,
        specular: false,
    };
    let ga = generate(&a.0, &opts).unwrap();
    generate(&b.0, &opts).unwrap();
    let fa = files_under(&a.0);
    assert_eq!(fa, files_under(&b.0));
    // 3 JSON + (8 + 2 + 2) PNG + as many EXR.
    assert_eq!(fa.len(), 3 + 2 * 12, "{fa:?}");
    assert_eq!(ga.files.len(), fa.len());
    for f in &fa {
        let (x, y) = (
            std::fs::read(a.0.join(f)).unwrap(),
            std::fs::read(b.0.join(f)).unwrap(),
        );
        assert!(
            x == y,
            "{} differs between two runs with the same seed",
            f.display()
        );
    }
    // Another seed moves the cameras.
    generate(
        &c.0,
        &GenerateOptions {
            seed: 8,
            ..opts.clone()
        },
    )
    .unwrap();
    let ja = std::fs::read(a.0.join("transforms_train.json")).unwrap();
    let jc = std::fs::read(c.0.join("transforms_train.json")).unwrap();
    assert_ne!(ja, jc);
    // Splits have distinct cameras.
    let tr = cameras(&opts, Split::Train);
    let te = cameras(&opts, Split::Test);
    assert!(te
        .iter()
        .all(|t| tr.iter().all(|r| (r.origin() - t.origin()).length() > 1e-3)));
}

#[test]
fn cameras_lie_on_the_sphere_and_look_at_the_origin() {
    let opts = GenerateOptions::default();
    let cams = cameras(&opts, Split::Train);
    assert_eq!(cams.len(), 100);
    let mut below = 0;
    for c in &cams {
        assert!((c.origin().length() - 4.0).abs() < 1e-4);
        let to_origin = (-c.origin()).normalize();
        assert!(c.forward().dot(to_origin) > 0.99999);
        // The image's up is the world's up side (no camera is upside down).
        let (_, top) = c.ray(64.0, 0.0);
        let (_, bottom) = c.ray(64.0, 128.0);
        assert!(top.z > bottom.z);
        below += (c.origin().z < 0.0) as usize;
    }
    assert!(
        (5..=40).contains(&below),
        "{below} of 100 views below the equator"
    );
}

/// Checks that depth and alpha agree with the analytic scene on `frame`'s
/// pixels (every `stride`-th one); returns (opaque, transparent) counts.
fn check_frame_against_scene(
    scene: &Scene,
    data: &Dataset,
    frame: usize,
    stride: u32,
) -> (usize, usize) {
    let f = &data.frames[frame];
    let depth_file = f
        .depth_file
        .as_ref()
        .expect("generated frames name their depth map");
    let (w, h, depth) = read_depth_exr(depth_file).unwrap();
    assert_eq!((w, h), (data.width, data.height));
    let (mut opaque, mut clear, mut partial, mut partial_hits) = (0, 0, 0, 0);
    for y in (0..h).step_by(stride as usize) {
        for x in (0..w).step_by(stride as usize) {
            let (o, d) = f.camera.ray(x as f32 + 0.5, y as f32 + 0.5);
            let hit = scene.intersect(&Ray { origin: o, dir: d });
            let alpha = f.image.rgba(x, y)[3];
            let z = depth[(y * w + x) as usize];
            match hit {
                Some(hit) => {
                    let expect = hit.t * d.dot(f.camera.forward());
                    assert!(
                        (z - expect).abs() <= 1e-5 * expect,
                        "frame {frame} pixel ({x}, {y}): depth {z}, intersect gives {expect}"
                    );
                    assert!(
                        alpha > 0,
                        "frame {frame} pixel ({x}, {y}) alpha 0 but the centre ray hits"
                    );
                }
                None => {
                    assert!(
                        z.is_infinite() && z > 0.0,
                        "frame {frame} ({x}, {y}): depth {z} for a miss"
                    );
                    assert!(
                        alpha < 255,
                        "frame {frame} pixel ({x}, {y}) opaque but the centre ray misses"
                    );
                }
            }
            match alpha {
                255 => opaque += 1,
                0 => clear += 1,
                a if a > 127 => {
                    partial += 1;
                    partial_hits += hit.is_some() as usize;
                }
                _ => {}
            }
        }
    }
    if partial > 20 {
        assert!(
            partial_hits * 10 >= partial * 6,
            "frame {frame}: of {partial} mostly-opaque edge pixels only {partial_hits} have a hitting centre ray"
        );
    }
    (opaque, clear)
}

#[test]
fn default_dataset_loads_has_exact_depth_and_matching_cameras() {
    let dir = TempDir::new("default");
    let opts = GenerateOptions::default();
    let start = Instant::now();
    let g = generate(&dir.0, &opts).unwrap();
    let secs = start.elapsed().as_secs_f64();
    eprintln!("generated the default dataset (100 + 25 + 25 views at 128 px) in {secs:.2} s");
    assert!(
        secs < 20.0,
        "generating the default dataset took {secs:.1} s"
    );
    assert_eq!((g.train, g.val, g.test, g.size), (100, 25, 25, 128));
    let scene = Scene::builtin();
    assert_eq!(g.scene, scene);
    let b = scene.bounds();
    assert!(SCENE_AABB.contains(b.min) && SCENE_AABB.contains(b.max));

    for (split, n) in [(Split::Train, 100), (Split::Val, 25), (Split::Test, 25)] {
        let data = load_blender(&dir.0, split, 1).unwrap();
        assert_eq!(data.len(), n);
        assert_eq!((data.width, data.height), (128, 128));
        assert_eq!(data.aabb, SCENE_AABB);
        assert!(data.warnings.is_empty());
        let want = cameras(&opts, split);
        for (f, c) in data.frames.iter().zip(&want) {
            assert_eq!(
                f.camera, *c,
                "cameras must survive the JSON round trip exactly"
            );
            assert_eq!(f.image.channels, 4);
            let k = f.camera.intrinsics;
            let focal = 0.5 * 128.0 / (0.5 * CAMERA_ANGLE_X as f64).tan();
            assert!((k.fx as f64 - focal).abs() < 1e-3 && k.fx == k.fy);
            assert_eq!((k.cx, k.cy), (64.0, 64.0));
        }
    }

    let train = load_blender(&dir.0, Split::Train, 1).unwrap();
    let (mut opaque, mut clear) = (0, 0);
    for frame in [0, 17, 42, 99] {
        let (o, c) = check_frame_against_scene(&scene, &train, frame, 1);
        let total = (train.width * train.height) as usize;
        assert!(
            o > total / 20 && c > total / 5,
            "frame {frame}: {o} opaque, {c} clear pixels"
        );
        opaque += o;
        clear += c;
    }
    assert!(opaque > 10_000 && clear > 10_000);
    // Every train view, on a sparse grid of pixels.
    for frame in 0..train.len() {
        check_frame_against_scene(&scene, &train, frame, 7);
    }
}

#[test]
fn surface_samples_are_on_the_surface_and_visible_from_some_camera() {
    let scene = Scene::builtin();
    let mut rng = Rng::new(11);
    let pts = scene.sample_surface(2000, &mut rng);
    assert_eq!(pts.len(), 2000);
    for p in &pts {
        assert!(scene.sdf(*p).abs() < 1e-5, "{p} sdf {}", scene.sdf(*p));
        assert!(SCENE_AABB.contains(*p));
    }
    // Same seed, same points.
    assert_eq!(pts, scene.sample_surface(2000, &mut Rng::new(11)));
    // Every primitive gets samples, roughly in proportion to its area.
    let mut per = vec![0usize; scene.primitives.len()];
    for p in &pts {
        let k = (0..scene.primitives.len())
            .min_by(|&a, &b| {
                let (da, db) = (
                    scene.primitives[a].sdf(*p).abs(),
                    scene.primitives[b].sdf(*p).abs(),
                );
                da.total_cmp(&db)
            })
            .unwrap();
        per[k] += 1;
    }
    assert!(per.iter().all(|&n| n > 20), "{per:?}");
}
