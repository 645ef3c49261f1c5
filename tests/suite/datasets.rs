//! Dataset loaders: the Blender and Instant-NGP formats, every malformed
//! input's error (naming file and field), downscaling, and the shipped fox
//! scene (or, without it, a generated substitute in the same format).

use std::path::{Path, PathBuf};

use glam::{Mat4, Vec3};
use serde_json::{json, Value};
use vknerf::data::normalize::{MIN_UNBOUNDED_CASCADES, NDC_AABB};
use vknerf::data::{
    load, load_blender, load_ngp, Camera, Dataset, DatasetError, Distortion, Format, Image,
    Intrinsics, SceneKind, Split, BLENDER_AABB, NGP_DEFAULT_SCALE,
};
use vknerf::scene::generator::render_view;
use vknerf::scene::{generate, GenerateOptions, Ray, Scene};

/// A fresh folder under the temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        use std::sync::atomic::{AtomicUsize, Ordering};
        static N: AtomicUsize = AtomicUsize::new(0);
        let p = std::env::temp_dir().join(format!(
            "vknerf-test-datasets-{name}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        TempDir(p)
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn write(path: &Path, bytes: &[u8]) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, bytes).unwrap();
}

fn solid(w: u32, h: u32, rgba: [u8; 4]) -> Image {
    Image::new(
        w,
        h,
        4,
        rgba.iter()
            .copied()
            .cycle()
            .take((w * h * 4) as usize)
            .collect(),
    )
}

fn identity_at(z: f32) -> Vec<Vec<f64>> {
    vec![
        vec![1.0, 0.0, 0.0, 0.0],
        vec![0.0, 1.0, 0.0, 0.0],
        vec![0.0, 0.0, 1.0, z as f64],
        vec![0.0, 0.0, 0.0, 1.0],
    ]
}

/// A small valid Blender folder: `n` 8x6 frames in the train split.
fn blender_folder(name: &str, n: usize) -> (TempDir, Value) {
    let dir = TempDir::new(name);
    let frames: Vec<Value> = (0..n)
        .map(|i| {
            write(
                &dir.path().join(format!("train/r_{i}.png")),
                &solid(8, 6, [10 * i as u8, 20, 30, 255]).to_png(),
            );
            json!({"file_path": format!("./train/r_{i}"), "rotation": 0.1, "transform_matrix": identity_at(4.0 + i as f32)})
        })
        .collect();
    let doc = json!({"camera_angle_x": 0.6911112070083618, "frames": frames});
    write_json(&dir.path().join("transforms_train.json"), &doc);
    (dir, doc)
}

fn write_json(path: &Path, v: &Value) {
    write(path, serde_json::to_string_pretty(v).unwrap().as_bytes());
}

fn train_json(dir: &TempDir) -> PathBuf {
    dir.path().join("transforms_train.json")
}

/// Loads the train split, expecting an error; checks its message names the
/// file and every one of `words`.
fn expect_error(dir: &TempDir, words: &[&str]) -> DatasetError {
    let err = load_blender(dir.path(), Split::Train, 1).expect_err("loading should fail");
    let msg = err.to_string();
    assert!(
        msg.contains("transforms_train.json"),
        "message does not name the file: {msg}"
    );
    for w in words {
        assert!(msg.contains(w), "message does not contain {w:?}: {msg}");
    }
    err
}

#[test]
fn blender_valid_folder_loads() {
    let (dir, _) = blender_folder("valid", 3);
    let d = load_blender(dir.path(), Split::Train, 1).unwrap();
    assert_eq!(d.format, Format::Blender);
    assert_eq!((d.len(), d.width, d.height), (3, 8, 6));
    assert_eq!(d.aabb, BLENDER_AABB);
    assert_eq!(d.background, [1.0; 3]);
    let k = d.frames[0].camera.intrinsics;
    let f = 0.5 * 8.0 / (0.5f64 * 0.6911112070083618).tan();
    assert!((k.fx as f64 - f).abs() < 1e-4 && k.fy == k.fx);
    assert_eq!((k.cx, k.cy, k.distortion), (4.0, 3.0, None));
    assert_eq!(d.frames[2].camera.origin(), Vec3::new(0.0, 0.0, 6.0));
    assert_eq!(d.frames[1].image.rgba(3, 2), [10, 20, 30, 255]);
    assert!(d.frames[1].file.ends_with("train/r_1.png"));
    // load() detects the format; a scene_aabb key overrides the box.
    let d2 = load(dir.path(), Split::Train, 1).unwrap();
    assert_eq!(d2.len(), 3);
    let aabb = vknerf::data::Aabb::new(Vec3::splat(-2.0), Vec3::splat(3.0));
    assert_eq!(d2.with_aabb(aabb).aabb, aabb);
}

#[test]
fn file_path_with_extension_is_used_as_given() {
    let (dir, mut doc) = blender_folder("ext", 2);
    doc["frames"][0]["file_path"] = json!("train/r_0.png");
    doc["scene_aabb"] = json!([[-1, -1, -1], [1, 1, 1]]);
    write_json(&train_json(&dir), &doc);
    let d = load_blender(dir.path(), Split::Train, 1).unwrap();
    assert!(d.frames[0].file.ends_with("train/r_0.png"));
    assert_eq!(d.aabb.max, Vec3::ONE);
}

