//! Real-capture formats: COLMAP (text and binary) and LLFF round trips
//! against the Blender copy of the same generated scene, every malformed
//! input's error (naming the file and the field), format detection, the
//! shipped real COLMAP model's reprojection error (or, without it, a
//! generated model's), and `import` then `load`.

use crate::common;

use std::path::{Path, PathBuf};

use common::TempDir;

use vknerf::data::colmap::{ColmapModel, ModelEncoding};
use vknerf::data::{
    load_blender, load_with, Dataset, DatasetError, Format, Image, LoadOptions, SceneKind, Split,
};
use vknerf::scene::{generate_as, GenerateOptions, GeneratedFormat, Scene, SceneFormat};

/// 8 train, 2 val, 2 test views at 32 x 32.
fn small() -> GenerateOptions {
    GenerateOptions {
        views: 8,
        size: 32,
        seed: 3,
        motion: None,
        specular: false,
    }
}

/// The generated scene in `format` under `dir/name`.
fn generated(dir: &TempDir, name: &str, format: SceneFormat, shared_camera: bool) -> PathBuf {
    let out = dir.path().join(name);
    let how = GeneratedFormat {
        shared_camera,
        points: 1500,
        ..GeneratedFormat::new(format)
    };
    generate_as(&out, &small(), &how).unwrap();
    out
}

fn load(dir: &Path, split: Split) -> Result<Dataset, DatasetError> {
    load_with(dir, split, &LoadOptions::default())
}

/// Loads `dir`'s train split expecting an error whose message holds every
/// one of `words`.
fn expect_error(dir: &Path, opts: &LoadOptions, words: &[&str]) -> DatasetError {
    let err = load_with(dir, Split::Train, opts).expect_err("loading should fail");
    let msg = err.to_string();
    for w in words {
        assert!(msg.contains(w), "message does not contain {w:?}: {msg}");
    }
    err
}

/// Checks that every frame of `d` (both its splits) has the camera and image
/// of its Blender twin, once mapped back to capture coordinates.
fn same_cameras_as_blender(dir: &Path, blender: &Path, format: Format) {
    let twins: Vec<Dataset> = Split::ALL
        .iter()
        .map(|&s| load_blender(blender, s, 1).unwrap())
        .collect();
    let train = load(dir, Split::Train).unwrap();
    let val = load(dir, Split::Val).unwrap();
    let test = load(dir, Split::Test).unwrap();
    assert_eq!(train.format, format);
    // 12 views sorted by name; indices 0 and 8 are held out.
    assert_eq!((train.len(), val.len()), (10, 2));
    let names = |d: &Dataset| -> Vec<String> {
        d.frames
            .iter()
            .map(|f| f.file.file_name().unwrap().to_string_lossy().into_owned())
            .collect()
    };
    assert_eq!(names(&val), ["test_000.png", "train_006.png"]);
    assert_eq!(names(&val), names(&test));
    for d in [&train, &val] {
        assert_eq!(
            d.transform, train.transform,
            "one transform for every split"
        );
        for f in &d.frames {
            let name = f.file.file_stem().unwrap().to_string_lossy().into_owned();
            let (split, i) = name.split_once('_').unwrap();
            let split: Split = split.parse().unwrap();
            let i: usize = i.parse().unwrap();
            let twin = &twins[Split::ALL.iter().position(|&s| s == split).unwrap()].frames[i];
            let back = d.transform.c2w_to_capture(&f.camera.c2w);
            assert!(
                back.abs_diff_eq(twin.camera.c2w, 1e-5),
                "{name}: {back} against {}",
                twin.camera.c2w
            );
            let (k, t) = (f.camera.intrinsics, twin.camera.intrinsics);
            assert_eq!((k.width, k.height), (t.width, t.height), "{name}");
            for (a, b) in [(k.fx, t.fx), (k.fy, t.fy), (k.cx, t.cx), (k.cy, t.cy)] {
                assert!((a - b).abs() < 1e-5, "{name}: {k:?} against {t:?}");
            }
            assert_eq!(k.distortion, None);
            assert_eq!(f.image, twin.image, "{name}: the same pixels");
        }
    }
}

