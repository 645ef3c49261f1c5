//! Oracle of `glsl/sample_footprint.comp`: each marched sample's footprint for
//! the anti-aliased hash grid ([`super::hash_encode::footprint_weight`],
//! Zip-NeRF's level weighting).
//!
//! Every ray is a cone (Mip-NeRF, Barron et al. 2021, section 3.1): its radius
//! at distance `t` along the unit direction is `radius * t`, with `radius`
//! the ray batch's base radius (`2 / sqrt(12)` times the distance between
//! neighbouring pixels' unit directions). The footprint of sample `s` of ray
//! `r` is that radius, taken as the standard deviation of an isotropic
//! Gaussian as Zip-NeRF does, in the hash grid's `[0, 1]` units:
//! `footprint[s] = (radius[r] * scale) * t[s]`, `scale` from
//! [`grid_units_per_world`]. Zip-NeRF multisamples 6 points per frustum, each
//! with its own Gaussian; this is the single-Gaussian form.

use super::march::MarchParams;

/// Grid units per world unit: the hash grid reads the march domain's
/// positions `v = ((x - box_min) * inv_size - 0.5) * 2^(1 - cascades) + 0.5`
/// (`glsl/common/march.glsl`), so a world length `L` along axis `a` becomes
/// `L * inv_size[a] * 2^(1 - cascades)`. An isotropic footprint needs one
/// factor: the geometric mean of the three (exact for a cubic box, the
/// scenes' usual case).
pub fn grid_units_per_world(params: &MarchParams) -> f32 {
    let [x, y, z] = params.inv_size;
    let domain = (2f64).powi(1 - params.layout.cascades as i32);
    ((x as f64 * y as f64 * z as f64).cbrt() * domain) as f32
}

/// Writes each of the first `n_rays` rays' samples' footprint, for the
/// samples below `footprint.len()`; the other entries keep their values.
/// `rays`: `[R, 2]` u32 `(offset, count)` (the marcher's); `t`: `[S]` f32;
/// `radius`: `[R]` f32; `scale`: grid units per world unit. In `f32` as the
/// kernel: `(radius * scale) * t`.
pub fn sample_footprint(
    rays: &[u32],
    t: &[f32],
    radius: &[f32],
    scale: f32,
    n_rays: usize,
    footprint: &mut [f32],
) {
    let n = footprint.len();
    for r in 0..n_rays {
        let (offset, count) = (rays[2 * r] as usize, rays[2 * r + 1] as usize);
        let per_t = radius[r] * scale;
        for s in offset.min(n)..(offset + count).min(n) {
            footprint[s] = per_t * t[s];
        }
    }
}
