//! Model configuration presets and the safetensors checkpoint format; the
//! checkpoint for distribution (`vknerf export checkpoint [--half]`): F16
//! round trips, refusals, and a trained model's renders from the full and
//! the half-precision checkpoint.

use crate::common;

use std::collections::BTreeMap;
use std::path::PathBuf;

use vknerf::nerf::checkpoint::{Checkpoint, Dtype, Tensor};
use vknerf::nerf::config::{AppearanceConfig, ModelConfig};

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vknerf-ckpt-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sample() -> Checkpoint {
    let config = ModelConfig::instant_ngp(2048);
    let mut tensors = BTreeMap::new();
    tensors.insert(
        "density_mlp".into(),
        Tensor::new(
            vec![3, 2],
            vec![1.0, -2.5, 3.25, f32::MIN_POSITIVE, 0.0, -0.0],
        ),
    );
    tensors.insert(
        "hash_table".into(),
        Tensor::new(vec![5], (0..5).map(|i| i as f32 * 0.1).collect()),
    );
    let mut metadata = BTreeMap::new();
    metadata.insert("dataset".into(), "/data/lego".into());
    Checkpoint {
        config,
        step: 1234,
        metadata,
        tensors,
    }
}

/// The header length and the JSON header of safetensors `bytes`.
fn header_of(bytes: &[u8]) -> (usize, serde_json::Value) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (n, serde_json::from_slice(&bytes[8..8 + n]).unwrap())
}

/// Safetensors `bytes` with their header replaced by `header`, the data
/// kept as it is.
fn with_header(bytes: &[u8], header: &serde_json::Value) -> Vec<u8> {
    let data = &bytes[8 + header_of(bytes).0..];
    let head = serde_json::to_vec(header).unwrap();
    let mut out = (head.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&head);
    out.extend_from_slice(data);
    out
}

#[test]
fn instant_ngp_preset_is_consistent_and_uses_tcnn_keys() {
    let cfg = ModelConfig::preset("instant_ngp").unwrap();
    cfg.validate().unwrap();
    assert_eq!(cfg.network.n_input, 32);
    assert_eq!(cfg.rgb_network.n_input, 32);
    let text = serde_json::to_string(&cfg).unwrap();
    for key in [
        "\"n_levels\":16",
        "\"log2_hashmap_size\":19",
        "\"n_neurons\":64",
        "\"n_hidden_layers\":2",
        "\"learning_rate\"",
    ] {
        assert!(text.contains(key), "{key} missing from {text}");
    }
    let back: ModelConfig = serde_json::from_str(&text).unwrap();
    assert_eq!(back, cfg);
    let err = ModelConfig::preset("nope").unwrap_err().to_string();
    assert!(err.contains("instant_ngp"), "{err}");
}

#[test]
fn validation_names_the_field_to_change() {
    let mut cfg = ModelConfig::instant_ngp(2048);
    cfg.network.n_input = 30;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("network.n_input_dims"), "{err}");
    let mut cfg = ModelConfig::instant_ngp(2048);
    cfg.rgb_network.n_input = 20;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("rgb_network.n_input_dims"), "{err}");
}

