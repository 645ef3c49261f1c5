//! Mip-NeRF's multiscale protocol from the command line: `vknerf train
//! --multiscale` trains on every image at four scales and scores its
//! held-out views at each; `vknerf eval --multiscale` reports PSNR and SSIM
//! per scale and their average in metrics.json; `render --multiscale` without
//! a dataset is refused with a clear message. (The copies themselves are
//! tested in `tests/suite/datasets.rs`; the per-scale summary in `tests/suite/eval.rs`.)

use crate::common;

use std::path::Path;
use std::process::Command;

use common::{assert_contains, TempDir};

fn vknerf(args: &[&str], paths: &[(&str, &Path)]) -> (Option<i32>, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_vknerf"));
    c.args(args);
    for (flag, p) in paths {
        c.arg(flag).arg(p);
    }
    let o = c.output().unwrap();
    let text =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    (o.status.code(), text)
}

#[test]
fn train_and_eval_report_every_scale() {
    let dir = TempDir::new("multiscale_cli");
    let scene = dir.path().join("scene");
    let gen = vknerf::scene::generator::GenerateOptions {
        views: 8,
        size: 32,
        seed: 4,
        motion: None,
        specular: false,
    };
    vknerf::scene::generator::generate(&scene, &gen).unwrap();
    let out = dir.path().join("train");
    let (code, text) = vknerf(
        &[
            "train",
            "--preset",
            "demo",
            "--batch-samples",
            "8192",
            "--steps",
            "20",
            "--multiscale",
        ],
        &[("--data", &scene), ("--out", &out)],
    );
    assert_eq!(code, Some(0), "{text}");
    assert_contains(
        &text,
        &[
            "multiscale: 32 views (8 at each",
            "scale 1/8",
            "(average over scales)",
        ],
    );
    let ckpt = out.join("checkpoint.safetensors");
    let eval = dir.path().join("eval");
    let (code, text) = vknerf(
        &["eval", "--split", "test", "--multiscale"],
        &[
            ("--checkpoint", &ckpt),
            ("--data", &scene),
            ("--out", &eval),
        ],
    );
    assert_eq!(code, Some(0), "{text}");
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(eval.join("metrics.json")).unwrap()).unwrap();
    let test = &m["views"];
    let per = test["per_scale"]
        .as_array()
        .expect("per_scale in metrics.json");
    let scales: Vec<u64> = per.iter().map(|s| s["scale"].as_u64().unwrap()).collect();
    assert_eq!(scales, [1, 2, 4, 8]);
    let n = per[0]["views"].as_u64().unwrap();
    assert!(n >= 1 && per.iter().all(|s| s["views"].as_u64() == Some(n)));
    assert_eq!(test["views"].as_array().unwrap().len() as u64, 4 * n);
    let avg: f64 = per
        .iter()
        .map(|s| s["mean_psnr"].as_f64().unwrap())
        .sum::<f64>()
        / 4.0;
    assert!((test["mean_psnr"].as_f64().unwrap() - avg).abs() < 1e-9);
    // The smallest views are 4x4 renders of the 32-pixel images.
    let small = image::open(eval.join(format!("{:03}.png", 3 * n))).unwrap();
    assert_eq!((small.width(), small.height()), (4, 4));

    let (code, text) = vknerf(
        &["render", "--split", "orbit", "--multiscale"],
        &[("--checkpoint", &ckpt), ("--out", &dir.path().join("r"))],
    );
    assert_ne!(code, Some(0));
    assert_contains(&text, &["render --multiscale", "--data"]);
}

/// `vknerf-bench quality --multiscale`: each point carries PSNR and SSIM per
/// scale (four), and its PSNR is their average.
#[test]
fn quality_bench_reports_every_scale() {
    let dir = TempDir::new("multiscale_quality");
    let scene = dir.path().join("scene");
    let gen = vknerf::scene::generator::GenerateOptions {
        views: 8,
        size: 32,
        seed: 6,
        motion: None,
        specular: false,
    };
    vknerf::scene::generator::generate(&scene, &gen).unwrap();
    let json = dir.path().join("quality.json");
    let o = Command::new(env!("CARGO_BIN_EXE_vknerf-bench"))
        .args(["quality", "--presets", "demo", "--batch-samples", "8192"])
        .args(["--seconds", "2", "--fractions", "1", "--eval-views", "1"])
        .arg("--multiscale")
        .arg("--data")
        .arg(&scene)
        .arg("--charts")
        .arg(dir.path().join("q"))
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{text}");
    assert_contains(&text, &["PSNR (SSIM) per scale", " 1/8: "]);
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let point = &doc["runs"][0]["points"][0];
    let scales = point["scales"].as_array().expect("scales in each point");
    let got: Vec<u64> = scales
        .iter()
        .map(|s| s["scale"].as_u64().unwrap())
        .collect();
    assert_eq!(got, [1, 2, 4, 8]);
    let avg = scales
        .iter()
        .map(|s| s["psnr"]["median"].as_f64().unwrap())
        .sum::<f64>()
        / 4.0;
    assert!((point["psnr"]["median"].as_f64().unwrap() - avg).abs() < 1e-9);
}
