//! Oracle of `glsl/field_glue.comp` (forward) and
//! `glsl/field_glue_backward.comp` (backward): the glue between Instant-NGP's
//! density MLP and colour MLP, as tiny-cuda-nn's `NerfNetwork` wires them.
//!
//! Forward, per sample `s` with `x = density_out[s, 0]`:
//! - `sigma[s] = activation(x)`;
//! - `color_in[s] = [sh[s] | density_out[s]]` (or `[density_out[s] | sh[s]]`
//!   with [`ColorInputLayout::DensityFirst`], NerfNetwork's order). All
//!   `n_density` columns are copied, column 0 included: in NerfNetwork the
//!   density network writes into a slice of the colour network's input.
//! - With appearance codes (`n_appearance = NA > 0`), the row goes on with
//!   the sample's image code: `color_in[s, NS + ND + k] =
//!   codes[sample_image[s] * NA + k]` (NeRF-W's appearance embedding).
//!
//! Backward, given `d_sigma` and `d_color_in`:
//! - `d_density_out[s, k] = d_color_in[s, density_col + k]`, plus
//!   `d_sigma[s] * dsigma/dx` in column 0;
//! - `d_sh[s, k] = d_color_in[s, sh_col + k]`.
//!
//! The code columns' gradient is not the glue's: the appearance backward
//! ([`crate::oracle::appearance::appearance_backward`]) sums it per ray.

/// The clamp of instant-ngp's truncated exponential (`network_to_density_derivative`).
pub const DENSITY_CLAMP: f32 = 15.0;

/// Default widths: degree-4 spherical harmonics and instant-ngp's 16 density outputs.
pub const DEFAULT_SH_WIDTH: u32 = 16;
/// See [`DEFAULT_SH_WIDTH`].
pub const DEFAULT_DENSITY_WIDTH: u32 = 16;
/// Largest width accepted for either part.
pub const MAX_WIDTH: u32 = 64;

/// How the density MLP's first output becomes a density.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DensityActivation {
    /// instant-ngp's `Exponential` density activation, exactly:
    /// `sigma = exp(x)` (`network_to_density` does not clamp) and
    /// `dsigma/dx = exp(clamp(x, -15, 15))` (`network_to_density_derivative`
    /// clamps), so the gradient is bounded while the forward is not (it
    /// overflows to +inf above x = 88.7). torch-ngp's `trunc_exp` is the same.
    #[default]
    TruncExp,
    /// `sigma = exp(clamp(x, -15, 15))`, with its exact derivative:
    /// `exp(x)` for `-15 <= x <= 15` (the ends included), 0 outside.
    ClampedExp,
}

impl DensityActivation {
    /// The value of the `ACTIVATION` specialization constant.
    pub fn code(self) -> u32 {
        match self {
            DensityActivation::TruncExp => 0,
            DensityActivation::ClampedExp => 1,
        }
    }

    /// `sigma(x)`.
    pub fn forward(self, x: f32) -> f32 {
        match self {
            DensityActivation::TruncExp => x.exp(),
            DensityActivation::ClampedExp => x.clamp(-DENSITY_CLAMP, DENSITY_CLAMP).exp(),
        }
    }

    /// The `dsigma/dx` the backward uses.
    pub fn derivative(self, x: f32) -> f32 {
        match self {
            DensityActivation::TruncExp => x.clamp(-DENSITY_CLAMP, DENSITY_CLAMP).exp(),
            DensityActivation::ClampedExp => {
                if (-DENSITY_CLAMP..=DENSITY_CLAMP).contains(&x) {
                    x.exp()
                } else {
                    0.0
                }
            }
        }
    }
}

/// Column order of the colour MLP's input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ColorInputLayout {
    /// `[sh (n_sh) | density_out (n_density)]`.
    #[default]
    ShFirst,
    /// `[density_out (n_density) | sh (n_sh)]`: tiny-cuda-nn's NerfNetwork
    /// (`density_network_output = rgb_network_input.slice_rows(0, ...)`).
    DensityFirst,
}

/// Shape and activation of the glue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GlueConfig {
    /// Width of the direction encoding (16 for degree-4 SH).
    pub n_sh: u32,
    /// Width of the density MLP's output (16 in instant-ngp); column 0 is the
    /// density logit.
    pub n_density: u32,
    /// Width of the appearance code appended to `color_in` (0: none).
    pub n_appearance: u32,
    /// Column order of `color_in`'s first two parts.
    pub layout: ColorInputLayout,
    /// Density activation.
    pub activation: DensityActivation,
}

impl Default for GlueConfig {
    fn default() -> Self {
        GlueConfig {
            n_sh: DEFAULT_SH_WIDTH,
            n_density: DEFAULT_DENSITY_WIDTH,
            n_appearance: 0,
            layout: ColorInputLayout::ShFirst,
            activation: DensityActivation::TruncExp,
        }
    }
}

impl GlueConfig {
    /// Width of the colour MLP's input, `n_sh + n_density + n_appearance`.
    pub fn n_color_in(&self) -> u32 {
        self.n_sh + self.n_density + self.n_appearance
    }

    /// First column of the appearance code in `color_in` (after both other
    /// parts, whatever their order).
    pub fn code_col(&self) -> u32 {
        self.n_sh + self.n_density
    }

    /// First column of the SH part in `color_in`.
    pub fn sh_col(&self) -> u32 {
        match self.layout {
            ColorInputLayout::ShFirst => 0,
            ColorInputLayout::DensityFirst => self.n_density,
        }
    }

