//! Orbit videos: H.264 MP4 or VP9 WebM through the system's `ffmpeg`, run as
//! a program (not linked), with raw RGB frames streamed to its standard input;
//! an animated GIF ([`super::output::write_gif`]) where there is no ffmpeg.
//!
//! [`VideoFormat::choose`] decides the format from what was asked (`--video
//! auto|mp4|webm|gif`) and what [`Ffmpeg::from_env`] found. [`VideoEncoder`]
//! writes as the other writers do: into a temporary file beside the target,
//! renamed when ffmpeg has finished, so a failure leaves nothing behind and
//! its error ([`Error::Ffmpeg`]) names the file and carries what ffmpeg
//! printed on its standard error.

use std::fmt;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::thread::JoinHandle;

use crate::error::{Error, Result};
use crate::eval::output::{check_len, check_size};
use crate::io::{rename_into_place, temp_beside};

/// The environment variable naming the ffmpeg program to run (a path, or a
/// name looked up on `PATH`) instead of `ffmpeg` on `PATH`.
pub const FFMPEG_ENV: &str = "VKNERF_FFMPEG";

/// The video an orbit render writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum VideoFormat {
    /// MP4 when ffmpeg is found, else GIF.
    #[default]
    Auto,
    /// H.264 (libx264, yuv420p, CRF [`MP4_CRF`]) in MP4, through ffmpeg.
    Mp4,
    /// VP9 (libvpx-vp9, yuv420p, CRF [`WEBM_CRF`]) in WebM, through ffmpeg.
    Webm,
    /// An animated GIF (a 256-colour palette per frame), without ffmpeg.
    Gif,
}

/// x264's constant rate factor for MP4 (0-51, its default 23; 18 is about
/// visually lossless).
pub const MP4_CRF: u32 = 18;

/// libvpx-vp9's constant quality for WebM (0-63; 31 is what its guides
/// suggest for 1080p, 32 for 720p).
pub const WEBM_CRF: u32 = 31;

impl VideoFormat {
    /// Every format, in the order `--help` lists them.
    pub const ALL: [VideoFormat; 4] = [
        VideoFormat::Auto,
        VideoFormat::Mp4,
        VideoFormat::Webm,
        VideoFormat::Gif,
    ];

    /// The flag's value: auto, mp4, webm or gif.
    pub fn name(self) -> &'static str {
        match self {
            VideoFormat::Auto => "auto",
            VideoFormat::Mp4 => "mp4",
            VideoFormat::Webm => "webm",
            VideoFormat::Gif => "gif",
        }
    }

    /// What the file holds, in a few words.
    pub fn describe(self) -> String {
        match self {
            VideoFormat::Auto => "MP4 if ffmpeg is found, else GIF".into(),
            VideoFormat::Mp4 => format!("H.264 in MP4, CRF {MP4_CRF}"),
            VideoFormat::Webm => format!("VP9 in WebM, CRF {WEBM_CRF}"),
            VideoFormat::Gif => "animated GIF, 256 colours a frame".into(),
        }
    }

    /// The format to write, from this request and `ffmpeg`: auto is MP4
    /// when ffmpeg was found, else GIF; MP4 and WebM without ffmpeg are an
    /// error saying how to get it.
    pub fn choose(self, ffmpeg: &Ffmpeg) -> Result<VideoChoice> {
        let asked = format!("--video {self}");
        Ok(match (self, ffmpeg) {
            (VideoFormat::Gif, _) => VideoChoice {
                format: self,
                ffmpeg: None,
                reason: format!("{asked} asked for it"),
            },
            (VideoFormat::Auto, Ffmpeg::Missing(why)) => VideoChoice {
                format: VideoFormat::Gif,
                ffmpeg: None,
                reason: format!(
                    "{asked}, and {why}: tools/setup.sh installs ffmpeg, for MP4 and WebM"
                ),
            },
            (_, Ffmpeg::Missing(why)) => {
                return Err(Error::Invalid(format!(
                    "{asked} needs ffmpeg, and {why}: install it with tools/setup.sh (Debian's \
                     ffmpeg package), set {FFMPEG_ENV} to the program, or pass --video gif \
                     (or auto, which falls back to GIF)"
                )))
            }
            (_, Ffmpeg::Found { program, version }) => VideoChoice {
                format: if self == VideoFormat::Auto {
                    VideoFormat::Mp4
                } else {
                    self
                },
                ffmpeg: Some(program.clone()),
                reason: format!("{asked}, and ffmpeg is {} ({version})", program.display()),
            },
        })
    }
}

