//! GLSL generated per layer of a dense MLP (`crate::oracle::dense`): biases,
//! any width, ReLU / sine / sigmoid / identity, skip inputs. The mapping is
//! [`super::mlp`]'s (lane = sample, straight-line code over named scalars,
//! weights read through `buffer_reference` pointers at literal offsets, one
//! pointer per 32 weights (`mlp::based_weights`: shorter code, see
//! `shared/LAVAPIPE.md` and docs/lavapipe_notes.md), but one layer per kernel and a block of the
//! layer's rows (or columns) per dispatch, so that a 256 x 256 layer is
//! several kernels of a few thousand multiply-adds each instead of one
//! straight-line network too big for lavapipe's compiler. The block's first
//! row is folded into the weight pointer on the host, so every weight offset
//! in the code is a literal.
//!
//! - [`generate_forward`]: `y[s, row0 + o] = act(b[o] + sum_i W[o, i] x[s, i])`
//!   for the block's rows, `x = [xa | xb]` (the previous layer's output and
//!   the skip input); also stores `z` for sine layers.
//! - [`generate_backward_data`]: `dx[s, col0 + c] = sum_o W[o, col0 + c] delta[s, o]`
//!   for a block of the previous layer's columns (skip columns get no gradient).
//! - [`generate_weight_grad`]: `dW[o, i] += sum_s delta[s, o] x[s, i]` and
//!   `db[o] += sum_s delta[s, o]` for a block of rows: each lane walks a tile
//!   of samples keeping lane-local sums, then `mlp`'s 8-lane
//!   transpose-reduce and one float atomic per parameter.
//!
//! `delta = dy * act'(z)` itself is the static kernel `glsl/dense_delta.comp`.

use std::fmt::Write as _;

use super::mlp::{
    based_weights, emit_load_row, emit_ssbo, emit_texel_loads, emit_transpose_reduce, is_texel,
    pairwise_sum, row_form, set_wide_rows, RowForm, CHUNK, HEADER, REFS,
};
use crate::oracle::dense::DenseActivation;

/// Invocations per workgroup of [`generate_weight_grad`] (one 8-lane subgroup).
pub const GRAD_LANES: u32 = 8;

/// Whether the straight-line kernels load rows as 64-bit pairs (two floats
/// per lane loop on lavapipe): on a 256-wide NeRF trunk the forward measured
/// 44 GFLOP/s against 27 with `vec4` loads. `VKNERF_DENSE_WIDE=0` turns it off.
fn wide_rows() -> bool {
    std::env::var("VKNERF_DENSE_WIDE").map_or(true, |v| v != "0")
}

/// The GLSL of `act(z)` for a named scalar.
fn activation_expr(act: DenseActivation, z: &str) -> String {
    match act {
        DenseActivation::None => z.to_string(),
        DenseActivation::ReLU => format!("max({z}, 0.0)"),
        DenseActivation::Sine { w0 } => format!("sin({w0:?} * {z})"),
        DenseActivation::Sigmoid => format!("1.0 / (1.0 + exp(-{z}))"),
    }
}

/// Loads `[xa | xb]` of sample `sv` as `x_0 .. x_{a+b-1}`.
fn emit_inputs(s: &mut String, a: usize, b: usize, sv: &str) {
    emit_load_row(s, "bxa", sv, a, &|k| format!("x_{k}"));
    if b > 0 {
        emit_load_row(s, "bxb", sv, b, &|k| format!("x_{}", a + k));
    }
}

