//! The built-in analytic scene: a few textured primitives on a slab, lit by a
//! fixed directional light, with an exact ray intersector, signed distance
//! and surface sampler, so later code can measure geometry accuracy against
//! the truth. [`generator`] renders it into a posed Blender-format dataset,
//! [`formats`] into a COLMAP or LLFF capture; [`layout`] places it in
//! surroundings, with camera rigs, for the forward-facing and unbounded
//! layouts.
//!
//! World space is the NeRF one (+Z up). The built-in objects lie inside
//! `[-1, 1]^3` ([`Scene::bounds`]). Geometry is computed in f64.
//!
//! A [`Shape::Shell`] is a sky: the inside of a sphere, seen from within. It
//! shows its texture's colour unlit (it shines, as a sky does) and never
//! shadows anything (the light comes from beyond it).

pub mod formats;
pub mod generator;
pub mod layout;
pub mod motion;

pub use formats::{generate_as, GeneratedFormat, SceneFormat};
pub use generator::{
    depth_exr_bytes, generate, generate_layout, parse_depth_exr, read_depth_exr, render,
    write_blender, GenerateOptions, GeneratedScene, Rendered, RenderedView,
};

use glam::{DMat3, DVec2, DVec3, Vec3};

use crate::data::Aabb;
use crate::rng::Rng;

/// A ray; `dir` need not be unit length (it is normalised).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Origin.
    pub origin: Vec3,
    /// Direction.
    pub dir: Vec3,
}

/// The first surface a ray meets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance from the origin along the (normalised) direction.
    pub t: f32,
    /// The hit point.
    pub point: Vec3,
    /// Unit outward surface normal.
    pub normal: Vec3,
    /// The surface's albedo (texture colour) there, linear [0, 1].
    pub albedo: [f32; 3],
    /// Index of the primitive in [`Scene::primitives`].
    pub primitive: usize,
}

/// A primitive's shape in its local frame (centred on the origin; the axis
/// of cylinders and tori is local +Z).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Sphere.
    Sphere {
        /// Radius.
        radius: f64,
    },
    /// Box with half extents.
    Cuboid {
        /// Half extents.
        half: DVec3,
    },
    /// Capped cylinder along Z.
    Cylinder {
        /// Radius.
        radius: f64,
        /// Half height.
        half_height: f64,
    },
    /// Torus around Z.
    Torus {
        /// Distance from the centre to the tube's centre.
        major: f64,
        /// Tube radius.
        minor: f64,
    },
    /// The inside of a sphere: the solid is everything farther than `radius`
    /// from the centre, so a camera within sees it all around (a sky). Shaded
    /// unlit, and casts no shadow (see the module documentation).
    Shell {
        /// Radius.
        radius: f64,
    },
}

impl Shape {
    /// Whether the shape blocks the light (every shape but a [`Shape::Shell`]).
    pub fn casts_shadow(&self) -> bool {
        !matches!(self, Shape::Shell { .. })
    }
}

/// A procedural texture on local coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Texture {
    /// 3D checkerboard with cells of `1 / scale`.
    Checker {
        /// First colour.
        a: [f32; 3],
        /// Second colour.
        b: [f32; 3],
        /// Cells per unit.
        scale: f64,
    },
    /// Bands along a local axis (0, 1, 2), or around it by angle (3 = bands
    /// in the angle around Z).
    Stripes {
        /// First colour.
        a: [f32; 3],
        /// Second colour.
        b: [f32; 3],
        /// Radians per unit (or stripes per turn for axis 3).
        frequency: f64,
        /// Axis.
        axis: usize,
    },
    /// Marble made of fractal value noise.
    Noise {
        /// First colour.
        a: [f32; 3],
        /// Second colour.
        b: [f32; 3],
        /// Feature frequency.
        scale: f64,
    },
    /// A [`Texture::Checker`] whose brightness varies with fractal noise at
    /// about 3x finer and 3x coarser features than the cells: detail at a few
    /// scales, for large surroundings.
    Mottled {
        /// First colour.
        a: [f32; 3],
        /// Second colour.
        b: [f32; 3],
        /// Cells per unit.
        scale: f64,
    },
}

