//! Oracle of `glsl/occupancy_sample.comp`, `glsl/occupancy_update.comp` and
//! `glsl/occupancy_bitfield.comp`: Instant-NGP's cascaded occupancy grid.
//!
//! # Layout
//! A grid of `C` cascades of `res^3` cells (`res` a power of two, 128 by
//! default). Cascade `c` covers the scene box (cascade 0) scaled by `2^c`
//! about its centre. In the box's normalised coordinates `u = (p - min) /
//! (max - min)` (per axis), cascade `c` covers `0.5 + (u - 0.5) / 2^c` in
//! `[0, 1]^3`. The *march domain* is the outermost cascade (the box itself when
//! `C = 1`); positions handed to the network are normalised to it: `v = 0.5 +
//! (u - 0.5) / 2^(C-1)`, in `[0, 1]^3`.
//!
//! Cell `(c, x, y, z)` has the linear index `c res^3 + x + res (y + res z)` (x
//! fastest). The float grid is `[C res^3]`; the bitfield is `[C res^3 / 32]`
//! u32, cell `i` at bit `i % 32` of word `i / 32`.
//!
//! # Update (as instant-ngp's `splat_grid_samples_nerf_max_nearest_neighbor`
//! and `ema_grid_samples_nerf`)
//! Each evaluated density `sigma >= 0` (negatives and NaN count as 0) of a
//! cell of cascade `c` becomes the optical thickness of one minimum step of
//! that cascade, `sigma * (dt_min 2^c)` (`dt_min` = [`min_step`], world
//! units); the step's values are max-reduced per cell into a zeroed scratch
//! grid (duplicates allowed); then *every* cell becomes `max(old * decay,
//! scratch)` (cells not sampled this step just decay).
//!
//! # Bitfield (as instant-ngp's `grid_to_bitfield`)
//! `threshold = min(user threshold, mean of cascade 0's cells)` (the mean over
//! the `res^3` cells of cascade 0 only, as instant-ngp's
//! `NERF_GRID_N_CELLS()`); a cell is occupied when `value > threshold`
//! (strictly). Then, as instant-ngp's `bitfield_max_pool`, for cascades
//! `c = 1 .. C-1` in order: each cell of cascade `c`'s central `(res/2)^3`
//! region (coordinates `res/4 ..< 3 res/4`, the part cascade `c-1` covers)
//! is also occupied when any of the `2^3` cells of cascade `c-1` inside it is.

use crate::data::Aabb;

/// Cells per axis of a cascade (instant-ngp's `NERF_GRIDSIZE`).
pub const DEFAULT_RES: u32 = 128;
/// EMA decay per update.
pub const DEFAULT_DECAY: f32 = 0.95;
/// Default occupancy threshold on a cell's optical thickness
/// (instant-ngp's `NERF_MIN_OPTICAL_THICKNESS`).
pub const DEFAULT_THRESHOLD: f32 = 0.01;
/// Minimum steps across the box diagonal (instant-ngp's `NERF_STEPS`).
pub const STEPS_PER_DIAGONAL: f32 = 1024.0;

/// Shape of a cascaded grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridLayout {
    /// Cells per axis per cascade: a power of two in 4..=512.
    pub res: u32,
    /// Number of cascades `C` in 1..=8.
    pub cascades: u32,
}

impl Default for GridLayout {
    fn default() -> Self {
        GridLayout {
            res: DEFAULT_RES,
            cascades: 1,
        }
    }
}

impl GridLayout {
    /// A layout; `None` unless `res` is a power of two in 4..=512 and
    /// `cascades` in 1..=8.
    pub fn new(res: u32, cascades: u32) -> Option<Self> {
        (res.is_power_of_two() && (4..=512).contains(&res) && (1..=8).contains(&cascades))
            .then_some(GridLayout { res, cascades })
    }

    /// `res^3`.
    pub fn cells_per_cascade(&self) -> u32 {
        self.res * self.res * self.res
    }

    /// `C res^3`.
    pub fn cells(&self) -> u32 {
        self.cascades * self.cells_per_cascade()
    }

    /// Bitfield words, `C res^3 / 32`.
    pub fn words(&self) -> u32 {
        self.cells() / 32
    }

    /// `(cascade, [x, y, z])` of a linear cell index.
    pub fn cell_coords(&self, index: u32) -> (u32, [u32; 3]) {
        let r = self.res;
        let c = index / self.cells_per_cascade();
        let rem = index % self.cells_per_cascade();
        (c, [rem % r, (rem / r) % r, rem / (r * r)])
    }

    /// Linear index of cell `xyz` of cascade `c`.
    pub fn cell_index(&self, c: u32, xyz: [u32; 3]) -> u32 {
        c * self.cells_per_cascade() + xyz[0] + self.res * (xyz[1] + self.res * xyz[2])
    }
}

/// `2^e` for `e` in -126..=127, exactly (as the kernels build it from bits).
pub fn pow2(e: i32) -> f32 {
    f32::from_bits(((127 + e) as u32) << 23)
}

/// The minimum step `dt_min = |max - min| / 1024` in world units (instant-
/// ngp's `sqrt(3) / 1024` of its unit cube, for a cubic box).
pub fn min_step(aabb: &Aabb) -> f32 {
    aabb.size().length() / STEPS_PER_DIAGONAL
}

/// PCG hash (Jarzynski and Olano, "Hash Functions for GPU Rendering").
pub fn hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277_803_737);
    (word >> 22) ^ word
}

/// Random bits for stream `k` of item `i` under `seed`.
pub fn hash3(seed: u32, i: u32, k: u32) -> u32 {
    hash(seed ^ hash(i ^ hash(k)))
}

