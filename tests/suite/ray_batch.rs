//! Training and render rays (glsl/ray_batch*.comp) against their oracle
//! (src/oracle/ray_batch.rs), against `Camera::ray` (src/data/camera.rs) and
//! the 8-bit images, plus the statistics of the draw and image chunking.

use crate::common;

use glam::Vec3;
use vknerf::compare::assert_close;
use vknerf::data::{Camera, Distortion, Frame, Image, Intrinsics};
use vknerf::kernels::ray_batch::{
    Background, CameraTable, RayBatch, RayBatchOptions, RayGenerator, TrainImages, MAX_IMAGE_CHUNKS,
};
use vknerf::oracle::ray_batch::{
    choose_ray, pack_rgba8, ray_batch, render_rays, CameraParams, RayBatchOutput,
};
use vknerf::rng::Rng;
use vknerf::vk::Context;
use vknerf::Error;

/// A strong OpenCV distortion (fisheye-ish barrel), well inside the region
/// where Newton's method converges for these image sizes.
fn distortion(rng: &mut Rng) -> Distortion {
    Distortion {
        k1: rng.range(-0.25, -0.1),
        k2: rng.range(0.01, 0.06),
        p1: rng.range(-0.003, 0.003),
        p2: rng.range(-0.003, 0.003),
    }
}

/// `n` frames of `w x h` random images (RGBA with every alpha from 0 to 255
/// when `alpha`, else RGB), cameras on a sphere looking at the origin, with
/// an off-centre principal point and unequal focal lengths; every other
/// camera distorted when `distorted`.
fn frames(rng: &mut Rng, n: usize, w: u32, h: u32, alpha: bool, distorted: bool) -> Vec<Frame> {
    (0..n)
        .map(|i| {
            let channels = if alpha { 4 } else { 3 };
            let mut pixels: Vec<u8> = (0..w * h * channels)
                .map(|_| rng.below(256) as u8)
                .collect();
            if alpha {
                // Make fully transparent and fully opaque pixels common.
                for p in pixels.chunks_exact_mut(4) {
                    match rng.below(4) {
                        0 => p[3] = 0,
                        1 => p[3] = 255,
                        _ => {}
                    }
                }
            }
            let image = Image::new(w, h, channels as u8, pixels);
            let f = rng.range(0.8, 1.4) * w as f32;
            let intrinsics = Intrinsics {
                width: w,
                height: h,
                fx: f,
                fy: f * rng.range(0.9, 1.1),
                cx: 0.5 * w as f32 + rng.range(-1.0, 1.0),
                cy: 0.5 * h as f32 + rng.range(-1.0, 1.0),
                distortion: (distorted && i % 2 == 0).then(|| distortion(rng)),
            };
            let dir = Vec3::from_slice(&rng.unit_vectors(1));
            let eye = dir * rng.range(2.0, 4.0);
            let up = if dir.z.abs() > 0.9 { Vec3::X } else { Vec3::Z };
            Frame {
                camera: Camera::look_at(intrinsics, eye, Vec3::ZERO, up),
                image,
                file: format!("synthetic_{i}.png").into(),
                depth_file: None,
                bounds: None,
                scale: 1,
                time: None,
                warp_id: None,
                appearance_id: None,
            }
        })
        .collect()
}

fn oracle_batch(
    frames: &[Frame],
    seed: u32,
    step: u32,
    options: &RayBatchOptions,
    n: u32,
) -> RayBatchOutput {
    let images: Vec<Vec<u32>> = frames.iter().map(|f| pack_rgba8(&f.image)).collect();
    ray_batch(&params(frames), &images, seed, step, options, n)
}

fn params(frames: &[Frame]) -> Vec<CameraParams> {
    frames
        .iter()
        .map(|f| CameraParams::from_camera(&f.camera))
        .collect()
}

fn device_batch(
    ctx: &Context,
    gen: &RayGenerator,
    images: &TrainImages,
    seed: u32,
    step: u32,
    options: &RayBatchOptions,
    n: u32,
) -> RayBatchOutput {
    let batch = RayBatch::new(ctx, n).unwrap();
    let mut rec = ctx.recorder();
    gen.record_batch(&mut rec, images, seed, step, options, &batch.buffers(), n)
        .unwrap();
    ctx.submit(rec).unwrap();
    batch.download(ctx).unwrap()
}

