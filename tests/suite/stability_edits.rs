//! The stability study's data and model edits, without a device:
//! `data::add_image_noise` (`vknerf train --image-noise`) and
//! `data::spread_exposures` (`--exposure-spread`): deterministic from the
//! seed, alpha kept, values as stated; `vknerf generate --specular`: the same
//! scene but for the shiny terms, depth and cameras identical;
//! `ModelConfig::with_sh_degree` (`--sh-degree`, `--no-view-dirs`): the
//! colour network's input as stated, and degree 1 the same for every
//! direction.

use crate::common;

use common::TempDir;
use vknerf::data::views::exposure_factors;
use vknerf::data::{add_image_noise, spread_exposures, Dataset};
use vknerf::nerf::config::ModelConfig;
use vknerf::oracle::sh_encode::sh_encode_forward;
use vknerf::scene::generator::{generate, GenerateOptions};
use vknerf::scene::Scene;

fn scene(dir: &TempDir) -> Dataset {
    common::generated_train(dir.path(), 6, 24, 2)
}

/// (colour values, alpha values) of every frame.
fn split_channels(ds: &Dataset) -> (Vec<u8>, Vec<u8>) {
    let (mut rgb, mut a) = (Vec::new(), Vec::new());
    for f in &ds.frames {
        let c = f.image.channels as usize;
        assert_eq!(c, 4, "the generated scene is RGBA");
        for px in f.image.pixels.chunks_exact(c) {
            rgb.extend_from_slice(&px[..3]);
            a.push(px[3]);
        }
    }
    (rgb, a)
}

#[test]
fn image_noise_has_its_sigma_and_comes_from_the_seed() {
    let dir = TempDir::new("image-noise");
    let clean = scene(&dir);
    let mut noisy = clean.clone();
    add_image_noise(&mut noisy, 0.05, 3).unwrap();
    let (c_rgb, c_a) = split_channels(&clean);
    let (n_rgb, n_a) = split_channels(&noisy);
    assert_eq!(c_a, n_a, "alpha is kept");
    // Away from the clamps the difference is the noise: mean 0, sigma 12.75.
    let d: Vec<f64> = c_rgb
        .iter()
        .zip(&n_rgb)
        .filter(|(c, _)| (50..=205).contains(*c))
        .map(|(&c, &n)| n as f64 - c as f64)
        .collect();
    assert!(d.len() > 2000, "{} values away from the clamps", d.len());
    let mean = d.iter().sum::<f64>() / d.len() as f64;
    let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d.len() as f64).sqrt();
    // Rounding to 8 bits adds 1/12 of a level's variance.
    let want = (12.75f64.powi(2) + 1.0 / 12.0).sqrt();
    assert!(mean.abs() < 0.6, "mean {mean}");
    assert!((sd - want).abs() < 0.05 * want, "sd {sd}, want {want}");
    // Same seed, same bytes; another seed, others.
    let mut again = clean.clone();
    add_image_noise(&mut again, 0.05, 3).unwrap();
    let mut other = clean.clone();
    add_image_noise(&mut other, 0.05, 4).unwrap();
    assert_eq!(split_channels(&again).0, n_rgb);
    assert_ne!(split_channels(&other).0, n_rgb);
    // Sigma 0 changes nothing.
    let mut zero = clean.clone();
    add_image_noise(&mut zero, 0.0, 3).unwrap();
    assert_eq!(split_channels(&zero).0, c_rgb);
    for bad in [-0.1, f32::NAN, 1.5] {
        let err = add_image_noise(&mut clean.clone(), bad, 0)
            .unwrap_err()
            .to_string();
        common::assert_contains(&err, &["transforms_train.json", "image-noise"]);
    }
}

#[test]
fn exposure_factors_are_log_uniform_and_scale_each_view() {
    let dir = TempDir::new("exposure");
    let clean = scene(&dir);
    let mut scaled = clean.clone();
    let factors = spread_exposures(&mut scaled, 0.5, 1.5, 9).unwrap();
    assert_eq!(factors.len(), clean.frames.len());
    assert_eq!(factors, exposure_factors(clean.frames.len(), 0.5, 1.5, 9));
    assert_ne!(factors, exposure_factors(clean.frames.len(), 0.5, 1.5, 10));
    for ((c, s), k) in clean.frames.iter().zip(&scaled.frames).zip(&factors) {
        assert!((0.5..=1.5).contains(k), "factor {k}");
        for (pc, ps) in c
            .image
            .pixels
            .chunks_exact(4)
            .zip(s.image.pixels.chunks_exact(4))
        {
            assert_eq!(pc[3], ps[3], "alpha is kept");
            for i in 0..3 {
                let want = (pc[i] as f32 * k).round().min(255.0) as u8;
                assert_eq!(ps[i], want, "value {} x {k}", pc[i]);
            }
        }
    }
    // Log-uniform: P(f < 1) = ln(1/0.5) / ln(1.5/0.5) = 0.631 (uniform: 0.5).
    let many = exposure_factors(4000, 0.5, 1.5, 1);
    let below = many.iter().filter(|&&f| f < 1.0).count() as f64 / many.len() as f64;
    let want = 2f64.ln() / 3f64.ln();
    assert!(
        (below - want).abs() < 0.03,
        "P(f < 1) = {below}, want {want}"
    );
    for (lo, hi) in [(0.0, 1.0), (1.5, 0.5), (f32::NAN, 1.0)] {
        let err = spread_exposures(&mut clean.clone(), lo, hi, 0)
            .unwrap_err()
            .to_string();
        common::assert_contains(&err, &["transforms_train.json", "exposure-spread"]);
    }
}

