//! GLSL generated for one MLP shape, laid out for lavapipe's execution model
//! (see `shared/LAVAPIPE.md`); plain `std` and [`BatchLayout`], no other dependency.
//!
//! Network: tiny-cuda-nn's fully fused MLP (no biases, ReLU after every hidden
//! layer, an optional output activation), weights in the flat layout of
//! `crate::oracle::mlp::MlpConfig`: layer 0 `[H, in]` row-major `W[o * in + i]`,
//! then `n_hidden_layers - 1` matrices `[H, H]`, then the output layer `[out, H]`.
//!
//! Memory: weights are read through a `buffer_reference` pointer passed in push
//! constants, each at a literal offset (one scalar load and a broadcast, no
//! bounds-check branch). Per-sample rows (inputs, activations, gradients) that
//! a kernel only reads, in rows of a multiple of 4 floats, are fetched from
//! uniform texel buffers (`texelFetch` of `R32G32B32A32_SFLOAT`: one vector
//! gather on lavapipe, 1.4-2.5x faster kernels than storage-buffer loads;
//! `VKNERF_MLP_FAST_TEXEL=0` turns it off). Stores, and other rows, go through
//! storage buffers (on lavapipe a lane-dependent address is a loop over the 8
//! lanes per component, measured 6x slower through a buffer device address), as
//! `vec4` where a row holds a multiple of 4 floats; inside the weight-gradient
//! kernels' sample loops as `u64vec2` (two floats per lane loop instead of one).
//! `VKNERF_MLP_FAST_MEM=f32` generates `vec4` everywhere, `=u64` `u64vec2` everywhere.
//!
//! - [`generate_forward`]: lane = sample. Straight-line code, no loop, no array,
//!   no `if`: the sample index is clamped to `n - 1` (surplus lanes redo the last
//!   sample and store the same values), every weight is read at a literal offset,
//!   activations are named scalars, each layer is computed 8 outputs at a time
//!   ([`CHUNK`] named accumulators, then one multiply-add per output for each
//!   input in order), and every stored value goes through `opaque_store_value`.
//!   The shape's [`Layout`] can give each invocation several samples (each
//!   weight load then serves one multiply-add per sample), another chunk size,
//!   and per-32 base pointers for the weights ([`based_weights`], the CPU default).
//! - [`generate_backward`]: the same mapping for the data gradient: from the
//!   output, `d_output` and the saved activations it computes each layer's
//!   pre-activation gradient `delta_l` (stored for the weight gradient) and
//!   `d_input` (overwritten).
//! - [`generate_weight_grad`]: `dW_l = sum_s delta_l[s]^T a_l[s]` for a block of
//!   weight rows. Lane = sample again, but each invocation walks a tile of
//!   samples in a loop (the body holds only per-lane loads and arithmetic, no
//!   weight loads, so nothing is lost to lavapipe's loop masking but the loads'
//!   lane loops), keeping one lane-local partial sum per weight. After the loop
//!   an 8-lane transpose-reduce (3 butterfly stages of select + shuffle + add)
//!   leaves lane `k` of each group holding the subgroup's sum for weight
//!   `group + k`, and the workgroup (one subgroup of 8 invocations) adds it to
//!   `d_weights` with one float atomic per weight ([`GradVariant::Atomic`]) or
//!   stores it in its own row of a partials buffer ([`GradVariant::Partials`],
//!   summed in a fixed order by [`generate_sum_partials`]).
//! - [`generate_backward_fused`]: both gradients in one kernel (weights
//!   preloaded into named scalars before the sample loop, deltas never stored);
//!   fewer memory operations, but a compile time that grows steeply with the
//!   network (see `mlp_fast::GradTuning::fused`).

use super::BatchLayout;
use std::fmt::Write as _;

/// Outputs computed together as named accumulators.
pub const CHUNK: usize = 8;
/// Invocations per workgroup of the weight-gradient kernels (one subgroup of 8:
/// the transpose-reduce works on 8 lanes).
pub const GRAD_LANES: u32 = 8;
/// Most hidden layers the push-constant blocks have room for.
pub const MAX_HIDDEN_LAYERS: u32 = 8;

/// Activation of the output layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OutputAct {
    /// Identity.
    None,
    /// `1 / (1 + exp(-x))`.
    Sigmoid,
    /// `exp(x)`.
    Exponential,
}

/// The network shape a kernel is generated for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shape {
    /// Input width.
    pub n_input: u32,
    /// Hidden width (a multiple of 8).
    pub n_neurons: u32,
    /// Hidden layers (1 to [`MAX_HIDDEN_LAYERS`]).
    pub n_hidden_layers: u32,
    /// Output width.
    pub n_output: u32,
    /// Output activation.
    pub output_activation: OutputAct,
    /// Whether the forward pass stores the hidden activations `[n_hidden_layers, n, H]`.
    pub save_activations: bool,
    /// Lane mapping and weight reads of the forward kernels.
    pub layout: Layout,
    /// Layout of the input `[n, n_input]` the forward and weight-gradient
    /// kernels read ([`BatchLayout::Quads`] needs `n_input` a multiple of 4).
    /// The other per-sample buffers are rows.
    pub input_layout: BatchLayout,
}

/// How the forward kernels map samples to lanes and read weights. Every
/// layout computes the same sums in the same order (bit-identical results).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Layout {
    /// Samples per invocation: each weight load is shared by this many
    /// multiply-adds (invocation `g` takes samples `g * spl .. g * spl + spl`,
    /// clamped to `n - 1`).
    pub samples_per_lane: u32,
    /// Outputs of a layer computed together, as named accumulators per sample.
    pub chunk: u32,
    /// Weights through one base pointer per [`BASE_SPAN`] ([`based_weights`]).
    pub based_weights: bool,
}

impl Layout {
    /// One sample per lane, [`CHUNK`] outputs at a time, one weight pointer:
    /// the plain mapping, for GPUs (only its correctness is tested: on lavapipe).
    pub const PLAIN: Layout = Layout {
        samples_per_lane: 1,
        chunk: CHUNK as u32,
        based_weights: false,
    };
    /// For lavapipe: the plain mapping with based weights (1.02-1.15x on the
    /// forward kernels of the 64-wide networks on a Zen 2, in paired runs).
    /// Two samples per lane measured no faster on the density network
    /// (32 -> 64 -> 16).
    pub const CPU: Layout = Layout {
        samples_per_lane: 1,
        chunk: CHUNK as u32,
        based_weights: true,
    };
    /// For lavapipe, networks of two or more hidden layers: two samples per
    /// lane, chunks of 6 (12 accumulators, 2 inputs and a weight in the 16
    /// vector registers), based weights. The colour network's inference
    /// (32 -> 64 x 2 -> 3, sigmoid) measured 1.1x faster than with [`Layout::CPU`]
    /// (once the output activations were tied, see [`emit_network_multi`]).
    pub const CPU_DEEP: Layout = Layout {
        samples_per_lane: 2,
        chunk: 6,
        based_weights: true,
    };
}