/// Surface appearance: texture plus a Blinn-Phong highlight (the
/// view-dependent part).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Albedo texture.
    pub texture: Texture,
    /// Specular strength.
    pub specular: f32,
    /// Blinn-Phong exponent.
    pub shininess: f32,
}

/// One posed primitive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    /// Shape (local frame).
    pub shape: Shape,
    /// Centre, world.
    pub center: DVec3,
    /// Local-to-world rotation.
    pub rotation: DMat3,
    /// Appearance.
    pub material: Material,
    /// The shape at rest, for a primitive deformed away from it (the moving
    /// scene's non-rigid part, [`motion`]): the texture is evaluated at the
    /// rest-shape point each local point comes from ([`Primitive::rest_point`]),
    /// so it stays on the material as the shape changes. `None`: the shape is
    /// its own rest shape.
    pub rest: Option<Shape>,
}

impl Primitive {
    /// Where the local point `p` of the posed shape lies on the rest shape
    /// ([`Primitive::rest`]): `p` itself without one. Spheres, boxes and
    /// cylinders scale per axis (radius and half extents), a torus maps its
    /// tube: the angle around Z and the point's position across the tube
    /// (relative to the minor radius) are kept.
    pub fn rest_point(&self, p: DVec3) -> DVec3 {
        let Some(rest) = self.rest else {
            return p;
        };
        match (self.shape, rest) {
            (Shape::Sphere { radius: r }, Shape::Sphere { radius: r0 })
            | (Shape::Shell { radius: r }, Shape::Shell { radius: r0 }) => p * (r0 / r),
            (Shape::Cuboid { half }, Shape::Cuboid { half: h0 }) => p * h0 / half,
            (
                Shape::Cylinder {
                    radius,
                    half_height,
                },
                Shape::Cylinder {
                    radius: r0,
                    half_height: h0,
                },
            ) => DVec3::new(p.x * r0 / radius, p.y * r0 / radius, p.z * h0 / half_height),
            (
                Shape::Torus { major, minor },
                Shape::Torus {
                    major: m0,
                    minor: n0,
                },
            ) => {
                let rho = DVec2::new(p.x, p.y).length();
                let dir = if rho > 1e-12 {
                    DVec2::new(p.x, p.y) / rho
                } else {
                    DVec2::X
                };
                let across = (rho - major) * (n0 / minor);
                let ring = dir * (m0 + across);
                DVec3::new(ring.x, ring.y, p.z * n0 / minor)
            }
            // A rest shape of another kind: no correspondence, the local point.
            _ => p,
        }
    }

    /// The albedo at the local point `p` (the texture at its rest point).
    fn albedo(&self, p: DVec3) -> [f32; 3] {
        texture(&self.material.texture, self.rest_point(p))
    }

    /// Signed distance from the world point `p` to this primitive's surface.
    pub fn sdf(&self, p: Vec3) -> f32 {
        shape_sdf(
            &self.shape,
            self.rotation.transpose() * (p.as_dvec3() - self.center),
        ) as f32
    }
}

/// An analytic scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The primitives.
    pub primitives: Vec<Primitive>,
    /// Unit direction towards the (directional, white) light.
    pub light_dir: DVec3,
    /// Ambient light level.
    pub ambient: f64,
}

const T_MIN: f64 = 1e-6;

impl Default for Scene {
    fn default() -> Self {
        Scene::builtin()
    }
}

/// [`Scene::shiny`]'s specular strength (the highlight's peak, added to the
/// diffuse colour before the sRGB encoding: it saturates to white).
pub const SHINY_SPECULAR: f32 = 0.8;
/// [`Scene::shiny`]'s Blinn-Phong exponent (the highlight falls to half at
/// 8.4 degrees between the normal and the half vector: a polished surface).
pub const SHINY_SHININESS: f32 = 64.0;

