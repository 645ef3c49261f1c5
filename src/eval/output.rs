//! The files an evaluation writes. Each writer encodes into memory, then
//! writes through [`write_atomic`] (temporary file beside the target +
//! rename, missing parent folders created), so there is never a partial
//! file and nothing is left behind but the file itself. Errors are
//! [`Error::Io`] naming the path, or [`Error::Invalid`] naming the path and
//! what is wrong with the arguments.
//!
//! Float colour is written as it is (no sRGB transfer: NeRF models the
//! image's encoded values directly): clamped to `[0, 1]`, scaled by 255 and
//! rounded to nearest; NaN becomes 0.

use std::path::Path;

use image::codecs::gif::{GifEncoder, Repeat};
use image::codecs::png::PngEncoder;
use image::{Delay, ExtendedColorType, Frame, ImageEncoder, RgbaImage};
use serde_json::Value;

use crate::error::{Error, Result};
use crate::io::write_atomic;

/// Background colour of [`write_depth_preview`] (white, which the viridis
/// colormap never reaches).
pub const DEPTH_BACKGROUND: [u8; 3] = [255, 255, 255];

/// `v` in `[0, 1]` as an 8-bit value: clamped, scaled, rounded; NaN is 0.
fn to_u8(v: f32) -> u8 {
    if v.is_nan() {
        0
    } else {
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    }
}

/// Float RGB (any layout) as 8-bit values, as every writer here quantises:
/// clamped to `[0, 1]`, scaled by 255, rounded; NaN is 0.
pub fn to_rgb8(rgb: &[f32]) -> Vec<u8> {
    rgb.iter().map(|&v| to_u8(v)).collect()
}

pub(crate) fn check_len(
    path: &Path,
    what: &str,
    got: usize,
    w: u32,
    h: u32,
    per_pixel: usize,
) -> Result<()> {
    let want = w as usize * h as usize * per_pixel;
    if got != want {
        return Err(Error::Invalid(format!(
            "{}: {what} has {got} values, a {w}x{h} image needs {want}",
            path.display()
        )));
    }
    check_size(path, w, h)
}

/// An error naming `path` if a `w` x `h` image is empty.
pub(crate) fn check_size(path: &Path, w: u32, h: u32) -> Result<()> {
    if w == 0 || h == 0 {
        return Err(Error::Invalid(format!(
            "{}: empty image ({w}x{h})",
            path.display()
        )));
    }
    Ok(())
}

fn encode_png(path: &Path, w: u32, h: u32, bytes: &[u8], color: ExtendedColorType) -> Result<()> {
    let mut buf = Vec::new();
    PngEncoder::new(&mut buf)
        .write_image(bytes, w, h, color)
        .map_err(|e| Error::Invalid(format!("{}: encoding PNG: {e}", path.display())))?;
    write_atomic(path, &buf)
}

/// Writes float RGB (`[h, w, 3]`, row-major) as an 8-bit RGB PNG.
pub fn write_png_rgb(path: &Path, width: u32, height: u32, rgb: &[f32]) -> Result<()> {
    check_len(path, "RGB buffer", rgb.len(), width, height, 3)?;
    encode_png(path, width, height, &to_rgb8(rgb), ExtendedColorType::Rgb8)
}

/// Writes float RGB (`[h, w, 3]`) with `opacity` (`[h, w]`) as alpha, an
/// 8-bit RGBA PNG. PNG alpha is straight: `rgb` should be un-premultiplied
/// colour (a renderer's accumulated colour is premultiplied; see
/// [`unpremultiply`]).
pub fn write_png_rgba(
    path: &Path,
    width: u32,
    height: u32,
    rgb: &[f32],
    opacity: &[f32],
) -> Result<()> {
    check_len(path, "RGB buffer", rgb.len(), width, height, 3)?;
    check_len(path, "opacity buffer", opacity.len(), width, height, 1)?;
    let bytes: Vec<u8> = rgb
        .chunks_exact(3)
        .zip(opacity)
        .flat_map(|(c, &a)| [to_u8(c[0]), to_u8(c[1]), to_u8(c[2]), to_u8(a)])
        .collect();
    encode_png(path, width, height, &bytes, ExtendedColorType::Rgba8)
}

