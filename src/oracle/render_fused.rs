//! Oracle of `render_fused` (the fused per-ray renderer,
//! [`crate::kernels::render_fused`]): the staged path written out plainly.
//! March every ray ([`super::march::march`]), evaluate the field at every
//! sample ([`field_forward`]: hash encoding, density MLP, glue, SH, colour
//! MLP, each through its own oracle), composite ([`super::composite::composite_forward`]).
//! The fused kernel must give the same pixels as this chain. With a
//! footprint-weighted grid ([`render_fused_footprint`]) each sample's
//! footprint comes from its ray's cone ([`super::sample_footprint`]) and the
//! hash encoding weights its levels by it.

use super::composite::{composite_forward, RaySamples};
use super::field_glue::field_glue_forward;
use super::hash_encode::hash_encode_forward_footprint;
use super::march::{march, MarchParams};
use super::mlp::mlp_forward;
use super::sample_footprint::{grid_units_per_world, sample_footprint};
use super::sh_encode::sh_encode_forward;
use crate::config::ModelConfig;

/// The field's parameters, in the layouts of the kernels' buffers.
#[derive(Debug, Clone, Copy)]
pub struct FieldParams<'a> {
    /// Hash table `[entries, F]`.
    pub table: &'a [f32],
    /// Density MLP weights.
    pub density: &'a [f32],
    /// Colour MLP weights.
    pub color: &'a [f32],
}

/// `(sigma [S], rgb [S, 3])` of the field at `positions` (`[S, 3]`, in the
/// march domain's `[0, 1]^3`) seen along `dirs` (`[S, 3]`, unit), the hash
/// levels weighted by `footprint` (`[S]`, grid units) where it is given.
pub fn field_forward(
    config: &ModelConfig,
    params: &FieldParams,
    positions: &[f32],
    footprint: Option<&[f32]>,
    dirs: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let n = positions.len() / 3;
    let encoded =
        hash_encode_forward_footprint(&config.encoding, positions, footprint, params.table);
    let (density_out, _) = mlp_forward(&config.network, params.density, &encoded, n);
    let sh = sh_encode_forward(config.dir_encoding.degree, dirs);
    let glue = field_glue_forward(&config.glue(), &density_out, &sh);
    let (out, _) = mlp_forward(&config.rgb_network, params.color, &glue.color_in, n);
    let width = config.rgb_network.n_output as usize;
    let rgb = (0..n)
        .flat_map(|s| out[s * width..s * width + 3].to_vec())
        .collect();
    (glue.sigma, rgb)
}

/// What the renderer writes per ray.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RenderOutput {
    /// `[n_rays, 3]` colour over the background.
    pub color: Vec<f32>,
    /// `[n_rays]` accumulated weight.
    pub opacity: Vec<f32>,
    /// `[n_rays]` expected depth `sum w t` (not normalised).
    pub depth: Vec<f32>,
    /// `[n_rays]` median depth (0 where the opacity never reaches 0.5).
    pub median_depth: Vec<f32>,
    /// `[n_rays]` samples composited.
    pub samples_used: Vec<u32>,
}

/// Renders rays `origins`/`dirs` (`[n, 3]`) through `bitfield`.
#[allow(clippy::too_many_arguments)]
pub fn render_fused(
    config: &ModelConfig,
    params: &FieldParams,
    march_params: &MarchParams,
    bitfield: &[u32],
    origins: &[f32],
    dirs: &[f32],
    background: [f32; 3],
    threshold: f32,
) -> RenderOutput {
    render_fused_footprint(
        config,
        params,
        march_params,
        bitfield,
        origins,
        dirs,
        None,
        background,
        threshold,
    )
}

/// [`render_fused`] with the rays' cones `radius` (`[n]`, the base radius
/// per unit distance) for a footprint-weighted grid: each sample's footprint
/// is [`sample_footprint`]'s, `radius * grid_units_per_world * t`.
#[allow(clippy::too_many_arguments)]
pub fn render_fused_footprint(
    config: &ModelConfig,
    params: &FieldParams,
    march_params: &MarchParams,
    bitfield: &[u32],
    origins: &[f32],
    dirs: &[f32],
    radius: Option<&[f32]>,
    background: [f32; 3],
    threshold: f32,
) -> RenderOutput {
    let marched = march(march_params, bitfield, origins, dirs, None, u32::MAX);
    let footprint = radius.map(|radius| {
        let rays: Vec<u32> = marched.rays.iter().flatten().copied().collect();
        let mut fp = vec![0f32; marched.t.len()];
        let scale = grid_units_per_world(march_params);
        sample_footprint(&rays, &marched.t, radius, scale, radius.len(), &mut fp);
        fp
    });
    let (sigma, rgb) = field_forward(
        config,
        params,
        &marched.positions,
        footprint.as_deref(),
        &marched.dirs,
    );
    let n_rays = origins.len() / 3;
    let bg = background.repeat(n_rays);
    let out = composite_forward(
        &RaySamples {
            rays: &marched.rays,
            sigma: &sigma,
            rgb: &rgb,
            dt: &marched.dt,
            t: &marched.t,
        },
        &bg,
        threshold,
    );
    RenderOutput {
        color: out.color,
        opacity: out.opacity,
        depth: out.depth,
        median_depth: out.median_depth,
        samples_used: out.samples_used,
    }
}
