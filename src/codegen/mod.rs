//! GLSL generated at run time and its compile to SPIR-V: [`mlp`] writes the
//! straight-line kernels of one fully fused MLP shape, [`dense`] those of one
//! dense layer, [`compile`] turns a generated source into SPIR-V with shaderc
//! (cached in memory and on disk). The kernels under `glsl/` are compiled by
//! `build.rs` instead; this module is for what depends on a network's shape.
//! It lies below [`crate::kernels`], whose host wrappers (`mlp_fast`, `dense`,
//! `render_fused`) dispatch what it generates.

pub mod compile;
pub mod dense;
pub mod mlp;

/// How a per-sample buffer of `width` floats per sample lays out a batch of `n`
/// samples. The oracles, and every kernel by default, use [`BatchLayout::Rows`].
/// [`BatchLayout::Quads`] is the layout the hash encoding's lane-per-sample
/// forward writes for the generated MLP to read (`glsl/common/batch_layout.glsl`
/// is the same arithmetic): there a dispatch over one level writes a 4 MiB run
/// of memory for 2^18 samples instead of 8 bytes of every 128-byte row of a
/// 32 MiB buffer: 1.2-1.3x faster than rows on lavapipe (docs/benchmarks_history.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub enum BatchLayout {
    /// `[n, width]`: each sample's floats together.
    #[default]
    Rows,
    /// `[width / 4, n, 4]`: the samples' floats `4q..4q + 4` together for each
    /// quad `q` (`width` a multiple of 4).
    Quads,
}

impl BatchLayout {
    /// Float index of float `c` of sample `i` (of `n`, `width` floats each).
    pub fn index(self, i: usize, c: usize, n: usize, width: usize) -> usize {
        match self {
            BatchLayout::Rows => i * width + c,
            BatchLayout::Quads => ((c / 4) * n + i) * 4 + c % 4,
        }
    }

    /// Whether a buffer of `width` floats per sample can take this layout.
    pub fn supports(self, width: usize) -> bool {
        self == BatchLayout::Rows || width.is_multiple_of(4)
    }

    /// `data` (`n` samples in this layout) as `[n, width]` rows.
    pub fn to_rows(self, data: &[f32], n: usize, width: usize) -> Vec<f32> {
        let mut rows = vec![0.0; n * width];
        for i in 0..n {
            for c in 0..width {
                rows[i * width + c] = data[self.index(i, c, n, width)];
            }
        }
        rows
    }

    /// `rows` (`[n, width]`) in this layout.
    pub fn from_rows(self, rows: &[f32], n: usize, width: usize) -> Vec<f32> {
        let mut data = vec![0.0; n * width];
        for i in 0..n {
            for c in 0..width {
                data[self.index(i, c, n, width)] = rows[i * width + c];
            }
        }
        data
    }
}

#[cfg(test)]
mod tests {
    use super::BatchLayout;

    #[test]
    fn quads_are_a_permutation() {
        let (n, width) = (5, 12);
        let rows: Vec<f32> = (0..n * width).map(|v| v as f32).collect();
        let q = BatchLayout::Quads.from_rows(&rows, n, width);
        assert_ne!(q, rows);
        // Sample 1's floats 4..8 sit in the second quad block, after all n first quads.
        assert_eq!(&q[4 * n + 4..4 * n + 8], &rows[width + 4..width + 8]);
        assert_eq!(BatchLayout::Quads.to_rows(&q, n, width), rows);
        assert_eq!(BatchLayout::Rows.from_rows(&rows, n, width), rows);
    }
}
