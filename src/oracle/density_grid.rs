//! Oracle of `glsl/density_grid.comp`: the lattice points of a density grid,
//! normalised to the scene box.
//!
//! A grid of `res = [rx, ry, rz]` points per axis (each >= 2) spans the box
//! corner to corner: point `(x, y, z)` sits at `origin + (x, y, z) * step *
//! span` with `step_k = 1 / (res_k - 1)` (one f32, computed once, as the
//! kernel's push constant holds it), where `origin` and `span` place the
//! scene box in the field's cube ([`GridPlacement`]). Linear index
//! `x + rx (y + ry z)`, x fastest.

/// Where the scene box lies in the field's `[0, 1]^3`: from `origin`, `span`
/// long per axis (`(0, 1)` when the field spans just the box).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridPlacement {
    /// The box's minimum corner in field coordinates.
    pub origin: [f32; 3],
    /// The box's size in field coordinates.
    pub span: [f32; 3],
}

impl GridPlacement {
    /// The whole cube.
    pub const WHOLE: GridPlacement = GridPlacement {
        origin: [0.0; 3],
        span: [1.0; 3],
    };

    /// The scene box of a field spanning `cascades` cascades about it
    /// (`2^(cascades - 1)` boxes across).
    pub fn inner_cascade(cascades: u32) -> Self {
        let s = 1.0 / (1u32 << (cascades.clamp(1, 8) - 1)) as f32;
        GridPlacement {
            origin: [0.5 - 0.5 * s; 3],
            span: [s; 3],
        }
    }
}

/// `1 / (res - 1)` per axis, as the kernel receives it.
pub fn grid_steps(res: [u32; 3]) -> [f32; 3] {
    res.map(|r| 1.0 / (r.max(2) - 1) as f32)
}

/// The `[n, 3]` positions of points `first..first + n`, over the whole cube.
pub fn grid_positions(res: [u32; 3], first: u32, n: u32) -> Vec<f32> {
    grid_positions_in(res, GridPlacement::WHOLE, first, n)
}

/// The `[n, 3]` positions of points `first..first + n` of a grid over the box
/// `place` puts in the field's cube.
pub fn grid_positions_in(res: [u32; 3], place: GridPlacement, first: u32, n: u32) -> Vec<f32> {
    let step = grid_steps(res);
    let (o, s) = (place.origin, place.span);
    let mut out = Vec::with_capacity(3 * n as usize);
    for i in 0..n {
        let idx = first + i;
        let x = idx % res[0];
        let y = (idx / res[0]) % res[1];
        let z = idx / (res[0] * res[1]);
        out.extend_from_slice(&[
            o[0] + x as f32 * step[0] * s[0],
            o[1] + y as f32 * step[1] * s[1],
            o[2] + z as f32 * step[2] * s[2],
        ]);
    }
    out
}