/// How the weight-gradient kernel adds its workgroups' sums together.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GradVariant {
    /// `atomicAdd` on f32 into `d_weights` (needs `shaderBufferFloat32AtomicAdd`).
    Atomic,
    /// Each workgroup stores its sums in row `workgroup` of a `[groups, n_params]`
    /// buffer; [`generate_sum_partials`] adds the rows to `d_weights`.
    Partials,
}

/// Rows `rows.0 .. rows.1` of weight matrix `layer`: one weight-gradient kernel's share.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct GradBlock {
    /// Weight matrix index (0 = input layer, `n_hidden_layers` = output layer).
    pub layer: usize,
    /// First and one-past-last row.
    pub rows: (usize, usize),
}

impl Shape {
    /// Weight matrices.
    pub fn n_layers(&self) -> usize {
        self.n_hidden_layers as usize + 1
    }

    /// `(rows, cols)` of matrix `l`.
    pub fn layer_shape(&self, l: usize) -> (usize, usize) {
        let h = self.n_neurons as usize;
        let rows = if l + 1 == self.n_layers() {
            self.n_output as usize
        } else {
            h
        };
        let cols = if l == 0 { self.n_input as usize } else { h };
        (rows, cols)
    }

    /// Offset of matrix `l` in the flat weights.
    pub fn layer_offset(&self, l: usize) -> usize {
        (0..l)
            .map(|k| {
                let (r, c) = self.layer_shape(k);
                r * c
            })
            .sum()
    }

    /// Total weights.
    pub fn n_params(&self) -> usize {
        self.layer_offset(self.n_layers())
    }

    /// Multiply-adds per sample of one forward pass.
    pub fn macs_per_sample(&self) -> usize {
        self.n_params()
    }

    /// Whether the generators support the shape; the error says what to change.
    pub fn check(&self) -> Result<(), String> {
        if self.n_neurons == 0 || !self.n_neurons.is_multiple_of(8) {
            return Err(format!(
                "generated MLP: n_neurons = {} must be a positive multiple of 8",
                self.n_neurons
            ));
        }
        if !(1..=MAX_HIDDEN_LAYERS).contains(&self.n_hidden_layers) {
            return Err(format!(
                "generated MLP: n_hidden_layers = {} must be 1 to {MAX_HIDDEN_LAYERS}",
                self.n_hidden_layers
            ));
        }
        if self.n_input == 0 || self.n_output == 0 {
            return Err("generated MLP: n_input and n_output must be positive".into());
        }
        if !self.input_layout.supports(self.n_input as usize) {
            return Err(format!(
                "generated MLP: a {:?} input needs n_input = {} a multiple of 4",
                self.input_layout, self.n_input
            ));
        }
        if self.layout.samples_per_lane == 0 || self.layout.chunk == 0 {
            return Err(format!(
                "generated MLP: samples_per_lane = {} and chunk = {} must be positive",
                self.layout.samples_per_lane, self.layout.chunk
            ));
        }
        Ok(())
    }

    /// Splits the weight gradient into kernels of at most about `max_weights`
    /// weights each: whole layers where they fit, else blocks of rows (a
    /// multiple of 8 rows, so every block is a whole number of 8-weight groups).
    pub fn grad_blocks(&self, max_weights: usize) -> Vec<GradBlock> {
        let mut out = Vec::new();
        for l in 0..self.n_layers() {
            let (rows, cols) = self.layer_shape(l);
            let per = if rows * cols <= max_weights || rows % 8 != 0 {
                rows
            } else {
                ((max_weights / cols) / 8 * 8).clamp(8, rows)
            };
            let mut r = 0;
            while r < rows {
                let e = (r + per).min(rows);
                out.push(GradBlock {
                    layer: l,
                    rows: (r, e),
                });
                r = e;
            }
        }
        out
    }
}

pub(crate) const HEADER: &str = "#version 460
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_shuffle : require
";

pub(crate) const REFS: &str =
    "layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(buffer_reference, std430, buffer_reference_align = 4) buffer F { float v[]; };
layout(buffer_reference, std430, buffer_reference_align = 16) buffer F4 { vec4 v[]; };
";

/// How rows of per-sample data are moved. llvmpipe turns every load or store
/// of a lane-dependent address into a loop over the 8 lanes *per component*, so
/// a vec4 costs four such loops; 64-bit components move two floats per loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum RowForm {
    /// `u64vec2` (4 floats, 2 lane loops): rows of a multiple of 4 floats.
    Quad64,
    /// `vec4` (4 floats, 4 lane loops).
    Vec4,
    /// `float`: other rows.
    Scalar,
}

/// Whether read-only rows of a multiple of 4 floats are fetched through
/// uniform texel buffers of `R32G32B32A32_SFLOAT` with `texelFetch`. On
/// lavapipe a texel fetch at lane-dependent coordinates is one vector gather,
/// where a storage-buffer load is a loop over the lanes with a bounds check per
/// lane: it measured 1.5-2x faster for the whole forward pass. (Stores stay in
/// storage buffers: `imageStore` to a storage texel buffer measured slower.)
/// `VKNERF_MLP_FAST_TEXEL=0` turns it off.
fn texel_loads() -> bool {
    std::env::var("VKNERF_MLP_FAST_TEXEL").map_or(true, |v| v != "0")
}

/// Whether [`emit_ssbo`] declared `buf` of the kernel being generated as a
/// uniform texel buffer of 4-float texels.
pub(crate) fn is_texel(buf: &str) -> bool {
    TEXEL_BUFS.with(|t| t.borrow().contains(buf))
}

/// Emits `texelFetch`es of texels `k0..k1` after texel `base` (a GLSL
/// expression) of texel buffer `buf` into named scalars `name(4 k + c)`, each
/// texel times `sc` (`""` or `" * m"`).
pub(crate) fn emit_texel_loads(
    s: &mut String,
    buf: &str,
    base: &str,
    (k0, k1): (usize, usize),
    sc: &str,
    name: &dyn Fn(usize) -> String,
) {
    for k in k0..k1 {
        let t = format!("{}_v", name(4 * k));
        let _ = writeln!(
            s,
            "    vec4 {t} = texelFetch({buf}, int({base} + {k}u)){sc};"
        );
        for (c, comp) in ["x", "y", "z", "w"].iter().enumerate() {
            let _ = writeln!(s, "    float {} = {t}.{comp};", name(4 * k + c));
        }
    }
}

/// The bindings a generated kernel declares as uniform texel buffers (read
/// from its source, as [`emit_ssbo`] writes them).
pub fn texel_bindings(src: &str) -> Vec<u32> {
    src.lines()
        .filter(|l| l.contains("uniform samplerBuffer"))
        .filter_map(|l| {
            let rest = &l[l.find("binding = ")? + "binding = ".len()..];
            rest[..rest.find(')')?].trim().parse().ok()
        })
        .collect()
}

/// Declares the texel bindings of generated kernel `src` on `desc`.
pub fn declare_texel_bindings<'a>(
    mut desc: crate::vk::PipelineDesc<'a>,
    src: &str,
) -> crate::vk::PipelineDesc<'a> {
    for b in texel_bindings(src) {
        desc = desc.uniform_texel(b, ash::vk::Format::R32G32B32A32_SFLOAT);
    }
    desc
}