impl fmt::Display for VideoFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for VideoFormat {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        VideoFormat::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| format!("unknown video format '{s}' (auto, mp4, webm or gif)"))
    }
}

/// The ffmpeg program, or why there is none.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ffmpeg {
    /// A program that ran `-version`: where, and the first line it printed.
    Found {
        /// The program (as found on `PATH`, or as [`FFMPEG_ENV`] named it).
        program: PathBuf,
        /// The first line of its `-version`.
        version: String,
    },
    /// None that runs: why, in words.
    Missing(String),
}

impl Ffmpeg {
    /// The program [`FFMPEG_ENV`] names, or else `ffmpeg` on `PATH`, if it
    /// runs (`ffmpeg -version` succeeds).
    pub fn from_env() -> Ffmpeg {
        match std::env::var_os(FFMPEG_ENV).filter(|v| !v.is_empty()) {
            Some(p) => Self::probe(
                Path::new(&p),
                &format!("{FFMPEG_ENV}={}", p.to_string_lossy()),
            ),
            None => match on_path("ffmpeg") {
                Some(p) => Self::probe(&p, &p.display().to_string()),
                None => Ffmpeg::Missing("there is no ffmpeg on PATH".into()),
            },
        }
    }

    /// The program `program` (a path, or a name looked up on `PATH`), if it
    /// runs.
    pub fn at(program: &Path) -> Ffmpeg {
        Self::probe(program, &program.display().to_string())
    }

    /// The program, if found.
    pub fn program(&self) -> Option<&Path> {
        match self {
            Ffmpeg::Found { program, .. } => Some(program),
            Ffmpeg::Missing(_) => None,
        }
    }

    fn probe(program: &Path, what: &str) -> Ffmpeg {
        let out = Command::new(program)
            .arg("-version")
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .output();
        match out {
            Err(e) => Ffmpeg::Missing(format!("{what} cannot be run ({e})")),
            Ok(o) if !o.status.success() => {
                Ffmpeg::Missing(format!("{what} -version failed ({})", o.status))
            }
            Ok(o) => Ffmpeg::Found {
                program: program.to_path_buf(),
                // "ffmpeg version 5.1.9-0+deb12u1 Copyright (c) ...": up
                // to the copyright.
                version: String::from_utf8_lossy(&o.stdout)
                    .lines()
                    .next()
                    .unwrap_or("")
                    .split(" Copyright")
                    .next()
                    .unwrap_or("")
                    .trim()
                    .to_string(),
            },
        }
    }
}

/// The first file called `name` in a folder of `PATH`.
fn on_path(name: &str) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join(name))
        .find(|p| p.is_file())
}

/// What [`VideoFormat::choose`] decided.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VideoChoice {
    /// Mp4, Webm or Gif (never Auto).
    pub format: VideoFormat,
    /// The ffmpeg program (for Mp4 and Webm).
    pub ffmpeg: Option<PathBuf>,
    /// Why: what was asked and what was found.
    pub reason: String,
}

impl VideoChoice {
    /// `stem` with the format's extension (`orbit` -> `orbit.mp4`).
    pub fn file_name(&self, stem: &str) -> String {
        format!("{stem}.{}", self.format.name())
    }
}

impl fmt::Display for VideoChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "video: {} ({}; {})",
            self.format,
            self.format.describe(),
            self.reason
        )
    }
}

/// The size of the video that frames of `width` x `height` make: each side
/// rounded up to even (yuv420p stores colour per 2x2 block, and libx264
/// takes even sides only).
pub fn video_size(width: u32, height: u32) -> (u32, u32) {
    (width + width % 2, height + height % 2)
}

/// An MP4 or WebM being written by ffmpeg, a frame at a time: raw RGB8
/// frames go to its standard input; [`VideoEncoder::finish`] waits for it and
/// renames the temporary file into place. Dropped unfinished, it stops
/// ffmpeg and removes the temporary file.
pub struct VideoEncoder {
    path: PathBuf,
    tmp: PathBuf,
    program: PathBuf,
    child: Child,
    stdin: Option<ChildStdin>,
    stderr: Option<JoinHandle<Vec<u8>>>,
    width: u32,
    height: u32,
    frames: usize,
    /// The last frame with its sides made even.
    padded: Vec<u8>,
    done: bool,
}

