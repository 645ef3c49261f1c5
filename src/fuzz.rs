//! Fuzzing every file parser vknerf has: a seeded mutation loop on stable
//! Rust, behind `vknerf-fuzz` (and a short smoke run in `tests/suite/corpus.rs`).
//! See `docs/reliability.md`, "Fuzzing".
//!
//! A [`Target`] is one parser fed bytes in memory (no file is opened per
//! execution): its seed inputs are valid files made by vknerf's own writers
//! (or, for the JSON formats, by the same keys the writers use), and
//! [`run`] mutates them: bit flips, interesting bytes and integers (`0`,
//! `-1`, `2^31`, `2^64 - 1`, ...) at random offsets, byte inserts and
//! deletes, truncation, block duplication, splicing two inputs, and for
//! text inputs token swaps (a number, string or literal replaced by `NaN`,
//! `1e309`, `-1`, `null`, `"../../x"`, ...). One to four mutations are
//! stacked per execution. The pool grows with every input that makes the
//! parser give an error it has not given before (its message with the
//! numbers removed): a cheap stand-in for coverage feedback.
//!
//! Each execution runs inside `catch_unwind`. A crash is a panic, or an
//! error whose message does not name the input's file (every error must say
//! which file is at fault). The binary adds the two crashes a test cannot
//! catch in-process: an execution running past a time limit (a watchdog
//! thread) and an allocation over a cap (a counting global allocator).
//! Everything follows from the seed: rerunning with the same seed and
//! options replays the same inputs.

use std::collections::HashSet;
use std::panic::AssertUnwindSafe;
use std::path::Path;

use serde_json::json;

use crate::data::colmap::{ColmapCamera, ColmapImage, ColmapModel, ColmapPoint, ModelEncoding};
use crate::data::{Image, Intrinsics, Split};
use crate::rng::Rng;

/// One parser under test.
pub struct Target {
    /// Its name on the command line.
    pub name: &'static str,
    /// What it parses.
    pub about: &'static str,
    /// The file name every error must mention.
    pub file: &'static str,
    /// Whether its inputs are text (token swaps apply).
    pub text: bool,
    /// Valid inputs to start from.
    pub seeds: fn() -> Vec<Vec<u8>>,
    /// Parses one input: `Ok` or the error's message.
    pub parse: fn(&[u8]) -> Result<(), String>,
}

/// Every target, in the order `vknerf-fuzz all` runs them.
pub fn targets() -> Vec<Target> {
    vec![
        Target {
            name: "blender-json",
            about: "Blender transforms_*.json (data::blender::parse_blender)",
            file: "transforms_train.json",
            text: true,
            seeds: blender_seeds,
            parse: |b| {
                let p = Path::new("transforms_train.json");
                let text =
                    std::str::from_utf8(b).map_err(|_| format!("{}: not UTF-8", p.display()))?;
                crate::data::blender::parse_blender(p, text, Split::Train)
                    .map(drop)
                    .map_err(|e| e.to_string())
            },
        },
        Target {
            name: "ngp-json",
            about: "Instant-NGP / nerfstudio transforms.json (data::ngp::parse_ngp)",
            file: "transforms.json",
            text: true,
            seeds: ngp_seeds,
            parse: |b| {
                let p = Path::new("transforms.json");
                let text =
                    std::str::from_utf8(b).map_err(|_| format!("{}: not UTF-8", p.display()))?;
                crate::data::ngp::parse_ngp(p, text, Split::Train)
                    .map(drop)
                    .map_err(|e| e.to_string())
            },
        },
        Target {
            name: "colmap-text",
            about: "COLMAP cameras.txt / images.txt / points3D.txt (data::colmap)",
            file: ".txt",
            text: true,
            seeds: || colmap_seeds(ModelEncoding::Text),
            parse: |b| colmap_parse(ModelEncoding::Text, b),
        },
        Target {
            name: "colmap-bin",
            about: "COLMAP cameras.bin / images.bin / points3D.bin (data::colmap)",
            file: ".bin",
            text: false,
            seeds: || colmap_seeds(ModelEncoding::Binary),
            parse: |b| colmap_parse(ModelEncoding::Binary, b),
        },
        Target {
            name: "npy",
            about: "LLFF poses_bounds.npy and .npy arrays (data::llff, data::npy)",
            file: "poses_bounds.npy",
            text: false,
            seeds: npy_seeds,
            parse: |b| {
                let p = Path::new("poses_bounds.npy");
                crate::data::npy::parse(p, b).map_err(|e| e.to_string())?;
                crate::data::llff::parse_poses_bounds(p, b)
                    .map(drop)
                    .map_err(|e| e.to_string())
            },
        },
        Target {
            name: "nerfies-json",
            about: "Nerfies dataset.json, scene.json, camera/{id}.json (data::nerfies)",
            file: ".json",
            text: true,
            seeds: nerfies_seeds,
            parse: nerfies_parse,
        },
        Target {
            name: "checkpoint",
            about: "safetensors checkpoints (nerf::checkpoint::Checkpoint::from_bytes)",
            file: "checkpoint.safetensors",
            text: false,
            seeds: checkpoint_seeds,
            parse: |b| {
                crate::nerf::checkpoint::Checkpoint::from_bytes(
                    Path::new("checkpoint.safetensors"),
                    b,
                )
                .map(drop)
                .map_err(|e| e.to_string())
            },
        },
        Target {
            name: "image",
            about: "PNG and JPEG images (data::Image::decode_bytes_within)",
            file: "",
            text: false,
            seeds: image_seeds,
            parse: |b| {
                // The loaders' side limit; a smaller decode allowance than
                // theirs (1 GiB) so the binary's allocation cap holds.
                Image::decode_bytes_within(b, crate::data::images::MAX_IMAGE_SIDE, IMAGE_FUZZ_BYTES)
                    .map(drop)
            },
        },
        Target {
            name: "exr",
            about: "depth EXRs (scene::parse_depth_exr)",
            file: "depth.exr",
            text: false,
            seeds: exr_seeds,
            parse: |b| {
                crate::scene::parse_depth_exr(Path::new("depth.exr"), b)
                    .map(drop)
                    .map_err(|e| e.to_string())
            },
        },
    ]
}