thread_local! {
    /// Whether the kernel being generated moves rows in 64-bit components: yes
    /// inside the sample loops of the weight-gradient kernels (where it measured
    /// up to 2.5x faster), no in the straight-line kernels (where the packing
    /// made the forward ~1.5x slower).
    static WIDE_ROWS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

thread_local! {
    /// The buffers of the kernel being generated laid out in
    /// [`BatchLayout::Quads`] (set by [`emit_input_ssbo`]).
    static QUAD_BUFS: std::cell::RefCell<std::collections::HashSet<String>> =
        std::cell::RefCell::new(std::collections::HashSet::new());
    /// The buffers of the kernel being generated that [`emit_ssbo`] declared
    /// as uniform texel buffers.
    static TEXEL_BUFS: std::cell::RefCell<std::collections::HashSet<String>> =
        std::cell::RefCell::new(std::collections::HashSet::new());
}

pub(crate) fn set_wide_rows(wide: bool) {
    WIDE_ROWS.with(|w| w.set(wide));
}

pub(crate) fn row_form(row_floats: usize, store: bool) -> RowForm {
    let mode = std::env::var("VKNERF_MLP_FAST_MEM").unwrap_or_default();
    let wide = match mode.as_str() {
        "f32" => false,
        "loads" => !store || WIDE_ROWS.with(|w| w.get()),
        "u64" => true,
        _ => WIDE_ROWS.with(|w| w.get()),
    };
    if !row_floats.is_multiple_of(4) {
        RowForm::Scalar
    } else if wide {
        RowForm::Quad64
    } else {
        RowForm::Vec4
    }
}

/// Declares storage buffer `binding` as block instance `name`, viewed in the
/// [`RowForm`] of rows of `row_floats` floats.
pub(crate) fn emit_ssbo(
    s: &mut String,
    binding: usize,
    name: &str,
    row_floats: usize,
    access: &str,
) {
    let texel = access == "readonly" && row_floats.is_multiple_of(4) && texel_loads();
    TEXEL_BUFS.with(|t| {
        let mut t = t.borrow_mut();
        if texel {
            t.insert(name.to_string());
        } else {
            t.remove(name);
        }
    });
    if texel {
        let _ = writeln!(
            s,
            "layout(set = 0, binding = {binding}) uniform samplerBuffer {name};"
        );
        return;
    }
    let ty = match row_form(row_floats, access.contains("writeonly")) {
        RowForm::Quad64 => "u64vec2",
        RowForm::Vec4 => "vec4",
        RowForm::Scalar => "float",
    };
    let _ = writeln!(
        s,
        "layout(std430, set = 0, binding = {binding}) {access} buffer B_{name} {{ {ty} v[]; }} {name};"
    );
}

/// Declares the network input `bx` at `binding`, in `shape.input_layout`.
fn emit_input_ssbo(s: &mut String, binding: usize, shape: &Shape) {
    emit_ssbo(s, binding, "bx", shape.n_input as usize, "readonly");
    QUAD_BUFS.with(|q| {
        let mut q = q.borrow_mut();
        if shape.input_layout == BatchLayout::Quads {
            q.insert("bx".to_string());
        } else {
            q.remove("bx");
        }
    });
}

/// Emits loads of floats `k0..k1` of row `row` (a GLSL expression) of a buffer
/// of rows of `count` floats into named scalars `name(k)`, each multiplied by
/// `scale` if given (`k0`, `k1` multiples of 4 for 4-float forms).
pub(crate) fn emit_load_part(
    s: &mut String,
    buf: &str,
    row: &str,
    count: usize,
    (k0, k1): (usize, usize),
    scale: Option<&str>,
    name: &dyn Fn(usize) -> String,
) {
    let sc = scale.map(|m| format!(" * {m}")).unwrap_or_default();
    if QUAD_BUFS.with(|q| q.borrow().contains(buf)) {
        // Quad k of sample `row` is 4-float group k * n + row (BatchLayout::Quads).
        for k in k0 / 4..k1 / 4 {
            let t = format!("{}_v", name(4 * k));
            let at = format!("{k}u * pc.n + ({row})");
            let load = if is_texel(buf) {
                format!("texelFetch({buf}, int({at}))")
            } else if row_form(count, false) == RowForm::Quad64 {
                let _ = writeln!(s, "    u64vec2 {t}_u = {buf}.v[{at}];");
                format!("uintBitsToFloat(uvec4(unpackUint2x32({t}_u.x), unpackUint2x32({t}_u.y)))")
            } else {
                format!("{buf}.v[{at}]")
            };
            let _ = writeln!(s, "    vec4 {t} = {load}{sc};");
            for (c, comp) in ["x", "y", "z", "w"].iter().enumerate() {
                let _ = writeln!(s, "    float {} = {t}.{comp};", name(4 * k + c));
            }
        }
        return;
    }
    if is_texel(buf) {
        let base = format!("({row}) * {}u", count / 4);
        emit_texel_loads(s, buf, &base, (k0 / 4, k1 / 4), &sc, name);
        return;
    }
    match row_form(count, false) {
        RowForm::Quad64 | RowForm::Vec4 => {
            let q = count / 4;
            for k in k0 / 4..k1 / 4 {
                let t = format!("{}_v", name(4 * k));
                if row_form(count, false) == RowForm::Quad64 {
                    let _ = writeln!(s, "    u64vec2 {t}_u = {buf}.v[({row}) * {q}u + {k}u];");
                    let _ = writeln!(
                        s,
                        "    vec4 {t} = uintBitsToFloat(uvec4(unpackUint2x32({t}_u.x), unpackUint2x32({t}_u.y))){sc};"
                    );
                } else {
                    let _ = writeln!(s, "    vec4 {t} = {buf}.v[({row}) * {q}u + {k}u]{sc};");
                }
                for (c, comp) in ["x", "y", "z", "w"].iter().enumerate() {
                    let _ = writeln!(s, "    float {} = {t}.{comp};", name(4 * k + c));
                }
            }
        }
        RowForm::Scalar => {
            for k in k0..k1 {
                let _ = writeln!(
                    s,
                    "    float {} = {buf}.v[({row}) * {count}u + {k}u]{sc};",
                    name(k)
                );
            }
        }
    }
}

/// Emits loads of a whole row of `count` floats into named scalars `name(k)`.
pub(crate) fn emit_load_row(
    s: &mut String,
    buf: &str,
    row: &str,
    count: usize,
    name: &dyn Fn(usize) -> String,
) {
    emit_load_part(s, buf, row, count, (0, count), None, name);
}

/// Emits stores of named scalars `name(k)` as row `row` of `count` floats,
/// each through `opaque_store_value`.
pub(crate) fn emit_store_row(
    s: &mut String,
    buf: &str,
    row: &str,
    count: usize,
    name: &dyn Fn(usize) -> String,
) {
    match row_form(count, true) {
        RowForm::Quad64 | RowForm::Vec4 => {
            let q = count / 4;
            for k in 0..q {
                let v = format!(
                    "opaque_store_value(vec4({}, {}, {}, {}), pc.zero)",
                    name(4 * k),
                    name(4 * k + 1),
                    name(4 * k + 2),
                    name(4 * k + 3)
                );
                if row_form(count, true) == RowForm::Quad64 {
                    let t = format!("{}_s", name(4 * k));
                    let _ = writeln!(s, "    uvec4 {t} = floatBitsToUint({v});");
                    let _ = writeln!(
                        s,
                        "    {buf}.v[({row}) * {q}u + {k}u] = u64vec2(packUint2x32({t}.xy), packUint2x32({t}.zw));"
                    );
                } else {
                    let _ = writeln!(s, "    {buf}.v[({row}) * {q}u + {k}u] = {v};");
                }
            }
        }
        RowForm::Scalar => {
            for k in 0..count {
                let _ = writeln!(
                    s,
                    "    {buf}.v[({row}) * {count}u + {k}u] = opaque_store_value({}, pc.zero);",
                    name(k)
                );
            }
        }
    }
}

/// `out[r] = sum_c w[off + r * cols + c] * inp[c]` (in order of c), computed
/// [`CHUNK`] outputs at a time, weight `i` of the flat buffer written as
/// `weight(i)`; `transpose` reads `w[off + c * rows + r]` instead (the
/// backward's `W^T delta`, `rows` = the matrix's cols).
#[allow(clippy::too_many_arguments)]
fn emit_matvec_w(
    s: &mut String,
    off: usize,
    rows: usize,
    cols: usize,
    transpose: bool,
    inp: &dyn Fn(usize) -> String,
    out: &dyn Fn(usize) -> String,
    weight: &dyn Fn(usize) -> String,
) {
    emit_matvec_multi(
        s,
        off,
        (rows, cols),
        transpose,
        (1, CHUNK),
        &|_, c| inp(c),
        &|_, r| out(r),
        &mut |_, i| weight(i),
    );
}

/// Emits weight `i`'s GLSL expression, first writing any declaration it
/// needs (a base pointer) to the source.
pub type WeightSrc<'a> = &'a mut dyn FnMut(&mut String, usize) -> String;

/// An owned weight emitter (see [`WeightSrc`]).
pub type WeightFn = Box<dyn FnMut(&mut String, usize) -> String>;

/// Weights read through base pointers, one per [`BASE_SPAN`] weights, each
/// weight at a small literal offset from its base: `{tag}{b}.v[i % BASE_SPAN]`
/// with `F {tag}{b} = F(ptr + b * BASE_SPAN * 4 * (zero + 1))`, declared at the
/// first use. The `zero + 1` (`zero` a push constant that is 0 at run time)
/// keeps the compiler from folding every base into one: on lavapipe each
/// weight is a broadcast load, and with its own base its x86 encoding takes a
/// one-byte instead of a four-byte displacement (6 instead of 9 bytes of
/// code). Measured 1.02-1.15x faster on the generated forward kernels of the
/// 64-wide networks on a Zen 2 (paired runs, docs/benchmarks_history.md).
pub fn based_weights<'a>(
    tag: &'a str,
    ptr: &'a str,
    zero: &'a str,
) -> impl FnMut(&mut String, usize) -> String + 'a {
    let mut declared = std::collections::HashSet::new();
    move |s: &mut String, i: usize| {
        let b = i / BASE_SPAN;
        if declared.insert(b) {
            let _ = writeln!(
                s,
                "    F {tag}{b} = F({ptr} + uint64_t({}u * ({zero} + 1u)));",
                b * BASE_SPAN * 4
            );
        }
        format!("{tag}{b}.v[{}]", i % BASE_SPAN)
    }
}

