//! `vknerf fit-image` (src/fit_image.rs): the loss kernel against its oracle,
//! the flags' errors, and every method fitting the generated test image on the
//! device, with the known ordering (a ReLU MLP on raw coordinates blurs; the
//! encodings, SIREN and the hash grid are sharp).

use crate::common;

use vknerf::fit_image::{
    self, fit_image_loss_eval, fit_image_loss_train, FitImageLoss, FitOptions, FitReport,
    FitTarget, Method,
};
use vknerf::rng::Rng;

#[test]
fn loss_kernel_matches_its_oracle() {
    let ctx = common::context();
    let loss = FitImageLoss::new(&ctx).unwrap();
    let mut rng = Rng::new(3);
    let n_pixels = 1500usize;
    let target_rgb = rng.vec(3 * n_pixels, 0.0, 1.0);
    let target = ctx.buffer_from("target", &target_rgb).unwrap();
    for &n in &common::ODD_SIZES[..3] {
        for (scale, offset) in [(1.0f32, 0.0f32), (0.5, 0.5)] {
            let pred_v = rng.vec(3 * n, -1.3, 1.3);
            let idx: Vec<u32> = (0..n).map(|_| rng.below(n_pixels as u32)).collect();
            let pred = ctx.buffer_from("pred", &pred_v).unwrap();
            let indices = ctx.buffer_from("indices", &idx).unwrap();
            let d_pred = ctx.create_buffer("d_pred", 12 * n as u64).unwrap();
            let sq = ctx.create_buffer("sq", 4 * n as u64).unwrap();
            let grad_scale = 1.0 / n as f32;
            let mut rec = ctx.recorder();
            loss.record_train(
                &mut rec, &pred, &indices, &target, &d_pred, &sq, n as u32, scale, offset,
                grad_scale,
            )
            .unwrap();
            ctx.submit(rec).unwrap();
            let (want_d, want_sq) =
                fit_image_loss_train(&pred_v, &idx, &target_rgb, scale, offset, grad_scale);
            let got_d: Vec<f32> = ctx.download(&d_pred).unwrap();
            let got_sq: Vec<f32> = ctx.download(&sq).unwrap();
            for (g, w) in got_d.iter().zip(&want_d).chain(got_sq.iter().zip(&want_sq)) {
                assert!(
                    (g - w).abs() <= 1e-6 * (1.0 + w.abs()),
                    "train n={n}: {g} vs {w}"
                );
            }

            // Evaluation of pixels base .. base + n of the image.
            let base = n_pixels - n;
            let err = ctx.create_buffer("err", 4 * n_pixels as u64).unwrap();
            let recon = ctx.create_buffer("recon", 12 * n_pixels as u64).unwrap();
            let mut rec = ctx.recorder();
            loss.record_eval(
                &mut rec,
                &pred,
                &target,
                &err,
                &recon,
                base as u32,
                n as u32,
                scale,
                offset,
            )
            .unwrap();
            ctx.submit(rec).unwrap();
            let (want_err, want_recon) =
                fit_image_loss_eval(&pred_v, &target_rgb, base, scale, offset);
            let got_err: Vec<f32> = ctx.download(&err).unwrap();
            let got_recon: Vec<f32> = ctx.download(&recon).unwrap();
            assert!(
                got_err[..base].iter().all(|&v| v == 0.0),
                "eval wrote below base"
            );
            for (g, w) in got_err[base..]
                .iter()
                .zip(&want_err)
                .chain(got_recon[3 * base..].iter().zip(&want_recon))
            {
                assert!(
                    (g - w).abs() <= 1e-6 * (1.0 + w.abs()),
                    "eval n={n}: {g} vs {w}"
                );
            }
            assert!(want_recon.iter().all(|v| (0.0..=1.0).contains(v)));
        }
    }
    drop((loss, target));
    common::finish(ctx);
}

