//! Nearest neighbours in 3-D through a uniform hash grid: points bucketed
//! by cell, queries searching shells of cells outwards until the k-th
//! distance found is certain (no point in an unsearched cell can be closer).
//! Used by the statistical outlier filter and by Chamfer / F-score.

use std::collections::HashMap;

use glam::Vec3;

/// Points bucketed into cubic cells of side `cell`.
pub struct HashGrid<'p> {
    points: &'p [Vec3],
    cell: f32,
    cells: HashMap<[i32; 3], Vec<u32>>,
    /// The lowest and highest occupied cell per axis, to bound the search.
    lo: [i32; 3],
    hi: [i32; 3],
}

impl<'p> HashGrid<'p> {
    /// Buckets `points` into cells of side `cell` (> 0; non-finite points
    /// are skipped).
    pub fn new(points: &'p [Vec3], cell: f32) -> Self {
        let cell = if cell.is_finite() && cell > 0.0 {
            cell
        } else {
            1.0
        };
        let mut cells: HashMap<[i32; 3], Vec<u32>> = HashMap::new();
        let (mut lo, mut hi) = ([i32::MAX; 3], [i32::MIN; 3]);
        for (i, p) in points.iter().enumerate() {
            if !p.is_finite() {
                continue;
            }
            let c = Self::cell_of(*p, cell);
            for k in 0..3 {
                lo[k] = lo[k].min(c[k]);
                hi[k] = hi[k].max(c[k]);
            }
            cells.entry(c).or_default().push(i as u32);
        }
        HashGrid {
            points,
            cell,
            cells,
            lo,
            hi,
        }
    }

    /// A grid whose cells hold a few points each for a surface-like cloud:
    /// cell side from the bounding box and the count, `sqrt(area / n)`
    /// scaled, with the box's largest face standing in for the area.
    pub fn for_surface(points: &'p [Vec3]) -> Self {
        let cell = match super::marching::bounds(points) {
            Some((lo, hi)) => {
                let e = (hi - lo).max(Vec3::splat(1e-6));
                let area = 2.0 * (e.x * e.y + e.y * e.z + e.x * e.z);
                4.0 * (area / points.len().max(1) as f32).sqrt()
            }
            None => 1.0,
        };
        Self::new(points, cell)
    }

    fn cell_of(p: Vec3, cell: f32) -> [i32; 3] {
        (p / cell).floor().to_array().map(|v| v as i32)
    }

    /// The `k` nearest points to `q` as (squared distance, index), nearest
    /// first, excluding index `skip` (the query itself, when it is one of the
    /// points). Fewer than `k` when the grid holds fewer.
    pub fn knn(&self, q: Vec3, k: usize, skip: Option<u32>, out: &mut Vec<(f32, u32)>) {
        out.clear();
        if k == 0 || !q.is_finite() {
            return;
        }
        if self.cells.is_empty() {
            return;
        }
        let c = Self::cell_of(q, self.cell);
        // Beyond this shell no occupied cell remains.
        let last = (0..3)
            .map(|k| (c[k] - self.lo[k]).abs().max((c[k] - self.hi[k]).abs()))
            .max()
            .unwrap_or(0);
        let mut ring = 0i32;
        loop {
            // Visit the shell of cells at Chebyshev distance `ring`: whole
            // rows where |dy| or |dz| is `ring`, else only its two ends.
            for dz in -ring..=ring {
                for dy in -ring..=ring {
                    let full = dz.abs() == ring || dy.abs() == ring;
                    let step = if full || ring == 0 {
                        1
                    } else {
                        2 * ring as usize
                    };
                    for dx in (-ring..=ring).step_by(step) {
                        let Some(ids) = self.cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) else {
                            continue;
                        };
                        for &i in ids {
                            if Some(i) == skip {
                                continue;
                            }
                            let d = self.points[i as usize].distance_squared(q);
                            if out.len() < k {
                                out.push((d, i));
                                if out.len() == k {
                                    out.sort_by(|a, b| a.0.total_cmp(&b.0));
                                }
                            } else if d < out[k - 1].0 {
                                let at = out.partition_point(|e| e.0 <= d);
                                out.insert(at, (d, i));
                                out.pop();
                            }
                        }
                    }
                }
            }
            // Every unvisited cell lies at least `ring * cell` away from q.
            let certain = ring as f32 * self.cell;
            if out.len() == k && out[k - 1].0 <= certain * certain {
                break;
            }
            if ring >= last {
                break;
            }
            ring += 1;
        }
        out.sort_by(|a, b| a.0.total_cmp(&b.0));
    }

    /// Distance from `q` to its nearest point (infinity when empty).
    pub fn nearest(&self, q: Vec3) -> f32 {
        let mut out = Vec::with_capacity(1);
        self.knn(q, 1, None, &mut out);
        out.first().map_or(f32::INFINITY, |e| e.0.sqrt())
    }
}

/// Runs `f` over `0..n` on the machine's threads, results in order.
pub fn par_map<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .min(16);
    let chunk = n.div_ceil(threads.max(1)).max(1);
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..n)
            .step_by(chunk)
            .map(|start| {
                let f = &f;
                s.spawn(move || (start..(start + chunk).min(n)).map(f).collect::<Vec<T>>())
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_default())
            .collect()
    })
}

/// Distance from every point of `from` to its nearest point of `to`.
pub fn nearest_distances(from: &[Vec3], to: &[Vec3]) -> Vec<f32> {
    let grid = HashGrid::for_surface(to);
    par_map(from.len(), |i| grid.nearest(from[i]))
}

/// Statistical outlier removal (as PCL's `StatisticalOutlierRemoval`): the
/// mean distance of each point to its `k` nearest neighbours; a point is kept
/// when that mean is at most `mean + std_ratio * std` over all points.
/// Returns the kept flags.
pub fn statistical_inliers(points: &[Vec3], k: usize, std_ratio: f32) -> Vec<bool> {
    if points.len() <= k {
        return vec![true; points.len()];
    }
    let grid = HashGrid::for_surface(points);
    let mean_d: Vec<f32> = par_map(points.len(), |i| {
        let mut nn = Vec::with_capacity(k + 1);
        grid.knn(points[i], k, Some(i as u32), &mut nn);
        if nn.is_empty() {
            f32::INFINITY
        } else {
            nn.iter().map(|e| e.0.sqrt()).sum::<f32>() / nn.len() as f32
        }
    });
    let finite: Vec<f64> = mean_d
        .iter()
        .filter(|d| d.is_finite())
        .map(|&d| d as f64)
        .collect();
    let n = finite.len().max(1) as f64;
    let mean = finite.iter().sum::<f64>() / n;
    let var = finite.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n;
    let limit = mean + std_ratio as f64 * var.sqrt();
    mean_d.iter().map(|&d| (d as f64) <= limit).collect()
}