/// The weights of a kernel that has their address in push constant `pc.w`
/// (and `pc.zero`): through [`based_weights`], or all as `w.v[i]` from the
/// pointer `w` (which the kernel declares).
pub fn pointer_weights(based: bool) -> WeightFn {
    if based {
        Box::new(based_weights("wb", "pc.w", "pc.zero"))
    } else {
        Box::new(|_: &mut String, i: usize| format!("w.v[{i}]"))
    }
}

/// Weights per base pointer of [`based_weights`]: 32 floats span offsets 0 to
/// 124 bytes, the reach of a signed one-byte displacement.
pub const BASE_SPAN: usize = 32;

/// [`emit_matvec_w`] for `samples` samples per invocation, `chunk` outputs
/// at a time: each weight is loaded once into a named scalar and multiplied
/// into every sample's accumulator (`inp(j, c)`, `out(j, r)` for sample `j`),
/// so on lavapipe one broadcast load serves `samples` multiply-adds.
#[allow(clippy::too_many_arguments)]
fn emit_matvec_multi(
    s: &mut String,
    off: usize,
    (rows, cols): (usize, usize),
    transpose: bool,
    (samples, chunk): (usize, usize),
    inp: &dyn Fn(usize, usize) -> String,
    out: &dyn Fn(usize, usize) -> String,
    weight: WeightSrc<'_>,
) {
    let widx = |r: usize, c: usize| {
        if transpose {
            off + c * rows + r
        } else {
            off + r * cols + c
        }
    };
    let mut r0 = 0;
    while r0 < rows {
        let r1 = (r0 + chunk).min(rows);
        for c in 0..cols {
            for r in r0..r1 {
                let w = weight(s, widx(r, c));
                let w = if samples == 1 {
                    w
                } else {
                    let t = format!("wt{}", widx(r, c));
                    let _ = writeln!(s, "    float {t} = {w};");
                    t
                };
                for j in 0..samples {
                    let op = if c == 0 { "float " } else { "" };
                    let eq = if c == 0 { "=" } else { "+=" };
                    let _ = writeln!(s, "    {op}{} {eq} {w} * {};", out(j, r), inp(j, c));
                }
            }
        }
        r0 = r1;
    }
}

/// Called by [`emit_network`] after each hidden layer: `(source, layer,
/// rows, name of activation k)`.
pub type AfterHidden<'a> = &'a mut dyn FnMut(&mut String, usize, usize, &dyn Fn(usize) -> String);

/// The network's forward pass as straight-line code over named scalars:
/// inputs `inp(k)`, weight `i` of the flat layout read as `weight(i)`, hidden
/// activations `{prefix}h{l}_{k}` (after the ReLU), outputs `{prefix}o_{k}`
/// (after the output activation). `after_hidden(s, l, rows, name)` runs after
/// hidden layer `l` (to store its activations). Used by [`generate_forward`]
/// and by kernels that evaluate a network inside a larger body
/// (`crate::kernels::render_fused`).
pub fn emit_network(
    s: &mut String,
    shape: &Shape,
    prefix: &str,
    inp: &dyn Fn(usize) -> String,
    weight: &dyn Fn(usize) -> String,
    after_hidden: AfterHidden<'_>,
) {
    emit_network_multi(
        s,
        shape,
        (1, CHUNK),
        &|_| prefix.to_string(),
        &|_, k| inp(k),
        &mut |_, i| weight(i),
        &mut |s, _, l, rows, name| after_hidden(s, l, rows, name),
    );
}

