//! Oracle of `glsl/appearance_expand.comp` and
//! `glsl/appearance_backward*.comp`: per-image appearance codes (NeRF-W's
//! appearance embeddings) between the marcher's rays and the field glue.
//!
//! - Expand: every sample of ray `r` (`rays[r] = (offset, count)`, the
//!   marcher's) gets the ray's image, `sample_image[s] = pixel[2 r]` (the ray
//!   batch's `pixel` holds `(image, y * width + x)` per ray), for
//!   `offset <= s < offset + count` and `s < n_samples`; other entries are left
//!   as they were.
//! - The glue then copies row `sample_image[s]` of the code table into the
//!   code columns of `color_in` ([`super::field_glue::field_glue_forward_with_codes`]).
//! - Backward: the codes' gradient, `d_codes[pixel[2 r] * NA + k] +=
//!   sum_{s in ray r} d_color_in[s, code_col + k]`, one sum per ray and code
//!   column added in ray order (the kernel adds the same sums with atomics,
//!   in whatever order the rays run).

use super::field_glue::GlueConfig;

/// The samples of ray `r` below `n_samples`: `offset..offset + count`, cut at
/// `n_samples`.
fn ray_samples(rays: &[u32], r: usize, n_samples: usize) -> std::ops::Range<usize> {
    let (offset, count) = (rays[2 * r] as usize, rays[2 * r + 1] as usize);
    let start = offset.min(n_samples);
    start..(offset + count).min(n_samples)
}

/// Writes each of the first `n_rays` rays' image into `sample_image` at the
/// ray's samples below `sample_image.len()`. `rays`: `[R, 2]` u32
/// `(offset, count)`; `pixel`: `[R, 2]` u32 `(image, pixel)`.
pub fn appearance_expand(rays: &[u32], pixel: &[u32], n_rays: usize, sample_image: &mut [u32]) {
    let n = sample_image.len();
    for r in 0..n_rays {
        for s in ray_samples(rays, r, n) {
            sample_image[s] = pixel[2 * r];
        }
    }
}

/// Adds the codes' gradient of the first `n_rays` rays into `d_codes`
/// (`[rows, n_appearance]`). `d_color_in`: `[S, cfg.n_color_in()]`, of which
/// the samples below `n_samples` are read.
pub fn appearance_backward(
    cfg: &GlueConfig,
    rays: &[u32],
    pixel: &[u32],
    n_rays: usize,
    d_color_in: &[f32],
    n_samples: usize,
    d_codes: &mut [f32],
) {
    let (na, nc, col) = (
        cfg.n_appearance as usize,
        cfg.n_color_in() as usize,
        cfg.code_col() as usize,
    );
    for r in 0..n_rays {
        let image = pixel[2 * r] as usize;
        for k in 0..na {
            let sum: f32 = ray_samples(rays, r, n_samples)
                .map(|s| d_color_in[s * nc + col + k])
                .sum();
            d_codes[image * na + k] += sum;
        }
    }
}

/// The mean of the first `images` rows of `codes` (`[images + 1, dims]`),
/// written into its last row: the code novel views are rendered with.
pub fn refresh_mean_code(codes: &mut [f32], dims: usize) {
    let images = codes.len() / dims - 1;
    let (rows, mean) = codes.split_at_mut(images * dims);
    for (k, m) in mean.iter_mut().enumerate() {
        let sum: f64 = rows.chunks_exact(dims).map(|row| row[k] as f64).sum();
        *m = (sum / images.max(1) as f64) as f32;
    }
}
