//! Oracle of `glsl/se3_warp.comp` and `glsl/se3_warp_backward.comp` (shared
//! math in `glsl/common/se3.glsl`): the deformation field's output applied
//! to a point, as Nerfies does (Park et al. 2021, "Nerfies: Deformable
//! Neural Radiance Fields", section 3.2), or its translation ablation.
//!
//! # The SE(3) field
//! Each point's row of the deformation MLP's output holds `r = params[0..3]`
//! and `v = params[3..6]` (further columns are ignored). With `theta = |r|`,
//! `s = theta^2` and `[r]x` the cross-product matrix,
//!
//! - `A = sin(theta) / theta`, `B = (1 - cos(theta)) / theta^2`,
//!   `C = (theta - sin(theta)) / theta^3`;
//! - `R = I + A [r]x + B [r]x^2` (Rodrigues' formula, Nerfies' eq. 5 with
//!   the unit axis `w = r / theta`: `I + sin(theta) [w]x + (1 - cos(theta))
//!   [w]x^2`);
//! - `p = v + B [r]x v + C [r]x^2 v`: Nerfies' eq. 6, `p = G(theta) v_s`
//!   with `G(theta) = I theta + (1 - cos(theta)) [w]x + (theta -
//!   sin(theta)) [w]x^2` and the screw's translation part `v_s = v / theta`
//!   (the network's `v` is `theta v_s`, as in Nerfies' `exp_se3`, which
//!   divides both halves of the screw by `theta`). The `theta`s cancel:
//!   `G(theta) v / theta = v + (1 - cos) / theta^2 [r]x v + (theta - sin) /
//!   theta^3 [r]x^2 v`, finite at `theta = 0`, where the warp is `x + v`.
//!
//! The warp acts on the point centred on the box, `u = x - 0.5` (box units,
//! `x` in `[0, 1]^3`; a rotation turns about the box's centre):
//! `x' = R u + p + 0.5`.
//!
//! # The translation field
//! `x' = x + params[0..3]`.
//!
//! # Coefficients near `theta = 0`
//! The kernel (f32) evaluates `A`, `B`, `C` and their derivatives with
//! respect to `s` by their Taylor polynomials below `s = 0.25` (`theta <
//! 0.5`; truncation at most `1.1e-8` relative there, see `se3.glsl`), and
//! by closed forms without cancellation in the values above. This oracle
//! computes in f64, with the same polynomials below [`ORACLE_TAYLOR_S`]
//! (`theta < 0.1`: the first omitted terms are then at most `3e-14`
//! relative, and the closed forms' cancellation above it costs at most
//! `~1e-13` relative), so it is the reference for the f32 kernel and
//! accurate enough for finite differences.
//!
//! # Gradient
//! With `g = d_warped` and `A', B', C'` the derivatives with respect to `s`
//! (`A' = (C - B) / 2`, `B' = (A - 2 B) / (2 s)`, `C' = (B - 3 C) / (2 s)`):
//!
//! - `d_v = g - B (r x g) + C r x (r x g)` (`[r]x^T = -[r]x`);
//! - `d_r = 2 r (A' g.(r x u) + B' (g.[r]x^2 u + g.(r x v)) + C' g.[r]x^2 v) +
//!   A (u x g) + B (g (r.u) + u (g.r) - 2 r (g.u)) + B (v x g) +
//!   C (g (r.v) + v (g.r) - 2 r (g.v))`,
//!
//! from `g.[r]x^2 w = (g.r)(r.w) - s (g.w)`. Translation: `d_t = g`.
//! `tests/se3_warp.rs` checks both against central differences.

/// Below this `s = theta^2` the oracle uses the Taylor polynomials.
pub const ORACLE_TAYLOR_S: f64 = 1e-2;

/// Below this `s = theta^2` the kernel uses the Taylor polynomials
/// (`SE3_TAYLOR_S` in `glsl/common/se3.glsl`).
pub const KERNEL_TAYLOR_S: f32 = 0.25;

