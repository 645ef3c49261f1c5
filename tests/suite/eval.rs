//! Evaluation metrics and output writers, CPU only: PSNR against known MSEs,
//! SSIM against closed forms and an independent naive implementation, and
//! every writer's file decoded back (nothing else left in the folder); the
//! MP4 / WebM writer through the system's ffmpeg (these fail without it:
//! tools/setup.sh installs it).

use crate::common;

use std::path::{Path, PathBuf};

use common::assert_contains;
use common::video::{crop, decode, ffmpeg, psnr_u8};
use image::AnimationDecoder;
use vknerf::eval::metrics::{gaussian_window, mse, SSIM_K1, SSIM_K2};
use vknerf::eval::video::{video_size, Ffmpeg, VideoEncoder, VideoFormat};
use vknerf::eval::{
    depth_preview_range, json_f64, psnr, ssim, viridis, write_depth_exr, write_depth_preview,
    write_gif, write_metrics_json, write_png_rgb, write_png_rgba, PerView, Summary,
    DEPTH_BACKGROUND,
};
use vknerf::rng::Rng;
use vknerf::scene::read_depth_exr;

/// A fresh folder under the temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let p =
            std::env::temp_dir().join(format!("vknerf-test-eval-{name}-{}", std::process::id()));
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

/// The names in `dir`, sorted.
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn random_image(rng: &mut Rng, w: usize, h: usize) -> Vec<f32> {
    rng.vec(w * h * 3, 0.0, 1.0)
}

/// A smooth, non-constant test image.
fn smooth_image(w: usize, h: usize) -> Vec<f32> {
    let mut v = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let (fx, fy) = (x as f32 / w as f32, y as f32 / h as f32);
            v.push(0.5 + 0.4 * (6.0 * fx).sin() * (4.0 * fy).cos());
            v.push(0.3 + 0.5 * fx * fy);
            v.push(0.5 + 0.3 * (9.0 * (fx + fy)).sin());
        }
    }
    v
}

const C1: f64 = (SSIM_K1 * 1.0) * (SSIM_K1 * 1.0);
const C2: f64 = (SSIM_K2 * 1.0) * (SSIM_K2 * 1.0);

/// SSIM written independently of the library: for every valid 11x11 window
/// (top-left corner loop), a 2-D Gaussian weight built directly (not as a
/// product of normalised 1-D windows), centred moments instead of
/// `E[x^2] - mu^2`, and the Wang et al. formula; mean over windows, per
/// channel, then over channels.
#[allow(clippy::needless_range_loop)] // the plain double loop is the point
fn naive_ssim(a: &[f32], b: &[f32], w: usize, h: usize) -> f64 {
    const K: usize = 11;
    let mut g = [[0f64; K]; K];
    let mut total = 0.0;
    for (i, row) in g.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            let (di, dj) = (i as f64 - 5.0, j as f64 - 5.0);
            *v = (-(di * di + dj * dj) / (2.0 * 1.5 * 1.5)).exp();
            total += *v;
        }
    }
    for row in g.iter_mut() {
        for v in row.iter_mut() {
            *v /= total;
        }
    }
    let px = |img: &[f32], x: usize, y: usize, c: usize| img[(y * w + x) * 3 + c] as f64;
    let mut channel_sum = 0.0;
    for c in 0..3 {
        let mut sum = 0.0;
        let mut count = 0usize;
        for y0 in 0..=h - K {
            for x0 in 0..=w - K {
                let (mut ma, mut mb) = (0.0, 0.0);
                for dy in 0..K {
                    for dx in 0..K {
                        ma += g[dy][dx] * px(a, x0 + dx, y0 + dy, c);
                        mb += g[dy][dx] * px(b, x0 + dx, y0 + dy, c);
                    }
                }
                let (mut va, mut vb, mut cov) = (0.0, 0.0, 0.0);
                for dy in 0..K {
                    for dx in 0..K {
                        let da = px(a, x0 + dx, y0 + dy, c) - ma;
                        let db = px(b, x0 + dx, y0 + dy, c) - mb;
                        va += g[dy][dx] * da * da;
                        vb += g[dy][dx] * db * db;
                        cov += g[dy][dx] * da * db;
                    }
                }
                let l = (2.0 * ma * mb + C1) / (ma * ma + mb * mb + C1);
                let cs = (2.0 * cov + C2) / (va + vb + C2);
                sum += l * cs;
                count += 1;
            }
        }
        channel_sum += sum / count as f64;
    }
    channel_sum / 3.0
}

// ---------------------------------------------------------------- PSNR

