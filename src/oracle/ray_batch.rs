//! Oracle of `glsl/ray_batch.comp` (training rays) and
//! `glsl/ray_batch_render.comp` (the rays of every pixel of one camera), and
//! the shared pieces: the per-image camera struct, the counter-based hash,
//! and the 8-bit RGBA packing.
//!
//! Random numbers (the same in GLSL): with `H` the PCG hash ([`pcg_hash`]),
//! ray `r` of the batch `(seed, step)` has the key
//! `H(H(H(seed) ^ step) ^ r)` and its `k`-th draw is `H(key + k 0x9E3779B9)`.
//! Draw 0 picks the image, `floor(draw n_images / 2^32)`; draw 1 the pixel
//! `p = floor(draw w h / 2^32)` with that image's `w` and `h`, `x = p % w`,
//! `y = p / w` (every image equally likely, then every pixel of it: where
//! images differ in size by a few rows, as COLMAP's undistorted ones do,
//! pixels of the smaller ones are a little more likely); draws 2 and 3 the
//! sub-pixel jitter, `(draw >> 8) / 2^24` in `[0, 1)` (0.5, the pixel centre,
//! without jitter); draws 4, 5, 6 the random background colour likewise.
//! The ray goes through the continuous pixel position `(x + jx, y + jy)`,
//! computed as [`crate::data::Camera::ray`] does, in f32, and for
//! forward-facing scenes turned into normalised device coordinates
//! ([`ndc_ray`]). Each ray also carries its pixel's cone ([`camera_radius`],
//! Mip-NeRF's footprint).

use crate::data::{Camera, Image};

/// PCG-RXS-M-XS 32-bit hash (Jarzynski and Olano, "Hash Functions for GPU
/// Rendering", 2020): one LCG step, then the PCG output permutation. A
/// bijection of `u32`.
pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// The key of ray `ray` in batch `(seed, step)`.
pub fn ray_key(seed: u32, step: u32, ray: u32) -> u32 {
    pcg_hash(pcg_hash(pcg_hash(seed) ^ step) ^ ray)
}

/// The `k`-th random word of a ray.
pub fn draw(key: u32, k: u32) -> u32 {
    pcg_hash(key.wrapping_add(k.wrapping_mul(0x9E37_79B9)))
}

/// `floor(r n / 2^32)`: uniform in `0..n` up to a bias below `n / 2^32`.
pub fn below(r: u32, n: u32) -> u32 {
    ((r as u64 * n as u64) >> 32) as u32
}

/// `(r >> 8) / 2^24`, uniform in `[0, 1)` on a 2^-24 grid (exact in f32).
pub fn unit_float(r: u32) -> f32 {
    (r >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Which draw of a ray serves which purpose.
pub mod draws {
    /// The image index.
    pub const IMAGE: u32 = 0;
    /// The pixel within the image.
    pub const PIXEL: u32 = 1;
    /// Jitter along x.
    pub const JITTER_X: u32 = 2;
    /// Jitter along y.
    pub const JITTER_Y: u32 = 3;
    /// Background red; green and blue are the next two.
    pub const BACKGROUND: u32 = 4;
}

/// The background a training ray's target is composited on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Background {
    /// A colour per ray, uniform in `[0, 1)^3`, from the ray's hash (as
    /// instant-ngp trains on transparent images).
    Random,
    /// One colour for every ray.
    Fixed([f32; 3]),
}

/// How a training batch is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayBatchOptions {
    /// Jitter the position inside the pixel (else the pixel centre).
    pub jitter: bool,
    /// The background of the targets.
    pub background: Background,
}

impl Default for RayBatchOptions {
    /// Jitter and a random background.
    fn default() -> Self {
        RayBatchOptions {
            jitter: true,
            background: Background::Random,
        }
    }
}

impl RayBatchOptions {
    /// The kernel's `flags`: bit 0 jitter, bit 1 random background.
    pub fn flags(&self) -> u32 {
        self.jitter as u32 | ((matches!(self.background, Background::Random) as u32) << 1)
    }

    /// The fixed background (zero for a random one).
    pub fn fixed_background(&self) -> [f32; 3] {
        match self.background {
            Background::Random => [0.0; 3],
            Background::Fixed(c) => c,
        }
    }
}

/// Everything the hash decides for one ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayChoice {
    /// Image index.
    pub image: u32,
    /// Pixel column.
    pub x: u32,
    /// Pixel row (downwards).
    pub y: u32,
    /// Position inside the pixel, `[0, 1)^2` (0.5, 0.5 without jitter).
    pub jitter: [f32; 2],
    /// Background colour.
    pub background: [f32; 3],
}