/// Appearance codes are part of the configuration: absent from the JSON of a
/// model without them (so configurations written before them load as
/// `None`), round-tripped with them, and checked with messages that say
/// what to change.
#[test]
fn appearance_codes_in_the_configuration() {
    let base = ModelConfig::instant_ngp(2048);
    let text = serde_json::to_string(&base).unwrap();
    assert!(!text.contains("appearance"), "{text}");
    let back: ModelConfig = serde_json::from_str(&text).unwrap();
    assert_eq!(back.appearance, None);
    let cfg = base.clone().with_appearance(16, 100);
    cfg.validate().unwrap();
    assert_eq!(cfg.rgb_network.n_input, 16 + 16 + 16);
    assert_eq!(cfg.glue().n_color_in(), 48);
    assert_eq!(
        cfg.appearance,
        Some(AppearanceConfig {
            dims: 16,
            images: 100
        })
    );
    let back: ModelConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
    assert_eq!(back, cfg);
    assert_eq!(cfg.clone().with_appearance(0, 100), base);
    let err = |c: ModelConfig| c.validate().unwrap_err().to_string();
    for dims in [6, 36] {
        let e = err(base.clone().with_appearance(dims, 10));
        assert!(
            e.contains("appearance.dims") && e.contains("multiple of 4"),
            "{e}"
        );
    }
    let e = err(base.clone().with_appearance(8, 0));
    assert!(e.contains("appearance.images"), "{e}");
    let mut mismatched = base.clone();
    mismatched.appearance = Some(AppearanceConfig {
        dims: 8,
        images: 10,
    });
    let e = err(mismatched);
    assert!(
        e.contains("rgb_network.n_input_dims") && e.contains("with_appearance"),
        "{e}"
    );
    let e = err(ModelConfig::nerf().with_appearance(8, 10));
    assert!(e.contains("dense") && e.contains("--appearance"), "{e}");
    // A checkpoint of such a model round-trips with its code table.
    let dir = temp_dir("appearance");
    let path = dir.join("checkpoint.safetensors");
    let mut ck = sample();
    ck.config = cfg;
    ck.tensors.insert(
        "appearance_codes".into(),
        Tensor::new(
            vec![101 * 16],
            (0..101 * 16).map(|i| (i as f32 * 0.37).sin()).collect(),
        ),
    );
    ck.save(&path).unwrap();
    assert_eq!(Checkpoint::load(&path).unwrap(), ck);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn schedule_decays_by_steps() {
    let s = ModelConfig::instant_ngp(2048).schedule;
    assert_eq!(s.factor(0), 1.0);
    assert_eq!(s.factor(19_999), 1.0);
    assert!((s.factor(20_000) - 0.33).abs() < 1e-6);
    assert!((s.factor(30_000) - 0.33 * 0.33).abs() < 1e-6);
}

#[test]
fn checkpoint_round_trips_bit_for_bit_and_is_plain_safetensors() {
    let dir = temp_dir("roundtrip");
    let path = dir.join("sub/checkpoint.safetensors");
    let ck = sample();
    ck.save(&path).unwrap();
    let back = Checkpoint::load(&path).unwrap();
    assert_eq!(back, ck);
    for (a, b) in back.tensors["density_mlp"]
        .data
        .iter()
        .zip(&ck.tensors["density_mlp"].data)
    {
        assert_eq!(a.to_bits(), b.to_bits());
    }
    // An independent reading of the layout: u64 header length, JSON, aligned data.
    let bytes = std::fs::read(&path).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    assert_eq!((8 + n) % 8, 0, "data is 8-byte aligned");
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    assert_eq!(header["hash_table"]["dtype"], "F32");
    assert_eq!(header["hash_table"]["shape"], serde_json::json!([5]));
    assert_eq!(bytes.len(), 8 + n + 4 * (6 + 5));
    // Only the checkpoint is left in the folder: no temporary file.
    let names: Vec<_> = std::fs::read_dir(path.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        names,
        vec![std::ffi::OsString::from("checkpoint.safetensors")]
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn damaged_checkpoints_give_errors_naming_file_and_field() {
    let dir = temp_dir("damaged");
    let good = sample().to_bytes().unwrap();
    let path = dir.join("c.safetensors");
    let check = |bytes: &[u8], want: &str| {
        std::fs::write(&path, bytes).unwrap();
        let err = Checkpoint::load(&path).unwrap_err().to_string();
        assert!(
            err.contains("c.safetensors") && err.contains(want),
            "want '{want}' in: {err}"
        );
    };
    check(&good[..4], "shorter than");
    check(&good[..good.len() - 4], "data_offsets");
    let mut huge = good.clone();
    huge[..8].copy_from_slice(&(1u64 << 40).to_le_bytes());
    check(&huge, "runs past the end");
    let mut header = header_of(&good).1;
    let rebuild = |h: &serde_json::Value| with_header(&good, h);
    let mut no_config = header.clone();
    no_config["__metadata__"]
        .as_object_mut()
        .unwrap()
        .remove("config");
    check(&rebuild(&no_config), "__metadata__.config");
    let mut bad_dtype = header.clone();
    bad_dtype["hash_table"]["dtype"] = "BF16".into();
    check(
        &rebuild(&bad_dtype),
        "tensor 'hash_table': field dtype is \"BF16\"; vknerf reads F32 and F16",
    );
    // An F16 dtype over F32 data: its byte range is twice the shape's.
    bad_dtype["hash_table"]["dtype"] = "F16".into();
    check(
        &rebuild(&bad_dtype),
        "tensor 'hash_table': bad or missing field data_offsets",
    );
    header["__metadata__"]["step"] = "many".into();
    check(&rebuild(&header), "__metadata__.step");
    let missing = Checkpoint::load(&dir.join("absent.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(missing.contains("absent.safetensors"), "{missing}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A checkpoint as training writes one: [`sample`]'s parameters with Adam's
/// moments beside each, and an occupancy grid whose cells are no f16.
fn training_sample() -> Checkpoint {
    let mut ck = sample();
    for name in ["density_mlp", "hash_table"] {
        let t = ck.tensors[name].clone();
        for (suffix, scale) in [(".adam_m", 1e-3), (".adam_v", 1e-7)] {
            let data = t.data.iter().map(|v| v * scale).collect();
            ck.tensors.insert(
                format!("{name}{suffix}"),
                Tensor::new(t.shape.clone(), data),
            );
        }
    }
    let grid = (0..64).map(|i| 0.01 + i as f32 * 1.000_1e-4).collect();
    ck.tensors
        .insert("occupancy_grid".into(), Tensor::new(vec![64], grid));
    ck
}

/// Half precision rounds to the nearest f16, within f16's half an ulp
/// (relative 2^-11 for normal values, absolute 2^-25 for subnormal ones),
/// drops the optimiser's tensors, keeps the occupancy grid F32 bit for bit,
/// writes two bytes a value under format vknerf-2, and reads back to the
/// very same checkpoint, its checksum verified.
#[test]
fn half_checkpoint_round_trips_through_bytes() {
    let mut full = training_sample();
    // Nearest, not truncation: 1 + 0.75 ulp rounds up to 1 + 1 ulp (f16's
    // ulp at 1 is 2^-10); a subnormal and a value that flushes to zero.
    full.tensors.get_mut("hash_table").unwrap().data =
        vec![1.0 + 0.75 / 1024.0, 65504.0, -3.0e-6, 1.0e-8, 0.1];
    let half = full.for_distribution(Dtype::F16).unwrap();
    assert_eq!(
        half.tensors.keys().collect::<Vec<_>>(),
        ["density_mlp", "hash_table", "occupancy_grid"]
    );
    assert_eq!(half.step, full.step);
    assert_eq!(half.config, full.config);
    assert_eq!(half.metadata, full.metadata);
    assert_eq!(
        half.tensors["occupancy_grid"],
        full.tensors["occupancy_grid"]
    );
    for name in ["density_mlp", "hash_table"] {
        let (h, f) = (&half.tensors[name], &full.tensors[name]);
        assert_eq!((h.dtype, &h.shape), (Dtype::F16, &f.shape), "{name}");
        for (i, (&a, &b)) in h.data.iter().zip(&f.data).enumerate() {
            let bound = (b.abs() * 2f32.powi(-11)).max(2f32.powi(-25));
            assert!((a - b).abs() <= bound, "{name}[{i}]: {b} stored as {a}");
        }
    }
    let h = &half.tensors["hash_table"].data;
    assert_eq!(h[0], 1.0 + 1.0 / 1024.0, "rounded to nearest");
    assert_eq!(h[1], 65504.0);
    assert_eq!(h[3], 0.0, "below half the smallest subnormal");
    assert_eq!(h[4], 0.099_975_586, "0.1 as f16");
    assert_eq!(
        half.missing_optimiser_state(),
        ["density_mlp", "hash_table"]
    );
    assert!(full.missing_optimiser_state().is_empty());

    let bytes = half.to_bytes().unwrap();
    let (n, header) = header_of(&bytes);
    assert_eq!(header["hash_table"]["dtype"], "F16");
    assert_eq!(header["occupancy_grid"]["dtype"], "F32");
    assert_eq!(header["__metadata__"]["format"], "vknerf-2");
    assert_eq!(bytes.len(), 8 + n + 2 * (6 + 5) + 4 * 64);
    // The first f16 in the file: 1 + 2^-10 is 0x3c01, little-endian.
    let at = 8 + n + header["hash_table"]["data_offsets"][0].as_u64().unwrap() as usize;
    assert_eq!(&bytes[at..at + 2], &[0x01, 0x3c]);
    let path = std::path::Path::new("half.safetensors");
    assert_eq!(Checkpoint::from_bytes(path, &bytes).unwrap(), half);
    // Exported twice, nothing changes; a checkpoint of F32 tensors alone
    // still says vknerf-1.
    assert_eq!(half.for_distribution(Dtype::F16).unwrap(), half);
    let full_bytes = full
        .for_distribution(Dtype::F32)
        .unwrap()
        .to_bytes()
        .unwrap();
    assert_eq!(
        header_of(&full_bytes).1["__metadata__"]["format"],
        "vknerf-1"
    );
    assert_eq!(
        Checkpoint::from_bytes(path, &full_bytes).unwrap().tensors["hash_table"],
        full.tensors["hash_table"]
    );
}

/// A value f16 cannot hold (not finite, or beyond 65504) is an error naming
/// the tensor, the count and the first value, from the library function and
/// from `to_bytes` of a tensor marked F16, never saturated.
#[test]
fn half_refuses_values_it_cannot_hold_naming_the_tensor() {
    for (bad, shown) in [
        (65_520.0, "65520"),
        (-1.0e6, "-1000000"),
        (f32::NAN, "NaN"),
        (f32::INFINITY, "inf"),
    ] {
        let mut ck = training_sample();
        let t = ck.tensors.get_mut("density_mlp").unwrap();
        t.data[2] = bad;
        t.data[4] = bad;
        let err = ck.for_distribution(Dtype::F16).unwrap_err().to_string();
        common::assert_contains(
            &err,
            &[
                "tensor 'density_mlp'",
                "2 value(s)",
                "F16's range",
                "index 2",
                shown,
                "without --half",
            ],
        );
        let mut marked = sample();
        let t = marked.tensors.get_mut("hash_table").unwrap();
        t.data[1] = bad;
        t.dtype = Dtype::F16;
        let err = marked.to_bytes().unwrap_err().to_string();
        common::assert_contains(&err, &["tensor 'hash_table'", "index 1", shown]);
    }
    // In full precision only a value that is not finite is refused.
    let mut ck = training_sample();
    ck.tensors.get_mut("density_mlp").unwrap().data[0] = 1.0e6;
    ck.for_distribution(Dtype::F32).unwrap();
    ck.tensors.get_mut("density_mlp").unwrap().data[0] = f32::NAN;
    let err = ck.for_distribution(Dtype::F32).unwrap_err().to_string();
    common::assert_contains(&err, &["tensor 'density_mlp'", "NaN"]);
}

/// A damaged half-precision file: a flipped data byte or a truncated file,
/// an F16 tensor relabelled F32, an unknown dtype, each refused with the
/// file and the field.
#[test]
fn corrupted_half_checkpoints_are_refused() {
    let dir = common::TempDir::new("ckpt-half-damaged");
    let path = dir.path().join("half.safetensors");
    let good = training_sample()
        .for_distribution(Dtype::F16)
        .unwrap()
        .to_bytes()
        .unwrap();
    let check = |bytes: &[u8], want: &[&str]| {
        std::fs::write(&path, bytes).unwrap();
        let err = Checkpoint::load(&path).unwrap_err().to_string();
        common::assert_contains(&err, &[&["half.safetensors"], want].concat());
    };
    let (n, header) = header_of(&good);
    let at = 8 + n + header["hash_table"]["data_offsets"][0].as_u64().unwrap() as usize;
    let mut flipped = good.clone();
    flipped[at + 1] ^= 0x04;
    check(&flipped, &["corrupt checkpoint", "__metadata__.checksum"]);
    check(&good[..good.len() - 2], &["data_offsets"]);
    let rebuild = |h: &serde_json::Value| with_header(&good, h);
    let mut relabelled = header.clone();
    relabelled["hash_table"]["dtype"] = "F32".into();
    check(
        &rebuild(&relabelled),
        &["tensor 'hash_table'", "data_offsets"],
    );
    relabelled["hash_table"]["dtype"] = "I8".into();
    check(
        &rebuild(&relabelled),
        &["tensor 'hash_table'", "\"I8\"", "F32 and F16"],
    );
    relabelled["hash_table"]
        .as_object_mut()
        .unwrap()
        .remove("dtype");
    check(
        &rebuild(&relabelled),
        &["tensor 'hash_table'", "dtype is missing"],
    );
    // The intact file loads, its checksum verified.
    std::fs::write(&path, &good).unwrap();
    Checkpoint::verify_file(&path).unwrap();
    Checkpoint::load(&path).unwrap();
}

/// Renders of `views` by the model rebuilt from `ck` alone (its stored
/// scene, no dataset), and the mean PSNR against their ground truth.
fn render_views(
    ctx: &vknerf::vk::Context,
    ck: &Checkpoint,
    views: &vknerf::data::Dataset,
) -> (Vec<Vec<f32>>, f64) {
    let model = vknerf::nerf::model::model_for_rendering(ctx, ck).unwrap();
    let renders: Vec<Vec<f32>> = views
        .frames
        .iter()
        .map(|f| model.render(&f.camera, views.background).unwrap().rgb)
        .collect();
    let psnr = renders
        .iter()
        .enumerate()
        .map(|(i, r)| psnr(r, &views.rgb_f32(i)))
        .sum::<f64>()
        / renders.len() as f64;
    (renders, psnr)
}

use vknerf::eval::metrics::psnr;

/// The lowest PSNR between two sets of renders, view by view.
fn min_psnr(a: &[Vec<f32>], b: &[Vec<f32>]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| psnr(x, y))
        .fold(f64::INFINITY, f64::min)
}

/// `ck`'s parameter tensors with their significands cut to `bits` bits
/// (the leading one included), the grid as it is: a conversion coarser
/// than f16's 11 bits, which the floor below must catch.
fn truncated(ck: &Checkpoint, bits: u32) -> Checkpoint {
    let mut out = ck.clone();
    let mask = !((1u32 << (24 - bits)) - 1);
    for (name, t) in out.tensors.iter_mut() {
        if name != "occupancy_grid" {
            t.data
                .iter_mut()
                .for_each(|v| *v = f32::from_bits(v.to_bits() & mask));
        }
    }
    out
}

/// Minimum PSNR (dB) between a held-out view rendered from the full
/// checkpoint and from its half-precision export. f16 keeps 11 significant
/// bits: rounding moves every parameter by at most 2^-11 of itself.
/// Measured (2026-12-24, lavapipe, this test's model after 60 steps, three
/// runs: training here is not bit-reproducible from run to run): 94.9, 92.0
/// and 93.7 dB at the worst of the 10 views; the same parameters cut
/// (truncated) to 8 bits give 59.1 to 59.3 dB. The floor sits 7 dB under the lowest
/// measured value (room for another run's model and another device's
/// arithmetic, which moves both renders alike), and 25.7 dB above the 8-bit
/// cut, which it must refuse (checked below).
const HALF_FLOOR_DB: f64 = 85.0;

/// How far (dB) the half-precision model's mean PSNR against the ground
/// truth may lie from the full one's. Measured: 0.0001 dB at most. Renders
/// [`HALF_FLOOR_DB`] apart differ by an MSE of at most 10^-8.5; against a
/// truth MSE of about 0.017 (17.8 dB) that moves a view's PSNR by at most
/// 10 log10(e) * 2 sqrt(10^-8.5 / 0.017) = 0.004 dB (Cauchy-Schwarz), so
/// 0.01 dB is what the floor allows, with room.
const HALF_TRUTH_DELTA_DB: f64 = 0.01;

/// A small model trained 60 steps on the generated scene, exported for
/// distribution in full and in half precision (through the library and
/// through `vknerf export checkpoint`, which give the same bytes) and
/// rebuilt from each file alone: the full-precision export renders the held-out
/// views bit for bit as the training checkpoint does; the half one within
/// [`HALF_FLOOR_DB`] of them, and its PSNR against the truth within
/// [`HALF_TRUTH_DELTA_DB`] of the full one's. A conversion that kept 8 bits
/// falls under the floor; one that dropped a tensor does not restore;
/// `train --resume` refuses the export.
#[test]
fn half_checkpoint_renders_within_a_stated_psnr_of_the_full_one() {
    let (dir, train, test) = common::tiny_scene("ckpt-half");
    let cfg = common::tiny_config();
    let full_path = dir.path().join("checkpoint.safetensors");
    let half_path = dir.path().join("half.safetensors");
    let f32_path = dir.path().join("full.safetensors");
    let ctx = common::context();
    {
        let mut trainer = vknerf::nerf::trainer::Trainer::new(&ctx, &train, &cfg, 5).unwrap();
        for _ in 0..60 {
            trainer.step(false).unwrap();
        }
        trainer.checkpoint().unwrap().save(&full_path).unwrap();
    }
    use vknerf::nerf::checkpoint::export;
    let report = export(&full_path, &half_path, Dtype::F16).unwrap();
    let summary = report.summary();
    eprintln!("{summary}");
    common::assert_contains(
        &summary,
        &[
            "hash_table [",
            "F16",
            "occupancy_grid [",
            "hash_table.adam_m",
        ],
    );
    assert_eq!(
        report.bytes_after,
        std::fs::metadata(&half_path).unwrap().len()
    );
    let f32_report = export(&full_path, &f32_path, Dtype::F32).unwrap();
    // Moments gone: a third of the parameter bytes; half of that again.
    assert!(
        3 * f32_report.bytes_after < 2 * report.bytes_before
            && 3 * report.bytes_after < 2 * f32_report.bytes_after,
        "{} -> {} (F32), {} (F16)",
        report.bytes_before,
        f32_report.bytes_after,
        report.bytes_after
    );

    // The CLI writes the same bytes and says what it wrote; `--half` with
    // another export is refused.
    let cli_path = dir.path().join("cli.safetensors");
    let export_cli = |what: &str, out: &std::path::Path| {
        let o = std::process::Command::new(env!("CARGO_BIN_EXE_vknerf"))
            .args(["export", what, "--half", "--checkpoint"])
            .arg(&full_path)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        let text = [o.stdout, o.stderr].concat();
        (
            o.status.success(),
            String::from_utf8_lossy(&text).into_owned(),
        )
    };
    let (ok, text) = export_cli("checkpoint", &cli_path);
    assert!(ok, "{text}");
    common::assert_contains(
        &text,
        &["checkpoint.safetensors", "cli.safetensors", "F16", "bytes"],
    );
    assert_eq!(
        std::fs::read(&cli_path).unwrap(),
        std::fs::read(&half_path).unwrap()
    );
    let (ok, text) = export_cli("mesh", &dir.path().join("m.ply"));
    assert!(!ok, "{text}");
    common::assert_contains(&text, &["--half goes with `export checkpoint`"]);

    let full = Checkpoint::load(&full_path).unwrap();
    let half = Checkpoint::load(&half_path).unwrap();
    assert_eq!(half, full.for_distribution(Dtype::F16).unwrap());
    let (full_renders, full_psnr) = render_views(&ctx, &full, &test);
    let (f32_renders, _) = render_views(&ctx, &Checkpoint::load(&f32_path).unwrap(), &test);
    for (i, (a, b)) in full_renders.iter().zip(&f32_renders).enumerate() {
        common::assert_bits_equal(&format!("full-precision export, view {i}"), a, b);
    }
    let (half_renders, half_psnr) = render_views(&ctx, &half, &test);
    let worst = min_psnr(&full_renders, &half_renders);
    let (cut_renders, _) = render_views(&ctx, &truncated(&full, 8), &test);
    let cut = min_psnr(&full_renders, &cut_renders);
    eprintln!(
        "half against full: worst view {worst:.2} dB; against the truth: full {full_psnr:.6} \
         dB, half {half_psnr:.6} dB; 8-bit significands: worst view {cut:.2} dB"
    );
    assert!(worst > HALF_FLOOR_DB, "half against full: {worst:.2} dB");
    assert!(
        (half_psnr - full_psnr).abs() < HALF_TRUTH_DELTA_DB,
        "truth: full {full_psnr} dB, half {half_psnr} dB"
    );
    assert!(full_psnr > 15.0, "the model learnt little: {full_psnr} dB");
    assert!(
        cut < HALF_FLOOR_DB,
        "an 8-bit cut passes the floor: {cut:.2} dB"
    );

    // A conversion that dropped a tensor does not restore, naming it.
    let mut dropped = half.clone();
    dropped.tensors.remove("color_weights");
    let err = vknerf::nerf::model::model_for_rendering(&ctx, &dropped)
        .map(drop)
        .unwrap_err()
        .to_string();
    common::assert_contains(&err, &["no tensor 'color_weights'"]);
    // `train --resume` from the export is refused, naming the file and
    // the tensors without moments.
    let err = vknerf::nerf::model::resume_from_checkpoint(&ctx, &train, &half_path, &cfg.preset)
        .map(drop)
        .unwrap_err()
        .to_string();
    common::assert_contains(
        &err,
        &[
            "half.safetensors",
            "no optimiser state for color_weights, density_weights, hash_table",
            "--resume",
        ],
    );
    common::finish(ctx);
}

/// `export` (what `vknerf export checkpoint` runs) on a file: the report
/// names both files, their sizes, every tensor written and every one left
/// out; it refuses to write over the checkpoint it reads.
#[test]
fn export_reports_what_it_wrote_and_keeps_its_input() {
    use vknerf::nerf::checkpoint::export;
    let dir = common::TempDir::new("ckpt-export");
    let input = dir.path().join("checkpoint.safetensors");
    let out = dir.path().join("sub/half.safetensors");
    training_sample().save(&input).unwrap();
    let before = std::fs::read(&input).unwrap();
    let report = export(&input, &out, Dtype::F16).unwrap();
    assert_eq!(report.bytes_before, before.len() as u64);
    assert_eq!(report.bytes_after, std::fs::metadata(&out).unwrap().len());
    assert_eq!(
        report.written,
        [
            ("density_mlp".to_string(), vec![3, 2], Dtype::F16),
            ("hash_table".to_string(), vec![5], Dtype::F16),
            ("occupancy_grid".to_string(), vec![64], Dtype::F32),
        ]
    );
    assert_eq!(
        report.dropped,
        [
            "density_mlp.adam_m",
            "density_mlp.adam_v",
            "hash_table.adam_m",
            "hash_table.adam_v"
        ]
    );
    common::assert_contains(
        &report.summary(),
        &[
            "checkpoint.safetensors",
            "half.safetensors",
            "hash_table [5] F16 (10 bytes)",
            "occupancy_grid [64] F32 (256 bytes)",
            "left out (optimiser state): density_mlp.adam_m",
        ],
    );
    assert_eq!(
        Checkpoint::load(&out).unwrap(),
        training_sample().for_distribution(Dtype::F16).unwrap()
    );
    let err = export(&input, &input, Dtype::F16).unwrap_err().to_string();
    common::assert_contains(&err, &["checkpoint.safetensors", "--out is the checkpoint"]);
    assert_eq!(std::fs::read(&input).unwrap(), before);
    // No temporary file is left beside the export.
    assert_eq!(common::files_under(&dir.path().join("sub")).len(), 1);
}
