//! `vknerf-bench kernels`: each kernel at a stated, fixed size, timed and
//! checked against its oracle on the same inputs.

use super::{time_stage, timed, work, BenchOptions, StageReport, Work};
use crate::compare::compare;
use crate::error::{Error, Result};
use crate::kernels::{adam::Adam, reduce::ReduceSum};
use crate::oracle;
use crate::oracle::adam::AdamConfig;
use crate::rng::Rng;
use crate::vk::Context;

/// Relative tolerance for elementwise kernels whose arithmetic matches the
/// oracle's operation for operation (a few f32 ulps).
pub const ELEMENTWISE_TOL: f64 = 1e-5;

/// Adam over 2^20 parameters (one step; the oracle runs the same step), in
/// both mappings.
pub fn adam(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::adam::AdamMapping;
    let n = ((1u64 << 20) / opts.size_divisor).max(1) as usize;
    let mut rng = Rng::new(1);
    let params = rng.vec(n, -1.0, 1.0);
    let grads = rng.vec(n, -1.0, 1.0);
    let cfg = AdamConfig::default();
    let p = ctx.buffer_from("params", &params)?;
    let g = ctx.buffer_from("grads", &grads)?;
    let m = ctx.create_buffer("m", 4 * n as u64)?;
    let v = ctx.create_buffer("v", 4 * n as u64)?;
    let (mut want, mut wm, mut wv) = (params.clone(), vec![0.0; n], vec![0.0; n]);
    let ((), oracle_ms) =
        timed(|| oracle::adam::adam(&cfg, 1, 1.0, &mut want, &grads, &mut wm, &mut wv));
    let work = work::adam(n as u64);
    let mut rows = Vec::new();
    let mut mappings = vec![AdamMapping::PerParameter];
    if ctx.info().subgroup_shuffle {
        mappings.push(AdamMapping::LanePerQuad);
    }
    for mapping in mappings {
        let kernel = Adam::with_mapping(ctx, mapping)?;
        let timing = time_stage(ctx, opts, |rec| {
            kernel.record(rec, &cfg, 1, 1.0, n as u32, &p, &g, &m, &v)
        })?;
        // Check one step from a fresh state.
        ctx.upload(&p, &params)?;
        let mut rec = ctx.recorder();
        rec.fill(&m, 0);
        rec.fill(&v, 0);
        kernel.record(&mut rec, &cfg, 1, 1.0, n as u32, &p, &g, &m, &v)?;
        ctx.submit(rec)?;
        let errors = [
            compare(&ctx.download::<f32>(&p)?, &want),
            compare(&ctx.download::<f32>(&m)?, &wm),
            compare(&ctx.download::<f32>(&v)?, &wv),
        ];
        rows.push(
            StageReport::new("adam", "params", timing, work, &errors, ELEMENTWISE_TOL)
                .with_oracle_ms(oracle_ms)
                .with_variant(format!("{mapping:?}")),
        );
    }
    Ok(rows)
}

/// Sum and mean of 2^22 floats.
pub fn reduce_sum(ctx: &Context, opts: &BenchOptions) -> Result<StageReport> {
    let n = ((1u64 << 22) / opts.size_divisor).max(1) as usize;
    let x = Rng::new(2).vec(n, 0.0, 1.0);
    let kernel = ReduceSum::new(ctx, n as u64)?;
    let input = ctx.buffer_from("x", &x)?;
    let out = ctx.create_buffer("sum", 8)?;
    let timing = time_stage(ctx, opts, |rec| kernel.record(rec, &input, n as u32, &out))?;
    let got = ctx.download::<f32>(&out)?;
    let ((sum, mean), oracle_ms) = timed(|| oracle::reduce::reduce_sum(&x));
    let errors = [compare(&got, &[sum, mean])];
    let work = work::reduce_sum(n as u64);
    // f32 tree summation of positive values: relative error grows like log2(n) ulps.
    Ok(
        StageReport::new("reduce_sum", "floats", timing, work, &errors, 1e-5)
            .with_oracle_ms(oracle_ms),
    )
}

/// Samples for the hash-encoding stages (2^18: one Instant-NGP training batch).
fn hash_samples(opts: &BenchOptions) -> usize {
    ((1u64 << 18) / opts.size_divisor).max(1) as usize
}