/// One layer's forward for `rows` rows. Bindings: 0 `xa [n, a]`, 1 the
/// parameters (read through the addresses), 2 `y [n, out_stride]`, then
/// `xb [n, b]` (only when `b > 0`), then `z [n, out_stride]` (only with
/// `save_z`), numbered on from 3. Push
/// constants (`DenseFwdPush`): `w` the address of `W[row0, 0]`, `bias` that
/// of `b[row0]`, `n`, `out_stride`, `row0`, `zero` = 0.
pub fn generate_forward(
    a: usize,
    b: usize,
    rows: usize,
    act: DenseActivation,
    save_z: bool,
) -> String {
    set_wide_rows(wide_rows());
    let cols = a + b;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{HEADER}// Generated dense layer forward: [{a} | {b}] -> {rows} rows, {act:?}."
    );
    s += "#include \"opaque.glsl\"\n";
    s += REFS;
    emit_ssbo(&mut s, 0, "bxa", a, "readonly");
    emit_ssbo(&mut s, 2, "by", 1, "writeonly");
    if b > 0 {
        emit_ssbo(&mut s, 3, "bxb", b, "readonly");
    }
    if save_z {
        emit_ssbo(&mut s, 3 + (b > 0) as usize, "bz", 1, "writeonly");
    }
    s += "layout(push_constant) uniform Push { uint64_t w; uint64_t bias; uint n; uint out_stride; uint row0; uint zero; } pc;\n";
    s += "void main() {\n    uint s = min(gl_GlobalInvocationID.x, pc.n - 1u);\n";
    s += "    F bias = F(pc.bias);\n";
    emit_inputs(&mut s, a, b, "s");
    let mut weight = based_weights("wb", "pc.w", "pc.zero");
    let mut r0 = 0;
    while r0 < rows {
        let r1 = (r0 + CHUNK).min(rows);
        for r in r0..r1 {
            let _ = writeln!(s, "    float z_{r} = bias.v[{r}];");
        }
        for c in 0..cols {
            for r in r0..r1 {
                let w = weight(&mut s, r * cols + c);
                let _ = writeln!(s, "    z_{r} += {w} * x_{c};");
            }
        }
        for r in r0..r1 {
            let _ = writeln!(
                s,
                "    by.v[s * pc.out_stride + pc.row0 + {r}u] = opaque_store_value({}, pc.zero);",
                activation_expr(act, &format!("z_{r}"))
            );
            if save_z {
                let _ = writeln!(
                    s,
                    "    bz.v[s * pc.out_stride + pc.row0 + {r}u] = opaque_store_value(z_{r}, pc.zero);"
                );
            }
        }
        r0 = r1;
    }
    s += "}\n";
    s
}

/// One layer's data gradient for `cols` columns of its input. Bindings: 0
/// `delta [n, out]`, 1 `dx [n, dx_stride]`, 2 the parameters (read through
/// the address). Push constants (`DenseBwdPush`): `w` the address of
/// `W[0, col0]`, `n`, `dx_stride`, `col0`, `zero`. `in_cols` is the layer's
/// full input width (the row stride of `W`).
pub fn generate_backward_data(out: usize, in_cols: usize, cols: usize) -> String {
    set_wide_rows(wide_rows());
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{HEADER}// Generated dense layer data gradient: {out} rows -> {cols} of {in_cols} columns."
    );
    s += "#include \"opaque.glsl\"\n";
    s += REFS;
    emit_ssbo(&mut s, 0, "bd", out, "readonly");
    emit_ssbo(&mut s, 1, "bdx", 1, "writeonly");
    s += "layout(push_constant) uniform Push { uint64_t w; uint n; uint dx_stride; uint col0; uint zero; } pc;\n";
    s += "void main() {\n    uint s = min(gl_GlobalInvocationID.x, pc.n - 1u);\n";
    emit_load_row(&mut s, "bd", "s", out, &|k| format!("d_{k}"));
    let mut weight = based_weights("wb", "pc.w", "pc.zero");
    let mut c0 = 0;
    while c0 < cols {
        let c1 = (c0 + CHUNK).min(cols);
        for c in c0..c1 {
            let w = weight(&mut s, c);
            let _ = writeln!(s, "    float g_{c} = {w} * d_0;");
        }
        for o in 1..out {
            for c in c0..c1 {
                let w = weight(&mut s, o * in_cols + c);
                let _ = writeln!(s, "    g_{c} += {w} * d_{o};");
            }
        }
        for c in c0..c1 {
            let _ = writeln!(
                s,
                "    bdx.v[s * pc.dx_stride + pc.col0 + {c}u] = opaque_store_value(g_{c}, pc.zero);"
            );
        }
        c0 = c1;
    }
    s += "}\n";
    s
}

/// Loads `n` floats of row `sv` of buffer `buf` (rows of `width` floats,
/// declared by `emit_ssbo`) from column `off` (a push-constant expression in
/// the view's units: floats, or groups of 4 when the row is viewed in 4-float
/// form, which needs `n` and the column a multiple of 4) into `name(k)`,
/// each times `scale` if given.
#[allow(clippy::too_many_arguments)]
fn emit_load_cols(
    s: &mut String,
    buf: &str,
    sv: &str,
    width: usize,
    off: &str,
    n: usize,
    scale: Option<&str>,
    name: &dyn Fn(usize) -> String,
) {
    let sc = scale.map(|m| format!(" * {m}")).unwrap_or_default();
    if is_texel(buf) {
        assert!(n.is_multiple_of(4), "4-float loads of {n} floats");
        let base = format!("{sv} * {}u + {off}", width / 4);
        emit_texel_loads(s, buf, &base, (0, n / 4), &sc, name);
        return;
    }
    match row_form(width, false) {
        form @ (RowForm::Quad64 | RowForm::Vec4) => {
            assert!(n.is_multiple_of(4), "4-float loads of {n} floats");
            let q = width / 4;
            for k in 0..n / 4 {
                let t = format!("{}_v", name(4 * k));
                if form == RowForm::Quad64 {
                    let _ = writeln!(
                        s,
                        "    u64vec2 {t}_u = {buf}.v[{sv} * {q}u + {off} + {k}u];"
                    );
                    let _ = writeln!(
                        s,
                        "    vec4 {t} = uintBitsToFloat(uvec4(unpackUint2x32({t}_u.x), unpackUint2x32({t}_u.y))){sc};"
                    );
                } else {
                    let _ = writeln!(s, "    vec4 {t} = {buf}.v[{sv} * {q}u + {off} + {k}u]{sc};");
                }
                for (c, comp) in ["x", "y", "z", "w"].iter().enumerate() {
                    let _ = writeln!(s, "    float {} = {t}.{comp};", name(4 * k + c));
                }
            }
        }
        RowForm::Scalar => {
            for k in 0..n {
                let _ = writeln!(
                    s,
                    "    float {} = {buf}.v[{sv} * {width}u + {off} + {k}u]{sc};",
                    name(k)
                );
            }
        }
    }
}

