//! Oracle of the dense MLP (`kernels::dense`, generated per layer by
//! `codegen::dense`, plus `glsl/dense_delta.comp`): plain loops, one
//! sample at a time, in the kernels' order of operations.
//!
//! Unlike the fully fused MLP of [`super::mlp`] (tiny-cuda-nn's: no biases,
//! ReLU, widths up to 128), a dense network is a list of layers, each with a
//! bias, its own width (any, e.g. NeRF's 256) and activation (ReLU, SIREN's
//! sine, or an output activation), and optionally a skip connection that
//! concatenates the network's input to the layer's input (NeRF's layer 5).
//!
//! Layer `l` maps `x_l = [y_{l-1} | input (if skip)]` (`y_{-1}` = the input,
//! `in_l` values) to `z_l = W_l x_l + b_l` and `y_l = act_l(z_l)`
//! (`out_l` values). Parameters are one flat f32 buffer, layer after layer:
//! `W_l` row-major `[out_l, in_l]` (`W[o * in_l + i]`), then `b_l` `[out_l]`
//! (see [`DenseConfig::weight_offset`] and [`DenseConfig::bias_offset`]).

use crate::error::{Error, Result};
use crate::rng::Rng;

/// A layer's activation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum DenseActivation {
    /// The identity.
    None,
    /// `max(z, 0)`.
    ReLU,
    /// SIREN's periodic activation `sin(w0 z)`.
    Sine {
        /// The frequency factor (30 in the SIREN paper).
        w0: f32,
    },
    /// `1 / (1 + exp(-z))`.
    Sigmoid,
}

impl DenseActivation {
    /// `act(z)`.
    pub fn apply(self, z: f32) -> f32 {
        match self {
            DenseActivation::None => z,
            DenseActivation::ReLU => z.max(0.0),
            DenseActivation::Sine { w0 } => (w0 * z).sin(),
            DenseActivation::Sigmoid => 1.0 / (1.0 + (-z).exp()),
        }
    }

    /// `d act / dz` from the pre-activation `z` and the output `y = act(z)`:
    /// 1; `y > 0`; `w0 cos(w0 z)`; `y (1 - y)`.
    pub fn derivative(self, z: f32, y: f32) -> f32 {
        match self {
            DenseActivation::None => 1.0,
            DenseActivation::ReLU => {
                if y > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            DenseActivation::Sine { w0 } => w0 * (w0 * z).cos(),
            DenseActivation::Sigmoid => y * (1.0 - y),
        }
    }

    /// Whether the backward needs the pre-activation `z` (saved by the forward).
    pub fn needs_pre_activation(self) -> bool {
        matches!(self, DenseActivation::Sine { .. })
    }

    /// The code of `glsl/dense_delta.comp`'s `ACTIVATION` specialization constant.
    pub fn code(self) -> u32 {
        match self {
            DenseActivation::None => 0,
            DenseActivation::ReLU => 1,
            DenseActivation::Sine { .. } => 2,
            DenseActivation::Sigmoid => 3,
        }
    }

    /// `w0` for [`DenseActivation::Sine`], else 1.
    pub fn w0(self) -> f32 {
        match self {
            DenseActivation::Sine { w0 } => w0,
            _ => 1.0,
        }
    }
}

/// How a layer's parameters are initialised.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum DenseInit {
    /// Kaiming-uniform `W ~ U(-sqrt(6 / in), sqrt(6 / in))`, `b = 0` (layers
    /// followed by a ReLU).
    Kaiming,
    /// Xavier-uniform `W ~ U(-sqrt(6 / (in + out)), ...)`, `b = 0` (linear
    /// and sigmoid outputs).
    Xavier,
    /// SIREN's first layer: `W ~ U(-1 / in, 1 / in)`.
    SirenFirst,
    /// SIREN's later layers: `W ~ U(-sqrt(6 / in) / w0, sqrt(6 / in) / w0)`.
    Siren {
        /// The `w0` of the sine that follows the previous layer.
        w0: f32,
    },
}

