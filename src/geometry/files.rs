//! Point cloud and mesh files: PLY (binary little-endian or ASCII) and OBJ,
//! written atomically; and readers for what these writers produce (vertex
//! `x y z` float, optional `red green blue` uchar, faces as a `uchar` count
//! plus `int` indices), so that tests can check a file round trip.

use std::fmt::Write as _;
use std::path::Path;

use glam::Vec3;

use crate::error::{Error, Result};
use crate::geometry::marching::Mesh;
use crate::io::write_atomic;

/// PLY encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyFormat {
    /// `binary_little_endian 1.0` (compact; the default).
    Binary,
    /// `ascii 1.0` (readable).
    Ascii,
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Writes vertices (with colours when `colors` is non-empty: one per vertex)
/// and triangles (none for a point cloud) as PLY.
pub fn write_ply(
    path: &Path,
    vertices: &[Vec3],
    colors: &[[f32; 3]],
    triangles: &[[u32; 3]],
    format: PlyFormat,
) -> Result<()> {
    if !colors.is_empty() && colors.len() != vertices.len() {
        return Err(Error::Invalid(format!(
            "{}: {} colours for {} vertices",
            path.display(),
            colors.len(),
            vertices.len()
        )));
    }
    let mut header = String::from("ply\n");
    header.push_str(match format {
        PlyFormat::Binary => "format binary_little_endian 1.0\n",
        PlyFormat::Ascii => "format ascii 1.0\n",
    });
    header.push_str("comment written by vknerf\n");
    let _ = writeln!(header, "element vertex {}", vertices.len());
    header.push_str("property float x\nproperty float y\nproperty float z\n");
    if !colors.is_empty() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    if !triangles.is_empty() {
        let _ = writeln!(header, "element face {}", triangles.len());
        header.push_str("property list uchar int vertex_indices\n");
    }
    header.push_str("end_header\n");
    let mut bytes = header.into_bytes();
    match format {
        PlyFormat::Binary => {
            bytes.reserve(vertices.len() * 15 + triangles.len() * 13);
            for (i, v) in vertices.iter().enumerate() {
                for c in v.to_array() {
                    bytes.extend_from_slice(&c.to_le_bytes());
                }
                if let Some(c) = colors.get(i) {
                    bytes.extend(c.map(to_u8));
                }
            }
            for t in triangles {
                bytes.push(3);
                for &i in t {
                    bytes.extend_from_slice(&(i as i32).to_le_bytes());
                }
            }
        }
        PlyFormat::Ascii => {
            let mut text = String::with_capacity(vertices.len() * 40);
            for (i, v) in vertices.iter().enumerate() {
                let _ = write!(text, "{} {} {}", v.x, v.y, v.z);
                if let Some(c) = colors.get(i) {
                    let [r, g, b] = c.map(to_u8);
                    let _ = write!(text, " {r} {g} {b}");
                }
                text.push('\n');
            }
            for t in triangles {
                let _ = writeln!(text, "3 {} {} {}", t[0], t[1], t[2]);
            }
            bytes.extend_from_slice(text.as_bytes());
        }
    }
    write_atomic(path, &bytes)
}

