//! The moving generated scene (`vknerf generate --motion`) and Nerfies'
//! dataset format: the two copies of one moving scene (Blender and Nerfies)
//! load to the same cameras, times and warp ids; the scene really moves
//! (true depth changes where the moving parts are, and nowhere else);
//! textures move with their primitive; and every malformed Nerfies input is
//! a clear error naming the file and the field.

use crate::common;

use std::path::Path;

use common::TempDir;
use glam::{Mat3, Vec3};
use serde_json::{json, Value};
use vknerf::data::{
    detect, load_blender, load_nerfies, load_with, Dataset, DatasetError, Format, LoadOptions,
    Split,
};
use vknerf::scene::motion::{self, NON_RIGID, RIGID};
use vknerf::scene::{
    generate, generate_as, read_depth_exr, GenerateOptions, GeneratedFormat, GeneratedScene, Ray,
    Scene, SceneFormat,
};

fn moving(views: usize, size: u32, amplitude: f32) -> GenerateOptions {
    GenerateOptions {
        views,
        size,
        seed: 5,
        motion: Some(amplitude),
        specular: false,
    }
}

fn nerfies_copy(dir: &Path, opts: &GenerateOptions) -> GeneratedScene {
    generate_as(dir, opts, &GeneratedFormat::new(SceneFormat::Nerfies)).unwrap()
}