impl Scene {
    /// This scene with every lit surface shiny: its specular strength raised
    /// to at least [`SHINY_SPECULAR`] and its exponent to at least
    /// [`SHINY_SHININESS`] (a sky, which shines with its own colour, is
    /// kept). Geometry, textures and light are unchanged, so depth is too.
    pub fn shiny(mut self) -> Scene {
        for p in &mut self.primitives {
            if p.shape.casts_shadow() {
                p.material.specular = p.material.specular.max(SHINY_SPECULAR);
                p.material.shininess = p.material.shininess.max(SHINY_SHININESS);
            }
        }
        self
    }

    /// vknerf's built-in scene: a checkered slab carrying a striped glossy
    /// sphere, a marble sphere, a rotated checkered box and a ring-striped
    /// cylinder, with a tilted marble torus floating above.
    pub fn builtin() -> Scene {
        let mat = |texture, specular, shininess| Material {
            texture,
            specular,
            shininess,
        };
        let prim = |shape, center: [f64; 3], rotation, material| Primitive {
            shape,
            center: DVec3::from(center),
            rotation,
            material,
            rest: None,
        };
        let primitives = vec![
            prim(
                Shape::Cuboid {
                    half: DVec3::new(0.85, 0.85, 0.07),
                },
                [0.0, 0.0, -0.55],
                DMat3::IDENTITY,
                mat(
                    Texture::Checker {
                        a: [0.85, 0.82, 0.7],
                        b: [0.12, 0.35, 0.38],
                        scale: 3.7,
                    },
                    0.1,
                    16.0,
                ),
            ),
            prim(
                Shape::Sphere { radius: 0.4 },
                [0.3, 0.25, -0.1],
                DMat3::from_rotation_x(0.4),
                mat(
                    Texture::Stripes {
                        a: [0.8, 0.1, 0.08],
                        b: [0.95, 0.93, 0.9],
                        frequency: 31.0,
                        axis: 2,
                    },
                    0.7,
                    64.0,
                ),
            ),
            prim(
                Shape::Sphere { radius: 0.22 },
                [-0.5, 0.45, -0.27],
                DMat3::IDENTITY,
                mat(
                    Texture::Noise {
                        a: [0.1, 0.45, 0.15],
                        b: [0.85, 0.9, 0.6],
                        scale: 9.0,
                    },
                    0.3,
                    32.0,
                ),
            ),
            prim(
                Shape::Cuboid {
                    half: DVec3::new(0.22, 0.18, 0.27),
                },
                [-0.35, -0.3, -0.22],
                DMat3::from_rotation_z(0.5),
                mat(
                    Texture::Checker {
                        a: [0.15, 0.25, 0.8],
                        b: [0.95, 0.8, 0.15],
                        scale: 9.3,
                    },
                    0.15,
                    24.0,
                ),
            ),
            prim(
                Shape::Cylinder {
                    radius: 0.17,
                    half_height: 0.3,
                },
                [0.45, -0.45, -0.19],
                DMat3::IDENTITY,
                mat(
                    Texture::Stripes {
                        a: [0.45, 0.15, 0.6],
                        b: [0.95, 0.6, 0.2],
                        frequency: 10.0,
                        axis: 3,
                    },
                    0.45,
                    48.0,
                ),
            ),
            prim(
                Shape::Torus {
                    major: 0.28,
                    minor: 0.08,
                },
                [-0.1, -0.05, 0.55],
                DMat3::from_rotation_z(0.7) * DMat3::from_rotation_x(1.0),
                mat(
                    Texture::Noise {
                        a: [0.75, 0.55, 0.1],
                        b: [0.35, 0.2, 0.05],
                        scale: 14.0,
                    },
                    0.55,
                    40.0,
                ),
            ),
        ];
        Scene {
            primitives,
            light_dir: DVec3::new(0.4, -0.5, 0.8).normalize(),
            ambient: 0.22,
        }
    }