#[test]
fn psnr_of_uniform_error_point_one_is_20_db() {
    let target = vec![0.0f32; 16 * 9 * 3];
    let pred = vec![0.1f32; 16 * 9 * 3];
    // 0.1f32 is 0.100000001490116..., so the PSNR is 20 dB to ~1.3e-7.
    assert!(
        (psnr(&pred, &target) - 20.0).abs() < 1e-6,
        "{}",
        psnr(&pred, &target)
    );
    // Mixed signs, the same magnitude.
    let target = vec![0.5f32; 300];
    let pred: Vec<f32> = (0..300)
        .map(|i| if i % 2 == 0 { 0.6 } else { 0.4 })
        .collect();
    assert!((psnr(&pred, &target) - 20.0).abs() < 1e-5);
}

#[test]
fn psnr_of_an_exactly_representable_mse_is_exact() {
    // Error 1/8 everywhere: MSE 1/64 exactly, PSNR 10 log10(64).
    let target = vec![0.5f32; 12 * 12 * 3];
    let pred = vec![0.625f32; 12 * 12 * 3];
    assert_eq!(mse(&pred, &target), 1.0 / 64.0);
    assert_eq!(psnr(&pred, &target), 10.0 * 64f64.log10());
    // Error on a quarter of the values: MSE 1/256 exactly.
    let mut pred = target.clone();
    for v in pred.iter_mut().step_by(4) {
        *v = 0.625;
    }
    assert_eq!(mse(&pred, &target), 1.0 / 256.0);
    assert!((psnr(&pred, &target) - 10.0 * 256f64.log10()).abs() < 1e-12);
}

#[test]
fn psnr_of_identical_images_is_infinite_and_json_says_inf() {
    let mut rng = Rng::new(3);
    let a = random_image(&mut rng, 8, 8);
    assert_eq!(psnr(&a, &a), f64::INFINITY);
    assert_eq!(json_f64(f64::INFINITY), serde_json::json!("inf"));
    assert_eq!(json_f64(f64::NEG_INFINITY), serde_json::json!("-inf"));
    assert_eq!(json_f64(f64::NAN), serde_json::json!("nan"));
    assert_eq!(json_f64(31.5), serde_json::json!(31.5));
}

// ---------------------------------------------------------------- SSIM

#[test]
fn ssim_of_identical_images_is_one() {
    let mut rng = Rng::new(1);
    for (w, h) in [(11, 11), (32, 24), (40, 13)] {
        let a = random_image(&mut rng, w, h);
        let s = ssim(&a, &a, w as u32, h as u32);
        assert!((s - 1.0).abs() < 1e-12, "{w}x{h}: {s}");
    }
    let a = smooth_image(30, 20);
    assert!((ssim(&a, &a, 30, 20) - 1.0).abs() < 1e-12);
}

#[test]
fn ssim_of_constant_images_is_the_luminance_term() {
    for (a, b) in [
        (0.3f32, 0.7f32),
        (0.0, 1.0),
        (0.5, 0.5),
        (0.9, 0.2),
        (0.01, 0.02),
    ] {
        let x = vec![a; 16 * 14 * 3];
        let y = vec![b; 16 * 14 * 3];
        let (a, b) = (a as f64, b as f64);
        let want = (2.0 * a * b + C1) / (a * a + b * b + C1);
        let got = ssim(&x, &y, 16, 14);
        assert!((got - want).abs() < 1e-9, "{a} vs {b}: {got} != {want}");
    }
}

#[test]
fn ssim_of_an_offset_image_is_the_mean_luminance_term() {
    // y = x + d: equal variances, covariance = variance, so the
    // contrast-structure term is 1 and SSIM is the window mean of
    // (2 mu (mu + d) + C1) / (mu^2 + (mu + d)^2 + C1).
    let (w, h) = (24usize, 19usize);
    let x = smooth_image(w, h);
    let d = 0.1f32;
    let y: Vec<f32> = x.iter().map(|v| v + d).collect();
    let taps = gaussian_window(11, 1.5);
    let mut total = 0.0;
    for c in 0..3 {
        let mut sum = 0.0;
        for y0 in 0..=h - 11 {
            for x0 in 0..=w - 11 {
                let mut mu = 0.0;
                let mut mu_y = 0.0;
                for (i, ti) in taps.iter().enumerate() {
                    for (j, tj) in taps.iter().enumerate() {
                        let k = ((y0 + i) * w + x0 + j) * 3 + c;
                        mu += ti * tj * x[k] as f64;
                        mu_y += ti * tj * y[k] as f64;
                    }
                }
                sum += (2.0 * mu * mu_y + C1) / (mu * mu + mu_y * mu_y + C1);
            }
        }
        total += sum / ((w - 10) * (h - 10)) as f64;
    }
    let want = total / 3.0;
    let got = ssim(&y, &x, w as u32, h as u32);
    assert!((got - want).abs() < 1e-6, "{got} != {want}");
    assert!(got < 1.0);
}