#[test]
fn missing_transforms_file() {
    let dir = TempDir::new("nofile");
    let err = expect_error(&dir, &["not found"]);
    assert!(matches!(err, DatasetError::MissingFile { .. }), "{err:?}");
    let err = load_blender(&dir.path().join("nowhere"), Split::Val, 1).unwrap_err();
    assert!(err.to_string().contains("transforms_val.json"), "{err}");
}

#[test]
fn malformed_json_reports_line_and_column() {
    let (dir, _) = blender_folder("badjson", 1);
    write(
        &train_json(&dir),
        b"{\n  \"camera_angle_x\": 0.69,\n  \"frames\": [ }\n",
    );
    let err = expect_error(&dir, &["malformed JSON", ":3:"]);
    match err {
        DatasetError::Json { line, column, .. } => assert_eq!((line, column), (3, 15)),
        e => panic!("{e:?}"),
    }
}

#[test]
fn missing_camera_angle_x() {
    let (dir, mut doc) = blender_folder("noangle", 1);
    doc.as_object_mut().unwrap().remove("camera_angle_x");
    write_json(&train_json(&dir), &doc);
    let err = expect_error(&dir, &["camera_angle_x", "missing"]);
    assert!(
        matches!(err, DatasetError::MissingField { ref field, .. } if field == "camera_angle_x")
    );
}

#[test]
fn wrong_types_name_the_field() {
    let (dir, mut doc) = blender_folder("types", 2);
    doc["camera_angle_x"] = json!("wide");
    write_json(&train_json(&dir), &doc);
    expect_error(&dir, &["camera_angle_x", "a number", "\"wide\""]);
    doc["camera_angle_x"] = json!(0.7);
    doc["frames"][1]["transform_matrix"] = json!([[1, 0, 0], [0, 1, 0]]);
    write_json(&train_json(&dir), &doc);
    expect_error(&dir, &["frames[1].transform_matrix", "4x4"]);
    doc["frames"][1]["transform_matrix"] = json!(identity_at(1.0));
    doc["frames"][1]["file_path"] = json!(3);
    write_json(&train_json(&dir), &doc);
    expect_error(&dir, &["frames[1].file_path", "a string"]);
    doc["frames"] = json!({"a": 1});
    write_json(&train_json(&dir), &doc);
    expect_error(&dir, &["`frames`", "an array"]);
    doc["camera_angle_x"] = json!(7.0);
    write_json(&train_json(&dir), &doc);
    expect_error(&dir, &["camera_angle_x", "field of view"]);
}

#[test]
fn missing_image() {
    let (dir, _) = blender_folder("noimage", 3);
    std::fs::remove_file(dir.path().join("train/r_1.png")).unwrap();
    let err = expect_error(
        &dir,
        &["frames[1].file_path", "r_1", "not found", "r_1.png"],
    );
    assert!(matches!(err, DatasetError::MissingImage { .. }), "{err:?}");
}

#[test]
fn undecodable_image() {
    let (dir, _) = blender_folder("garbage", 2);
    write(&dir.path().join("train/r_1.png"), b"not a png");
    let err = load_blender(dir.path(), Split::Train, 1).unwrap_err();
    assert!(matches!(err, DatasetError::ImageDecode { .. }), "{err:?}");
    assert!(err.to_string().contains("r_1.png"), "{err}");
}

#[test]
fn mixed_image_sizes() {
    let (dir, _) = blender_folder("mixed", 3);
    write(
        &dir.path().join("train/r_2.png"),
        &solid(6, 6, [1, 2, 3, 255]).to_png(),
    );
    let err = expect_error(&dir, &["frames[2].file_path", "6x6", "8x6", "r_0.png"]);
    assert!(matches!(err, DatasetError::ImageSize { .. }), "{err:?}");
}

#[test]
fn singular_matrix() {
    let (dir, mut doc) = blender_folder("singular", 2);
    doc["frames"][1]["transform_matrix"] =
        json!([[1, 0, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]]);
    write_json(&train_json(&dir), &doc);
    let err = expect_error(&dir, &["frames[1].transform_matrix", "singular"]);
    assert!(matches!(err, DatasetError::Singular { .. }), "{err:?}");
}

#[test]
fn nan_in_matrix() {
    let (dir, doc) = blender_folder("nan", 2);
    // Python's json.dump writes NaN as a bare token.
    let text = serde_json::to_string_pretty(&doc)
        .unwrap()
        .replacen("4.0", "NaN", 1);
    assert!(text.contains("NaN"));
    write(&train_json(&dir), text.as_bytes());
    let err = expect_error(
        &dir,
        &["frames[0].transform_matrix", "non-finite", "NaN", "row 2"],
    );
    assert!(
        matches!(
            err,
            DatasetError::NonFinite {
                row: 2,
                column: 3,
                ..
            }
        ),
        "{err:?}"
    );
    // Infinity elsewhere, in a scalar field.
    let text =
        serde_json::to_string_pretty(&doc)
            .unwrap()
            .replacen("0.6911112070083618", "-Infinity", 1);
    write(&train_json(&dir), text.as_bytes());
    expect_error(&dir, &["camera_angle_x", "-Infinity", "finite"]);
}

