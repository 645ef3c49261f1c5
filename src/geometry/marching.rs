//! Isosurfaces of a sampled scalar field by marching cubes, with the
//! 256-case table derived here from its definition rather than typed in
//! ([`cube_cases`]).
//!
//! Each lattice cube is one of 256 sign cases (bit i set: corner i is
//! inside, i.e. above the level). A vertex lies on every cube edge whose ends
//! differ, at the linearly interpolated crossing. On each face the crossings
//! are joined by segments ([`face_segments`]): 0 or 2 crossings are
//! unambiguous; 4 (diagonal corners inside) are joined so that the inside
//! corners are separated. That rule depends only on the face's four corner
//! signs, so the two cubes sharing a face draw the same segments and the
//! surface has no cracks. The segments run with the inside corners on their
//! right seen from outside the cube, so each crossing edge (on two faces)
//! starts one segment and ends one, and they chain into closed loops. Each
//! loop is triangulated as a fan from a vertex whose diagonals do not join
//! two crossings of one face (a diagonal on a face could coincide with one
//! from the cube across it), which gives `length - 2` triangles facing
//! outwards: from the side above the level ("inside", e.g. density above a
//! threshold) to the side below. A vertex is shared by the four cubes around
//! its lattice edge (the mesh comes out welded), and the result is a closed,
//! consistently oriented 2-manifold.
//!
//! The grid is padded with one layer of "outside" values, so a surface that
//! reaches the box is closed there.

use std::collections::HashMap;
use std::sync::OnceLock;

use glam::Vec3;

/// The corners of a lattice cube, bit k of the index = offset along axis k.
pub const fn corner(i: usize) -> [usize; 3] {
    [i & 1, (i >> 1) & 1, (i >> 2) & 1]
}

/// The other two axes of `axis`, in cyclic order (so that
/// `e_u x e_v = e_axis`).
const fn cross_axes(axis: usize) -> (usize, usize) {
    ((axis + 1) % 3, (axis + 2) % 3)
}

/// The 12 edges of a cube as corner pairs, lower corner first: edge
/// `4 a + k` runs along axis `a` from the corner whose offsets along the
/// axes `a + 1` and `a + 2` (mod 3) are bits 0 and 1 of `k`.
pub const CUBE_EDGES: [[usize; 2]; 12] = {
    let mut edges = [[0; 2]; 12];
    let mut i = 0;
    while i < 12 {
        let axis = i / 4;
        let (u, v) = cross_axes(axis);
        let lo = ((i & 1) << u) | (((i >> 1) & 1) << v);
        edges[i] = [lo, lo | 1 << axis];
        i += 1;
    }
    edges
};

/// The edge (index into [`CUBE_EDGES`]) joining cube corners `a` and `b`,
/// which must differ along exactly one axis.
pub const fn edge_between(a: usize, b: usize) -> usize {
    let axis = (a ^ b).trailing_zeros() as usize;
    let lo = a & b;
    let (u, v) = cross_axes(axis);
    4 * axis + ((lo >> u) & 1) + 2 * ((lo >> v) & 1)
}

/// The six faces of a cube, each as its four corners counter-clockwise seen
/// from outside the cube: face `2 a + s` lies at offset `s` along axis `a`.
pub const CUBE_FACES: [[usize; 4]; 6] = {
    let mut faces = [[0; 4]; 6];
    let mut i = 0;
    while i < 6 {
        let (axis, side) = (i / 2, i % 2);
        let (u, v) = cross_axes(axis);
        let o = side << axis;
        // (0, 0), (1, 0), (1, 1), (0, 1) in (u, v): counter-clockwise seen
        // from +axis; the face at offset 0 is seen from -axis.
        let ring = [o, o | 1 << u, o | 1 << u | 1 << v, o | 1 << v];
        faces[i] = if side == 1 {
            ring
        } else {
            [ring[0], ring[3], ring[2], ring[1]]
        };
        i += 1;
    }
    faces
};

