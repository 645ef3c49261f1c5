//! 8-bit images as the trainer uploads them: decoding, area downscaling,
//! compositing on a background for evaluation, PNG encoding.

use std::path::Path;

use super::DatasetError;

/// The largest image side the loaders decode, in pixels: a header that
/// declares more is refused before anything is allocated for it.
pub const MAX_IMAGE_SIDE: u32 = 16384;

/// The most memory one image decode may allocate (the `image` crate's
/// `max_alloc`): 1 GiB, a 16384 x 16384 RGBA8 image.
pub const MAX_IMAGE_BYTES: u64 = 1 << 30;

/// An 8-bit image, RGB or RGBA (straight, not premultiplied, alpha), rows
/// top to bottom, channels interleaved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// 3 (RGB) or 4 (RGBA).
    pub channels: u8,
    /// `width * height * channels` bytes.
    pub pixels: Vec<u8>,
}

impl Image {
    /// An image from its parts; panics if the buffer has the wrong length or
    /// `channels` is not 3 or 4 (a programming error, not a data error).
    pub fn new(width: u32, height: u32, channels: u8, pixels: Vec<u8>) -> Self {
        assert!(channels == 3 || channels == 4, "channels must be 3 or 4");
        assert_eq!(
            pixels.len(),
            width as usize * height as usize * channels as usize,
            "pixel buffer length"
        );
        Image {
            width,
            height,
            channels,
            pixels,
        }
    }