#[test]
fn ssim_is_symmetric() {
    let mut rng = Rng::new(7);
    let a = random_image(&mut rng, 23, 17);
    let b: Vec<f32> = a.iter().map(|v| v * 0.8 + 0.1 * rng.f32()).collect();
    assert_eq!(ssim(&a, &b, 23, 17), ssim(&b, &a, 23, 17));
    let c = random_image(&mut rng, 23, 17);
    assert_eq!(ssim(&a, &c, 23, 17), ssim(&c, &a, 23, 17));
}

#[test]
fn ssim_and_psnr_fall_as_noise_grows() {
    let (w, h) = (48usize, 40usize);
    let clean = smooth_image(w, h);
    let mut rng = Rng::new(11);
    let noise: Vec<f32> = (0..clean.len()).map(|_| rng.normal()).collect();
    let mut last_ssim = f64::INFINITY;
    let mut last_psnr = f64::INFINITY;
    for (step, sigma) in [0.0f32, 0.01, 0.03, 0.1, 0.2, 0.4].into_iter().enumerate() {
        let noisy: Vec<f32> = clean
            .iter()
            .zip(&noise)
            .map(|(c, n)| c + sigma * n)
            .collect();
        let s = ssim(&noisy, &clean, w as u32, h as u32);
        let p = psnr(&noisy, &clean);
        if step == 0 {
            assert!((s - 1.0).abs() < 1e-12);
            assert_eq!(p, f64::INFINITY);
        } else {
            assert!(
                s < last_ssim,
                "sigma {sigma}: SSIM {s} not below {last_ssim}"
            );
            assert!(
                p < last_psnr,
                "sigma {sigma}: PSNR {p} not below {last_psnr}"
            );
        }
        assert!(s > -1.0 && s <= 1.0 + 1e-12);
        last_ssim = s;
        last_psnr = p;
    }
    assert!(
        last_ssim < 0.5,
        "heavy noise should wreck SSIM: {last_ssim}"
    );
}

#[test]
fn ssim_matches_a_naive_reference_implementation() {
    let mut rng = Rng::new(2024);
    let (w, h) = (21usize, 16usize);
    // Unrelated random images (SSIM near 0) and correlated ones (near 1).
    let a = random_image(&mut rng, w, h);
    let b = random_image(&mut rng, w, h);
    let c: Vec<f32> = a.iter().map(|v| 0.9 * v + 0.1 * rng.f32()).collect();
    for (x, y) in [(&a, &b), (&a, &c), (&b, &c)] {
        let got = ssim(x, y, w as u32, h as u32);
        let want = naive_ssim(x, y, w, h);
        assert!((got - want).abs() < 1e-10, "{got} != {want}");
    }
    let (x, y) = (smooth_image(w, h), &c);
    let got = ssim(&x, y, w as u32, h as u32);
    assert!((got - naive_ssim(&x, y, w, h)).abs() < 1e-10);
}

#[test]
fn ssim_of_images_smaller_than_the_window_does_not_fail() {
    let mut rng = Rng::new(5);
    for (w, h) in [(1, 1), (5, 8), (10, 30)] {
        let a = random_image(&mut rng, w, h);
        let b = random_image(&mut rng, w, h);
        assert!((ssim(&a, &a, w as u32, h as u32) - 1.0).abs() < 1e-12);
        let s = ssim(&a, &b, w as u32, h as u32);
        assert!(s.is_finite() && s > -1.0 && s < 1.0, "{w}x{h}: {s}");
    }
}

#[test]
#[should_panic(expected = "ssim")]
fn ssim_rejects_mismatched_shapes() {
    ssim(&[0.0; 12 * 12 * 3], &[0.0; 12 * 12 * 3], 12, 13);
}

// ---------------------------------------------------------------- summary

#[test]
fn summary_serialises_to_valid_json_with_infinities_as_strings() {
    let views = vec![
        PerView {
            index: 0,
            file: "test/r_0.png".into(),
            psnr: 30.0,
            ssim: 0.9,
            scale: 1,
        },
        PerView {
            index: 1,
            file: "test/r_1.png".into(),
            psnr: 20.0,
            ssim: 0.7,
            scale: 1,
        },
    ];
    let s = Summary::from_views(views.clone());
    assert_eq!(s.mean_psnr, 25.0);
    assert!((s.mean_ssim - 0.8).abs() < 1e-15);
    let v = s.to_json();
    assert_eq!(v["mean_psnr"], serde_json::json!(25.0));
    assert_eq!(v["views"][1]["file"], serde_json::json!("test/r_1.png"));
    assert_eq!(v["views"][1]["index"], serde_json::json!(1));

    let mut perfect = views;
    perfect[1].psnr = f64::INFINITY;
    let text = serde_json::to_string(&Summary::from_views(perfect)).unwrap();
    let back: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(back["mean_psnr"], serde_json::json!("inf"));
    assert_eq!(back["views"][1]["psnr"], serde_json::json!("inf"));
    assert_eq!(back["views"][0]["psnr"], serde_json::json!(30.0));
    let empty = Summary::from_views(vec![]).to_json();
    assert_eq!(empty["mean_ssim"], serde_json::json!("nan"));
}

