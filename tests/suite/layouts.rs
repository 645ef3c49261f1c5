//! The generator's layouts: the object layout writes exactly what it always
//! did (pinned hashes), and the forward and unbounded layouts have exact
//! depth, opaque pixels, the geometry their module documents (a forward rig
//! in the average camera's frame with its nearest depth at 1 / 0.75; a sky
//! inside the cascades) and extension keys the Blender loader reads back.

use crate::common;

use std::path::Path;

use common::{files_under, TempDir};
use glam::Vec3;
use vknerf::data::normalize::{fit, CaptureGeometry, LLFF_BD_FACTOR, NDC_AABB, UNBOUNDED_BOX_HALF};
use vknerf::data::{load_blender, Aabb, Dataset, SceneKind, Split};
use vknerf::scene::generator::CAMERA_ANGLE_X;
use vknerf::scene::layout::{SKY_RADIUS, UNBOUNDED_ELEVATION_DEG};
use vknerf::scene::{
    generate, generate_layout, read_depth_exr, render, GenerateOptions, GeneratedScene, Ray,
};

/// FNV-1a (64 bit) of every file under `dir`, in sorted order of relative
/// path, each as its path, a zero byte, then its bytes; and the file count.
fn hash_tree(dir: &Path) -> (u64, usize) {
    let files = files_under(dir);
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= *b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for f in &files {
        eat(f.to_string_lossy().as_bytes());
        eat(&[0]);
        eat(&std::fs::read(dir.join(f)).unwrap());
    }
    (h, files.len())
}

/// Hashes of the object layout's output, computed with the generator before
/// the layouts came (commit e58e009, x86_64 Linux).
#[test]
fn object_layout_writes_what_it_always_did() {
    let pinned = [
        ((4, 24, 3), 15, 0x3c8e_519e_f9c0_f40eu64),
        ((8, 40, 7), 27, 0x4f43_888b_73b5_0360),
    ];
    for ((views, size, seed), count, hash) in pinned {
        let opts = GenerateOptions {
            views,
            size,
            seed,
            motion: None,
            specular: false,
        };
        let (a, b) = (
            TempDir::new("layouts-object-a"),
            TempDir::new("layouts-object-b"),
        );
        generate(&a.0, &opts).unwrap();
        let g = generate_layout(&b.0, &opts, SceneKind::Object).unwrap();
        assert_eq!(g.kind, SceneKind::Object);
        for dir in [&a.0, &b.0] {
            let (h, n) = hash_tree(dir);
            assert_eq!(
                (n, h),
                (count, hash),
                "{views} views at {size} px, seed {seed}: the object layout's files changed \
                 (got {h:#018x})"
            );
        }
        let d = load_blender(&a.0, Split::Train, 1).unwrap();
        assert_eq!((d.kind, d.cascades, d.ndc), (SceneKind::Object, 1, None));
        assert!(d.frames.iter().all(|f| f.bounds.is_none()));
    }
}

/// Every pixel of every frame of `data`: opaque, depth as the analytic scene
/// gives it (re-cast from the loaded camera), and the frame's bounds the
/// least and greatest depth. Returns every pixel's world hit point.
fn check_exact_and_opaque(g: &GeneratedScene, data: &Dataset) -> Vec<Vec3> {
    let mut points = Vec::new();
    for (i, f) in data.frames.iter().enumerate() {
        let (w, h, depth) = read_depth_exr(f.depth_file.as_ref().unwrap()).unwrap();
        assert_eq!((w, h), (data.width, data.height));
        let (mut near, mut far) = (f32::INFINITY, 0f32);
        for y in 0..h {
            for x in 0..w {
                assert_eq!(
                    f.image.rgba(x, y)[3],
                    255,
                    "{} frame {i} pixel ({x}, {y}) is not opaque",
                    data.split
                );
                let (o, d) = f.camera.ray(x as f32 + 0.5, y as f32 + 0.5);
                let hit = g.intersect(&Ray { origin: o, dir: d }).unwrap_or_else(|| {
                    panic!("{} frame {i} pixel ({x}, {y}) sees nothing", data.split)
                });
                let expect = hit.t * d.dot(f.camera.forward());
                let z = depth[(y * w + x) as usize];
                assert!(
                    (z - expect).abs() <= 1e-5 * expect,
                    "{} frame {i} pixel ({x}, {y}): depth {z}, the scene gives {expect}",
                    data.split
                );
                (near, far) = (near.min(z), far.max(z));
                points.push(hit.point);
            }
        }
        assert_eq!(f.bounds, Some([near, far]), "{} frame {i}", data.split);
    }
    points
}