#[test]
fn blender_layout_keys_load() {
    let (dir, mut doc) = blender_folder("layout", 2);
    // Without the keys: an object scene.
    let d = load_blender(dir.path(), Split::Train, 1).unwrap();
    assert_eq!((d.kind, d.cascades, d.ndc), (SceneKind::Object, 1, None));
    assert!(d.frames.iter().all(|f| f.bounds.is_none()));
    doc["scene_kind"] = json!("unbounded");
    doc["cascades"] = json!(6);
    doc["frames"][1]["bounds"] = json!([0.5, 30.0]);
    write_json(&train_json(&dir), &doc);
    let d = load_blender(dir.path(), Split::Train, 1).unwrap();
    assert_eq!((d.kind, d.cascades, d.ndc), (SceneKind::Unbounded, 6, None));
    assert_eq!(d.aabb, BLENDER_AABB);
    assert_eq!(d.frames[0].bounds, None);
    assert_eq!(d.frames[1].bounds, Some([0.5, 30.0]));
    // An unbounded scene without `cascades` gets the fewest normalize gives.
    doc.as_object_mut().unwrap().remove("cascades");
    write_json(&train_json(&dir), &doc);
    let d = load_blender(dir.path(), Split::Train, 1).unwrap();
    assert_eq!(d.cascades, MIN_UNBOUNDED_CASCADES);
    // Forward: `ndc` as written, else from camera_angle_x; the NDC box.
    doc["scene_kind"] = json!("forward");
    doc["ndc"] = json!({"near": 1.0, "fx_ndc": 2.5, "fy_ndc": 3.25});
    write_json(&train_json(&dir), &doc);
    let d = load_blender(dir.path(), Split::Train, 2).unwrap();
    assert_eq!((d.kind, d.cascades), (SceneKind::Forward, 1));
    let ndc = d.ndc.unwrap();
    assert_eq!((ndc.near, ndc.fx_ndc, ndc.fy_ndc), (1.0, 2.5, 3.25));
    assert_eq!(d.aabb, NDC_AABB);
    doc.as_object_mut().unwrap().remove("ndc");
    write_json(&train_json(&dir), &doc);
    let d = load_blender(dir.path(), Split::Train, 2).unwrap();
    let ndc = d.ndc.unwrap();
    let fx = 1.0 / (0.5f64 * 0.6911112070083618).tan();
    assert_eq!(ndc.near, 1.0);
    // 8x6 images: fy = fx in pixels, so fy_ndc = fx_ndc * 8 / 6.
    assert!((ndc.fx_ndc as f64 - fx).abs() < 1e-5, "{ndc:?}");
    assert!((ndc.fy_ndc as f64 - fx * 8.0 / 6.0).abs() < 1e-5, "{ndc:?}");
}

#[test]
fn blender_bad_layout_keys_name_the_field() {
    let (dir, doc) = blender_folder("badlayout", 2);
    let forward = |edit: &dyn Fn(&mut Value)| {
        let mut d = doc.clone();
        d["scene_kind"] = json!("forward");
        d["ndc"] = json!({"near": 1.0, "fx_ndc": 2.0, "fy_ndc": 2.0});
        edit(&mut d);
        write_json(&train_json(&dir), &d);
    };
    forward(&|d| d["scene_kind"] = json!("sideways"));
    expect_error(
        &dir,
        &["`scene_kind`", "sideways", "object, forward or unbounded"],
    );
    forward(&|d| d["scene_kind"] = json!(3));
    expect_error(&dir, &["`scene_kind`", "a string"]);
    for bad in [json!(0), json!(9), json!(2.5), json!(-1)] {
        forward(&|d| d["cascades"] = bad.clone());
        expect_error(&dir, &["`cascades`", "1 to 8"]);
    }
    forward(&|d| d["ndc"]["near"] = json!(-1.0));
    expect_error(&dir, &["`ndc.near`", "positive"]);
    forward(&|d| d["ndc"]["fx_ndc"] = json!(0.0));
    expect_error(&dir, &["`ndc.fx_ndc`", "positive"]);
    forward(&|d| {
        d["ndc"].as_object_mut().unwrap().remove("fy_ndc");
    });
    expect_error(&dir, &["missing field `ndc.fy_ndc`"]);
    forward(&|d| d["ndc"] = json!([1.0, 2.0, 2.0]));
    expect_error(&dir, &["`ndc`", "an object"]);
    forward(&|d| d["scene_kind"] = json!("unbounded"));
    expect_error(&dir, &["`ndc`", "forward", "unbounded"]);
    for bad in [
        json!([2.0, 1.0]),
        json!([0.0, 1.0]),
        json!([-1.0, 1.0]),
        json!([1.0, 1.0]),
    ] {
        forward(&|d| d["frames"][1]["bounds"] = bad.clone());
        expect_error(&dir, &["`frames[1].bounds`", "0 < near < far"]);
    }
    forward(&|d| d["frames"][0]["bounds"] = json!([1.0]));
    expect_error(&dir, &["`frames[0].bounds`", "[near, far]"]);
    forward(&|d| d["frames"][0]["bounds"] = json!([1.0, "far"]));
    expect_error(&dir, &["`frames[0].bounds[1]`", "a number"]);
}