    /// The first hit along `ray` (at a distance above 1e-6), if any.
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        let o = ray.origin.as_dvec3();
        let d = ray.dir.as_dvec3().normalize();
        let (t, k, n) = self.intersect_f64(o, d, f64::INFINITY, false)?;
        let p = o + d * t;
        let prim = &self.primitives[k];
        let local = prim.rotation.transpose() * (p - prim.center);
        Some(Hit {
            t: t as f32,
            point: p.as_vec3(),
            normal: n.as_vec3(),
            albedo: prim.albedo(local),
            primitive: k,
        })
    }

    /// Nearest hit `(t, primitive, world normal)` with `T_MIN < t < t_max`;
    /// `d` must be unit. A `shadow` ray passes through shapes that cast no
    /// shadow ([`Shape::casts_shadow`]).
    fn intersect_f64(
        &self,
        o: DVec3,
        d: DVec3,
        t_max: f64,
        shadow: bool,
    ) -> Option<(f64, usize, DVec3)> {
        let mut best: Option<(f64, usize, DVec3)> = None;
        for (k, prim) in self.primitives.iter().enumerate() {
            if shadow && !prim.shape.casts_shadow() {
                continue;
            }
            let rt = prim.rotation.transpose();
            let lo = rt * (o - prim.center);
            let ld = rt * d;
            let limit = best.map_or(t_max, |b| b.0);
            if let Some((t, n)) = intersect_shape(&prim.shape, lo, ld, limit) {
                best = Some((t, k, (prim.rotation * n).normalize()));
            }
        }
        best
    }

    /// The shaded colour seen along `ray` (display-encoded, gamma 1/2.2,
    /// [0, 1]), or `None` when it hits nothing.
    pub fn shade(&self, ray: &Ray) -> Option<[f32; 3]> {
        let o = ray.origin.as_dvec3();
        let d = ray.dir.as_dvec3().normalize();
        let (t, k, mut n) = self.intersect_f64(o, d, f64::INFINITY, false)?;
        if n.dot(d) > 0.0 {
            n = -n;
        }
        let p = o + d * t;
        let prim = &self.primitives[k];
        let albedo = prim.albedo(prim.rotation.transpose() * (p - prim.center));
        let encode = |v: f64| v.clamp(0.0, 1.0).powf(1.0 / 2.2) as f32;
        if !prim.shape.casts_shadow() {
            // A sky shines with its own colour.
            return Some(albedo.map(|c| encode(c as f64)));
        }
        let l = self.light_dir;
        let ndl = n.dot(l);
        let lit = ndl > 0.0
            && self
                .intersect_f64(p + n * 1e-5, l, f64::INFINITY, true)
                .is_none();
        let diffuse = if lit { ndl } else { 0.0 };
        let ambient = self.ambient * (0.6 + 0.4 * (0.5 + 0.5 * n.z));
        let spec = if lit {
            let h = (l - d).normalize();
            prim.material.specular as f64 * n.dot(h).max(0.0).powf(prim.material.shininess as f64)
        } else {
            0.0
        };
        let mut out = [0f32; 3];
        for c in 0..3 {
            out[c] = encode(albedo[c] as f64 * (ambient + 0.85 * diffuse) + spec);
        }
        Some(out)
    }

    /// Signed distance to the scene's surface (negative inside; exact outside
    /// the primitives, a bound inside where they overlap).
    pub fn sdf(&self, p: Vec3) -> f32 {
        let p = p.as_dvec3();
        self.primitives
            .iter()
            .map(|prim| shape_sdf(&prim.shape, prim.rotation.transpose() * (p - prim.center)))
            .fold(f64::INFINITY, f64::min) as f32
    }

    /// `n` points uniformly distributed (by area) on the visible boundary of
    /// the scene: points of one primitive that lie inside another are
    /// rejected. Deterministic for a given `rng` state.
    pub fn sample_surface(&self, n: usize, rng: &mut Rng) -> Vec<Vec3> {
        let areas: Vec<f64> = self.primitives.iter().map(|p| area(&p.shape)).collect();
        let total: f64 = areas.iter().sum();
        let mut out = Vec::with_capacity(n);
        let mut tries = 0usize;
        while out.len() < n && tries < n.saturating_mul(1000).max(1000) {
            tries += 1;
            let mut pick = rng.f32() as f64 * total;
            let mut k = 0;
            while k + 1 < areas.len() && pick >= areas[k] {
                pick -= areas[k];
                k += 1;
            }
            let prim = &self.primitives[k];
            let Some(local) = sample_shape(&prim.shape, rng) else {
                continue;
            };
            let p = prim.rotation * local + prim.center;
            let inside_other = self.primitives.iter().enumerate().any(|(j, q)| {
                j != k && shape_sdf(&q.shape, q.rotation.transpose() * (p - q.center)) < -1e-7
            });
            if !inside_other {
                out.push(p.as_vec3());
            }
        }
        out
    }

    /// A box holding every primitive (conservative for rotated shapes).
    pub fn bounds(&self) -> Aabb {
        let mut min = DVec3::splat(f64::INFINITY);
        let mut max = DVec3::splat(f64::NEG_INFINITY);
        for p in &self.primitives {
            let ext = match p.shape {
                Shape::Sphere { radius } | Shape::Shell { radius } => {
                    min = min.min(p.center - radius);
                    max = max.max(p.center + radius);
                    continue;
                }
                Shape::Cuboid { half } => half,
                Shape::Cylinder {
                    radius,
                    half_height,
                } => DVec3::new(radius, radius, half_height),
                Shape::Torus { major, minor } => DVec3::new(major + minor, major + minor, minor),
            };
            let r = p.rotation;
            let abs = DMat3::from_cols(r.x_axis.abs(), r.y_axis.abs(), r.z_axis.abs());
            let e = abs * ext;
            min = min.min(p.center - e);
            max = max.max(p.center + e);
        }
        Aabb::new(min.as_vec3(), max.as_vec3())
    }
}

