//! Pinhole camera with optional OpenCV radial-tangential distortion.
//!
//! Conventions (the NeRF / OpenGL ones, used everywhere in vknerf):
//! - `c2w` is a 4x4 camera-to-world matrix. In camera space the camera looks
//!   down **-Z**, **+Y** is up in the image and **+X** is to the right.
//! - Pixel coordinates are continuous: `(0, 0)` is the top-left corner of the
//!   top-left pixel, pixel `(i, j)` covers `[i, i+1) x [j, j+1)`, so its centre
//!   is `(i + 0.5, j + 0.5)`. Image `y` grows downwards.
//! - The principal point `(cx, cy)` and the focal lengths `(fx, fy)` are in
//!   pixels. Distortion acts on OpenCV normalised coordinates
//!   `u = (x - cx) / fx`, `v = (y - cy) / fy` (with `v` growing downwards), as
//!   in OpenCV, COLMAP and instant-ngp; the camera-space direction of an
//!   undistorted `(u, v)` is `(u, -v, -1)`.

use glam::{DVec3, Mat3, Mat4, Vec2, Vec3, Vec4};

/// OpenCV radial-tangential ("OPENCV" in COLMAP) distortion coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    /// Radial, `r^2` term.
    pub k1: f32,
    /// Radial, `r^4` term.
    pub k2: f32,
    /// Tangential.
    pub p1: f32,
    /// Tangential.
    pub p2: f32,
}

impl Distortion {
    /// True when every coefficient is zero (the model is the identity).
    pub fn is_zero(&self) -> bool {
        self.k1 == 0.0 && self.k2 == 0.0 && self.p1 == 0.0 && self.p2 == 0.0
    }

    /// Applies the distortion to normalised coordinates `(u, v)`:
    /// `r2 = u^2 + v^2`, `radial = k1 r2 + k2 r2^2`,
    /// `u' = u + u radial + 2 p1 u v + p2 (r2 + 2 u^2)`,
    /// `v' = v + v radial + 2 p2 u v + p1 (r2 + 2 v^2)`.
    pub fn distort(&self, u: f64, v: f64) -> (f64, f64) {
        let (k1, k2, p1, p2) = self.coeffs();
        let r2 = u * u + v * v;
        let radial = k1 * r2 + k2 * r2 * r2;
        (
            u + u * radial + 2.0 * p1 * u * v + p2 * (r2 + 2.0 * u * u),
            v + v * radial + 2.0 * p2 * u * v + p1 * (r2 + 2.0 * v * v),
        )
    }

    /// Inverts [`Distortion::distort`] by Newton's method (analytic Jacobian,
    /// at most 100 iterations, starting from the distorted point), as
    /// COLMAP's and instant-ngp's iterative undistortion do.
    pub fn undistort(&self, ud: f64, vd: f64) -> (f64, f64) {
        let (k1, k2, p1, p2) = self.coeffs();
        let (mut u, mut v) = (ud, vd);
        for _ in 0..100 {
            let (fu, fv) = self.distort(u, v);
            let (eu, ev) = (fu - ud, fv - vd);
            let r2 = u * u + v * v;
            let radial = k1 * r2 + k2 * r2 * r2;
            let dr = k1 + 2.0 * k2 * r2; // d(radial)/d(r2)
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

    fn coeffs(&self) -> (f64, f64, f64, f64) {
        (
            self.k1 as f64,
            self.k2 as f64,
            self.p1 as f64,
            self.p2 as f64,
        )
    }
}

/// Pinhole intrinsics in pixels, with optional distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels (image centre: `width / 2`).
    pub cx: f32,
    /// Principal point y, pixels (image centre: `height / 2`).
    pub cy: f32,
    /// Lens distortion; `None` for an ideal pinhole.
    pub distortion: Option<Distortion>,
}

impl Intrinsics {
    /// The same camera rendering `width` pixels across: height, focal lengths
    /// and principal point scaled alike (distortion is in normalised
    /// coordinates and stays).
    pub fn scaled_to_width(&self, width: u32) -> Self {
        let s = width as f32 / self.width as f32;
        Intrinsics {
            width,
            height: ((self.height as f32 * s).round() as u32).max(1),
            fx: self.fx * s,
            fy: self.fy * s,
            cx: self.cx * s,
            cy: self.cy * s,
            distortion: self.distortion,
        }
    }

    /// A centred pinhole from the horizontal field of view (radians), as the
    /// NeRF `camera_angle_x`: `fx = fy = 0.5 W / tan(0.5 angle)`.
    pub fn from_fov_x(width: u32, height: u32, camera_angle_x: f32) -> Self {
        Self::centred(width, height, focal_from_fov(width, camera_angle_x))
    }