/// Uniform float in [0, 1) from the top 24 bits (exact).
pub fn unit_float(h: u32) -> f32 {
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Which cells [`sample_cells`] produces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellSelection {
    /// Consecutive cells `first, first + 1, ...` (all cells, in chunks).
    Range {
        /// First cell index.
        first: u32,
    },
    /// Uniformly random cells (with repeats): cell `i` is
    /// `hash3(seed, i, 0) % cells`.
    Random {
        /// Seed; change it every step.
        seed: u32,
    },
}

/// Cell index of item `i` of a selection.
pub fn selected_cell(layout: &GridLayout, sel: CellSelection, i: u32) -> u32 {
    match sel {
        CellSelection::Range { first } => first + i,
        CellSelection::Random { seed } => hash3(seed, i, 0) % layout.cells(),
    }
}

/// Where item `i` evaluates cell `index`, normalised to the march domain:
/// the cell centre, or with `jitter = Some(seed)` the point `(x + j) / res`
/// of the cascade with `j_k = unit_float(hash3(seed, i, 1 + k))`.
pub fn cell_position(layout: &GridLayout, index: u32, i: u32, jitter: Option<u32>) -> [f32; 3] {
    let (c, xyz) = layout.cell_coords(index);
    let inv_res = 1.0 / layout.res as f32;
    let scale = pow2(c as i32 - (layout.cascades as i32 - 1));
    let mut out = [0.0; 3];
    for k in 0..3 {
        let j = match jitter {
            Some(seed) => unit_float(hash3(seed, i, 1 + k as u32)),
            None => 0.5,
        };
        let in_cascade = (xyz[k] as f32 + j) * inv_res;
        out[k] = (in_cascade - 0.5) * scale + 0.5;
    }
    out
}

/// `n` cells of a selection: (positions `[n, 3]`, cell indices `[n]`).
pub fn sample_cells(
    layout: &GridLayout,
    sel: CellSelection,
    n: u32,
    jitter: Option<u32>,
) -> (Vec<f32>, Vec<u32>) {
    let mut positions = Vec::with_capacity(3 * n as usize);
    let mut indices = Vec::with_capacity(n as usize);
    for i in 0..n {
        let index = selected_cell(layout, sel, i);
        positions.extend(cell_position(layout, index, i, jitter));
        indices.push(index);
    }
    (positions, indices)
}

/// The value a density of cascade `c` contributes: `max(sigma, 0) * dt_min 2^c`
/// (NaN counts as 0).
pub fn thickness(sigma: f32, c: u32, dt_min: f32) -> f32 {
    let s = if sigma > 0.0 { sigma } else { 0.0 };
    s * (dt_min * pow2(c as i32))
}

/// One update: splat (per-cell max of the step's thicknesses), then
/// `grid[i] = max(grid[i] * decay, splat[i])` for every cell.
pub fn update(
    layout: &GridLayout,
    grid: &mut [f32],
    indices: &[u32],
    densities: &[f32],
    decay: f32,
    dt_min: f32,
) {
    let mut splat = vec![0.0f32; layout.cells() as usize];
    for (&index, &sigma) in indices.iter().zip(densities) {
        let (c, _) = layout.cell_coords(index);
        let v = thickness(sigma, c, dt_min);
        let cell = &mut splat[index as usize];
        *cell = cell.max(v);
    }
    for (g, &s) in grid.iter_mut().zip(&splat) {
        *g = (*g * decay).max(s);
    }
}

/// `min(user, mean of cascade 0)`; the mean in f64, rounded to f32.
pub fn threshold(layout: &GridLayout, grid: &[f32], user: f32) -> f32 {
    let cascade0 = &grid[..layout.cells_per_cascade() as usize];
    let (_, mean) = crate::oracle::reduce::reduce_sum(cascade0);
    user.min(mean)
}

/// Bits `value > threshold`, 32 cells per word.
pub fn bitfield(grid: &[f32], threshold: f32) -> Vec<u32> {
    grid.chunks(32)
        .map(|cells| {
            cells
                .iter()
                .enumerate()
                .fold(0u32, |w, (j, &v)| w | (((v > threshold) as u32) << j))
        })
        .collect()
}

/// Whether cell `index` is occupied.
pub fn is_occupied(bitfield: &[u32], index: u32) -> bool {
    (bitfield[(index / 32) as usize] >> (index % 32)) & 1 != 0
}

/// instant-ngp's `bitfield_max_pool`, cascades 1 .. C-1 in order.
pub fn max_pool(layout: &GridLayout, bits: &mut [u32]) {
    let r = layout.res;
    for level in 1..layout.cascades {
        for z in 0..r / 2 {
            for y in 0..r / 2 {
                for x in 0..r / 2 {
                    let mut any = false;
                    for k in 0..8u32 {
                        let f = [2 * x + (k & 1), 2 * y + ((k >> 1) & 1), 2 * z + (k >> 2)];
                        any |= is_occupied(bits, layout.cell_index(level - 1, f));
                    }
                    if any {
                        let cell = layout.cell_index(level, [x + r / 4, y + r / 4, z + r / 4]);
                        bits[(cell / 32) as usize] |= 1 << (cell % 32);
                    }
                }
            }
        }
    }
}

/// The bitfield the kernels build: thresholded, then max-pooled.
pub fn pooled_bitfield(layout: &GridLayout, grid: &[f32], threshold: f32) -> Vec<u32> {
    let mut bits = bitfield(grid, threshold);
    max_pool(layout, &mut bits);
    bits
}