/// Called by [`emit_network_multi`] after each hidden layer: `(source,
/// sample, layer, rows, name of activation k)`.
pub type AfterHiddenMulti<'a> =
    &'a mut dyn FnMut(&mut String, usize, usize, usize, &dyn Fn(usize) -> String);

/// [`emit_network`] for `samples` samples per invocation sharing each weight
/// load, layers computed `chunk` outputs at a time: sample `j` reads inputs
/// `inp(j, k)` and names its values with prefix `prefix(j)`.
pub fn emit_network_multi(
    s: &mut String,
    shape: &Shape,
    (samples, chunk): (usize, usize),
    prefix: &dyn Fn(usize) -> String,
    inp: &dyn Fn(usize, usize) -> String,
    weight: WeightSrc<'_>,
    after_hidden: AfterHiddenMulti<'_>,
) {
    let last = shape.n_layers() - 1;
    let mut prev: Box<dyn Fn(usize, usize) -> String + '_> = Box::new(inp);
    for l in 0..shape.n_hidden_layers as usize {
        let (rows, cols) = shape.layer_shape(l);
        let _ = writeln!(s, "    // layer {l}: [{rows}, {cols}]");
        let name = move |j: usize, k: usize| format!("{}h{l}_{k}", prefix(j));
        emit_matvec_multi(
            s,
            shape.layer_offset(l),
            (rows, cols),
            false,
            (samples, chunk),
            &*prev,
            &name,
            &mut *weight,
        );
        for j in 0..samples {
            for k in 0..rows {
                let _ = writeln!(s, "    {} = max({}, 0.0);", name(j, k), name(j, k));
            }
        }
        for j in 0..samples {
            after_hidden(s, j, l, rows, &|k| name(j, k));
        }
        prev = Box::new(name);
    }
    let (rows, cols) = shape.layer_shape(last);
    let _ = writeln!(s, "    // output layer {last}: [{rows}, {cols}]");
    let out = |j: usize, k: usize| format!("{}o_{k}", prefix(j));
    emit_matvec_multi(
        s,
        shape.layer_offset(last),
        (rows, cols),
        false,
        (samples, chunk),
        &*prev,
        &out,
        weight,
    );
    // With several samples, each sample's activation first takes a select
    // on a condition false at run time (`pc.zero` is 0) between its own and
    // the next sample's output: no sample's activation can then start before
    // every sample's last layer is done. Without it LLVM scheduled one
    // sample's whole network and activation (exp) before the others', and
    // spilled every shared weight until their turn (measured 2x slower on
    // the colour network at 2 samples per lane).
    let tie = samples > 1
        && shape.output_activation != OutputAct::None
        && std::env::var("VKNERF_MLP_TIE").map_or(true, |v| v != "0");
    if tie {
        s.push_str("    bool tie_ = pc.zero == 0xffffffffu;\n");
    }
    for j in 0..samples {
        for k in 0..rows {
            let v = if tie {
                format!("(tie_ ? {} : {})", out((j + 1) % samples, k), out(j, k))
            } else {
                out(j, k)
            };
            let e = match shape.output_activation {
                OutputAct::None => continue,
                OutputAct::Sigmoid => format!("1.0 / (1.0 + exp(-{v}))"),
                OutputAct::Exponential => format!("exp({v})"),
            };
            let _ = writeln!(s, "    float {}a = {e};", out(j, k));
        }
    }
    for j in 0..samples {
        for k in 0..rows {
            if shape.output_activation != OutputAct::None {
                let _ = writeln!(s, "    {} = {}a;", out(j, k), out(j, k));
            }
        }
    }
}

/// Forward pass. Bindings: 0 input `[n, in]`, 1 weights (unused: read through
/// the address `w`), 2 output `[n, out]` (after the output activation), 3 hidden
/// activations `[n_hidden_layers, n, H]` (after each ReLU; only when
/// `shape.save_activations`). Push constants (mirrored by `FwdPush` in
/// `mlp_fast.rs`): `w` the weights' device address, `n` samples, `zero` = 0.
pub fn generate_forward(shape: &Shape) -> String {
    set_wide_rows(false);
    let (n_in, h, n_out) = (
        shape.n_input as usize,
        shape.n_neurons as usize,
        shape.n_output as usize,
    );
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{HEADER}// Generated forward pass: {n_in} -> {h} x {} -> {n_out} ({:?}), save activations: {}.",
        shape.n_hidden_layers, shape.output_activation, shape.save_activations
    );
    s += "#include \"opaque.glsl\"\n";
    s += REFS;
    emit_input_ssbo(&mut s, 0, shape);
    emit_ssbo(&mut s, 2, "by", n_out, "writeonly");
    if shape.save_activations {
        emit_ssbo(&mut s, 3, "bact", h, "writeonly");
    }
    s += "layout(push_constant) uniform Push { uint64_t w; uint n; uint zero; } pc;\n";
    let (spl, chunk) = (
        shape.layout.samples_per_lane as usize,
        shape.layout.chunk as usize,
    );
    s += "void main() {\n    F w = F(pc.w);\n";
    let pre = |j: usize| {
        if spl == 1 {
            String::new()
        } else {
            format!("q{j}_")
        }
    };
    let mut weights = pointer_weights(shape.layout.based_weights);
    let weights: WeightSrc<'_> = &mut *weights;
    for j in 0..spl {
        let _ = writeln!(
            s,
            "    uint {p}s = min(gl_GlobalInvocationID.x * {spl}u + {j}u, pc.n - 1u);",
            p = pre(j)
        );
        let p = pre(j);
        emit_load_row(&mut s, "bx", &format!("{p}s"), n_in, &|k| {
            format!("{p}x_{k}")
        });
    }
    let save = shape.save_activations;
    emit_network_multi(
        &mut s,
        shape,
        (spl, chunk),
        &pre,
        &|j, k| format!("{}x_{k}", pre(j)),
        weights,
        &mut |s, j, l, rows, name| {
            if save {
                let row = format!("{l}u * pc.n + {}s", pre(j));
                emit_store_row(s, "bact", &row, rows, name);
            }
        },
    );
    for j in 0..spl {
        let p = pre(j);
        emit_store_row(&mut s, "by", &format!("{p}s"), n_out, &|k| {
            format!("{p}o_{k}")
        });
    }
    s += "}\n";
    s
}