/// Nearest local hit `(t, local normal)` with `T_MIN < t < t_max`; `d` unit.
fn intersect_shape(shape: &Shape, o: DVec3, d: DVec3, t_max: f64) -> Option<(f64, DVec3)> {
    let accept = |t: f64| t > T_MIN && t < t_max;
    match *shape {
        Shape::Sphere { radius } => {
            let b = o.dot(d);
            let c = o.length_squared() - radius * radius;
            let disc = b * b - c;
            if disc < 0.0 {
                return None;
            }
            let s = disc.sqrt();
            // Stable roots.
            let q = -b - s.copysign(b);
            let (mut t0, mut t1) = (q, if q != 0.0 { c / q } else { -b });
            if t0 > t1 {
                std::mem::swap(&mut t0, &mut t1);
            }
            let t = if accept(t0) {
                t0
            } else if accept(t1) {
                t1
            } else {
                return None;
            };
            Some((t, (o + d * t) / radius))
        }
        Shape::Shell { radius } => {
            // The sphere's surface, with the normal pointing out of the solid
            // (towards the centre).
            let (t, n) = intersect_shape(&Shape::Sphere { radius }, o, d, t_max)?;
            Some((t, -n))
        }
        Shape::Cuboid { half } => {
            let (t_near, n_near, t_far, n_far) = slab(o, d, half)?;
            if accept(t_near) {
                Some((t_near, n_near))
            } else if accept(t_far) {
                Some((t_far, n_far))
            } else {
                None
            }
        }
        Shape::Cylinder {
            radius,
            half_height,
        } => {
            let mut best: Option<(f64, DVec3)> = None;
            let mut consider = |t: f64, n: DVec3| {
                if accept(t) && best.is_none_or(|b| t < b.0) {
                    best = Some((t, n));
                }
            };
            let a = d.x * d.x + d.y * d.y;
            if a > 1e-18 {
                let b = o.x * d.x + o.y * d.y;
                let c = o.x * o.x + o.y * o.y - radius * radius;
                let disc = b * b - a * c;
                if disc >= 0.0 {
                    let s = disc.sqrt();
                    for t in [(-b - s) / a, (-b + s) / a] {
                        let p = o + d * t;
                        if p.z.abs() <= half_height {
                            consider(t, DVec3::new(p.x, p.y, 0.0) / radius);
                        }
                    }
                }
            }
            if d.z.abs() > 1e-18 {
                for z in [-half_height, half_height] {
                    let t = (z - o.z) / d.z;
                    let p = o + d * t;
                    if p.x * p.x + p.y * p.y <= radius * radius {
                        consider(t, DVec3::new(0.0, 0.0, z.signum()));
                    }
                }
            }
            best
        }
        Shape::Torus { major, minor } => {
            let ext = DVec3::new(major + minor, major + minor, minor) * 1.001;
            let (t_near, _, t_far, _) = slab(o, d, ext)?;
            let mut t = t_near.max(T_MIN);
            let end = t_far.min(t_max);
            let sdf = |p: DVec3| torus_sdf(p, major, minor);
            // Sphere tracing (the torus SDF is exact, so steps never overshoot).
            let mut s = sdf(o + d * t);
            if s < 0.0 {
                // Started inside (only for rays leaving the surface): step out.
                return None;
            }
            for _ in 0..400 {
                if s < 1e-9 {
                    break;
                }
                t += s;
                if t > end {
                    return None;
                }
                s = sdf(o + d * t);
            }
            if s > 1e-6 || !accept(t) {
                return None;
            }
            let p = o + d * t;
            let q = DVec2::new(p.x, p.y);
            let len = q.length().max(1e-12);
            let c = q * (major / len);
            let n = (p - DVec3::new(c.x, c.y, 0.0)).normalize();
            Some((t, n))
        }
    }
}