impl RayChoice {
    /// The continuous pixel position the ray goes through, as the kernel
    /// computes it: `(x as f32 + jx, y as f32 + jy)`.
    pub fn position(&self) -> (f32, f32) {
        (
            self.x as f32 + self.jitter[0],
            self.y as f32 + self.jitter[1],
        )
    }
}

/// What ray `ray` of batch `(seed, step)` picks, over the images of
/// `cameras` (each of its own size, `CameraParams::image`).
pub fn choose_ray(
    seed: u32,
    step: u32,
    ray: u32,
    cameras: &[CameraParams],
    options: &RayBatchOptions,
) -> RayChoice {
    let key = ray_key(seed, step, ray);
    let image = below(draw(key, draws::IMAGE), cameras.len() as u32);
    let [width, height, _, _] = cameras[image as usize].image;
    let p = below(draw(key, draws::PIXEL), width * height);
    let jitter = if options.jitter {
        [
            unit_float(draw(key, draws::JITTER_X)),
            unit_float(draw(key, draws::JITTER_Y)),
        ]
    } else {
        [0.5, 0.5]
    };
    let background = match options.background {
        Background::Random => [
            unit_float(draw(key, draws::BACKGROUND)),
            unit_float(draw(key, draws::BACKGROUND + 1)),
            unit_float(draw(key, draws::BACKGROUND + 2)),
        ],
        Background::Fixed(c) => c,
    };
    RayChoice {
        image,
        x: p % width,
        y: p / width,
        jitter,
        background,
    }
}

/// The per-image camera as the kernels read it (std430, 112 bytes):
/// `row0..row2` are the first three rows of `c2w` (rotation | translation),
/// `intr` is `(fx, fy, cx, cy)` in pixels, `dist` is `(k1, k2, p1, p2)`
/// (all zero: no distortion), `image` is `(width, height, chunk, first
/// word)` (the image's size, and where [`crate::kernels::ray_batch::TrainImages`]
/// put its pixels), `ndc` is `(near, fx_ndc, fy_ndc, 0)` (`near > 0`: rays
/// in normalised device coordinates, [`ndc_ray`]).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default, bytemuck::Pod, bytemuck::Zeroable)]
pub struct CameraParams {
    /// `c2w` row 0.
    pub row0: [f32; 4],
    /// `c2w` row 1.
    pub row1: [f32; 4],
    /// `c2w` row 2.
    pub row2: [f32; 4],
    /// `(fx, fy, cx, cy)`.
    pub intr: [f32; 4],
    /// `(k1, k2, p1, p2)`.
    pub dist: [f32; 4],
    /// `(width, height, chunk, first word)`.
    pub image: [u32; 4],
    /// `(near, fx_ndc, fy_ndc, 0)`; all zero: world-space rays.
    pub ndc: [f32; 4],
}

impl CameraParams {
    /// The same camera with rays in normalised device coordinates (`None`:
    /// world space).
    pub fn with_ndc(mut self, ndc: Option<crate::data::Ndc>) -> Self {
        self.ndc = match ndc {
            Some(n) => [n.near, n.fx_ndc, n.fy_ndc, 0.0],
            None => [0.0; 4],
        };
        self
    }

    /// From a [`Camera`], its image at chunk 0, word 0, world-space rays.
    pub fn from_camera(camera: &Camera) -> Self {
        let m = camera.c2w;
        let row = |i: usize| [m.x_axis[i], m.y_axis[i], m.z_axis[i], m.w_axis[i]];
        let k = &camera.intrinsics;
        let d = k.distortion.unwrap_or_default();
        CameraParams {
            row0: row(0),
            row1: row(1),
            row2: row(2),
            intr: [k.fx, k.fy, k.cx, k.cy],
            dist: [d.k1, d.k2, d.p1, d.p2],
            image: [k.width, k.height, 0, 0],
            ndc: [0.0; 4],
        }
    }
}

/// NeRF's `ndc_rays` for one ray (as `glsl/common/camera.glsl`, in its
/// order): the origin moved along the ray to the near plane `z = -near`,
/// then `o' = (-fx_ndc ox / oz, -fy_ndc oy / oz, 1 + 2 near / oz)` and
/// `d' = (-fx_ndc (dx / dz - ox / oz), -fy_ndc (dy / dz - oy / oz),
/// -2 near / oz)`, normalised. A direction with `dz > -1e-6` counts as
/// `dz = -1e-6`.
pub fn ndc_ray(ndc: [f32; 4], o: [f32; 3], d: [f32; 3]) -> ([f32; 3], [f32; 3]) {
    let [near, fx, fy, _] = ndc;
    let dz = d[2].min(-1e-6);
    let t = -(near + o[2]) / dz;
    let ox = o[0] + t * d[0];
    let oy = o[1] + t * d[1];
    let oz = -near;
    let rx = ox / oz;
    let ry = oy / oz;
    let ex = -fx * (d[0] / dz - rx);
    let ey = -fy * (d[1] / dz - ry);
    let ez = -2.0 * near / oz;
    let len = (ex * ex + ey * ey + ez * ez).sqrt();
    (
        [-fx * rx, -fy * ry, 1.0 + 2.0 * near / oz],
        [ex / len, ey / len, ez / len],
    )
}