/// Hash encoding with Instant-NGP's configuration (L=16, F=2, T=2^19,
/// N_min=16, N_max=2048) over 2^18 positions: forward, backward to the table
/// (every variant the device supports), backward to the positions; and on
/// each mapping the three passes of the footprint-weighted grid
/// (`instant_ngp_mip`, variant `..., footprint`: the forward in the layout
/// the field uses there, the device's table-gradient variant), beside the
/// plain rows of the same run: what Zip-NeRF's level weighting costs.
pub fn hash_encode(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::hash_encode::{HashEncoding, Mapping, TableGradVariant};
    use crate::kernels::BatchLayout;
    use crate::oracle::hash_encode as hash_oracle;
    let n = hash_samples(opts);
    let cfg = hash_oracle::HashGridConfig::default();
    let mut rng = Rng::new(3);
    let positions = rng.vec(3 * n, 0.0, 1.0);
    let table = rng.vec(cfg.n_params(), -1.0, 1.0);
    let outputs = n * cfg.n_output_dims();
    let d_out = rng.vec(outputs, -1.0, 1.0);
    let pos_buf = ctx.buffer_from("positions", &positions)?;
    let table_buf = ctx.buffer_from("table", &table)?;
    let out_buf = ctx.create_buffer("encoded", 4 * outputs as u64)?;
    let d_out_buf = ctx.buffer_from("d_encoded", &d_out)?;
    let d_table_buf = ctx.create_buffer("d_table", 4 * table.len() as u64)?;
    let d_pos_buf = ctx.create_buffer("d_positions", 12 * n as u64)?;
    let gathers = work::hash_gathers(&cfg, n as u64);
    let work = work::hash_encode(&cfg, n as u64);
    let (want_fwd, fwd_ms) = timed(|| hash_oracle::hash_encode_forward(&cfg, &positions, &table));
    let mut want_table = vec![0.0; table.len()];
    let ((), table_ms) = timed(|| {
        hash_oracle::hash_encode_backward_table(&cfg, &positions, &d_out, &mut want_table)
    });
    let (want_pos, pos_ms) =
        timed(|| hash_oracle::hash_encode_backward_position(&cfg, &positions, &table, &d_out));
    // The footprint-weighted grid: footprints log-uniform over 1e-4 to 1e-2
    // grid units (a pixel's cone at the object, from 800 down to 8 pixels
    // across the box: the weights run from 1 to nearly 0 over the levels).
    let mip_cfg = hash_oracle::HashGridConfig {
        footprint_weighting: true,
        ..cfg
    };
    let footprint: Vec<f32> = (0..n).map(|_| 10f32.powf(rng.range(-4.0, -2.0))).collect();
    let fp_buf = ctx.buffer_from("footprint", &footprint)?;
    let (want_fwd_fp, fwd_fp_ms) = timed(|| {
        hash_oracle::hash_encode_forward_footprint(&mip_cfg, &positions, Some(&footprint), &table)
    });
    let mut want_table_fp = vec![0.0; table.len()];
    let ((), table_fp_ms) = timed(|| {
        hash_oracle::hash_encode_backward_table_footprint(
            &mip_cfg,
            &positions,
            Some(&footprint),
            &d_out,
            &mut want_table_fp,
        )
    });
    let (want_pos_fp, pos_fp_ms) = timed(|| {
        hash_oracle::hash_encode_backward_position_footprint(
            &mip_cfg,
            &positions,
            Some(&footprint),
            &table,
            &d_out,
        )
    });
    let mut variants = vec![TableGradVariant::CompareSwap];
    if ctx.info().float_atomic_add {
        variants.insert(0, TableGradVariant::FloatAtomic);
    }
    let mut rows = Vec::new();
    // Both mappings run on every device, so each one's speed is on record.
    for mapping in [Mapping::LevelPerInvocation, Mapping::LanePerSample] {
        let enc = HashEncoding::with_options(ctx, &cfg, variants[0], mapping)?;
        // The forward in both output layouts: rows, and the quads the field
        // uses where the density network is the generated MLP (on CPUs).
        for layout in [BatchLayout::Rows, BatchLayout::Quads] {
            let enc_l = HashEncoding::with_output_layout(ctx, &cfg, variants[0], mapping, layout)?;
            let timing = time_stage(ctx, opts, |rec| {
                enc_l.record_forward(rec, &pos_buf, &table_buf, &out_buf, n as u32)
            })?;
            let got = ctx.download::<f32>(&out_buf)?;
            let got = layout.to_rows(&got[..outputs], n, cfg.n_output_dims());
            let errors = [compare(&got, &want_fwd)];
            let variant = match layout {
                BatchLayout::Rows => format!("{mapping:?}"),
                BatchLayout::Quads => format!("{mapping:?}, Quads"),
            };
            rows.push(
                StageReport::new(
                    "hash_encode_fwd",
                    "samples",
                    timing,
                    work,
                    &errors,
                    ELEMENTWISE_TOL,
                )
                .with_oracle_ms(fwd_ms)
                .with_variant(variant)
                .with_gathers(gathers),
            );
        }
        // The non-atomic partial-tables variant exists for the lane mapping only.
        let mut mapping_variants = variants.clone();
        if mapping == Mapping::LanePerSample {
            mapping_variants.push(TableGradVariant::Partials);
        }
        for &variant in &mapping_variants {
            let enc_v = HashEncoding::with_options(ctx, &cfg, variant, mapping)?;
            let timing = time_stage(ctx, opts, |rec| {
                rec.fill(&d_table_buf, 0);
                enc_v.record_backward_table(rec, &pos_buf, &d_out_buf, &d_table_buf, n as u32)
            })?;
            let errors = [compare(&ctx.download::<f32>(&d_table_buf)?, &want_table)];
            // Atomic accumulation order differs from the oracle's: hashed entries
            // collect thousands of terms, so allow 1e-4 of the largest gradient.
            rows.push(
                StageReport::new(
                    "hash_encode_bwd_table",
                    "samples",
                    timing,
                    work,
                    &errors,
                    1e-4,
                )
                .with_oracle_ms(table_ms)
                .with_variant(format!("{mapping:?}, {variant:?}"))
                .with_gathers(gathers),
            );
        }
        let timing = time_stage(ctx, opts, |rec| {
            enc.record_backward_position(
                rec, &pos_buf, &table_buf, &d_out_buf, &d_pos_buf, n as u32,
            )
        })?;
        let errors = [compare(&ctx.download::<f32>(&d_pos_buf)?, &want_pos)];
        rows.push(
            StageReport::new(
                "hash_encode_bwd_pos",
                "samples",
                timing,
                work,
                &errors,
                ELEMENTWISE_TOL,
            )
            .with_oracle_ms(pos_ms)
            .with_variant(format!("{mapping:?}"))
            .with_gathers(gathers),
        );
        // The footprint-weighted passes, forward in the field's layout there.
        let layout = match mapping {
            Mapping::LanePerSample => BatchLayout::Quads,
            Mapping::LevelPerInvocation => BatchLayout::Rows,
        };
        let mip = HashEncoding::with_output_layout(ctx, &mip_cfg, variants[0], mapping, layout)?;
        let timing = time_stage(ctx, opts, |rec| {
            mip.record_forward_footprint(
                rec,
                &pos_buf,
                Some(&fp_buf),
                &table_buf,
                &out_buf,
                n as u32,
            )
        })?;
        let got = ctx.download::<f32>(&out_buf)?;
        let got = layout.to_rows(&got[..outputs], n, cfg.n_output_dims());
        let name = match layout {
            BatchLayout::Rows => format!("{mapping:?}, footprint"),
            BatchLayout::Quads => format!("{mapping:?}, Quads, footprint"),
        };
        rows.push(
            StageReport::new(
                "hash_encode_fwd",
                "samples",
                timing,
                work,
                &[compare(&got, &want_fwd_fp)],
                ELEMENTWISE_TOL,
            )
            .with_oracle_ms(fwd_fp_ms)
            .with_variant(name)
            .with_gathers(gathers),
        );
        let timing = time_stage(ctx, opts, |rec| {
            rec.fill(&d_table_buf, 0);
            mip.record_backward_table_footprint(
                rec,
                &pos_buf,
                Some(&fp_buf),
                &d_out_buf,
                &d_table_buf,
                n as u32,
            )
        })?;
        let errors = [compare(&ctx.download::<f32>(&d_table_buf)?, &want_table_fp)];
        rows.push(
            StageReport::new(
                "hash_encode_bwd_table",
                "samples",
                timing,
                work,
                &errors,
                1e-4,
            )
            .with_oracle_ms(table_fp_ms)
            .with_variant(format!("{mapping:?}, {:?}, footprint", variants[0]))
            .with_gathers(gathers),
        );
        let timing = time_stage(ctx, opts, |rec| {
            mip.record_backward_position_footprint(
                rec,
                &pos_buf,
                Some(&fp_buf),
                &table_buf,
                &d_out_buf,
                &d_pos_buf,
                n as u32,
            )
        })?;
        let errors = [compare(&ctx.download::<f32>(&d_pos_buf)?, &want_pos_fp)];
        rows.push(
            StageReport::new(
                "hash_encode_bwd_pos",
                "samples",
                timing,
                work,
                &errors,
                ELEMENTWISE_TOL,
            )
            .with_oracle_ms(pos_fp_ms)
            .with_variant(format!("{mapping:?}, footprint"))
            .with_gathers(gathers),
        );
    }
    Ok(rows)
}

