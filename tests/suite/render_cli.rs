//! The orbit render, end to end: `vknerf render --split orbit` of a small
//! checkpoint at another width and an odd size, as MP4 through ffmpeg
//! (decoded back and compared with the PNG frames); the GIF that `--video
//! auto` falls back to when ffmpeg cannot be run (in-process, through
//! `run::render_orbit`); the error of `--video mp4` then. Fails (never skips)
//! without ffmpeg: tools/setup.sh installs it.

use crate::common;

use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::assert_contains;
use common::video::{crop, decode, ffmpeg, psnr_u8};
use image::AnimationDecoder;
use vknerf::eval::video::{Ffmpeg, VideoFormat};
use vknerf::eval::FFMPEG_ENV;
use vknerf::nerf::run;
use vknerf::nerf::trainer::Trainer;

/// A small model trained a few steps on a small generated scene, saved as
/// `dir/checkpoint.safetensors`; and its orbit rendered in-process through
/// [`run::render_video`] as `--video auto` renders it when `VKNERF_FFMPEG`
/// names a program that cannot be run, into `dir/gif`.
fn checkpoint_and_gif_orbit(dir: &Path) -> PathBuf {
    let train = common::generated_train(&dir.join("scene"), 12, 16, 2);
    let cfg = common::tiny_config();
    let ctx = common::context();
    let path = dir.join("checkpoint.safetensors");
    {
        let mut trainer = Trainer::new(&ctx, &train, &cfg, 3).unwrap();
        for _ in 0..8 {
            trainer.step(false).unwrap();
        }
        trainer.checkpoint().unwrap().save(&path).unwrap();

        let missing = Ffmpeg::at(Path::new("/nonexistent/vknerf-test/ffmpeg"));
        let choice = VideoFormat::Auto.choose(&missing).unwrap();
        let out = dir.join("gif");
        let report = run::render_orbit(&trainer, &train, &out, 2, &choice, 12.0).unwrap();
        assert_eq!(report.path, out.join("orbit.gif"));
        assert_eq!((report.format, report.frames), (VideoFormat::Gif, 2));
        assert!(
            report.summary().contains("orbit.gif"),
            "{}",
            report.summary()
        );
    }
    common::finish(ctx);
    path
}

/// Runs `vknerf render --checkpoint CKPT --out OUT ARGS` with
/// `VKNERF_FFMPEG=ffmpeg`; returns its output and its stdout and stderr.
fn render(ckpt: &Path, out: &Path, ffmpeg: &OsStr, args: &[&str]) -> (Output, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_vknerf"))
        .args(["render", "--checkpoint"])
        .arg(ckpt)
        .arg("--out")
        .arg(out)
        .args(args)
        .env(FFMPEG_ENV, ffmpeg)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    (o, text)
}

/// The orbit's PNG frames `out/orbit_NNN.png`, as RGB8.
fn png_frames(out: &Path, n: usize) -> Vec<image::RgbImage> {
    (0..n)
        .map(|i| {
            image::open(out.join(format!("orbit_{i:03}.png")))
                .unwrap()
                .into_rgb8()
        })
        .collect()
}

#[test]
fn render_orbit_writes_mp4_at_the_asked_width_and_falls_back_to_gif() {
    let ffmpeg = ffmpeg();
    let dir = common::TempDir::new("orbit");
    let t = std::time::Instant::now();
    let ckpt = checkpoint_and_gif_orbit(dir.path());
    eprintln!(
        "checkpoint and GIF orbit in {:.1} s",
        t.elapsed().as_secs_f64()
    );

    // MP4 at an odd width (the scene's views are 16 px square): 21x21 PNG
    // frames, a 22x22 video.
    let out = dir.path().join("mp4");
    let args = [
        "--split", "orbit", "--width", "21", "--frames", "3", "--fps", "6", "--video", "mp4",
    ];
    let t = std::time::Instant::now();
    let (o, text) = render(&ckpt, &out, ffmpeg.as_os_str(), &args);
    eprintln!("vknerf render in {:.1} s", t.elapsed().as_secs_f64());
    assert!(o.status.success(), "{text}");
    assert_contains(
        &text,
        &["video: mp4", "rendered 3 frames at 21x21", "orbit.mp4"],
    );
    let pngs = png_frames(&out, 3);
    assert!(pngs.iter().all(|p| p.dimensions() == (21, 21)));
    assert!(!out.join("orbit.gif").exists());
    let video = decode(&ffmpeg, &out.join("orbit.mp4"));
    assert_eq!(
        (video.codec.as_str(), video.width, video.height),
        ("h264", 22, 22)
    );
    assert_eq!(video.frames.len(), 3);
    for (i, (got, png)) in video.frames.iter().zip(&pngs).enumerate() {
        let p = psnr_u8(&crop(got, 22, 21, 21), png.as_raw());
        eprintln!("mp4 frame {i} against its PNG: {p:.2} dB");
        // The floor of tests/suite/eval.rs (x264 at CRF 18; these frames scored
        // 36-40 dB).
        assert!(p > 30.0, "frame {i}: {p:.2} dB");
    }
    let path: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("camera_path.json")).unwrap())
            .unwrap();
    assert_eq!(path["render_width"], 21);
    assert_eq!(path["fps"], 6.0);
    assert_eq!(path["camera_path"].as_array().unwrap().len(), 3);

    // The GIF of --video auto without ffmpeg (rendered in-process above).
    let out = dir.path().join("gif");
    let gif = std::fs::File::open(out.join("orbit.gif")).unwrap();
    let frames = image::codecs::gif::GifDecoder::new(std::io::BufReader::new(gif))
        .unwrap()
        .into_frames()
        .collect_frames()
        .unwrap();
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[0].buffer().dimensions(), (16, 16));
    assert!(!out.join("orbit.mp4").exists());

    // --video mp4 when VKNERF_FFMPEG names a program that cannot be run: an
    // error naming the flag, the program and the set-up script, before
    // anything is rendered.
    let missing = OsStr::new("/nonexistent/vknerf-test/ffmpeg");
    let out = dir.path().join("none");
    let (o, text) = render(
        &ckpt,
        &out,
        missing,
        &["--split", "orbit", "--video", "mp4"],
    );
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert_contains(
        &text,
        &[
            "--video mp4 needs ffmpeg",
            "/nonexistent/vknerf-test/ffmpeg",
            "tools/setup.sh",
        ],
    );
    assert!(!out.exists(), "wrote {:?}", common::files_under(&out));

    // The orbit's flags on another split are an error.
    let (o, text) = render(&ckpt, &out, missing, &["--split", "train", "--frames", "3"]);
    assert_eq!(o.status.code(), Some(2), "{text}");
    assert!(text.contains("apply to --split orbit"), "{text}");
}