/// Which field the deformation MLP's output is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum WarpMode {
    /// Nerfies' SE(3) field: `r` (axis times angle) in columns 0..3, `v` in
    /// 3..6.
    Se3,
    /// The translation ablation: `t` in columns 0..3.
    Translation,
}

impl WarpMode {
    /// The columns of a params row the warp reads (6 or 3): the least
    /// `stride`.
    pub fn n_params(self) -> u32 {
        match self {
            WarpMode::Se3 => 6,
            WarpMode::Translation => 3,
        }
    }

    /// Why `stride` cannot hold a params row of this mode, if it cannot.
    pub fn check_stride(self, stride: u32) -> Result<(), String> {
        if stride < self.n_params() {
            return Err(format!(
                "se3_warp: params rows of {stride} columns; the {self:?} field needs at least {}",
                self.n_params()
            ));
        }
        Ok(())
    }
}

/// `A, B, C` and their derivatives with respect to `s = theta^2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Se3Coefficients {
    /// `sin(theta) / theta`.
    pub a: f64,
    /// `(1 - cos(theta)) / theta^2`.
    pub b: f64,
    /// `(theta - sin(theta)) / theta^3`.
    pub c: f64,
    /// `dA / ds`.
    pub da: f64,
    /// `dB / ds`.
    pub db: f64,
    /// `dC / ds`.
    pub dc: f64,
}

/// The coefficients at `s = theta^2` (Taylor below [`ORACLE_TAYLOR_S`]).
pub fn se3_coefficients(s: f64) -> Se3Coefficients {
    if s < ORACLE_TAYLOR_S {
        let poly = |c: [f64; 4]| c[0] + s * (c[1] + s * (c[2] + s * c[3]));
        return Se3Coefficients {
            a: poly([1.0, -1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0]),
            b: poly([0.5, -1.0 / 24.0, 1.0 / 720.0, -1.0 / 40320.0]),
            c: poly([1.0 / 6.0, -1.0 / 120.0, 1.0 / 5040.0, -1.0 / 362880.0]),
            da: poly([-1.0 / 6.0, 1.0 / 60.0, -1.0 / 1680.0, 1.0 / 90720.0]),
            db: poly([-1.0 / 24.0, 1.0 / 360.0, -1.0 / 13440.0, 1.0 / 907200.0]),
            dc: poly([-1.0 / 120.0, 1.0 / 2520.0, -1.0 / 120960.0, 1.0 / 9979200.0]),
        };
    }
    let theta = s.sqrt();
    let a = theta.sin() / theta;
    let sh = (0.5 * theta).sin();
    let b = 2.0 * sh * sh / s;
    let c = (1.0 - a) / s;
    Se3Coefficients {
        a,
        b,
        c,
        da: 0.5 * (c - b),
        db: (a - 2.0 * b) / (2.0 * s),
        dc: (b - 3.0 * c) / (2.0 * s),
    }
}

/// A 3-vector in f64.
pub type V3 = [f64; 3];

/// `a x b`.
pub fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// `a . b`.
pub fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `sum_k w_k v_k` over (weight, vector) pairs.
fn combine<const N: usize>(terms: [(f64, V3); N]) -> V3 {
    let mut out = [0.0; 3];
    for (w, v) in terms {
        for (o, x) in out.iter_mut().zip(v) {
            *o += w * x;
        }
    }
    out
}

/// The exponential map of the screw `(r, v)`: `(R, p)`, `R` row-major.
pub fn se3_exp(r: V3, v: V3) -> ([V3; 3], V3) {
    let k = se3_coefficients(dot(r, r));
    let mut rot = [[0.0; 3]; 3];
    for j in 0..3 {
        let mut e = [0.0; 3];
        e[j] = 1.0;
        // Column j of R is R e_j.
        let col = combine([(1.0, e), (k.a, cross(r, e)), (k.b, cross(r, cross(r, e)))]);
        for (row, c) in rot.iter_mut().zip(col) {
            row[j] = c;
        }
    }
    let rv = cross(r, v);
    let p = combine([(1.0, v), (k.b, rv), (k.c, cross(r, rv))]);
    (rot, p)
}