/// Degree-4 spherical harmonics (16 coefficients) of 2^20 directions, forward and backward.
pub fn sh_encode(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::sh_encode::SphericalHarmonics;
    use crate::oracle::sh_encode as sh_oracle;
    let n = ((1u64 << 20) / opts.size_divisor).max(1) as usize;
    let mut rng = Rng::new(4);
    let dirs = rng.unit_vectors(n);
    let sh = SphericalHarmonics::new(ctx, 4)?;
    let k = sh.n_coefficients() as usize;
    let d_out = rng.vec(n * k, -1.0, 1.0);
    let dirs_buf = ctx.buffer_from("dirs", &dirs)?;
    let out_buf = ctx.create_buffer("sh", 4 * (n * k) as u64)?;
    let d_out_buf = ctx.buffer_from("d_sh", &d_out)?;
    let d_dir_buf = ctx.create_buffer("d_dirs", 12 * n as u64)?;
    let (sh_want, sh_fwd_ms) = timed(|| sh_oracle::sh_encode_forward(4, &dirs));
    let timing = time_stage(ctx, opts, |rec| {
        sh.record_forward(rec, &dirs_buf, &out_buf, n as u32)
    })?;
    let errors = [compare(&ctx.download::<f32>(&out_buf)?, &sh_want)];
    let work = work::sh_forward(4, n as u64);
    let mut rows = vec![StageReport::new(
        "sh_encode_fwd",
        "dirs",
        timing,
        work,
        &errors,
        ELEMENTWISE_TOL,
    )
    .with_oracle_ms(sh_fwd_ms)];
    let timing = time_stage(ctx, opts, |rec| {
        sh.record_backward(rec, &dirs_buf, &d_out_buf, &d_dir_buf, n as u32)
    })?;
    let (want, sh_bwd_ms) = timed(|| sh_oracle::sh_encode_backward(4, &dirs, &d_out));
    let errors = [compare(&ctx.download::<f32>(&d_dir_buf)?, &want)];
    let work = work::sh_backward(4, n as u64);
    rows.push(
        StageReport::new(
            "sh_encode_bwd",
            "dirs",
            timing,
            work,
            &errors,
            ELEMENTWISE_TOL,
        )
        .with_oracle_ms(sh_bwd_ms),
    );
    Ok(rows)
}

/// Mip-NeRF's conical frustums of 2^12 rays of 64 samples each (2^18
/// samples), pixel-sized cones.
pub fn conical_frustum(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::conical_frustum::{
        ConeRays, ConicalFrustum, FrustumParams, FrustumSamples, GaussianBuffers,
    };
    let n_rays = ((1u64 << 12) / opts.size_divisor).max(1) as usize;
    let per_ray = 64usize;
    let s = n_rays * per_ray;
    let mut rng = Rng::new(19);
    let origins = rng.vec(3 * n_rays, -2.0, 2.0);
    let dirs = rng.unit_vectors(n_rays);
    let radius = rng.vec(n_rays, 0.0, 2e-3);
    let rays: Vec<[u32; 2]> = (0..n_rays)
        .map(|r| [(r * per_ray) as u32, per_ray as u32])
        .collect();
    let t = rng.vec(s, 0.5, 6.0);
    let dt = rng.vec(s, 0.0, 0.1);
    let params = FrustumParams {
        box_min: [-1.5; 3],
        inv_size: [1.0 / 3.0; 3],
    };
    let kernel = ConicalFrustum::new(ctx)?;
    let o = ctx.buffer_from("frustum origins", &origins)?;
    let d = ctx.buffer_from("frustum dirs", &dirs)?;
    let r = ctx.buffer_from("frustum radius", &radius)?;
    let tb = ctx.buffer_from("frustum t", &t)?;
    let dtb = ctx.buffer_from("frustum dt", &dt)?;
    let rays_buf = ctx.buffer_from("frustum rays", &rays)?;
    let mean = ctx.create_buffer("frustum mean", 12 * s as u64)?;
    let var = ctx.create_buffer("frustum var", 12 * s as u64)?;
    let cone = ConeRays {
        origins: &o,
        dirs: &d,
        radius: &r,
    };
    let samples = FrustumSamples {
        rays: &rays_buf,
        t: &tb,
        dt: &dtb,
    };
    let out = GaussianBuffers {
        mean: &mean,
        var: &var,
    };
    let timing = time_stage(ctx, opts, |rec| {
        kernel.record(rec, &params, &cone, &samples, &out, n_rays as u32, s as u32)
    })?;
    let (want, oracle_ms) = timed(|| {
        oracle::conical_frustum::conical_frustum(&params, &origins, &dirs, &radius, &rays, &t, &dt)
    });
    let (want_mean, want_var) = want.map_err(Error::Invalid)?;
    let errors = [
        compare(&ctx.download::<f32>(&mean)?, &want_mean),
        compare(&ctx.download::<f32>(&var)?, &want_var),
    ];
    Ok(vec![StageReport::new(
        "conical_frustum",
        "samples",
        timing,
        work::conical_frustum(n_rays as u64, s as u64),
        &errors,
        ELEMENTWISE_TOL,
    )
    .with_oracle_ms(oracle_ms)])
}

/// Mip-NeRF's integrated positional encoding (L = 16: 48 rows, 96
/// features) of 2^16 Gaussians, forward and backward. Tolerance: Vulkan's
/// `sin` / `cos` accuracy (2^-11), relative to the largest value.
pub fn ipe_encode(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::ipe_encode::{FourierConfig, GaussianBuffers, IpeEncoding};
    use crate::oracle::ipe_encode as ipe_oracle;
    const IPE_TOL: f64 = 5e-4;
    let n = ((1u64 << 16) / opts.size_divisor).max(1) as usize;
    let cfg = FourierConfig::positional(3, 16, false);
    let (m, w) = (cfg.n_features(), cfg.n_output_dims());
    let mut rng = Rng::new(16);
    let mean = rng.vec(3 * n, 0.0, 1.0);
    // Footprints from a hundredth of a cell of the top octave to the box.
    let var: Vec<f32> = (0..3 * n)
        .map(|_| 10f32.powf(rng.range(-12.0, -2.0)))
        .collect();
    let d_out = rng.vec(n * w, -1.0, 1.0);
    let enc = IpeEncoding::new(ctx, &cfg)?;
    let mean_buf = ctx.buffer_from("ipe mean", &mean)?;
    let var_buf = ctx.buffer_from("ipe var", &var)?;
    let out = ctx.create_buffer("ipe out", 4 * (n * w) as u64)?;
    let d_out_buf = ctx.buffer_from("ipe d_out", &d_out)?;
    let d_mean = ctx.create_buffer("ipe d_mean", 12 * n as u64)?;
    let d_var = ctx.create_buffer("ipe d_var", 12 * n as u64)?;
    let g = GaussianBuffers {
        mean: &mean_buf,
        var: &var_buf,
    };
    let d_g = GaussianBuffers {
        mean: &d_mean,
        var: &d_var,
    };
    let timing = time_stage(ctx, opts, |rec| enc.record_forward(rec, &g, &out, n as u32))?;
    let (want, fwd_ms) = timed(|| ipe_oracle::ipe_encode_forward(&cfg, &mean, &var));
    let errors = [compare(&ctx.download::<f32>(&out)?, &want)];
    let mut rows = vec![StageReport::new(
        "ipe_encode_fwd",
        "gaussians",
        timing,
        work::ipe_forward(3, m as u64, n as u64),
        &errors,
        IPE_TOL,
    )
    .with_oracle_ms(fwd_ms)];
    let timing = time_stage(ctx, opts, |rec| {
        enc.record_backward(rec, &g, &d_out_buf, &d_g, n as u32)
    })?;
    let ((want_m, want_v), bwd_ms) =
        timed(|| ipe_oracle::ipe_encode_backward(&cfg, &mean, &var, &d_out));
    let errors = [
        compare(&ctx.download::<f32>(&d_mean)?, &want_m),
        compare(&ctx.download::<f32>(&d_var)?, &want_v),
    ];
    rows.push(
        StageReport::new(
            "ipe_encode_bwd",
            "gaussians",
            timing,
            work::ipe_backward(3, m as u64, n as u64),
            &errors,
            IPE_TOL,
        )
        .with_oracle_ms(bwd_ms),
    );
    Ok(rows)
}