// ---------------------------------------------------------------- writers

#[test]
fn png_rgb_round_trip_is_exact_for_8_bit_values() {
    let dir = TempDir::new("png-rgb");
    let (w, h) = (16u32, 16u32);
    // Every 8-bit value once per channel, in a different order per channel.
    let mut rgb = Vec::new();
    for i in 0..256u32 {
        rgb.push(i as f32 / 255.0);
        rgb.push((255 - i) as f32 / 255.0);
        rgb.push(((i * 7) % 256) as f32 / 255.0);
    }
    let path = dir.path().join("a.png");
    write_png_rgb(&path, w, h, &rgb).unwrap();
    let img = image::open(&path).unwrap();
    assert_eq!((img.width(), img.height()), (w, h));
    assert!(!img.color().has_alpha());
    let bytes = img.into_rgb8().into_raw();
    let want: Vec<u8> = rgb.iter().map(|v| (v * 255.0).round() as u8).collect();
    assert_eq!(bytes, want);
    assert_eq!(listing(dir.path()), vec!["a.png"]);

    // Clamping and rounding: out of range, NaN, halves.
    let odd = [-0.5f32, 1.7, f32::NAN, 0.5, 127.4 / 255.0, 127.6 / 255.0];
    write_png_rgb(&path, 2, 1, &odd).unwrap();
    let bytes = image::open(&path).unwrap().into_rgb8().into_raw();
    assert_eq!(bytes, vec![0, 255, 0, 128, 127, 128]);
    assert_eq!(listing(dir.path()), vec!["a.png"]);
}

#[test]
fn png_rgba_carries_opacity_as_alpha() {
    let dir = TempDir::new("png-rgba");
    let (w, h) = (5u32, 3u32);
    let n = (w * h) as usize;
    let rgb: Vec<f32> = (0..n * 3).map(|i| (i * 13 % 256) as f32 / 255.0).collect();
    let opacity: Vec<f32> = (0..n).map(|i| (i * 17 % 256) as f32 / 255.0).collect();
    let path = dir.path().join("rgba.png");
    write_png_rgba(&path, w, h, &rgb, &opacity).unwrap();
    let img = image::open(&path).unwrap();
    assert!(img.color().has_alpha());
    let px = img.into_rgba8().into_raw();
    for i in 0..n {
        assert_eq!(px[i * 4 + 3], (i * 17 % 256) as u8);
        for c in 0..3 {
            assert_eq!(px[i * 4 + c], ((i * 3 + c) * 13 % 256) as u8);
        }
    }
    assert_eq!(listing(dir.path()), vec!["rgba.png"]);
    // Wrong opacity length: an error naming the file.
    let err = write_png_rgba(&path, w, h, &rgb, &opacity[1..]).unwrap_err();
    assert!(err.to_string().contains("rgba.png"), "{err}");
}

#[test]
fn depth_exr_round_trip_is_bit_exact() {
    let dir = TempDir::new("exr");
    let (w, h) = (7u32, 5u32);
    let mut rng = Rng::new(9);
    let mut depth = rng.vec((w * h) as usize, 0.5, 6.0);
    depth[3] = f32::INFINITY;
    depth[10] = 0.0;
    depth[11] = 1e-30;
    let path = dir.path().join("d.exr");
    write_depth_exr(&path, w, h, &depth).unwrap();
    let (rw, rh, back) = read_depth_exr(&path).unwrap();
    assert_eq!((rw, rh), (w, h));
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&back), bits(&depth));
    assert_eq!(listing(dir.path()), vec!["d.exr"]);
}

#[test]
fn viridis_matches_matplotlib_table() {
    // matplotlib's _viridis_data entries 0, 127, 128 and 255.
    let table = [
        (0.0f32, [0.267004f32, 0.004874, 0.329415]),
        (127.0 / 255.0, [0.128729, 0.563265, 0.551229]),
        (128.0 / 255.0, [0.127568, 0.566949, 0.550556]),
        (1.0, [0.993248, 0.906157, 0.143936]),
    ];
    for (t, want) in table {
        let got = viridis(t);
        for c in 0..3 {
            assert!(
                (got[c] - want[c]).abs() < 0.015,
                "t {t}: {got:?} vs {want:?}"
            );
        }
    }
    assert_eq!(viridis(-1.0), viridis(0.0));
    assert_eq!(viridis(2.0), viridis(1.0));
    // Luminance rises monotonically (the point of a perceptual colormap).
    let lum = |c: [f32; 3]| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2];
    for i in 0..100 {
        assert!(lum(viridis((i + 1) as f32 / 100.0)) > lum(viridis(i as f32 / 100.0)));
    }
}