#[test]
fn empty_frames_list() {
    let (dir, mut doc) = blender_folder("empty", 1);
    doc["frames"] = json!([]);
    write_json(&train_json(&dir), &doc);
    let err = expect_error(&dir, &["train", "no frames", "`frames`"]);
    assert!(matches!(err, DatasetError::EmptySplit { .. }), "{err:?}");
}

#[test]
fn test_only_folder_loads_test() {
    let dir = TempDir::new("testonly");
    let opts = GenerateOptions {
        views: 4,
        size: 24,
        seed: 3,
        motion: None,
        specular: false,
    };
    generate(dir.path(), &opts).unwrap();
    for s in ["train", "val"] {
        std::fs::remove_file(dir.path().join(format!("transforms_{s}.json"))).unwrap();
        std::fs::remove_dir_all(dir.path().join(s)).unwrap();
    }
    let d = load_blender(dir.path(), Split::Test, 1).unwrap();
    assert_eq!((d.len(), d.width, d.split), (1, 24, Split::Test));
    let err = load_blender(dir.path(), Split::Train, 1).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.contains("transforms_train.json") && msg.contains("has only transforms_test.json"),
        "{msg}"
    );
}

#[test]
fn downscale_halves_intrinsics_and_averages_pixels() {
    let dir = TempDir::new("downscale");
    // 4x2 RGBA: left block two opaque pixels (red, blue) and two transparent;
    // right block four opaque greys 10, 20, 30, 40.
    #[rustfmt::skip]
    let px = vec![
        255, 0, 0, 255,   0, 0, 0, 0,        10, 10, 10, 255,  20, 20, 20, 255,
        0, 0, 0, 0,       0, 0, 255, 255,    30, 30, 30, 255,  41, 41, 41, 255,
    ];
    write(
        &dir.path().join("train/a.png"),
        &Image::new(4, 2, 4, px).to_png(),
    );
    let doc = json!({"camera_angle_x": 1.0, "frames": [{"file_path": "train/a", "transform_matrix": identity_at(2.0)}]});
    write_json(&train_json(&dir), &doc);
    let full = load_blender(dir.path(), Split::Train, 1).unwrap();
    let half = load_blender(dir.path(), Split::Train, 2).unwrap();
    let (k1, k2) = (
        full.frames[0].camera.intrinsics,
        half.frames[0].camera.intrinsics,
    );
    assert_eq!((half.width, half.height, half.downscale), (2, 1, 2));
    assert!((k2.fx - k1.fx / 2.0).abs() < 1e-5 && (k2.fy - k1.fy / 2.0).abs() < 1e-5);
    assert_eq!((k2.cx, k2.cy), (k1.cx / 2.0, k1.cy / 2.0));
    let img = &half.frames[0].image;
    // Premultiplied average: colour of the opaque half, alpha one half.
    assert_eq!(img.rgba(0, 0), [128, 0, 128, 128]);
    assert_eq!(img.rgba(1, 0), [25, 25, 25, 255]);
    // Ray through the same physical point stays the same.
    let (_, d1) = full.frames[0].camera.ray(1.0, 1.0);
    let (_, d2) = half.frames[0].camera.ray(0.5, 0.5);
    assert!((d1 - d2).length() < 1e-6);
    // Factor 3 does not divide 4x2 width... and leaves no row: an error.
    let err = load_blender(dir.path(), Split::Train, 3).unwrap_err();
    assert!(
        matches!(err, DatasetError::Downscale { factor: 3, .. }),
        "{err:?}"
    );
    assert!(matches!(
        load_blender(dir.path(), Split::Train, 0).unwrap_err(),
        DatasetError::Downscale { factor: 0, .. }
    ));
    // A factor that does not divide the size crops, with a warning.
    write(
        &dir.path().join("train/a.png"),
        &solid(5, 4, [9, 9, 9, 255]).to_png(),
    );
    let d = load_blender(dir.path(), Split::Train, 2).unwrap();
    assert_eq!((d.width, d.height), (2, 2));
    assert!(
        d.warnings.len() == 1 && d.warnings[0].contains("cropped"),
        "{:?}",
        d.warnings
    );
}

