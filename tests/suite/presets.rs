//! End to end, one test per dense preset (`nerf`, `mip_nerf`, `siren`,
//! `fourier`; the
//! `instant_ngp` preset has its own in tests/suite/train.rs): each preset's model,
//! at a reduced width so that it compiles and trains in seconds on
//! lavapipe, trains on a tiny generated scene through `nerf::model` (the
//! CLI's path) and must reach a PSNR floor on held-out views, under
//! validation. The full-size presets are checked for the papers' shapes.
//!
//! The floor: predicting the white background everywhere scores about 13 dB
//! on this scene (asserted below 16 dB, so a changed scene is noticed), and
//! predicting the training images' mean colour everywhere (what a model
//! that learned only that would render) scores about as much. Each model
//! must beat the better of the two by 4 dB, which it cannot do without
//! placing the object's silhouette and its colours. Measured on lavapipe at
//! these seeds (white 13.18 dB, mean colour 14.06 dB, so the floor is 18.06
//! dB) after 150 steps (2026-12-24): nerf 20.32, nerf coarse-only 20.24,
//! siren 20.19, fourier 19.85, mip_nerf 21.42, nerf with Mip-NeRF's sampling
//! and one network 20.25 dB (that variant now trains 20 steps: see its test): the floor leaves 1.8 to 3.4 dB for run-to-run
//! differences (atomic summation order; 0.08 dB at most between two runs at
//! 200 steps, where the same models scored 20.7 to 22.2 dB). `mip_nerf` is
//! held to the same floor as `nerf`.

use crate::common;

use vknerf::data::{load_blender, Split};
use vknerf::eval::metrics::psnr;
use vknerf::nerf::config::{DenseShape, HierarchicalMode, ModelConfig, PositionEncoding};
use vknerf::nerf::model::{model_from, new_model};
use vknerf::oracle::dense::DenseActivation;
use vknerf::oracle::fourier_encode::FourierConfig;
use vknerf::scene::generator::{generate, GenerateOptions};

/// Training steps of each preset's run.
const STEPS: u32 = 150;

const SMALL: DenseShape = DenseShape {
    width: 64,
    depth: 3,
    color_width: 32,
    coarse_samples: 24,
    fine_samples: 24,
    rays_per_batch: 256,
};

fn scene(tag: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("vknerf-preset-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    generate(
        &dir,
        &GenerateOptions {
            views: 40,
            size: 32,
            seed: 3,
            motion: None,
            specular: false,
        },
    )
    .unwrap();
    dir
}

/// The scores a model is held against: `(white, mean colour)`, the mean
/// test PSNR of the white background and of the training images' mean
/// colour.
type Baselines = (f64, f64);

/// Trains `cfg` for `steps` and returns (mean test PSNR, baselines).
fn train_and_score(tag: &str, mut cfg: ModelConfig, steps: u32) -> (f64, Baselines) {
    let dir = scene(tag);
    let train = load_blender(&dir, Split::Train, 1).unwrap();
    let test = load_blender(&dir, Split::Test, 1).unwrap();
    let ctx = common::context();
    cfg.optimizer.learning_rate *= 5.0;
    let mut model = new_model(&ctx, &train, &cfg, 7).unwrap();
    for i in 0..steps {
        let st = model.step(i % 50 == 49).unwrap();
        if let Some(l) = st.loss {
            assert!(l.is_finite(), "{tag}: loss {l} at step {}", st.step);
            eprintln!("{tag} step {} loss {l:.5}", st.step);
        }
    }
    let mut mean_colour = [0f64; 3];
    let mut pixels = 0usize;
    for i in 0..train.frames.len() {
        for px in train.rgb_f32(i).chunks(3) {
            for c in 0..3 {
                mean_colour[c] += px[c] as f64;
            }
            pixels += 1;
        }
    }
    let mean_colour = mean_colour.map(|c| (c / pixels as f64) as f32);
    let (mut sum, mut base, mut mean_base) = (0.0, 0.0, 0.0);
    let views: Vec<usize> = (0..test.frames.len()).step_by(2).collect();
    for &i in &views {
        let r = model.render(&test.frames[i].camera, [1.0; 3]).unwrap();
        let truth = test.rgb_f32(i);
        sum += psnr(&r.rgb, &truth);
        base += psnr(&vec![1.0f32; truth.len()], &truth);
        let flat: Vec<f32> = (0..truth.len()).map(|k| mean_colour[k % 3]).collect();
        mean_base += psnr(&flat, &truth);
    }
    let n = views.len() as f64;
    // The checkpoint stores the preset and restores to the same renders.
    let ck = model.checkpoint().unwrap();
    assert_eq!(ck.config.preset, cfg.preset);
    let restored = model_from(&ctx, &train, &ck).unwrap();
    assert_eq!(restored.step_count(), steps);
    let a = model.render(&test.frames[0].camera, [1.0; 3]).unwrap();
    // The median depth is where a ray's weight reaches 0.5: positive on
    // opaque pixels, 0 where the opacity stays below 0.5.
    assert_eq!(a.median_depth.len(), a.opacity.len());
    for (&m, &o) in a.median_depth.iter().zip(&a.opacity) {
        assert!(m.is_finite() && m >= 0.0, "{tag}: median depth {m}");
        assert!(
            (o >= 0.5) == (m > 0.0) || (o - 0.5).abs() < 1e-3,
            "{tag}: median {m} at opacity {o}"
        );
    }
    let b = restored.render(&test.frames[0].camera, [1.0; 3]).unwrap();
    assert!(
        a.rgb
            .iter()
            .zip(&b.rgb)
            .all(|(x, y)| x.to_bits() == y.to_bits()),
        "{tag}: a restored checkpoint renders differently"
    );
    drop((model, restored));
    common::finish(ctx);
    let _ = std::fs::remove_dir_all(&dir);
    (sum / n, (base / n, mean_base / n))
}