fn read(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn write(path: &Path, v: &Value) {
    std::fs::write(path, serde_json::to_string_pretty(v).unwrap()).unwrap();
}

/// Loads the train split, expecting an error whose message holds every one
/// of `words`.
fn expect_error(dir: &Path, words: &[&str]) -> DatasetError {
    let err = load_nerfies(dir, Split::Train, 1).expect_err("loading should fail");
    let msg = err.to_string();
    for w in words {
        assert!(msg.contains(w), "message does not contain {w:?}: {msg}");
    }
    err
}

fn assert_same_camera(a: &vknerf::data::Camera, b: &vknerf::data::Camera, what: &str) {
    let (ma, mb) = (a.c2w.to_cols_array(), b.c2w.to_cols_array());
    for (x, y) in ma.iter().zip(&mb) {
        assert!((x - y).abs() <= 1e-5, "{what}: c2w {ma:?} vs {mb:?}");
    }
    let (ka, kb) = (a.intrinsics, b.intrinsics);
    assert_eq!((ka.width, ka.height), (kb.width, kb.height), "{what}");
    for (x, y) in [
        (ka.fx, kb.fx),
        (ka.fy, kb.fy),
        (ka.cx, kb.cx),
        (ka.cy, kb.cy),
    ] {
        assert!((x - y).abs() <= 1e-5, "{what}: {ka:?} vs {kb:?}");
    }
    assert_eq!(ka.distortion, kb.distortion, "{what}");
}

/// The Blender and Nerfies copies of one moving scene load to the same
/// cameras (within 1e-5), times, warp ids and background points; the
/// validation rig is the train camera turned by 35 degrees at the same
/// instant; the format is detected.
#[test]
fn blender_and_nerfies_copies_of_a_moving_scene_agree() {
    let (b, n) = (TempDir::new("mo-blender"), TempDir::new("mo-nerfies"));
    let opts = moving(9, 20, 1.0);
    let gb = generate(b.path(), &opts).unwrap();
    let gn = nerfies_copy(n.path(), &opts);
    assert_eq!((gb.train, gb.val, gb.test), (9, 2, 3));
    assert_eq!(gn.test, 3);
    assert_eq!(detect(n.path()).unwrap(), Format::Nerfies);
    assert_eq!(detect(b.path()).unwrap(), Format::Blender);
    assert!(!gb.background_points.is_empty());
    assert_eq!(gb.background_points, gn.background_points);
    for split in [Split::Train, Split::Test] {
        let db = load_blender(b.path(), split, 1).unwrap();
        let dn = load_with(n.path(), split, &LoadOptions::default()).unwrap();
        assert_eq!(dn.format, Format::Nerfies);
        assert_eq!(db.len(), dn.len(), "{split}");
        assert!(db.warnings.is_empty() && dn.warnings.is_empty(), "{split}");
        assert_eq!(
            (db.aabb, db.cascades, db.kind),
            (dn.aabb, dn.cascades, dn.kind)
        );
        for (i, (fb, fne)) in db.frames.iter().zip(&dn.frames).enumerate() {
            assert_same_camera(&fb.camera, &fne.camera, &format!("{split} {i}"));
            assert!(fb.time.is_some());
            assert_eq!(fb.time, fne.time, "{split} {i}");
            assert_eq!(fb.warp_id, fne.warp_id, "{split} {i}");
            assert_eq!(fne.appearance_id, fne.warp_id);
            assert_eq!(fb.image.rgba(7, 9), fne.image.rgba(7, 9));
            assert!(fb.depth_file.is_some() && fne.depth_file.is_some());
        }
        for d in [&db, &dn] {
            assert_eq!(d.background_points.len(), gb.background_points.len());
            for (p, q) in d.background_points.iter().zip(&gb.background_points) {
                assert!((*p - *q).length() < 1e-6);
            }
        }
    }
    let train = load_blender(b.path(), Split::Train, 1).unwrap();
    assert_eq!(train.n_warp_codes(), 9);
    let ids: Vec<_> = train.frames.iter().map(|f| f.warp_id.unwrap()).collect();
    assert_eq!(ids, (0..9).collect::<Vec<u32>>());
    assert_eq!(train.frames[0].time, Some(0.0));
    assert_eq!(train.frames[8].time, Some(1.0));
    // Val and test: the rig at training instants, sharing their codes.
    let turn = Mat3::from_rotation_z(motion::RIG_ANGLE_DEG.to_radians());
    for (split, steps) in [(Split::Test, vec![0, 4, 8]), (Split::Val, vec![2, 6])] {
        let d = load_blender(b.path(), split, 1).unwrap();
        assert!(d.warnings.is_empty(), "{:?}", d.warnings);
        for (f, &s) in d.frames.iter().zip(&steps) {
            assert_eq!(f.warp_id, Some(s as u32));
            assert_eq!(f.time, train.frames[s].time);
            let want = turn * train.frames[s].camera.origin();
            assert!((f.camera.origin() - want).length() < 1e-5);
            assert!(f.camera.forward().dot(-want.normalize()) > 0.99999);
        }
    }
    // The Blender JSON states the time of each frame.
    let doc = read(&b.path().join("transforms_train.json"));
    assert_eq!(doc["frames"][4]["time"], json!(0.5));
    assert_eq!(doc["generator"]["motion"]["amplitude"], json!(1.0));
}

/// Each frame's depth EXR is the exact depth of the scene at the frame's
/// time, in both copies; the rest pose is the static scene.
#[test]
fn depth_is_exact_at_each_frames_time() {
    let n = TempDir::new("mo-depth");
    let opts = moving(5, 24, 1.0);
    let g = nerfies_copy(n.path(), &opts);
    assert_eq!(Scene::at_time(0.0, 1.0), Scene::builtin());
    assert_eq!(Scene::at_time(0.7, 0.0), Scene::builtin());
    assert_ne!(Scene::at_time(0.7, 1.0), Scene::builtin());
    let d = load_nerfies(n.path(), Split::Train, 1).unwrap();
    let mut checked = 0;
    for f in &d.frames {
        let t = f.time.unwrap();
        let (w, h, depth) = read_depth_exr(f.depth_file.as_ref().unwrap()).unwrap();
        assert_eq!((w, h), (24, 24));
        for y in (0..h).step_by(3) {
            for x in (0..w).step_by(3) {
                let (o, dir) = f.camera.ray(x as f32 + 0.5, y as f32 + 0.5);
                let want = g
                    .intersect_at(&Ray { origin: o, dir }, t)
                    .map_or(f32::INFINITY, |hit| f.camera.z_depth(hit.point));
                let got = depth[(y * w + x) as usize];
                assert!(
                    got == want || (got - want).abs() < 1e-4,
                    "t {t}, pixel {x},{y}: {got} vs {want}"
                );
                checked += want.is_finite() as usize;
            }
        }
    }
    assert!(checked > 50, "{checked} pixels hit the scene");
}

/// The scene moves: the true depth of the last train view (t = 1) differs
/// between amplitude 0 and 1 where the moving primitives are, and is the
/// same, bit for bit, wherever both hit a primitive that stays still.
#[test]
fn the_moving_scene_actually_moves() {
    let (a, b) = (TempDir::new("mo-a0"), TempDir::new("mo-a1"));
    let g0 = generate(a.path(), &moving(6, 40, 0.0)).unwrap();
    let g1 = generate(b.path(), &moving(6, 40, 1.0)).unwrap();
    let d0 = load_blender(a.path(), Split::Train, 1).unwrap();
    let d1 = load_blender(b.path(), Split::Train, 1).unwrap();
    let (f0, f1) = (&d0.frames[5], &d1.frames[5]);
    assert_eq!(f0.camera, f1.camera, "the same camera at both amplitudes");
    assert_eq!(f0.time, Some(1.0));
    let (_, _, z0) = read_depth_exr(f0.depth_file.as_ref().unwrap()).unwrap();
    let (_, _, z1) = read_depth_exr(f1.depth_file.as_ref().unwrap()).unwrap();
    let moving_part = |k: usize| k == RIGID || k == NON_RIGID;
    let (mut still, mut changed) = (0, 0);
    for y in 0..40u32 {
        for x in 0..40u32 {
            let i = (y * 40 + x) as usize;
            let (o, dir) = f0.camera.ray(x as f32 + 0.5, y as f32 + 0.5);
            let ray = Ray { origin: o, dir };
            let h0 = g0.intersect_at(&ray, 1.0).map(|h| h.primitive);
            let h1 = g1.intersect_at(&ray, 1.0).map(|h| h.primitive);
            match (h0, h1) {
                (Some(p), Some(q)) if !moving_part(p) && !moving_part(q) => {
                    assert_eq!(z0[i].to_bits(), z1[i].to_bits(), "pixel {x},{y}");
                    still += 1;
                }
                _ => {
                    if !(z0[i] == z1[i] || (z0[i] - z1[i]).abs() < 0.05) {
                        assert!(
                            h0.is_some_and(moving_part) || h1.is_some_and(moving_part),
                            "pixel {x},{y} changed without a moving part"
                        );
                        changed += 1;
                    }
                }
            }
        }
    }
    eprintln!("{still} static pixels, {changed} changed");
    assert!(still > 150, "{still} pixels on static surfaces");
    assert!(changed > 40, "only {changed} pixels changed depth by 5 cm");
    // The images differ too, and amplitude 0 is the static scene at all times.
    assert_ne!(f0.image, f1.image);
    let d0_test = load_blender(a.path(), Split::Test, 1).unwrap();
    assert!(d0_test.frames.iter().all(|f| f.warp_id.is_some()));
}

/// Textures are evaluated in the primitive's local (rest) frame: a point of
/// the moved box or the stretched torus shows the colour of the point it
/// came from at rest.
#[test]
fn textures_move_with_their_primitive() {
    let posed = Scene::at_time(0.8, 1.0);
    let rest = Scene::builtin();
    let mut compared = [0usize; 2];
    for (slot, k) in [RIGID, NON_RIGID].into_iter().enumerate() {
        let (p1, p0) = (&posed.primitives[k], &rest.primitives[k]);
        let mut rng = vknerf::rng::Rng::new(11 + k as u64);
        for _ in 0..400 {
            let eye = Vec3::new(
                rng.range(-3.0, 3.0),
                rng.range(-3.0, 3.0),
                rng.range(1.0, 3.0),
            );
            let target = p1.center.as_vec3()
                + Vec3::new(
                    rng.range(-0.2, 0.2),
                    rng.range(-0.2, 0.2),
                    rng.range(-0.2, 0.2),
                );
            let Some(hit) = posed.intersect(&Ray {
                origin: eye,
                dir: target - eye,
            }) else {
                continue;
            };
            if hit.primitive != k {
                continue;
            }
            // The same material point at rest, and its normal there.
            let local = p1.rotation.transpose() * (hit.point.as_dvec3() - p1.center);
            let local_n = p1.rotation.transpose() * hit.normal.as_dvec3();
            let q = (p0.rotation * p1.rest_point(local) + p0.center).as_vec3();
            let n = (p0.rotation * local_n).as_vec3();
            assert!(
                p0.sdf(q).abs() < 1e-5,
                "the rest point lies on the rest shape"
            );
            let back = rest.intersect(&Ray {
                origin: q + 0.03 * n,
                dir: -n,
            });
            let Some(back) = back.filter(|b| b.primitive == k && (b.point - q).length() < 1e-4)
            else {
                continue;
            };
            let gap = (0..3).fold(0f32, |m, c| m.max((back.albedo[c] - hit.albedo[c]).abs()));
            // The same texture point, up to the rounding of the maps (1e-7).
            assert!(gap < 1e-5, "primitive {k} at {:?}: {gap}", hit.point);
            compared[slot] += 1;
        }
    }
    assert!(compared.iter().all(|&c| c > 30), "{compared:?}");
}

/// Nerfies' downscale: `rgb/2x` when present, else `rgb/1x` filtered at load
/// (both halve the intrinsics); a bad amplitude and a static --format nerfies
/// are refused.
#[test]
fn nerfies_downscale_and_generator_options() {
    let n = TempDir::new("mo-down");
    nerfies_copy(n.path(), &moving(3, 16, 0.5));
    let full = load_nerfies(n.path(), Split::Train, 1).unwrap();
    let half = load_nerfies(n.path(), Split::Train, 2).unwrap();
    assert_eq!((half.width, half.height), (8, 8));
    let (k1, k2) = (
        full.frames[0].camera.intrinsics,
        half.frames[0].camera.intrinsics,
    );
    assert!((k2.fx - 0.5 * k1.fx).abs() < 1e-5 && (k2.cx - 0.5 * k1.cx).abs() < 1e-5);
    assert!(half.frames[0].file.to_string_lossy().contains("rgb/1x"));
    // A 2x folder (written from the filtered images) is read instead.
    for (f, id) in half
        .frames
        .iter()
        .zip(["cam0_00000", "cam0_00001", "cam0_00002"])
    {
        let p = n.path().join(format!("rgb/2x/{id}.png"));
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, f.image.to_png()).unwrap();
    }
    let copies = load_nerfies(n.path(), Split::Train, 2).unwrap();
    assert!(copies.frames[0].file.to_string_lossy().contains("rgb/2x"));
    assert_eq!(copies.frames[1].image, half.frames[1].image);
    assert_eq!(copies.frames[1].camera, half.frames[1].camera);

    let out = TempDir::new("mo-bad-opts");
    for a in [-0.5f32, 2.5, f32::NAN] {
        let err = generate(out.path(), &moving(3, 8, a))
            .unwrap_err()
            .to_string();
        assert!(err.contains("amplitude"), "{err}");
    }
    let err = generate_as(
        out.path(),
        &GenerateOptions {
            views: 3,
            size: 8,
            ..Default::default()
        },
        &GeneratedFormat::new(SceneFormat::Nerfies),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("--motion"), "{err}");
    let err = generate_as(
        out.path(),
        &moving(3, 8, 1.0),
        &GeneratedFormat {
            layout: vknerf::data::SceneKind::Unbounded,
            ..GeneratedFormat::new(SceneFormat::Blender)
        },
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("object layout"), "{err}");
}