#[test]
fn colmap_text_loads_back_the_blender_cameras() {
    let dir = TempDir::new("colmap-text");
    let blender = generated(&dir, "blender", SceneFormat::Blender, false);
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapText, false);
    same_cameras_as_blender(&colmap, &blender, Format::Colmap);
    let d = load(&colmap, Split::Train).unwrap();
    assert!(
        d.description.contains("COLMAP text model"),
        "{}",
        d.description
    );
    // The sparse points lie on the true surfaces, in capture coordinates.
    let scene = Scene::builtin();
    assert!(d.points.len() > 100, "{} points", d.points.len());
    for p in &d.points {
        let q = d.transform.to_capture(p.position);
        assert!(scene.sdf(q).abs() < 1e-4, "{q} is off the surface");
    }
}

#[test]
fn colmap_binary_with_a_shared_camera_loads_back_the_blender_cameras() {
    let dir = TempDir::new("colmap-bin");
    let blender = generated(&dir, "blender", SceneFormat::Blender, false);
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapBinary, true);
    let model = ColmapModel::read(&colmap.join("sparse/0")).unwrap();
    assert_eq!((model.cameras.len(), model.images.len()), (1, 12));
    same_cameras_as_blender(&colmap, &blender, Format::Colmap);
}

#[test]
fn llff_loads_back_the_blender_cameras_and_depth_bounds() {
    let dir = TempDir::new("llff");
    let blender = generated(&dir, "blender", SceneFormat::Blender, false);
    let llff = generated(&dir, "llff", SceneFormat::Llff, false);
    same_cameras_as_blender(&llff, &blender, Format::Llff);
    let d = load(&llff, Split::Train).unwrap();
    for f in &d.frames {
        let stem = f.file.file_stem().unwrap().to_string_lossy().into_owned();
        let (_, _, depth) =
            vknerf::scene::read_depth_exr(&llff.join(format!("depth/{stem}.exr"))).unwrap();
        let finite: Vec<f32> = depth.into_iter().filter(|x| x.is_finite()).collect();
        let near = finite.iter().copied().fold(f32::INFINITY, f32::min);
        let far = finite.iter().copied().fold(0.0, f32::max);
        let b = f.bounds.unwrap().map(|x| x / d.transform.scale);
        assert!(
            (b[0] - near).abs() < 1e-4 && (b[1] - far).abs() < 1e-4,
            "{stem}: bounds {b:?}, depth {near}..{far}"
        );
    }
}

#[test]
fn colmap_raw_model_round_trips_between_text_and_binary() {
    let dir = TempDir::new("raw");
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapBinary, false);
    let model = ColmapModel::read(&colmap.join("sparse/0")).unwrap();
    let obs: usize = model.images.iter().map(|i| i.points2d.len()).sum();
    let track: usize = model.points3d.iter().map(|p| p.track.len()).sum();
    assert_eq!(obs, track, "every keypoint is on a track");
    assert!(model.points3d.iter().all(|p| p.track.len() >= 2));
    let text = dir.path().join("text");
    model.write_text(&text).unwrap();
    assert_eq!(ColmapModel::encoding_in(&text), Some(ModelEncoding::Text));
    assert_eq!(ColmapModel::read(&text).unwrap(), model);
    // A folder holding both encodings reads the binary one, as COLMAP does.
    model.write_binary(&text).unwrap();
    assert_eq!(ColmapModel::encoding_in(&text), Some(ModelEncoding::Binary));
}