/// Whether rows of `width` floats are moved 4 floats at a time in the
/// weight-gradient kernels (then blocks of them must be multiples of 4).
pub fn grad_quads(width: usize) -> bool {
    set_wide_rows(true);
    row_form(width, false) != RowForm::Scalar
}

/// One block of a layer's weight gradient: rows `[row0, row0 + rows)` of
/// `W` times columns `[col0, col0 + cols)` of one input part (the previous
/// layer's output, `part_width` wide, or the skip input), and with `bias`
/// the rows' bias gradient; accumulated with float atomics.
///
/// Lane = sample: each lane walks a tile of samples, loading `rows` deltas
/// and `cols` inputs per sample into `rows x cols` lane-local sums (blocking
/// both ways keeps the loads, lavapipe's cost, at `rows + cols` per
/// `rows x cols` multiply-adds), then 8-lane transpose-reduces and one atomic
/// per parameter. Each loop iteration takes `unroll` samples per lane and
/// writes each sum once (as [`super::mlp::generate_weight_grad`]);
/// `tiles` must be a multiple of `unroll`. Bindings: 0 the input part `[n, part_width]`, 1 `delta
/// [n, out]`, 2 `d_params` (read-write). Push constants (`DenseGradPush`):
/// `n`, `tiles` (workgroup `g` takes samples `[g * tiles * 8, (g + 1) *
/// tiles * 8)`), `row0` and `col0` (in the views' units, see
/// [`grad_quads`]), `w_base` (index of `dW[row0, first column]` in
/// `d_params`; rows `in_cols` apart), `b_base` (index of `db[row0]`),
/// `zero`. Dispatch with workgroups of [`GRAD_LANES`].
pub fn generate_weight_grad(
    part_width: usize,
    out: usize,
    in_cols: usize,
    rows: usize,
    cols: usize,
    bias: bool,
    unroll: usize,
) -> String {
    let unroll = unroll.max(1);
    set_wide_rows(true);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{HEADER}// Generated dense layer weight gradient: {rows} of {out} rows x {cols} of {part_width} input columns{}.",
        if bias { ", with the bias" } else { "" }
    );
    s += "#extension GL_EXT_shader_atomic_float : require\n";
    s += "#include \"opaque.glsl\"\n";
    s += REFS;
    emit_ssbo(&mut s, 0, "bx", part_width, "readonly");
    emit_ssbo(&mut s, 1, "bd", out, "readonly");
    emit_ssbo(&mut s, 2, "bout", 1, "");
    s += "layout(push_constant) uniform Push { uint n; uint tiles; uint row0; uint col0; uint w_base; uint b_base; uint zero; } pc;\n";
    s += "void main() {\n    uint lane = gl_SubgroupInvocationID;\n";
    s += "    uint first = gl_WorkGroupID.x * pc.tiles * 8u + gl_LocalInvocationID.x;\n";
    for o in 0..rows {
        let names: Vec<String> = (0..cols).map(|i| format!("q_{o}_{i}")).collect();
        let _ = writeln!(s, "    float {} = 0.0;", names.join(" = 0.0, "));
        if bias {
            let _ = writeln!(s, "    float qb_{o} = 0.0;");
        }
    }
    let _ = writeln!(s, "    for (uint t = 0u; t < pc.tiles; t += {unroll}u) {{");
    for u in 0..unroll {
        let _ = writeln!(
            s,
            "    uint s0_{u} = first + (t + {u}u) * 8u;\n    float m_{u} = s0_{u} < pc.n ? 1.0 : 0.0;\n    uint s_{u} = min(s0_{u}, pc.n - 1u);"
        );
        let (sv, mv) = (format!("s_{u}"), format!("m_{u}"));
        emit_load_cols(&mut s, "bx", &sv, part_width, "pc.col0", cols, None, &|k| {
            format!("x_{k}_{u}")
        });
        emit_load_cols(&mut s, "bd", &sv, out, "pc.row0", rows, Some(&mv), &|k| {
            format!("e_{k}_{u}")
        });
    }
    let sum =
        |term: &dyn Fn(usize) -> String| pairwise_sum(&(0..unroll).map(term).collect::<Vec<_>>());
    for o in 0..rows {
        if bias {
            let _ = writeln!(s, "    qb_{o} += {};", sum(&|u| format!("e_{o}_{u}")));
        }
        for i in 0..cols {
            let _ = writeln!(
                s,
                "    q_{o}_{i} += {};",
                sum(&|u| format!("e_{o}_{u} * x_{i}_{u}"))
            );
        }
    }
    s += "    }\n";
    s += "    bool b4 = (lane & 4u) != 0u, b2 = (lane & 2u) != 0u, b1 = (lane & 1u) != 0u;\n";
    s += "    uint l4 = lane ^ 4u, l2 = lane ^ 2u, l1 = lane ^ 1u;\n";
    for o in 0..rows {
        let accs: Vec<String> = (0..cols).map(|i| format!("q_{o}_{i}")).collect();
        emit_reduce_add(
            &mut s,
            &format!("w{o}_"),
            &accs,
            &format!("pc.w_base + {}u", o * in_cols),
        );
    }
    if bias {
        let biases: Vec<String> = (0..rows).map(|o| format!("qb_{o}")).collect();
        emit_reduce_add(&mut s, "b", &biases, "pc.b_base");
    }
    s += "}\n";
    s
}