/// One layer of a [`DenseConfig`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DenseLayer {
    /// Output width.
    pub n_out: u32,
    /// Activation.
    pub activation: DenseActivation,
    /// Concatenate the network input after the previous layer's output.
    #[serde(default)]
    pub skip: bool,
    /// Initialisation.
    pub init: DenseInit,
}

/// Largest layer width (input or output) the kernels take.
pub const MAX_WIDTH: u32 = 1024;

/// A dense network: input width and layers.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DenseConfig {
    /// Input width.
    pub n_input: u32,
    /// The layers, input to output.
    pub layers: Vec<DenseLayer>,
}

impl DenseConfig {
    /// A plain ReLU network: `depth` hidden layers of `width`, then `n_out`
    /// outputs with `output` (Kaiming init, Xavier for the output layer).
    pub fn relu(n_input: u32, width: u32, depth: u32, n_out: u32, output: DenseActivation) -> Self {
        let mut layers: Vec<DenseLayer> = (0..depth)
            .map(|_| DenseLayer {
                n_out: width,
                activation: DenseActivation::ReLU,
                skip: false,
                init: DenseInit::Kaiming,
            })
            .collect();
        layers.push(DenseLayer {
            n_out,
            activation: output,
            skip: false,
            init: DenseInit::Xavier,
        });
        DenseConfig { n_input, layers }
    }

    /// A SIREN (Sitzmann et al. 2020): `depth` sine layers of `width` with
    /// frequency `w0` (30 in the paper, on every layer), the paper's
    /// initialisation, then a linear layer (or `output`) of `n_out`.
    pub fn siren(
        n_input: u32,
        width: u32,
        depth: u32,
        n_out: u32,
        w0: f32,
        output: DenseActivation,
    ) -> Self {
        let mut layers: Vec<DenseLayer> = (0..depth)
            .map(|l| DenseLayer {
                n_out: width,
                activation: DenseActivation::Sine { w0 },
                skip: false,
                init: if l == 0 {
                    DenseInit::SirenFirst
                } else {
                    DenseInit::Siren { w0 }
                },
            })
            .collect();
        layers.push(DenseLayer {
            n_out,
            activation: output,
            skip: false,
            init: if depth == 0 {
                DenseInit::Xavier
            } else {
                DenseInit::Siren { w0 }
            },
        });
        DenseConfig { n_input, layers }
    }

    /// Number of layers.
    pub fn n_layers(&self) -> usize {
        self.layers.len()
    }

    /// Output width of the network.
    pub fn n_output(&self) -> u32 {
        self.layers.last().map_or(self.n_input, |l| l.n_out)
    }

    /// `(in_l, out_l)` of layer `l`; `in_l` counts the skip columns.
    pub fn layer_dims(&self, l: usize) -> (usize, usize) {
        let prev = if l == 0 {
            self.n_input
        } else {
            self.layers[l - 1].n_out
        } as usize;
        let skip = if self.layers[l].skip {
            self.n_input as usize
        } else {
            0
        };
        (prev + skip, self.layers[l].n_out as usize)
    }

    /// Width of layer `l`'s input that comes from the previous layer (or the
    /// network input for layer 0), without the skip columns.
    pub fn layer_prev_width(&self, l: usize) -> usize {
        if l == 0 {
            self.n_input as usize
        } else {
            self.layers[l - 1].n_out as usize
        }
    }

    /// Offset (floats) of `W_l`; `weight_offset(n_layers())` is [`DenseConfig::n_params`].
    pub fn weight_offset(&self, l: usize) -> usize {
        (0..l)
            .map(|k| {
                let (i, o) = self.layer_dims(k);
                o * (i + 1)
            })
            .sum()
    }

    /// Offset (floats) of `b_l`.
    pub fn bias_offset(&self, l: usize) -> usize {
        let (i, o) = self.layer_dims(l);
        self.weight_offset(l) + o * i
    }