#[test]
fn rgb_f32_composites_on_the_background() {
    let img = Image::new(2, 1, 4, vec![255, 0, 0, 255, 200, 100, 0, 0]);
    assert_eq!(img.rgb_f32([1.0; 3]), vec![1.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
    assert_eq!(img.rgb_f32([0.0; 3]), vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let half = Image::new(1, 1, 4, vec![255, 255, 255, 51]);
    let v = half.rgb_f32([0.0; 3]);
    assert!((v[0] - 0.2).abs() < 1e-6);
}

// ---------------------------------------------------------------------------
// Instant-NGP format.

/// Writes an ngp dataset of the analytic scene: `n` listed frames, the ones
/// in `missing` without an image, images `w x h` rendered through `camera`s
/// with distortion, JPEG or PNG. Returns the NeRF-convention cameras (before
/// ngp's scale/offset) and the sorted file names present.
fn ngp_scene(
    dir: &Path,
    n: usize,
    missing: &[usize],
    (w, h): (u32, u32),
    jpeg: bool,
    extra: impl Fn(usize, &mut Value),
) -> Vec<Camera> {
    let scene = Scene::builtin();
    let dist = Distortion {
        k1: 0.05,
        k2: -0.08,
        p1: -0.001,
        p2: 0.0002,
    };
    let k = Intrinsics {
        width: w,
        height: h,
        fx: 0.9 * w as f32,
        fy: 0.9 * w as f32 * 1.01,
        cx: 0.5 * w as f32 + 1.5,
        cy: 0.5 * h as f32 - 2.0,
        distortion: Some(dist),
    };
    let mut cams = Vec::new();
    let mut frames = Vec::new();
    for i in 0..n {
        let az = i as f32 * 0.7;
        let eye = Vec3::new(3.0 * az.cos(), 3.0 * az.sin(), 1.2);
        let cam = Camera::look_at(k, eye, Vec3::ZERO, Vec3::Z);
        let name = format!("images/{:04}.{}", i + 1, if jpeg { "jpg" } else { "png" });
        if !missing.contains(&i) {
            let (img, _) = render_view(&scene, &cam);
            let bytes = if jpeg {
                img.to_jpeg(95)
            } else {
                img.to_rgba().to_png()
            };
            write(&dir.join(&name), &bytes);
        }
        let rows: Vec<Vec<f64>> = cam
            .transform_rows()
            .iter()
            .map(|r| r.iter().map(|&x| x as f64).collect())
            .collect();
        let mut f = json!({"file_path": name, "sharpness": 30.0, "transform_matrix": rows});
        extra(i, &mut f);
        frames.push(f);
        cams.push(cam);
    }
    // List the frames out of order: the loader sorts by file_path.
    frames.reverse();
    let doc = json!({
        "camera_angle_x": 1.0, "camera_angle_y": 1.5,
        "fl_x": k.fx, "fl_y": k.fy, "cx": k.cx, "cy": k.cy,
        "k1": dist.k1, "k2": dist.k2, "p1": dist.p1, "p2": dist.p2,
        "w": w as f64, "h": h as f64, "aabb_scale": 4,
        "frames": frames,
    });
    write_json(&dir.join("transforms.json"), &doc);
    cams
}

/// The checks a fox-like dataset (real or substitute) must pass.
fn check_fox_like(dir: &Path, listed: usize, present: usize, size: (u32, u32), downscale: u32) {
    let train = load_ngp(dir, Split::Train, downscale).unwrap();
    let test = load_ngp(dir, Split::Test, downscale).unwrap();
    let val = load_ngp(dir, Split::Val, downscale).unwrap();
    let held = present.div_ceil(8);
    assert_eq!(
        (train.len(), test.len(), val.len()),
        (present - held, held, held)
    );
    assert_eq!(train.format, Format::Ngp);
    for d in [&train, &test] {
        assert_eq!(
            (d.width, d.height),
            (size.0 / downscale, size.1 / downscale)
        );
        // One warning that counts the missing frames.
        let missing = listed - present;
        let w: Vec<_> = d
            .warnings
            .iter()
            .filter(|w| w.contains("no image file"))
            .collect();
        assert_eq!(w.len(), (missing > 0) as usize, "{:?}", d.warnings);
        if missing > 0 {
            assert!(
                w[0].contains(&format!("{missing} of {listed} frames")),
                "{}",
                w[0]
            );
        }
        // aabb_scale 4: the unit cube and two cascades out to side 4.
        assert_eq!(d.aabb.center(), Vec3::splat(0.5));
        assert_eq!(d.aabb.size(), Vec3::ONE);
        assert_eq!(d.cascades, 3);
        assert_eq!(d.kind, vknerf::data::SceneKind::Unbounded);
        assert_eq!(d.domain().size(), Vec3::splat(4.0));
        for f in &d.frames {
            let k = f.camera.intrinsics;
            assert!(k.distortion.is_some());
            assert_eq!((k.width, k.height), (d.width, d.height));
            // Every camera sits in the scene box and its central ray passes
            // near the box centre (all views look at the object).
            assert!(
                d.domain().contains(f.camera.origin()),
                "{}",
                f.camera.origin()
            );
            let (o, dir) = f.camera.ray(k.cx, k.cy);
            let c = Vec3::splat(0.5) - o;
            let miss = (c - dir * c.dot(dir)).length();
            assert!(
                miss < 0.5,
                "central ray of {} passes {miss} from the centre",
                f.file.display()
            );
        }
    }
    // Train and test are disjoint, sorted by file name, every 8th held out.
    let mut all: Vec<PathBuf> = train
        .frames
        .iter()
        .chain(&test.frames)
        .map(|f| f.file.clone())
        .collect();
    all.sort();
    let mut t: Vec<_> = test.frames.iter().map(|f| f.file.clone()).collect();
    t.sort();
    let expect: Vec<_> = all.iter().step_by(8).cloned().collect();
    assert_eq!(t, expect);
}

#[test]
fn ngp_synthetic_with_per_frame_intrinsics_distortion_and_missing_image() {
    let dir = TempDir::new("ngp");
    let (w, h) = (40u32, 30u32);
    let cams = ngp_scene(dir.path(), 11, &[3], (w, h), false, |i, f| {
        if i == 5 {
            // Per-frame intrinsics override the top level.
            f["fl_x"] = json!(30.0);
            f["fl_y"] = json!(31.0);
            f["cx"] = json!(19.0);
            f["k1"] = json!(0.0);
        }
    });
    let train = load_ngp(dir.path(), Split::Train, 1).unwrap();
    let test = load_ngp(&dir.path().join("transforms.json"), Split::Test, 1).unwrap();
    // 10 images: sorted 0001..0011 without 0004; held out: index 0 and 8.
    assert_eq!((train.len(), test.len()), (8, 2));
    let names: Vec<String> = test
        .frames
        .iter()
        .map(|f| f.file.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["0001.png", "0010.png"]);
    assert_eq!(train.warnings.len(), 1);
    assert!(
        train.warnings[0].contains("1 of 11 frames"),
        "{}",
        train.warnings[0]
    );
    assert!(
        train.warnings[0].contains("0004.png"),
        "{}",
        train.warnings[0]
    );
    let f6 = train
        .frames
        .iter()
        .find(|f| f.file.ends_with("0006.png"))
        .unwrap();
    let k = f6.camera.intrinsics;
    assert_eq!((k.fx, k.fy, k.cx), (30.0, 31.0, 19.0));
    assert_eq!(k.cy, 0.5 * h as f32 - 2.0);
    let d = k.distortion.unwrap();
    assert_eq!((d.k1, d.k2), (0.0, -0.08));
    // Pose: rotation kept, position scaled by 0.33 and offset by 0.5.
    let f1 = &test.frames[0];
    let c0 = &cams[0];
    assert_eq!(f1.camera.rotation(), c0.rotation());
    let want = c0.origin() * NGP_DEFAULT_SCALE + Vec3::splat(0.5);
    assert!((f1.camera.origin() - want).length() < 1e-6);
    // The distorted camera's rays hit the scene where the image is opaque:
    // undistortion inverts the distortion the renderer applied.
    let scene = Scene::builtin();
    for f in train
        .frames
        .iter()
        .filter(|f| !f.file.ends_with("0006.png"))
    {
        let idx: usize = f
            .file
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .parse::<usize>()
            .unwrap()
            - 1;
        let orig = &cams[idx];
        for y in 0..h {
            for x in 0..w {
                let a = f.image.rgba(x, y)[3];
                if a == 0 || a == 255 {
                    let (o, dir) = f.camera.ray(x as f32 + 0.5, y as f32 + 0.5);
                    // Back to the scene's coordinates.
                    let o = (o - Vec3::splat(0.5)) / NGP_DEFAULT_SCALE;
                    assert!((o - orig.origin()).length() < 1e-4);
                    let hit = scene.intersect(&Ray { origin: o, dir }).is_some();
                    assert_eq!(hit, a == 255, "{} ({x}, {y}) alpha {a}", f.file.display());
                }
            }
        }
    }
    // A downscaled load matches.
    let half = load_ngp(dir.path(), Split::Train, 2).unwrap();
    assert_eq!((half.width, half.height), (20, 15));
    assert_eq!(
        half.frames[0].camera.intrinsics.fx,
        train.frames[0].camera.intrinsics.fx / 2.0
    );
    // load() picks the ngp loader for a folder with transforms.json.
    assert_eq!(
        load(dir.path(), Split::Train, 1).unwrap().format,
        Format::Ngp
    );
}

#[test]
fn ngp_errors_name_file_and_field() {
    let dir = TempDir::new("ngp-errors");
    ngp_scene(dir.path(), 3, &[], (16, 12), false, |_, _| {});
    let path = dir.path().join("transforms.json");
    let doc: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let check = |edit: &dyn Fn(&mut Value), words: &[&str]| {
        let mut d = doc.clone();
        edit(&mut d);
        write_json(&path, &d);
        let err = load_ngp(dir.path(), Split::Train, 1).expect_err("should fail");
        let msg = err.to_string();
        assert!(msg.contains("transforms.json"), "{msg}");
        for w in words {
            assert!(msg.contains(w), "{w:?} not in: {msg}");
        }
    };
    check(
        &|d| d["w"] = json!(17.0),
        &["frames[", "16x12", "17x12", "`w`"],
    );
    check(
        &|d| d["aabb_scale"] = json!(3),
        &["aabb_scale", "power of two"],
    );
    check(
        &|d| d["frames"][1]["k3"] = json!(0.1),
        &["frames[1].k3", "k1 k2 p1 p2"],
    );
    check(
        &|d| d["camera_model"] = json!("OPENCV_FISHEYE"),
        &["camera_model", "OPENCV_FISHEYE"],
    );
    check(
        &|d| {
            for key in ["fl_x", "fl_y", "camera_angle_x", "camera_angle_y"] {
                d.as_object_mut().unwrap().remove(key);
            }
        },
        &["fl_x", "focal length"],
    );
    check(
        &|d| d["frames"][2]["transform_matrix"][0][0] = json!("x"),
        &["frames[2].transform_matrix[0][0]", "a number"],
    );
    check(&|d| d["frames"] = json!([]), &["no frames"]);
    check(
        &|d| {
            for (i, f) in d["frames"].as_array_mut().unwrap().iter_mut().enumerate() {
                f["file_path"] = json!(format!("images/none{i}.png"));
            }
        },
        &["none of the 3 frames has an image file"],
    );
    // One frame: train is empty.
    check(
        &|d| d["frames"].as_array_mut().unwrap().truncate(1),
        &["split 'train' has no frames"],
    );
    let err = load_ngp(&dir.path().join("nope"), Split::Train, 1).unwrap_err();
    assert!(matches!(err, DatasetError::MissingFile { .. }), "{err:?}");
}

#[test]
fn fox_or_its_substitute_loads() {
    let fox = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/instant_ngp/fox");
    if fox.join("transforms.json").is_file() {
        eprintln!("loading the shipped fox scene from {}", fox.display());
        check_fox_like(&fox, 67, 50, (1080, 1920), 4);
        let d = load_ngp(&fox, Split::Train, 4).unwrap();
        let k = d.frames[0].camera.intrinsics;
        assert!((k.fx - 1375.52 / 4.0).abs() < 1e-3 && (k.cy - 965.268 / 4.0).abs() < 1e-3);
        let dist = k.distortion.unwrap();
        assert_eq!((dist.k1, dist.p2), (0.0578421, 0.00015575));
        assert!(!d.frames[0].image.has_alpha());
    } else {
        eprintln!(
            "{} is absent: checking a generated fox-like substitute",
            fox.display()
        );
        let dir = TempDir::new("fox-substitute");
        let missing = [4, 15, 16, 23];
        ngp_scene(dir.path(), 24, &missing, (48, 64), true, |_, _| {});
        check_fox_like(dir.path(), 24, 20, (48, 64), 2);
    }
}

#[test]
fn ngp_coordinate_helpers_match_instant_ngp() {
    // nerf_matrix_to_ngp without scale: flip camera Y/Z, cycle world axes.
    let m = Mat4::from_cols_array_2d(&[
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0, 0.0],
        [1.0, 2.0, 3.0, 1.0],
    ]);
    let n = vknerf::data::ngp::to_instant_ngp_matrix(&m);
    assert_eq!(n.w_axis.truncate(), Vec3::new(2.0, 3.0, 1.0));
    assert_eq!(n.y_axis.truncate(), -Vec3::new(0.0, 1.0, 0.0));
    assert_eq!(
        vknerf::data::ngp::to_instant_ngp_axes(Vec3::new(1.0, 2.0, 3.0)),
        Vec3::new(2.0, 3.0, 1.0)
    );
}

#[allow(dead_code)]
fn _uses(_: &Dataset) {}

/// Mip-NeRF's multiscale split (`data::multiscale`): every frame at 1, 1/2,
/// 1/4 and 1/8 scale, scale-major; each copy's camera puts its pixel `i`'s
/// centre on the loaded image's point `n (i + 0.5)` (the same ray); its
/// image, composited on white, is the block mean of the loaded one within
/// 8-bit rounding (premultiplied alpha: up to 1/255 from rounding the colour
/// and alpha bytes, bounded here by 2.5/255); and the training draw gives
/// each scale a quarter of the rays, which makes the unweighted batch loss
/// Mip-NeRF's area-weighted one (the module's argument).
#[test]
fn multiscale_copies_are_box_filtered_and_share_the_draw() {
    use vknerf::data::multiscale::{multiscale, scales_of, MULTISCALE_LEVELS};
    let dir = TempDir::new("multiscale");
    let opts = GenerateOptions {
        views: 6,
        size: 64,
        seed: 5,
        motion: None,
        specular: false,
    };
    generate(dir.path(), &opts).unwrap();
    let base = load(dir.path(), Split::Train, 1).unwrap();
    let ms = multiscale(&base, MULTISCALE_LEVELS).unwrap();
    let n = base.frames.len();
    assert_eq!(ms.frames.len(), 4 * n);
    assert_eq!(scales_of(&ms.frames), [1, 2, 4, 8]);
    assert!(ms.description.contains("multiscale"));
    for (k, f) in ms.frames.iter().enumerate() {
        let s = 1u32 << (k / n);
        let b = &base.frames[k % n];
        assert_eq!(f.scale, s);
        assert_eq!((f.image.width, f.image.height), (64 / s, 64 / s));
        assert_eq!(f.camera.intrinsics.width, 64 / s);
        for (i, j) in [(0u32, 0u32), (64 / s - 1, 3 / s), (5 / s, 64 / s - 1)] {
            let (_, d) = f.camera.ray(i as f32 + 0.5, j as f32 + 0.5);
            let (_, want) = b
                .camera
                .ray(s as f32 * (i as f32 + 0.5), s as f32 * (j as f32 + 0.5));
            assert!((d - want).length() < 1e-5, "scale {s} pixel ({i}, {j})");
        }
        let got = f.image.rgb_f32([1.0; 3]);
        let full = b.image.rgb_f32([1.0; 3]);
        let w = 64 / s;
        for y in 0..w as usize {
            for x in 0..w as usize {
                for c in 0..3 {
                    let mut acc = 0.0;
                    for dy in 0..s as usize {
                        for dx in 0..s as usize {
                            let p = (y * s as usize + dy) * 64 + x * s as usize + dx;
                            acc += full[3 * p + c];
                        }
                    }
                    let want = acc / (s * s) as f32;
                    let g = got[3 * (y * w as usize + x) + c];
                    assert!(
                        (g - want).abs() <= 2.5 / 255.0,
                        "scale {s} ({x}, {y}): {g} vs {want}"
                    );
                }
            }
        }
    }
    // The draw: an image uniformly, then a pixel: each scale a quarter.
    let cams: Vec<_> = ms
        .frames
        .iter()
        .map(|f| vknerf::oracle::ray_batch::CameraParams::from_camera(&f.camera))
        .collect();
    let rays = 40_000u32;
    let mut per_scale = [0u32; 4];
    for r in 0..rays {
        let c = vknerf::oracle::ray_batch::choose_ray(3, 9, r, &cams, &Default::default());
        per_scale[c.image as usize / n] += 1;
    }
    // Binomial(40000, 1/4): sd 87; 5 sd.
    for (k, &c) in per_scale.iter().enumerate() {
        assert!(
            (c as f64 - 10_000.0).abs() < 435.0,
            "scale {k}: {c} of {rays} rays"
        );
    }
    // Too many scales for the image: an error naming the file and the field.
    let err = multiscale(&base, 8).unwrap_err().to_string();
    assert!(err.contains("multiscale") && err.contains(".png"), "{err}");
    assert!(multiscale(&base, 0).is_err());
}

/// D-NeRF's per-frame `time`: read into `Frame::time`; `warp_id` numbers the
/// train split's sorted distinct times, val/test frames take the code of the
/// training time they match (or the nearest, with a warning); a static
/// dataset has neither and no warp codes.
#[test]
fn blender_times_give_warp_ids_from_the_train_split() {
    let (dir, mut doc) = blender_folder("times", 4);
    let static_train = load_blender(dir.path(), Split::Train, 1).unwrap();
    assert_eq!(static_train.n_warp_codes(), 0);
    assert!(static_train
        .frames
        .iter()
        .all(|f| f.time.is_none() && f.warp_id.is_none() && f.appearance_id.is_none()));
    // Times out of order and repeated: codes follow the sorted distinct times.
    let times = [0.5, 0.0, 1.0, 0.5];
    for (f, t) in doc["frames"].as_array_mut().unwrap().iter_mut().zip(times) {
        f["time"] = json!(t);
    }
    write_json(&train_json(&dir), &doc);
    let train = load_blender(dir.path(), Split::Train, 1).unwrap();
    let ids: Vec<_> = train.frames.iter().map(|f| f.warp_id).collect();
    assert_eq!(ids, [Some(1), Some(0), Some(2), Some(1)]);
    assert_eq!(train.frames[2].time, Some(1.0));
    assert_eq!(train.n_warp_codes(), 3);
    assert!(train.warnings.is_empty(), "{:?}", train.warnings);
    // A val split: one frame at a training instant, one between two.
    let mut val = doc.clone();
    val["frames"] = json!([doc["frames"][0].clone(), doc["frames"][1].clone()]);
    val["frames"][0]["time"] = json!(1.0);
    val["frames"][1]["time"] = json!(0.3);
    write_json(&dir.path().join("transforms_val.json"), &val);
    let v = load_blender(dir.path(), Split::Val, 1).unwrap();
    let ids: Vec<_> = v.frames.iter().map(|f| f.warp_id).collect();
    assert_eq!(ids, [Some(2), Some(1)], "0.3 is nearest 0.5");
    assert_eq!(v.warnings.len(), 1, "{:?}", v.warnings);
    assert!(v.warnings[0].contains("frames[1]") && v.warnings[0].contains("0.3"));
}

/// A bad `time` names the file and the field; so does a split where only
/// some frames have one.
#[test]
fn blender_bad_times_name_the_field() {
    for (bad, words) in [
        (json!("soon"), vec!["frames[1].time", "a number"]),
        (json!(1.5), vec!["frames[1].time", "[0, 1]"]),
        (json!(-0.1), vec!["frames[1].time", "[0, 1]"]),
    ] {
        let (dir, mut doc) = blender_folder("badtime", 2);
        doc["frames"][0]["time"] = json!(0.0);
        doc["frames"][1]["time"] = bad;
        write_json(&train_json(&dir), &doc);
        expect_error(&dir, &words);
    }
    let (dir, mut doc) = blender_folder("sometimes", 3);
    doc["frames"][1]["time"] = json!(0.2);
    write_json(&train_json(&dir), &doc);
    expect_error(&dir, &["frames[0].time", "every frame needs one"]);
}