/// The decode allowance of the `image` target: 64 MiB.
pub const IMAGE_FUZZ_BYTES: u64 = 64 << 20;

/// What [`run`] does.
#[derive(Debug, Clone)]
pub struct Options {
    /// The random seed.
    pub seed: u64,
    /// Executions to run.
    pub execs: u64,
    /// The most inputs the pool keeps.
    pub pool: usize,
    /// The largest input, bytes (a mutation that grows past it is cut).
    pub max_len: usize,
}

impl Default for Options {
    /// Seed 1, 10 million executions, a pool of 512, inputs up to 64 KiB.
    fn default() -> Self {
        Options {
            seed: 1,
            execs: 10_000_000,
            pool: 512,
            max_len: 64 << 10,
        }
    }
}

/// One crash: the execution, why, and the input.
#[derive(Debug, Clone)]
pub struct Crash {
    /// The execution's index.
    pub exec: u64,
    /// The panic's message, or the error that does not name its file.
    pub reason: String,
    /// The input.
    pub input: Vec<u8>,
}

/// What a run found.
#[derive(Debug, Clone, Default)]
pub struct Report {
    /// Executions run.
    pub execs: u64,
    /// Of which the parser accepted.
    pub accepted: u64,
    /// Distinct error messages seen (numbers removed).
    pub distinct_errors: usize,
    /// Inputs in the pool at the end.
    pub pool: usize,
    /// The crashes (at most 16 kept; `crash_count` counts them all).
    pub crashes: Vec<Crash>,
    /// Every crash.
    pub crash_count: u64,
}

/// Runs `target` for `opts.execs` executions; `before` is called with each
/// execution's index and input before it runs (the binary's watchdog and
/// allocation cap record them there).
pub fn run(target: &Target, opts: &Options, mut before: impl FnMut(u64, &[u8])) -> Report {
    let mut rng = Rng::new(opts.seed);
    let mut pool: Vec<Vec<u8>> = (target.seeds)();
    let n_seeds = pool.len();
    let mut seen: HashSet<String> = HashSet::new();
    let mut report = Report::default();
    let quiet = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    for exec in 0..opts.execs {
        let input = mutate(&mut rng, &pool, target.text, opts.max_len);
        before(exec, &input);
        let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| (target.parse)(&input)));
        let crash = match outcome {
            Ok(Ok(())) => {
                report.accepted += 1;
                None
            }
            Ok(Err(message)) => {
                let fresh = seen.insert(shape_of(&message));
                if fresh {
                    if pool.len() < opts.pool {
                        pool.push(input.clone());
                    } else {
                        let len = pool.len();
                        let k = n_seeds + rng.below((len - n_seeds).max(1) as u32) as usize;
                        pool[k.min(len - 1)] = input.clone();
                    }
                }
                (!message.contains(target.file))
                    .then(|| format!("the error does not name {}: {message}", target.file))
            }
            Err(payload) => Some(format!("panic: {}", panic_message(&*payload))),
        };
        if let Some(reason) = crash {
            report.crash_count += 1;
            if report.crashes.len() < 16 {
                report.crashes.push(Crash {
                    exec,
                    reason,
                    input,
                });
            }
        }
        report.execs += 1;
    }
    std::panic::set_hook(quiet);
    report.distinct_errors = seen.len();
    report.pool = pool.len();
    report
}