/// Integer outputs (image, pixel) and the background (a copy of an exactly
/// computed `(r >> 8) / 2^24`, or of the fixed colour) must match exactly;
/// origins are copies of the c2w translation: exact. Directions: the same
/// f32 operations in the same order as the oracle, but llvmpipe's division
/// and square root need not round like Rust's, and the 100-step Newton
/// undistortion can take another path once an iterate differs by an ulp:
/// a few ulps of a unit vector, checked at 1e-5 (absolute = relative for
/// unit vectors). Targets: `rgb a + bg (1 - a)` from byte / 255, 1e-6.
/// Cones: the distance between two such unit vectors, times 0.577: 2e-5
/// absolute (each direction within 1e-5).
#[track_caller]
fn assert_batch_eq(what: &str, got: &RayBatchOutput, want: &RayBatchOutput) {
    assert_eq!(got.pixel, want.pixel, "{what}: pixel");
    assert_eq!(got.background, want.background, "{what}: background");
    assert_eq!(got.origin, want.origin, "{what}: origin");
    eprintln!(
        "{what}: direction {}",
        vknerf::compare::compare(&got.direction, &want.direction)
    );
    assert_close(
        &format!("{what}: direction"),
        &got.direction,
        &want.direction,
        1e-5,
        0.0,
    );
    assert_close(
        &format!("{what}: target"),
        &got.target,
        &want.target,
        1e-6,
        0.0,
    );
    assert_close(
        &format!("{what}: radius"),
        &got.radius,
        &want.radius,
        2e-5,
        0.0,
    );
}

/// Kernel against oracle at odd batch sizes, with and without jitter and
/// random background, on distorted and pinhole cameras, from one image
/// buffer and from images chunked into 3 buffers (a forced small limit):
/// both give the same batch.
#[test]
fn batch_matches_oracle() {
    let ctx = common::context();
    let gen = RayGenerator::new(&ctx).unwrap();
    let mut rng = Rng::new(201);
    let frames = frames(&mut rng, 5, 13, 7, true, true);
    let whole = TrainImages::new(&ctx, &frames).unwrap();
    assert_eq!(whole.chunks().len(), 1);
    let chunked = TrainImages::with_buffer_limit(&ctx, &frames, 2 * 13 * 7 * 4 + 5).unwrap();
    assert_eq!(chunked.chunks().len(), 3);
    let options = [
        RayBatchOptions::default(),
        RayBatchOptions {
            jitter: false,
            background: Background::Fixed([1.0, 0.5, 0.0]),
        },
    ];
    for opt in &options {
        for &n in &common::ODD_SIZES {
            let n = n as u32;
            let want = oracle_batch(&frames, 7, 3, opt, n);
            let got = device_batch(&ctx, &gen, &whole, 7, 3, opt, n);
            assert_batch_eq(&format!("{opt:?} n {n}"), &got, &want);
            if n == 1000 {
                let got = device_batch(&ctx, &gen, &chunked, 7, 3, opt, n);
                assert_batch_eq(&format!("chunked {opt:?} n {n}"), &got, &want);
            }
        }
    }
    drop((whole, chunked, gen));
    common::finish(ctx);
}

/// Seven images in four chunks (the most the kernel reads) still match the
/// oracle; needing five is an `Error::Limit` that names
/// maxStorageBufferRange, and so is an image larger than the limit.
#[test]
fn chunk_limits() {
    let ctx = common::context();
    let gen = RayGenerator::new(&ctx).unwrap();
    let mut rng = Rng::new(202);
    let frames = frames(&mut rng, 7, 9, 5, false, false);
    let image_bytes = 9 * 5 * 4;
    let four = TrainImages::with_buffer_limit(&ctx, &frames, 2 * image_bytes).unwrap();
    assert_eq!(four.chunks().len(), MAX_IMAGE_CHUNKS);
    let opt = RayBatchOptions::default();
    let got = device_batch(&ctx, &gen, &four, 1, 2, &opt, 5000);
    assert_batch_eq("4 chunks", &got, &oracle_batch(&frames, 1, 2, &opt, 5000));
    // Every image was drawn (each chunk is read).
    let mut seen = [false; 7];
    for p in got.pixel.chunks_exact(2) {
        seen[p[0] as usize] = true;
    }
    assert!(seen.iter().all(|&s| s), "{seen:?}");

    for limit in [image_bytes, image_bytes - 1] {
        match TrainImages::with_buffer_limit(&ctx, &frames, limit) {
            Err(Error::Limit(msg)) => {
                assert!(msg.contains("maxStorageBufferRange"), "{msg}")
            }
            Err(e) => panic!("limit {limit}: wrong error {e}"),
            Ok(_) => panic!("limit {limit}: 7 images fit"),
        }
    }
    // An image that contradicts its camera's size is refused.
    let mut bad = frames.clone();
    bad[3].image = Image::new(9, 4, 3, vec![0; 9 * 4 * 3]);
    assert!(matches!(
        TrainImages::new(&ctx, &bad),
        Err(Error::Invalid(_))
    ));
    drop((four, gen));
    common::finish(ctx);
}