/// A `.npy` (version 1.0) of a `rows x cols` little-endian float32 array,
/// written by hand as NumPy lays it out.
fn npy_f4(rows: usize, cols: usize, data: &[f32]) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    data.iter()
        .for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
    out
}

/// A small Nerfies copy to corrupt.
fn nerfies_fixture(name: &str) -> TempDir {
    let n = TempDir::new(name);
    nerfies_copy(n.path(), &moving(3, 8, 1.0));
    n
}

#[test]
fn missing_camera_file_is_named() {
    let n = nerfies_fixture("bad-cam");
    std::fs::remove_file(n.path().join("camera/cam0_00001.json")).unwrap();
    let err = expect_error(n.path(), &["camera/cam0_00001.json", "train_ids[1]"]);
    assert!(matches!(err, DatasetError::MissingFile { .. }), "{err:?}");
}

#[test]
fn missing_metadata_entry_is_named() {
    let n = nerfies_fixture("bad-meta");
    let p = n.path().join("metadata.json");
    let mut m = read(&p);
    m.as_object_mut().unwrap().remove("cam0_00002");
    write(&p, &m);
    let err = expect_error(n.path(), &["metadata.json", "`cam0_00002`"]);
    assert!(matches!(err, DatasetError::MissingField { .. }), "{err:?}");
    // Nor may an entry lack its warp_id.
    let mut m = read(&p);
    m["cam0_00001"].as_object_mut().unwrap().remove("warp_id");
    write(&p, &m);
    expect_error(n.path(), &["metadata.json", "cam0_00001.warp_id"]);
}