/// Slab test of the box `[-half, half]`: `(t_near, normal, t_far, normal)`.
fn slab(o: DVec3, d: DVec3, half: DVec3) -> Option<(f64, DVec3, f64, DVec3)> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let (mut n_near, mut n_far) = (DVec3::ZERO, DVec3::ZERO);
    for a in 0..3 {
        if d[a].abs() < 1e-18 {
            if o[a].abs() > half[a] {
                return None;
            }
            continue;
        }
        let inv = 1.0 / d[a];
        let mut t0 = (-half[a] - o[a]) * inv;
        let mut t1 = (half[a] - o[a]) * inv;
        let mut n0 = DVec3::ZERO;
        n0[a] = -1.0;
        let mut n1 = DVec3::ZERO;
        n1[a] = 1.0;
        if t0 > t1 {
            std::mem::swap(&mut t0, &mut t1);
            std::mem::swap(&mut n0, &mut n1);
        }
        if t0 > t_near {
            t_near = t0;
            n_near = n0;
        }
        if t1 < t_far {
            t_far = t1;
            n_far = n1;
        }
    }
    (t_near <= t_far).then_some((t_near, n_near, t_far, n_far))
}

fn torus_sdf(p: DVec3, major: f64, minor: f64) -> f64 {
    DVec2::new(DVec2::new(p.x, p.y).length() - major, p.z).length() - minor
}

fn shape_sdf(shape: &Shape, p: DVec3) -> f64 {
    match *shape {
        Shape::Sphere { radius } => p.length() - radius,
        Shape::Cuboid { half } => {
            let q = p.abs() - half;
            q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
        }
        Shape::Cylinder {
            radius,
            half_height,
        } => {
            let d = DVec2::new(
                DVec2::new(p.x, p.y).length() - radius,
                p.z.abs() - half_height,
            );
            d.max_element().min(0.0) + d.max(DVec2::ZERO).length()
        }
        Shape::Torus { major, minor } => torus_sdf(p, major, minor),
        Shape::Shell { radius } => radius - p.length(),
    }
}

fn area(shape: &Shape) -> f64 {
    use std::f64::consts::PI;
    match *shape {
        Shape::Sphere { radius } | Shape::Shell { radius } => 4.0 * PI * radius * radius,
        Shape::Cuboid { half } => 8.0 * (half.x * half.y + half.y * half.z + half.x * half.z),
        Shape::Cylinder {
            radius,
            half_height,
        } => 2.0 * PI * radius * 2.0 * half_height + 2.0 * PI * radius * radius,
        Shape::Torus { major, minor } => 4.0 * PI * PI * major * minor,
    }
}