/// Every ray is `Camera::ray` (f64 math, src/data/camera.rs) at the
/// position the hash chose, with and without distortion; the f32 kernel is
/// within 1e-5 of it per component (f32 rounding of u, v and of the
/// normalisation is about 1e-7; Newton in f32 converges to a few ulps of the
/// f64 root). The chosen pixel and target are the image's 8-bit values.
#[test]
fn rays_and_targets_match_camera_and_images() {
    let ctx = common::context();
    let gen = RayGenerator::new(&ctx).unwrap();
    let mut rng = Rng::new(203);
    for (alpha, distorted) in [(true, true), (false, false), (false, true)] {
        let frames = frames(&mut rng, 4, 31, 17, alpha, distorted);
        assert_eq!(
            frames
                .iter()
                .any(|f| f.camera.intrinsics.distortion.is_some()),
            distorted
        );
        let images = TrainImages::new(&ctx, &frames).unwrap();
        let bg = [0.25, 1.0, 0.75];
        for opt in [
            RayBatchOptions::default(),
            RayBatchOptions {
                jitter: true,
                background: Background::Fixed(bg),
            },
        ] {
            let n = 3001;
            let got = device_batch(&ctx, &gen, &images, 11, 5, &opt, n);
            let cams = params(&frames);
            let mut worst = 0f32;
            for r in 0..n as usize {
                let c = choose_ray(11, 5, r as u32, &cams, &opt);
                assert_eq!(got.pixel[2 * r], c.image);
                assert_eq!(got.pixel[2 * r + 1], c.y * 31 + c.x);
                let frame = &frames[c.image as usize];
                let (x, y) = c.position();
                assert!(x >= c.x as f32 && x <= c.x as f32 + 1.0);
                assert!(y >= c.y as f32 && y <= c.y as f32 + 1.0);
                let (o, d) = frame.camera.ray(x, y);
                for k in 0..3 {
                    worst = worst.max((got.direction[3 * r + k] - d[k]).abs());
                    assert!((got.origin[3 * r + k] - o[k]).abs() <= 1e-6);
                    assert!(
                        (got.direction[3 * r + k] - d[k]).abs() <= 1e-5,
                        "ray {r}: {:?} vs Camera::ray {d}",
                        &got.direction[3 * r..3 * r + 3]
                    );
                }
                let px = frame.image.rgba(c.x, c.y);
                let a = px[3] as f32 / 255.0;
                let b = &got.background[3 * r..3 * r + 3];
                if let Background::Fixed(f) = opt.background {
                    assert_eq!(b, f);
                }
                for k in 0..3 {
                    let want = px[k] as f32 / 255.0 * a + b[k] * (1.0 - a);
                    let t = got.target[3 * r + k];
                    assert!((t - want).abs() <= 1e-6, "ray {r}: target {t} vs {want}");
                    if px[3] == 255 {
                        // Opaque: the byte itself (llvmpipe's division by 255
                        // may differ from Rust's by an ulp, 6e-8 here).
                        assert!((t - px[k] as f32 / 255.0).abs() <= 1.2e-7, "{t}");
                        assert_eq!((t * 255.0).round() as u8, px[k]);
                    }
                }
            }
            eprintln!(
                "alpha {alpha} distorted {distorted}: |direction - Camera::ray| <= {worst:e}"
            );
            if let Background::Fixed(f) = opt.background {
                // Also agrees with the dataset's own compositing.
                for r in 0..n as usize {
                    let (i, p) = (got.pixel[2 * r] as usize, got.pixel[2 * r + 1] as usize);
                    let rgb = frames[i].image.rgb_f32(f);
                    assert_close(
                        "rgb_f32",
                        &got.target[3 * r..3 * r + 3],
                        &rgb[3 * p..3 * p + 3],
                        1e-6,
                        0.0,
                    );
                }
            }
        }
        drop(images);
    }
    drop(gen);
    common::finish(ctx);
}