/// Whether corner `c` is inside in sign case `case`.
const fn is_inside(case: usize, c: usize) -> bool {
    (case >> c) & 1 == 1
}

/// Whether cube edges `a` and `b` lie on a common face (all their corners
/// share the offset along some axis).
pub fn on_common_face(a: usize, b: usize) -> bool {
    let corners = [CUBE_EDGES[a], CUBE_EDGES[b]].concat();
    (0..3).any(|k| {
        corners
            .iter()
            .all(|&c| (c >> k) & 1 == (corners[0] >> k) & 1)
    })
}

/// The segments in which the surface of sign case `case` crosses face
/// `face`, as `[from, to]` cube edges. Walking the face's corners
/// counter-clockwise seen from outside, an edge from an outside to an inside
/// corner is an entry and the reverse an exit; each entry is joined to the
/// next exit. That puts the inside corners between them on the segment's
/// right, and when two diagonal corners are inside (four crossings) it cuts
/// each off on its own: inside corners are separated.
pub fn face_segments(case: usize, face: usize) -> Vec<[u8; 2]> {
    let ring = CUBE_FACES[face];
    let inside = |j: usize| is_inside(case, ring[j % 4]);
    let edge = |j: usize| edge_between(ring[j % 4], ring[(j + 1) % 4]) as u8;
    let exit = |j: usize| inside(j) && !inside(j + 1);
    (0..4)
        .filter(|&j| !inside(j) && inside(j + 1))
        .map(|j| {
            // The walk from an entry reaches an exit within three edges.
            let to = (j + 1..j + 4).find(|&k| exit(k)).unwrap_or(j);
            [edge(j), edge(to)]
        })
        .collect()
}

/// One sign case of a cube.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CubeCase {
    /// The closed loops in which the surface meets the cube's faces: cube
    /// edges in order, each step one of [`face_segments`].
    pub loops: Vec<Vec<u8>>,
    /// The loops' fans, as cube edges, facing outwards (counter-clockwise
    /// seen from the side below the level).
    pub triangles: Vec<[u8; 3]>,
}

/// Triangulates `ring` (a loop of cube edges) as a fan from the first vertex
/// none of whose diagonals joins two edges on a common face. Such a
/// diagonal would lie in that face, where the cube across it may draw the
/// same one: an edge of four triangles.
fn fan(ring: &[u8]) -> Vec<[u8; 3]> {
    let n = ring.len();
    let clear = |s: usize| {
        (2..n - 1).all(|i| !on_common_face(ring[s] as usize, ring[(s + i) % n] as usize))
    };
    let s = (0..n).find(|&s| clear(s)).unwrap_or_else(|| {
        panic!("marching cubes: loop {ring:?} has no fan without a face diagonal")
    });
    (1..n - 1)
        .map(|i| [ring[s], ring[(s + i) % n], ring[(s + i + 1) % n]])
        .collect()
}

/// Derives sign case `case`: the face segments chained into loops, each
/// loop fanned.
fn derive_case(case: usize) -> CubeCase {
    const NO: u8 = u8::MAX;
    let mut next = [NO; 12];
    for face in 0..CUBE_FACES.len() {
        for [from, to] in face_segments(case, face) {
            assert_eq!(
                next[from as usize], NO,
                "case {case}: edge {from} starts two segments"
            );
            next[from as usize] = to;
        }
    }
    let mut seen = [false; 12];
    let mut loops = Vec::new();
    for start in 0..12 {
        if next[start] == NO || seen[start] {
            continue;
        }
        let mut ring = Vec::new();
        let mut e = start;
        while !seen[e] {
            seen[e] = true;
            ring.push(e as u8);
            e = next[e] as usize;
        }
        assert_eq!(
            e, start,
            "case {case}: the segments from edge {start} do not close"
        );
        loops.push(ring);
    }
    let triangles = loops.iter().flat_map(|ring| fan(ring)).collect();
    CubeCase { loops, triangles }
}