/// Data gradient. Bindings: 0 weights (unused: read through the address `w`),
/// 1 saved activations, 2 output, 3 d_output `[n, out]`, 4 d_input `[n, in]`
/// (overwritten), `5 + l` layer `l`'s pre-activation gradient `delta_l`
/// `[n, rows_l]` (written, for the weight gradient). Push constants (mirrored
/// by `BwdPush` in `mlp_fast.rs`): `w`, `n`, `zero`.
pub fn generate_backward(shape: &Shape) -> String {
    set_wide_rows(false);
    let (n_in, h, n_out) = (
        shape.n_input as usize,
        shape.n_neurons as usize,
        shape.n_output as usize,
    );
    let last = shape.n_layers() - 1;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{HEADER}// Generated data backward: {n_in} -> {h} x {} -> {n_out} ({:?}).",
        shape.n_hidden_layers, shape.output_activation
    );
    s += "#include \"opaque.glsl\"\n";
    s += REFS;
    emit_ssbo(&mut s, 1, "bact", h, "readonly");
    emit_ssbo(&mut s, 2, "by", n_out, "readonly");
    emit_ssbo(&mut s, 3, "bdy", n_out, "readonly");
    emit_ssbo(&mut s, 4, "bdx", n_in, "writeonly");
    for l in 0..=last {
        emit_ssbo(
            &mut s,
            5 + l,
            &format!("bd{l}"),
            shape.layer_shape(l).0,
            "writeonly",
        );
    }
    s += "layout(push_constant) uniform Push { uint64_t w; uint n; uint zero; } pc;\n";
    s += "void main() {\n    uint s = min(gl_GlobalInvocationID.x, pc.n - 1u);\n    F w = F(pc.w);\n";
    emit_load_row(&mut s, "by", "s", n_out, &|k| format!("y_{k}"));
    emit_load_row(&mut s, "bdy", "s", n_out, &|k| format!("dy_{k}"));
    let mut weights = pointer_weights(shape.layout.based_weights);
    let weights: WeightSrc<'_> = &mut *weights;
    for k in 0..n_out {
        let e = match shape.output_activation {
            OutputAct::None => format!("dy_{k}"),
            OutputAct::Sigmoid => format!("dy_{k} * (y_{k} * (1.0 - y_{k}))"),
            OutputAct::Exponential => format!("dy_{k} * y_{k}"),
        };
        let _ = writeln!(s, "    float g{last}_{k} = {e};");
    }
    for l in (0..=last).rev() {
        let (rows, cols) = shape.layer_shape(l);
        let g = move |k: usize| format!("g{l}_{k}");
        let _ = writeln!(s, "    // layer {l}: [{rows}, {cols}]");
        emit_store_row(&mut s, &format!("bd{l}"), "s", rows, &g);
        let b = move |k: usize| format!("b{l}_{k}");
        emit_matvec_multi(
            &mut s,
            shape.layer_offset(l),
            (cols, rows),
            true,
            (1, CHUNK),
            &|_, k| g(k),
            &|_, k| b(k),
            &mut *weights,
        );
        if l == 0 {
            emit_store_row(&mut s, "bdx", "s", cols, &b);
        } else {
            // Through the ReLU that produced this layer's input activation l - 1.
            let a = move |k: usize| format!("a{}_{k}", l - 1);
            emit_load_row(&mut s, "bact", &format!("{}u * pc.n + s", l - 1), cols, &a);
            for k in 0..cols {
                let _ = writeln!(
                    s,
                    "    float g{}_{k} = {} > 0.0 ? {} : 0.0;",
                    l - 1,
                    a(k),
                    b(k)
                );
            }
        }
    }
    s += "}\n";
    s
}

/// `terms` summed as a balanced tree: `(t0 + t1) + (t2 + t3)`.
pub(crate) fn pairwise_sum(terms: &[String]) -> String {
    match terms {
        [] => "0.0".into(),
        [t] => t.clone(),
        _ => {
            let (a, b) = terms.split_at(terms.len().div_ceil(2));
            format!("({} + {})", pairwise_sum(a), pairwise_sum(b))
        }
    }
}

/// Weight gradient of `blocks` (all of one kernel), accumulated over samples.
/// Bindings: 0 input `[n, in]`, 1 saved activations, `2 + l` `delta_l` from
/// [`generate_backward`], `3 + n_hidden_layers` the output (`d_weights` for
/// [`GradVariant::Atomic`], the `[groups, n_params]` partials for
/// [`GradVariant::Partials`]). Push constants (mirrored by `GradPush` in
/// `mlp_fast.rs`): `n` samples, `tiles` (each workgroup takes samples
/// `[group * tiles * 8, (group + 1) * tiles * 8)`), `zero`.
/// `unroll` samples per lane are handled per loop iteration (`tiles` must be a
/// multiple of it). Dispatch with workgroups of [`GRAD_LANES`].
pub fn generate_weight_grad(
    shape: &Shape,
    blocks: &[GradBlock],
    variant: GradVariant,
    unroll: usize,
) -> String {
    let unroll = unroll.max(1);
    set_wide_rows(true);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{HEADER}// Generated weight gradient ({variant:?}) of {:?} for {} -> {} x {} -> {}.",
        blocks, shape.n_input, shape.n_neurons, shape.n_hidden_layers, shape.n_output
    );
    if variant == GradVariant::Atomic {
        s += "#extension GL_EXT_shader_atomic_float : require\n";
    }
    s += "#include \"opaque.glsl\"\n";
    s += REFS;
    let last = shape.n_layers() - 1;
    emit_input_ssbo(&mut s, 0, shape);
    emit_ssbo(&mut s, 1, "bact", shape.n_neurons as usize, "readonly");
    for l in 0..=last {
        emit_ssbo(
            &mut s,
            2 + l,
            &format!("bd{l}"),
            shape.layer_shape(l).0,
            "readonly",
        );
    }
    emit_ssbo(&mut s, 3 + last, "bout", 1, "");
    s += "layout(push_constant) uniform Push { uint n; uint tiles; uint zero; } pc;\n";
    s += "void main() {\n    uint lane = gl_SubgroupInvocationID;\n";
    s += "    uint first = gl_WorkGroupID.x * pc.tiles * 8u + gl_LocalInvocationID.x;\n";
    // Accumulators, one per weight of the blocks.
    let acc = |l: usize, o: usize, i: usize| format!("q{l}_{o}_{i}");
    for b in blocks {
        let (_, cols) = shape.layer_shape(b.layer);
        for o in b.rows.0..b.rows.1 {
            let names: Vec<String> = (0..cols).map(|i| acc(b.layer, o, i)).collect();
            let _ = writeln!(s, "    float {} = 0.0;", names.join(" = 0.0, "));
        }
    }
    let _ = writeln!(s, "    for (uint t = 0u; t < pc.tiles; t += {unroll}u) {{");
    for u in 0..unroll {
        let _ = writeln!(
            s,
            "    uint s0_{u} = first + (t + {u}u) * 8u;\n    float m_{u} = s0_{u} < pc.n ? 1.0 : 0.0;\n    uint s_{u} = min(s0_{u}, pc.n - 1u);"
        );
        let sv = format!("s_{u}");
        let mv = format!("m_{u}");
        let mut loaded_inputs = std::collections::HashSet::new();
        for b in blocks {
            let l = b.layer;
            let (rows, cols) = shape.layer_shape(l);
            let a = move |k: usize| format!("a{l}_{k}_{u}");
            // This layer's input activation.
            if loaded_inputs.insert(l) {
                if l == 0 {
                    emit_load_row(&mut s, "bx", &sv, cols, &a);
                } else {
                    let row = format!("{}u * pc.n + {sv}", l - 1);
                    emit_load_row(&mut s, "bact", &row, cols, &a);
                }
            }
            // The rows' deltas, zeroed past the batch.
            let (r0, r1) = b.rows;
            let e = move |o: usize| format!("e{l}_{o}_{u}");
            emit_load_part(
                &mut s,
                &format!("bd{l}"),
                &sv,
                rows,
                (r0, r1),
                Some(&mv),
                &e,
            );
        }
    }
    // Each accumulator once per iteration: `q += (e_0 a_0 + e_1 a_1) + ...`
    // over the iteration's samples, one output row at a time (its deltas stay in
    // registers while the row's inputs stream from the stack). gallivm blends
    // every write of a loop-carried variable with the loop's mask, so one
    // write per `unroll` samples instead of one per sample.
    for b in blocks {
        let l = b.layer;
        let (_, cols) = shape.layer_shape(l);
        for o in b.rows.0..b.rows.1 {
            for i in 0..cols {
                let terms: Vec<String> = (0..unroll)
                    .map(|u| format!("e{l}_{o}_{u} * a{l}_{i}_{u}"))
                    .collect();
                let _ = writeln!(s, "    {0} += {1};", acc(l, o, i), pairwise_sum(&terms));
            }
        }
    }
    s += "    }\n";
    emit_lane_reduce(&mut s, shape, blocks, variant);
    s += "}\n";
    s
}

