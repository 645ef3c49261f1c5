//! The malformed-input corpus: every loader and file vknerf reads, fed
//! missing, empty, truncated, wrongly typed, non-finite, zero / negative /
//! huge, duplicate and escaping inputs. Each case must give an error whose
//! message names the file and the field at fault, and must not panic (each
//! runs inside `catch_unwind`; a panic fails the case by name). The inputs
//! are generated here from small valid datasets (the generator's, at 8 x 8
//! pixels); the bad-input tests of tests/suite/datasets.rs, tests/suite/formats.rs,
//! tests/suite/nerfies_format.rs and tests/suite/checkpoint.rs are not repeated.
//! Also: a smoke run of every fuzz target (`vknerf::fuzz`).

use crate::common;

use std::panic::AssertUnwindSafe;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};
use vknerf::data::{load_with, Image, LoadOptions, Split};
use vknerf::nerf::checkpoint::Checkpoint;
use vknerf::scene::{generate_as, GenerateOptions, GeneratedFormat, SceneFormat};

use common::TempDir;

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let t = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &t);
        } else {
            std::fs::copy(&p, &t).unwrap();
        }
    }
}

fn read_json(p: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(p).unwrap()).unwrap()
}

fn write_json(p: &Path, v: &Value) {
    std::fs::write(p, serde_json::to_vec_pretty(v).unwrap()).unwrap();
}

/// A case that sets one JSON field: its name, the words its error must
/// hold, the field's JSON pointer, the value, and the bare token (`NaN`)
/// that replaces the string `"MARK"` in the written file, if any.
type FieldCase<'a> = (&'a str, &'a [&'a str], &'a str, Value, Option<&'a str>);

/// Sets the value at the JSON pointer `pointer` (its parent must exist).
fn put(v: &mut Value, pointer: &str, value: Value) {
    let (parent, key) = pointer.rsplit_once('/').unwrap();
    match v.pointer_mut(parent).unwrap() {
        Value::Array(a) => a[key.parse::<usize>().unwrap()] = value,
        p => p[key] = value,
    }
}

/// Edits the JSON file `p` with `f`.
fn set(p: &Path, f: &dyn Fn(&mut Value)) {
    let mut v = read_json(p);
    f(&mut v);
    write_json(p, &v);
}

/// Replaces the first `from` in the text file `p` by `to` (the case's
/// precondition: `from` is there).
fn edit(p: &Path, from: &str, to: &str) {
    let s = std::fs::read_to_string(p).unwrap();
    assert!(s.contains(from), "{}: no {from:?} to replace", p.display());
    std::fs::write(p, s.replacen(from, to, 1)).unwrap();
}

/// The cases of one group, run one by one; the failures are collected so
/// one run names every failing case.
struct Corpus {
    group: &'static str,
    failures: Vec<String>,
    count: usize,
}

impl Corpus {
    fn new(group: &'static str) -> Self {
        Corpus {
            group,
            failures: Vec::new(),
            count: 0,
        }
    }

    /// Runs `f` (which should fail) and checks its error's message holds
    /// every one of `want`; a panic, a success or a missing word fails the
    /// case.
    fn case(&mut self, name: &str, want: &[&str], f: impl FnOnce() -> Result<(), String>) {
        self.count += 1;
        let name = format!("{}/{name}", self.group);
        match std::panic::catch_unwind(AssertUnwindSafe(f)) {
            Err(p) => {
                let msg = p
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                self.failures.push(format!("{name}: PANIC: {msg}"));
            }
            Ok(Ok(())) => self
                .failures
                .push(format!("{name}: loaded, but it should have failed")),
            Ok(Err(msg)) => {
                let missing: Vec<&&str> = want.iter().filter(|w| !msg.contains(**w)).collect();
                if !missing.is_empty() {
                    self.failures
                        .push(format!("{name}: the error lacks {missing:?}: {msg}"));
                }
            }
        }
    }

    fn finish(self) {
        eprintln!("{}: {} cases", self.group, self.count);
        assert!(
            self.failures.is_empty(),
            "{} of {} cases failed:\n{}",
            self.failures.len(),
            self.count,
            self.failures.join("\n")
        );
    }
}

fn load(dir: &Path) -> Result<(), String> {
    load_with(dir, Split::Train, &LoadOptions::default())
        .map(drop)
        .map_err(|e| e.to_string())
}

fn tiny(motion: Option<f32>) -> GenerateOptions {
    GenerateOptions {
        views: 3,
        size: 8,
        seed: 5,
        motion,
        specular: false,
    }
}

fn generated(dir: &Path, format: SceneFormat, motion: Option<f32>) -> PathBuf {
    let out = dir.join(format.name());
    let how = GeneratedFormat {
        points: 60,
        ..GeneratedFormat::new(format)
    };
    generate_as(&out, &tiny(motion), &how).unwrap();
    out
}