/// Divides premultiplied colour (`[n, 3]`) by its opacity (`[n]`) in place;
/// pixels with opacity at or below `1e-6` become 0.
pub fn unpremultiply(rgb: &mut [f32], opacity: &[f32]) {
    assert_eq!(rgb.len(), opacity.len() * 3, "unpremultiply: buffer sizes");
    for (c, &a) in rgb.chunks_exact_mut(3).zip(opacity) {
        for v in c {
            *v = if a > 1e-6 { *v / a } else { 0.0 };
        }
    }
}

/// Writes a one-channel (`Z`, f32) depth EXR, atomically: the scene
/// generator's format ([`crate::scene::generator::write_depth_exr`]),
/// readable with [`crate::scene::read_depth_exr`]. Values are stored
/// bit-exactly (infinity included).
pub fn write_depth_exr(path: &Path, width: u32, height: u32, depth: &[f32]) -> Result<()> {
    crate::scene::generator::write_depth_exr(path, width, height, depth)
}

/// The viridis colormap (matplotlib's default), from Matt Zucker's
/// published degree-6 polynomial fit (shadertoy `WlfXRN`); `t` is clamped to
/// `[0, 1]`, 0 dark purple, 1 yellow. Within about 0.01 of matplotlib's
/// table.
pub fn viridis(t: f32) -> [f32; 3] {
    const C: [[f64; 3]; 7] = [
        [0.2777273272234177, 0.005407344544966578, 0.3340998053353061],
        [0.1050930431085774, 1.404613529898575, 1.384590162594685],
        [-0.3308618287255563, 0.214847559468213, 0.09509516302823659],
        [-4.634230498983486, -5.799100973351585, -19.33244095627987],
        [6.228269936347081, 14.17993336680509, 56.69055260068105],
        [4.776384997670288, -13.74514537774601, -65.35303263337234],
        [-5.435455855934631, 4.645852612178535, 26.3124352495832],
    ];
    let t = if t.is_nan() {
        0.0
    } else {
        t.clamp(0.0, 1.0) as f64
    };
    let mut out = [0f32; 3];
    for (k, o) in out.iter_mut().enumerate() {
        // Horner: c0 + t (c1 + t (c2 + ...)).
        let v = C.iter().rev().fold(0.0, |acc, c| acc * t + c[k]);
        *o = v.clamp(0.0, 1.0) as f32;
    }
    out
}

/// Writes a colourised depth preview PNG (8-bit RGB): depth mapped
/// linearly from `near` (yellow, the bright end of [`viridis`]) to `far`
/// (dark purple), clamped outside. Background pixels — opacity below 0.5
/// when `opacity` is given, and any non-finite depth — are drawn in
/// [`DEPTH_BACKGROUND`] (white). `near` and `far` must be finite with
/// `near < far`.
pub fn write_depth_preview(
    path: &Path,
    width: u32,
    height: u32,
    depth: &[f32],
    opacity: Option<&[f32]>,
    near: f32,
    far: f32,
) -> Result<()> {
    check_len(path, "depth buffer", depth.len(), width, height, 1)?;
    if let Some(a) = opacity {
        check_len(path, "opacity buffer", a.len(), width, height, 1)?;
    }
    if !(near.is_finite() && far.is_finite() && near < far) {
        return Err(Error::Invalid(format!(
            "{}: depth preview range must be finite with near < far, got near {near}, far {far}",
            path.display()
        )));
    }
    let bytes = depth_preview_rgb8(depth, opacity, near, far);
    encode_png(path, width, height, &bytes, ExtendedColorType::Rgb8)
}