/// Compositing 2^16 rays of 0 to 64 samples each (about 2^21 samples), forward
/// and the fused Huber loss + backward.
pub fn composite(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::composite::{
        Compositor, ForwardBuffers, GradientBuffers, Loss, SampleBuffers, DEFAULT_THRESHOLD,
    };
    use crate::oracle::composite as comp_oracle;
    let n_rays = ((1u64 << 16) / opts.size_divisor).max(1) as usize;
    let mut rng = Rng::new(5);
    let mut rays = Vec::with_capacity(n_rays);
    let mut total = 0u32;
    for _ in 0..n_rays {
        let count = rng.below(65);
        rays.push([total, count]);
        total += count;
    }
    let s = total as usize;
    let sigma = rng.vec(s, 0.0, 8.0);
    let rgb = rng.vec(3 * s, 0.0, 1.0);
    let dt = rng.vec(s, 0.005, 0.05);
    let t: Vec<f32> = (0..s).map(|i| 0.5 + 0.01 * (i % 64) as f32).collect();
    let background = rng.vec(3 * n_rays, 0.0, 1.0);
    let target = rng.vec(3 * n_rays, 0.0, 1.0);
    let comp = Compositor::new(ctx, DEFAULT_THRESHOLD)?;
    let flat_rays: Vec<u32> = rays.iter().flatten().copied().collect();
    let bufs = [
        ctx.buffer_from("rays", &flat_rays)?,
        ctx.buffer_from("sigma", &sigma)?,
        ctx.buffer_from("rgb", &rgb)?,
        ctx.buffer_from("dt", &dt)?,
        ctx.buffer_from("t", &t)?,
    ];
    let samples = SampleBuffers {
        rays: &bufs[0],
        sigma: &bufs[1],
        rgb: &bufs[2],
        dt: &bufs[3],
        t: &bufs[4],
    };
    let bg_buf = ctx.buffer_from("background", &background)?;
    let target_buf = ctx.buffer_from("target", &target)?;
    let fwd_bufs = [
        ctx.create_buffer("color", 12 * n_rays as u64)?,
        ctx.create_buffer("opacity", 4 * n_rays as u64)?,
        ctx.create_buffer("depth", 4 * n_rays as u64)?,
        ctx.create_buffer("samples_used", 4 * n_rays as u64)?,
    ];
    let fwd = ForwardBuffers {
        color: &fwd_bufs[0],
        opacity: &fwd_bufs[1],
        depth: &fwd_bufs[2],
        samples_used: &fwd_bufs[3],
    };
    let grad_bufs = [
        ctx.create_buffer("d_sigma", 4 * s as u64)?,
        ctx.create_buffer("d_rgb", 12 * s as u64)?,
        ctx.create_buffer("loss", 4 * n_rays as u64)?,
    ];
    let grads = GradientBuffers {
        d_sigma: &grad_bufs[0],
        d_rgb: &grad_bufs[1],
        loss: &grad_bufs[2],
    };
    let oracle_samples = comp_oracle::RaySamples {
        rays: &rays,
        sigma: &sigma,
        rgb: &rgb,
        dt: &dt,
        t: &t,
    };
    let (want, comp_fwd_ms) =
        timed(|| comp_oracle::composite_forward(&oracle_samples, &background, DEFAULT_THRESHOLD));

    let timing = time_stage(ctx, opts, |rec| {
        comp.record_forward(rec, &samples, &bg_buf, &fwd, n_rays as u32)
    })?;
    let errors = [
        compare(&ctx.download::<f32>(&fwd_bufs[0])?, &want.color),
        compare(&ctx.download::<f32>(&fwd_bufs[1])?, &want.opacity),
        compare(&ctx.download::<f32>(&fwd_bufs[2])?, &want.depth),
    ];
    let used: u64 = want.samples_used.iter().map(|&u| u as u64).sum();
    let mut rows = vec![StageReport::new(
        "composite_fwd",
        "samples",
        timing,
        work::composite_forward(used),
        &errors,
        ELEMENTWISE_TOL,
    )
    .with_oracle_ms(comp_fwd_ms)];

    let loss = Loss::Huber { delta: 0.1 };
    let scale = 1.0 / n_rays as f32;
    let timing = time_stage(ctx, opts, |rec| {
        comp.record_backward(
            rec,
            &samples,
            &target_buf,
            &fwd,
            loss,
            scale,
            &grads,
            n_rays as u32,
        )
    })?;
    let (want_g, comp_bwd_ms) =
        timed(|| comp_oracle::composite_backward(&oracle_samples, &target, &want, loss, scale));
    let errors = [
        compare(&ctx.download::<f32>(&grad_bufs[0])?, &want_g.d_sigma),
        compare(&ctx.download::<f32>(&grad_bufs[1])?, &want_g.d_rgb),
        compare(&ctx.download::<f32>(&grad_bufs[2])?, &want_g.loss),
    ];
    // d_sigma is a difference of nearly equal terms (exp() ulps amplified): 3e-5.
    rows.push(
        StageReport::new(
            "composite_bwd_huber",
            "samples",
            timing,
            work::composite_backward(used),
            &errors,
            3e-5,
        )
        .with_oracle_ms(comp_bwd_ms),
    );
    Ok(rows)
}