#[test]
fn depth_preview_colours_near_far_and_background() {
    let dir = TempDir::new("preview");
    let (w, h) = (4u32, 2u32);
    let depth = [2.0f32, 6.0, 4.0, f32::INFINITY, 1.0, 9.0, 3.0, 3.0];
    let opacity = [1.0f32, 1.0, 1.0, 1.0, 1.0, 1.0, 0.49, 0.5];
    let path = dir.path().join("sub").join("depth.png");
    write_depth_preview(&path, w, h, &depth, Some(&opacity), 2.0, 6.0).unwrap();
    let img = image::open(&path).unwrap();
    assert_eq!((img.width(), img.height()), (w, h));
    let px = img.into_rgb8().into_raw();
    let at = |i: usize| [px[i * 3], px[i * 3 + 1], px[i * 3 + 2]];
    let u8s = |c: [f32; 3]| c.map(|v| (v * 255.0).round() as u8);
    assert_eq!(at(0), u8s(viridis(1.0)), "near is the bright end");
    assert_eq!(at(1), u8s(viridis(0.0)), "far is the dark end");
    assert_eq!(at(2), u8s(viridis(0.5)));
    assert_eq!(at(3), DEPTH_BACKGROUND, "infinite depth is background");
    assert_eq!(at(4), at(0), "closer than near clamps");
    assert_eq!(at(5), at(1), "farther than far clamps");
    assert_eq!(at(6), DEPTH_BACKGROUND, "opacity below 0.5 is background");
    assert_eq!(at(7), u8s(viridis(0.75)));
    assert_eq!(listing(&dir.path().join("sub")), vec!["depth.png"]);

    // Without opacity only non-finite depth is background.
    write_depth_preview(&path, w, h, &depth, None, 2.0, 6.0).unwrap();
    let px = image::open(&path).unwrap().into_rgb8().into_raw();
    assert_eq!(&px[18..21], &u8s(viridis(0.75)));

    let err = write_depth_preview(&path, w, h, &depth, None, 6.0, 2.0).unwrap_err();
    assert!(err.to_string().contains("near < far"), "{err}");

    // The range a preview spans: over the pixels it draws (not the
    // infinite one; with opacity, not the one below 0.5).
    assert_eq!(
        depth_preview_range(&depth, Some(&opacity)),
        Some((1.0, 9.0))
    );
    assert_eq!(depth_preview_range(&depth, None), Some((1.0, 9.0)));
    let mut nearer = depth;
    nearer[6] = 0.5;
    assert_eq!(
        depth_preview_range(&nearer, Some(&opacity)),
        Some((1.0, 9.0))
    );
    assert_eq!(depth_preview_range(&nearer, None), Some((0.5, 9.0)));
    assert_eq!(depth_preview_range(&[3.0, 3.0, f32::INFINITY], None), None);
    assert_eq!(depth_preview_range(&[], None), None);
}

#[test]
fn gif_decodes_with_every_frame_looping_forever() {
    let dir = TempDir::new("gif");
    let (w, h) = (20u32, 10u32);
    let frames: Vec<(u32, u32, Vec<u8>)> = (0..3u32)
        .map(|f| {
            let mut px = Vec::new();
            for y in 0..h {
                for x in 0..w {
                    let on = (x + y + f) % 3 == 0;
                    px.extend_from_slice(if on {
                        &[250, 30, 10, 255]
                    } else {
                        &[10, 40, 200, 255]
                    });
                }
            }
            (w, h, px)
        })
        .collect();
    let path = dir.path().join("orbit.gif");
    write_gif(&path, &frames, 100).unwrap();
    assert_eq!(listing(dir.path()), vec!["orbit.gif"]);

    let bytes = std::fs::read(&path).unwrap();
    // The NETSCAPE2.0 application extension with loop count 0 (forever).
    let ext = b"NETSCAPE2.0\x03\x01\x00\x00";
    assert!(
        bytes.windows(ext.len()).any(|win| win == ext),
        "no infinite-loop extension"
    );

    let decoder = image::codecs::gif::GifDecoder::new(std::io::Cursor::new(bytes)).unwrap();
    let decoded = decoder.into_frames().collect_frames().unwrap();
    assert_eq!(decoded.len(), 3);
    for (got, want) in decoded.iter().zip(&frames) {
        assert_eq!(got.buffer().dimensions(), (w, h));
        assert_eq!(got.delay().numer_denom_ms(), (100, 1));
        // Two colours per frame: the palette is exact.
        assert_eq!(got.buffer().as_raw(), &want.2);
    }

    let err = write_gif(&path, &[], 100).unwrap_err();
    assert!(err.to_string().contains("orbit.gif"), "{err}");
    let mismatched = vec![
        frames[0].clone(),
        (w, h + 1, vec![0; (w * (h + 1) * 4) as usize]),
    ];
    assert!(write_gif(&path, &mismatched, 100).is_err());
}