/// `message` with its digits removed, so errors differing only by an
/// offset or a value count once.
fn shape_of(message: &str) -> String {
    message
        .chars()
        .filter(|c| !c.is_ascii_digit())
        .take(160)
        .collect()
}

fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "(a panic without a message)".into()
    }
}

// ---------------------------------------------------------------------------
// Mutations.

const INTERESTING: [u64; 16] = [
    0,
    1,
    2,
    0x7f,
    0x80,
    0xff,
    0x7fff,
    0xffff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x1_0000_0000,
    0x7fff_ffff_ffff_ffff,
    0x8000_0000_0000_0000,
    u64::MAX,
    u64::MAX - 1,
];

const TOKENS: [&str; 26] = [
    "NaN",
    "Infinity",
    "-Infinity",
    "1e309",
    "-1",
    "0",
    "-0.0",
    "1e-320",
    "4294967296",
    "18446744073709551616",
    "2147483648",
    "null",
    "true",
    "[]",
    "{}",
    "[[1,0,0,0],[0,1,0,0],[0,0,1,0]]",
    "\"\"",
    "\"../../x.png\"",
    "\"/etc/passwd\"",
    "\"C:\\\\x.png\"",
    "\"./images/x.png\"",
    "100000",
    "3.5",
    "\"NaN\"",
    "{\"a\":[1,2,3]}",
    "\"\\u0000\"",
];

/// One mutant of a pool input: 1 to 4 stacked mutations.
fn mutate(rng: &mut Rng, pool: &[Vec<u8>], text: bool, max_len: usize) -> Vec<u8> {
    let mut b = pool[rng.below(pool.len() as u32) as usize].clone();
    let n = 1 + rng.below(4);
    for _ in 0..n {
        let ops = if text { 10 } else { 8 };
        match rng.below(ops) {
            0 => {
                // Flip one bit.
                if !b.is_empty() {
                    let i = rng.below(b.len() as u32) as usize;
                    b[i] ^= 1 << rng.below(8);
                }
            }
            1 => {
                // An interesting byte.
                if !b.is_empty() {
                    let i = rng.below(b.len() as u32) as usize;
                    b[i] = INTERESTING[rng.below(6) as usize] as u8;
                }
            }
            2 => {
                // An interesting integer, 2, 4 or 8 bytes little-endian.
                let w = [2usize, 4, 8][rng.below(3) as usize];
                if b.len() >= w {
                    let i = rng.below((b.len() - w + 1) as u32) as usize;
                    let v = INTERESTING[rng.below(INTERESTING.len() as u32) as usize];
                    b[i..i + w].copy_from_slice(&v.to_le_bytes()[..w]);
                }
            }
            3 => {
                // Insert random bytes.
                let i = rng.below(b.len() as u32 + 1) as usize;
                let k = 1 + rng.below(8) as usize;
                let bytes: Vec<u8> = (0..k).map(|_| rng.next_u64() as u8).collect();
                b.splice(i..i, bytes);
            }
            4 => {
                // Delete a range.
                if !b.is_empty() {
                    let i = rng.below(b.len() as u32) as usize;
                    let k = (1 + rng.below(16) as usize).min(b.len() - i);
                    b.drain(i..i + k);
                }
            }
            5 => {
                // Truncate.
                let i = rng.below(b.len() as u32 + 1) as usize;
                b.truncate(i);
            }
            6 => {
                // Duplicate a block.
                if !b.is_empty() {
                    let i = rng.below(b.len() as u32) as usize;
                    let k = (1 + rng.below(64) as usize).min(b.len() - i);
                    let block = b[i..i + k].to_vec();
                    let at = rng.below(b.len() as u32 + 1) as usize;
                    b.splice(at..at, block);
                }
            }
            7 => {
                // Splice: this input's head, another's tail.
                let other = &pool[rng.below(pool.len() as u32) as usize];
                let i = rng.below(b.len() as u32 + 1) as usize;
                let j = rng.below(other.len() as u32 + 1) as usize;
                b.truncate(i);
                b.extend_from_slice(&other[j..]);
            }
            8 => {
                // Replace a token by an interesting one.
                let spans = token_spans(&b);
                if !spans.is_empty() {
                    let (s, e) = spans[rng.below(spans.len() as u32) as usize];
                    let t = TOKENS[rng.below(TOKENS.len() as u32) as usize];
                    b.splice(s..e, t.bytes());
                }
            }
            _ => {
                // Copy one token over another (duplicate keys, swapped values).
                let spans = token_spans(&b);
                if spans.len() >= 2 {
                    let (s, e) = spans[rng.below(spans.len() as u32) as usize];
                    let src = b[s..e].to_vec();
                    let (s2, e2) = spans[rng.below(spans.len() as u32) as usize];
                    b.splice(s2..e2, src);
                }
            }
        }
    }
    b.truncate(max_len);
    b
}

