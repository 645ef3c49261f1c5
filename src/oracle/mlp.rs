//! Oracle of the fully fused MLP (`glsl/mlp_forward.comp`, `glsl/mlp_inference.comp`,
//! `glsl/mlp_backward_atomic.comp`, `glsl/mlp_backward_partials.comp`): plain loops,
//! one sample at a time, in the kernels' order of operations.
//!
//! The network is tiny-cuda-nn's `FullyFusedMLP`: no biases, ReLU after every
//! hidden layer, an optional output activation.
//!
//! Weights are one flat f32 buffer of `n_layers()` = `n_hidden_layers + 1`
//! row-major matrices, `W[o * cols + i]` maps input `i` to output `o`:
//! layer 0 is `[H, in]`, layers `1..n_hidden_layers` are `[H, H]`, the last
//! is `[out, H]` (see [`MlpConfig::layer_offset`] and [`MlpConfig::layer_shape`]).

use crate::error::{Error, Result};
use crate::rng::Rng;

/// Hidden-layer activation. Only ReLU, as tiny-cuda-nn's fully fused MLP uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum Activation {
    /// `max(x, 0)`.
    #[default]
    ReLU,
}

/// Activation applied to the network's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum OutputActivation {
    /// The identity.
    #[default]
    None,
    /// `1 / (1 + exp(-x))`.
    Sigmoid,
    /// `exp(x)`.
    Exponential,
}

impl OutputActivation {
    /// The code the kernels take in their push constants (`out_act`).
    pub fn code(self) -> u32 {
        match self {
            OutputActivation::None => 0,
            OutputActivation::Sigmoid => 1,
            OutputActivation::Exponential => 2,
        }
    }

    /// The activation of a pre-activation `x`.
    pub fn apply(self, x: f32) -> f32 {
        match self {
            OutputActivation::None => x,
            OutputActivation::Sigmoid => 1.0 / (1.0 + (-x).exp()),
            OutputActivation::Exponential => x.exp(),
        }
    }

    /// The derivative, written in terms of the activation's output `y`
    /// (which the forward pass saved): 1, `y (1 - y)`, `y`.
    pub fn derivative_from_output(self, y: f32) -> f32 {
        match self {
            OutputActivation::None => 1.0,
            OutputActivation::Sigmoid => y * (1.0 - y),
            OutputActivation::Exponential => y,
        }
    }
}

/// Hidden widths the kernels are built for (a specialization constant each).
pub const SUPPORTED_WIDTHS: [u32; 4] = [16, 32, 64, 128];
/// Largest input and output width.
pub const MAX_IO_DIMS: u32 = 64;
/// Largest number of hidden layers.
pub const MAX_HIDDEN_LAYERS: u32 = 8;

/// A fully fused MLP, with tiny-cuda-nn's key names, e.g.
/// `{"n_input_dims": 32, "n_output_dims": 16, "n_neurons": 64, "n_hidden_layers": 1,
///   "activation": "ReLU", "output_activation": "None"}`.
/// Unknown keys (such as `"otype": "FullyFusedMLP"`) are ignored; `activation`
/// and `output_activation` default to `"ReLU"` and `"None"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct MlpConfig {
    /// Input width, 1 to 64.
    #[serde(rename = "n_input_dims")]
    pub n_input: u32,
    /// Output width, 1 to 64.
    #[serde(rename = "n_output_dims")]
    pub n_output: u32,
    /// Hidden width: 16, 32, 64 or 128.
    pub n_neurons: u32,
    /// Hidden layers, 1 to 8.
    pub n_hidden_layers: u32,
    /// Hidden activation (`"ReLU"`).
    #[serde(default)]
    pub activation: Activation,
    /// Output activation (`"None"`, `"Sigmoid"` or `"Exponential"`).
    #[serde(default)]
    pub output_activation: OutputActivation,
}

impl MlpConfig {
    /// A ReLU network `n_input -> n_neurons x n_hidden_layers -> n_output`.
    pub fn new(
        n_input: u32,
        n_neurons: u32,
        n_hidden_layers: u32,
        n_output: u32,
        output_activation: OutputActivation,
    ) -> Self {
        MlpConfig {
            n_input,
            n_output,
            n_neurons,
            n_hidden_layers,
            activation: Activation::ReLU,
            output_activation,
        }
    }