/// The fused MLP at Instant-NGP's two shapes, batch 2^16: the density network
/// (32 -> 64 -> 16) and the colour network (32 -> 64 -> 64 -> 3, sigmoid).
/// Forward, and backward (input and weight gradients) with every weight-gradient
/// reduction the device supports.
pub fn mlp(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::mlp::{FusedMlp, GradReduction};
    use crate::oracle::mlp::{self as mlp_oracle, MlpConfig, OutputActivation};
    let n = ((1u64 << 16) / opts.size_divisor).max(1) as usize;
    let shapes = [
        (
            "density",
            MlpConfig::new(32, 64, 1, 16, OutputActivation::None),
        ),
        (
            "color",
            MlpConfig::new(32, 64, 2, 3, OutputActivation::Sigmoid),
        ),
    ];
    let mut rows = Vec::new();
    for (label, cfg) in shapes {
        let mut rng = Rng::new(6);
        let weights = cfg.init_params(&mut rng);
        let input = rng.vec(n * cfg.n_input as usize, -1.0, 1.0);
        let d_output = rng.vec(n * cfg.n_output as usize, -1.0, 1.0);
        let mut net = FusedMlp::new(ctx, &cfg)?;
        let w_buf = ctx.buffer_from("weights", &weights)?;
        let in_buf = ctx.buffer_from("input", &input)?;
        let out_buf = ctx.create_buffer("output", 4 * (n * cfg.n_output as usize) as u64)?;
        let act_buf = ctx.create_buffer("activations", 4 * cfg.activations_len(n) as u64)?;
        let d_out_buf = ctx.buffer_from("d_output", &d_output)?;
        let d_in_buf = ctx.create_buffer("d_input", 4 * input.len() as u64)?;
        let d_w_buf = ctx.create_buffer("d_weights", 4 * weights.len() as u64)?;

        let timing = time_stage(ctx, opts, |rec| {
            net.record_forward(rec, &in_buf, &w_buf, &out_buf, &act_buf, n as u32)
        })?;
        let ((want_out, want_act), mlp_fwd_ms) =
            timed(|| mlp_oracle::mlp_forward(&cfg, &weights, &input, n));
        let errors = [
            compare(&ctx.download::<f32>(&out_buf)?, &want_out),
            compare(&ctx.download::<f32>(&act_buf)?, &want_act),
        ];
        let work = work::mlp_forward(&cfg, n as u64, true);
        rows.push(
            StageReport::new(
                &format!("mlp_{label}_fwd"),
                "samples",
                timing,
                work,
                &errors,
                ELEMENTWISE_TOL,
            )
            .with_oracle_ms(mlp_fwd_ms),
        );

        let ((want_d_in, want_d_w), mlp_bwd_ms) = timed(|| {
            mlp_oracle::mlp_backward(&cfg, &weights, &input, &want_act, &want_out, &d_output, n)
        });
        let mut reductions = vec![GradReduction::Partials];
        if ctx.info().float_atomic_add {
            reductions.insert(0, GradReduction::FloatAtomics);
        }
        for reduction in reductions {
            net.set_grad_reduction(ctx, reduction)?;
            let net = &net;
            let timing = time_stage(ctx, opts, |rec| {
                rec.fill(&d_w_buf, 0);
                net.record_backward(
                    rec, &in_buf, &w_buf, &act_buf, &out_buf, &d_out_buf, &d_in_buf, &d_w_buf,
                    n as u32,
                )
            })?;
            let errors = [
                compare(&ctx.download::<f32>(&d_in_buf)?, &want_d_in),
                compare(&ctx.download::<f32>(&d_w_buf)?, &want_d_w),
            ];
            let work = work::mlp_backward(&cfg, n as u64);
            // Weight gradients sum n terms in another order than the oracle's f64 sum.
            rows.push(
                StageReport::new(
                    &format!("mlp_{label}_bwd"),
                    "samples",
                    timing,
                    work,
                    &errors,
                    1e-4,
                )
                .with_oracle_ms(mlp_bwd_ms)
                .with_variant(format!("{reduction:?}")),
            );
        }
    }
    Ok(rows)
}

/// The generated, straight-line MLP kernels (src/kernels/mlp_fast.rs) at
/// Instant-NGP's shapes, batches 2^16 and 2^18 (divided by the size divisor),
/// each beside the multiply-add ceiling measured just before it.
pub fn mlp_generated(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use super::generated_mlp::{bench_generated_mlp, MlpBenchOptions};
    let defaults = MlpBenchOptions::default();
    let batches = defaults
        .batches
        .iter()
        .map(|&b| ((b as u64 / opts.size_divisor).max(1)) as u32)
        .collect();
    bench_generated_mlp(
        ctx,
        &MlpBenchOptions {
            bench: *opts,
            batches,
            ..defaults
        },
    )
}

/// The glue between the density and colour networks (truncated exp of the
/// density, SH and density outputs packed for the colour MLP) over 2^18
/// samples, forward and backward.
pub fn field_glue(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::field_glue::{FieldGlue, GlueConfig};
    use crate::oracle::field_glue as glue_oracle;
    let n = hash_samples(opts);
    let cfg = GlueConfig::default();
    let (ns, nd, nc) = (
        cfg.n_sh as usize,
        cfg.n_density as usize,
        cfg.n_color_in() as usize,
    );
    let mut rng = Rng::new(7);
    let density_out = rng.vec(n * nd, -3.0, 3.0);
    let sh = rng.vec(n * ns, -1.0, 1.0);
    let d_sigma = rng.vec(n, -1.0, 1.0);
    let d_color_in = rng.vec(n * nc, -1.0, 1.0);
    let glue = FieldGlue::new(ctx, cfg)?;
    let b = [
        ctx.buffer_from("density_out", &density_out)?,
        ctx.buffer_from("sh", &sh)?,
        ctx.create_buffer("sigma", 4 * n as u64)?,
        ctx.create_buffer("color_in", 4 * (n * nc) as u64)?,
        ctx.buffer_from("d_sigma", &d_sigma)?,
        ctx.buffer_from("d_color_in", &d_color_in)?,
        ctx.create_buffer("d_density_out", 4 * (n * nd) as u64)?,
        ctx.create_buffer("d_sh", 4 * (n * ns) as u64)?,
    ];
    let timing = time_stage(ctx, opts, |rec| {
        glue.record_forward(rec, &b[0], &b[1], &b[2], &b[3], None, n as u32)
    })?;
    let (want, fwd_ms) = timed(|| glue_oracle::field_glue_forward(&cfg, &density_out, &sh));
    let errors = [
        compare(&ctx.download::<f32>(&b[2])?, &want.sigma),
        compare(&ctx.download::<f32>(&b[3])?, &want.color_in),
    ];
    let work = work::glue_forward(&cfg, n as u64);
    let mut fwd = StageReport::new(
        "field_glue_fwd",
        "samples",
        timing,
        work,
        &errors,
        ELEMENTWISE_TOL,
    )
    .with_oracle_ms(fwd_ms);
    if glue.lane_kernels() {
        fwd = fwd.with_variant("LanePerSample");
    }
    let mut rows = vec![fwd];
    let timing = time_stage(ctx, opts, |rec| {
        glue.record_backward(rec, &b[0], &b[4], &b[5], &b[6], Some(&b[7]), n as u32)
    })?;
    let (want, bwd_ms) =
        timed(|| glue_oracle::field_glue_backward(&cfg, &density_out, &d_sigma, &d_color_in));
    let errors = [
        compare(&ctx.download::<f32>(&b[6])?, &want.d_density_out),
        compare(&ctx.download::<f32>(&b[7])?, &want.d_sh),
    ];
    let work = work::glue_backward(&cfg, n as u64, true);
    let mut bwd = StageReport::new(
        "field_glue_bwd",
        "samples",
        timing,
        work,
        &errors,
        ELEMENTWISE_TOL,
    )
    .with_oracle_ms(bwd_ms);
    if glue.lane_kernels() {
        bwd = bwd.with_variant("LanePerSample");
    }
    rows.push(bwd);
    Ok(rows)
}