#[test]
fn bad_input_is_a_clear_error() {
    let err = "sigmoid".parse::<Method>().unwrap_err().to_string();
    assert!(
        err.contains("--method 'sigmoid'") && err.contains("siren"),
        "{err}"
    );
    assert_eq!("Hash".parse::<Method>().unwrap(), Method::Hash);
    let missing = std::path::Path::new("/nonexistent/vknerf-fit-image.png");
    let err = FitTarget::load(missing, 64).unwrap_err().to_string();
    assert!(err.contains("/nonexistent/vknerf-fit-image.png"), "{err}");
    let dir = std::env::temp_dir().join(format!("vknerf-fit-image-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let junk = dir.join("junk.png");
    std::fs::write(&junk, b"not an image").unwrap();
    let err = FitTarget::load(&junk, 64).unwrap_err().to_string();
    assert!(err.contains("--image") && err.contains("junk.png"), "{err}");
    let opts = FitOptions {
        steps: 0,
        ..FitOptions::default()
    };
    let err = opts.validate().unwrap_err().to_string();
    assert!(err.contains("--steps"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn generated_image_has_sharp_edges_and_loads_back() {
    let t = FitTarget::generated(64);
    assert_eq!((t.width, t.height, t.rgb.len()), (64, 64, 64 * 64 * 3));
    assert_eq!(t, FitTarget::generated(64), "deterministic");
    // Sharp: many horizontal neighbours differ by more than half the range.
    let jumps = (0..64 * 63)
        .filter(|&k| {
            let (y, x) = (k / 63, k % 63);
            let a = 3 * (y * 64 + x);
            (0..3).any(|c| (t.rgb[a + c] - t.rgb[a + 3 + c]).abs() > 0.5)
        })
        .count();
    assert!(jumps > 400, "{jumps} sharp edges");
    // A PNG written and loaded back (same size: no resampling) is the same to 8 bits.
    let dir = std::env::temp_dir().join(format!("vknerf-fit-image-gen-{}", std::process::id()));
    let png = dir.join("generated.png");
    vknerf::eval::output::write_png_rgb(&png, 64, 64, &t.rgb).unwrap();
    let back = FitTarget::load(&png, 64).unwrap();
    assert_eq!((back.width, back.height), (64, 64));
    assert!(back
        .rgb
        .iter()
        .zip(&t.rgb)
        .all(|(a, b)| (a - b).abs() <= 0.5 / 255.0 + 1e-6));
    let half = FitTarget::load(&png, 32).unwrap();
    assert_eq!((half.width, half.height), (32, 32));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Small networks and a short run, so the whole comparison takes well under a
/// minute on lavapipe with validation on.
fn test_options() -> FitOptions {
    FitOptions {
        steps: 200,
        batch: 1 << 11,
        eval_every: 100,
        width: 64,
        depth: 3,
        hash_width: 32,
        hash_depth: 2,
        hash_log2_size: 14,
        ..FitOptions::default()
    }
}

#[test]
fn every_method_fits_the_generated_image_in_the_known_order() {
    let ctx = common::context();
    let target = FitTarget::generated(64);
    let opts = test_options();
    let floor = target.mean_colour_psnr();
    let mut reports: Vec<FitReport> = Vec::new();
    for m in Method::ALL {
        let r = fit_image::fit(&ctx, &target, m, &opts, &mut |_, _| {}).unwrap();
        println!(
            "{m:<8} {:6.2} dB  ({:.1} s training, {:.1} s warm-up, {} params)",
            r.final_psnr, r.train_seconds, r.warmup_seconds, r.n_params
        );
        // The PSNR the device reported is the PSNR of the reconstruction read back.
        let host = vknerf::eval::metrics::psnr(&r.reconstruction, &target.rgb);
        assert!(
            (host - r.final_psnr).abs() < 0.01,
            "{m}: {host} vs {}",
            r.final_psnr
        );
        assert_eq!(r.curve.len(), 3, "{m}: evaluations at 0, 100, 200");
        reports.push(r);
    }
    let psnr = |m: Method| reports.iter().find(|r| r.method == m).unwrap().final_psnr;
    println!("mean-colour PSNR {floor:.2} dB");
    // Floors. Predicting the mean colour scores `floor` (10.0 dB on this
    // image). The ReLU MLP on raw coordinates learns only the low frequencies
    // (the spectral bias that motivates the encodings): it must beat the mean,
    // if only a little (11.2 dB measured at 200 steps, 11.6 at 300).
    // Everything else resolves the checkerboard, rings and edges: measured
    // 20.1 (pe), 20.7 (siren), 27.5 (fourier) and 36.2 (hash) dB at 200 steps
    // (2026-12-24), so 5 dB over the mean and 3 dB over the ReLU MLP leave a
    // wide margin for other devices' rounding while still failing a blurry fit.
    assert!(
        psnr(Method::Relu) > floor + 0.3,
        "relu {}",
        psnr(Method::Relu)
    );
    for m in [Method::Pe, Method::Fourier, Method::Siren, Method::Hash] {
        assert!(psnr(m) > floor + 5.0, "{m}: {} dB", psnr(m));
        assert!(
            psnr(m) > psnr(Method::Relu) + 3.0,
            "{m}: {} dB, relu {} dB",
            psnr(m),
            psnr(Method::Relu)
        );
    }

    let dir = std::env::temp_dir().join(format!("vknerf-fit-image-out-{}", std::process::id()));
    let written = fit_image::write_outputs(&ctx, &dir, &target, &opts, &reports, true).unwrap();
    for name in [
        "relu.png",
        "hash.png",
        "fit_image.json",
        "fit_image_psnr.png",
        "fit_image_psnr.svg",
        "fit_image_compare.png",
    ] {
        assert!(
            dir.join(name).is_file(),
            "{name} missing; wrote {written:?}"
        );
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("fit_image.json")).unwrap()).unwrap();
    assert_eq!(json["methods"].as_array().unwrap().len(), 5);
    assert_eq!(json["methods"][4]["method"], "hash");
    std::fs::remove_dir_all(&dir).unwrap();
    drop(reports);
    common::finish(ctx);
}