    /// A centred pinhole with square pixels from the vertical field of view
    /// (radians), as nerfstudio's camera paths give it: `fx = fy = 0.5 H /
    /// tan(0.5 fov_y)`.
    pub fn from_fov_y(width: u32, height: u32, fov_y: f32) -> Self {
        Self::centred(width, height, focal_from_fov(height, fov_y))
    }

    /// A pinhole of focal length `f` pixels (square pixels), the principal
    /// point at the image centre, no distortion.
    fn centred(width: u32, height: u32, f: f32) -> Self {
        Intrinsics {
            width,
            height,
            fx: f,
            fy: f,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            distortion: None,
        }
    }

    /// The vertical field of view in radians, `2 atan(0.5 H / fy)` (the
    /// inverse of [`Intrinsics::from_fov_y`] for a centred pinhole).
    pub fn fov_y(&self) -> f64 {
        2.0 * (0.5 * self.height as f64 / self.fy as f64).atan()
    }

    /// The intrinsics of the image downscaled by `n` (an `n x n` area filter;
    /// a size not divisible by `n` is cropped at the right and bottom, which
    /// leaves the principal point where it was): focal lengths and principal
    /// point divide by `n`; distortion, acting on normalised coordinates, is
    /// unchanged.
    pub fn downscaled(&self, n: u32) -> Self {
        let s = 1.0 / n as f32;
        Intrinsics {
            width: self.width / n,
            height: self.height / n,
            fx: self.fx * s,
            fy: self.fy * s,
            cx: self.cx * s,
            cy: self.cy * s,
            distortion: self.distortion,
        }
    }

    /// Camera-space direction (not normalised, `z = -1`) of the continuous
    /// pixel position `(x, y)`, undistorted first when there is distortion.
    pub fn pixel_to_camera(&self, x: f32, y: f32) -> Vec3 {
        let mut u = (x as f64 - self.cx as f64) / self.fx as f64;
        let mut v = (y as f64 - self.cy as f64) / self.fy as f64;
        if let Some(d) = self.distortion.filter(|d| !d.is_zero()) {
            (u, v) = d.undistort(u, v);
        }
        Vec3::new(u as f32, -(v as f32), -1.0)
    }

    /// Continuous pixel position of the camera-space point `p` (distortion
    /// applied), or `None` when `p` is not in front of the camera.
    pub fn camera_to_pixel(&self, p: Vec3) -> Option<Vec2> {
        if p.z >= 0.0 {
            return None;
        }
        let mut u = p.x as f64 / -(p.z as f64);
        let mut v = -(p.y as f64) / -(p.z as f64);
        if let Some(d) = self.distortion.filter(|d| !d.is_zero()) {
            (u, v) = d.distort(u, v);
        }
        Some(Vec2::new(
            (u * self.fx as f64 + self.cx as f64) as f32,
            (v * self.fy as f64 + self.cy as f64) as f32,
        ))
    }
}

/// `0.5 * width / tan(0.5 * angle)`, computed in f64: the focal length in
/// pixels of a side of `width` pixels that sees `angle` radians.
pub fn focal_from_fov(width: u32, angle: f32) -> f32 {
    (0.5 * width as f64 / (0.5 * angle as f64).tan()) as f32
}

/// The camera-to-world of a camera whose axes are `rotation`'s columns and
/// whose centre is `origin`.
pub fn pose(rotation: Mat3, origin: Vec3) -> Mat4 {
    let mut c2w = Mat4::from_mat3(rotation);
    c2w.w_axis = origin.extend(1.0);
    c2w
}

/// A posed camera: intrinsics plus camera-to-world (OpenGL convention).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Intrinsics.
    pub intrinsics: Intrinsics,
    /// Camera-to-world, OpenGL/NeRF convention (looks down -Z, +Y up).
    pub c2w: Mat4,
}

impl Camera {
    /// A camera from intrinsics and camera-to-world.
    pub fn new(intrinsics: Intrinsics, c2w: Mat4) -> Self {
        Camera { intrinsics, c2w }
    }

    /// A camera at `eye` looking at `target`, with `up` (world) pointing up in
    /// the image. `up` must not be parallel to the viewing direction.
    pub fn look_at(intrinsics: Intrinsics, eye: Vec3, target: Vec3, up: Vec3) -> Self {
        let back = (eye - target).normalize(); // camera +Z
        let right = up.cross(back).normalize(); // camera +X
        let true_up = back.cross(right); // camera +Y
        let c2w = Mat4::from_cols(
            right.extend(0.0),
            true_up.extend(0.0),
            back.extend(0.0),
            eye.extend(1.0),
        );
        Camera { intrinsics, c2w }
    }

    /// The camera centre in world space.
    pub fn origin(&self) -> Vec3 {
        self.c2w.w_axis.truncate()
    }

    /// The unit viewing direction (camera -Z) in world space.
    pub fn forward(&self) -> Vec3 {
        (-self.c2w.z_axis.truncate()).normalize()
    }