/// The occupancy-grid march of 2^14 rays from outside the Blender box
/// through a 128^3 grid with about one cell in eight occupied (count, scan and
/// write passes), training jitter on.
pub fn march(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::data::BLENDER_AABB;
    use crate::kernels::march::{MarchBuffers, MarchParams, Marcher, RayBuffers};
    use crate::oracle::occupancy::GridLayout;
    let n = ((1u64 << 14) / opts.size_divisor).max(1) as usize;
    let layout = GridLayout::new(128, 1).expect("128^3 is a valid grid");
    let params = MarchParams::new(&BLENDER_AABB, layout, 0.0, 1024);
    let mut rng = Rng::new(8);
    let bitfield: Vec<u32> = (0..layout.words())
        .map(|_| rng.below(u32::MAX) & rng.below(u32::MAX) & rng.below(u32::MAX))
        .collect();
    // Rays from a sphere of radius 4 towards points inside the box.
    let eyes = rng.unit_vectors(n);
    let targets = rng.vec(3 * n, -1.0, 1.0);
    let mut origins = Vec::with_capacity(3 * n);
    let mut dirs = Vec::with_capacity(3 * n);
    for r in 0..n {
        let o: Vec<f32> = (0..3).map(|k| 4.0 * eyes[3 * r + k]).collect();
        let d: Vec<f32> = (0..3).map(|k| targets[3 * r + k] - o[k]).collect();
        let len = d.iter().map(|v| v * v).sum::<f32>().sqrt();
        origins.extend(&o);
        dirs.extend(d.iter().map(|v| v / len));
    }
    let cap = (n * 256) as u64;
    let marcher = Marcher::new(ctx, n as u32)?;
    let b = [
        ctx.buffer_from("origins", &origins)?,
        ctx.buffer_from("dirs", &dirs)?,
        ctx.buffer_from("bitfield", &bitfield)?,
        ctx.create_buffer("rays", 8 * n as u64)?,
        ctx.create_buffer("positions", 12 * cap)?,
        ctx.create_buffer("sample dirs", 12 * cap)?,
        ctx.create_buffer("dt", 4 * cap)?,
        ctx.create_buffer("t", 4 * cap)?,
        ctx.create_buffer("totals", 8)?,
    ];
    let out = MarchBuffers {
        rays: &b[3],
        positions: &b[4],
        dirs: &b[5],
        dt: &b[6],
        t: &b[7],
        totals: &b[8],
    };
    let rays = RayBuffers {
        origins: &b[0],
        dirs: &b[1],
    };
    let timing = time_stage(ctx, opts, |rec| {
        marcher.record(rec, &params, &rays, &b[2], &out, n as u32, Some(9))
    })?;
    let (want, oracle_ms) =
        timed(|| oracle::march::march(&params, &bitfield, &origins, &dirs, Some(9), cap as u32));
    let totals: Vec<u32> = ctx.download(&b[8])?;
    let s = want.written as usize;
    let take = |buf: &crate::vk::Buffer, w: usize| -> Result<Vec<f32>> {
        let mut v: Vec<f32> = ctx.download(buf)?;
        v.truncate(w * s);
        Ok(v)
    };
    let got_rays: Vec<u32> = ctx.download(&b[3])?;
    let want_rays: Vec<u32> = want.rays.iter().flatten().copied().collect();
    let as_f32 = |v: &[u32]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
    let errors = if totals[0] as usize == s {
        vec![
            compare(&as_f32(&totals), &as_f32(&[want.written, want.wanted])),
            compare(&as_f32(&got_rays[..2 * n]), &as_f32(&want_rays)),
            compare(&take(&b[7], 1)?, &want.t),
            compare(&take(&b[6], 1)?, &want.dt),
            compare(&take(&b[4], 3)?, &want.positions),
        ]
    } else {
        // Different sample counts: report the counts' difference as the error.
        vec![compare(
            &as_f32(&totals),
            &as_f32(&[want.written, want.wanted]),
        )]
    };
    Ok(vec![StageReport::new(
        "march",
        "rays",
        timing,
        work::march(n as u64, s as u64),
        &errors,
        ELEMENTWISE_TOL,
    )
    .with_oracle_ms(oracle_ms)
    .with_notes(format!(
        "{s} samples ({:.1} per ray)",
        s as f64 / n as f64
    ))])
}

/// Training rays: 2^16 rays drawn from 16 random 200x200 RGBA images with
/// pinhole cameras around the origin, jittered, random backgrounds.
pub fn ray_batch(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::data::{Camera, Frame, Image, Intrinsics};
    use crate::kernels::ray_batch::{RayBatch, RayBatchOptions, RayGenerator, TrainImages};
    use glam::Vec3;
    let n = ((1u64 << 16) / opts.size_divisor).max(1) as u32;
    let (w, h) = (200u32, 200u32);
    let mut rng = Rng::new(10);
    let frames: Vec<Frame> = (0..16)
        .map(|i| {
            let pixels = (0..w * h * 4).map(|_| rng.below(256) as u8).collect();
            let dir = Vec3::from_slice(&rng.unit_vectors(1));
            let up = if dir.z.abs() > 0.9 { Vec3::X } else { Vec3::Z };
            Frame {
                camera: Camera::look_at(
                    Intrinsics::from_fov_x(w, h, 0.7),
                    4.0 * dir,
                    Vec3::ZERO,
                    up,
                ),
                image: Image::new(w, h, 4, pixels),
                file: format!("bench_{i}.png").into(),
                depth_file: None,
                bounds: None,
                scale: 1,
                time: None,
                warp_id: None,
                appearance_id: None,
            }
        })
        .collect();
    let images = TrainImages::new(ctx, &frames)?;
    let gen = RayGenerator::new(ctx)?;
    let batch = RayBatch::new(ctx, n)?;
    let options = RayBatchOptions::default();
    let out = batch.buffers();
    let timing = time_stage(ctx, opts, |rec| {
        gen.record_batch(rec, &images, 1, 2, &options, &out, n)
    })?;
    let got = batch.download(ctx)?;
    let cameras: Vec<_> = frames
        .iter()
        .map(|f| oracle::ray_batch::CameraParams::from_camera(&f.camera))
        .collect();
    let packed: Vec<Vec<u32>> = frames
        .iter()
        .map(|f| oracle::ray_batch::pack_rgba8(&f.image))
        .collect();
    let (want, oracle_ms) =
        timed(|| oracle::ray_batch::ray_batch(&cameras, &packed, 1, 2, &options, n));
    let as_f32 = |v: &[u32]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
    let errors = [
        compare(&got.origin, &want.origin),
        compare(&got.direction, &want.direction),
        compare(&got.target, &want.target),
        compare(&got.background, &want.background),
        compare(&as_f32(&got.pixel), &as_f32(&want.pixel)),
    ];
    Ok(vec![StageReport::new(
        "ray_batch",
        "rays",
        timing,
        work::ray_batch(n as u64),
        &errors,
        ELEMENTWISE_TOL,
    )
    .with_oracle_ms(oracle_ms)])
}

/// Every kernel's stages, in a fixed order.
pub fn run_all(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    run_filtered(ctx, opts, None)
}

type Stage = fn(&Context, &BenchOptions) -> Result<Vec<StageReport>>;

