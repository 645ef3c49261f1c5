//! Geometry out of the field (src/geometry/): the marching-cubes table
//! and isosurfaces of analytic fields, nearest neighbours and the
//! outlier filter against brute force, the accuracy measures on known
//! answers, PLY/OBJ round trips, the density-grid kernel against its oracle,
//! and end to end a tiny trained scene whose depth, point cloud and mesh must
//! match the true geometry within stated bounds.

use crate::common;

use std::collections::HashMap;

use glam::Vec3;
use vknerf::geometry::accuracy::{sample_mesh, visible_surface_points, SurfaceErrors};
use vknerf::geometry::files::{read_obj, read_ply, write_obj, write_ply, PlyFormat};
use vknerf::geometry::knn::{statistical_inliers, HashGrid};
use vknerf::geometry::marching::{
    corner, cube_cases, edge_between, face_segments, isosurface, on_common_face, Mesh, ScalarGrid,
    CUBE_EDGES, CUBE_FACES,
};
use vknerf::geometry::points::DepthKind;
use vknerf::geometry::{self, MeshOptions, PointOptions};
use vknerf::kernels::density_grid::DensityGrid;
use vknerf::oracle::density_grid::grid_positions;
use vknerf::rng::Rng;
use vknerf::scene::Scene;

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("vknerf-geometry-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Every directed edge of a closed, consistently oriented mesh appears
/// exactly once, and its reverse exactly once. Returns the undirected edge
/// count (for the Euler characteristic).
fn assert_closed_and_oriented(mesh: &Mesh, what: &str) -> usize {
    let mut directed: HashMap<(u32, u32), u32> = HashMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
        }
    }
    for (&(a, b), &n) in &directed {
        assert_eq!(n, 1, "{what}: directed edge {a}->{b} used {n} times");
        assert_eq!(
            directed.get(&(b, a)),
            Some(&1),
            "{what}: edge {a}->{b} has no opposite (a hole or a flipped triangle)"
        );
    }
    directed.len() / 2
}

/// A cube corner as a point of the unit cube.
fn corner_point(c: usize) -> Vec3 {
    Vec3::from_array(corner(c).map(|o| o as f32))
}

/// The midpoint of a cube edge.
fn edge_midpoint(e: u8) -> Vec3 {
    let [a, b] = CUBE_EDGES[e as usize];
    0.5 * (corner_point(a) + corner_point(b))
}

/// The outward normal of a cube face.
fn face_normal(face: usize) -> Vec3 {
    let mut n = [0.0; 3];
    n[face / 2] = if face % 2 == 1 { 1.0 } else { -1.0 };
    Vec3::from_array(n)
}

/// Whether a face of sign case `case` is ambiguous (diagonal corners inside).
fn is_ambiguous(case: usize, face: usize) -> bool {
    let s = CUBE_FACES[face].map(|c| (case >> c) & 1);
    s[0] == s[2] && s[1] == s[3] && s[0] != s[1]
}

/// The cube's geometry: 12 distinct edges along one axis each, lower corner
/// first, [`edge_between`] their inverse; six faces, each four corners on
/// one side, counter-clockwise seen from outside; each edge on two faces,
/// traversed in opposite directions.
#[test]
fn cube_edges_and_faces_are_consistent() {
    let mut pairs: Vec<[usize; 2]> = CUBE_EDGES.to_vec();
    for (e, &[a, b]) in CUBE_EDGES.iter().enumerate() {
        assert_eq!((a ^ b).count_ones(), 1, "edge {e}");
        assert_eq!(a ^ b, 1 << (e / 4), "edge {e} runs along axis {}", e / 4);
        assert!(a < b, "edge {e}: lower corner first");
        assert_eq!(edge_between(a, b), e);
        assert_eq!(edge_between(b, a), e);
    }
    pairs.sort();
    pairs.dedup();
    assert_eq!(pairs.len(), 12, "distinct edges");
    let mut directed = HashMap::new();
    for (f, ring) in CUBE_FACES.iter().enumerate() {
        let (axis, side) = (f / 2, f % 2);
        assert!(ring.iter().all(|&c| (c >> axis) & 1 == side), "face {f}");
        let p = ring.map(corner_point);
        let turn = (p[1] - p[0]).cross(p[3] - p[0]);
        assert_eq!(
            turn,
            face_normal(f),
            "face {f}: counter-clockwise from outside"
        );
        for j in 0..4 {
            let (a, b) = (ring[j], ring[(j + 1) % 4]);
            assert_eq!((a ^ b).count_ones(), 1, "face {f}: a side is an edge");
            assert!(directed.insert((a, b), f).is_none(), "{a}->{b} twice");
        }
    }
    assert_eq!(directed.len(), 24);
    for &(a, b) in directed.keys() {
        assert!(
            directed.contains_key(&(b, a)),
            "edge {a}-{b} on one face only"
        );
    }
}