/// `Distortion::distort` in f32, in the kernel's order of operations.
pub fn distort(k: [f32; 4], u: f32, v: f32) -> (f32, f32) {
    let [k1, k2, p1, p2] = k;
    let r2 = u * u + v * v;
    let radial = k1 * r2 + k2 * r2 * r2;
    (
        u + u * radial + 2.0 * p1 * u * v + p2 * (r2 + 2.0 * u * u),
        v + v * radial + 2.0 * p2 * u * v + p1 * (r2 + 2.0 * v * v),
    )
}

/// `Distortion::undistort` in f32: the same Newton iteration (analytic
/// Jacobian, at most 100 iterations from the distorted point, stop on a
/// singular Jacobian or a step below 1e-14).
pub fn undistort(k: [f32; 4], ud: f32, vd: f32) -> (f32, f32) {
    let [k1, k2, p1, p2] = k;
    let (mut u, mut v) = (ud, vd);
    for _ in 0..100 {
        let (fu, fv) = distort(k, u, v);
        let (eu, ev) = (fu - ud, fv - vd);
        let r2 = u * u + v * v;
        let radial = k1 * r2 + k2 * r2 * r2;
        let dr = k1 + 2.0 * k2 * r2;
        let j00 = 1.0 + radial + 2.0 * u * u * dr + 2.0 * p1 * v + 6.0 * p2 * u;
        let j01 = 2.0 * u * v * dr + 2.0 * p1 * u + 2.0 * p2 * v;
        let j10 = 2.0 * u * v * dr + 2.0 * p2 * v + 2.0 * p1 * u;
        let j11 = 1.0 + radial + 2.0 * v * v * dr + 2.0 * p2 * u + 6.0 * p1 * v;
        let det = j00 * j11 - j01 * j10;
        if det.abs() < 1e-12 || !det.is_finite() {
            break;
        }
        let du = (j11 * eu - j01 * ev) / det;
        let dv = (-j10 * eu + j00 * ev) / det;
        u -= du;
        v -= dv;
        if du.abs() < 1e-14 && dv.abs() < 1e-14 {
            break;
        }
    }
    (u, v)
}

/// The world-space ray (origin, unit direction) through the continuous pixel
/// position `(x, y)`: [`Camera::ray`] in f32, in the kernel's order.
pub fn camera_ray(c: &CameraParams, x: f32, y: f32) -> ([f32; 3], [f32; 3]) {
    let [fx, fy, cx, cy] = c.intr;
    let mut u = (x - cx) / fx;
    let mut v = (y - cy) / fy;
    if c.dist != [0.0; 4] {
        (u, v) = undistort(c.dist, u, v);
    }
    let (dx, dy, dz) = (u, -v, -1.0f32);
    let dot = |r: [f32; 4]| r[0] * dx + r[1] * dy + r[2] * dz;
    let (wx, wy, wz) = (dot(c.row0), dot(c.row1), dot(c.row2));
    let len = (wx * wx + wy * wy + wz * wz).sqrt();
    let o = [c.row0[3], c.row1[3], c.row2[3]];
    let d = [wx / len, wy / len, wz / len];
    if c.ndc[0] > 0.0 {
        ndc_ray(c.ndc, o, d)
    } else {
        (o, d)
    }
}

/// `2 / sqrt(12)`: Mip-NeRF's scale from the distance between neighbouring
/// pixel directions to the base radius of the pixel's cone (a disc with the
/// variance of the pixel's square footprint, `dx^2 / 12` per axis, doubled).
pub const CONE_RADIUS_SCALE: f32 = 0.577_350_27;

/// Mip-NeRF's cone through pixel position `(x, y)` (Barron et al. 2021,
/// section 3.1), as `glsl/common/camera.glsl`'s `camera_radius`: the base
/// radius per unit distance along the unit direction `dir` (the
/// [`camera_ray`] at `(x, y)`), [`CONE_RADIUS_SCALE`] times the distance
/// between `dir` and the unit direction at `(x + 1, y)`. The cone's radius at
/// distance `t` is `t` times this; for a pinhole camera it is close to
/// `CONE_RADIUS_SCALE / fx` at the image centre (smaller off-axis).
pub fn camera_radius(c: &CameraParams, x: f32, y: f32, dir: [f32; 3]) -> f32 {
    let (_, d1) = camera_ray(c, x + 1.0, y);
    let (ex, ey, ez) = (d1[0] - dir[0], d1[1] - dir[1], d1[2] - dir[2]);
    (ex * ex + ey * ey + ez * ez).sqrt() * CONE_RADIUS_SCALE
}