fn assert_floor(tag: &str, (mean, (white, mean_colour)): (f64, Baselines)) {
    eprintln!(
        "{tag}: mean test PSNR {mean:.2} dB, white baseline {white:.2} dB, mean colour \
         {mean_colour:.2} dB"
    );
    assert!(white < 16.0, "baseline {white}: the test scene changed");
    let baseline = white.max(mean_colour);
    assert!(
        mean > baseline + 4.0,
        "{tag}: mean test PSNR {mean:.2} dB, baselines: white {white:.2} dB, mean colour \
         {mean_colour:.2} dB"
    );
}

#[test]
fn full_size_presets_have_the_papers_shapes() {
    let nerf = ModelConfig::preset("nerf").unwrap();
    let d = nerf.dense.as_ref().unwrap();
    assert_eq!(d.trunk.n_input, 63);
    assert_eq!(d.trunk.layers.len(), 9);
    assert!(d.trunk.layers[..8].iter().all(|l| l.n_out == 256));
    assert_eq!(
        d.trunk.layers.iter().position(|l| l.skip),
        Some(5),
        "NeRF concatenates the input before its sixth layer"
    );
    assert_eq!(d.color.n_input, 256 + 27);
    assert_eq!(d.color.layers[0].n_out, 128);
    assert_eq!((d.coarse_samples, d.fine_samples), (64, 128));
    let siren = ModelConfig::preset("siren").unwrap();
    let s = siren.dense.as_ref().unwrap();
    assert_eq!(s.position_encoding, PositionEncoding::Identity);
    assert!(s.trunk.layers[..5]
        .iter()
        .all(|l| l.activation == DenseActivation::Sine { w0: 30.0 }));
    let fourier = ModelConfig::preset("fourier").unwrap();
    assert!(matches!(
        fourier.dense.as_ref().unwrap().position_encoding,
        PositionEncoding::Fourier(_)
    ));
    let mip = ModelConfig::preset("mip_nerf").unwrap();
    let m = mip.dense.as_ref().unwrap();
    assert_eq!(
        m.position_encoding,
        PositionEncoding::Integrated(FourierConfig::positional(3, 16, false)),
        "Mip-NeRF: IPE of L = 16 octaves, no identity"
    );
    assert_eq!(m.trunk.n_input, 96);
    assert_eq!(
        m.trunk.layers, d.trunk.layers,
        "NeRF's trunk, its skip included"
    );
    assert_eq!(m.color, d.color, "NeRF's colour network");
    assert_eq!((m.coarse_samples, m.fine_samples), (128, 128));
    assert_eq!(m.hierarchical, HierarchicalMode::MipNerf);
    assert!(m.shared_network);
    assert_eq!(m.coarse_loss_weight, 0.1);
    assert_eq!(m.rays_per_batch, 256);
    // NeRF's fields default so that checkpoints written before them load
    // as they were.
    let mut json: serde_json::Value = serde_json::to_value(&nerf).unwrap();
    let dense = json["dense"].as_object_mut().unwrap();
    for key in ["hierarchical", "shared_network", "coarse_loss_weight"] {
        assert!(dense.remove(key).is_some(), "{key}");
    }
    assert_eq!(serde_json::from_value::<ModelConfig>(json).unwrap(), nerf);
    for cfg in [&nerf, &mip, &siren, &fourier] {
        cfg.validate().unwrap();
        // The preset survives the checkpoint's JSON.
        let json = serde_json::to_string(cfg).unwrap();
        let back: ModelConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(&back, cfg);
    }
}

#[test]
fn nerf_preset_trains_on_a_tiny_scene() {
    assert_floor(
        "nerf",
        train_and_score("nerf", ModelConfig::nerf_with(SMALL), STEPS),
    );
}