    /// Checks the shape against what the kernels support; the error says what to change.
    pub fn validate(&self) -> Result<()> {
        if !SUPPORTED_WIDTHS.contains(&self.n_neurons) {
            return Err(Error::Invalid(format!(
                "MLP n_neurons = {} is not supported: set it to 16, 32, 64 or 128",
                self.n_neurons
            )));
        }
        if !(1..=MAX_HIDDEN_LAYERS).contains(&self.n_hidden_layers) {
            return Err(Error::Invalid(format!(
                "MLP n_hidden_layers = {} is not supported: set it between 1 and {MAX_HIDDEN_LAYERS}",
                self.n_hidden_layers
            )));
        }
        if !(1..=MAX_IO_DIMS).contains(&self.n_input) {
            return Err(Error::Invalid(format!(
                "MLP n_input_dims = {} is not supported: set it between 1 and {MAX_IO_DIMS} \
                 (reduce the encoding's output width)",
                self.n_input
            )));
        }
        if !(1..=MAX_IO_DIMS).contains(&self.n_output) {
            return Err(Error::Invalid(format!(
                "MLP n_output_dims = {} is not supported: set it between 1 and {MAX_IO_DIMS} \
                 (split the output over several networks)",
                self.n_output
            )));
        }
        Ok(())
    }

    /// Weight matrices: `n_hidden_layers + 1`.
    pub fn n_layers(&self) -> usize {
        self.n_hidden_layers as usize + 1
    }

    /// `(rows, cols)` = `(fan_out, fan_in)` of weight matrix `layer`.
    pub fn layer_shape(&self, layer: usize) -> (usize, usize) {
        assert!(layer < self.n_layers(), "layer {layer} out of range");
        let h = self.n_neurons as usize;
        let rows = if layer + 1 == self.n_layers() {
            self.n_output as usize
        } else {
            h
        };
        let cols = if layer == 0 { self.n_input as usize } else { h };
        (rows, cols)
    }

    /// Offset (in floats) of weight matrix `layer` in the flat buffer;
    /// `layer_offset(n_layers())` is [`MlpConfig::n_params`].
    pub fn layer_offset(&self, layer: usize) -> usize {
        assert!(layer <= self.n_layers(), "layer {layer} out of range");
        (0..layer)
            .map(|l| {
                let (r, c) = self.layer_shape(l);
                r * c
            })
            .sum()
    }

    /// Total number of weights.
    pub fn n_params(&self) -> usize {
        self.layer_offset(self.n_layers())
    }

    /// Floats of saved hidden activations for `n` samples: `[n_hidden_layers, n, H]`.
    pub fn activations_len(&self, n: usize) -> usize {
        self.n_hidden_layers as usize * n * self.n_neurons as usize
    }

    /// Random weights: layers followed by a ReLU (all but the last) are
    /// Kaiming-uniform, `U(-sqrt(6 / fan_in), sqrt(6 / fan_in))`; the output
    /// layer is Xavier-uniform, `U(-sqrt(6 / (fan_in + fan_out)), ...)`.
    pub fn init_params(&self, rng: &mut Rng) -> Vec<f32> {
        let mut w = Vec::with_capacity(self.n_params());
        for l in 0..self.n_layers() {
            let (rows, cols) = self.layer_shape(l);
            let bound = if l + 1 == self.n_layers() {
                (6.0 / (rows + cols) as f32).sqrt()
            } else {
                (6.0 / cols as f32).sqrt()
            };
            w.extend((0..rows * cols).map(|_| rng.range(-bound, bound)));
        }
        w
    }
}

/// `y[o] = sum_i w[o * cols + i] * x[i]`, summed in order of `i`.
fn matvec(w: &[f32], x: &[f32], rows: usize) -> Vec<f32> {
    let cols = x.len();
    (0..rows)
        .map(|o| {
            let mut acc = 0.0f32;
            for i in 0..cols {
                acc += w[o * cols + i] * x[i];
            }
            acc
        })
        .collect()
}