/// Multiscale summaries: each scale's means, and the average over scales
/// (Mip-NeRF's "avg" column) as the split's mean, even when scales have
/// different view counts; single-scale summaries carry no `per_scale`.
#[test]
fn summary_reports_each_scale_and_their_average() {
    let view = |index, scale, psnr, ssim| PerView {
        index,
        file: format!("r_{index}.png"),
        psnr,
        ssim,
        scale,
    };
    let s = Summary::from_views(vec![
        view(0, 1, 30.0, 0.9),
        view(1, 1, 32.0, 0.95),
        view(2, 2, 26.0, 0.8),
        view(3, 4, 20.0, 0.6),
        view(4, 4, 22.0, 0.7),
        view(5, 4, 24.0, 0.8),
    ]);
    let scales: Vec<(u32, usize)> = s.per_scale.iter().map(|p| (p.scale, p.views)).collect();
    assert_eq!(scales, [(1, 2), (2, 1), (4, 3)]);
    assert_eq!(s.per_scale[0].mean_psnr, 31.0);
    assert_eq!(s.per_scale[2].mean_psnr, 22.0);
    assert!((s.per_scale[2].mean_ssim - 0.7).abs() < 1e-12);
    assert!((s.mean_psnr - (31.0 + 26.0 + 22.0) / 3.0).abs() < 1e-12);
    assert!((s.mean_ssim - (0.925 + 0.8 + 0.7) / 3.0).abs() < 1e-12);
    let v = s.to_json();
    assert_eq!(v["per_scale"][1]["scale"], serde_json::json!(2));
    assert_eq!(v["views"][3]["scale"], serde_json::json!(4));
    let single = Summary::from_views(vec![view(0, 1, 30.0, 0.9)]);
    assert!(single.per_scale.is_empty());
    assert!(single.to_json().get("per_scale").is_none());
}

#[test]
fn metrics_json_parses_back() {
    let dir = TempDir::new("json");
    let summary = Summary::from_views(vec![PerView {
        index: 0,
        file: "r_0.png".into(),
        psnr: f64::INFINITY,
        ssim: 1.0,
        scale: 1,
    }]);
    let value = serde_json::json!({
        "test": summary.to_json(),
        "steps": 1000,
        "psnr_val": json_f64(27.25),
    });
    let path = dir.path().join("metrics.json");
    write_metrics_json(&path, &value).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.ends_with('\n'));
    let back: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(back, value);
    assert_eq!(back["test"]["mean_psnr"], serde_json::json!("inf"));
    assert_eq!(listing(dir.path()), vec!["metrics.json"]);
}

#[test]
fn writers_create_missing_folders() {
    let dir = TempDir::new("mkdir");
    let path = dir.path().join("a").join("b").join("c.png");
    write_png_rgb(&path, 1, 1, &[0.2, 0.4, 0.6]).unwrap();
    assert_eq!(
        image::open(&path).unwrap().into_rgb8().into_raw(),
        vec![51, 102, 153]
    );
    assert_eq!(listing(&dir.path().join("a").join("b")), vec!["c.png"]);
    let json = dir.path().join("x").join("m.json");
    write_metrics_json(&json, &serde_json::json!({"a": 1})).unwrap();
    assert!(json.is_file());
}

#[test]
fn a_bad_path_gives_an_error_naming_it() {
    let dir = TempDir::new("badpath");
    // A regular file where a folder should be.
    let blocker = dir.path().join("not-a-folder");
    std::fs::write(&blocker, b"x").unwrap();
    let path = blocker.join("out.png");
    let err = write_png_rgb(&path, 1, 1, &[0.0; 3]).unwrap_err();
    assert!(err.to_string().contains("not-a-folder"), "{err}");
    let err = write_metrics_json(&blocker.join("m.json"), &serde_json::json!({})).unwrap_err();
    assert!(err.to_string().contains("not-a-folder"), "{err}");
    let err = write_depth_exr(&blocker.join("d.exr"), 1, 1, &[1.0]).unwrap_err();
    assert!(err.to_string().contains("not-a-folder"), "{err}");
    let frames = vec![(1u32, 1u32, vec![0u8, 0, 0, 255])];
    let err = write_gif(&blocker.join("a.gif"), &frames, 50).unwrap_err();
    assert!(err.to_string().contains("not-a-folder"), "{err}");
    // Wrong buffer length: an error naming the file, nothing written.
    let err = write_png_rgb(&dir.path().join("short.png"), 2, 2, &[0.0; 3]).unwrap_err();
    assert!(err.to_string().contains("short.png"), "{err}");
    assert_eq!(listing(dir.path()), vec!["not-a-folder"]);
}