/// The derived table, every one of the 256 cases. Segments: each face
/// has 0, 2 or 4 crossing edges and half as many segments between them,
/// the face's inside corners on the right of each (seen from outside, with
/// vertices at edge midpoints) and its outside corners on the left, except
/// on an ambiguous face, where each segment cuts off one inside corner.
/// Loops: the crossing edges (and only they) each once, consecutive edges
/// joined by a segment, closing. Triangles: `length - 2` per loop, on that
/// loop's edges, their boundary (interior edges cancelling) exactly the
/// loop, no triangle side between two edges of a face other than a
/// segment. Complement: the same crossing edges; reversed segments on every
/// unambiguous face, and different ones on an ambiguous face (the rule
/// separates inside corners on both).
#[test]
fn marching_cubes_table_is_consistent() {
    let cases = cube_cases();
    assert_eq!(cases.len(), 256);
    let mut ambiguous_cases = 0;
    let mut most_triangles = 0;
    for (case, table) in cases.iter().enumerate() {
        let inside = |c: usize| (case >> c) & 1 == 1;
        let crossing: Vec<u8> = (0..12u8)
            .filter(|&e| {
                let [a, b] = CUBE_EDGES[e as usize];
                inside(a) != inside(b)
            })
            .collect();
        let mut segments = HashMap::new();
        for (face, &ring) in CUBE_FACES.iter().enumerate() {
            let segs = face_segments(case, face);
            let on_face = crossing
                .iter()
                .filter(|&&e| {
                    ring.contains(&CUBE_EDGES[e as usize][0])
                        && ring.contains(&CUBE_EDGES[e as usize][1])
                })
                .count();
            assert_eq!(segs.len() * 2, on_face, "case {case} face {face}");
            let ambiguous = is_ambiguous(case, face);
            assert_eq!(ambiguous, on_face == 4, "case {case} face {face}");
            let mut ends: Vec<u8> = segs.iter().flatten().copied().collect();
            ends.sort();
            ends.dedup();
            assert_eq!(
                ends.len(),
                on_face,
                "case {case} face {face}: segments share an end"
            );
            for &[from, to] in &segs {
                let (p, q) = (edge_midpoint(from), edge_midpoint(to));
                let right: Vec<usize> = ring
                    .iter()
                    .copied()
                    .filter(|&c| face_normal(face).dot((q - p).cross(corner_point(c) - p)) < 0.0)
                    .collect();
                if ambiguous {
                    assert!(
                        right.len() == 1 && inside(right[0]),
                        "case {case} face {face}: {right:?}"
                    );
                } else {
                    let want: Vec<usize> = ring.iter().copied().filter(|&c| inside(c)).collect();
                    assert_eq!(right, want, "case {case} face {face}: corners on the right");
                }
                assert!(segments.insert((from, to), face).is_none());
            }
        }
        ambiguous_cases += (0..6).any(|f| is_ambiguous(case, f)) as u32;

        // Loops.
        let mut used: Vec<u8> = table.loops.iter().flatten().copied().collect();
        used.sort();
        assert_eq!(used, crossing, "case {case}: loop edges");
        let mut triangles_left = table.triangles.clone();
        for ring in &table.loops {
            let n = ring.len();
            assert!(n >= 3, "case {case}: loop {ring:?}");
            for i in 0..n {
                let seg = (ring[i], ring[(i + 1) % n]);
                assert!(
                    segments.contains_key(&seg),
                    "case {case}: {seg:?} is no segment"
                );
            }
            // This loop's triangles: those on its edges.
            let (mine, rest): (Vec<[u8; 3]>, Vec<[u8; 3]>) = triangles_left
                .iter()
                .partition(|t| t.iter().all(|e| ring.contains(e)));
            triangles_left = rest;
            assert_eq!(mine.len(), n - 2, "case {case}: loop {ring:?}");
            let mut boundary: HashMap<(u8, u8), i32> = HashMap::new();
            for t in &mine {
                assert!(t[0] != t[1] && t[1] != t[2] && t[0] != t[2]);
                for k in 0..3 {
                    let (a, b) = (t[k], t[(k + 1) % 3]);
                    if !segments.contains_key(&(a, b)) {
                        assert!(
                            !on_common_face(a as usize, b as usize),
                            "case {case}: triangle {t:?} has a side in a face"
                        );
                    }
                    *boundary.entry((a, b)).or_default() += 1;
                    *boundary.entry((b, a)).or_default() -= 1;
                }
            }
            boundary.retain(|_, n| *n > 0);
            let mut got: Vec<(u8, u8)> = boundary.keys().copied().collect();
            let mut want: Vec<(u8, u8)> = (0..n).map(|i| (ring[i], ring[(i + 1) % n])).collect();
            got.sort();
            want.sort();
            assert_eq!(got, want, "case {case}: the fan's boundary is its loop");
            assert!(boundary.values().all(|&n| n == 1));
        }
        assert!(
            triangles_left.is_empty(),
            "case {case}: triangles off the loops"
        );
        let loop_len: usize = table.loops.iter().map(|l| l.len() - 2).sum();
        assert_eq!(table.triangles.len(), loop_len);
        most_triangles = most_triangles.max(table.triangles.len());

        // Complement.
        let other = 255 - case;
        let mut other_used: Vec<u8> = cases[other].loops.iter().flatten().copied().collect();
        other_used.sort();
        assert_eq!(other_used, crossing, "case {case}: complement's edges");
        for face in 0..6 {
            let mut mine: Vec<[u8; 2]> = face_segments(case, face)
                .iter()
                .map(|&[a, b]| [b, a])
                .collect();
            let mut theirs = face_segments(other, face);
            mine.sort();
            theirs.sort();
            if is_ambiguous(case, face) {
                assert_ne!(mine, theirs, "case {case} face {face}: ambiguous");
            } else {
                assert_eq!(mine, theirs, "case {case} face {face}: complement reversed");
            }
        }
    }
    assert_eq!(cases[0], cases[255]);
    assert!(cases[0].loops.is_empty());
    // Corner 0 alone: one triangle over its three edges, facing away from it.
    assert_eq!(cases[1].triangles.len(), 1);
    let [a, b, c] = cases[1].triangles[0].map(edge_midpoint);
    assert!(
        (b - a).cross(c - a).dot(Vec3::ONE) > 0.0,
        "corner 0: facing out"
    );
    eprintln!("{ambiguous_cases} cases with an ambiguous face; at most {most_triangles} triangles");
    assert!(most_triangles <= 8, "{most_triangles} triangles in a case");
}

