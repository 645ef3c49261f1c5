//! Oracle of `glsl/elastic_loss.comp` (shared math in
//! `glsl/common/sym3_eigen.glsl` and `glsl/common/geman_mcclure.glsl`):
//! Nerfies' elastic regulariser (Park et al. 2021, "Nerfies: Deformable
//! Neural Radiance Fields", section 3.3, eq. 9-10), on finite-difference
//! Jacobians of the warp.
//!
//! # Probes and the Jacobian
//! Probe `j` is four warped points at rows `first + 4 j ..`: `w0..w3`, the
//! warps of `x, x + h e_x, x + h e_y, x + h e_z` (box units; see
//! [`super::deform_probe`], which lays them out). The forward-difference
//! Jacobian is `J[:, k] = (w_{k+1} - w0) / h`: first order in `h` (its
//! error is `h/2` times the warp's second derivative), a choice the issue
//! allows; the analytic Jacobian would need the deformation MLP's
//! input gradient three times over.
//!
//! # The residual
//! `r^2 = sum_i (log sigma_i)^2` over J's singular values, computed from
//! the eigenvalues `lambda_i = sigma_i^2` of the symmetric `S = J^T J`:
//! `r^2 = 1/4 sum_i (log lambda_i)^2`, each `lambda_i` clamped below at
//! [`ELASTIC_LAMBDA_FLOOR`]. Its gradient: `r^2 = F(S) = sum_i f(lambda_i)`
//! with `f(l) = log^2(l) / 4` is a spectral function of `S`, whose gradient
//! is `V diag(f'(lambda_i)) V^T` (Lewis 1996; well defined with repeated
//! eigenvalues, where `V` is not unique but the product is), `f'(l) =
//! log(l) / (2 l)`. With `dS = dJ^T J + J^T dJ` and `F'` symmetric,
//! `dF = tr(F' dS) = 2 tr(F' J^T dJ)`, so
//! `d r^2 / d J = 2 J F' = J M`, `M = V diag(log lambda_i / lambda_i) V^T`,
//! with 0 in place of `log lambda_i / lambda_i` for a clamped eigenvalue
//! (the clamp's derivative). `tests/suite/elastic_loss.rs` checks it against
//! central differences.
//!
//! The floor, `lambda >= 1e-6` (singular values `>= 1e-3`), sits above
//! f32's noise in `J^T J`'s eigenvalues (about `1e-7 |S|` for `|J|` of
//! order 1), so the kernel's clamp falls where the oracle's does. Nerfies
//! clamps `sigma` at `1e-6` in f32 with an exact SVD; below `sigma = 1e-3`
//! the Geman-McClure loss has long saturated (`r^2 / c^2 > 5e4` at `c =
//! 0.03`), so only the vanishing gradient differs.
//!
//! # The loss
//! `loss = weight c^2 rho(r^2)`, `rho(r^2) = 2 (r^2 / c^2) / (r^2 / c^2 +
//! 4)` ([`geman_mcclure`]): Barron's general loss at `alpha = -2`, scale
//! `c` (Nerfies: [`NERFIES_ELASTIC_SCALE`]). For small residuals it is
//! `weight r^2 / 2`. Nerfies' code multiplies `rho` by `c` instead of
//! `c^2` (`scale * general_loss_with_squared_residual(...)` in its
//! `train.py`): its `elastic_loss_weight` `lambda` is `weight = lambda / c`
//! here.
//!
//! # The gradient to the warped points
//! `G = d loss / d J = (d loss / d r^2) J M`, `d loss / d r^2 = 8 weight /
//! (r^2 / c^2 + 4)^2`; then `d w_{k+1} = G[:, k] / h` and `d w0 = -sum_k
//! G[:, k] / h`.
//!
//! # The eigen-decomposition
//! Cyclic Jacobi rotations on `S` ([`sym3_eigen`], Numerical Recipes 3rd
//! ed. section 11.1), [`JACOBI_SWEEPS`] sweeps of the pairs `(0,1), (0,2),
//! (1,2)` with no convergence test (straight-line code on the device).
//! Jacobi converges quadratically; after 5 sweeps the off-diagonal part of
//! the rotated matrix is below `1e-15 |S|` in f64 on every test matrix
//! (near-identity, strongly deformed, repeated and near-singular spectra:
//! `tests/suite/elastic_loss.rs`), so in the kernel's f32 the error is f32
//! rounding. This oracle runs the same algorithm in f64.

/// The floor on `J^T J`'s eigenvalues (`ELASTIC_LAMBDA_FLOOR` in
/// `glsl/elastic_loss.comp`).
pub const ELASTIC_LAMBDA_FLOOR: f64 = 1e-6;

/// Sweeps of the Jacobi eigen-decomposition (`JACOBI_SWEEPS` in
/// `glsl/common/sym3_eigen.glsl`).
pub const JACOBI_SWEEPS: usize = 5;

/// Nerfies' Geman-McClure scale for the elastic loss (`scale=0.03` in
/// `compute_elastic_loss`, Nerfies' `train.py`).
pub const NERFIES_ELASTIC_SCALE: f32 = 0.03;

type M3 = [[f64; 3]; 3];

/// Barron's general loss at `alpha = -2` (Geman-McClure), scaled as here:
/// `(weight c^2 rho(r2), d / d r2)` with `rho = 2 (r2 / c^2) / (r2 / c^2 +
/// 4)`.
pub fn geman_mcclure(r2: f64, c: f64, weight: f64) -> (f64, f64) {
    let y = r2 / (c * c);
    let d = y + 4.0;
    (weight * c * c * 2.0 * y / d, 8.0 * weight / (d * d))
}

