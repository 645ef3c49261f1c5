//! Oracle of `glsl/sh_encode.comp` and `glsl/sh_encode_backward.comp`: real
//! spherical harmonics of unit directions, degrees 1..=4, with tiny-cuda-nn's
//! constants and sign conventions, taking the unit direction itself (no
//! `[0, 1] -> [-1, 1]` remapping). The polynomials are written once here, as
//! they are once in `glsl/common/sh.glsl`, in the same order of operations.

/// Largest supported degree (16 coefficients).
pub const MAX_DEGREE: u32 = 4;

// tiny-cuda-nn's constants (here in the shortest decimal of the same f64),
// rounded to f32 from f64 as the GLSL compiler rounds its literals.
const C0: f32 = 0.282_094_791_773_878_14_f64 as f32; // 1/(2 sqrt(pi))
const C1: f32 = 0.488_602_511_902_919_87_f64 as f32; // sqrt(3)/(2 sqrt(pi))
const C2A: f32 = 1.092_548_430_592_079_2_f64 as f32; // sqrt(15)/(2 sqrt(pi))
const C2B: f32 = 0.946_174_695_757_56_f64 as f32; // 3 sqrt(5)/(4 sqrt(pi))
const C2C: f32 = 0.315_391_565_252_52_f64 as f32; // sqrt(5)/(4 sqrt(pi))
const C2D: f32 = 0.546_274_215_296_039_6_f64 as f32; // sqrt(15)/(4 sqrt(pi))
const C3A: f32 = 0.590_043_589_926_643_5_f64 as f32; // sqrt(70)/(8 sqrt(pi))
const C3B: f32 = 2.890_611_442_640_554_f64 as f32; // sqrt(105)/(2 sqrt(pi))
const C3C: f32 = 0.457_045_799_464_465_7_f64 as f32; // sqrt(42)/(8 sqrt(pi))
const C3D: f32 = 0.373_176_332_590_115_4_f64 as f32; // sqrt(7)/(4 sqrt(pi))
const C3E: f32 = 1.445_305_721_320_277_f64 as f32; // sqrt(105)/(4 sqrt(pi))

/// Coefficients of a degree: `degree * degree`.
pub fn n_coefficients(degree: u32) -> usize {
    (degree * degree) as usize
}

/// The 16 basis functions of degree <= 4 at `(x, y, z)`; index `l*l + l + m`.
pub fn sh_basis(x: f32, y: f32, z: f32) -> [f32; 16] {
    let (xy, xz, yz) = (x * y, x * z, y * z);
    let (x2, y2, z2) = (x * x, y * y, z * z);
    [
        C0,
        -C1 * y,
        C1 * z,
        -C1 * x,
        C2A * xy,
        -C2A * yz,
        C2B * z2 - C2C,
        -C2A * xz,
        C2D * x2 - C2D * y2,
        C3A * y * (-3.0 * x2 + y2),
        C3B * xy * z,
        C3C * y * (1.0 - 5.0 * z2),
        C3D * z * (5.0 * z2 - 3.0),
        C3C * x * (1.0 - 5.0 * z2),
        C3E * z * (x2 - y2),
        C3A * x * (-x2 + 3.0 * y2),
    ]
}

/// Partial derivatives `[d/dx, d/dy, d/dz]` of each basis function, with x, y
/// and z treated as independent variables.
pub fn sh_basis_grad(x: f32, y: f32, z: f32) -> [[f32; 3]; 16] {
    let (xy, xz, yz) = (x * y, x * z, y * z);
    let (x2, y2, z2) = (x * x, y * y, z * z);
    [
        [0.0, 0.0, 0.0],
        [0.0, -C1, 0.0],
        [0.0, 0.0, C1],
        [-C1, 0.0, 0.0],
        [C2A * y, C2A * x, 0.0],
        [0.0, -C2A * z, -C2A * y],
        [0.0, 0.0, 2.0 * C2B * z],
        [-C2A * z, 0.0, -C2A * x],
        [2.0 * C2D * x, -2.0 * C2D * y, 0.0],
        [-6.0 * C3A * xy, 3.0 * C3A * (y2 - x2), 0.0],
        [C3B * yz, C3B * xz, C3B * xy],
        [0.0, C3C * (1.0 - 5.0 * z2), -10.0 * C3C * yz],
        [0.0, 0.0, C3D * (15.0 * z2 - 3.0)],
        [C3C * (1.0 - 5.0 * z2), 0.0, -10.0 * C3C * xz],
        [2.0 * C3E * xz, -2.0 * C3E * yz, C3E * (x2 - y2)],
        [3.0 * C3A * (y2 - x2), 6.0 * C3A * xy, 0.0],
    ]
}

fn check_degree(degree: u32) {
    assert!(
        (1..=MAX_DEGREE).contains(&degree),
        "SH degree {degree} is not in 1..={MAX_DEGREE}"
    );
}

/// Forward: `dirs` [n, 3] f32 unit vectors -> [n, degree^2] f32.
pub fn sh_encode_forward(degree: u32, dirs: &[f32]) -> Vec<f32> {
    check_degree(degree);
    let nc = n_coefficients(degree);
    let n = dirs.len() / 3;
    let mut out = vec![0.0; n * nc];
    for i in 0..n {
        let b = sh_basis(dirs[3 * i], dirs[3 * i + 1], dirs[3 * i + 2]);
        out[i * nc..(i + 1) * nc].copy_from_slice(&b[..nc]);
    }
    out
}

/// Backward: `d_out` [n, degree^2] f32 -> `d_dir` [n, 3] f32,
/// `d_dir[i] = sum_k d_out[i, k] * d SH_k / d(x, y, z)` (k ascending, from 1:
/// coefficient 0 is a constant).
pub fn sh_encode_backward(degree: u32, dirs: &[f32], d_out: &[f32]) -> Vec<f32> {
    check_degree(degree);
    let nc = n_coefficients(degree);
    let n = dirs.len() / 3;
    assert_eq!(d_out.len(), n * nc, "d_out must be [n, degree^2]");
    let mut d_dir = vec![0.0; 3 * n];
    for i in 0..n {
        let g = sh_basis_grad(dirs[3 * i], dirs[3 * i + 1], dirs[3 * i + 2]);
        let (mut dx, mut dy, mut dz) = (0.0f32, 0.0f32, 0.0f32);
        for k in 1..nc {
            let d = d_out[i * nc + k];
            dx += d * g[k][0];
            dy += d * g[k][1];
            dz += d * g[k][2];
        }
        d_dir[3 * i] = dx;
        d_dir[3 * i + 1] = dy;
        d_dir[3 * i + 2] = dz;
    }
    d_dir
}