#[test]
fn colmap_layouts_explicit_models_and_downscaled_copies() {
    let dir = TempDir::new("layouts");
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapText, false);
    let full = load(&colmap, Split::Train).unwrap();
    // image_undistorter's layout: the model directly in sparse/.
    for f in std::fs::read_dir(colmap.join("sparse/0")).unwrap() {
        let f = f.unwrap().path();
        std::fs::rename(&f, colmap.join("sparse").join(f.file_name().unwrap())).unwrap();
    }
    std::fs::remove_dir(colmap.join("sparse/0")).unwrap();
    let d = load(&colmap, Split::Train).unwrap();
    assert!(d.source.ends_with("sparse"), "{}", d.source.display());
    // An explicit model folder, anywhere.
    let elsewhere = dir.path().join("model");
    std::fs::rename(colmap.join("sparse"), &elsewhere).unwrap();
    expect_error(
        &colmap,
        &LoadOptions::default(),
        &["cannot tell the dataset format", "sparse/0/cameras"],
    );
    let opts = LoadOptions {
        colmap_model: Some(elsewhere.clone()),
        ..Default::default()
    };
    let d = load_with(&colmap, Split::Train, &opts).unwrap();
    assert_eq!(d.frames[3].camera.c2w, full.frames[3].camera.c2w);
    // Downscale 2 without images_2/: area-downscaled at load.
    let half = LoadOptions {
        downscale: 2,
        ..opts.clone()
    };
    let d = load_with(&colmap, Split::Train, &half).unwrap();
    assert_eq!((d.width, d.height), (16, 16));
    assert!(
        d.description.contains("downscaled 2x at load"),
        "{}",
        d.description
    );
    // With images_2/ the copies are used as they are, each camera scaled to
    // its copy.
    std::fs::create_dir_all(colmap.join("images_2")).unwrap();
    for f in std::fs::read_dir(colmap.join("images")).unwrap() {
        let small = Image::new(16, 16, 4, vec![200; 16 * 16 * 4]);
        let name = f.unwrap().file_name();
        std::fs::write(colmap.join("images_2").join(name), small.to_png()).unwrap();
    }
    let d = load_with(&colmap, Split::Train, &half).unwrap();
    assert!(d.description.contains("images_2"), "{}", d.description);
    let (k, k0) = (
        d.frames[0].camera.intrinsics,
        full.frames[0].camera.intrinsics,
    );
    assert_eq!((k.width, k.height), (16, 16));
    assert!((k.fx - k0.fx / 2.0).abs() < 1e-5 && (k.fy - k0.fy / 2.0).abs() < 1e-5);
    assert!((k.cy - k0.cy / 2.0).abs() < 1e-5);
    assert!(d.frames[0].image.pixels.iter().all(|&p| p == 200));
}

// ---------------------------------------------------------------------------
// Bad input: one test per case, each a clear error naming file and field.

/// Rewrites data line `nth` (0-based, comments skipped) of a text file.
fn edit_line(path: &Path, nth: usize, edit: impl Fn(&mut Vec<String>)) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut k = 0;
    let lines: Vec<String> = text
        .lines()
        .map(|l| {
            if l.starts_with('#') {
                return l.to_string();
            }
            k += 1;
            if k - 1 != nth {
                return l.to_string();
            }
            let mut w: Vec<String> = l.split_whitespace().map(String::from).collect();
            edit(&mut w);
            w.join(" ")
        })
        .collect();
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

#[test]
fn colmap_missing_image() {
    let dir = TempDir::new("missing-image");
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapText, false);
    std::fs::remove_file(colmap.join("images/train_004.png")).unwrap();
    expect_error(
        &colmap,
        &LoadOptions::default(),
        &[
            "images.txt",
            "images[IMAGE_ID=",
            "].NAME (line ",
            "train_004.png",
            "not found",
        ],
    );
}

#[test]
fn colmap_camera_id_that_points_nowhere() {
    let dir = TempDir::new("camera-id");
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapText, false);
    // Data line 2 is the second image's pose line.
    edit_line(&colmap.join("sparse/0/images.txt"), 2, |w| {
        w[8] = "99".into()
    });
    expect_error(
        &colmap,
        &LoadOptions::default(),
        &[
            "images.txt",
            "images[IMAGE_ID=2].CAMERA_ID",
            "camera 99 is not in cameras.txt",
        ],
    );
}

#[test]
fn colmap_image_id_that_points_nowhere() {
    let dir = TempDir::new("image-id");
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapBinary, false);
    let model_dir = colmap.join("sparse/0");
    let mut model = ColmapModel::read(&model_dir).unwrap();
    model.points3d[5].track[1].image_id = 777;
    let id = model.points3d[5].id;
    model.write_binary(&model_dir).unwrap();
    expect_error(
        &colmap,
        &LoadOptions::default(),
        &[
            "points3D.bin",
            &format!("points3D[POINT3D_ID={id}].TRACK[1].IMAGE_ID (byte "),
            "image 777 is not in images.bin",
        ],
    );
}