/// The marching-cubes table: the 256 sign cases of a cube (bit i of the
/// index set when corner i, see [`corner`], is inside), derived once.
pub fn cube_cases() -> &'static [CubeCase] {
    static CASES: OnceLock<Vec<CubeCase>> = OnceLock::new();
    CASES.get_or_init(|| (0..256).map(derive_case).collect())
}

/// A triangle mesh: positions, optional per-vertex colours, triangles as
/// vertex indices (counter-clockwise seen from outside).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// `[n]` vertex positions.
    pub vertices: Vec<Vec3>,
    /// `[n]` vertex colours in `[0, 1]` (empty when uncoloured).
    pub colors: Vec<[f32; 3]>,
    /// `[m]` triangles.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Total area.
    pub fn area(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize].as_dvec3());
                0.5 * (b - a).cross(c - a).length()
            })
            .sum()
    }

    /// Enclosed volume (divergence theorem; exact for a closed, outward-facing
    /// mesh).
    pub fn volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize].as_dvec3());
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    /// Area-weighted vertex normals (unit; zero for unused vertices).
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut n = vec![Vec3::ZERO; self.vertices.len()];
        for t in &self.triangles {
            let [a, b, c] = t.map(|i| self.vertices[i as usize]);
            let face = (b - a).cross(c - a);
            for &i in t {
                n[i as usize] += face;
            }
        }
        n.iter().map(|v| v.normalize_or_zero()).collect()
    }

    /// Merges vertices closer than `tolerance` (on a grid of that pitch:
    /// vertices that round to the same cell), drops triangles that become
    /// degenerate and vertices no triangle uses. Colours follow the first
    /// vertex of each merged group.
    pub fn weld(&mut self, tolerance: f32) {
        let inv = 1.0 / tolerance.max(f32::MIN_POSITIVE);
        let mut cells: HashMap<[i64; 3], u32> = HashMap::new();
        let mut remap = Vec::with_capacity(self.vertices.len());
        let mut vertices = Vec::new();
        let mut colors = Vec::new();
        for (i, v) in self.vertices.iter().enumerate() {
            let key = (*v * inv).round().as_dvec3().to_array().map(|c| c as i64);
            let id = *cells.entry(key).or_insert_with(|| {
                vertices.push(*v);
                if let Some(c) = self.colors.get(i) {
                    colors.push(*c);
                }
                vertices.len() as u32 - 1
            });
            remap.push(id);
        }
        let triangles: Vec<[u32; 3]> = self
            .triangles
            .iter()
            .map(|t| t.map(|i| remap[i as usize]))
            .filter(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
            .collect();
        self.vertices = vertices;
        self.colors = colors;
        self.triangles = triangles;
        self.drop_unused();
    }

    /// Drops vertices no triangle references.
    pub fn drop_unused(&mut self) {
        let mut used = vec![u32::MAX; self.vertices.len()];
        let mut vertices = Vec::new();
        let mut colors = Vec::new();
        for t in &mut self.triangles {
            for i in t.iter_mut() {
                let old = *i as usize;
                if used[old] == u32::MAX {
                    used[old] = vertices.len() as u32;
                    vertices.push(self.vertices[old]);
                    if let Some(c) = self.colors.get(old) {
                        colors.push(*c);
                    }
                }
                *i = used[old];
            }
        }
        self.vertices = vertices;
        self.colors = colors;
    }

    /// Axis-aligned bounds of the vertices, `None` when there are none.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        bounds(&self.vertices)
    }
}

/// Axis-aligned bounds of `points`, `None` when empty.
pub fn bounds(points: &[Vec3]) -> Option<(Vec3, Vec3)> {
    let first = *points.first()?;
    Some(
        points
            .iter()
            .fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p))),
    )
}