/// Around every vertex of a closed, consistently oriented mesh the
/// triangles form one fan: the opposite sides (b -> c of each triangle
/// (v, b, c)) chain into a single cycle. Two sheets touching at a vertex
/// give two cycles.
fn assert_vertex_manifold(mesh: &Mesh, what: &str) {
    let mut link: HashMap<u32, HashMap<u32, u32>> = HashMap::new();
    for t in &mesh.triangles {
        for k in 0..3 {
            let (b, c) = (t[(k + 1) % 3], t[(k + 2) % 3]);
            let old = link.entry(t[k]).or_default().insert(b, c);
            assert!(
                old.is_none(),
                "{what}: vertex {} link branches at {b}",
                t[k]
            );
        }
    }
    for (v, next) in &link {
        let start = *next.keys().next().unwrap();
        let (mut at, mut steps) = (start, 0);
        loop {
            at = next[&at];
            steps += 1;
            if at == start {
                break;
            }
        }
        assert_eq!(
            steps,
            next.len(),
            "{what}: vertex {v} has more than one fan"
        );
    }
}

/// The lattice edges (the padding layer included) whose ends straddle
/// `level`: the vertices a welded mesh has, one each.
fn crossing_lattice_edges(grid: &ScalarGrid, level: f32) -> usize {
    let r = grid.res.map(|r| r as i64);
    let value = |p: [i64; 3]| {
        if (0..3).all(|k| p[k] >= 0 && p[k] < r[k]) {
            grid.values[(p[0] + r[0] * (p[1] + r[1] * p[2])) as usize] > level
        } else {
            false
        }
    };
    let mut n = 0;
    for z in -1..=r[2] {
        for y in -1..=r[1] {
            for x in -1..=r[0] {
                for axis in 0..3 {
                    let mut q = [x, y, z];
                    q[axis] += 1;
                    n += (value([x, y, z]) != value(q)) as usize;
                }
            }
        }
    }
    n
}