#[test]
fn colmap_unsupported_camera_model() {
    let dir = TempDir::new("model");
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapText, false);
    edit_line(&colmap.join("sparse/0/cameras.txt"), 0, |w| {
        w[1] = "OPENCV_FISHEYE".into();
        w.extend(["0.1", "0.01", "0.0", "0.0"].map(String::from));
    });
    let supported = "SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV";
    expect_error(
        &colmap,
        &LoadOptions::default(),
        &[
            "cameras.txt",
            "cameras[CAMERA_ID=1].MODEL (line 4)",
            "OPENCV_FISHEYE",
            supported,
        ],
    );
    // The same in binary, and a model id COLMAP does not define.
    let bin = generated(&dir, "colmap-bin", SceneFormat::ColmapBinary, true);
    let model_dir = bin.join("sparse/0");
    let mut model = ColmapModel::read(&model_dir).unwrap();
    model.cameras[0].model = vknerf::data::colmap::CameraModel::from_name("FULL_OPENCV").unwrap();
    model.cameras[0].params.resize(12, 0.0);
    model.write_binary(&model_dir).unwrap();
    expect_error(
        &bin,
        &LoadOptions::default(),
        &[
            "cameras.bin",
            "camera 1 uses the FULL_OPENCV model",
            supported,
        ],
    );
    let mut bytes = std::fs::read(model_dir.join("cameras.bin")).unwrap();
    bytes[12..16].copy_from_slice(&42i32.to_le_bytes());
    std::fs::write(model_dir.join("cameras.bin"), bytes).unwrap();
    expect_error(
        &bin,
        &LoadOptions::default(),
        &[
            "cameras.bin",
            "cameras[CAMERA_ID=1].MODEL (byte 8)",
            "model id 42",
        ],
    );
}

#[test]
fn colmap_truncated_binary_files() {
    let dir = TempDir::new("truncated");
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapBinary, false);
    for name in ["cameras.bin", "images.bin", "points3D.bin"] {
        let path = colmap.join("sparse/0").join(name);
        let whole = std::fs::read(&path).unwrap();
        let n = whole.len();
        for cut in [0, 5, 8, 12, 30, 73, n / 2, n - 9, n - 1] {
            std::fs::write(&path, &whole[..cut]).unwrap();
            let err = load(&colmap, Split::Train).expect_err("a truncated file loads");
            let msg = err.to_string();
            assert!(
                matches!(err, DatasetError::Truncated { .. }) && msg.contains(name),
                "{name} cut at {cut}: {msg}"
            );
            assert!(
                msg.contains("truncated") && msg.contains(&format!("the file has {cut}")),
                "{msg}"
            );
        }
        std::fs::write(&path, &whole).unwrap();
    }
    // A count larger than the file could hold is refused before allocating.
    let path = colmap.join("sparse/0/points3D.bin");
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    std::fs::write(&path, bytes).unwrap();
    expect_error(
        &colmap,
        &LoadOptions::default(),
        &[
            "points3D.bin",
            "number of points = 18446744073709551615",
            "truncated",
        ],
    );
}

#[test]
fn colmap_non_unit_or_nan_quaternion() {
    let dir = TempDir::new("quaternion");
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapText, false);
    let images = colmap.join("sparse/0/images.txt");
    let original = std::fs::read(&images).unwrap();
    edit_line(&images, 4, |w| w[1] = "1.5".into());
    expect_error(
        &colmap,
        &LoadOptions::default(),
        &[
            "images.txt",
            "images[IMAGE_ID=3].QW QX QY QZ (line 9)",
            "is not a unit quaternion",
        ],
    );
    std::fs::write(&images, original).unwrap();
    edit_line(&images, 4, |w| w[3] = "nan".into());
    expect_error(
        &colmap,
        &LoadOptions::default(),
        &[
            "images.txt",
            "images[IMAGE_ID=3].QW QX QY QZ",
            "NaN",
            "not a unit quaternion",
        ],
    );
}

#[test]
fn colmap_image_whose_size_contradicts_its_camera() {
    let dir = TempDir::new("image-size");
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapBinary, false);
    let wrong = Image::new(30, 32, 3, vec![9; 30 * 32 * 3]);
    std::fs::write(colmap.join("images/train_001.png"), wrong.to_png()).unwrap();
    expect_error(
        &colmap,
        &LoadOptions::default(),
        &[
            "images.bin",
            "].NAME",
            "train_001.png is 30x32",
            "WIDTH x HEIGHT in",
            "cameras.bin is 32x32",
        ],
    );
}

/// A `.npy` file with the given header fields and data bytes.
fn npy(descr: &str, fortran: bool, shape: &str, data: &[u8]) -> Vec<u8> {
    let f = if fortran { "True" } else { "False" };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': {f}, 'shape': {shape}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    out.extend(data);
    out
}

fn llff_capture(dir: &TempDir) -> (PathBuf, Vec<u8>) {
    let llff = generated(dir, "llff", SceneFormat::Llff, false);
    let bytes = std::fs::read(llff.join("poses_bounds.npy")).unwrap();
    (llff, bytes)
}