/// Fused backward: data gradient and weight gradient in one kernel, for
/// workgroups of [`GRAD_LANES`]. Every weight is loaded once, before the sample
/// loop, at a literal offset (a broadcast) into a named scalar; each lane then
/// walks `tiles` samples (`[group * tiles * 8, (group + 1) * tiles * 8)`, 8 at a
/// time), computing that sample's deltas from the named weights, storing its
/// `d_input`, and adding `delta_l^T a_l` into lane-local accumulators, which the
/// 8-lane transpose-reduce and one atomic add (or partials store) per weight
/// finish after the loop. No scratch buffers: the deltas never leave registers.
/// Bindings: 0 input, 1 weights (unused: read by address), 2 activations,
/// 3 output, 4 d_output, 5 d_input, 6 `d_weights` (Atomic) or partials.
/// Push constants (mirrored by `FusedPush` in `mlp_fast.rs`): `w`, `n`, `tiles`, `zero`.
pub fn generate_backward_fused(shape: &Shape, variant: GradVariant) -> String {
    set_wide_rows(true);
    let (n_in, h, n_out) = (
        shape.n_input as usize,
        shape.n_neurons as usize,
        shape.n_output as usize,
    );
    let last = shape.n_layers() - 1;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{HEADER}// Generated fused backward ({variant:?}): {n_in} -> {h} x {} -> {n_out} ({:?}).",
        shape.n_hidden_layers, shape.output_activation
    );
    if variant == GradVariant::Atomic {
        s += "#extension GL_EXT_shader_atomic_float : require\n";
    }
    s += "#include \"opaque.glsl\"\n";
    s += REFS;
    emit_input_ssbo(&mut s, 0, shape);
    emit_ssbo(&mut s, 2, "bact", h, "readonly");
    emit_ssbo(&mut s, 3, "by", n_out, "readonly");
    emit_ssbo(&mut s, 4, "bdy", n_out, "readonly");
    emit_ssbo(&mut s, 5, "bdx", n_in, "writeonly");
    emit_ssbo(&mut s, 6, "bout", 1, "");
    s += "layout(push_constant) uniform Push { uint64_t w; uint n; uint tiles; uint zero; uint pad_; } pc;\n";
    s += "void main() {\n    uint lane = gl_SubgroupInvocationID;\n";
    s += "    uint first = gl_WorkGroupID.x * pc.tiles * 8u + gl_LocalInvocationID.x;\n    F w = F(pc.w);\n";
    let n_params = shape.n_params();
    for k in 0..n_params {
        let _ = writeln!(s, "    float wr_{k} = w.v[{k}];");
    }
    let blocks: Vec<GradBlock> = (0..shape.n_layers())
        .map(|l| GradBlock {
            layer: l,
            rows: (0, shape.layer_shape(l).0),
        })
        .collect();
    let acc = |l: usize, o: usize, i: usize| format!("q{l}_{o}_{i}");
    for b in &blocks {
        let (_, cols) = shape.layer_shape(b.layer);
        for o in b.rows.0..b.rows.1 {
            let names: Vec<String> = (0..cols).map(|i| acc(b.layer, o, i)).collect();
            let _ = writeln!(s, "    float {} = 0.0;", names.join(" = 0.0, "));
        }
    }
    s += "    for (uint t = 0u; t < pc.tiles; ++t) {\n";
    s += "    uint s0 = first + t * 8u;\n    float m = s0 < pc.n ? 1.0 : 0.0;\n    uint s = min(s0, pc.n - 1u);\n";
    emit_load_row(&mut s, "by", "s", n_out, &|k| format!("y_{k}"));
    emit_load_row(&mut s, "bdy", "s", n_out, &|k| format!("dy_{k}"));
    for k in 0..n_out {
        let e = match shape.output_activation {
            OutputAct::None => format!("dy_{k}"),
            OutputAct::Sigmoid => format!("dy_{k} * (y_{k} * (1.0 - y_{k}))"),
            OutputAct::Exponential => format!("dy_{k} * y_{k}"),
        };
        let _ = writeln!(s, "    float g{last}_{k} = {e};");
    }
    for l in (0..=last).rev() {
        let (rows, cols) = shape.layer_shape(l);
        let g = move |k: usize| format!("g{l}_{k}");
        let _ = writeln!(s, "    // layer {l}: [{rows}, {cols}]");
        // This layer's input: the network input or hidden activation l - 1.
        let a = move |k: usize| format!("a{l}_{k}");
        if l == 0 {
            emit_load_row(&mut s, "bx", "s", cols, &a);
        } else {
            emit_load_row(&mut s, "bact", &format!("{}u * pc.n + s", l - 1), cols, &a);
        }
        // Weight gradient: masked deltas (zero past the batch) times the input.
        for o in 0..rows {
            let _ = writeln!(s, "    float e{l}_{o} = g{l}_{o} * m;");
        }
        for o in 0..rows {
            for i in 0..cols {
                let _ = writeln!(s, "    {} += e{l}_{o} * {};", acc(l, o, i), a(i));
            }
        }
        // Data gradient (unmasked: surplus lanes redo sample n - 1 exactly).
        let b = move |k: usize| format!("b{l}_{k}");
        emit_matvec_w(
            &mut s,
            shape.layer_offset(l),
            cols,
            rows,
            true,
            &g,
            &b,
            &|i| format!("wr_{i}"),
        );
        if l == 0 {
            emit_store_row(&mut s, "bdx", "s", cols, &b);
        } else {
            for k in 0..cols {
                let _ = writeln!(
                    s,
                    "    float g{}_{k} = {} > 0.0 ? {} : 0.0;",
                    l - 1,
                    a(k),
                    b(k)
                );
            }
        }
    }
    s += "    }\n";
    emit_lane_reduce(&mut s, shape, &blocks, variant);
    s += "}\n";
    s
}