fn load_all(dir: &Path) -> Vec<Dataset> {
    [Split::Train, Split::Val, Split::Test]
        .into_iter()
        .map(|s| load_blender(dir, s, 1).unwrap())
        .collect()
}

#[test]
fn forward_layout_is_an_llff_rig_in_the_average_camera_frame() {
    let dir = TempDir::new("layouts-forward");
    let opts = GenerateOptions {
        views: 12,
        size: 32,
        seed: 5,
        motion: None,
        specular: false,
    };
    let g = generate_layout(&dir.0, &opts, SceneKind::Forward).unwrap();
    assert_eq!(
        (g.kind, g.cascades, g.aabb),
        (SceneKind::Forward, 1, NDC_AABB)
    );
    let focal = 1.0 / (0.5 * CAMERA_ANGLE_X as f64).tan();
    let ndc = g.ndc.unwrap();
    assert_eq!(ndc.near, 1.0);
    assert!((ndc.fx_ndc as f64 - focal).abs() < 1e-6 && ndc.fy_ndc == ndc.fx_ndc);
    let splits = load_all(&dir.0);
    let mut nearest = f32::INFINITY;
    let (mut farthest, mut ratio) = (0f32, f32::INFINITY);
    let mut origins = Vec::new();
    for data in &splits {
        assert_eq!((data.kind, data.cascades, data.aabb), (g.kind, 1, NDC_AABB));
        assert_eq!(data.ndc, Some(ndc));
        check_exact_and_opaque(&g, data);
        for f in &data.frames {
            let [near, far] = f.bounds.unwrap();
            nearest = nearest.min(near);
            farthest = farthest.max(far);
            ratio = ratio.min(far / near);
            // Parallel-looking cameras, +Y up, all near the plane z = 0.
            let c = &f.camera;
            let angle = c
                .forward()
                .dot(-Vec3::Z)
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            assert!(
                angle < 3.0,
                "{} camera looks {angle} degrees off -Z",
                data.split
            );
            let up = c.c2w.y_axis.truncate().dot(Vec3::Y).acos().to_degrees();
            assert!(up < 3.0, "{} camera's up {up} degrees off +Y", data.split);
            assert!(c.origin().z.abs() < 0.01, "{}", c.origin());
            assert!(c.origin().truncate().length() < 0.5, "{}", c.origin());
            origins.push(c.origin());
        }
    }
    eprintln!("forward: depths {nearest} to {farthest}, far / near at least {ratio} per view");
    // The nearest depth any view sees is 1 / 0.75 (NeRF's bd_factor), to f32
    // rounding; every depth is beyond the near plane, and the range is wide.
    let want = 1.0 / LLFF_BD_FACTOR;
    assert!(
        (nearest - want).abs() < 1e-5 * want,
        "nearest depth {nearest}"
    );
    assert!(ratio > 10.0, "far / near {ratio}");
    // Held-out views stand at other rig positions; the rig spans about a
    // fifth of the nearest depth.
    let train = splits[0].len();
    for o in &origins[train..] {
        assert!(origins[..train].iter().all(|t| (*t - *o).length() > 1e-4));
    }
    let spread = origins
        .iter()
        .map(|o| (*o - origins[0]).length())
        .fold(0f32, f32::max);
    assert!((0.1..0.6).contains(&spread), "rig spread {spread}");
}