/// An image as the kernels read it: one u32 per pixel, `r | g << 8 | b << 16
/// | a << 24`, rows top to bottom (alpha 255 for RGB images).
pub fn pack_rgba8(image: &Image) -> Vec<u32> {
    let c = image.channels as usize;
    image
        .pixels
        .chunks_exact(c)
        .map(|p| {
            let a = if c == 4 { p[3] } else { 255 };
            u32::from_le_bytes([p[0], p[1], p[2], a])
        })
        .collect()
}

/// A packed pixel as `[r, g, b, a]` in `[0, 1]` (each byte / 255).
pub fn unpack_rgba8(p: u32) -> [f32; 4] {
    let b = p.to_le_bytes();
    [
        b[0] as f32 / 255.0,
        b[1] as f32 / 255.0,
        b[2] as f32 / 255.0,
        b[3] as f32 / 255.0,
    ]
}

/// A training batch, flattened as the kernel writes it.
#[derive(Debug, Clone, PartialEq)]
pub struct RayBatchOutput {
    /// `[R, 3]`.
    pub origin: Vec<f32>,
    /// `[R, 3]`, unit.
    pub direction: Vec<f32>,
    /// `[R, 3]`: `rgb a + background (1 - a)`.
    pub target: Vec<f32>,
    /// `[R, 3]`.
    pub background: Vec<f32>,
    /// `[R, 2]`: image index, `y * width + x`.
    pub pixel: Vec<u32>,
    /// `[R]`: the pixel's cone ([`camera_radius`] at the ray's position).
    pub radius: Vec<f32>,
}

/// Draws `n_rays` training rays. `images`: each image packed by
/// [`pack_rgba8`] (`[h, w]` of its camera's `image` size); `cameras`: one
/// per image.
pub fn ray_batch(
    cameras: &[CameraParams],
    images: &[Vec<u32>],
    seed: u32,
    step: u32,
    options: &RayBatchOptions,
    n_rays: u32,
) -> RayBatchOutput {
    assert_eq!(images.len(), cameras.len(), "one image per camera");
    for (c, img) in cameras.iter().zip(images) {
        assert_eq!(img.len(), (c.image[0] * c.image[1]) as usize, "image size");
    }
    let n = n_rays as usize;
    let mut out = RayBatchOutput {
        origin: Vec::with_capacity(3 * n),
        direction: Vec::with_capacity(3 * n),
        target: Vec::with_capacity(3 * n),
        background: Vec::with_capacity(3 * n),
        pixel: Vec::with_capacity(2 * n),
        radius: Vec::with_capacity(n),
    };
    for ray in 0..n_rays {
        let c = choose_ray(seed, step, ray, cameras, options);
        let p = c.y * cameras[c.image as usize].image[0] + c.x;
        let [r, g, b, a] = unpack_rgba8(images[c.image as usize][p as usize]);
        let (x, y) = c.position();
        let (o, d) = camera_ray(&cameras[c.image as usize], x, y);
        let bg = c.background;
        out.origin.extend(o);
        out.direction.extend(d);
        out.target.extend([
            r * a + bg[0] * (1.0 - a),
            g * a + bg[1] * (1.0 - a),
            b * a + bg[2] * (1.0 - a),
        ]);
        out.background.extend(bg);
        out.pixel.extend([c.image, p]);
        out.radius
            .push(camera_radius(&cameras[c.image as usize], x, y, d));
    }
    out
}

/// The rays of pixels `first_pixel .. first_pixel + n_rays` (row-major,
/// `width` wide) of one camera, through the pixel centres: origins and unit
/// directions, `[n_rays, 3]` each, and the pixels' cones ([`camera_radius`],
/// `[n_rays]`).
pub fn render_rays(
    camera: &CameraParams,
    width: u32,
    first_pixel: u32,
    n_rays: u32,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let mut origin = Vec::with_capacity(3 * n_rays as usize);
    let mut direction = Vec::with_capacity(3 * n_rays as usize);
    let mut radius = Vec::with_capacity(n_rays as usize);
    for r in 0..n_rays {
        let p = first_pixel + r;
        let (x, y) = (p % width, p / width);
        let (x, y) = (x as f32 + 0.5, y as f32 + 0.5);
        let (o, d) = camera_ray(camera, x, y);
        origin.extend(o);
        direction.extend(d);
        radius.push(camera_radius(camera, x, y, d));
    }
    (origin, direction, radius)
}