    /// Total parameters.
    pub fn n_params(&self) -> usize {
        self.weight_offset(self.n_layers())
    }

    /// Multiply-adds of one forward pass per sample.
    pub fn macs_per_sample(&self) -> usize {
        (0..self.n_layers())
            .map(|l| {
                let (i, o) = self.layer_dims(l);
                i * o
            })
            .sum()
    }

    /// Checks the shape against what the kernels take; the message says what to change.
    pub fn validate(&self) -> Result<()> {
        if self.layers.is_empty() {
            return Err(Error::Invalid(
                "dense network: it needs at least one layer".into(),
            ));
        }
        if !(1..=MAX_WIDTH).contains(&self.n_input) {
            return Err(Error::Invalid(format!(
                "dense network: n_input = {} must be 1 to {MAX_WIDTH}",
                self.n_input
            )));
        }
        for (l, layer) in self.layers.iter().enumerate() {
            let (i, o) = self.layer_dims(l);
            if o == 0 || o > MAX_WIDTH as usize || i > MAX_WIDTH as usize + self.n_input as usize {
                return Err(Error::Invalid(format!(
                    "dense network: layer {l} is {i} -> {o}; widths must be 1 to {MAX_WIDTH}"
                )));
            }
            if let DenseActivation::Sine { w0 } = layer.activation {
                if !w0.is_finite() || w0 <= 0.0 {
                    return Err(Error::Invalid(format!(
                        "dense network: layer {l} has sine frequency w0 = {w0}; it must be positive"
                    )));
                }
            }
            if l == 0 && layer.skip {
                return Err(Error::Invalid(
                    "dense network: layer 0 already takes the input; a skip needs a later layer"
                        .into(),
                ));
            }
        }
        Ok(())
    }

    /// Parameters drawn by each layer's [`DenseInit`]. Biases: zero, except
    /// after SIREN inits, where they are `U(-1/sqrt(in), 1/sqrt(in))` as in
    /// the SIREN authors' code (PyTorch's default bias init).
    pub fn init_params(&self, rng: &mut Rng) -> Vec<f32> {
        let mut p = Vec::with_capacity(self.n_params());
        for (l, layer) in self.layers.iter().enumerate() {
            let (i, o) = self.layer_dims(l);
            let fi = i as f32;
            let bound = match layer.init {
                DenseInit::Kaiming => (6.0 / fi).sqrt(),
                DenseInit::Xavier => (6.0 / (fi + o as f32)).sqrt(),
                DenseInit::SirenFirst => 1.0 / fi,
                DenseInit::Siren { w0 } => (6.0 / fi).sqrt() / w0,
            };
            p.extend((0..o * i).map(|_| rng.range(-bound, bound)));
            match layer.init {
                DenseInit::SirenFirst | DenseInit::Siren { .. } => {
                    let b = 1.0 / fi.sqrt();
                    p.extend((0..o).map(|_| rng.range(-b, b)));
                }
                _ => p.extend(std::iter::repeat_n(0.0, o)),
            }
        }
        p
    }
}

/// What the forward pass saves for the backward: per layer `y_l` `[n, out_l]`
/// and, for sine layers, `z_l` `[n, out_l]` (empty otherwise). The network's
/// output is the last `y`.
#[derive(Debug, Clone)]
pub struct DenseActivations {
    /// `y_l`, after the activation.
    pub y: Vec<Vec<f32>>,
    /// `z_l`, before it (sine layers only).
    pub z: Vec<Vec<f32>>,
}

impl DenseActivations {
    /// The network's output `[n, n_output]`.
    pub fn output(&self) -> &[f32] {
        self.y.last().map_or(&[], |v| v.as_slice())
    }
}