/// The stages whose group name contains `filter` (all when `None`).
pub fn run_filtered(
    ctx: &Context,
    opts: &BenchOptions,
    filter: Option<&str>,
) -> Result<Vec<StageReport>> {
    let stages: Vec<(&str, Stage)> = vec![
        ("adam", adam),
        ("reduce_sum", |c, o| reduce_sum(c, o).map(|r| vec![r])),
        ("hash_encode", hash_encode),
        ("sh_encode", sh_encode),
        ("ipe_encode", ipe_encode),
        ("conical_frustum", conical_frustum),
        ("ray_batch", ray_batch),
        ("field_glue", field_glue),
        ("march", march),
        ("composite", composite),
        ("mlp", mlp),
        ("mlp_generated", mlp_generated),
        ("dense", dense),
        ("deform_encode", deform_encode),
        ("se3_warp", se3_warp),
        ("elastic_loss", elastic_loss),
    ];
    let mut rows = Vec::new();
    for (name, stage) in stages {
        if filter.is_none_or(|f| name.contains(f)) {
            rows.extend(stage(ctx, opts)?);
        }
    }
    Ok(rows)
}

/// The dense MLP (src/kernels/dense.rs) at the NeRF family's shapes: NeRF's
/// 8 x 256 trunk with its skip and its colour network, a SIREN 3 x 256, over
/// 2^14 samples (divided by the size divisor). Forward checked against the
/// oracle on the first 64 samples and the last; forward + backward timed
/// together (input and parameter gradients: three times the forward's
/// multiply-adds), its parameter gradient checked on a separate batch of 256.
pub fn dense(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::dense::{forward_flops, DenseMlp};
    use crate::oracle::dense::{dense_backward, dense_forward, DenseActivation, DenseConfig};
    let n = ((1u64 << 14) / opts.size_divisor).max(1) as u32;
    let mut trunk = DenseConfig::relu(63, 256, 8, 257, DenseActivation::None);
    trunk.layers[5].skip = true;
    let nets = [
        ("nerf trunk 63-256x8-257", trunk),
        (
            "nerf colour 283-128-3",
            DenseConfig::relu(283, 128, 1, 3, DenseActivation::Sigmoid),
        ),
        (
            "siren 2-256x3-3",
            DenseConfig::siren(2, 256, 3, 3, 30.0, DenseActivation::None),
        ),
    ];
    let mut rows = Vec::new();
    for (name, cfg) in nets {
        let start = std::time::Instant::now();
        let mut mlp = DenseMlp::new(ctx, &cfg)?;
        mlp.reserve(ctx, n)?;
        let build_ms = start.elapsed().as_secs_f64() * 1e3;
        let mut rng = Rng::new(3);
        let params = cfg.init_params(&mut rng);
        let (ni, no) = (cfg.n_input as usize, cfg.n_output() as usize);
        let x = rng.vec(n as usize * ni, -1.0, 1.0);
        let dy = rng.vec(n as usize * no, -1.0, 1.0);
        let p = ctx.buffer_from("dense params", &params)?;
        let xb = ctx.buffer_from("dense input", &x)?;
        let dyb = ctx.buffer_from("dense d_output", &dy)?;
        let y = ctx.create_buffer("dense output", 4 * n as u64 * no as u64)?;
        let dp = ctx.create_buffer("dense d_params", 4 * params.len() as u64)?;
        let fwd = time_stage(ctx, opts, |rec| mlp.record_forward(rec, &xb, &p, &y, n))?;
        let m = 64.min(n as usize);
        let mut idx: Vec<usize> = (0..m).collect();
        idx.push(n as usize - 1);
        let sub: Vec<f32> = idx
            .iter()
            .flat_map(|&s| x[s * ni..(s + 1) * ni].to_vec())
            .collect();
        let (want, oracle_ms) = timed(|| dense_forward(&cfg, &params, &sub, idx.len()));
        let got: Vec<f32> = ctx.download(&y)?;
        let got: Vec<f32> = idx
            .iter()
            .flat_map(|&s| got[s * no..(s + 1) * no].to_vec())
            .collect();
        let flops = forward_flops(&cfg, n as u64);
        let notes = format!(
            "{} pipelines built in {build_ms:.0} ms; first forward (lavapipe compiles at the first dispatch) {:.0} ms",
            mlp.pipeline_count(),
            fwd.ms_first
        );
        rows.push(
            StageReport::new(
                &format!("dense {name} forward"),
                "samples",
                fwd,
                Work {
                    elements: n as u64,
                    flops: Some(flops),
                    bytes: None,
                },
                &[compare(&got, want.output())],
                1e-4,
            )
            .with_oracle_ms(oracle_ms * n as f64 / idx.len() as f64)
            .with_notes(notes),
        );
        let both = time_stage(ctx, opts, |rec| {
            rec.fill(&dp, 0);
            mlp.record_forward(rec, &xb, &p, &y, n)?;
            mlp.record_backward(rec, &xb, &p, &y, &dyb, None, &dp, n)
        })?;
        // The parameter gradient on 256 samples against the oracle's.
        let k = 256.min(n) as usize;
        let saved = dense_forward(&cfg, &params, &x[..k * ni], k);
        let (_, want_dp) = dense_backward(&cfg, &params, &x[..k * ni], &saved, &dy[..k * no], k);
        let mut rec = ctx.recorder();
        rec.fill(&dp, 0);
        mlp.record_forward(&mut rec, &xb, &p, &y, k as u32)?;
        mlp.record_backward(&mut rec, &xb, &p, &y, &dyb, None, &dp, k as u32)?;
        ctx.submit(rec)?;
        let got_dp: Vec<f32> = ctx.download(&dp)?;
        rows.push(
            StageReport::new(
                &format!("dense {name} forward+backward"),
                "samples",
                both,
                Work {
                    elements: n as u64,
                    flops: Some(3.0 * flops),
                    bytes: None,
                },
                &[compare(&got_dp, &want_dp)],
                1e-3,
            )
            .with_notes(format!("first run {:.0} ms", both.ms_first)),
        );
    }
    Ok(rows)
}

/// Relative tolerance of the deformation kernels that call `sin` / `cos`:
/// Vulkan's 2^-11 bound on them, relative to values of order 1.
const DEFORM_TOL: f64 = 5e-4;