/// `n` RGB8 frames of `w` x `h`: a smooth colour gradient with a soft
/// saturated disc (a Gaussian, sigma a sixth of the height) moving across
/// it three pixels a frame, for the inter-frame prediction.
fn moving_blob(w: u32, h: u32, n: u32) -> Vec<Vec<u8>> {
    let sigma = h as f32 / 6.0;
    (0..n)
        .map(|f| {
            let (cx, cy) = (
                (w as f32 * 0.25 + 3.0 * f as f32) % w as f32,
                h as f32 * 0.5,
            );
            let mut px = Vec::with_capacity((w * h * 3) as usize);
            for y in 0..h {
                for x in 0..w {
                    let (fx, fy) = (x as f32 / w as f32, y as f32 / h as f32);
                    let bg = [
                        40.0 + 170.0 * fx,
                        60.0 + 120.0 * fy,
                        200.0 - 100.0 * fx * fy,
                    ];
                    let r2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                    let t = (-r2 / (2.0 * sigma * sigma)).exp();
                    let disc = [235.0, 190.0, 30.0];
                    px.extend((0..3).map(|c| (bg[c] + t * (disc[c] - bg[c])).round() as u8));
                }
            }
            px
        })
        .collect()
}

/// Encodes `frames` (`w` x `h`) to `path` as `format` at 12 fps.
fn encode(path: &Path, format: VideoFormat, w: u32, h: u32, frames: &[Vec<u8>]) {
    let mut enc = VideoEncoder::create(&ffmpeg(), path, format, w, h, 12.0).unwrap();
    for f in frames {
        enc.push(f).unwrap();
    }
    assert_eq!(enc.finish().unwrap(), frames.len());
}

#[test]
fn mp4_decodes_back_to_the_frames_it_was_given() {
    let dir = TempDir::new("mp4");
    let (w, h) = (64u32, 48u32);
    let frames = moving_blob(w, h, 8);
    let path = dir.path().join("orbit.mp4");
    encode(&path, VideoFormat::Mp4, w, h, &frames);
    assert_eq!(listing(dir.path()), vec!["orbit.mp4"]);
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[4..8], b"ftyp", "not an MP4 (ISO BMFF) file");

    let video = decode(&ffmpeg(), &path);
    assert_eq!(
        (video.codec.as_str(), video.pix_fmt.as_str()),
        ("h264", "yuv420p")
    );
    assert_eq!((video.width, video.height), (w, h));
    assert_eq!(video.frames.len(), frames.len());
    for (i, (got, want)) in video.frames.iter().zip(&frames).enumerate() {
        let p = psnr_u8(got, want);
        eprintln!("mp4 frame {i}: {p:.2} dB");
        // The floor: x264 at CRF 18 on smooth frames such as these scored
        // 37.5-38.5 dB (yuv420p's half-resolution colour costs little where
        // colour changes slowly; a sharp saturated edge alone pulled a frame
        // this small down to 27 dB). 30 dB is what a
        // wrong colour matrix (BT.601 against BT.709: about 25 dB on a
        // colour gradient), a wrong range (full against limited: about 28
        // dB), a shifted frame or swapped channels cannot reach.
        assert!(p > 30.0, "frame {i}: {p:.2} dB");
    }
}

#[test]
fn odd_sized_frames_make_even_sized_mp4_and_webm() {
    let ffmpeg = ffmpeg();
    let (w, h) = (97u32, 61u32);
    let frames = moving_blob(w, h, 5);
    for (format, name) in [(VideoFormat::Mp4, "h264"), (VideoFormat::Webm, "vp9")] {
        let dir = TempDir::new(&format!("odd-{format}"));
        let path = dir.path().join(format!("orbit.{format}"));
        encode(&path, format, w, h, &frames);
        assert_eq!(listing(dir.path()), vec![format!("orbit.{format}")]);
        let video = decode(&ffmpeg, &path);
        assert_eq!(video.codec, name);
        // Sides rounded up to even by repeating the last column and row.
        assert_eq!((video.width, video.height), video_size(w, h));
        assert_eq!((video.width, video.height), (98, 62));
        assert_eq!(video.frames.len(), frames.len(), "{format}");
        for (i, (got, want)) in video.frames.iter().zip(&frames).enumerate() {
            // The picture itself, in the top-left corner; the floor as in
            // the test above (here 39-40 dB, VP9 at CRF 31 as well).
            let p = psnr_u8(&crop(got, video.width, w, h), want);
            eprintln!("{format} {w}x{h} frame {i}: {p:.2} dB");
            assert!(p > 30.0, "{format} frame {i}: {p:.2} dB");
            // The repeated last column is the picture's last column.
            let last: Vec<u8> = (0..h as usize)
                .flat_map(|y| &want[(y * w as usize + w as usize - 1) * 3..][..3])
                .copied()
                .collect();
            let pad: Vec<u8> = (0..h as usize)
                .flat_map(|y| &got[(y * video.width as usize + w as usize) * 3..][..3])
                .copied()
                .collect();
            let p = psnr_u8(&pad, &last);
            assert!(p > 25.0, "{format} frame {i}: padding column {p:.2} dB");
        }
    }
}