/// Layer `l`'s input for sample `s`: `[y_{l-1}[s] | input[s] (skip)]`.
fn layer_input(cfg: &DenseConfig, l: usize, input: &[f32], y: &[Vec<f32>], s: usize) -> Vec<f32> {
    let n_in = cfg.n_input as usize;
    let prev = cfg.layer_prev_width(l);
    let mut x: Vec<f32> = if l == 0 {
        input[s * n_in..(s + 1) * n_in].to_vec()
    } else {
        y[l - 1][s * prev..(s + 1) * prev].to_vec()
    };
    if cfg.layers[l].skip {
        x.extend_from_slice(&input[s * n_in..(s + 1) * n_in]);
    }
    x
}

/// Forward pass over `n` samples: `params` `[n_params]`, `input` `[n, n_input]`.
/// Each output starts from the bias and adds `W[o, i] x[i]` in order of `i`.
pub fn dense_forward(
    cfg: &DenseConfig,
    params: &[f32],
    input: &[f32],
    n: usize,
) -> DenseActivations {
    assert_eq!(params.len(), cfg.n_params(), "params length");
    assert!(input.len() >= n * cfg.n_input as usize, "input length");
    let mut y: Vec<Vec<f32>> = Vec::new();
    let mut z: Vec<Vec<f32>> = Vec::new();
    for (l, layer) in cfg.layers.iter().enumerate() {
        let (cols, rows) = cfg.layer_dims(l);
        let (w_off, b_off) = (cfg.weight_offset(l), cfg.bias_offset(l));
        let save_z = layer.activation.needs_pre_activation();
        let mut yl = vec![0.0f32; n * rows];
        let mut zl = if save_z {
            vec![0.0f32; n * rows]
        } else {
            Vec::new()
        };
        for s in 0..n {
            let x = layer_input(cfg, l, input, &y, s);
            for o in 0..rows {
                let mut acc = params[b_off + o];
                for (i, &xi) in x.iter().enumerate().take(cols) {
                    acc += params[w_off + o * cols + i] * xi;
                }
                yl[s * rows + o] = layer.activation.apply(acc);
                if save_z {
                    zl[s * rows + o] = acc;
                }
            }
        }
        y.push(yl);
        z.push(zl);
    }
    DenseActivations { y, z }
}