/// Nerfies' deformation input (L = 8, an 8-wide code: 59 columns) of 2^18
/// points over 100 images at the full window, and its code gradient
/// (the device's variant). Tolerance of the gradient: f32 sums of `K`
/// (about 2600) values per entry in any order are within `K 2^-24` of their
/// absolute sum (about `K / 2`), against entries of about `sqrt(K)`: `K^1.5
/// 2^-24` relative.
pub fn deform_encode(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::deform_encode::{DeformEncode, DeformEncodeConfig};
    use crate::oracle::deform_encode as enc_oracle;
    let n = ((1u64 << 18) / opts.size_divisor).max(1) as usize;
    let cfg = DeformEncodeConfig::nerfies();
    let (w, cd) = (cfg.width() as usize, cfg.code_dims as usize);
    let rows = 100u32;
    let mut rng = Rng::new(90);
    let positions = rng.vec(3 * n, 0.0, 1.0);
    let image: Vec<u32> = (0..n).map(|_| rng.below(rows)).collect();
    let codes = rng.vec(rows as usize * cd, -1.0, 1.0);
    let d_out = rng.vec(n * w, -1.0, 1.0);
    let alpha = cfg.n_freqs as f32;
    let enc = DeformEncode::new(ctx, &cfg)?;
    let p = ctx.buffer_from("deform positions", &positions)?;
    let i = ctx.buffer_from("deform image", &image)?;
    let c = ctx.buffer_from("deform codes", &codes)?;
    let out = ctx.create_buffer("deform encoded", 4 * (n * w) as u64)?;
    let g = ctx.buffer_from("deform d_encoded", &d_out)?;
    let dc = ctx.create_buffer("deform d_codes", 4 * codes.len() as u64)?;
    let timing = time_stage(ctx, opts, |rec| {
        enc.record_forward(rec, &p, &i, &c, alpha, &out, n as u32)
    })?;
    let (want, fwd_ms) =
        timed(|| enc_oracle::deform_encode_forward(&cfg, &positions, &image, &codes, alpha));
    let errors = [compare(&ctx.download::<f32>(&out)?, &want)];
    let mut report = vec![StageReport::new(
        "deform_encode_fwd",
        "points",
        timing,
        work::deform_encode(cfg.n_freqs, cfg.code_dims, n as u64),
        &errors,
        DEFORM_TOL,
    )
    .with_oracle_ms(fwd_ms)];
    let timing = time_stage(ctx, opts, |rec| {
        rec.fill(&dc, 0);
        enc.record_backward_codes(rec, &g, &i, &dc, n as u32)
    })?;
    let mut want = vec![0.0; codes.len()];
    let ((), bwd_ms) =
        timed(|| enc_oracle::deform_encode_backward_codes(&cfg, &d_out, &image, &mut want));
    let errors = [compare(&ctx.download::<f32>(&dc)?, &want)];
    let per_entry = n as f64 / rows as f64;
    report.push(
        StageReport::new(
            "deform_encode_bwd_codes",
            "points",
            timing,
            work::deform_encode_backward_codes(cfg.code_dims, n as u64),
            &errors,
            (per_entry * 2f64.powi(-24) * per_entry.sqrt()).max(1e-6),
        )
        .with_oracle_ms(bwd_ms)
        .with_variant(format!("{:?}", enc.variant())),
    );
    Ok(report)
}

/// Nerfies' SE(3) warp of 2^18 points (params rows of 8: the deformation
/// MLP's output padded to a multiple of 4), angles up to 3, forward and
/// backward.
pub fn se3_warp(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::se3_warp::{Se3Warp, WarpMode};
    use crate::oracle::se3_warp as warp_oracle;
    let n = ((1u64 << 18) / opts.size_divisor).max(1) as usize;
    let stride = 8usize;
    let mut rng = Rng::new(91);
    let positions = rng.vec(3 * n, 0.0, 1.0);
    let mut params = rng.vec(n * stride, -0.3, 0.3);
    let axes = rng.unit_vectors(n);
    for k in 0..n {
        let theta = rng.range(0.0, 3.0);
        for a in 0..3 {
            params[k * stride + a] = axes[3 * k + a] * theta;
        }
    }
    let d_warped = rng.vec(3 * n, -1.0, 1.0);
    let warp = Se3Warp::new(ctx, WarpMode::Se3)?;
    let x = ctx.buffer_from("se3 positions", &positions)?;
    let pb = ctx.buffer_from("se3 params", &params)?;
    let y = ctx.create_buffer("se3 warped", 12 * n as u64)?;
    let g = ctx.buffer_from("se3 d_warped", &d_warped)?;
    let dp = ctx.create_buffer("se3 d_params", 4 * (n * stride) as u64)?;
    let s = stride as u32;
    let timing = time_stage(ctx, opts, |rec| {
        warp.record_forward(rec, &x, &pb, s, &y, n as u32)
    })?;
    let (want, fwd_ms) =
        timed(|| warp_oracle::se3_warp_forward(WarpMode::Se3, &positions, &params, stride));
    let errors = [compare(&ctx.download::<f32>(&y)?, &want)];
    let mut report = vec![StageReport::new(
        "se3_warp_fwd",
        "points",
        timing,
        work::se3_warp_forward(s, n as u64),
        &errors,
        DEFORM_TOL,
    )
    .with_oracle_ms(fwd_ms)];
    let timing = time_stage(ctx, opts, |rec| {
        warp.record_backward(rec, &x, &pb, s, &g, &dp, n as u32)
    })?;
    let (want, bwd_ms) = timed(|| {
        warp_oracle::se3_warp_backward(WarpMode::Se3, &positions, &params, stride, &d_warped)
    });
    let errors = [compare(&ctx.download::<f32>(&dp)?, &want)];
    report.push(
        StageReport::new(
            "se3_warp_bwd",
            "points",
            timing,
            work::se3_warp_backward(s, n as u64),
            &errors,
            DEFORM_TOL,
        )
        .with_oracle_ms(bwd_ms),
    );
    Ok(report)
}

/// Nerfies' elastic loss of 2^14 probes (Jacobians near the identity and
/// strongly deformed ones, h = 1e-2, c = 0.03). Tolerance 1e-3 relative:
/// f32 eigenvalues of `J^T J` against the f64 oracle's, whose error bound
/// `tests/suite/elastic_loss.rs` derives probe by probe.
pub fn elastic_loss(ctx: &Context, opts: &BenchOptions) -> Result<Vec<StageReport>> {
    use crate::kernels::elastic_loss::{ElasticLoss, NERFIES_ELASTIC_SCALE};
    let m = ((1u64 << 14) / opts.size_divisor).max(1) as usize;
    let h = 1e-2f32;
    let mut rng = Rng::new(92);
    let mut warped = Vec::with_capacity(12 * m);
    for p in 0..m {
        let spread = if p % 2 == 0 { 0.05 } else { 0.5 };
        let w0 = rng.vec(3, 0.0, 1.0);
        warped.extend_from_slice(&w0);
        for k in 0..3 {
            for (a, &x) in w0.iter().enumerate() {
                let j = if a == k { 1.0 } else { 0.0 } + spread * rng.range(-1.0, 1.0);
                warped.push(x + h * j);
            }
        }
    }
    let kernel = ElasticLoss::new(ctx)?;
    let wb = ctx.buffer_from("elastic warped", &warped)?;
    let loss = ctx.create_buffer("elastic loss", 4 * m as u64)?;
    let dw = ctx.create_buffer("elastic d_warped", 4 * warped.len() as u64)?;
    let c = NERFIES_ELASTIC_SCALE;
    let timing = time_stage(ctx, opts, |rec| {
        kernel.record(rec, &wb, 0, m as u32, h, c, 1.0, &loss, &dw)
    })?;
    let mut want_d = vec![0.0; warped.len()];
    let (want, oracle_ms) =
        timed(|| oracle::elastic_loss::elastic_loss(&warped, 0, m, (h, c, 1.0), &mut want_d));
    let errors = [
        compare(&ctx.download::<f32>(&loss)?, &want),
        compare(&ctx.download::<f32>(&dw)?, &want_d),
    ];
    Ok(vec![StageReport::new(
        "elastic_loss",
        "probes",
        timing,
        work::elastic_loss(m as u64),
        &errors,
        1e-3,
    )
    .with_oracle_ms(oracle_ms)])
}