/// Byte ranges of the tokens of a text input: strings (with their quotes),
/// numbers, and bare words.
fn token_spans(b: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() && out.len() < 4096 {
        let c = b[i];
        if c == b'"' {
            let mut j = i + 1;
            while j < b.len() && b[j] != b'"' {
                j += if b[j] == b'\\' { 2 } else { 1 };
            }
            let e = (j + 1).min(b.len());
            out.push((i, e));
            i = e;
        } else if c.is_ascii_alphanumeric() || c == b'-' || c == b'.' || c == b'+' {
            let mut j = i + 1;
            while j < b.len() && (b[j].is_ascii_alphanumeric() || b"-.+_".contains(&b[j])) {
                j += 1;
            }
            out.push((i, j));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

// ---------------------------------------------------------------------------
// Targets' parsers and seeds.

fn colmap_parse(encoding: ModelEncoding, b: &[u8]) -> Result<(), String> {
    let ext = encoding.extension();
    // The first byte says which file the rest is (mod 3) and whether it is
    // read with the seed's other two files and cross-checked (< 3) or alone
    // by its record parser (>= 3).
    let (which, body) = b.split_first().map_or((0, b), |(w, r)| (*w % 6, r));
    let [cams, imgs, pts] = colmap_files(encoding);
    let names = ["cameras", "images", "points3D"];
    let name = names[(which % 3) as usize];
    if which >= 3 {
        let path = format!("{name}.{ext}");
        return crate::data::colmap::parse_records(encoding, name, Path::new(&path), body)
            .map(drop)
            .map_err(|e| e.to_string());
    }
    let mut files = [cams, imgs, pts];
    files[which as usize] = body.to_vec();
    let paths: Vec<String> = names.iter().map(|n| format!("{n}.{ext}")).collect();
    crate::data::colmap::parse_located(
        encoding,
        (Path::new(&paths[0]), &files[0]),
        (Path::new(&paths[1]), &files[1]),
        Some((Path::new(&paths[2]), &files[2])),
    )
    .map(drop)
    .map_err(|e| e.to_string())
}

/// A two-camera, three-image, two-point model.
fn colmap_model() -> ColmapModel {
    let k = Intrinsics {
        width: 8,
        height: 6,
        fx: 7.0,
        fy: 7.5,
        cx: 4.0,
        cy: 3.0,
        distortion: None,
    };
    let k2 = Intrinsics {
        distortion: Some(crate::data::Distortion {
            k1: 0.01,
            k2: -0.001,
            p1: 0.0,
            p2: 0.0,
        }),
        ..k
    };
    let pose = |z: f32| glam::Mat4::from_translation(glam::Vec3::new(0.1, 0.2, z));
    let mut images: Vec<ColmapImage> = (0..3)
        .map(|i| {
            ColmapImage::from_c2w(
                i + 1,
                1 + i % 2,
                &format!("r_{i}.png"),
                &pose(3.0 + i as f32),
            )
        })
        .collect();
    images[0].points2d = vec![
        crate::data::colmap::Observation {
            x: 1.0,
            y: 2.0,
            point3d_id: Some(1),
        },
        crate::data::colmap::Observation {
            x: 3.0,
            y: 4.0,
            point3d_id: None,
        },
    ];
    ColmapModel {
        cameras: vec![
            ColmapCamera::from_intrinsics(1, &k),
            ColmapCamera::from_intrinsics(2, &k2),
        ],
        images,
        points3d: vec![
            ColmapPoint {
                id: 1,
                xyz: [0.1, 0.2, 0.3],
                rgb: [10, 20, 30],
                error: 0.5,
                track: vec![crate::data::colmap::TrackElement {
                    image_id: 1,
                    point2d_idx: 0,
                }],
            },
            ColmapPoint {
                id: 2,
                xyz: [-0.1, 0.0, 0.2],
                rgb: [1, 2, 3],
                error: 1.5,
                track: Vec::new(),
            },
        ],
    }
}

fn colmap_files(encoding: ModelEncoding) -> [Vec<u8>; 3] {
    let m = colmap_model();
    match encoding {
        ModelEncoding::Text => m.text_bytes(),
        ModelEncoding::Binary => m.binary_bytes(),
    }
}

fn colmap_seeds(encoding: ModelEncoding) -> Vec<Vec<u8>> {
    let files = colmap_files(encoding);
    (0u8..6)
        .map(|w| {
            let mut v = vec![w];
            v.extend_from_slice(&files[(w % 3) as usize]);
            v
        })
        .collect()
}

fn matrix(z: f32) -> serde_json::Value {
    json!([
        [1.0, 0.0, 0.0, 0.1],
        [0.0, 0.0, -1.0, -z],
        [0.0, 1.0, 0.0, 0.5],
        [0.0, 0.0, 0.0, 1.0]
    ])
}

fn blender_seeds() -> Vec<Vec<u8>> {
    let frames = |time: bool| -> Vec<serde_json::Value> {
        (0..3)
            .map(|i| {
                let mut f = json!({
                    "file_path": format!("./train/r_{i}"),
                    "rotation": 0.0125,
                    "transform_matrix": matrix(4.0 + i as f32),
                    "depth_file_path": format!("depth/train/r_{i}.exr"),
                    "bounds": [0.5, 6.0],
                });
                if time {
                    f["time"] = json!(i as f64 / 2.0);
                }
                f
            })
            .collect()
    };
    vec![
        json!({"camera_angle_x": 0.69, "frames": frames(false)}),
        json!({
            "camera_angle_x": 0.69, "scene_kind": "unbounded", "cascades": 3,
            "scene_aabb": [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]], "background": [0.0, 0.0, 0.0],
            "frames": frames(true),
        }),
        json!({
            "camera_angle_x": 0.9, "scene_kind": "forward",
            "ndc": {"near": 1.0, "fx_ndc": 1.5, "fy_ndc": 2.0}, "frames": frames(false),
        }),
    ]
    .into_iter()
    .map(|v| serde_json::to_vec_pretty(&v).expect("JSON"))
    .collect()
}

fn ngp_seeds() -> Vec<Vec<u8>> {
    let frames: Vec<serde_json::Value> = (0..9)
        .map(|i| {
            let mut f = json!({
                "file_path": format!("images/{i:04}.jpg"),
                "sharpness": 30.0,
                "transform_matrix": matrix(2.0 + i as f32 * 0.1),
            });
            if i % 2 == 0 {
                f["fl_x"] = json!(500.0);
                f["w"] = json!(64);
                f["h"] = json!(48);
                f["k1"] = json!(0.01);
                f["bounds"] = json!([0.1, 10.0]);
            }
            f
        })
        .collect();
    vec![
        json!({
            "camera_angle_x": 0.8, "fl_x": 400.0, "fl_y": 401.0, "cx": 32.0, "cy": 24.0,
            "w": 64, "h": 48, "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
            "aabb_scale": 4, "scale": 0.33, "offset": [0.5, 0.5, 0.5], "frames": frames,
        }),
        json!({
            "camera_model": "OPENCV", "x_fov": 60.0, "aabb": [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]],
            "scene_aabb": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], "cascades": 2, "scene_kind": "forward",
            "ndc": {"near": 1.0, "fx_ndc": 1.2, "fy_ndc": 1.6},
            "capture_transform": {"rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                                  "translation": [0.1, 0.2, 0.3], "scale": 0.5},
            "frames": frames,
        }),
    ]
    .into_iter()
    .map(|v| serde_json::to_vec_pretty(&v).expect("JSON"))
    .collect()
}

fn nerfies_parse(b: &[u8]) -> Result<(), String> {
    use crate::data::nerfies;
    let (which, body) = b.split_first().map_or((0, b), |(w, r)| (*w % 3, r));
    let name = ["camera/a.json", "scene.json", "dataset.json"][which as usize];
    let path = Path::new(name);
    let text = std::str::from_utf8(body).map_err(|_| format!("{name}: not UTF-8"))?;
    let r = match which {
        0 => nerfies::NerfiesCamera::parse(path, text).map(drop),
        1 => nerfies::parse_scene(path, text),
        _ => nerfies::parse_dataset(path, text).map(drop),
    };
    r.map_err(|e| e.to_string())
}

fn nerfies_seeds() -> Vec<Vec<u8>> {
    let camera = json!({
        "orientation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "position": [0.1, 0.2, 3.0], "focal_length": 40.0, "principal_point": [16.0, 12.0],
        "skew": 0.0, "pixel_aspect_ratio": 1.0, "radial_distortion": [0.01, 0.0, 0.0],
        "tangential_distortion": [0.0, 0.0], "image_size": [32, 24],
    });
    let scene = json!({
        "scale": 0.5, "center": [0.0, 0.1, 0.2], "near": 0.1, "far": 4.0,
        "scene_aabb": [[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]], "scene_kind": "object", "cascades": 1,
    });
    let dataset = json!({
        "count": 3, "num_exemplars": 2, "ids": ["a", "b", "c"], "train_ids": ["a", "b"], "val_ids": ["c"],
    });
    [camera, scene, dataset]
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let mut out = vec![i as u8];
            out.extend(serde_json::to_vec_pretty(v).expect("JSON"));
            out
        })
        .collect()
}

