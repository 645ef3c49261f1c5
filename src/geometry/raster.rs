//! A small CPU rasterizer for previews of extracted meshes: perspective
//! projection through a dataset camera, a z-buffer, flat Lambert shading
//! (two-sided) times the interpolated vertex colour (grey when uncoloured),
//! over a background colour.

use glam::{Vec2, Vec3};

use crate::data::Camera;
use crate::geometry::marching::Mesh;

/// A rendered preview: `[h, w, 3]` linear RGB in `[0, 1]` and the coverage.
#[derive(Debug, Clone)]
pub struct Raster {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// `[h, w, 3]`.
    pub rgb: Vec<f32>,
    /// `[h, w]` 1 where a triangle covers the pixel centre, else 0.
    pub coverage: Vec<f32>,
}

/// Renders `mesh` from `camera`; the light comes from `light` (world
/// direction towards the light; e.g. the camera's up-left), ambient 0.25.
pub fn rasterize(mesh: &Mesh, camera: &Camera, light: Vec3, background: [f32; 3]) -> Raster {
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    let mut rgb = background.repeat((w * h) as usize);
    let mut coverage = vec![0.0f32; (w * h) as usize];
    let mut zbuf = vec![f32::INFINITY; (w * h) as usize];
    let light = light.normalize_or_zero();
    // Per vertex: pixel position and z-depth (None behind the camera).
    let projected: Vec<Option<(Vec2, f32)>> = mesh
        .vertices
        .iter()
        .map(|&p| {
            let z = camera.z_depth(p);
            if z <= 1e-4 {
                return None;
            }
            camera.project(p).map(|px| (px, z))
        })
        .collect();
    for t in &mesh.triangles {
        let idx = t.map(|i| i as usize);
        let (Some(a), Some(b), Some(c)) = (projected[idx[0]], projected[idx[1]], projected[idx[2]])
        else {
            continue;
        };
        let [pa, pb, pc] = idx.map(|i| mesh.vertices[i]);
        let normal = (pb - pa).cross(pc - pa).normalize_or_zero();
        let shade = 0.25 + 0.75 * normal.dot(light).abs();
        let color = |i: usize| -> Vec3 {
            mesh.colors
                .get(idx[i])
                .map_or(Vec3::splat(0.75), |c| Vec3::from(*c))
        };
        let (ca, cb, cc) = (color(0), color(1), color(2));
        let area = (b.0 - a.0).perp_dot(c.0 - a.0);
        if area.abs() < 1e-12 {
            continue;
        }
        let lo = a.0.min(b.0).min(c.0).floor().max(Vec2::ZERO);
        let hi =
            a.0.max(b.0)
                .max(c.0)
                .ceil()
                .min(Vec2::new(w as f32, h as f32));
        for y in lo.y as u32..hi.y as u32 {
            for x in lo.x as u32..hi.x as u32 {
                let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                let wa = (b.0 - p).perp_dot(c.0 - p) / area;
                let wb = (c.0 - p).perp_dot(a.0 - p) / area;
                let wc = 1.0 - wa - wb;
                if wa < 0.0 || wb < 0.0 || wc < 0.0 {
                    continue;
                }
                // Perspective-correct: interpolate 1/z in screen space.
                let inv_z = wa / a.1 + wb / b.1 + wc / c.1;
                let z = 1.0 / inv_z;
                let i = (y * w + x) as usize;
                if z >= zbuf[i] {
                    continue;
                }
                zbuf[i] = z;
                let (ua, ub, uc) = (wa / a.1 * z, wb / b.1 * z, wc / c.1 * z);
                let c = (ca * ua + cb * ub + cc * uc) * shade;
                rgb[3 * i..3 * i + 3].copy_from_slice(&c.to_array());
                coverage[i] = 1.0;
            }
        }
    }
    Raster {
        width: w,
        height: h,
        rgb,
        coverage,
    }
}