/// Writes a mesh as Wavefront OBJ: `v x y z [r g b]` (colour as the common
/// per-vertex extension, MeshLab and Blender read it) and 1-based `f`.
pub fn write_obj(path: &Path, mesh: &Mesh) -> Result<()> {
    let mut text = String::with_capacity(mesh.vertices.len() * 48 + mesh.triangles.len() * 24);
    text.push_str("# written by vknerf\n");
    for (i, v) in mesh.vertices.iter().enumerate() {
        let _ = write!(text, "v {} {} {}", v.x, v.y, v.z);
        if let Some(c) = mesh.colors.get(i) {
            let _ = write!(text, " {:.4} {:.4} {:.4}", c[0], c[1], c[2]);
        }
        text.push('\n');
    }
    for t in &mesh.triangles {
        let _ = writeln!(text, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    write_atomic(path, text.as_bytes())
}

/// What [`read_ply`] and [`read_obj`] return.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReadMesh {
    /// Vertex positions.
    pub vertices: Vec<Vec3>,
    /// Vertex colours in `[0, 1]` (empty when the file has none).
    pub colors: Vec<[f32; 3]>,
    /// Triangles (empty for a point cloud).
    pub triangles: Vec<[u32; 3]>,
}

fn bad(path: &Path, what: &str) -> Error {
    Error::Invalid(format!("{}: {what}", path.display()))
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a PLY file of the layout [`write_ply`] writes (either encoding).
pub fn read_ply(path: &Path) -> Result<ReadMesh> {
    let bytes = read_bytes(path)?;
    let end = b"end_header\n";
    let at = bytes
        .windows(end.len())
        .position(|w| w == end)
        .ok_or_else(|| bad(path, "no end_header line"))?;
    let header = std::str::from_utf8(&bytes[..at]).map_err(|_| bad(path, "header is not text"))?;
    let body = &bytes[at + end.len()..];
    let mut lines = header.lines();
    if lines.next() != Some("ply") {
        return Err(bad(path, "does not start with 'ply'"));
    }
    let (mut binary, mut n_vertices, mut n_faces, mut has_color) = (None, 0usize, 0usize, false);
    let mut props = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "binary_little_endian", _] => binary = Some(true),
            ["format", "ascii", _] => binary = Some(false),
            ["format", other, ..] => {
                return Err(bad(path, &format!("format '{other}' is not supported")))
            }
            ["element", "vertex", n] => {
                n_vertices = n.parse().map_err(|_| bad(path, "element vertex count"))?
            }
            ["element", "face", n] => {
                n_faces = n.parse().map_err(|_| bad(path, "element face count"))?
            }
            ["property", "uchar", "red"] => has_color = true,
            ["property", ..] => props.push(line.to_string()),
            _ => {}
        }
    }
    let binary = binary.ok_or_else(|| bad(path, "no format line"))?;
    let mut out = ReadMesh::default();
    if binary {
        let stride = 12 + if has_color { 3 } else { 0 };
        let need = n_vertices * stride + n_faces * 13;
        if body.len() != need {
            return Err(bad(
                path,
                &format!("body holds {} bytes, the header implies {need}", body.len()),
            ));
        }
        let f = |o: usize| f32::from_le_bytes([body[o], body[o + 1], body[o + 2], body[o + 3]]);
        for i in 0..n_vertices {
            let o = i * stride;
            out.vertices.push(Vec3::new(f(o), f(o + 4), f(o + 8)));
            if has_color {
                out.colors
                    .push([0, 1, 2].map(|k| body[o + 12 + k] as f32 / 255.0));
            }
        }
        let faces = &body[n_vertices * stride..];
        for i in 0..n_faces {
            let o = i * 13;
            if faces[o] != 3 {
                return Err(bad(path, &format!("face {i} is not a triangle")));
            }
            let idx = |k: usize| {
                let p = o + 1 + 4 * k;
                i32::from_le_bytes([faces[p], faces[p + 1], faces[p + 2], faces[p + 3]])
            };
            out.triangles.push([0, 1, 2].map(|k| idx(k) as u32));
        }
    } else {
        let text = std::str::from_utf8(body).map_err(|_| bad(path, "ASCII body is not text"))?;
        let mut rows = text.lines();
        for i in 0..n_vertices {
            let v: Vec<f32> = parse_row(path, rows.next(), "vertex", i)?;
            let want = if has_color { 6 } else { 3 };
            if v.len() != want {
                return Err(bad(
                    path,
                    &format!("vertex {i}: {} values, want {want}", v.len()),
                ));
            }
            out.vertices.push(Vec3::new(v[0], v[1], v[2]));
            if has_color {
                out.colors.push([v[3] / 255.0, v[4] / 255.0, v[5] / 255.0]);
            }
        }
        for i in 0..n_faces {
            let v: Vec<u32> = parse_row(path, rows.next(), "face", i)?;
            if v.len() != 4 || v[0] != 3 {
                return Err(bad(path, &format!("face {i} is not a triangle")));
            }
            out.triangles.push([v[1], v[2], v[3]]);
        }
    }
    check_indices(path, &out)?;
    Ok(out)
}

/// Reads an OBJ file of the layout [`write_obj`] writes (`v` with optional
/// colour, triangular `f` with plain 1-based indices).
pub fn read_obj(path: &Path) -> Result<ReadMesh> {
    let bytes = read_bytes(path)?;
    let text = std::str::from_utf8(&bytes).map_err(|_| bad(path, "not text"))?;
    let mut out = ReadMesh::default();
    for (n, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => {
                let v: Vec<f32> = words
                    .map(|w| w.parse::<f32>())
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|_| bad(path, &format!("line {}: bad vertex", n + 1)))?;
                if v.len() != 3 && v.len() != 6 {
                    return Err(bad(
                        path,
                        &format!("line {}: vertex of {} values", n + 1, v.len()),
                    ));
                }
                out.vertices.push(Vec3::new(v[0], v[1], v[2]));
                if v.len() == 6 {
                    out.colors.push([v[3], v[4], v[5]]);
                }
            }
            Some("f") => {
                let f: Vec<u32> = words
                    .map(|w| w.split('/').next().unwrap_or("").parse::<u32>())
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|_| bad(path, &format!("line {}: bad face", n + 1)))?;
                if f.len() != 3 || f.contains(&0) {
                    return Err(bad(
                        path,
                        &format!("line {}: not a 1-based triangle", n + 1),
                    ));
                }
                out.triangles.push([f[0] - 1, f[1] - 1, f[2] - 1]);
            }
            _ => {}
        }
    }
    if !out.colors.is_empty() && out.colors.len() != out.vertices.len() {
        return Err(bad(path, "some vertices have colours, some not"));
    }
    check_indices(path, &out)?;
    Ok(out)
}

/// The numbers of one ASCII row (`what` `i` names it in errors).
fn parse_row<T: std::str::FromStr>(
    path: &Path,
    row: Option<&str>,
    what: &str,
    i: usize,
) -> Result<Vec<T>> {
    let row = row.ok_or_else(|| bad(path, &format!("{what} {i} missing")))?;
    row.split_whitespace()
        .map(|w| w.parse::<T>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad(path, &format!("{what} {i}: not numbers")))
}

fn check_indices(path: &Path, m: &ReadMesh) -> Result<()> {
    let n = m.vertices.len() as u32;
    match m.triangles.iter().position(|t| t.iter().any(|&i| i >= n)) {
        Some(i) => Err(bad(
            path,
            &format!("face {i} indexes beyond the {n} vertices"),
        )),
        None => Ok(()),
    }
}