/// `R u + p` for the screw `(r, v)`.
pub fn se3_apply(r: V3, v: V3, u: V3) -> V3 {
    let k = se3_coefficients(dot(r, r));
    let (ru, rv) = (cross(r, u), cross(r, v));
    combine([
        (1.0, u),
        (k.a, ru),
        (k.b, cross(r, ru)),
        (1.0, v),
        (k.b, rv),
        (k.c, cross(r, rv)),
    ])
}

/// The gradient of `g . se3_apply(r, v, u)`: `(d_r, d_v)`.
pub fn se3_apply_backward(r: V3, v: V3, u: V3, g: V3) -> (V3, V3) {
    let s = dot(r, r);
    let k = se3_coefficients(s);
    let (ru, rv, rg) = (cross(r, u), cross(r, v), cross(r, g));
    let d_v = combine([(1.0, g), (-k.b, rg), (k.c, cross(r, rg))]);
    let (gr, gu, gv) = (dot(g, r), dot(g, u), dot(g, v));
    let (r_u, r_v) = (dot(r, u), dot(r, v));
    let g_rru = gr * r_u - s * gu;
    let g_rrv = gr * r_v - s * gv;
    let chain = k.da * dot(g, ru) + k.db * (g_rru + dot(g, rv)) + k.dc * g_rrv;
    let d_r = combine([
        (2.0 * chain - 2.0 * k.b * gu - 2.0 * k.c * gv, r),
        (k.a, cross(u, g)),
        (k.b * r_u + k.c * r_v, g),
        (k.b * gr, u),
        (k.b, cross(v, g)),
        (k.c * gr, v),
    ]);
    (d_r, d_v)
}

fn row3(buf: &[f32], i: usize) -> V3 {
    [
        buf[3 * i] as f64,
        buf[3 * i + 1] as f64,
        buf[3 * i + 2] as f64,
    ]
}

fn params3(params: &[f32], i: usize, stride: usize, col: usize) -> V3 {
    let o = i * stride + col;
    [params[o] as f64, params[o + 1] as f64, params[o + 2] as f64]
}

/// Forward over `n = positions.len() / 3` points: `warped [n, 3]`.
/// `params`: `[n, stride]` f32 rows.
pub fn se3_warp_forward(
    mode: WarpMode,
    positions: &[f32],
    params: &[f32],
    stride: usize,
) -> Vec<f32> {
    let n = positions.len() / 3;
    let mut out = Vec::with_capacity(3 * n);
    for i in 0..n {
        let x = row3(positions, i);
        let a = params3(params, i, stride, 0);
        let y = match mode {
            WarpMode::Se3 => {
                let u = x.map(|c| c - 0.5);
                se3_apply(a, params3(params, i, stride, 3), u).map(|c| c + 0.5)
            }
            WarpMode::Translation => [x[0] + a[0], x[1] + a[1], x[2] + a[2]],
        };
        out.extend(y.iter().map(|&c| c as f32));
    }
    out
}

/// Backward: `d_params [n, stride]` from `d_warped [n, 3]` (columns past
/// [`WarpMode::n_params`] are zero).
pub fn se3_warp_backward(
    mode: WarpMode,
    positions: &[f32],
    params: &[f32],
    stride: usize,
    d_warped: &[f32],
) -> Vec<f32> {
    let n = positions.len() / 3;
    let mut out = vec![0.0f32; n * stride];
    for i in 0..n {
        let g = row3(d_warped, i);
        let row = &mut out[i * stride..(i + 1) * stride];
        match mode {
            WarpMode::Se3 => {
                let u = row3(positions, i).map(|c| c - 0.5);
                let r = params3(params, i, stride, 0);
                let v = params3(params, i, stride, 3);
                let (d_r, d_v) = se3_apply_backward(r, v, u, g);
                for k in 0..3 {
                    row[k] = d_r[k] as f32;
                    row[3 + k] = d_v[k] as f32;
                }
            }
            WarpMode::Translation => {
                for k in 0..3 {
                    row[k] = g[k] as f32;
                }
            }
        }
    }
    out
}