#[test]
fn unbounded_layout_walks_around_and_its_sky_fits_the_cascades() {
    let dir = TempDir::new("layouts-unbounded");
    let opts = GenerateOptions {
        views: 8,
        size: 32,
        seed: 2,
        motion: None,
        specular: false,
    };
    let g = generate_layout(&dir.0, &opts, SceneKind::Unbounded).unwrap();
    let inner = Aabb::cube(Vec3::ZERO, 2.0 * UNBOUNDED_BOX_HALF);
    assert_eq!((g.kind, g.aabb, g.ndc), (SceneKind::Unbounded, inner, None));
    assert!(g.transform.is_identity());
    // The field (the box doubled cascades - 1 times) holds all the
    // surroundings, and one cascade fewer would not hold the sky.
    let reach = |c: u32| UNBOUNDED_BOX_HALF * (1u32 << (c - 1)) as f32;
    let outer = Aabb::cube(Vec3::ZERO, 2.0 * reach(g.cascades));
    let b = g.scene.bounds();
    assert!(outer.contains(b.min) && outer.contains(b.max), "{b:?}");
    assert!((g.cascades as usize) <= 8 && reach(g.cascades - 1) < SKY_RADIUS as f32);
    let splits = load_all(&dir.0);
    let mut beyond = 0;
    let mut total = 0;
    let mut c2w = Vec::new();
    for data in &splits {
        assert_eq!(
            (data.kind, data.cascades, data.ndc),
            (g.kind, g.cascades, None)
        );
        assert_eq!(data.aabb, inner);
        let points = check_exact_and_opaque(&g, data);
        assert!(points.iter().all(|p| outer.contains(*p)));
        beyond += points.iter().filter(|p| !inner.contains(**p)).count();
        total += points.len();
        for f in &data.frames {
            let c = &f.camera;
            assert!((c.origin().length() - 4.0).abs() < 1e-4);
            assert!(c.forward().dot(-c.origin().normalize()) > 0.99999);
            let el = (c.origin().z / 4.0).asin().to_degrees();
            let [lo, hi] = UNBOUNDED_ELEVATION_DEG;
            assert!(el > lo - 1e-3 && el < hi + 1e-3, "elevation {el}");
            c2w.push(c.c2w);
        }
    }
    // The surroundings fill much of every view.
    assert!(
        beyond * 4 > total,
        "{beyond} of {total} pixels see beyond the box"
    );
    // Train views walk all the way around: no gap of more than 2.5 spacings.
    let mut az: Vec<f32> = splits[0]
        .frames
        .iter()
        .map(|f| f.camera.origin().y.atan2(f.camera.origin().x))
        .collect();
    az.sort_by(f32::total_cmp);
    let tau = std::f32::consts::TAU;
    let gaps = az
        .windows(2)
        .map(|w| w[1] - w[0])
        .chain([az[0] + tau - az[az.len() - 1]]);
    let widest = gaps.fold(0f32, f32::max);
    assert!(
        widest < 2.5 * tau / az.len() as f32,
        "a gap of {widest} rad"
    );
    // normalize::fit would leave such a capture where it is.
    let n = fit(&CaptureGeometry {
        c2w: &c2w,
        ndc_focal: (1.0, 1.0),
        points: &[],
        bounds: None,
        kind: None,
    });
    assert_eq!(n.kind, SceneKind::Unbounded);
    assert!((n.transform.scale - 1.0).abs() < 1e-4, "{:?}", n.transform);
    assert!(Vec3::from(n.transform.translation).length() < 1e-3);
}

#[test]
fn layouts_are_deterministic_and_render_in_memory_as_written() {
    let opts = GenerateOptions {
        views: 3,
        size: 16,
        seed: 9,
        motion: None,
        specular: false,
    };
    for kind in [SceneKind::Forward, SceneKind::Unbounded] {
        let (a, b) = (TempDir::new("layouts-det-a"), TempDir::new("layouts-det-b"));
        let ga = generate_layout(&a.0, &opts, kind).unwrap();
        generate_layout(&b.0, &opts, kind).unwrap();
        assert_eq!(hash_tree(&a.0), hash_tree(&b.0), "{kind}");
        assert_eq!(hash_tree(&a.0).1, ga.files.len());
        let r = render(&opts, kind).unwrap();
        assert_eq!(r.placement.kind, kind);
        assert_eq!(r.views.len(), 5, "3 train, 1 val, 1 test views");
        for split in [Split::Train, Split::Val, Split::Test] {
            let data = load_blender(&a.0, split, 1).unwrap();
            for (f, v) in data.frames.iter().zip(r.split(split)) {
                assert_eq!(f.camera, v.camera, "{kind} {split}");
                assert_eq!(f.image.pixels, v.image.pixels);
                assert_eq!(f.bounds, v.bounds);
            }
        }
    }
}