#[test]
fn llff_poses_bounds_of_the_wrong_shape() {
    let dir = TempDir::new("llff-shape");
    let (llff, _) = llff_capture(&dir);
    let zeros = vec![0u8; 12 * 15 * 8];
    std::fs::write(
        llff.join("poses_bounds.npy"),
        npy("<f8", false, "(12, 15)", &zeros),
    )
    .unwrap();
    expect_error(
        &llff,
        &LoadOptions::default(),
        &[
            "poses_bounds.npy",
            "field `shape`",
            "(12, 15) should be (number of images, 17)",
        ],
    );
    let flat = vec![0u8; 204 * 8];
    std::fs::write(
        llff.join("poses_bounds.npy"),
        npy("<f8", false, "(204,)", &flat),
    )
    .unwrap();
    expect_error(
        &llff,
        &LoadOptions::default(),
        &["poses_bounds.npy", "(204,) is not 2-D"],
    );
}

#[test]
fn llff_poses_bounds_of_the_wrong_dtype() {
    let dir = TempDir::new("llff-dtype");
    let (llff, _) = llff_capture(&dir);
    let data = vec![0u8; 12 * 17 * 8];
    std::fs::write(
        llff.join("poses_bounds.npy"),
        npy("<i8", false, "(12, 17)", &data),
    )
    .unwrap();
    expect_error(
        &llff,
        &LoadOptions::default(),
        &[
            "poses_bounds.npy",
            "field `descr`",
            "dtype '<i8' is not a float array",
        ],
    );
}

#[test]
fn llff_poses_bounds_in_fortran_order_or_truncated() {
    let dir = TempDir::new("llff-npy");
    let (llff, good) = llff_capture(&dir);
    let path = llff.join("poses_bounds.npy");
    let data = &good[good.len() - 12 * 17 * 8..];
    std::fs::write(&path, npy("<f8", true, "(12, 17)", data)).unwrap();
    expect_error(
        &llff,
        &LoadOptions::default(),
        &["poses_bounds.npy", "fortran_order", "Fortran"],
    );
    for cut in [3, 9, 40, good.len() - 8] {
        std::fs::write(&path, &good[..cut]).unwrap();
        let err = expect_error(
            &llff,
            &LoadOptions::default(),
            &["poses_bounds.npy", "truncated"],
        );
        assert!(matches!(err, DatasetError::Truncated { .. }), "{err:?}");
    }
}

#[test]
fn llff_row_count_differs_from_image_count() {
    let dir = TempDir::new("llff-rows");
    let (llff, _) = llff_capture(&dir);
    std::fs::remove_file(llff.join("images/val_001.png")).unwrap();
    expect_error(
        &llff,
        &LoadOptions::default(),
        &[
            "poses_bounds.npy",
            "12 rows for 11 images",
            "one row per image",
        ],
    );
}

#[test]
fn folder_whose_format_cannot_be_told() {
    let dir = TempDir::new("unknown");
    std::fs::write(dir.path().join("notes.txt"), "nothing here").unwrap();
    let err = expect_error(
        dir.path(),
        &LoadOptions::default(),
        &[
            "cannot tell the dataset format",
            "transforms.json",
            "poses_bounds.npy",
            "sparse/0/cameras.{bin,txt}",
            "--format blender|ngp|colmap|llff",
        ],
    );
    assert!(matches!(err, DatasetError::UnknownFormat { .. }), "{err:?}");
    // --format names what to read instead: here, what is missing.
    let opts = LoadOptions {
        format: Some(Format::Llff),
        ..Default::default()
    };
    expect_error(dir.path(), &opts, &["poses_bounds.npy", "not found"]);
}

// ---------------------------------------------------------------------------
// The real COLMAP model, or a generated one.

/// Reprojection of a model's observed points through the loaded cameras.
struct Reprojection {
    /// Observations with a 3D point.
    count: usize,
    /// Mean, 95th percentile and largest distance (pixels) from the
    /// keypoint to the loaded (normalised) camera's projection of the
    /// loaded (world-space) point.
    mean: f64,
    p95: f64,
    max: f64,
    /// Largest distance between that projection and COLMAP's own, computed
    /// from the raw model in f64 (`R X + T`, pinhole): what the loader loses.
    loader_max: f64,
    /// COLMAP's mean `ERROR` over the points.
    colmap_mean: f64,
}