#[test]
fn a_missing_ffmpeg_means_gif_for_auto_and_an_error_for_mp4() {
    let missing = Ffmpeg::at(Path::new("/nonexistent/vknerf-test/ffmpeg"));
    assert!(matches!(missing, Ffmpeg::Missing(_)), "{missing:?}");
    let auto = VideoFormat::Auto.choose(&missing).unwrap();
    assert_eq!(auto.format, VideoFormat::Gif);
    assert_eq!(auto.ffmpeg, None);
    assert_eq!(auto.file_name("orbit"), "orbit.gif");
    let line = auto.to_string();
    assert_contains(
        &line,
        &[
            "video: gif",
            "--video auto",
            "/nonexistent/vknerf-test/ffmpeg",
            "tools/setup.sh",
        ],
    );
    for format in [VideoFormat::Mp4, VideoFormat::Webm] {
        let e = format.choose(&missing).unwrap_err().to_string();
        assert_contains(
            &e,
            &[
                &format!("--video {format} needs ffmpeg"),
                "/nonexistent/vknerf-test/ffmpeg",
                "tools/setup.sh",
                "--video gif",
            ],
        );
    }
    let gif = VideoFormat::Gif.choose(&missing).unwrap();
    assert_eq!(gif.format, VideoFormat::Gif);

    // With ffmpeg, auto is MP4 and says where ffmpeg is.
    let found = Ffmpeg::at(&ffmpeg());
    let auto = VideoFormat::Auto.choose(&found).unwrap();
    assert_eq!(auto.format, VideoFormat::Mp4);
    assert_eq!(auto.ffmpeg.as_deref(), Some(ffmpeg().as_path()));
    assert!(auto.to_string().contains("ffmpeg version"), "{auto}");
    assert_eq!(
        VideoFormat::Webm.choose(&found).unwrap().file_name("o"),
        "o.webm"
    );
}

#[test]
fn a_failing_ffmpeg_is_an_error_naming_the_file_with_what_it_printed() {
    use std::os::unix::fs::PermissionsExt;
    let dir = TempDir::new("ffmpeg-fails");
    // A stand-in that answers -version and fails to encode, as an ffmpeg
    // without libx264 would.
    let fake = dir.path().join("fake-ffmpeg");
    std::fs::write(
        &fake,
        "#!/bin/sh\nif [ \"$1\" = -version ]; then echo 'ffmpeg version fake'; exit 0; fi\n\
         echo 'Unknown encoder libx264 (from the fake)' >&2\nexit 1\n",
    )
    .unwrap();
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    assert!(matches!(Ffmpeg::at(&fake), Ffmpeg::Found { .. }));
    let out = dir.path().join("out");
    let path = out.join("orbit.mp4");
    let frames = moving_blob(64, 48, 40);
    let mut enc = VideoEncoder::create(&fake, &path, VideoFormat::Mp4, 64, 48, 12.0).unwrap();
    // The stand-in exits at once: a frame written after that fails (a
    // closed pipe), or else finish sees its exit status.
    let err = frames
        .iter()
        .find_map(|f| enc.push(f).err())
        .unwrap_or_else(|| enc.finish().unwrap_err());
    let text = err.to_string();
    assert_contains(
        &text,
        &[
            "orbit.mp4",
            "fake-ffmpeg",
            "Unknown encoder libx264 (from the fake)",
            "exit status: 1",
        ],
    );
    assert!(listing(&out).is_empty(), "left behind: {:?}", listing(&out));

    // A frame of the wrong size, and an encoder dropped unfinished: nothing
    // is left either.
    let mut enc = VideoEncoder::create(&ffmpeg(), &path, VideoFormat::Mp4, 8, 6, 12.0).unwrap();
    let e = enc.push(&[0u8; 10]).unwrap_err().to_string();
    assert!(e.contains("orbit.mp4") && e.contains("8x6"), "{e}");
    enc.push(&[128u8; 8 * 6 * 3]).unwrap();
    drop(enc);
    assert!(listing(&out).is_empty(), "left behind: {:?}", listing(&out));
    let e = VideoEncoder::create(&ffmpeg(), &path, VideoFormat::Gif, 8, 6, 12.0).unwrap_err();
    assert!(e.to_string().contains("mp4 or webm"), "{e}");
}