impl VideoEncoder {
    /// Starts `program` (ffmpeg) writing `path` as `format` (Mp4 or Webm)
    /// from frames of `width` x `height` at `fps` frames per second. Odd
    /// sides are padded to even by repeating the last column or row
    /// ([`video_size`]); colour is converted to BT.709 limited-range
    /// yuv420p and tagged so.
    pub fn create(
        program: &Path,
        path: &Path,
        format: VideoFormat,
        width: u32,
        height: u32,
        fps: f64,
    ) -> Result<Self> {
        let (mp4_crf, webm_crf) = (MP4_CRF.to_string(), WEBM_CRF.to_string());
        let codec: &[&str] = match format {
            VideoFormat::Mp4 => &[
                "-c:v",
                "libx264",
                "-preset",
                "medium",
                "-crf",
                &mp4_crf,
                "-movflags",
                "+faststart",
                "-f",
                "mp4",
            ],
            // -b:v 0: constant quality; -row-mt and -cpu-used 4: several
            // times faster than libvpx's defaults, for a little size.
            VideoFormat::Webm => &[
                "-c:v",
                "libvpx-vp9",
                "-crf",
                &webm_crf,
                "-b:v",
                "0",
                "-row-mt",
                "1",
                "-cpu-used",
                "4",
                "-f",
                "webm",
            ],
            other => {
                return Err(Error::Invalid(format!(
                    "{}: ffmpeg writes mp4 or webm here, not {other}",
                    path.display()
                )))
            }
        };
        check_size(path, width, height)?;
        if !(fps.is_finite() && fps > 0.0) {
            return Err(Error::Invalid(format!(
                "{}: frames per second must be positive, got {fps}",
                path.display()
            )));
        }
        let tmp = temp_beside(path)?;
        let (w, h) = video_size(width, height);
        let mut child = Command::new(program)
            .args(["-hide_banner", "-loglevel", "error", "-y"])
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24"])
            .args(["-video_size", &format!("{w}x{h}")])
            .args(["-framerate", &format!("{fps}"), "-i", "pipe:0", "-an"])
            .args([
                "-vf",
                "scale=out_color_matrix=bt709:out_range=tv,format=yuv420p",
                "-colorspace",
                "bt709",
                "-color_primaries",
                "bt709",
                "-color_trc",
                "bt709",
            ])
            .args(codec)
            .arg(&tmp)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| Error::Ffmpeg {
                path: path.to_path_buf(),
                program: program.to_path_buf(),
                detail: format!("it cannot be started ({e}); tools/setup.sh installs ffmpeg"),
            })?;
        let stdin = child.stdin.take();
        // Read its standard error as it comes, so that a chatty ffmpeg
        // never blocks on a full pipe while we block writing frames.
        let stderr = child.stderr.take().map(|mut pipe| {
            std::thread::spawn(move || {
                let mut text = Vec::new();
                let _ = pipe.read_to_end(&mut text);
                text
            })
        });
        Ok(VideoEncoder {
            path: path.to_path_buf(),
            tmp,
            program: program.to_path_buf(),
            child,
            stdin,
            stderr,
            width,
            height,
            frames: 0,
            padded: Vec::new(),
            done: false,
        })
    }

    /// Sends one frame: RGB8, `[height, width, 3]`, row-major.
    pub fn push(&mut self, rgb: &[u8]) -> Result<()> {
        let what = format!("frame {}", self.frames);
        check_len(&self.path, &what, rgb.len(), self.width, self.height, 3)?;
        let (w, h) = (self.width as usize, self.height as usize);
        let frame = if w % 2 == 0 && h % 2 == 0 {
            rgb
        } else {
            pad_to_even(rgb, w, h, &mut self.padded);
            &self.padded
        };
        let written = match self.stdin.as_mut() {
            Some(stdin) => stdin.write_all(frame),
            None => Ok(()),
        };
        if let Err(e) = written {
            // ffmpeg stopped reading: it failed, and says why on stderr.
            return Err(self.stop(&format!("it stopped taking frames ({e})")));
        }
        self.frames += 1;
        Ok(())
    }

    /// Frames sent so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Ends the input, waits for ffmpeg and renames the file into place;
    /// returns the frames written.
    pub fn finish(mut self) -> Result<usize> {
        if self.frames == 0 {
            return Err(Error::Invalid(format!(
                "{}: a video needs at least one frame",
                self.path.display()
            )));
        }
        drop(self.stdin.take());
        let status = self.child.wait();
        let stderr = self.stderr_text();
        self.done = true;
        match status {
            Ok(s) if s.success() => {
                rename_into_place(&self.tmp, &self.path)?;
                Ok(self.frames)
            }
            Ok(s) => {
                let _ = std::fs::remove_file(&self.tmp);
                Err(self.error(format!("{s}{stderr}")))
            }
            Err(e) => {
                let _ = std::fs::remove_file(&self.tmp);
                Err(self.error(format!("waiting for it: {e}{stderr}")))
            }
        }
    }

    /// Stops ffmpeg after a failure, removes the temporary file and returns
    /// the error, with what ffmpeg printed.
    fn stop(&mut self, what: &str) -> Error {
        drop(self.stdin.take());
        let status = self.child.wait();
        let stderr = self.stderr_text();
        self.done = true;
        let _ = std::fs::remove_file(&self.tmp);
        let status = match status {
            Ok(s) => s.to_string(),
            Err(e) => format!("waiting for it: {e}"),
        };
        self.error(format!("{what}, {status}{stderr}"))
    }

    fn error(&self, detail: String) -> Error {
        Error::Ffmpeg {
            path: self.path.clone(),
            program: self.program.clone(),
            detail,
        }
    }

    /// What ffmpeg printed on its standard error, as "; it printed: ..."
    /// (the last 4000 characters), once it has exited.
    fn stderr_text(&mut self) -> String {
        let text = self
            .stderr
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default();
        let text = String::from_utf8_lossy(&text);
        let text = text.trim();
        if text.is_empty() {
            "; it printed nothing on its standard error".into()
        } else {
            let start = text.char_indices().rev().nth(3999).map_or(0, |(i, _)| i);
            format!("; it printed:\n{}", &text[start..])
        }
    }
}