    /// First column of the density part in `color_in`.
    pub fn density_col(&self) -> u32 {
        match self.layout {
            ColorInputLayout::ShFirst => self.n_sh,
            ColorInputLayout::DensityFirst => 0,
        }
    }

    /// Checks both widths are in `1..=MAX_WIDTH` and the code's in `0..=MAX_WIDTH`.
    pub fn validate(&self) -> Result<(), String> {
        for (what, w) in [("n_sh", self.n_sh), ("n_density", self.n_density)] {
            if !(1..=MAX_WIDTH).contains(&w) {
                return Err(format!(
                    "field_glue: {what} = {w} is not in 1..={MAX_WIDTH}"
                ));
            }
        }
        if self.n_appearance > MAX_WIDTH {
            return Err(format!(
                "field_glue: n_appearance = {} is not in 0..={MAX_WIDTH}",
                self.n_appearance
            ));
        }
        Ok(())
    }
}

/// The forward's outputs.
#[derive(Debug, Clone, PartialEq)]
pub struct GlueForward {
    /// `[S]`.
    pub sigma: Vec<f32>,
    /// `[S, n_sh + n_density]`.
    pub color_in: Vec<f32>,
}

/// The appearance inputs of the forward.
#[derive(Debug, Clone, Copy)]
pub struct GlueCodes<'a> {
    /// `[rows, n_appearance]`: the code table (one row per training image,
    /// then the mean row).
    pub codes: &'a [f32],
    /// `[S]`: each sample's row of `codes`.
    pub sample_image: &'a [u32],
}

/// Forward over `S = density_out.len() / n_density` samples; `sh` is
/// `[S, n_sh]`. Without appearance codes (`cfg.n_appearance == 0`).
pub fn field_glue_forward(cfg: &GlueConfig, density_out: &[f32], sh: &[f32]) -> GlueForward {
    field_glue_forward_with_codes(cfg, density_out, sh, None)
}

/// [`field_glue_forward`] with the appearance codes, which are given exactly
/// when `cfg.n_appearance > 0`.
pub fn field_glue_forward_with_codes(
    cfg: &GlueConfig,
    density_out: &[f32],
    sh: &[f32],
    codes: Option<GlueCodes<'_>>,
) -> GlueForward {
    let (ns, nd, na) = (
        cfg.n_sh as usize,
        cfg.n_density as usize,
        cfg.n_appearance as usize,
    );
    let nc = ns + nd + na;
    let n = density_out.len() / nd;
    assert_eq!(sh.len(), n * ns, "sh must be [S, n_sh]");
    assert_eq!(
        codes.is_some(),
        na > 0,
        "codes are given exactly when n_appearance > 0"
    );
    let (sh_col, d_col, c_col) = (
        cfg.sh_col() as usize,
        cfg.density_col() as usize,
        cfg.code_col() as usize,
    );
    let mut sigma = vec![0.0; n];
    let mut color_in = vec![0.0; n * nc];
    for s in 0..n {
        let row = &density_out[s * nd..(s + 1) * nd];
        sigma[s] = cfg.activation.forward(row[0]);
        let out = &mut color_in[s * nc..(s + 1) * nc];
        out[sh_col..sh_col + ns].copy_from_slice(&sh[s * ns..(s + 1) * ns]);
        out[d_col..d_col + nd].copy_from_slice(row);
        if let Some(c) = codes {
            let image = c.sample_image[s] as usize;
            out[c_col..c_col + na].copy_from_slice(&c.codes[image * na..(image + 1) * na]);
        }
    }
    GlueForward { sigma, color_in }
}

/// The backward's outputs.
#[derive(Debug, Clone, PartialEq)]
pub struct GlueBackward {
    /// `[S, n_density]`.
    pub d_density_out: Vec<f32>,
    /// `[S, n_sh]`.
    pub d_sh: Vec<f32>,
}

/// Backward: `density_out` is the forward's input `[S, n_density]`, `d_sigma`
/// `[S]` and `d_color_in` `[S, n_sh + n_density + n_appearance]` the loss
/// gradients of the forward's outputs (the code columns are not read).
pub fn field_glue_backward(
    cfg: &GlueConfig,
    density_out: &[f32],
    d_sigma: &[f32],
    d_color_in: &[f32],
) -> GlueBackward {
    let (ns, nd) = (cfg.n_sh as usize, cfg.n_density as usize);
    let nc = cfg.n_color_in() as usize;
    let n = density_out.len() / nd;
    assert_eq!(d_sigma.len(), n, "d_sigma must be [S]");
    assert_eq!(
        d_color_in.len(),
        n * nc,
        "d_color_in must be [S, n_sh + n_density + n_appearance]"
    );
    let (sh_col, d_col) = (cfg.sh_col() as usize, cfg.density_col() as usize);
    let mut d_density_out = vec![0.0; n * nd];
    let mut d_sh = vec![0.0; n * ns];
    for s in 0..n {
        let g = &d_color_in[s * nc..(s + 1) * nc];
        let out = &mut d_density_out[s * nd..(s + 1) * nd];
        out.copy_from_slice(&g[d_col..d_col + nd]);
        out[0] = g[d_col] + d_sigma[s] * cfg.activation.derivative(density_out[s * nd]);
        d_sh[s * ns..(s + 1) * ns].copy_from_slice(&g[sh_col..sh_col + ns]);
    }
    GlueBackward {
        d_density_out,
        d_sh,
    }
}