/// A uniform point on the shape's surface (local), or `None` for a rejected
/// draw (the torus uses rejection).
fn sample_shape(shape: &Shape, rng: &mut Rng) -> Option<DVec3> {
    use std::f64::consts::TAU;
    let u = |rng: &mut Rng| rng.f32() as f64;
    match *shape {
        Shape::Sphere { radius } | Shape::Shell { radius } => {
            let z = 2.0 * u(rng) - 1.0;
            let phi = TAU * u(rng);
            let r = (1.0 - z * z).max(0.0).sqrt();
            Some(DVec3::new(r * phi.cos(), r * phi.sin(), z) * radius)
        }
        Shape::Cuboid { half } => {
            let faces = [half.y * half.z, half.x * half.z, half.x * half.y];
            let total = 2.0 * (faces[0] + faces[1] + faces[2]);
            let mut pick = u(rng) * total;
            let mut axis = 0;
            while axis < 2 && pick >= 2.0 * faces[axis] {
                pick -= 2.0 * faces[axis];
                axis += 1;
            }
            let mut p = DVec3::new(
                (2.0 * u(rng) - 1.0) * half.x,
                (2.0 * u(rng) - 1.0) * half.y,
                (2.0 * u(rng) - 1.0) * half.z,
            );
            p[axis] = if u(rng) < 0.5 {
                -half[axis]
            } else {
                half[axis]
            };
            Some(p)
        }
        Shape::Cylinder {
            radius,
            half_height,
        } => {
            let side = 2.0 * half_height;
            let cap = 0.5 * radius;
            let phi = TAU * u(rng);
            if u(rng) * (side + 2.0 * cap) < side {
                Some(DVec3::new(
                    radius * phi.cos(),
                    radius * phi.sin(),
                    (2.0 * u(rng) - 1.0) * half_height,
                ))
            } else {
                let r = radius * u(rng).sqrt();
                let z = if u(rng) < 0.5 {
                    -half_height
                } else {
                    half_height
                };
                Some(DVec3::new(r * phi.cos(), r * phi.sin(), z))
            }
        }
        Shape::Torus { major, minor } => {
            let a = TAU * u(rng);
            let b = TAU * u(rng);
            let ring = major + minor * b.cos();
            if u(rng) * (major + minor) > ring {
                return None;
            }
            Some(DVec3::new(ring * a.cos(), ring * a.sin(), minor * b.sin()))
        }
    }
}

fn mix(a: [f32; 3], b: [f32; 3], t: f64) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0) as f32;
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The albedo of `tex` at the local point `p`.
fn texture(tex: &Texture, p: DVec3) -> [f32; 3] {
    match *tex {
        Texture::Checker { a, b, scale } => {
            let q = (p + DVec3::splat(0.0137)) * scale;
            let s = q.x.floor() as i64 + q.y.floor() as i64 + q.z.floor() as i64;
            if s.rem_euclid(2) == 0 {
                a
            } else {
                b
            }
        }
        Texture::Stripes {
            a,
            b,
            frequency,
            axis,
        } => {
            let x = if axis < 3 {
                p[axis] * frequency
            } else {
                p.y.atan2(p.x) * frequency
            };
            mix(a, b, smoothstep(-0.25, 0.25, x.sin()))
        }
        Texture::Noise { a, b, scale } => {
            let q = p * scale;
            let m = 0.5 + 0.5 * (q.x + q.z * 0.7 + 5.0 * fbm(q * 0.5)).sin();
            mix(a, b, m)
        }
        Texture::Mottled { a, b, scale } => {
            let base = texture(&Texture::Checker { a, b, scale }, p);
            let fine = fbm(p * (3.1 * scale));
            let coarse = fbm(p * (0.3 * scale) + DVec3::splat(5.3));
            let m = (0.55 + 0.6 * fine) * (0.65 + 0.7 * coarse);
            base.map(|c| (c as f64 * m).clamp(0.0, 1.0) as f32)
        }
    }
}

fn lattice(i: i64, j: i64, k: i64) -> f64 {
    let mut z = (i as u64)
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F))
        .wrapping_add((k as u64).wrapping_mul(0x1656_67B1_9E37_79F9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

fn value_noise(p: DVec3) -> f64 {
    let f = p.floor();
    let (i, j, k) = (f.x as i64, f.y as i64, f.z as i64);
    let t = p - f;
    let s = t * t * (DVec3::splat(3.0) - 2.0 * t);
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 1 { s.x } else { 1.0 - s.x })
                    * (if dy == 1 { s.y } else { 1.0 - s.y })
                    * (if dz == 1 { s.z } else { 1.0 - s.z });
                acc += w * lattice(i + dx, j + dy, k + dz);
            }
        }
    }
    acc
}