#[test]
fn warp_id_must_be_a_non_negative_integer() {
    let n = nerfies_fixture("bad-warp");
    let p = n.path().join("metadata.json");
    let good = read(&p);
    for bad in [json!(-1), json!(1.5), json!("one")] {
        let mut m = good.clone();
        m["cam0_00001"]["warp_id"] = bad;
        write(&p, &m);
        expect_error(
            n.path(),
            &[
                "metadata.json",
                "cam0_00001.warp_id",
                "non-negative integer",
            ],
        );
    }
}

#[test]
fn time_must_be_a_number() {
    let n = nerfies_fixture("bad-time");
    let p = n.path().join("metadata.json");
    let mut m = read(&p);
    m["cam0_00000"]["time"] = json!("noon");
    write(&p, &m);
    expect_error(n.path(), &["metadata.json", "cam0_00000.time", "a number"]);
}

#[test]
fn bad_orientation_is_named() {
    let n = nerfies_fixture("bad-orient");
    let p = n.path().join("camera/cam0_00001.json");
    let good = read(&p);
    let mut c = good.clone();
    c["orientation"] = json!([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    write(&p, &c);
    expect_error(n.path(), &["cam0_00001.json", "`orientation`", "3x3"]);
    let mut c = good.clone();
    c["orientation"][1] = json!([0.0, 1.0]);
    write(&p, &c);
    expect_error(
        n.path(),
        &["cam0_00001.json", "`orientation[1]`", "3 numbers"],
    );
    // A bare NaN token, as Python's json module writes it.
    let mut c = good.clone();
    c["orientation"][1][1] = json!("NANMARK");
    let text = serde_json::to_string(&c)
        .unwrap()
        .replace("\"NANMARK\"", "NaN");
    std::fs::write(&p, text).unwrap();
    expect_error(n.path(), &["cam0_00001.json", "orientation[1][1]", "NaN"]);
    // Not a rotation.
    let mut c = good.clone();
    c["orientation"] = json!([[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    write(&p, &c);
    expect_error(
        n.path(),
        &["cam0_00001.json", "`orientation`", "not a rotation"],
    );
    // Skew and k3, which vknerf's camera cannot represent.
    for (key, value, words) in [
        ("skew", json!(0.5), ["`skew`", "no skew"]),
        (
            "radial_distortion",
            json!([0.0, 0.0, 0.1]),
            ["radial_distortion[2]", "k3"],
        ),
    ] {
        let mut c = good.clone();
        c[key] = value;
        write(&p, &c);
        let err = expect_error(n.path(), &["cam0_00001.json", words[0], words[1]]);
        assert!(matches!(err, DatasetError::Unsupported { .. }), "{err:?}");
    }
}

#[test]
fn missing_image_is_named() {
    let n = nerfies_fixture("bad-image");
    std::fs::remove_file(n.path().join("rgb/1x/cam0_00002.png")).unwrap();
    let err = expect_error(
        n.path(),
        &["dataset.json", "train_ids[2]", "rgb/1x/cam0_00002.png"],
    );
    assert!(matches!(err, DatasetError::MissingImage { .. }), "{err:?}");
}

#[test]
fn points_of_the_wrong_shape_are_refused() {
    let n = nerfies_fixture("bad-points");
    let p = n.path().join("points.npy");
    let a = load_nerfies(n.path(), Split::Train, 1).unwrap();
    assert!(!a.background_points.is_empty());
    // A well-formed file of the right shape loads as written.
    std::fs::write(&p, npy_f4(2, 3, &[0.0, 0.5, 1.0, -1.0, 0.25, 0.75])).unwrap();
    let b = load_nerfies(n.path(), Split::Train, 1).unwrap();
    assert_eq!(
        b.background_points,
        [Vec3::new(0.0, 0.5, 1.0), Vec3::new(-1.0, 0.25, 0.75)]
    );
    std::fs::write(&p, npy_f4(4, 2, &[0.5; 8])).unwrap();
    expect_error(n.path(), &["points.npy", "`shape`", "(P, 3)"]);
    // The Blender copy's background_points.npy is checked the same way.
    let b = TempDir::new("bad-points-blender");
    generate(b.path(), &moving(3, 8, 1.0)).unwrap();
    std::fs::copy(&p, b.path().join("background_points.npy")).unwrap();
    let err = load_blender(b.path(), Split::Train, 1)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("background_points.npy") && err.contains("(P, 3)"),
        "{err}"
    );
}

#[test]
fn dataset_json_errors_are_named() {
    let n = nerfies_fixture("bad-dataset");
    let p = n.path().join("dataset.json");
    let good = read(&p);
    let mut d = good.clone();
    d["train_ids"][1] = json!("nobody");
    write(&p, &d);
    expect_error(n.path(), &["dataset.json", "train_ids[1]", "\"nobody\""]);
    let mut d = good.clone();
    d["count"] = json!(99);
    write(&p, &d);
    expect_error(n.path(), &["dataset.json", "`count`", "99"]);
    let mut d = good.clone();
    d.as_object_mut().unwrap().remove("val_ids");
    write(&p, &d);
    expect_error(n.path(), &["dataset.json", "`val_ids`"]);
    write(&p, &good);
    std::fs::remove_file(n.path().join("scene.json")).unwrap();
    expect_error(n.path(), &["scene.json", "not found"]);
}

/// A val item whose warp_id no training item has takes the nearest
/// training time's code, with a warning; Nerfies' times outside [0, 1] are
/// normalised over the file.
#[test]
fn unknown_val_warp_ids_and_unnormalised_times() {
    let n = nerfies_fixture("val-warp");
    let p = n.path().join("metadata.json");
    let mut m = read(&p);
    m["cam1_00000"]["warp_id"] = json!(7);
    for (id, t) in [
        ("cam0_00000", 10.0),
        ("cam0_00001", 20.0),
        ("cam0_00002", 30.0),
    ] {
        m[id]["time"] = json!(t);
    }
    m["cam1_00000"]["time"] = json!(28.0);
    write(&p, &m);
    let v: Dataset = load_nerfies(n.path(), Split::Test, 1).unwrap();
    assert_eq!(v.frames[0].warp_id, Some(2), "28 is nearest 30");
    assert!((v.frames[0].time.unwrap() - 0.9).abs() < 1e-6);
    assert_eq!(v.warnings.len(), 1, "{:?}", v.warnings);
    assert!(v.warnings[0].contains("cam1_00000"), "{:?}", v.warnings);
    let t = load_nerfies(n.path(), Split::Train, 1).unwrap();
    let times: Vec<_> = t.frames.iter().map(|f| f.time.unwrap()).collect();
    assert_eq!(times, [0.0, 0.5, 1.0]);
    assert!(t.description.contains("times mapped"), "{}", t.description);
}

/// A static scene (no `motion`) is written as before: no times, no
/// background points, no warp codes; `Some(0.0)` is the static geometry
/// written as a moving capture.
#[test]
fn a_static_scene_has_no_times_and_amplitude_zero_is_the_control() {
    let (s, z) = (TempDir::new("mo-static"), TempDir::new("mo-zero"));
    let opts = GenerateOptions {
        views: 4,
        size: 12,
        seed: 5,
        motion: None,
        specular: false,
    };
    let g = generate(s.path(), &opts).unwrap();
    assert!(g.motion.is_none() && g.background_points.is_empty());
    assert!(!s.path().join("background_points.npy").exists());
    let doc = read(&s.path().join("transforms_train.json"));
    assert!(doc["frames"][0].get("time").is_none());
    assert!(doc["generator"].get("motion").is_none());
    let d = load_blender(s.path(), Split::Train, 1).unwrap();
    assert_eq!(d.n_warp_codes(), 0);
    assert!(d.background_points.is_empty());
    let gz = generate(z.path(), &moving(4, 12, 0.0)).unwrap();
    for t in [0.0, 0.3, 1.0] {
        assert_eq!(gz.scene_at(t), Scene::builtin());
    }
    let dz = load_blender(z.path(), Split::Train, 1).unwrap();
    assert_eq!(dz.n_warp_codes(), 4);
    assert!(!dz.background_points.is_empty());
}
