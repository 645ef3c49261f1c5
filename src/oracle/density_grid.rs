//! Oracle of `glsl/density_grid.comp`: the lattice points of a density grid,
//! normalised to the scene box.
//!
//! A grid of `res = [rx, ry, rz]` points per axis (each >= 2) spans the box
//! corner to corner: point `(x, y, z)` sits at `(x, y, z) * step` with
//! `step_k = 1 / (res_k - 1)` (one f32, computed once, as the kernel's push
//! constant holds it). Linear index `x + rx (y + ry z)`, x fastest.

/// `1 / (res - 1)` per axis, as the kernel receives it.
pub fn grid_steps(res: [u32; 3]) -> [f32; 3] {
    res.map(|r| 1.0 / (r.max(2) - 1) as f32)
}

/// The `[n, 3]` normalised positions of points `first..first + n`.
pub fn grid_positions(res: [u32; 3], first: u32, n: u32) -> Vec<f32> {
    let step = grid_steps(res);
    let mut out = Vec::with_capacity(3 * n as usize);
    for i in 0..n {
        let idx = first + i;
        let x = idx % res[0];
        let y = (idx / res[0]) % res[1];
        let z = idx / (res[0] * res[1]);
        out.extend_from_slice(&[x as f32 * step[0], y as f32 * step[1], z as f32 * step[2]]);
    }
    out
}