fn fbm(p: DVec3) -> f64 {
    let (mut sum, mut amp, mut q) = (0.0, 0.5, p);
    for _ in 0..4 {
        sum += amp * value_noise(q);
        q = q * 2.03 + DVec3::splat(1.7);
        amp *= 0.5;
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_fits_the_unit_box() {
        let b = Scene::builtin().bounds();
        assert!(
            b.min.cmpge(Vec3::splat(-1.0)).all() && b.max.cmple(Vec3::splat(1.0)).all(),
            "{b:?}"
        );
    }

    #[test]
    fn a_shell_is_seen_from_within_unlit_and_casts_no_shadow() {
        let mut scene = Scene::builtin();
        let lit_before: Vec<_> = (0..8)
            .map(|i| {
                let o = Vec3::new(0.5 * i as f32 - 2.0, -3.0, 2.0);
                let ray = Ray { origin: o, dir: -o };
                scene.shade(&ray)
            })
            .collect();
        let sky = Texture::Mottled {
            a: [0.6, 0.7, 0.9],
            b: [0.9, 0.9, 0.8],
            scale: 0.4,
        };
        scene.primitives.push(Primitive {
            shape: Shape::Shell { radius: 20.0 },
            center: DVec3::ZERO,
            rotation: DMat3::IDENTITY,
            material: Material {
                texture: sky,
                specular: 0.5,
                shininess: 8.0,
            },
            rest: None,
        });
        // The objects look as they did: the sky shadows nothing.
        for (i, before) in lit_before.iter().enumerate() {
            let o = Vec3::new(0.5 * i as f32 - 2.0, -3.0, 2.0);
            let ray = Ray { origin: o, dir: -o };
            assert_eq!(scene.shade(&ray), *before);
        }
        // Looking away from the objects: the sky, at its radius, facing the
        // camera, shown at its texture's colour.
        let ray = Ray {
            origin: Vec3::new(0.0, -4.0, 1.0),
            dir: Vec3::new(0.1, -1.0, 0.3),
        };
        let hit = scene.intersect(&ray).expect("the sky surrounds the camera");
        assert_eq!(hit.primitive, scene.primitives.len() - 1);
        assert!((hit.point.length() - 20.0).abs() < 1e-4, "{hit:?}");
        assert!(hit.normal.dot(hit.point) < 0.0, "{hit:?}");
        assert!(scene.sdf(hit.point).abs() < 1e-4);
        let albedo = texture(&sky, hit.point.as_dvec3());
        let want = albedo.map(|c| (c as f64).powf(1.0 / 2.2) as f32);
        assert_eq!(scene.shade(&ray), Some(want));
        // Inside the sky the distance is positive; beyond it, negative.
        assert!(scene.sdf(Vec3::new(0.0, 0.0, 10.0)) > 0.0);
        assert!(scene.sdf(Vec3::new(0.0, 0.0, 21.0)) < 0.0);
    }

    #[test]
    fn intersection_lies_on_the_surface() {
        let scene = Scene::builtin();
        let mut rng = Rng::new(3);
        let mut hits = 0;
        for _ in 0..2000 {
            let o = Vec3::new(
                rng.range(-3.0, 3.0),
                rng.range(-3.0, 3.0),
                rng.range(1.5, 3.0),
            );
            let target = Vec3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            );
            let ray = Ray {
                origin: o,
                dir: target - o,
            };
            if let Some(h) = scene.intersect(&ray) {
                hits += 1;
                assert!(
                    scene.sdf(h.point).abs() < 1e-4,
                    "{h:?} sdf {}",
                    scene.sdf(h.point)
                );
            }
        }
        assert!(hits > 500, "{hits}");
        for p in scene.sample_surface(500, &mut rng) {
            assert!(scene.sdf(p).abs() < 1e-5);
        }
    }
}