/// One Jacobi rotation of the pair `(p, q)`: zeroes `a[p][q]` and updates
/// the eigenvector columns `p`, `q` of `v`.
fn jacobi_rotate(a: &mut M3, v: &mut M3, p: usize, q: usize) {
    let apq = a[p][q];
    if apq == 0.0 {
        return;
    }
    let r = 3 - p - q;
    let tau = (a[q][q] - a[p][p]) / (2.0 * apq);
    let t = if tau >= 0.0 { 1.0 } else { -1.0 } / (tau.abs() + (1.0 + tau * tau).sqrt());
    let c = 1.0 / (1.0 + t * t).sqrt();
    let s = t * c;
    a[p][p] -= t * apq;
    a[q][q] += t * apq;
    a[p][q] = 0.0;
    a[q][p] = 0.0;
    let (rp, rq) = (a[r][p], a[r][q]);
    a[r][p] = c * rp - s * rq;
    a[p][r] = a[r][p];
    a[r][q] = s * rp + c * rq;
    a[q][r] = a[r][q];
    for row in v.iter_mut() {
        let (vp, vq) = (row[p], row[q]);
        row[p] = c * vp - s * vq;
        row[q] = s * vp + c * vq;
    }
}

/// The eigen-decomposition of the symmetric `a` by `sweeps` cyclic Jacobi
/// sweeps: `(lambda, V, rotated)`, `V`'s columns the eigenvectors in the
/// order of `lambda`, `rotated` the final `V^T a V` (diagonal up to the
/// remaining off-diagonal part).
pub fn sym3_eigen(a: M3, sweeps: usize) -> ([f64; 3], M3, M3) {
    let mut a = a;
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..sweeps {
        jacobi_rotate(&mut a, &mut v, 0, 1);
        jacobi_rotate(&mut a, &mut v, 0, 2);
        jacobi_rotate(&mut a, &mut v, 1, 2);
    }
    ([a[0][0], a[1][1], a[2][2]], v, a)
}

/// `r^2 = 1/4 sum_i log^2 lambda_i(J^T J)` (clamped eigenvalues) and its
/// gradient `d r^2 / d J = J M`. `j` is row-major (`j[i][k]`: component
/// `i` of column `k`).
pub fn elastic_residual(j: M3) -> (f64, M3) {
    let mut s = [[0.0; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            s[a][b] = (0..3).map(|i| j[i][a] * j[i][b]).sum();
        }
    }
    let (lambda, v, _) = sym3_eigen(s, JACOBI_SWEEPS);
    let mut r2 = 0.0;
    let mut m_diag = [0.0; 3];
    for (md, &l) in m_diag.iter_mut().zip(&lambda) {
        let lc = l.max(ELASTIC_LAMBDA_FLOOR);
        r2 += 0.25 * lc.ln().powi(2);
        *md = if l >= ELASTIC_LAMBDA_FLOOR {
            lc.ln() / lc
        } else {
            0.0
        };
    }
    let mut m = [[0.0; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            m[a][b] = (0..3).map(|i| v[a][i] * m_diag[i] * v[b][i]).sum();
        }
    }
    let mut grad = [[0.0; 3]; 3];
    for i in 0..3 {
        for k in 0..3 {
            grad[i][k] = (0..3).map(|a| j[i][a] * m[a][k]).sum();
        }
    }
    (r2, grad)
}

/// One probe: the loss and its gradient with respect to the four warped
/// points `w[0..4]`.
pub fn elastic_probe(w: [[f64; 3]; 4], h: f64, c: f64, weight: f64) -> (f64, [[f64; 3]; 4]) {
    let mut j = [[0.0; 3]; 3];
    for i in 0..3 {
        for k in 0..3 {
            j[i][k] = (w[k + 1][i] - w[0][i]) / h;
        }
    }
    let (r2, d_j) = elastic_residual(j);
    let (loss, d_r2) = geman_mcclure(r2, c, weight);
    let mut d_w = [[0.0; 3]; 4];
    for i in 0..3 {
        for k in 0..3 {
            let g = d_r2 * d_j[i][k] / h;
            d_w[k + 1][i] = g;
            d_w[0][i] -= g;
        }
    }
    (loss, d_w)
}

/// Why the arguments cannot make a loss, if they cannot.
pub fn check_elastic_args(h: f32, c: f32, weight: f32) -> Result<(), String> {
    if !(h.is_finite() && h > 0.0) {
        return Err(format!(
            "elastic_loss: step h = {h}, must be positive and finite"
        ));
    }
    if !(c.is_finite() && c > 0.0) {
        return Err(format!(
            "elastic_loss: scale c = {c}, must be positive and finite"
        ));
    }
    if !weight.is_finite() {
        return Err(format!("elastic_loss: weight {weight} is not finite"));
    }
    Ok(())
}

/// The `m` probes at rows `[first, first + 4 m)` of `warped` (`[rows, 3]`):
/// returns the per-probe loss `[m]` and writes `d_warped` (`[rows, 3]`)
/// at the same rows only.
pub fn elastic_loss(
    warped: &[f32],
    first: usize,
    m: usize,
    (h, c, weight): (f32, f32, f32),
    d_warped: &mut [f32],
) -> Vec<f32> {
    let mut loss = Vec::with_capacity(m);
    for p in 0..m {
        let base = first + 4 * p;
        let mut w = [[0.0; 3]; 4];
        for (k, wk) in w.iter_mut().enumerate() {
            for (i, wki) in wk.iter_mut().enumerate() {
                *wki = warped[3 * (base + k) + i] as f64;
            }
        }
        let (l, d_w) = elastic_probe(w, h as f64, c as f64, weight as f64);
        loss.push(l as f32);
        for (k, dk) in d_w.iter().enumerate() {
            for (i, &d) in dk.iter().enumerate() {
                d_warped[3 * (base + k) + i] = d as f32;
            }
        }
    }
    loss
}