/// Random fields on small lattices (many sign patterns, ambiguous faces,
/// surfaces touching the box, several components), half of them with
/// values rounded to integers (-1, 0, 1) so that many lattice points sit exactly on the level
/// (outside, vertices on them): the surface is always closed and
/// consistently oriented (every edge shared by two triangles in opposite
/// directions), a 2-manifold at every vertex too, has one vertex per
/// crossed lattice edge, and its enclosed volume is positive (faces point
/// outwards).
#[test]
fn isosurfaces_of_random_fields_are_closed() {
    let mut rng = Rng::new(71);
    for round in 0..200 {
        let res = [2 + rng.below(7), 2 + rng.below(7), 2 + rng.below(7)];
        let n = (res[0] * res[1] * res[2]) as usize;
        let mut values = rng.vec(n, -1.0, 1.0);
        if round % 2 == 1 {
            values.iter_mut().for_each(|v| *v = (1.5 * *v).round());
        }
        let grid = ScalarGrid {
            res,
            min: Vec3::ZERO,
            max: Vec3::ONE,
            values,
        };
        let mesh = isosurface(&grid, 0.0);
        let what = format!("round {round} {res:?}");
        assert_eq!(
            mesh.vertices.len(),
            crossing_lattice_edges(&grid, 0.0),
            "{what}: vertices"
        );
        if mesh.triangles.is_empty() {
            continue;
        }
        assert_closed_and_oriented(&mesh, &what);
        assert_vertex_manifold(&mesh, &what);
        assert!(mesh.volume() > 0.0, "{what}: volume {}", mesh.volume());
    }
}

