//! ffmpeg for the video tests: the program, and a video decoded back to
//! RGB8 frames. Without ffmpeg these fail (never skip), saying how to get it.

use std::path::{Path, PathBuf};
use std::process::Command;

use vknerf::eval::video::Ffmpeg;

/// The ffmpeg the tests run ([`vknerf::eval::FFMPEG_ENV`], else `ffmpeg`
/// on `PATH`). Panics when there is none.
pub fn ffmpeg() -> PathBuf {
    match Ffmpeg::from_env() {
        Ffmpeg::Found { program, .. } => program,
        Ffmpeg::Missing(why) => panic!(
            "the video tests need ffmpeg, and {why}: run tools/setup.sh (it installs \
             Debian's ffmpeg package), or set VKNERF_FFMPEG to an ffmpeg program"
        ),
    }
}

/// A decoded video: its stream's codec and size, as ffprobe reads them, and
/// every frame as RGB8 (`[height, width, 3]`) as ffmpeg decodes it.
pub struct Decoded {
    pub codec: String,
    pub pix_fmt: String,
    pub width: u32,
    pub height: u32,
    pub frames: Vec<Vec<u8>>,
}

/// Decodes `path` with `ffmpeg` (and the ffprobe beside it).
pub fn decode(ffmpeg: &Path, path: &Path) -> Decoded {
    let ffprobe = ffmpeg.with_file_name("ffprobe");
    let out = Command::new(&ffprobe)
        .args(["-v", "error", "-select_streams", "v:0"])
        .args(["-show_entries", "stream=codec_name,pix_fmt,width,height"])
        .args(["-of", "default=noprint_wrappers=1"])
        .arg(path)
        .output()
        .unwrap_or_else(|e| panic!("running {}: {e}", ffprobe.display()));
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "ffprobe {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let field = |key: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{key}=")))
            .unwrap_or_else(|| panic!("ffprobe printed no {key}:\n{text}"))
            .to_string()
    };
    let (width, height): (u32, u32) = (
        field("width").parse().unwrap(),
        field("height").parse().unwrap(),
    );
    let out = Command::new(ffmpeg)
        .args(["-v", "error", "-i"])
        .arg(path)
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "decoding {}: {}",
        path.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let n = (width * height * 3) as usize;
    assert_eq!(
        out.stdout.len() % n,
        0,
        "{} bytes of {width}x{height} frames",
        out.stdout.len()
    );
    Decoded {
        codec: field("codec_name"),
        pix_fmt: field("pix_fmt"),
        width,
        height,
        frames: out.stdout.chunks(n).map(<[u8]>::to_vec).collect(),
    }
}

/// The top-left `w` x `h` pixels of an RGB8 frame `stride` pixels wide.
pub fn crop(frame: &[u8], stride: u32, w: u32, h: u32) -> Vec<u8> {
    (0..h as usize)
        .flat_map(|y| &frame[y * stride as usize * 3..][..w as usize * 3])
        .copied()
        .collect()
}

/// PSNR in dB of two RGB8 images.
pub fn psnr_u8(a: &[u8], b: &[u8]) -> f64 {
    let f = |v: &[u8]| v.iter().map(|&x| x as f32 / 255.0).collect::<Vec<f32>>();
    vknerf::eval::psnr(&f(a), &f(b))
}