/// Projects every observed point of the model in `model_dir` (loaded from
/// `dir`, both splits) with the loaded cameras and points.
fn reprojection(dir: &Path, model_dir: &Path) -> Reprojection {
    let model = ColmapModel::read(model_dir).unwrap();
    let mut frames = Vec::new();
    let mut points = Vec::new();
    for split in [Split::Train, Split::Val] {
        let d = load(dir, split).unwrap();
        assert_eq!(d.format, Format::Colmap);
        points = d.points.clone();
        frames.extend(d.frames);
    }
    assert_eq!(frames.len(), model.images.len());
    assert_eq!(points.len(), model.points3d.len());
    let index: std::collections::HashMap<u64, usize> = model
        .points3d
        .iter()
        .enumerate()
        .map(|(i, p)| (p.id, i))
        .collect();
    let (mut errors, mut loader_max) = (Vec::new(), 0f64);
    for img in &model.images {
        let f = frames
            .iter()
            .find(|f| f.file.file_name().unwrap().to_string_lossy() == img.name)
            .unwrap();
        let cam = model
            .cameras
            .iter()
            .find(|c| c.id == img.camera_id)
            .unwrap();
        let k = cam.intrinsics().unwrap();
        assert_eq!(
            k.distortion, None,
            "the raw projection below is a pinhole's"
        );
        for o in &img.points2d {
            let Some(id) = o.point3d_id else { continue };
            let i = index[&id];
            let px = f.camera.project(points[i].position).expect("in front");
            let (x, y) = (px.x as f64, px.y as f64);
            errors.push(((x - o.x).powi(2) + (y - o.y).powi(2)).sqrt());
            let c = img.rotation() * glam::DVec3::from(model.points3d[i].xyz)
                + glam::DVec3::from(img.tvec);
            let u = k.fx as f64 * c.x / c.z + k.cx as f64;
            let v = k.fy as f64 * c.y / c.z + k.cy as f64;
            loader_max = loader_max.max(((x - u).powi(2) + (y - v).powi(2)).sqrt());
        }
    }
    errors.sort_by(f64::total_cmp);
    let count = errors.len();
    let n = model.points3d.len().max(1) as f64;
    Reprojection {
        count,
        mean: errors.iter().sum::<f64>() / count as f64,
        p95: errors[(count - 1) * 95 / 100],
        max: errors[count - 1],
        loader_max,
        colmap_mean: model.points3d.iter().map(|p| p.error).sum::<f64>() / n,
    }
}

fn print_reprojection(what: &str, r: &Reprojection) {
    let px = |x: f64| {
        if x >= 0.01 {
            format!("{x:.3} px")
        } else {
            format!("{x:.2e} px")
        }
    };
    println!(
        "{what}: reprojection error over {} observations: mean {}, 95th percentile {}, max {} \
         (COLMAP's mean ERROR {}); loaded against raw f64 projection: at most {}",
        r.count,
        px(r.mean),
        px(r.p95),
        px(r.max),
        px(r.colmap_mean),
        px(r.loader_max)
    );
}