/// A sphere of radius 0.3 (level set of minus its SDF) on a 64^3 lattice
/// over [-0.5, 0.5]^3: closed, genus 0 (V - E + F = 2), area and volume
/// within 1% of 4 pi r^2 and 4/3 pi r^3. Linear interpolation of an exact
/// SDF puts vertices within O(h^2 / r) of the sphere (h = 1/63, about 4e-3
/// relative here); the chords between them cut inside, which loses a
/// little area and volume (measured: area -0.09%, volume -0.17%). Edge
/// midpoints instead of the interpolated crossing put vertices up to h/2
/// off (about 2.6% of r), a flipped triangle subtracts its volume twice, a
/// missing one opens a hole: each fails the bounds or the closedness check.
/// Marching cubes puts vertices on the cube edges only: 6,744 vertices and
/// 13,484 triangles here, where marching tetrahedra (six per cube, vertices
/// on face and body diagonals too) gave 20,222 and 40,440. A torus (major
/// 0.3, minor 0.1) must come out genus 1 (V - E + F = 0).
#[test]
fn sphere_and_torus_have_the_right_area_volume_and_topology() {
    let r = 0.3f32;
    let grid = ScalarGrid::from_fn([64; 3], Vec3::splat(-0.5), Vec3::splat(0.5), |p| {
        r - p.length()
    });
    let mut mesh = isosurface(&grid, 0.0);
    let before = mesh.vertices.len();
    mesh.weld(1e-4 * grid.step().x);
    let edges = assert_closed_and_oriented(&mesh, "sphere");
    assert_vertex_manifold(&mesh, "sphere");
    let euler = mesh.vertices.len() as i64 - edges as i64 + mesh.triangles.len() as i64;
    assert_eq!(euler, 2, "sphere: Euler characteristic");
    let pi = std::f64::consts::PI;
    let (area, volume) = (
        4.0 * pi * (r as f64).powi(2),
        4.0 / 3.0 * pi * (r as f64).powi(3),
    );
    let da = mesh.area() / area - 1.0;
    let dv = mesh.volume() / volume - 1.0;
    eprintln!(
        "sphere: {} vertices ({before} before welding), {} triangles, area {da:+.4}, volume {dv:+.4}",
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    assert!(
        mesh.triangles.len() < 15_000,
        "sphere: {} triangles",
        mesh.triangles.len()
    );
    assert!(da.abs() < 0.01, "sphere area off by {da}");
    assert!(dv.abs() < 0.01, "sphere volume off by {dv}");
    let (lo, hi) = mesh.bounds().unwrap();
    assert!((lo + r).abs().max_element() < 0.01 && (hi - r).abs().max_element() < 0.01);

    let torus = ScalarGrid::from_fn([64; 3], Vec3::splat(-0.5), Vec3::splat(0.5), |p| {
        let q = glam::Vec2::new(glam::Vec2::new(p.x, p.y).length() - 0.3, p.z);
        0.1 - q.length()
    });
    let mesh = isosurface(&torus, 0.0);
    let edges = assert_closed_and_oriented(&mesh, "torus");
    assert_vertex_manifold(&mesh, "torus");
    eprintln!(
        "torus: {} vertices, {} triangles",
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    let euler = mesh.vertices.len() as i64 - edges as i64 + mesh.triangles.len() as i64;
    assert_eq!(euler, 0, "torus: Euler characteristic");
}

/// k nearest neighbours through the hash grid equal brute force (as sets of
/// distances) for clustered points, far-away queries included; the outlier
/// filter drops planted far points and keeps almost all surface points.
#[test]
fn hash_grid_knn_matches_brute_force_and_outliers_go() {
    let mut rng = Rng::new(72);
    let mut pts: Vec<Vec3> = (0..3000)
        .map(|_| {
            // Points on a unit sphere plus a dense cluster.
            let v = Vec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
            if rng.below(10) == 0 {
                Vec3::splat(0.3) + 0.01 * v
            } else {
                v
            }
        })
        .collect();
    let grid = HashGrid::for_surface(&pts);
    let mut out = Vec::new();
    for q in 0..200 {
        let query = if q % 4 == 0 {
            Vec3::new(
                rng.range(-5.0, 5.0),
                rng.range(-5.0, 5.0),
                rng.range(-5.0, 5.0),
            )
        } else {
            pts[q]
        };
        let skip = (q % 4 != 0).then_some(q as u32);
        grid.knn(query, 8, skip, &mut out);
        let mut brute: Vec<f32> = pts
            .iter()
            .enumerate()
            .filter(|(i, _)| Some(*i as u32) != skip)
            .map(|(_, p)| p.distance_squared(query))
            .collect();
        brute.sort_by(f32::total_cmp);
        let got: Vec<f32> = out.iter().map(|e| e.0).collect();
        assert_eq!(got, brute[..8].to_vec(), "query {q} at {query}");
    }
    // 30 floaters 0.5..1.5 units off the sphere.
    let n_surface = pts.len();
    for _ in 0..30 {
        let v = Vec3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
        pts.push(v * rng.range(1.5, 2.5));
    }
    let keep = statistical_inliers(&pts, 8, 2.0);
    let floaters_kept = keep[n_surface..].iter().filter(|&&k| k).count();
    let surface_dropped = keep[..n_surface].iter().filter(|&&k| !k).count();
    assert_eq!(floaters_kept, 0, "floaters kept");
    // mean + 2 std of a near-Gaussian spread drops a few percent at most.
    assert!(
        surface_dropped < n_surface / 20,
        "{surface_dropped} surface points dropped"
    );
}

/// Chamfer and F-score on known answers: a set against itself (0 and 1), a
/// set against itself shifted by d (Chamfer d, F-score 1 at tau > d, 0 at
/// tau < d), and an empty prediction (infinite).
#[test]
fn surface_errors_on_known_answers() {
    let mut rng = Rng::new(73);
    let a: Vec<Vec3> = (0..500)
        .map(|_| Vec3::new(rng.range(0.0, 1.0), rng.range(0.0, 1.0), 0.0))
        .collect();
    let same = SurfaceErrors::of(&a, &a, 0.01);
    assert_eq!((same.chamfer, same.fscore), (0.0, 1.0));
    let d = 0.003;
    let b: Vec<Vec3> = a.iter().map(|p| *p + Vec3::new(0.0, 0.0, d)).collect();
    let shifted = SurfaceErrors::of(&b, &a, 0.01);
    assert!((shifted.chamfer - d as f64).abs() < 1e-6, "{shifted:?}");
    assert_eq!(shifted.fscore, 1.0);
    assert_eq!(SurfaceErrors::of(&b, &a, 0.001).fscore, 0.0);
    assert!(SurfaceErrors::of(&[], &a, 0.01).chamfer.is_infinite());
}

/// A mesh written as binary PLY, ASCII PLY and OBJ reads back with the same
/// counts, the same positions (f32 exact in binary, within text rounding
/// otherwise), colours within 8-bit rounding, the same triangles; a point
/// cloud (no faces) likewise.
#[test]
fn ply_and_obj_round_trip() {
    let dir = temp_dir("files");
    let grid = ScalarGrid::from_fn([12; 3], Vec3::splat(-1.0), Vec3::splat(1.0), |p| {
        0.7 - p.length()
    });
    let mut mesh = isosurface(&grid, 0.0);
    mesh.colors = mesh
        .vertices
        .iter()
        .map(|v| (*v * 0.5 + 0.5).clamp(Vec3::ZERO, Vec3::ONE).to_array())
        .collect();
    check_mesh_files(&dir, &mesh, 1.0 / 255.0);
    let cloud: Vec<Vec3> = mesh.vertices.clone();
    let path = dir.join("cloud.ply");
    write_ply(&path, &cloud, &[], &[], PlyFormat::Binary).unwrap();
    let back = read_ply(&path).unwrap();
    assert_eq!(back.vertices, cloud);
    assert!(back.colors.is_empty() && back.triangles.is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Writes `mesh` in all three forms, reads each back and compares.
fn check_mesh_files(dir: &std::path::Path, mesh: &Mesh, color_tol: f32) {
    let bin = dir.join("m.ply");
    let asc = dir.join("m_ascii.ply");
    let obj = dir.join("m.obj");
    write_ply(
        &bin,
        &mesh.vertices,
        &mesh.colors,
        &mesh.triangles,
        PlyFormat::Binary,
    )
    .unwrap();
    write_ply(
        &asc,
        &mesh.vertices,
        &mesh.colors,
        &mesh.triangles,
        PlyFormat::Ascii,
    )
    .unwrap();
    write_obj(&obj, mesh).unwrap();
    let head = std::fs::read(&bin).unwrap();
    assert!(head.starts_with(b"ply\nformat binary_little_endian 1.0\n"));
    for (path, exact) in [(&bin, true), (&asc, false), (&obj, false)] {
        let back = if path.extension().unwrap() == "obj" {
            read_obj(path).unwrap()
        } else {
            read_ply(path).unwrap()
        };
        let what = path.display();
        assert_eq!(back.vertices.len(), mesh.vertices.len(), "{what}: vertices");
        assert_eq!(back.triangles, mesh.triangles, "{what}: triangles");
        assert_eq!(back.colors.len(), mesh.colors.len(), "{what}: colours");
        for (a, b) in back.vertices.iter().zip(&mesh.vertices) {
            // Rust prints the shortest string that parses back to the same f32.
            if exact || a != b {
                assert_eq!(a, b, "{what}: vertex");
            }
        }
        for (a, b) in back.colors.iter().zip(&mesh.colors) {
            for k in 0..3 {
                assert!(
                    (a[k] - b[k]).abs() <= color_tol,
                    "{what}: colour {a:?} vs {b:?}"
                );
            }
        }
    }
}

/// The density-grid positions kernel against its oracle, for lattices whose
/// point counts are not multiples of the workgroup and chunks that start
/// mid-grid. The kernel multiplies the same f32 index by the same f32 step
/// (one correctly rounded multiply on both sides): exact.
#[test]
fn density_grid_kernel_matches_oracle() {
    let ctx = common::context();
    for (res, first, n) in [
        ([2, 2, 2], 0, 8),
        ([37, 5, 11], 0, 2035),
        ([64, 48, 33], 1000, 70_001),
    ] {
        let grid = DensityGrid::new(&ctx, res).unwrap();
        let buf = ctx
            .buffer_from("positions", &vec![f32::NAN; 3 * n as usize])
            .unwrap();
        let mut rec = ctx.recorder();
        grid.record(&mut rec, first, n, &buf).unwrap();
        ctx.submit(rec).unwrap();
        let got: Vec<f32> = ctx.download(&buf).unwrap();
        let want = grid_positions(res, first, n);
        assert_eq!(got, want, "res {res:?} first {first} n {n}");
        let last = &want[want.len() - 3..];
        if first + n == res.iter().product::<u32>() {
            assert_eq!(last, &[1.0, 1.0, 1.0], "the last point is the far corner");
        }
        // Out-of-range chunks are refused.
        let mut rec = ctx.recorder();
        assert!(grid
            .record(&mut rec, res.iter().product::<u32>() - 1, 2, &buf)
            .is_err());
        drop(rec);
        drop((grid, buf));
    }
    assert!(DensityGrid::new(&ctx, [1, 4, 4]).is_err());
    common::finish(ctx);
}

/// End to end on the shared tiny model ([`common::trained_tiny`]: 40 views
/// of 48 px, 300 steps): held-out depth, the point cloud from the training
/// views and the mesh against the true geometry, then the mesh and cloud
/// files read back.
#[test]
fn tiny_scene_geometry_is_accurate() {
    let dir = temp_dir("scene");
    std::fs::create_dir_all(&dir).unwrap();
    let (train, test) = (&common::trained_tiny().train, &common::trained_tiny().test);
    let ctx = common::context();
    let trainer = common::trained_tiny_trainer(&ctx);

    let start = std::time::Instant::now();
    let expected = geometry::depth_errors(&trainer, test, DepthKind::Expected, 0.5).unwrap();
    let median = geometry::depth_errors(&trainer, test, DepthKind::Median, 0.5).unwrap();
    eprintln!("held-out depth: expected {expected:?}\n                median {median:?}");
    // Every other training view: 20 views of 48 px cover the scene.
    let every_other: Vec<usize> = (0..train.frames.len()).step_by(2).collect();
    let cloud = geometry::point_cloud(
        &trainer,
        train,
        &PointOptions {
            views: Some(every_other),
            ..PointOptions::default()
        },
    )
    .unwrap();
    let resolution = 48;
    let mesh = geometry::mesh(
        &ctx,
        &trainer,
        &MeshOptions {
            resolution,
            ..MeshOptions::default()
        },
    )
    .unwrap();
    let scene = Scene::builtin();
    let cameras: Vec<_> = train.frames.iter().map(|f| f.camera).collect();
    let mut rng = Rng::new(74);
    let truth = visible_surface_points(&scene, &cameras, 4000, &mut rng);
    let b = scene.bounds();
    // F-score at 2% of the true surfaces' box diagonal (about 0.057): the
    // pixels of these 48 px views are about 0.07 units wide at the scene, so
    // the 1% used on the 128 px demo (BENCHMARKS.md) is finer than they resolve.
    let tau = 0.02 * (b.max - b.min).length();
    let pts = SurfaceErrors::of(&cloud.positions, &truth, tau);
    let on_mesh = sample_mesh(&mesh, 4000, &mut rng);
    let mes = SurfaceErrors::of(&on_mesh, &truth, tau);
    eprintln!("points: {pts:?}\nmesh: {mes:?}");
    eprintln!(
        "geometry in {:.1} s; {} points, mesh {} vertices {} triangles",
        start.elapsed().as_secs_f64(),
        cloud.positions.len(),
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    assert_eq!(truth.len(), 4000, "visible true surface points");

    // Bounds. Measured at this seed on lavapipe (200 steps): depth RMSE
    // 0.128 (expected) / 0.131 (median), AbsRel 0.021 / 0.020; point cloud
    // Chamfer 0.048, F-score 0.75; mesh Chamfer 0.045, F-score 0.80 (tau
    // 0.057); on the shared 300-step model (2026-12-24) RMSE 0.110 / 0.119,
    // AbsRel 0.018 / 0.017, cloud Chamfer 0.045, F-score 0.79, mesh 0.041,
    // 0.84 (200 and 240 steps agreed within 7%). The bounds leave about
    // 1.5x for run-to-run differences (other devices sum atomics in another
    // order), and still catch real faults: treating the ray distance
    // as z-depth adds 1/cos - 1 to AbsRel (1.9% averaged over a central
    // disc of 16 px radius, 5.7% over the whole 48 px, 0.8 rad view); a surface one lattice step (0.043) off adds about that much
    // to Chamfer; a cloud or mesh with a missing primitive or a shell of
    // floaters loses more than 0.15 of F-score.
    assert!(
        expected.pixels > 3000,
        "too few foreground pixels: {expected:?}"
    );
    assert!(expected.rmse < 0.2, "expected depth RMSE {}", expected.rmse);
    assert!(
        expected.abs_rel < 0.035,
        "expected depth AbsRel {}",
        expected.abs_rel
    );
    assert!(median.rmse < 0.2, "median depth RMSE {}", median.rmse);
    assert!(
        median.abs_rel < 0.035,
        "median depth AbsRel {}",
        median.abs_rel
    );
    assert!(pts.chamfer < 0.075, "point cloud Chamfer {}", pts.chamfer);
    assert!(pts.fscore > 0.6, "point cloud F-score {}", pts.fscore);
    assert!(mes.chamfer < 0.075, "mesh Chamfer {}", mes.chamfer);
    assert!(mes.fscore > 0.6, "mesh F-score {}", mes.fscore);

    // The files read back: counts, and every position within the scene box.
    let out = dir.join("export");
    geometry::write_points(&out.join("points.ply"), &cloud, PlyFormat::Binary).unwrap();
    let back = read_ply(&out.join("points.ply")).unwrap();
    assert_eq!(back.vertices.len(), cloud.positions.len());
    assert_eq!(back.colors.len(), cloud.positions.len());
    let within =
        |p: &Vec3, tol: f32| (p.cmpge(train.aabb.min - tol) & p.cmple(train.aabb.max + tol)).all();
    let inside = |p: &Vec3| within(p, 0.01);
    // Back-projected points of confident pixels lie on or near the true
    // surfaces: a point outside the box would be a floater the filter missed.
    assert!(
        back.vertices.iter().all(inside),
        "a cloud point outside the box"
    );
    check_mesh_files(&out, &mesh, 0.5 / 255.0 + 1e-4);
    // Vertices lie on lattice edges within the box, or on the edges into the
    // one padding layer around it: at most one lattice step outside.
    let step = train.aabb.size().max_element() / (resolution - 1) as f32;
    let mb = read_obj(&out.join("m.obj")).unwrap();
    assert!(
        mb.vertices.iter().all(|p| within(p, step * 1.001)),
        "a mesh vertex beyond the padding layer"
    );
    assert!(
        mb.triangles.len() > 1000,
        "{} triangles",
        mb.triangles.len()
    );
    drop((trainer, mesh));
    common::finish(ctx);
    std::fs::remove_dir_all(&dir).unwrap();
}