/// Edits the words of the data lines (all but `#` comments, empty lines
/// counted) of the COLMAP text file `p`: each non-empty one, or only the
/// `only`-th.
fn edit_words(p: &Path, only: Option<usize>, f: &dyn Fn(&mut Vec<String>)) {
    let s = std::fs::read_to_string(p).unwrap();
    let mut k = 0;
    let mut lines = Vec::new();
    for l in s.lines() {
        if l.starts_with('#') {
            lines.push(l.to_string());
            continue;
        }
        let this = k;
        k += 1;
        if l.trim().is_empty() || only.is_some_and(|o| o != this) {
            lines.push(l.to_string());
            continue;
        }
        let mut w: Vec<String> = l.split_whitespace().map(str::to_string).collect();
        f(&mut w);
        lines.push(w.join(" "));
    }
    std::fs::write(p, lines.join("\n") + "\n").unwrap();
}

/// A PNG of `w x h` whose IHDR then says `dw x dh` (its CRC fixed).
fn png_declaring(dw: u32, dh: u32) -> Vec<u8> {
    let mut png = Image::new(2, 2, 3, vec![7; 12]).to_png();
    // Signature (8), IHDR length (4), "IHDR" (4), width, height, ...
    png[16..20].copy_from_slice(&dw.to_be_bytes());
    png[20..24].copy_from_slice(&dh.to_be_bytes());
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    png
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xffff_ffffu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A JPEG whose SOF0 declares `w x h`.
fn jpeg_declaring(w: u16, h: u16) -> Vec<u8> {
    let mut jpg = Image::new(8, 8, 3, vec![100; 192]).to_jpeg(90);
    let sof = jpg
        .windows(2)
        .position(|m| m == [0xff, 0xc0])
        .expect("a baseline JPEG");
    // FF C0, length (2), precision (1), height (2), width (2).
    jpg[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
    jpg[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
    jpg
}

#[test]
fn blender_and_image_corpus() {
    let tmp = TempDir::new("blender");
    let base = generated(tmp.path(), SceneFormat::Blender, None);
    let mut c = Corpus::new("blender");
    let mut n = 0;
    let mut case = |c: &mut Corpus, name: &str, want: &[&str], change: &dyn Fn(&Path, &Path)| {
        n += 1;
        let dir = tmp.path().join(format!("case{n}"));
        copy_dir(&base, &dir);
        let json = dir.join("transforms_train.json");
        change(&dir, &json);
        c.case(name, want, || load(&dir));
    };
    let tj = "transforms_train.json";
    case(
        &mut c,
        "missing dataset folder",
        &["case1", "does not exist"],
        &|d, _| std::fs::remove_dir_all(d).unwrap(),
    );
    case(
        &mut c,
        "empty transforms file",
        &[tj, "malformed JSON"],
        &|_, j| std::fs::write(j, b"").unwrap(),
    );
    for cut in [1usize, 40, 200] {
        case(
            &mut c,
            &format!("transforms truncated at byte {cut}"),
            &[tj, "malformed JSON"],
            &|_, j| {
                let b = std::fs::read(j).unwrap();
                std::fs::write(j, &b[..cut.min(b.len() - 1)]).unwrap();
            },
        );
    }
    case(&mut c, "not UTF-8", &[tj, "not UTF-8"], &|_, j| {
        let mut b = std::fs::read(j).unwrap();
        b.insert(3, 0xff);
        std::fs::write(j, b).unwrap();
    });
    case(&mut c, "a folder where the file is", &[tj], &|_, j| {
        std::fs::remove_file(j).unwrap();
        std::fs::create_dir_all(j.join("x")).unwrap();
    });
    case(
        &mut c,
        "top level is an array",
        &[tj, "(top level)", "an object"],
        &|_, j| write_json(j, &json!([1, 2])),
    );
    // One field set to a value (a JSON pointer; a bare token such as NaN,
    // which JSON cannot hold, replaces the string "MARK"), each a case.
    let fields: &[FieldCase] = &[
        (
            "frames is an object",
            &["`frames`", "an array"],
            "/frames",
            json!({"a": 1}),
            None,
        ),
        (
            "matrix row of strings",
            &["frames[0].transform_matrix[0]"],
            "/frames/0/transform_matrix/0",
            json!(["1", "0", "0", "0"]),
            None,
        ),
        (
            "-Infinity in a matrix",
            &["frames[1].transform_matrix", "-Infinity"],
            "/frames/1/transform_matrix/2/3",
            json!("MARK"),
            Some("-Infinity"),
        ),
        (
            "camera_angle_x NaN",
            &["camera_angle_x", "NaN"],
            "/camera_angle_x",
            json!("MARK"),
            Some("NaN"),
        ),
        (
            "camera_angle_x negative",
            &["camera_angle_x", "-0.5"],
            "/camera_angle_x",
            json!(-0.5),
            None,
        ),
        (
            "camera_angle_x zero",
            &["camera_angle_x"],
            "/camera_angle_x",
            json!(0),
            None,
        ),
        (
            "camera_angle_x overflows",
            &["malformed JSON", "out of range"],
            "/camera_angle_x",
            json!("MARK"),
            Some("1e999"),
        ),
        (
            "duplicate frame",
            &["frames[1].file_path", "same image", "frames[0].file_path"],
            "/frames/1/file_path",
            json!("train/./r_0"),
            None,
        ),
        (
            "file_path escapes the folder",
            &["frames[0].file_path", "leaves the dataset folder"],
            "/frames/0/file_path",
            json!("./train/../../../etc/passwd"),
            None,
        ),
        (
            "file_path absolute",
            &["frames[2].file_path", "absolute"],
            "/frames/2/file_path",
            json!("/etc/passwd"),
            None,
        ),
        (
            "file_path a Windows drive",
            &["frames[0].file_path", "absolute"],
            "/frames/0/file_path",
            json!("C:\\data\\r_0.png"),
            None,
        ),
        (
            "depth_file_path escapes the folder",
            &["frames[0].depth_file_path", "leaves"],
            "/frames/0/depth_file_path",
            json!("../depth.exr"),
            None,
        ),
        (
            "bounds NaN",
            &["frames[0].bounds[0]", "NaN"],
            "/frames/0/bounds",
            json!(["MARK", 2.0]),
            Some("NaN"),
        ),
        (
            "bounds negative",
            &["frames[0].bounds"],
            "/frames/0/bounds",
            json!([-1.0, 2.0]),
            None,
        ),
        (
            "scene_aabb of zero size",
            &["scene_aabb"],
            "/scene_aabb",
            json!([[0, 0, 0], [0, 0, 0]]),
            None,
        ),
    ];
    for (name, want, pointer, value, token) in fields {
        let want: Vec<&str> = std::iter::once(tj).chain(want.iter().copied()).collect();
        case(&mut c, name, &want, &|_, j| {
            set(j, &|v| put(v, pointer, value.clone()));
            if let Some(t) = token {
                edit(j, "\"MARK\"", t);
            }
        });
    }
    // Images: the PNG each frame names.
    case(
        &mut c,
        "empty PNG",
        &["r_0.png", "cannot decode"],
        &|d, _| std::fs::write(d.join("train/r_0.png"), b"").unwrap(),
    );
    for cut in [8usize, 33, 60] {
        case(
            &mut c,
            &format!("PNG truncated at byte {cut}"),
            &["r_1.png", "cannot decode"],
            &|d, _| {
                let p = d.join("train/r_1.png");
                let b = std::fs::read(&p).unwrap();
                std::fs::write(&p, &b[..cut.min(b.len() - 1)]).unwrap();
            },
        );
    }
    case(
        &mut c,
        "PNG declaring 100000 x 100000",
        &["r_0.png", "100000 x 100000", "at most"],
        &|d, _| std::fs::write(d.join("train/r_0.png"), png_declaring(100_000, 100_000)).unwrap(),
    );
    case(
        &mut c,
        "PNG declaring 0 x 8",
        &["r_0.png", "cannot decode"],
        &|d, _| std::fs::write(d.join("train/r_0.png"), png_declaring(0, 8)).unwrap(),
    );
    case(
        &mut c,
        "JPEG declaring 60000 x 60000",
        &["r_0.png", "60000 x 60000"],
        &|d, _| std::fs::write(d.join("train/r_0.png"), jpeg_declaring(60_000, 60_000)).unwrap(),
    );
    case(
        &mut c,
        "text where the PNG is",
        &["r_2.png", "cannot decode"],
        &|d, _| std::fs::write(d.join("train/r_2.png"), b"not an image at all").unwrap(),
    );
    case(
        &mut c,
        "background_points.npy truncated",
        &["background_points.npy", "truncated"],
        &|d, _| {
            let p = d.join("background_points.npy");
            let pts: Vec<u8> = vknerf_npy_points();
            std::fs::write(&p, &pts[..pts.len() - 5]).unwrap();
        },
    );
    c.finish();
}

/// A valid `[2, 3]` float64 `.npy` (version 1.0).
fn vknerf_npy_points() -> Vec<u8> {
    let data: Vec<u8> = [0.1f64, 0.2, 0.3, -0.1, 0.0, 0.5]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    npy_bytes("(2, 3)", &data)
}

#[test]
fn depth_exr_corpus() {
    let tmp = TempDir::new("exr");
    let base = generated(tmp.path(), SceneFormat::Blender, None);
    let exr = base.join("depth/train/r_0.exr");
    let good = std::fs::read(&exr).unwrap();
    let (w, h, d) = vknerf::scene::read_depth_exr(&exr).unwrap();
    assert_eq!((w, h, d.len()), (8, 8, 64));
    let mut c = Corpus::new("depth-exr");
    let p = tmp.path().join("bad.exr");
    let read = |bytes: &[u8]| {
        std::fs::write(&p, bytes).unwrap();
        vknerf::scene::read_depth_exr(&p)
            .map(drop)
            .map_err(|e| e.to_string())
    };
    c.case("missing", &["absent.exr"], || {
        vknerf::scene::read_depth_exr(&tmp.path().join("absent.exr"))
            .map(drop)
            .map_err(|e| e.to_string())
    });
    c.case("empty", &["bad.exr", "depth EXR"], || read(b""));
    for cut in [4usize, good.len() / 2, good.len() - 3] {
        c.case(
            &format!("truncated at byte {cut}"),
            &["bad.exr", "depth EXR"],
            || read(&good[..cut]),
        );
    }
    // dataWindow: box2i (xmin, ymin, xmax, ymax), declared 100000 x 100000.
    let key = b"dataWindow\0box2i\0";
    let at = good
        .windows(key.len())
        .position(|w| w == key)
        .expect("a dataWindow attribute")
        + key.len()
        + 4;
    let mut huge = good.clone();
    huge[at + 8..at + 12].copy_from_slice(&99_999i32.to_le_bytes());
    huge[at + 12..at + 16].copy_from_slice(&99_999i32.to_le_bytes());
    c.case("dataWindow 100000 x 100000", &["bad.exr"], || read(&huge));
    let mut inverted = good.clone();
    inverted[at..at + 4].copy_from_slice(&50i32.to_le_bytes());
    c.case("dataWindow with xmin > xmax", &["bad.exr"], || {
        read(&inverted)
    });
    c.finish();
}

/// A valid Instant-NGP folder: 4 frames of 8 x 6, paths in nerfstudio's
/// (`images/x.png`) and Instant-NGP's (`./images/x.png`) spellings.
fn ngp_folder(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir.join("images")).unwrap();
    let frames: Vec<Value> = (0..4)
        .map(|i| {
            let img = Image::new(8, 6, 3, vec![20 * i as u8; 144]);
            std::fs::write(dir.join(format!("images/f{i}.png")), img.to_png()).unwrap();
            let name = if i % 2 == 0 {
                format!("images/f{i}.png")
            } else {
                format!("./images/f{i}.png")
            };
            json!({"file_path": name, "transform_matrix": [
                [1.0, 0.0, 0.0, 0.1 * i as f64], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 3.0], [0.0, 0.0, 0.0, 1.0]]})
        })
        .collect();
    let v =
        json!({"fl_x": 7.0, "fl_y": 7.0, "cx": 4.0, "cy": 3.0, "w": 8, "h": 6, "frames": frames});
    let json = dir.join("transforms.json");
    write_json(&json, &v);
    json
}

#[test]
fn ngp_corpus() {
    let tmp = TempDir::new("ngp");
    let base = tmp.path().join("base");
    ngp_folder(&base);
    // Both spellings of a relative path load.
    let d = load_with(&base, Split::Train, &LoadOptions::default()).unwrap();
    assert!(d.frames.len() >= 3, "{} frames", d.frames.len());
    // A file that says so may name images outside its folder (what
    // `vknerf import` writes).
    let outside = tmp.path().join("outside");
    std::fs::create_dir_all(&outside).unwrap();
    let mut v = read_json(&base.join("transforms.json"));
    for f in v["frames"].as_array_mut().unwrap() {
        let p = f["file_path"]
            .as_str()
            .unwrap()
            .trim_start_matches("./")
            .to_string();
        f["file_path"] = json!(format!("../base/{p}"));
    }
    v["allow_paths_outside"] = json!(true);
    write_json(&outside.join("transforms.json"), &v);
    load_with(&outside, Split::Train, &LoadOptions::default()).unwrap();
    let mut c = Corpus::new("ngp");
    let mut n = 0;
    let mut case = |c: &mut Corpus, name: &str, want: &[&str], change: &dyn Fn(&Path)| {
        n += 1;
        let dir = tmp.path().join(format!("case{n}"));
        copy_dir(&base, &dir);
        let json = dir.join("transforms.json");
        change(&json);
        c.case(name, want, || load(&dir));
    };
    let tj = "transforms.json";
    let bare = |j: &Path, token: &str| edit(j, "\"MARK\"", token);
    case(&mut c, "empty file", &[tj, "malformed JSON"], &|j| {
        std::fs::write(j, b"").unwrap()
    });
    case(
        &mut c,
        "truncated at byte 50",
        &[tj, "malformed JSON"],
        &|j| {
            let b = std::fs::read(j).unwrap();
            std::fs::write(j, &b[..50]).unwrap();
        },
    );
    case(
        &mut c,
        "file_path escapes",
        &[tj, "file_path", "leaves the dataset folder"],
        &|j| {
            set(j, &|v| {
                v["frames"][1]["file_path"] = json!("../outside.png")
            })
        },
    );
    case(
        &mut c,
        "allow_paths_outside not a boolean",
        &[tj, "allow_paths_outside", "true or false"],
        &|j| set(j, &|v| v["allow_paths_outside"] = json!("yes")),
    );
    case(
        &mut c,
        "absolute despite allow_paths_outside",
        &[tj, "frames[0].file_path", "absolute"],
        &|j| {
            set(j, &|v| {
                v["allow_paths_outside"] = json!(true);
                v["frames"][0]["file_path"] = json!("/tmp/x.png");
            })
        },
    );
    case(
        &mut c,
        "file_path absolute",
        &[tj, "frames[3].file_path", "absolute"],
        &|j| set(j, &|v| v["frames"][3]["file_path"] = json!("/tmp/x.png")),
    );
    case(&mut c, "duplicate frame", &[tj, "same image"], &|j| {
        // The same image in both spellings.
        set(j, &|v| {
            v["frames"][1]["file_path"] = json!("./images/f0.png")
        })
    });
    case(&mut c, "fl_x NaN", &[tj, "fl_x", "NaN"], &|j| {
        set(j, &|v| v["fl_x"] = json!("MARK"));
        bare(j, "NaN");
    });
    case(
        &mut c,
        "frame fl_y Infinity",
        &[tj, "frames[2].fl_y", "Infinity"],
        &|j| {
            set(j, &|v| v["frames"][2]["fl_y"] = json!("MARK"));
            bare(j, "Infinity");
        },
    );
    case(&mut c, "cx NaN", &[tj, "cx", "NaN"], &|j| {
        set(j, &|v| v["cx"] = json!("MARK"));
        bare(j, "NaN");
    });
    case(&mut c, "w zero", &[tj, "`w`", "positive whole"], &|j| {
        set(j, &|v| v["w"] = json!(0))
    });
    case(&mut c, "h negative", &[tj, "`h`", "positive whole"], &|j| {
        set(j, &|v| v["h"] = json!(-6))
    });
    case(&mut c, "w huge", &[tj, "`w`"], &|j| {
        set(j, &|v| v["w"] = json!(1e12))
    });
    case(&mut c, "scale NaN", &[tj, "scale"], &|j| {
        set(j, &|v| v["scale"] = json!("MARK"));
        bare(j, "NaN");
    });
    case(&mut c, "scale negative", &[tj, "scale", "positive"], &|j| {
        set(j, &|v| v["scale"] = json!(-1.0))
    });
    case(&mut c, "offset Infinity", &[tj, "offset"], &|j| {
        set(j, &|v| v["offset"] = json!([0.5, "MARK", 0.5]));
        bare(j, "Infinity");
    });
    case(
        &mut c,
        "matrix of 3x3",
        &[tj, "frames[0].transform_matrix[0]", "4 numbers"],
        &|j| {
            set(j, &|v| {
                v["frames"][0]["transform_matrix"] = json!([[1, 0, 0], [0, 1, 0], [0, 0, 1]])
            })
        },
    );
    case(&mut c, "frames missing", &[tj, "`frames`"], &|j| {
        set(j, &|v| {
            v.as_object_mut().unwrap().remove("frames");
        })
    });
    c.finish();
}

#[test]
fn colmap_corpus() {
    let tmp = TempDir::new("colmap");
    let text = generated(tmp.path(), SceneFormat::ColmapText, None);
    let bin = generated(tmp.path(), SceneFormat::ColmapBinary, None);
    let mut c = Corpus::new("colmap");
    let mut n = 0;
    let mut case =
        |c: &mut Corpus, base: &Path, name: &str, want: &[&str], change: &dyn Fn(&Path)| {
            n += 1;
            let dir = tmp.path().join(format!("case{n}"));
            copy_dir(base, &dir);
            change(&dir.join("sparse/0"));
            c.case(name, want, || load(&dir));
        };
    // Text.
    case(
        &mut c,
        &text,
        "empty cameras.txt",
        &["cameras.txt", "CAMERA_ID"],
        &|m| std::fs::write(m.join("cameras.txt"), b"").unwrap(),
    );
    case(
        &mut c,
        &text,
        "cameras.txt not UTF-8",
        &["cameras.txt", "not UTF-8"],
        &|m| {
            let mut b = std::fs::read(m.join("cameras.txt")).unwrap();
            b.push(0xfe);
            std::fs::write(m.join("cameras.txt"), b).unwrap();
        },
    );
    case(
        &mut c,
        &text,
        "camera WIDTH zero",
        &["cameras.txt", "WIDTH"],
        &|m| edit_words(&m.join("cameras.txt"), None, &|w| w[2] = "0".into()),
    );
    case(
        &mut c,
        &text,
        "camera fx nan",
        &["cameras.txt", "PARAMS"],
        &|m| edit_words(&m.join("cameras.txt"), None, &|w| w[4] = "nan".into()),
    );
    // images.txt: image i's line is data line 2 i (its keypoints follow).
    let image_line =
        |m: &Path, f: &dyn Fn(&mut Vec<String>)| edit_words(&m.join("images.txt"), Some(0), f);
    case(
        &mut c,
        &text,
        "image NAME escapes",
        &["images.txt", "NAME", "leaves the dataset folder"],
        &|m| image_line(m, &|w| w[9] = "../../../etc/passwd".into()),
    );
    case(
        &mut c,
        &text,
        "image NAME absolute",
        &["images.txt", "NAME", "absolute"],
        &|m| image_line(m, &|w| w[9] = "/etc/passwd".into()),
    );
    case(&mut c, &text, "image TX inf", &["images.txt", "TX"], &|m| {
        image_line(m, &|w| w[5] = "inf".into())
    });
    case(
        &mut c,
        &text,
        "duplicate image NAME",
        &["images.txt", "NAME", "same image"],
        &|m| {
            let p = m.join("images.txt");
            let first = std::cell::RefCell::new(String::new());
            edit_words(&p, Some(0), &|w| *first.borrow_mut() = w[9].clone());
            edit_words(&p, Some(2), &|w| w[9] = first.borrow().clone());
        },
    );
    case(
        &mut c,
        &text,
        "images.txt line cut",
        &["images.txt", "line"],
        &|m| image_line(m, &|w| w.truncate(4)),
    );
    case(
        &mut c,
        &text,
        "points3D X not a number",
        &["points3D.txt", "X"],
        &|m| edit_words(&m.join("points3D.txt"), Some(0), &|w| w[1] = "abc".into()),
    );
    // Binary.
    let patch = |p: &Path, at: usize, bytes: &[u8]| {
        let mut b = std::fs::read(p).unwrap();
        b[at..at + bytes.len()].copy_from_slice(bytes);
        std::fs::write(p, b).unwrap();
    };
    case(
        &mut c,
        &bin,
        "2^31 images declared",
        &["images.bin", "number of images = 2147483648"],
        &|m| patch(&m.join("images.bin"), 0, &(1u64 << 31).to_le_bytes()),
    );
    case(
        &mut c,
        &bin,
        "2^31 cameras declared",
        &["cameras.bin", "number of cameras = 2147483648"],
        &|m| patch(&m.join("cameras.bin"), 0, &(1u64 << 31).to_le_bytes()),
    );
    case(
        &mut c,
        &bin,
        "empty cameras.bin",
        &["cameras.bin", "truncated"],
        &|m| std::fs::write(m.join("cameras.bin"), b"").unwrap(),
    );
    case(
        &mut c,
        &bin,
        "camera fx negative",
        &["cameras.bin", "PARAMS", "positive"],
        &|m| {
            // Count (8), CAMERA_ID (4), MODEL (4), WIDTH (8), HEIGHT (8), fx.
            patch(&m.join("cameras.bin"), 32, &(-5.0f64).to_le_bytes())
        },
    );
    case(
        &mut c,
        &bin,
        "camera HEIGHT 2^63",
        &["cameras.bin", "HEIGHT"],
        &|m| patch(&m.join("cameras.bin"), 24, &(1u64 << 63).to_le_bytes()),
    );
    case(&mut c, &bin, "image TX NaN", &["images.bin", "TX"], &|m| {
        patch(&m.join("images.bin"), 8 + 4 + 32, &f64::NAN.to_le_bytes())
    });
    case(
        &mut c,
        &bin,
        "POINTS2D count 2^40",
        &["images.bin", "POINTS2D"],
        &|m| {
            let p = m.join("images.bin");
            let b = std::fs::read(&p).unwrap();
            let name_end = 72 + b[72..].iter().position(|&x| x == 0).unwrap() + 1;
            patch(&p, name_end, &(1u64 << 40).to_le_bytes());
        },
    );
    case(
        &mut c,
        &bin,
        "image NAME escapes (binary)",
        &["images.bin", "NAME", "leaves"],
        &|m| {
            let p = m.join("images.bin");
            let b = std::fs::read(&p).unwrap();
            let end = 72 + b[72..].iter().position(|&x| x == 0).unwrap();
            let mut out = b[..72].to_vec();
            out.extend_from_slice(b"../x.png");
            out.extend_from_slice(&b[end..]);
            std::fs::write(&p, out).unwrap();
        },
    );
    c.finish();
}

/// A version 1.0 float64 `.npy` whose header says `shape`, then `data`.
fn npy_bytes(shape: &str, data: &[u8]) -> Vec<u8> {
    let mut h = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((h.len() as u16).to_le_bytes());
    out.extend(h.as_bytes());
    out.extend_from_slice(data);
    out
}

#[test]
fn llff_corpus() {
    let tmp = TempDir::new("llff");
    let base = generated(tmp.path(), SceneFormat::Llff, None);
    let good = std::fs::read(base.join("poses_bounds.npy")).unwrap();
    // The data starts after the (version 1) header; each row is 17 float64.
    let data_at = 10 + u16::from_le_bytes([good[8], good[9]]) as usize;
    let mut c = Corpus::new("llff");
    let mut n = 0;
    let mut case = |c: &mut Corpus, name: &str, want: &[&str], bytes: Vec<u8>| {
        n += 1;
        let dir = tmp.path().join(format!("case{n}"));
        copy_dir(&base, &dir);
        std::fs::write(dir.join("poses_bounds.npy"), bytes).unwrap();
        c.case(name, want, || load(&dir));
    };
    let pb = "poses_bounds.npy";

    case(
        &mut c,
        "empty file",
        &[pb, "truncated", "magic"],
        Vec::new(),
    );
    case(
        &mut c,
        "shape of 10^12 rows",
        &[pb, "truncated", "data"],
        npy_bytes("(1000000000000, 17)", &[0; 64]),
    );
    case(
        &mut c,
        "shape overflowing",
        &[pb, "shape", "too large"],
        npy_bytes("(4611686018427387904, 4611686018427387904)", &[]),
    );
    case(
        &mut c,
        "shape of negative rows",
        &[pb, "shape"],
        npy_bytes("(-3, 17)", &[]),
    );
    let patched = |at: usize, bytes: &[u8]| {
        let mut b = good.clone();
        b[at..at + bytes.len()].copy_from_slice(bytes);
        b
    };
    let set =
        |row: usize, k: usize, v: f64| patched(data_at + (17 * row + k) * 8, &v.to_le_bytes());
    case(&mut c, "version 9", &[pb, "version"], patched(6, &[9]));
    let past = patched(8, &u16::MAX.to_le_bytes());
    case(
        &mut c,
        "header length past the end",
        &[pb, "truncated", "header"],
        past,
    );
    case(
        &mut c,
        "header not text",
        &[pb, "header"],
        patched(12, &[0xff]),
    );
    case(
        &mut c,
        "NaN in a pose",
        &[pb, "row 1", "NaN"],
        set(1, 3, f64::NAN),
    );
    case(
        &mut c,
        "Infinity in a bound",
        &[pb, "row 0", "inf"],
        set(0, 16, f64::INFINITY),
    );
    case(
        &mut c,
        "focal length zero",
        &[pb, "row 2", "hwf"],
        set(2, 14, 0.0),
    );
    case(
        &mut c,
        "height negative",
        &[pb, "row 0", "hwf"],
        set(0, 4, -8.0),
    );
    case(
        &mut c,
        "near beyond far",
        &[pb, "row 1", "bounds"],
        set(1, 15, 1e6),
    );
    c.finish();
}

#[test]
fn nerfies_corpus() {
    let tmp = TempDir::new("nerfies");
    let base = generated(tmp.path(), SceneFormat::Nerfies, Some(1.0));
    let ds: Value = read_json(&base.join("dataset.json"));
    let first = ds["train_ids"][0].as_str().unwrap().to_string();
    let mut c = Corpus::new("nerfies");
    let mut n = 0;
    let mut case = |c: &mut Corpus, name: &str, want: &[&str], change: &dyn Fn(&Path)| {
        n += 1;
        let dir = tmp.path().join(format!("case{n}"));
        copy_dir(&base, &dir);
        change(&dir);
        c.case(name, want, || load(&dir));
    };
    let cam = format!("camera/{first}.json");
    case(
        &mut c,
        "id escaping the folder",
        &["dataset.json", "ids[0]", "not a file name"],
        &|d| {
            set(&d.join("dataset.json"), &|v| {
                v["ids"][0] = json!("../../../etc/passwd")
            })
        },
    );
    case(
        &mut c,
        "duplicate train id",
        &["dataset.json", "train_ids[1]", "listed twice"],
        &|d| {
            set(&d.join("dataset.json"), &|v| {
                v["train_ids"][1] = v["train_ids"][0].clone()
            })
        },
    );
    case(
        &mut c,
        "empty dataset.json",
        &["dataset.json", "malformed JSON"],
        &|d| std::fs::write(d.join("dataset.json"), b"").unwrap(),
    );
    case(
        &mut c,
        "metadata.json truncated",
        &["metadata.json", "malformed JSON"],
        &|d| {
            let p = d.join("metadata.json");
            let b = std::fs::read(&p).unwrap();
            std::fs::write(&p, &b[..b.len() / 2]).unwrap();
        },
    );
    case(
        &mut c,
        "focal_length NaN",
        &[&cam, "focal_length", "NaN"],
        &|d| {
            let p = d.join(&cam);
            set(&p, &|v| v["focal_length"] = json!("MARK"));
            edit(&p, "\"MARK\"", "NaN");
        },
    );
    case(
        &mut c,
        "position Infinity",
        &[&cam, "position[2]", "Infinity"],
        &|d| {
            let p = d.join(&cam);
            set(&p, &|v| v["position"][2] = json!("MARK"));
            edit(&p, "\"MARK\"", "Infinity");
        },
    );
    case(&mut c, "image_size zero", &[&cam, "image_size"], &|d| {
        set(&d.join(&cam), &|v| v["image_size"] = json!([0, 8]))
    });
    case(
        &mut c,
        "focal_length negative",
        &[&cam, "focal_length", "positive"],
        &|d| set(&d.join(&cam), &|v| v["focal_length"] = json!(-3.0)),
    );
    case(
        &mut c,
        "scene.json scale negative",
        &["scene.json", "scale"],
        &|d| set(&d.join("scene.json"), &|v| v["scale"] = json!(-1.0)),
    );
    case(
        &mut c,
        "scene.json empty",
        &["scene.json", "malformed JSON"],
        &|d| std::fs::write(d.join("scene.json"), b"").unwrap(),
    );
    case(
        &mut c,
        "scene.json missing",
        &["scene.json", "not found"],
        &|d| std::fs::remove_file(d.join("scene.json")).unwrap(),
    );
    c.finish();
}

#[test]
fn checkpoint_corpus() {
    use vknerf::nerf::checkpoint::Tensor;
    let tmp = TempDir::new("ckpt");
    let mut tensors = std::collections::BTreeMap::new();
    tensors.insert(
        "w".to_string(),
        Tensor::new(vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
    );
    let sample = |preset: &str| Checkpoint {
        config: vknerf::nerf::config::ModelConfig::preset(preset).unwrap(),
        step: 10,
        metadata: Default::default(),
        tensors: tensors.clone(),
    };
    let good = sample("nerf").to_bytes().unwrap();
    let n = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&good[8..8 + n]).unwrap();
    let rebuild = |h: &Value| {
        let head = serde_json::to_vec(h).unwrap();
        let mut out = (head.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&head);
        out.extend_from_slice(&good[8 + n..]);
        out
    };
    let edited = |f: &dyn Fn(&mut Value)| {
        let mut h = header.clone();
        f(&mut h);
        rebuild(&h)
    };
    let p = tmp.path().join("checkpoint.safetensors");
    let load = |bytes: &[u8]| {
        std::fs::write(&p, bytes).unwrap();
        Checkpoint::load(&p).map(drop).map_err(|e| e.to_string())
    };
    let cf = "checkpoint.safetensors";
    let mut c = Corpus::new("checkpoint");
    c.case("empty", &[cf, "not a safetensors file"], || load(b""));
    c.case(
        "header length 2^64 - 1",
        &[cf, "header length", "runs past"],
        || {
            let mut b = good.clone();
            b[..8].copy_from_slice(&u64::MAX.to_le_bytes());
            load(&b)
        },
    );
    c.case("truncated inside the header", &[cf, "runs past"], || {
        load(&good[..8 + n / 2])
    });
    c.case("header of 8 spaces", &[cf, "header is not JSON"], || {
        let mut b = 8u64.to_le_bytes().to_vec();
        b.extend_from_slice(b"        ");
        load(&b)
    });
    c.case("header an array", &[cf, "not a JSON object"], || {
        load(&rebuild(&json!([1])))
    });
    c.case(
        "newer format",
        &[cf, "__metadata__.format", "vknerf-999", "newer"],
        || {
            load(&edited(&|h| {
                h["__metadata__"]["format"] = json!("vknerf-999")
            }))
        },
    );
    c.case("format not vknerf-N", &[cf, "__metadata__.format"], || {
        load(&edited(&|h| h["__metadata__"]["format"] = json!("pytorch")))
    });
    c.case(
        "config not a ModelConfig",
        &[cf, "__metadata__.config"],
        || {
            load(&edited(&|h| {
                h["__metadata__"]["config"] = json!("{\"preset\": 5}")
            }))
        },
    );
    c.case(
        "config with dense coarse_samples 0",
        &[cf, "__metadata__.config", "coarse_samples"],
        || {
            load(&edited(&|h| {
                let mut cfg: Value =
                    serde_json::from_str(h["__metadata__"]["config"].as_str().unwrap()).unwrap();
                cfg["dense"]["coarse_samples"] = json!(0);
                h["__metadata__"]["config"] = json!(cfg.to_string());
            }))
        },
    );
    c.case("step negative", &[cf, "__metadata__.step"], || {
        load(&edited(&|h| h["__metadata__"]["step"] = json!("-5")))
    });
    c.case(
        "tensor shape overflowing",
        &[cf, "tensor 'w'", "shape"],
        || {
            load(&edited(&|h| {
                h["w"]["shape"] = json!([1u64 << 40, 1u64 << 40, 1u64 << 40])
            }))
        },
    );
    c.case(
        "tensor shape negative",
        &[cf, "tensor 'w'", "shape"],
        || load(&edited(&|h| h["w"]["shape"] = json!([-2, 3]))),
    );
    c.case(
        "tensor offsets reversed",
        &[cf, "tensor 'w'", "data_offsets"],
        || load(&edited(&|h| h["w"]["data_offsets"] = json!([24, 0]))),
    );
    c.case(
        "another preset resumed",
        &[cf, "__metadata__.config.preset", "'nerf'", "--preset nerf"],
        || {
            std::fs::write(&p, &good).unwrap();
            let ck = Checkpoint::load(&p).map_err(|e| e.to_string())?;
            vknerf::nerf::model::check_resume(&p, &ck, "instant_ngp").map_err(|e| e.to_string())
        },
    );
    c.case(
        "unknown preset",
        &["unknown preset 'lego'", "instant_ngp"],
        || {
            vknerf::nerf::config::ModelConfig::preset("lego")
                .map(drop)
                .map_err(|e| e.to_string())
        },
    );
    c.finish();
    // The same preset resumes.
    std::fs::write(&p, &good).unwrap();
    let ck = Checkpoint::load(&p).unwrap();
    vknerf::nerf::model::check_resume(&p, &ck, "nerf").unwrap();
}

#[test]
fn path_rule() {
    use vknerf::data::check_relative;
    let f = Path::new("t.json");
    for ok in [
        "./images/x.png",
        "images/x.png",
        "a/../images/x.png",
        "x",
        "./././x",
        "a\\b.png",
    ] {
        assert!(check_relative(f, "p", ok).is_ok(), "{ok} is refused");
    }
    for bad in [
        "../x",
        "a/../../x",
        "/x",
        "\\\\server\\x",
        "C:\\x",
        "c:x",
        "..",
        "./..",
    ] {
        let e = check_relative(f, "p", bad).expect_err(bad).to_string();
        assert!(e.contains("t.json") && e.contains("`p`"), "{e}");
    }
}

#[test]
fn fuzz_smoke() {
    // 2,000 executions per target, each error naming its file, no panic.
    let opts = vknerf::fuzz::Options {
        seed: 7,
        execs: 2000,
        ..Default::default()
    };
    let mut failures = Vec::new();
    for t in vknerf::fuzz::targets() {
        let seeds = (t.seeds)();
        assert!(!seeds.is_empty(), "{}: no seeds", t.name);
        // The seeds are valid inputs: the parser accepts them.
        for (i, s) in seeds.iter().enumerate() {
            if let Err(e) = (t.parse)(s) {
                failures.push(format!("{}: seed {i} is refused: {e}", t.name));
            }
        }
        let r = vknerf::fuzz::run(&t, &opts, |_, _| {});
        assert_eq!(r.execs, 2000);
        for cr in &r.crashes {
            failures.push(format!("{}: exec {}: {}", t.name, cr.exec, cr.reason));
        }
        assert!(
            r.distinct_errors > 3,
            "{}: only {} distinct errors in 2000 mutants",
            t.name,
            r.distinct_errors
        );
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