    /// The rotation part (camera axes as columns).
    pub fn rotation(&self) -> Mat3 {
        Mat3::from_mat4(self.c2w)
    }

    /// World-space ray through the continuous pixel position `(x, y)`; pass
    /// `(i + 0.5, j + 0.5)` for the centre of pixel `(i, j)`. Returns the
    /// origin and the unit direction. Distorted cameras are undistorted first.
    pub fn ray(&self, x: f32, y: f32) -> (Vec3, Vec3) {
        let d = self.intrinsics.pixel_to_camera(x, y);
        let r = self.rotation().as_dmat3();
        let dir = (r * d.as_dvec3()).normalize();
        (self.origin(), dir.as_vec3())
    }

    /// Continuous pixel position of the world point `p`, or `None` when it is
    /// behind the camera (it may lie outside the image).
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        let local = self.world_to_camera(p);
        self.intrinsics.camera_to_pixel(local)
    }

    /// The world point `p` in camera space (computed in f64).
    pub fn world_to_camera(&self, p: Vec3) -> Vec3 {
        let r = self.rotation().as_dmat3();
        let o = self.origin().as_dvec3();
        (r.inverse() * (p.as_dvec3() - o)).as_vec3()
    }

    /// Depth of `p` along the viewing axis (camera -Z), the quantity stored
    /// in the generator's depth maps.
    pub fn z_depth(&self, p: Vec3) -> f32 {
        let f: DVec3 = self.forward().as_dvec3();
        ((p.as_dvec3() - self.origin().as_dvec3()).dot(f)) as f32
    }

    /// The camera after downscaling its image by `n` (see
    /// [`Intrinsics::downscaled`]).
    pub fn downscaled(&self, n: u32) -> Self {
        Camera {
            intrinsics: self.intrinsics.downscaled(n),
            c2w: self.c2w,
        }
    }

    /// The 3x4 rows of `c2w` as written in a `transform_matrix` (row-major,
    /// last row `[0, 0, 0, 1]`).
    pub fn transform_rows(&self) -> [[f32; 4]; 4] {
        let t = self.c2w.transpose();
        let row = |v: Vec4| [v.x, v.y, v.z, v.w];
        [row(t.x_axis), row(t.y_axis), row(t.z_axis), row(t.w_axis)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fox_like() -> Distortion {
        Distortion {
            k1: 0.0578421,
            k2: -0.0805099,
            p1: -0.000980296,
            p2: 0.00015575,
        }
    }

    #[test]
    fn undistort_inverts_distort() {
        let d = fox_like();
        for &(u, v) in &[(0.0, 0.0), (0.3, -0.2), (-0.39, 0.7), (0.1, 0.69)] {
            let (ud, vd) = d.distort(u, v);
            let (u2, v2) = d.undistort(ud, vd);
            assert!((u2 - u).abs() < 1e-10 && (v2 - v).abs() < 1e-10, "{u} {v}");
        }
    }

    #[test]
    fn a_vertical_field_of_view_round_trips() {
        let k = Intrinsics::from_fov_y(160, 90, 0.6);
        assert_eq!((k.cx, k.cy, k.distortion), (80.0, 45.0, None));
        assert_eq!(k.fx, k.fy);
        // The top edge's ray is 0.3 rad above the axis.
        let d = k.pixel_to_camera(80.0, 0.0);
        assert!((d.y.atan2(-d.z) - 0.3).abs() < 1e-6, "{d}");
        assert!((k.fov_y() - 0.6).abs() < 1e-6, "{}", k.fov_y());
        // A NeRF camera's vertical field of view, from its horizontal one.
        let x = Intrinsics::from_fov_x(100, 50, 0.8);
        let want = 2.0 * (0.5 * (0.4f64).tan()).atan();
        assert!((x.fov_y() - want).abs() < 1e-6);
    }

    #[test]
    fn look_at_convention() {
        let k = Intrinsics::from_fov_x(100, 80, 0.8);
        let cam = Camera::look_at(k, Vec3::new(0.0, -4.0, 0.0), Vec3::ZERO, Vec3::Z);
        let (o, d) = cam.ray(50.0, 40.0);
        assert!((o - Vec3::new(0.0, -4.0, 0.0)).length() < 1e-6);
        assert!((d - Vec3::Y).length() < 1e-6, "{d}");
        // Top of the image looks up (+Z world), right of the image looks +X.
        assert!(cam.ray(50.0, 0.0).1.z > 0.1);
        assert!(cam.ray(100.0, 40.0).1.x > 0.1);
        let p = Vec3::new(0.3, 0.2, -0.4);
        let px = cam.project(p).unwrap();
        let (o, d) = cam.ray(px.x, px.y);
        assert!((o + d * (p - o).length() - p).length() < 1e-4);
    }
}