/// Forward pass over `n` samples.
///
/// `weights`: [n_params] f32; `input`: [n, in] f32.
/// Returns `(output [n, out] after the output activation,
/// activations [n_hidden_layers, n, H] after each hidden ReLU)`.
pub fn mlp_forward(
    cfg: &MlpConfig,
    weights: &[f32],
    input: &[f32],
    n: usize,
) -> (Vec<f32>, Vec<f32>) {
    let (n_in, n_out, h) = (
        cfg.n_input as usize,
        cfg.n_output as usize,
        cfg.n_neurons as usize,
    );
    assert_eq!(weights.len(), cfg.n_params(), "weights length");
    assert!(input.len() >= n * n_in, "input length");
    let mut output = vec![0.0f32; n * n_out];
    let mut activations = vec![0.0f32; cfg.activations_len(n)];
    for s in 0..n {
        let mut x: Vec<f32> = input[s * n_in..(s + 1) * n_in].to_vec();
        for l in 0..cfg.n_hidden_layers as usize {
            let w = &weights[cfg.layer_offset(l)..cfg.layer_offset(l + 1)];
            x = matvec(w, &x, h).into_iter().map(|v| v.max(0.0)).collect();
            activations[(l * n + s) * h..(l * n + s + 1) * h].copy_from_slice(&x);
        }
        let last = cfg.n_layers() - 1;
        let w = &weights[cfg.layer_offset(last)..cfg.layer_offset(last + 1)];
        for (j, v) in matvec(w, &x, n_out).into_iter().enumerate() {
            output[s * n_out + j] = cfg.output_activation.apply(v);
        }
    }
    (output, activations)
}

/// Backward pass over `n` samples, from the forward pass's `activations` and
/// `output` and the loss gradient `d_output` ([n, out] f32).
///
/// Returns `(d_input [n, in], d_weights [n_params])`. `d_weights` is this
/// batch's gradient alone (the kernel adds it to its buffer); it is summed
/// over samples in f64, then rounded to f32, as the most accurate reference.
pub fn mlp_backward(
    cfg: &MlpConfig,
    weights: &[f32],
    input: &[f32],
    activations: &[f32],
    output: &[f32],
    d_output: &[f32],
    n: usize,
) -> (Vec<f32>, Vec<f32>) {
    let (n_in, n_out, h) = (
        cfg.n_input as usize,
        cfg.n_output as usize,
        cfg.n_neurons as usize,
    );
    assert_eq!(weights.len(), cfg.n_params(), "weights length");
    assert!(input.len() >= n * n_in, "input length");
    assert!(
        activations.len() >= cfg.activations_len(n),
        "activations length"
    );
    assert!(output.len() >= n * n_out && d_output.len() >= n * n_out);
    let mut d_input = vec![0.0f32; n * n_in];
    let mut d_weights = vec![0.0f64; cfg.n_params()];
    for s in 0..n {
        // Gradient with respect to the output layer's pre-activation.
        let mut delta: Vec<f32> = (0..n_out)
            .map(|j| {
                let k = s * n_out + j;
                d_output[k] * cfg.output_activation.derivative_from_output(output[k])
            })
            .collect();
        for l in (0..cfg.n_layers()).rev() {
            let (rows, cols) = cfg.layer_shape(l);
            let off = cfg.layer_offset(l);
            // This layer's input: the network input or the previous hidden activation.
            let a: &[f32] = if l == 0 {
                &input[s * n_in..(s + 1) * n_in]
            } else {
                &activations[((l - 1) * n + s) * h..((l - 1) * n + s + 1) * h]
            };
            for o in 0..rows {
                for i in 0..cols {
                    d_weights[off + o * cols + i] += delta[o] as f64 * a[i] as f64;
                }
            }
            // Back through the matrix (summed in order of o), then through the
            // ReLU that produced `a` (its derivative is 1 where a > 0).
            let mut back = vec![0.0f32; cols];
            for (i, b) in back.iter_mut().enumerate() {
                let mut acc = 0.0f32;
                for o in 0..rows {
                    acc += weights[off + o * cols + i] * delta[o];
                }
                *b = if l == 0 || a[i] > 0.0 { acc } else { 0.0 };
            }
            if l == 0 {
                d_input[s * n_in..(s + 1) * n_in].copy_from_slice(&back);
            }
            delta = back;
        }
    }
    (d_input, d_weights.into_iter().map(|v| v as f32).collect())
}