/// The 8-bit RGB pixels of [`write_depth_preview`]: `depth` mapped from
/// `near` (yellow) to `far` (dark purple) through [`viridis`], clamped;
/// background pixels (opacity below 0.5 where `opacity` is given, any
/// non-finite depth) [`DEPTH_BACKGROUND`]. `opacity`, when given, is as long
/// as `depth`.
pub fn depth_preview_rgb8(depth: &[f32], opacity: Option<&[f32]>, near: f32, far: f32) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(depth.len() * 3);
    for (i, &d) in depth.iter().enumerate() {
        let background = !d.is_finite() || opacity.is_some_and(|a| a[i] < 0.5);
        if background {
            bytes.extend_from_slice(&DEPTH_BACKGROUND);
        } else {
            let t = 1.0 - (d - near) / (far - near);
            bytes.extend(viridis(t).map(to_u8));
        }
    }
    bytes
}

/// The range a depth preview of `depth` spans: the nearest and the
/// farthest of the depths [`depth_preview_rgb8`] draws (finite, and where
/// `opacity` is given at least 0.5 opaque), or `None` when it draws none or
/// all at one depth (no range to map).
pub fn depth_preview_range(depth: &[f32], opacity: Option<&[f32]>) -> Option<(f32, f32)> {
    let (mut near, mut far) = (f32::INFINITY, f32::NEG_INFINITY);
    for (i, &d) in depth.iter().enumerate() {
        if d.is_finite() && opacity.is_none_or(|a| a[i] >= 0.5) {
            near = near.min(d);
            far = far.max(d);
        }
    }
    (far > near).then_some((near, far))
}

/// Writes an animated GIF that loops forever: `frames` are
/// `(width, height, rgba bytes)`, all of one size (at most 65535 a side),
/// each shown `delay_ms` milliseconds (GIF stores centiseconds: rounded
/// down to a multiple of 10 ms). Colours are quantised to a 256-colour
/// palette per frame (exact when a frame has at most 256 colours, else
/// NeuQuant); alpha 0 is transparent, any other alpha opaque.
pub fn write_gif(path: &Path, frames: &[(u32, u32, Vec<u8>)], delay_ms: u32) -> Result<()> {
    let Some(&(w, h, _)) = frames.first() else {
        return Err(Error::Invalid(format!(
            "{}: a GIF needs at least one frame",
            path.display()
        )));
    };
    if w > u16::MAX as u32 || h > u16::MAX as u32 {
        return Err(Error::Invalid(format!(
            "{}: GIF frames are at most 65535 pixels a side, got {w}x{h}",
            path.display()
        )));
    }
    for (i, (fw, fh, px)) in frames.iter().enumerate() {
        if (*fw, *fh) != (w, h) {
            return Err(Error::Invalid(format!(
                "{}: GIF frame {i} is {fw}x{fh}, frame 0 is {w}x{h}",
                path.display()
            )));
        }
        check_len(path, &format!("GIF frame {i}"), px.len(), w, h, 4)?;
    }
    let fail =
        |e: image::ImageError| Error::Invalid(format!("{}: encoding GIF: {e}", path.display()));
    let mut buf = Vec::new();
    {
        // Speed 10 (the gif crate's default) rather than image's 1: same
        // palette quality for renders, an order of magnitude faster.
        let mut enc = GifEncoder::new_with_speed(&mut buf, 10);
        enc.set_repeat(Repeat::Infinite).map_err(fail)?;
        for (fw, fh, px) in frames {
            let img =
                RgbaImage::from_raw(*fw, *fh, px.clone()).expect("frame length checked above");
            let delay = Delay::from_numer_denom_ms(delay_ms, 1);
            enc.encode_frame(Frame::from_parts(img, 0, 0, delay))
                .map_err(fail)?;
        }
        // Dropping the encoder writes the GIF trailer.
    }
    write_atomic(path, &buf)
}

/// Writes `value` as pretty-printed JSON (with a final newline),
/// atomically. A `serde_json::Value` cannot hold a non-finite number, so the
/// file is always valid JSON; build values with
/// [`super::metrics::json_f64`] or serialise a
/// [`super::metrics::Summary`] to keep infinities as `"inf"`.
pub fn write_metrics_json(path: &Path, value: &Value) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| Error::Invalid(format!("{}: encoding JSON: {e}", path.display())))?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}