fn npy_seeds() -> Vec<Vec<u8>> {
    let row = |z: f64| -> Vec<f64> {
        // [R | t | hwf] (LLFF's down, right, backwards axes), near, far.
        vec![
            0.0, 1.0, 0.0, 0.1, 48.0, -1.0, 0.0, 0.0, 0.2, 64.0, 0.0, 0.0, 1.0, z, 50.0, 0.5, 8.0,
        ]
    };
    let data: Vec<f64> = (0..3).flat_map(|i| row(3.0 + i as f64)).collect();
    let f32s: Vec<f32> = data.iter().map(|&x| x as f32).collect();
    vec![
        crate::data::npy::encode_f64_2d(3, 17, &data),
        crate::data::npy::encode_f32_2d(3, 17, &f32s),
    ]
}

/// A checkpoint of each of two presets, in full and in half precision (F16
/// tensors, format vknerf-2).
fn checkpoint_seeds() -> Vec<Vec<u8>> {
    use crate::nerf::checkpoint::{Checkpoint, Dtype, Tensor};
    ["instant_ngp", "nerf"]
        .iter()
        .flat_map(|preset| {
            let config = crate::config::ModelConfig::preset(preset).expect("a preset");
            let mut tensors = std::collections::BTreeMap::new();
            tensors.insert(
                "a".to_string(),
                Tensor::new(vec![2, 3], vec![0.5, -1.0, 2.0, 0.0, 1e-3, 7.0]),
            );
            tensors.insert(
                "b".to_string(),
                Tensor::new(vec![4], vec![1.0, 2.0, 3.0, 4.0]),
            );
            let mut metadata = std::collections::BTreeMap::new();
            metadata.insert("seed".to_string(), "7".to_string());
            let ck = Checkpoint {
                config,
                step: 1234,
                metadata,
                tensors,
            };
            let half = ck.for_distribution(Dtype::F16).expect("f16 values");
            [ck, half].map(|c| c.to_bytes().expect("a checkpoint"))
        })
        .collect()
}

fn image_seeds() -> Vec<Vec<u8>> {
    let rgb: Vec<u8> = (0..8 * 6 * 3).map(|i| (i * 37 % 256) as u8).collect();
    let rgba: Vec<u8> = (0..5 * 7 * 4).map(|i| (i * 53 % 256) as u8).collect();
    let a = Image::new(8, 6, 3, rgb);
    let b = Image::new(5, 7, 4, rgba);
    vec![a.to_png(), b.to_png(), a.to_jpeg(90)]
}

fn exr_seeds() -> Vec<Vec<u8>> {
    let depth: Vec<f32> = (0..12 * 5).map(|i| 1.0 + i as f32 * 0.1).collect();
    vec![crate::scene::depth_exr_bytes(Path::new("depth.exr"), 12, 5, &depth).expect("an EXR")]
}