/// `k (1 - 2/(9k) + z sqrt(2/(9k)))^3`: the Wilson-Hilferty approximation of
/// the chi-square quantile with `k` degrees of freedom at normal score `z`.
fn chi2_bound(k: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// Pearson's chi-square of the counts against the uniform expectation.
fn chi2(counts: &[u64], total: u64) -> f64 {
    let e = total as f64 / counts.len() as f64;
    counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum()
}

/// 200 001 rays over 7 images of 5 x 3: the (image, pixel) counts pass a
/// chi-square test with 104 degrees of freedom at z = 6 of the
/// Wilson-Hilferty approximation (about 216 against a mean of 104; a correct
/// sampler fails it with probability ~1e-9, and the draw is seeded, so the
/// test is deterministic). A sampler that never drew one of the 105 cells
/// would alone add 1905 to the statistic. Likewise the image marginal (6
/// degrees of freedom) and the jitter's mean (within 6 standard errors of
/// 0.5) and range ([0, 1)).
#[test]
fn draw_is_uniform() {
    let ctx = common::context();
    let gen = RayGenerator::new(&ctx).unwrap();
    let mut rng = Rng::new(204);
    let (n_images, w, h) = (7usize, 5u32, 3u32);
    let frames = frames(&mut rng, n_images, w, h, false, false);
    let images = TrainImages::new(&ctx, &frames).unwrap();
    let n = 200_001u32;
    let opt = RayBatchOptions::default();
    let got = device_batch(&ctx, &gen, &images, 99, 0, &opt, n);
    let cells = n_images * (w * h) as usize;
    let mut counts = vec![0u64; cells];
    let mut per_image = vec![0u64; n_images];
    for p in got.pixel.chunks_exact(2) {
        counts[p[0] as usize * (w * h) as usize + p[1] as usize] += 1;
        per_image[p[0] as usize] += 1;
    }
    let (stat, bound) = (chi2(&counts, n as u64), chi2_bound(cells as f64 - 1.0, 6.0));
    assert!(stat <= bound, "cells: chi2 {stat:.1} > {bound:.1}");
    let (stat, bound) = (
        chi2(&per_image, n as u64),
        chi2_bound(n_images as f64 - 1.0, 6.0),
    );
    assert!(stat <= bound, "images: chi2 {stat:.1} > {bound:.1}");
    let mut sum = [0f64; 2];
    let cams = params(&frames);
    for r in 0..n {
        let c = choose_ray(99, 0, r, &cams, &opt);
        for (acc, &j) in sum.iter_mut().zip(&c.jitter) {
            assert!((0.0..1.0).contains(&j));
            *acc += j as f64;
        }
    }
    let se = (1.0 / 12.0 / n as f64).sqrt();
    for s in sum {
        let mean = s / n as f64;
        assert!((mean - 0.5).abs() <= 6.0 * se, "jitter mean {mean}");
    }
    drop((images, gen));
    common::finish(ctx);
}

/// The same (seed, step) gives the same batch bit for bit; another step or
/// another seed gives another one (with jitter, two rays coincide only if
/// they pick the same pixel and the same 2^-24 jitter: at least 99% differ).
#[test]
fn batches_are_reproducible_and_vary_with_step() {
    let ctx = common::context();
    let gen = RayGenerator::new(&ctx).unwrap();
    let mut rng = Rng::new(205);
    let frames = frames(&mut rng, 3, 21, 11, true, false);
    let images = TrainImages::new(&ctx, &frames).unwrap();
    let opt = RayBatchOptions::default();
    let n = 4097;
    let a = device_batch(&ctx, &gen, &images, 5, 100, &opt, n);
    let b = device_batch(&ctx, &gen, &images, 5, 100, &opt, n);
    assert_eq!(a, b, "same seed and step");
    for (seed, step) in [(5, 101), (6, 100)] {
        let c = device_batch(&ctx, &gen, &images, seed, step, &opt, n);
        let differ = (0..n as usize)
            .filter(|&r| a.direction[3 * r..3 * r + 3] != c.direction[3 * r..3 * r + 3])
            .count();
        assert!(
            differ as f64 >= 0.99 * n as f64,
            "seed {seed} step {step}: only {differ} of {n} rays differ"
        );
    }
    drop((images, gen));
    common::finish(ctx);
}

/// Render rays: every pixel centre of one camera, row-major, against the
/// oracle (1e-5, as for training rays) and `Camera::ray` (1e-5), with and
/// without distortion, for a 301 x 233 image (70 133 rays, many workgroups);
/// rendering it in slices gives the same rays.
#[test]
fn render_rays_match_oracle_and_camera() {
    let ctx = common::context();
    let gen = RayGenerator::new(&ctx).unwrap();
    let mut rng = Rng::new(206);
    let (w, h) = (301u32, 233u32);
    let mut cams: Vec<Camera> = frames(&mut rng, 2, w, h, false, true)
        .into_iter()
        .map(|f| f.camera)
        .collect();
    cams.swap(0, 1); // camera 1 distorted, camera 0 pinhole
    assert!(cams[0].intrinsics.distortion.is_none() && cams[1].intrinsics.distortion.is_some());
    let table = CameraTable::new(&ctx, &cams).unwrap();
    let n = w * h;
    let origin = ctx.create_buffer("origin", 12 * n as u64).unwrap();
    let direction = ctx.create_buffer("direction", 12 * n as u64).unwrap();
    let radius = ctx.create_buffer("radius", 4 * n as u64).unwrap();
    let slice_o = ctx.create_buffer("slice origin", 12 * 1000).unwrap();
    let slice_d = ctx.create_buffer("slice direction", 12 * 1000).unwrap();
    let slice_r = ctx.create_buffer("slice radius", 4 * 1000).unwrap();
    for cam in 0..2u32 {
        let mut rec = ctx.recorder();
        gen.record_render(&mut rec, &table, cam, 0, n, &origin, &direction, &radius)
            .unwrap();
        gen.record_render(
            &mut rec, &table, cam, 12_345, 1000, &slice_o, &slice_d, &slice_r,
        )
        .unwrap();
        ctx.submit(rec).unwrap();
        let o = ctx.download::<f32>(&origin).unwrap();
        let d = ctx.download::<f32>(&direction).unwrap();
        let r = ctx.download::<f32>(&radius).unwrap();
        let params = &table.params()[cam as usize];
        let (want_o, want_d, want_r) = render_rays(params, w, 0, n);
        assert_eq!(o, want_o, "camera {cam}: origin");
        assert_close(&format!("camera {cam}: direction"), &d, &want_d, 1e-5, 0.0);
        assert_close(&format!("camera {cam}: radius"), &r, &want_r, 2e-5, 0.0);
        let sr = ctx.download::<f32>(&slice_r).unwrap();
        assert_eq!(sr[..], r[12_345..13_345]);
        let camera = &cams[cam as usize];
        for p in (0..n).step_by(7) {
            let (x, y) = (p % w, p / w);
            let (_, dir) = camera.ray(x as f32 + 0.5, y as f32 + 0.5);
            for k in 0..3 {
                assert!(
                    (d[3 * p as usize + k] - dir[k]).abs() <= 1e-5,
                    "camera {cam} pixel ({x}, {y})"
                );
            }
        }
        let so = ctx.download::<f32>(&slice_o).unwrap();
        let sd = ctx.download::<f32>(&slice_d).unwrap();
        assert_eq!(so[..], o[3 * 12_345..3 * 13_345]);
        assert_eq!(sd[..], d[3 * 12_345..3 * 13_345]);
    }
    // Pixels outside the image, or a camera not in the table, are refused.
    let mut rec = ctx.recorder();
    assert!(gen
        .record_render(
            &mut rec,
            &table,
            0,
            n - 10,
            11,
            &origin,
            &direction,
            &radius
        )
        .is_err());
    assert!(gen
        .record_render(&mut rec, &table, 2, 0, 1, &origin, &direction, &radius)
        .is_err());
    drop(rec);
    drop((
        origin, direction, radius, slice_o, slice_d, slice_r, table, gen,
    ));
    common::finish(ctx);
}

/// Images of different sizes (COLMAP's undistorted images differ by a few
/// rows), packed whole into chunks at their own offsets: the kernel draws
/// each image's own pixels, as the oracle does, from one buffer and from
/// several, and every pixel index stays inside its image.
#[test]
fn images_of_different_sizes_match_oracle() {
    let ctx = common::context();
    let gen = RayGenerator::new(&ctx).unwrap();
    let mut rng = Rng::new(207);
    let sizes = [(13, 7), (13, 8), (12, 7), (17, 5), (13, 9)];
    let frames: Vec<Frame> = sizes
        .iter()
        .map(|&(w, h)| frames(&mut rng, 1, w, h, true, true).remove(0))
        .collect();
    let whole = TrainImages::new(&ctx, &frames).unwrap();
    assert_eq!(whole.chunks().len(), 1);
    assert_eq!((whole.width(), whole.height()), (17, 9));
    // 2 of the largest images per buffer: the five need three.
    let chunked = TrainImages::with_buffer_limit(&ctx, &frames, 2 * 13 * 9 * 4).unwrap();
    assert_eq!(chunked.chunks().len(), 3);
    let placed: Vec<[u32; 4]> = chunked.cameras().params().iter().map(|p| p.image).collect();
    assert_eq!(placed[0], [13, 7, 0, 0]);
    assert_eq!(placed[1], [13, 8, 0, 13 * 7]);
    assert_eq!(placed[2][2], 1);
    for opt in [
        RayBatchOptions::default(),
        RayBatchOptions {
            jitter: false,
            background: Background::Fixed([0.0, 0.5, 1.0]),
        },
    ] {
        let n = 4001;
        let want = oracle_batch(&frames, 3, 9, &opt, n);
        for (what, images) in [("one buffer", &whole), ("three buffers", &chunked)] {
            let got = device_batch(&ctx, &gen, images, 3, 9, &opt, n);
            assert_batch_eq(&format!("{what} {opt:?}"), &got, &want);
        }
        let mut seen = [false; 5];
        for p in want.pixel.chunks_exact(2) {
            let (w, h) = sizes[p[0] as usize];
            assert!(p[1] < w * h, "pixel {} of a {w}x{h} image", p[1]);
            seen[p[0] as usize] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }
    drop((whole, chunked, gen));
    common::finish(ctx);
}

/// Rays in normalised device coordinates (forward-facing scenes): the kernel
/// against the oracle, and the oracle against the NDC map of points: every
/// world point `o + s d` (s > 0, in front of the near plane) maps to a point
/// on the NDC ray, `(-fx x / z, -fy y / z, 1 + 2 near / z)`, and the NDC
/// origin lies on the near plane (z' = -1).
#[test]
fn ndc_rays_match_oracle_and_the_ndc_map() {
    let ctx = common::context();
    let gen = RayGenerator::new(&ctx).unwrap();
    let (w, h) = (41u32, 29u32);
    let k = Intrinsics::from_fov_x(w, h, 1.1);
    let ndc = vknerf::data::Ndc {
        near: 1.0,
        fx_ndc: k.fx / (0.5 * w as f32),
        fy_ndc: k.fy / (0.5 * h as f32),
    };
    // Cameras near the origin looking roughly down -Z (a forward-facing rig).
    let cams: Vec<Camera> = (0..3)
        .map(|i| {
            let eye = Vec3::new(0.1 * i as f32 - 0.1, 0.05 * i as f32, 0.02 * i as f32);
            Camera::look_at(
                k,
                eye,
                eye + Vec3::new(0.1 - 0.1 * i as f32, 0.05, -1.0),
                Vec3::Y,
            )
        })
        .collect();
    let table = CameraTable::with_ndc(&ctx, &cams, Some(ndc)).unwrap();
    let n = w * h;
    let origin = ctx.create_buffer("origin", 12 * n as u64).unwrap();
    let direction = ctx.create_buffer("direction", 12 * n as u64).unwrap();
    let radius = ctx.create_buffer("radius", 4 * n as u64).unwrap();
    let map = |p: Vec3| {
        Vec3::new(
            -ndc.fx_ndc * p.x / p.z,
            -ndc.fy_ndc * p.y / p.z,
            1.0 + 2.0 * ndc.near / p.z,
        )
    };
    for cam in 0..3u32 {
        let mut rec = ctx.recorder();
        gen.record_render(&mut rec, &table, cam, 0, n, &origin, &direction, &radius)
            .unwrap();
        ctx.submit(rec).unwrap();
        let o = ctx.download::<f32>(&origin).unwrap();
        let d = ctx.download::<f32>(&direction).unwrap();
        let r = ctx.download::<f32>(&radius).unwrap();
        let (want_o, want_d, want_r) = render_rays(&table.params()[cam as usize], w, 0, n);
        assert_close(&format!("ndc camera {cam}: radius"), &r, &want_r, 2e-5, 0.0);
        assert_close(
            &format!("ndc camera {cam}: origin"),
            &o,
            &want_o,
            1e-5,
            1e-5,
        );
        assert_close(
            &format!("ndc camera {cam}: direction"),
            &d,
            &want_d,
            1e-5,
            0.0,
        );
        let camera = &cams[cam as usize];
        for p in (0..n).step_by(5) {
            let (x, y) = (p % w, p / w);
            let (wo, wd) = camera.ray(x as f32 + 0.5, y as f32 + 0.5);
            let no = Vec3::from_slice(&want_o[3 * p as usize..]);
            let nd = Vec3::from_slice(&want_d[3 * p as usize..]);
            assert!((no.z + 1.0).abs() < 1e-5, "origin on the near plane: {no}");
            assert!((nd.length() - 1.0).abs() < 1e-5);
            for s in [2.0f32, 5.0, 40.0] {
                let q = map(wo + s * wd);
                // q - no must be parallel to nd.
                let off = q - no;
                let perp = off - off.dot(nd) * nd;
                assert!(off.dot(nd) > 0.0 && perp.length() < 1e-4, "{q} {no} {nd}");
            }
        }
    }
    drop((origin, direction, radius, table, gen));
    common::finish(ctx);
}

/// Mip-NeRF's cones (`camera_radius`) against their definition computed
/// independently from `Camera::ray` in f64: `2 / sqrt(12)` times the
/// distance between the unit directions of neighbouring pixels (x, x + 1),
/// on pinhole and distorted cameras, within 1e-5 absolute (the directions'
/// f32 error); and against the pinhole closed form at the principal point,
/// `2 / sqrt(12) * 2 sin(atan(1 / (2 fx)))` for the pixel pair straddling
/// the axis. The training batch's cones are the same function at the
/// jittered position (the oracle comparison in `batch_matches_oracle`).
#[test]
fn cones_are_the_pixel_footprint() {
    let mut rng = Rng::new(207);
    for distorted in [false, true] {
        for f in frames(&mut rng, 3, 64, 48, false, distorted) {
            let c = CameraParams::from_camera(&f.camera);
            for _ in 0..200 {
                let (x, y) = (rng.range(0.0, 63.0), rng.range(0.0, 48.0));
                let (_, d) = vknerf::oracle::ray_batch::camera_ray(&c, x, y);
                let got = vknerf::oracle::ray_batch::camera_radius(&c, x, y, d);
                let (_, a) = f.camera.ray(x, y);
                let (_, b) = f.camera.ray(x + 1.0, y);
                let want = (b.as_dvec3() - a.as_dvec3()).length() * (2.0 / 12f64.sqrt());
                assert!(
                    (got as f64 - want).abs() <= 1e-5,
                    "distorted {distorted}: radius {got} vs {want} at ({x}, {y})"
                );
            }
        }
    }
    let k = Intrinsics {
        width: 200,
        height: 100,
        fx: 250.0,
        fy: 250.0,
        cx: 100.0,
        cy: 50.0,
        distortion: None,
    };
    let cam = Camera::look_at(k, Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, Vec3::Y);
    let c = CameraParams::from_camera(&cam);
    let (_, d) = vknerf::oracle::ray_batch::camera_ray(&c, 99.5, 50.0);
    let got = vknerf::oracle::ray_batch::camera_radius(&c, 99.5, 50.0, d) as f64;
    let want = 2.0 / 12f64.sqrt() * 2.0 * (1.0f64 / (2.0 * 250.0)).atan().sin();
    assert!(
        (got - want).abs() <= 1e-6 * want.max(1e-3) + 1e-7,
        "{got} vs {want}"
    );
}