#[test]
fn specular_scene_differs_only_in_its_highlights() {
    let plain = Scene::builtin();
    let shiny = Scene::builtin().shiny();
    assert_eq!(plain.primitives.len(), shiny.primitives.len());
    assert_eq!(plain.light_dir, shiny.light_dir);
    for (a, b) in plain.primitives.iter().zip(&shiny.primitives) {
        assert_eq!(
            (a.shape, a.center, a.rotation),
            (b.shape, b.center, b.rotation)
        );
        assert_eq!(a.material.texture, b.material.texture);
        assert!(b.material.specular >= vknerf::scene::SHINY_SPECULAR);
        assert!(b.material.shininess >= vknerf::scene::SHINY_SHININESS);
    }
    let (a, b) = (TempDir::new("plain"), TempDir::new("shiny"));
    let opts = GenerateOptions {
        views: 4,
        size: 24,
        seed: 1,
        motion: None,
        specular: false,
    };
    let ga = generate(a.path(), &opts).unwrap();
    let gb = generate(
        b.path(),
        &GenerateOptions {
            specular: true,
            ..opts.clone()
        },
    )
    .unwrap();
    assert_eq!(ga.files.len(), gb.files.len());
    let (mut images_differ, mut images, mut same) = (0, 0, 0);
    for (fa, fb) in ga.files.iter().zip(&gb.files) {
        let rel = fa.strip_prefix(a.path()).unwrap();
        assert_eq!(rel, fb.strip_prefix(b.path()).unwrap());
        let (ba, bb) = (std::fs::read(fa).unwrap(), std::fs::read(fb).unwrap());
        match fa.extension().and_then(|e| e.to_str()) {
            // Depth and the cameras (the JSON) are the same bytes.
            Some("exr") | Some("json") => {
                assert_eq!(ba, bb, "{} differs", rel.display());
                same += 1;
            }
            Some("png") => {
                images += 1;
                images_differ += (ba != bb) as usize;
            }
            _ => {}
        }
    }
    // 4 train, 1 val, 1 test view: 6 depth maps and 3 transforms files.
    assert!(same >= 9, "{same} depth and camera files compared");
    assert!(images >= 6, "{images} images");
    assert_eq!(images_differ, images, "every image has its highlights");
    let moving = GenerateOptions {
        motion: Some(1.0),
        specular: true,
        ..opts
    };
    let err = generate(TempDir::new("moving").path(), &moving)
        .unwrap_err()
        .to_string();
    common::assert_contains(&err, &["--specular", "--motion"]);
}

#[test]
fn sh_degree_sets_the_colour_input_and_degree_one_drops_the_direction() {
    let base = ModelConfig::instant_ngp(256);
    assert_eq!(base.dir_encoding.degree, 4);
    for degree in 1..=4u32 {
        let cfg = base.clone().with_sh_degree(degree).unwrap();
        assert_eq!(cfg.dir_encoding.degree, degree);
        assert_eq!(
            cfg.rgb_network.n_input,
            degree * degree + cfg.network.n_output
        );
        cfg.validate().unwrap();
        // With codes, in either order.
        let a = cfg.clone().with_appearance(8, 5);
        let b = base
            .clone()
            .with_appearance(8, 5)
            .with_sh_degree(degree)
            .unwrap();
        assert_eq!(a, b);
        a.validate().unwrap();
    }
    // Degree 1 (--no-view-dirs): the encoding of every direction is the
    // one constant, so nothing of the direction reaches the colour network.
    let dirs = vknerf::rng::Rng::new(4).unit_vectors(64);
    let sh = sh_encode_forward(1, &dirs);
    assert_eq!(sh.len(), 64);
    assert!(sh.iter().all(|&v| v == sh[0]), "{sh:?}");
    assert!((sh[0] - 0.282_094_8).abs() < 1e-6);
    let sh2 = sh_encode_forward(2, &dirs);
    assert!(
        sh2.chunks(4).any(|c| c[1] != sh2[1]),
        "degree 2 sees the direction"
    );
    for bad in [0, 5] {
        let err = base.clone().with_sh_degree(bad).unwrap_err().to_string();
        common::assert_contains(&err, &["--sh-degree", "1 to 4"]);
    }
    let err = ModelConfig::nerf()
        .with_sh_degree(2)
        .unwrap_err()
        .to_string();
    common::assert_contains(&err, &["--no-view-dirs", "'nerf'"]);
}