impl fmt::Debug for VideoEncoder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("VideoEncoder")
            .field("path", &self.path)
            .field("program", &self.program)
            .field("size", &(self.width, self.height))
            .field("frames", &self.frames)
            .finish()
    }
}

impl Drop for VideoEncoder {
    fn drop(&mut self) {
        if !self.done {
            drop(self.stdin.take());
            let _ = self.child.kill();
            let _ = self.child.wait();
            let _ = self.stderr.take().map(|t| t.join());
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// `rgb` (`[h, w, 3]`) with its sides rounded up to even ([`video_size`]) by
/// repeating the last column and the last row, into `out`.
fn pad_to_even(rgb: &[u8], w: usize, h: usize, out: &mut Vec<u8>) {
    let (w2, h2) = video_size(w as u32, h as u32);
    out.clear();
    for y in 0..h2 as usize {
        let row = &rgb[y.min(h - 1) * w * 3..][..w * 3];
        out.extend_from_slice(row);
        if w2 as usize > w {
            out.extend_from_slice(&row[(w - 1) * 3..]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn odd_sides_repeat_the_last_column_and_row() {
        // 3x1: one row of three pixels 1, 2, 3 (each R = G = B).
        let rgb: Vec<u8> = [1u8, 2, 3].iter().flat_map(|&v| [v; 3]).collect();
        let mut out = Vec::new();
        pad_to_even(&rgb, 3, 1, &mut out);
        let px: Vec<u8> = out.chunks(3).map(|c| c[0]).collect();
        assert_eq!(px, vec![1, 2, 3, 3, 1, 2, 3, 3]);
        assert_eq!(video_size(3, 1), (4, 2));
        assert_eq!(video_size(800, 800), (800, 800));
    }

    #[test]
    fn formats_parse_and_print_as_the_flag_writes_them() {
        for f in VideoFormat::ALL {
            assert_eq!(f.name().parse::<VideoFormat>(), Ok(f));
        }
        let e = "avi".parse::<VideoFormat>().unwrap_err();
        assert!(e.contains("auto, mp4, webm or gif"), "{e}");
    }
}