#[test]
fn real_colmap_model_loads_and_its_cameras_agree_with_its_points() {
    let real = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/colmap/test_colmap");
    if real.join("sparse/cameras.bin").is_file() {
        eprintln!("loading the shipped COLMAP model {}", real.display());
        // Auto-detected, no conversion step: sparse/ (image_undistorter's layout).
        let train = load(&real, Split::Train).unwrap();
        let val = load(&real, Split::Val).unwrap();
        println!("{}", train.description);
        assert_eq!((train.len(), val.len()), (20, 3));
        assert!(
            train.description.contains("COLMAP binary model"),
            "{}",
            train.description
        );
        // A camera per image; sizes differ by a few rows and are kept.
        let heights: std::collections::BTreeSet<u32> =
            train.frames.iter().map(|f| f.image.height).collect();
        assert!(
            heights.len() > 1 && heights.iter().all(|h| (656..=662).contains(h)),
            "{heights:?}"
        );
        assert_eq!(train.height, *heights.iter().max().unwrap());
        for f in &train.frames {
            let k = f.camera.intrinsics;
            assert_eq!((k.width, k.height), (f.image.width, f.image.height));
        }
        let r = reprojection(&real, &real.join("sparse"));
        print_reprojection("real COLMAP model", &r);
        // Imported, its frames of different sizes load back the same.
        let dir = TempDir::new("real-import");
        check_import(&real, &LoadOptions::default(), &dir, "imported", 23);
        // Measured (this test, 2 cores, release): 5931 observations, mean
        // 0.296 px, 95th percentile 0.737 px, max 1.279 px; the loaded
        // cameras and points project within 2.9e-4 px of COLMAP's own f64
        // projection of the raw model. So what is left is bundle adjustment's
        // residual (COLMAP's ERROR, 0.85 px on average, is in the 3031 px
        // originals: about 0.28 px at this 1000 px width). The bounds leave
        // about 1.5x over the measured figures, and 35x over the loader's own
        // loss; a wrong axis flip, a transposed rotation or a misplaced
        // principal point gives tens to hundreds of pixels.
        assert!(
            r.mean < 0.45 && r.p95 < 1.1 && r.max < 2.0,
            "{:.3} {:.3} {:.3}",
            r.mean,
            r.p95,
            r.max
        );
        assert!(r.loader_max < 0.01, "{}", r.loader_max);
    } else {
        eprintln!(
            "{} is absent: checking a generated COLMAP model instead",
            real.display()
        );
        let dir = TempDir::new("real-substitute");
        let colmap = generated(&dir, "colmap", SceneFormat::ColmapBinary, false);
        let r = reprojection(&colmap, &colmap.join("sparse/0"));
        print_reprojection("generated COLMAP model", &r);
        // The generated keypoints are exact projections, so only f32
        // rounding through the normalisation is left (measured: 4.6e-6 px at
        // most); 1e-3 px leaves 200x.
        assert!(
            r.max < 1e-3 && r.loader_max < 1e-3,
            "{} {}",
            r.max,
            r.loader_max
        );
    }
}

// ---------------------------------------------------------------------------
// import, then load.

fn check_import(source: &Path, opts: &LoadOptions, dir: &TempDir, name: &str, frames: usize) {
    let out = dir.path().join(name);
    let imported = vknerf::data::import(source, opts, &out).unwrap();
    assert_eq!(imported.frames, frames);
    for split in [Split::Train, Split::Val] {
        let a = load_with(source, split, opts).unwrap();
        let b = load(&out, split).unwrap();
        assert_eq!(b.format, Format::Ngp);
        assert_eq!(a.len(), b.len(), "{split}");
        assert_eq!((a.aabb, a.cascades, a.kind), (b.aabb, b.cascades, b.kind));
        assert_eq!((a.transform, a.ndc), (b.transform, b.ndc));
        for (f, g) in a.frames.iter().zip(&b.frames) {
            assert_eq!(
                std::fs::canonicalize(&f.file).unwrap(),
                std::fs::canonicalize(&g.file).unwrap()
            );
            assert_eq!(f.camera, g.camera, "{}", f.file.display());
            assert_eq!(f.bounds, g.bounds);
            assert_eq!(f.image, g.image);
        }
    }
}

#[test]
fn import_then_load_gives_back_the_same_cameras() {
    let dir = TempDir::new("import");
    // COLMAP: unbounded, cascades from the sparse points.
    let colmap = generated(&dir, "colmap", SceneFormat::ColmapText, false);
    check_import(
        &colmap,
        &LoadOptions::default(),
        &dir,
        "colmap-imported",
        12,
    );
    // LLFF, taken as forward-facing: NDC parameters and per-view bounds.
    let llff = generated(&dir, "llff", SceneFormat::Llff, false);
    let forward = LoadOptions {
        scene: Some(SceneKind::Forward),
        ..Default::default()
    };
    assert!(load_with(&llff, Split::Train, &forward)
        .unwrap()
        .ndc
        .is_some());
    check_import(&llff, &forward, &dir, "llff-imported", 12);
    // The imported JSON points at the original images and keeps coordinates.
    let doc: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.path().join("llff-imported/transforms.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(doc["scale"], 1.0);
    assert_eq!(doc["scene_kind"], "forward");
    let fp = doc["frames"][0]["file_path"].as_str().unwrap();
    assert!(fp.starts_with("../llff/images/"), "{fp}");
    // --downscale without images_N copies cannot be imported.
    let err = vknerf::data::import(&colmap, &LoadOptions::downscaled(2), &dir.path().join("x"))
        .unwrap_err();
    assert!(err.to_string().contains("images_2"), "{err}");
}