/// Emits `float {r}`: lane `k`'s sum over the 8 lanes of the named scalar
/// `p[k]` (8 names), in 3 butterfly stages of select + shuffle + add (the
/// variables `b4, b2, b1` and `l4, l2, l1`, the lane's bits and partners,
/// must be in scope). Lane `k` ends holding the subgroup's sum of `p[k]`.
pub(crate) fn emit_transpose_reduce(s: &mut String, r: &str, p: &[String]) {
    assert_eq!(p.len(), 8, "the transpose-reduce works on 8 lanes");
    // Stage 1: lanes with bit 2 keep values 4..8.
    for k in 0..4 {
        let _ = writeln!(
            s,
            "    float {r}_1_{k} = (b4 ? {hi} : {lo}) + subgroupShuffle(b4 ? {lo} : {hi}, l4);",
            hi = p[k + 4],
            lo = p[k]
        );
    }
    for k in 0..2 {
        let _ = writeln!(
            s,
            "    float {r}_2_{k} = (b2 ? {r}_1_{hi} : {r}_1_{k}) + subgroupShuffle(b2 ? {r}_1_{k} : {r}_1_{hi}, l2);",
            hi = k + 2
        );
    }
    let _ = writeln!(
        s,
        "    float {r} = (b1 ? {r}_2_1 : {r}_2_0) + subgroupShuffle(b1 ? {r}_2_0 : {r}_2_1, l1);"
    );
}

/// After the sample loop: transpose-reduce each group of 8 consecutive weights
/// of `blocks` (accumulators `q{layer}_{o}_{i}`) over the 8 lanes, then one
/// atomic add or partials store per weight (lane `k` holds weight `group + k`).
fn emit_lane_reduce(s: &mut String, shape: &Shape, blocks: &[GradBlock], variant: GradVariant) {
    let n_params = shape.n_params();
    let acc = |l: usize, o: usize, i: usize| format!("q{l}_{o}_{i}");
    // Transpose-reduce each group of 8 consecutive weights over the 8 lanes.
    *s += "    bool b4 = (lane & 4u) != 0u, b2 = (lane & 2u) != 0u, b1 = (lane & 1u) != 0u;\n";
    *s += "    uint l4 = lane ^ 4u, l2 = lane ^ 2u, l1 = lane ^ 1u;\n";
    let out_base = match variant {
        GradVariant::Atomic => String::new(),
        GradVariant::Partials => format!("gl_WorkGroupID.x * {n_params}u + "),
    };
    let mut group = 0usize;
    for b in blocks {
        let l = b.layer;
        let (_, cols) = shape.layer_shape(l);
        let off = shape.layer_offset(l);
        let start = off + b.rows.0 * cols;
        let end = off + b.rows.1 * cols;
        let mut f = start;
        while f < end {
            let p: Vec<String> = (f..f + 8)
                .map(|w| {
                    let o = (w - off) / cols;
                    let i = (w - off) % cols;
                    acc(l, o, i)
                })
                .collect();
            let r = format!("r{group}");
            emit_transpose_reduce(s, &r, &p);
            match variant {
                GradVariant::Atomic => {
                    let _ = writeln!(
                        s,
                        "    atomicAdd(bout.v[{f}u + lane], opaque_store_value({r}, pc.zero));"
                    );
                }
                GradVariant::Partials => {
                    let _ = writeln!(
                        s,
                        "    bout.v[{out_base}{f}u + lane] = opaque_store_value({r}, pc.zero);"
                    );
                }
            }
            group += 1;
            f += 8;
        }
    }
}

/// Sums the partials rows: `d_weights[j] += sum_g partials[g * n_params + j]`
/// in order of `g` (deterministic). Bindings: 0 partials, 1 `d_weights`. Push
/// constants (mirrored by `SumPush` in `mlp_fast.rs`): `n_params`, `groups`.
/// One invocation per weight (a bounds check: this kernel is tiny); any
/// workgroup size.
pub fn generate_sum_partials() -> String {
    set_wide_rows(false);
    let mut s = String::new();
    s += HEADER;
    s += "// Sum of the weight-gradient partials rows into d_weights (fixed order).\n";
    s += "layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;\n";
    emit_ssbo(&mut s, 0, "bp", 1, "readonly");
    emit_ssbo(&mut s, 1, "bdw", 1, "");
    s += "layout(push_constant) uniform Push { uint n_params; uint groups; } pc;\n";
    s +=
        "void main() {\n    uint j = gl_GlobalInvocationID.x;\n    if (j >= pc.n_params) return;\n";
    s += "    float acc = 0.0;\n";
    s += "    for (uint g = 0u; g < pc.groups; ++g) acc += bp.v[g * pc.n_params + j];\n";
    s += "    bdw.v[j] += acc;\n}\n";
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shape() -> Shape {
        Shape {
            n_input: 3,
            n_neurons: 16,
            n_hidden_layers: 2,
            n_output: 3,
            output_activation: OutputAct::Sigmoid,
            save_activations: true,
            layout: Layout::PLAIN,
            input_layout: BatchLayout::Rows,
        }
    }

    #[test]
    fn hot_paths_have_no_control_flow() {
        let sh = shape();
        for src in [generate_forward(&sh), generate_backward(&sh)] {
            let body = &src[src.find("void main").unwrap()..];
            for bad in ["for (", "if (", "while", "return", "["] {
                let hits: Vec<_> = body
                    .lines()
                    .filter(|l| !l.trim_start().starts_with("//"))
                    .filter(|l| l.contains(bad) && !l.contains(".v["))
                    .collect();
                assert!(hits.is_empty(), "{bad}: {hits:?}");
            }
        }
    }

    #[test]
    fn weight_grad_writes_each_sum_once_per_iteration() {
        let sh = shape();
        let blocks = sh.grad_blocks(64);
        let g = generate_weight_grad(&sh, &blocks[..1], GradVariant::Partials, 4);
        let (rows, cols) = sh.layer_shape(blocks[0].layer);
        let per_sum = (blocks[0].rows.1 - blocks[0].rows.0) * cols;
        assert!(rows >= blocks[0].rows.1 && per_sum > 0);
        // One write per accumulator, plus the loop's `t += 4u`.
        assert_eq!(g.matches(" += ").count(), per_sum + 1);
        assert!(g.contains(
            "q0_0_2 += ((e0_0_0 * a0_2_0 + e0_0_1 * a0_2_1) + (e0_0_2 * a0_2_2 + e0_0_3 * a0_2_3));"
        ));
    }

    #[test]
    fn grad_blocks_cover_every_weight_once() {
        let sh = Shape {
            n_input: 32,
            n_neurons: 64,
            n_hidden_layers: 2,
            n_output: 3,
            ..shape()
        };
        for max in [64, 500, 2048, 100_000] {
            let blocks = sh.grad_blocks(max);
            let total: usize = blocks
                .iter()
                .map(|b| (b.rows.1 - b.rows.0) * sh.layer_shape(b.layer).1)
                .sum();
            assert_eq!(total, sh.n_params());
            for b in &blocks {
                assert_eq!((b.rows.1 - b.rows.0) * sh.layer_shape(b.layer).1 % 8, 0);
            }
        }
    }
}
