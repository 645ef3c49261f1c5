//! Model configuration presets and the safetensors checkpoint format.

use std::collections::BTreeMap;
use std::path::PathBuf;

use vknerf::nerf::checkpoint::{Checkpoint, Tensor};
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
        Tensor {
            shape: vec![3, 2],
            data: vec![1.0, -2.5, 3.25, f32::MIN_POSITIVE, 0.0, -0.0],
        },
    );
    tensors.insert(
        "hash_table".into(),
        Tensor {
            shape: vec![5],
            data: (0..5).map(|i| i as f32 * 0.1).collect(),
        },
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
        Tensor {
            shape: vec![101 * 16],
            data: (0..101 * 16).map(|i| (i as f32 * 0.37).sin()).collect(),
        },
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
    let n = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&good[8..8 + n]).unwrap();
    let rebuild = |h: &serde_json::Value| {
        let head = serde_json::to_vec(h).unwrap();
        let mut out = (head.len() as u64).to_le_bytes().to_vec();
        out.extend_from_slice(&head);
        out.extend_from_slice(&good[8 + n..]);
        out
    };
    let mut no_config = header.clone();
    no_config["__metadata__"]
        .as_object_mut()
        .unwrap()
        .remove("config");
    check(&rebuild(&no_config), "__metadata__.config");
    let mut bad_dtype = header.clone();
    bad_dtype["hash_table"]["dtype"] = "F16".into();
    check(&rebuild(&bad_dtype), "tensor 'hash_table'");
    header["__metadata__"]["step"] = "many".into();
    check(&rebuild(&header), "__metadata__.step");
    let missing = Checkpoint::load(&dir.join("absent.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(missing.contains("absent.safetensors"), "{missing}");
    std::fs::remove_dir_all(&dir).unwrap();
}