/// Backward pass over `n` samples from the forward's `saved` and the loss
/// gradient `d_output` `[n, n_output]`. Returns `(d_input [n, n_input],
/// d_params [n_params])`; `d_input` includes the skip connections' share.
/// `d_params` is this batch's gradient alone, summed over samples in f64 and
/// rounded to f32 (the most accurate reference; the kernels add it to their buffer).
pub fn dense_backward(
    cfg: &DenseConfig,
    params: &[f32],
    input: &[f32],
    saved: &DenseActivations,
    d_output: &[f32],
    n: usize,
) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(params.len(), cfg.n_params(), "params length");
    let n_in = cfg.n_input as usize;
    let mut d_input = vec![0.0f32; n * n_in];
    let mut d_params = vec![0.0f64; cfg.n_params()];
    let last = cfg.n_layers() - 1;
    for s in 0..n {
        // dy: gradient with respect to the current layer's output.
        let out = cfg.n_output() as usize;
        let mut dy: Vec<f32> = d_output[s * out..(s + 1) * out].to_vec();
        for l in (0..=last).rev() {
            let layer = &cfg.layers[l];
            let (cols, rows) = cfg.layer_dims(l);
            let (w_off, b_off) = (cfg.weight_offset(l), cfg.bias_offset(l));
            let delta: Vec<f32> = (0..rows)
                .map(|o| {
                    let k = s * rows + o;
                    let yv = saved.y[l][k];
                    let zv = if layer.activation.needs_pre_activation() {
                        saved.z[l][k]
                    } else {
                        0.0
                    };
                    dy[o] * layer.activation.derivative(zv, yv)
                })
                .collect();
            let x = layer_input(cfg, l, input, &saved.y, s);
            for o in 0..rows {
                d_params[b_off + o] += delta[o] as f64;
                for (i, &xi) in x.iter().enumerate() {
                    d_params[w_off + o * cols + i] += delta[o] as f64 * xi as f64;
                }
            }
            // Back through W, summed in order of o.
            let back: Vec<f32> = (0..cols)
                .map(|i| {
                    let mut acc = 0.0f32;
                    for (o, &d) in delta.iter().enumerate() {
                        acc += params[w_off + o * cols + i] * d;
                    }
                    acc
                })
                .collect();
            let prev = cfg.layer_prev_width(l);
            if layer.skip {
                for k in 0..n_in {
                    d_input[s * n_in + k] += back[prev + k];
                }
            }
            if l == 0 {
                for k in 0..n_in {
                    d_input[s * n_in + k] += back[k];
                }
            } else {
                dy = back[..prev].to_vec();
            }
        }
    }
    (d_input, d_params.into_iter().map(|v| v as f32).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::oracle::gradcheck::{assert_gradients, central_difference, weighted_sum};

    fn nets() -> Vec<DenseConfig> {
        let mut skip = DenseConfig::relu(5, 12, 3, 4, DenseActivation::Sigmoid);
        skip.layers[2].skip = true;
        vec![
            DenseConfig::relu(3, 16, 2, 3, DenseActivation::None),
            DenseConfig::siren(2, 16, 2, 3, 30.0, DenseActivation::None),
            skip,
        ]
    }

    #[test]
    fn backward_matches_finite_differences() {
        let mut rng = Rng::new(5);
        for cfg in nets() {
            cfg.validate().unwrap();
            let n = 3;
            let params = cfg.init_params(&mut rng);
            let input = rng.vec(n * cfg.n_input as usize, -0.5, 0.5);
            let w = rng.vec(n * cfg.n_output() as usize, -1.0, 1.0);
            let saved = dense_forward(&cfg, &params, &input, n);
            let (d_in, d_p) = dense_backward(&cfg, &params, &input, &saved, &w, n);
            let loss_p = |p: &[f32]| weighted_sum(dense_forward(&cfg, p, &input, n).output(), &w);
            let idx: Vec<usize> = (0..cfg.n_params()).step_by(7).collect();
            let num = central_difference(&params, &idx, 1e-3, loss_p);
            let ana: Vec<f32> = idx.iter().map(|&i| d_p[i]).collect();
            // Sine layers with w0 = 30 curve fast: a looser relative bound.
            assert_gradients(&format!("{cfg:?} params"), &ana, &num, 1e-3, 3e-2);
            let loss_x = |x: &[f32]| weighted_sum(dense_forward(&cfg, &params, x, n).output(), &w);
            let idx: Vec<usize> = (0..input.len()).collect();
            let num = central_difference(&input, &idx, 1e-3, loss_x);
            assert_gradients(&format!("{cfg:?} input"), &d_in, &num, 1e-3, 3e-2);
        }
    }

    #[test]
    fn siren_init_follows_the_paper() {
        let cfg = DenseConfig::siren(2, 256, 3, 3, 30.0, DenseActivation::None);
        let p = cfg.init_params(&mut Rng::new(1));
        let first = &p[..cfg.bias_offset(0)];
        assert!(first.iter().all(|v| v.abs() <= 0.5));
        assert!(first.iter().any(|v| v.abs() > 0.45));
        let (i1, o1) = cfg.layer_dims(1);
        let w1 = &p[cfg.weight_offset(1)..cfg.weight_offset(1) + i1 * o1];
        let bound = (6.0f32 / 256.0).sqrt() / 30.0;
        assert!(w1.iter().all(|v| v.abs() <= bound));
        assert!(w1.iter().any(|v| v.abs() > 0.9 * bound));
    }

    #[test]
    fn layout_offsets() {
        let mut cfg = DenseConfig::relu(4, 8, 2, 3, DenseActivation::None);
        cfg.layers[1].skip = true;
        assert_eq!(cfg.layer_dims(1), (12, 8));
        assert_eq!(cfg.bias_offset(0), 32);
        assert_eq!(cfg.weight_offset(1), 40);
        assert_eq!(cfg.n_params(), 40 + 8 * 13 + 3 * 9);
    }
}