/// Transpose-reduces `accs` (consecutive parameters from `base`) over the 8
/// lanes in groups of 8 (lane `k` ends with the sum of parameter `group + k`)
/// and adds each sum with one atomic; a last partial group adds zeros to its
/// final parameter from the lanes it lacks.
fn emit_reduce_add(s: &mut String, tag: &str, accs: &[String], base: &str) {
    let len = accs.len();
    let mut f = 0;
    let mut group = 0;
    while f < len {
        let cnt = (len - f).min(8);
        let p: Vec<String> = (0..8)
            .map(|k| {
                if k < cnt {
                    accs[f + k].clone()
                } else {
                    "0.0".into()
                }
            })
            .collect();
        let r = format!("r{tag}{group}");
        emit_transpose_reduce(s, &r, &p);
        if cnt == 8 {
            let _ = writeln!(
                s,
                "    atomicAdd(bout.v[{base} + {f}u + lane], opaque_store_value({r}, pc.zero));"
            );
        } else {
            let _ = writeln!(
                s,
                "    atomicAdd(bout.v[{base} + {f}u + min(lane, {}u)], opaque_store_value(lane < {cnt}u ? {r} : 0.0, pc.zero));",
                cnt - 1
            );
        }
        f += cnt;
        group += 1;
    }
}

/// Rows per forward block for a layer of `cols` inputs: about
/// `macs_per_kernel` multiply-adds per invocation, a multiple of 8, at least 8.
pub fn forward_block(cols: usize, out: usize, macs_per_kernel: usize) -> usize {
    let r = (macs_per_kernel / cols.max(1)).max(8) / 8 * 8;
    r.min(out).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_have_no_control_flow_outside_the_sample_loop() {
        let f = generate_forward(12, 3, 10, DenseActivation::Sine { w0: 30.0 }, true);
        assert!(!f.contains("if (") && !f.contains("for ("));
        assert!(f.contains("sin(30.0 * z_9)"));
        let d = generate_backward_data(10, 15, 12);
        assert!(!d.contains("if (") && !d.contains("for ("));
        let g = generate_weight_grad(13, 10, 15, 3, 5, true, 3);
        assert_eq!(g.matches("for (").count(), 1);
        // Each of the 15 sums and 3 bias sums written once per iteration (3
        // samples), and the loop's `t += 3u`.
        assert_eq!(g.matches(" += ").count(), 18 + 1);
        assert!(g.contains("t += 3u"));
        assert!(g.contains("q_2_4 += ((e_2_0 * x_4_0 + e_2_1 * x_4_1) + e_2_2 * x_4_2);"));
        // 3 rows of 5 weights: one partial group each; 3 biases: one partial group.
        assert_eq!(g.matches("atomicAdd").count(), 4);
    }

    #[test]
    fn forward_blocks() {
        assert_eq!(forward_block(256, 256, 4096), 16);
        assert_eq!(forward_block(2, 256, 4096), 256);
        assert_eq!(forward_block(319, 256, 4096), 8);
        assert_eq!(forward_block(256, 3, 4096), 3);
    }
}