#[test]
fn nerf_preset_coarse_only_trains_on_a_tiny_scene() {
    let shape = DenseShape {
        fine_samples: 0,
        coarse_samples: 48,
        ..SMALL
    };
    assert_floor(
        "nerf coarse-only",
        train_and_score("coarse", ModelConfig::nerf_with(shape), STEPS),
    );
}

#[test]
fn siren_preset_trains_on_a_tiny_scene() {
    assert_floor(
        "siren",
        train_and_score("siren", ModelConfig::siren_with(SMALL), STEPS),
    );
}

#[test]
fn fourier_preset_trains_on_a_tiny_scene() {
    assert_floor(
        "fourier",
        train_and_score("fourier", ModelConfig::fourier_with(SMALL), STEPS),
    );
}

/// Mip-NeRF's sampling and training without its encoding: intervals, the
/// fine pass resampled from the blurred coarse weights through the same
/// network, the coarse loss weighted 0.1. The checkpoint holds one field,
/// and a few steps train with finite losses. Its training to the floor is
/// `mip_nerf_preset_trains_on_a_tiny_scene`'s: the same sampling and one
/// network, with the integrated encoding in front (whose kernel has its own
/// oracle tests), so a second 150-step run here (85 s of the suite) checked
/// nothing that one does not.
#[test]
fn nerf_with_mip_sampling_and_one_network_keeps_one_field_and_trains() {
    let mut cfg = ModelConfig::nerf_with(SMALL);
    let d = cfg.dense.as_mut().unwrap();
    d.hierarchical = HierarchicalMode::MipNerf;
    d.shared_network = true;
    d.coarse_loss_weight = 0.1;
    let ctx = common::context();
    let dir = scene("shared-ck");
    let train = load_blender(&dir, Split::Train, 1).unwrap();
    let model = new_model(&ctx, &train, &cfg, 7).unwrap();
    let ck = model.checkpoint().unwrap();
    let mut names: Vec<&str> = ck.tensors.keys().map(|k| k.as_str()).collect();
    names.sort();
    assert!(
        names.iter().all(|n| n.starts_with("coarse.")),
        "one network, one field in the checkpoint: {names:?}"
    );
    assert_eq!(
        model.render_path_name(),
        "hierarchical (coarse + fine, one network)"
    );
    drop(model);
    cfg.optimizer.learning_rate *= 5.0;
    let mut model = new_model(&ctx, &train, &cfg, 7).unwrap();
    let mut losses = Vec::new();
    for i in 0..20 {
        if let Some(l) = model.step(i % 5 == 4).unwrap().loss {
            assert!(l.is_finite(), "loss {l} at step {i}");
            losses.push(l);
        }
    }
    assert_eq!(losses.len(), 4, "{losses:?}");
    drop(model);
    common::finish(ctx);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn mip_nerf_preset_trains_on_a_tiny_scene() {
    assert_floor(
        "mip_nerf",
        train_and_score("mip", ModelConfig::mip_nerf_with(SMALL), STEPS),
    );
}

/// `instant_ngp_mip` is `instant_ngp` plus the footprint weighting: listed
/// and described, the same grid otherwise, the flag stored in the
/// configuration's JSON (checkpoints) and absent from a plain one's, so
/// configurations written before it load as plain grids; with scene
/// contraction it is refused with a message saying what to do.
#[test]
fn instant_ngp_mip_is_instant_ngp_with_the_footprint_weighting() {
    assert!(ModelConfig::PRESETS.contains(&"instant_ngp_mip"));
    assert!(ModelConfig::describe_presets()
        .iter()
        .any(|(name, about)| *name == "instant_ngp_mip" && about.contains("erf")));
    let mip = ModelConfig::preset("instant_ngp_mip").unwrap();
    let plain = ModelConfig::preset("instant_ngp").unwrap();
    assert!(mip.encoding.footprint_weighting);
    assert!(!plain.encoding.footprint_weighting);
    let mut same = mip.clone();
    same.preset = plain.preset.clone();
    same.encoding.footprint_weighting = false;
    assert_eq!(same, plain);
    mip.validate().unwrap();
    assert!(mip.summary().contains("footprint"));
    let json = serde_json::to_string(&mip).unwrap();
    assert!(json.contains("\"footprint_weighting\":true"), "{json}");
    let back: ModelConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, mip);
    let plain_json = serde_json::to_string(&plain).unwrap();
    assert!(!plain_json.contains("footprint_weighting"));
    let old: ModelConfig = serde_json::from_str(&plain_json).unwrap();
    assert!(!old.encoding.footprint_weighting);
    let mut contracted = mip.clone();
    contracted.contraction = true;
    let e = contracted.validate().unwrap_err().to_string();
    assert!(
        e.contains("bounded scenes") && e.contains("contraction"),
        "{e}"
    );
}