    /// Decodes a PNG or JPEG file. Gray images become RGB, gray+alpha and
    /// 16-bit images become 8-bit RGB(A).
    pub fn decode(path: &Path) -> Result<Image, DatasetError> {
        let bytes = std::fs::read(path).map_err(|source| DatasetError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::decode_bytes(&bytes).map_err(|message| DatasetError::ImageDecode {
            path: path.to_path_buf(),
            message,
        })
    }

    /// Decodes an encoded PNG or JPEG held in memory, refusing one whose
    /// header declares a side over [`MAX_IMAGE_SIDE`] or that would need
    /// more than [`MAX_IMAGE_BYTES`] to decode, before allocating for it.
    pub fn decode_bytes(bytes: &[u8]) -> Result<Image, String> {
        Self::decode_bytes_within(bytes, MAX_IMAGE_SIDE, MAX_IMAGE_BYTES)
    }

    /// [`Image::decode_bytes`] with other limits: at most `max_side` pixels
    /// a side and `max_bytes` allocated by the decoder (the `image` crate's
    /// [`image::Limits`]).
    pub fn decode_bytes_within(
        bytes: &[u8],
        max_side: u32,
        max_bytes: u64,
    ) -> Result<Image, String> {
        let reader = || {
            image::ImageReader::new(std::io::Cursor::new(bytes))
                .with_guessed_format()
                .map_err(|e| e.to_string())
        };
        // The header alone first, so the error can say what size it declares.
        let (w, h) = reader()?.into_dimensions().map_err(|e| e.to_string())?;
        if w > max_side || h > max_side {
            return Err(format!(
                "the header declares {w} x {h} pixels; vknerf decodes images of at most \
                 {max_side} pixels a side (downscale it before loading)"
            ));
        }
        if w == 0 || h == 0 {
            return Err(format!(
                "the header declares {w} x {h} pixels: an empty image"
            ));
        }
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(max_side);
        limits.max_image_height = Some(max_side);
        limits.max_alloc = Some(max_bytes);
        let mut r = reader()?;
        r.limits(limits);
        let img = r.decode().map_err(|e| match e {
            image::ImageError::Limits(l) => {
                format!("{w} x {h} pixels would need more than {max_bytes} bytes to decode ({l})")
            }
            other => other.to_string(),
        })?;
        let (width, height) = (img.width(), img.height());
        if img.color().has_alpha() {
            Ok(Image::new(width, height, 4, img.into_rgba8().into_raw()))
        } else {
            Ok(Image::new(width, height, 3, img.into_rgb8().into_raw()))
        }
    }

    /// True for RGBA.
    pub fn has_alpha(&self) -> bool {
        self.channels == 4
    }

    /// The pixel at `(x, y)` as RGBA (alpha 255 for RGB images).
    pub fn rgba(&self, x: u32, y: u32) -> [u8; 4] {
        let c = self.channels as usize;
        let i = (y as usize * self.width as usize + x as usize) * c;
        let p = &self.pixels[i..i + c];
        [p[0], p[1], p[2], if c == 4 { p[3] } else { 255 }]
    }

    /// Alpha of `(x, y)` in [0, 1] (1 for RGB images).
    pub fn alpha(&self, x: u32, y: u32) -> f32 {
        self.rgba(x, y)[3] as f32 / 255.0
    }

    /// Float RGB in [0, 1], `width * height * 3` values, composited on
    /// `background` (`rgb * a + background * (1 - a)`; white, `[1, 1, 1]`, is
    /// the standard NeRF evaluation protocol). The values are the file's
    /// 8-bit values divided by 255, *not* converted from sRGB to linear light:
    /// NeRFs train on and are evaluated (PSNR) in that encoded space.
    pub fn rgb_f32(&self, background: [f32; 3]) -> Vec<f32> {
        let c = self.channels as usize;
        let mut out = Vec::with_capacity(self.width as usize * self.height as usize * 3);
        for p in self.pixels.chunks_exact(c) {
            let a = if c == 4 { p[3] as f32 / 255.0 } else { 1.0 };
            for k in 0..3 {
                out.push(p[k] as f32 / 255.0 * a + background[k] * (1.0 - a));
            }
        }
        out
    }

    /// The same image as RGBA (alpha 255 added to RGB images).
    pub fn to_rgba(&self) -> Image {
        if self.channels == 4 {
            return self.clone();
        }
        let mut px = Vec::with_capacity(self.pixels.len() / 3 * 4);
        for p in self.pixels.chunks_exact(3) {
            px.extend_from_slice(&[p[0], p[1], p[2], 255]);
        }
        Image::new(self.width, self.height, 4, px)
    }

    /// Area filter by an integer factor `n >= 1`: each output pixel is the
    /// average of an `n x n` block, computed in premultiplied alpha (colour
    /// weighted by alpha, then divided by the block's total alpha; a fully
    /// transparent block is black with alpha 0), rounded to nearest. A width
    /// or height not divisible by `n` is cropped first at the right / bottom
    /// (the loaders report it as a warning).
    pub fn downscale(&self, n: u32) -> Image {
        assert!(n >= 1, "downscale factor must be at least 1");
        if n == 1 {
            return self.clone();
        }
        let (w, h) = (self.width / n, self.height / n);
        let c = self.channels as usize;
        let sw = self.width as usize;
        let mut out = vec![0u8; w as usize * h as usize * c];
        let count = (n * n) as f64;
        for oy in 0..h as usize {
            for ox in 0..w as usize {
                let mut acc = [0f64; 4];
                for dy in 0..n as usize {
                    let row = (oy * n as usize + dy) * sw;
                    for dx in 0..n as usize {
                        let i = (row + ox * n as usize + dx) * c;
                        let p = &self.pixels[i..i + c];
                        if c == 4 {
                            let a = p[3] as f64;
                            acc[0] += p[0] as f64 * a;
                            acc[1] += p[1] as f64 * a;
                            acc[2] += p[2] as f64 * a;
                            acc[3] += a;
                        } else {
                            acc[0] += p[0] as f64;
                            acc[1] += p[1] as f64;
                            acc[2] += p[2] as f64;
                        }
                    }
                }
                let o = (oy * w as usize + ox) * c;
                if c == 4 {
                    let a = acc[3];
                    for k in 0..3 {
                        out[o + k] = if a > 0.0 {
                            (acc[k] / a).round().clamp(0.0, 255.0) as u8
                        } else {
                            0
                        };
                    }
                    out[o + 3] = (a / count).round().clamp(0.0, 255.0) as u8;
                } else {
                    for k in 0..3 {
                        out[o + k] = (acc[k] / count).round().clamp(0.0, 255.0) as u8;
                    }
                }
            }
        }
        Image::new(w, h, self.channels, out)
    }

    /// The image encoded as PNG (8-bit RGB or RGBA; deterministic).
    pub fn to_png(&self) -> Vec<u8> {
        use image::ImageEncoder;
        let mut buf = Vec::new();
        let color = if self.channels == 4 {
            image::ExtendedColorType::Rgba8
        } else {
            image::ExtendedColorType::Rgb8
        };
        image::codecs::png::PngEncoder::new(&mut buf)
            .write_image(&self.pixels, self.width, self.height, color)
            .expect("PNG encoding into memory cannot fail for a well-formed image");
        buf
    }

    /// The image encoded as JPEG (RGB; alpha is dropped) at `quality` 1..=100.
    pub fn to_jpeg(&self, quality: u8) -> Vec<u8> {
        let rgb = if self.channels == 3 {
            self.pixels.clone()
        } else {
            self.pixels
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect()
        };
        let mut buf = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality)
            .encode(
                &rgb,
                self.width,
                self.height,
                image::ExtendedColorType::Rgb8,
            )
            .expect("JPEG encoding into memory cannot fail for a well-formed image");
        buf
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downscale_averages_in_premultiplied_alpha() {
        // One opaque red pixel and three transparent (garbage-coloured) ones.
        let img = Image::new(
            2,
            2,
            4,
            vec![255, 0, 0, 255, 0, 255, 0, 0, 0, 255, 0, 0, 0, 0, 255, 0],
        );
        let d = img.downscale(2);
        assert_eq!(d.pixels, vec![255, 0, 0, 64]);
    }

    #[test]
    fn composite_on_white() {
        let img = Image::new(1, 1, 4, vec![0, 0, 0, 0]);
        assert_eq!(img.rgb_f32([1.0; 3]), vec![1.0, 1.0, 1.0]);
    }
}