/// A scalar field sampled on a lattice of `res` points per axis spanning
/// `[min, max]` corner to corner; `values` x fastest (`x + rx (y + ry z)`).
#[derive(Debug, Clone)]
pub struct ScalarGrid {
    /// Points per axis (each >= 2).
    pub res: [u32; 3],
    /// Position of point (0, 0, 0).
    pub min: Vec3,
    /// Position of point (rx - 1, ry - 1, rz - 1).
    pub max: Vec3,
    /// `[rx ry rz]` values.
    pub values: Vec<f32>,
}

impl ScalarGrid {
    /// Samples `f` on the lattice (on the CPU: for tests and analytic fields).
    pub fn from_fn(res: [u32; 3], min: Vec3, max: Vec3, f: impl Fn(Vec3) -> f32) -> Self {
        let mut values = Vec::with_capacity(res.iter().map(|&r| r as usize).product());
        let step = (max - min) / (Vec3::new(res[0] as f32, res[1] as f32, res[2] as f32) - 1.0);
        for z in 0..res[2] {
            for y in 0..res[1] {
                for x in 0..res[0] {
                    values.push(f(min + step * Vec3::new(x as f32, y as f32, z as f32)));
                }
            }
        }
        ScalarGrid {
            res,
            min,
            max,
            values,
        }
    }

    /// Spacing between lattice points per axis.
    pub fn step(&self) -> Vec3 {
        let r = Vec3::new(self.res[0] as f32, self.res[1] as f32, self.res[2] as f32);
        (self.max - self.min) / (r - 1.0)
    }
}

/// The isosurface `value = level` of `grid`, the side with `value > level`
/// inside. Welded by construction (one vertex per crossed lattice edge).
pub fn isosurface(grid: &ScalarGrid, level: f32) -> Mesh {
    let cases = cube_cases();
    let [rx, ry, rz] = grid.res.map(|r| r as i64);
    // One layer of padding on every side, valued below the level.
    let pad = level - level.abs().max(1.0);
    let value = |[x, y, z]: [i64; 3]| -> f32 {
        if x < 0 || y < 0 || z < 0 || x >= rx || y >= ry || z >= rz {
            pad
        } else {
            grid.values[(x + rx * (y + ry * z)) as usize]
        }
    };
    let step = grid.step();
    let position = |[x, y, z]: [i64; 3]| grid.min + step * Vec3::new(x as f32, y as f32, z as f32);
    // A lattice edge's key: its lower end's padded linear index and its axis.
    let (px, py) = (rx + 2, ry + 2);
    let key = |[x, y, z]: [i64; 3], axis: usize| {
        (((x + 1) + px * ((y + 1) + py * (z + 1))) * 3) as u64 + axis as u64
    };

    let mut mesh = Mesh::default();
    let mut edge_vertex: HashMap<u64, u32> = HashMap::new();
    for z in -1..rz {
        for y in -1..ry {
            for x in -1..rx {
                let c: [[i64; 3]; 8] = std::array::from_fn(|i| {
                    let o = corner(i);
                    [x + o[0] as i64, y + o[1] as i64, z + o[2] as i64]
                });
                let v: [f32; 8] = c.map(value);
                let case = (0..8).fold(0, |m, i| m | ((v[i] > level) as usize) << i);
                if case == 0 || case == 255 {
                    continue;
                }
                // This cube's vertex per edge, looked up on first use.
                let mut ids = [u32::MAX; 12];
                for tri in &cases[case].triangles {
                    let t = tri.map(|e| {
                        let e = e as usize;
                        if ids[e] == u32::MAX {
                            let [a, b] = CUBE_EDGES[e];
                            ids[e] = *edge_vertex.entry(key(c[a], e / 4)).or_insert_with(|| {
                                let t = ((level - v[a]) / (v[b] - v[a])).clamp(0.0, 1.0);
                                mesh.vertices.push(position(c[a]).lerp(position(c[b]), t));
                                mesh.vertices.len() as u32 - 1
                            });
                        }
                        ids[e]
                    });
                    mesh.triangles.push(t);
                }
            }
        }
    }
    mesh
}
