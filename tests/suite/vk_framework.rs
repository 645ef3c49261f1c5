//! The Vulkan layer itself: validation catches a missing barrier, the recorder's
//! barriers satisfy synchronization validation, push-constant layouts are
//! checked against the SPIR-V, the profiler times scopes, teardown is clean,
//! uniform and uniform texel buffers bind, read and synchronize.

use crate::common;

use ash::vk::{DescriptorType, Format};
use vknerf::kernels::{adam::Adam, reduce::ReduceSum};
use vknerf::oracle::adam::AdamConfig;
use vknerf::push_constants;
use vknerf::vk::{reflect, Bind, Descriptor, PipelineDesc, Spec};

/// Adam writes `params`, then the reduction reads them: a read-after-write
/// hazard that only the recorder's barrier prevents. Returns the validation
/// report, the barriers recorded and `metrics.json`'s `validation_messages`
/// as the run left it.
fn write_then_read(
    omit_barriers: bool,
) -> (vknerf::vk::ValidationReport, usize, serde_json::Value) {
    let ctx = common::context();
    let n = 4096u32;
    let adam = Adam::new(&ctx).unwrap();
    let reduce = ReduceSum::new(&ctx, n as u64).unwrap();
    let params = ctx.create_buffer("params", 4 * n as u64).unwrap();
    let grads = ctx.buffer_from("grads", &vec![1.0f32; n as usize]).unwrap();
    let m = ctx.create_buffer("m", 4 * n as u64).unwrap();
    let v = ctx.create_buffer("v", 4 * n as u64).unwrap();
    let out = ctx.create_buffer("out", 8).unwrap();
    let mut rec = ctx.recorder();
    if omit_barriers {
        rec.omit_barriers_for_test();
    }
    adam.record(
        &mut rec,
        &AdamConfig::default(),
        1,
        1.0,
        n,
        &params,
        &grads,
        &m,
        &v,
    )
    .unwrap();
    reduce.record(&mut rec, &params, n, &out).unwrap();
    adam.record(
        &mut rec,
        &AdamConfig::default(),
        2,
        1.0,
        n,
        &params,
        &grads,
        &m,
        &v,
    )
    .unwrap();
    let barriers = rec.barrier_count();
    ctx.submit(rec).unwrap();
    let metrics = vknerf::nerf::run::metrics_json(&ctx, None, None)["validation_messages"].clone();
    drop((adam, reduce, params, grads, m, v, out));
    let report = ctx.finish().unwrap();
    (report, barriers, metrics)
}

#[test]
fn synchronization_validation_reports_a_missing_barrier() {
    let (report, barriers, metrics) = write_then_read(true);
    let messages = &report.messages;
    assert_eq!(barriers, 0);
    assert!(
        messages.iter().any(|m| m.contains("SYNC-HAZARD")),
        "expected a SYNC-HAZARD report without barriers, got: {messages:#?}"
    );
    // Every message is counted, by severity, and metrics.json says so.
    let hazards = messages.iter().filter(|m| m.contains("ERROR")).count() as u64;
    assert_eq!(report.counts.count, messages.len() as u64);
    assert_eq!(report.counts.errors, hazards);
    assert_eq!(
        report.counts.errors + report.counts.warnings,
        report.counts.count
    );
    assert!(metrics["count"].as_u64().unwrap() >= 1, "{metrics}");
    assert!(
        metrics["count"].as_u64() <= Some(report.counts.count),
        "{metrics}"
    );
    assert!(metrics["errors"].as_u64().unwrap() >= 1, "{metrics}");
}

#[test]
fn derived_barriers_satisfy_synchronization_validation() {
    let (report, barriers, metrics) = write_then_read(false);
    let messages = &report.messages;
    assert_eq!(
        metrics,
        serde_json::json!({"count": 0, "errors": 0, "warnings": 0})
    );
    // params RAW before the reduction; params WAR and m, v WAW before the second Adam step.
    assert!(
        barriers >= 4,
        "expected at least 4 barriers, recorded {barriers}"
    );
    assert!(messages.is_empty(), "validation messages: {messages:#?}");
}

push_constants! {
    struct WrongPush { n: u32, lr: f32 }
}

#[test]
fn push_constant_layout_is_checked_against_spirv() {
    let ctx = common::context();
    let err = ctx
        .create_pipeline(&PipelineDesc::new("adam", vknerf::shaders::ADAM, 4).push::<WrongPush>())
        .unwrap_err()
        .to_string();
    assert!(err.contains("push-constant block mismatch"), "{err}");
    let err = ctx
        .create_pipeline(
            &PipelineDesc::new("adam", vknerf::shaders::ADAM, 3)
                .push::<vknerf::kernels::adam::AdamPush>(),
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("declares binding 3"), "{err}");
    common::finish(ctx);
}

#[test]
fn reflection_reads_bindings_and_push_offsets() {
    let words = ash::util::read_spv(&mut std::io::Cursor::new(vknerf::shaders::ADAM)).unwrap();
    let r = reflect(&words).unwrap();
    assert_eq!(r.bindings, vec![0, 1, 2, 3]);
    assert_eq!(r.push_offsets, (0..11).map(|i| 4 * i).collect::<Vec<u32>>());
    assert_eq!(r.push_bytes, 44);
    assert_eq!(r.descriptor_types, vec![DescriptorType::STORAGE_BUFFER; 4]);
    let words = ash::util::read_spv(&mut std::io::Cursor::new(
        vknerf::shaders::VK_UNIFORM_TEXEL_READ,
    ))
    .unwrap();
    let r = reflect(&words).unwrap();
    assert_eq!(r.bindings, vec![0, 1, 2]);
    assert_eq!(
        r.descriptor_types,
        vec![
            DescriptorType::UNIFORM_BUFFER,
            DescriptorType::UNIFORM_TEXEL_BUFFER,
            DescriptorType::STORAGE_BUFFER
        ]
    );
}

push_constants! {
    /// Mirrors `Push` in `glsl/vk_uniform_texel_read.comp`.
    struct CountPush { n: u32 }
}

/// `glsl/vk_uniform_texel_read.comp` on the CPU: `out[i] = (u[i % m].xy + t[i],
/// 2 u[i % m].zw)` for `m` uniform entries.
fn uniform_texel_oracle(u: &[[f32; 4]], t: &[[f32; 2]], m: usize) -> Vec<[f32; 4]> {
    t.iter()
        .enumerate()
        .map(|(i, t)| {
            let a = u[i % m];
            [a[0] + t[0], a[1] + t[1], 2.0 * a[2], 2.0 * a[3]]
        })
        .collect()
}

/// A kernel reads a uniform buffer and a uniform texel buffer (R32G32_SFLOAT
/// view) and gets the right values; the declarations are checked against the
/// SPIR-V; the recorder's barriers into uniform and sampled reads (after a
/// transfer write, after a storage write already made visible to storage
/// reads, and a write after a uniform read) satisfy synchronization
/// validation; uniform bindings refuse writes and buffers past the range.
#[test]
fn uniform_and_uniform_texel_buffers_read_with_clean_barriers() {
    const M: usize = 64;
    let ctx = common::context();
    let n = 200u32;
    let spec = [(3, Spec::U32(M as u32))];
    let desc = PipelineDesc::new(
        "vk_uniform_texel_read",
        vknerf::shaders::VK_UNIFORM_TEXEL_READ,
        3,
    )
    .push::<CountPush>()
    .spec(&spec);
    // Each binding's kind must match the kernel's.
    let err = ctx
        .create_pipeline(&desc.clone().uniform(0))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("binding 1 is a uniform texel buffer in the kernel"),
        "{err}"
    );
    let err = ctx
        .create_pipeline(&desc.clone().uniform_texel(1, Format::R32G32_SFLOAT))
        .unwrap_err()
        .to_string();
    assert!(err.contains("binding 0 is a uniform buffer"), "{err}");
    let pipe = ctx
        .create_pipeline(
            &desc
                .clone()
                .uniform(0)
                .uniform_texel(1, Format::R32G32_SFLOAT),
        )
        .unwrap();
    assert_eq!(pipe.descriptor(0), Some(Descriptor::Uniform));
    assert_eq!(
        pipe.descriptor(1),
        Some(Descriptor::UniformTexel(Format::R32G32_SFLOAT))
    );
    assert_eq!(pipe.descriptor(2), Some(Descriptor::Storage));
    let reduce = ReduceSum::new(&ctx, 4 * n as u64).unwrap();

    let u: Vec<[f32; 4]> = (0..M)
        .map(|i| [i as f32, 0.5 * i as f32, 1.0 - i as f32, 0.25])
        .collect();
    let t: Vec<[f32; 2]> = (0..n)
        .map(|i| [(i as f32 * 0.3).sin(), 100.0 + i as f32])
        .collect();
    let u_buf = ctx.buffer_from("uniform u", &u).unwrap();
    let t_src = ctx.buffer_from("texels source", &t).unwrap();
    let t_buf = ctx.create_buffer("texels", 8 * n as u64).unwrap();
    let out1 = ctx.create_buffer("out1", 16 * n as u64).unwrap();
    let out2 = ctx.create_buffer("out2", 16 * n as u64).unwrap();
    let out3 = ctx.create_buffer("out3", 16 * n as u64).unwrap();
    let sum = ctx.create_buffer("sum", 8).unwrap();
    let push = CountPush { n };
    let groups = [pipe.groups_for(n as u64), 1, 1];
    let mut rec = ctx.recorder();
    // Transfer write, then a sampled read of the texels.
    rec.copy(&t_src, &t_buf);
    rec.dispatch(
        &pipe,
        &[Bind::Read(&u_buf), Bind::Read(&t_buf), Bind::Write(&out1)],
        bytemuck::bytes_of(&push),
        groups,
    )
    .unwrap();
    // out1: a storage read, then a uniform read of the same write.
    reduce.record(&mut rec, &out1, 4 * n, &sum).unwrap();
    rec.dispatch(
        &pipe,
        &[Bind::Read(&out1), Bind::Read(&t_buf), Bind::Write(&out2)],
        bytemuck::bytes_of(&push),
        groups,
    )
    .unwrap();
    // A transfer write after the uniform read, then a uniform read of it.
    rec.fill(&u_buf, 0);
    rec.dispatch(
        &pipe,
        &[Bind::Read(&u_buf), Bind::Read(&t_buf), Bind::Write(&out3)],
        bytemuck::bytes_of(&push),
        groups,
    )
    .unwrap();
    // t_buf (copy -> sampled), out1 (-> storage read, -> uniform read), u_buf
    // (uniform read -> fill -> uniform read).
    assert!(
        rec.barrier_count() >= 5,
        "expected at least 5 barriers, recorded {}",
        rec.barrier_count()
    );
    ctx.submit(rec).unwrap();

    let want1 = uniform_texel_oracle(&u, &t, M);
    let want2 = uniform_texel_oracle(&want1, &t, M);
    let want3 = uniform_texel_oracle(&[[0.0; 4]; M], &t, M);
    assert_eq!(ctx.download::<[f32; 4]>(&out1).unwrap(), want1);
    assert_eq!(ctx.download::<[f32; 4]>(&out2).unwrap(), want2);
    assert_eq!(ctx.download::<[f32; 4]>(&out3).unwrap(), want3);
    let want_sum: f64 = want1.iter().flatten().map(|&v| v as f64).sum();
    let got_sum = ctx.download::<f32>(&sum).unwrap()[0] as f64;
    assert!(
        (got_sum - want_sum).abs() <= 1e-4 * want_sum.abs(),
        "{got_sum} vs {want_sum}"
    );

    // Uniform bindings are read-only, and bounded by the uniform range.
    let mut rec = ctx.recorder();
    let err = rec
        .dispatch(
            &pipe,
            &[Bind::Write(&u_buf), Bind::Read(&t_buf), Bind::Write(&out1)],
            bytemuck::bytes_of(&push),
            groups,
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("read-only"), "{err}");
    let big = ctx
        .create_buffer("too big", ctx.info().max_uniform_buffer_range + 16)
        .unwrap();
    let err = rec
        .dispatch(
            &pipe,
            &[Bind::Read(&big), Bind::Read(&t_buf), Bind::Write(&out1)],
            bytemuck::bytes_of(&push),
            groups,
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("uniform-buffer range"), "{err}");
    drop(rec);
    drop((
        pipe, reduce, u_buf, t_src, t_buf, out1, out2, out3, sum, big,
    ));
    common::finish(ctx);
}

#[test]
fn profiler_times_named_scopes() {
    let ctx = common::context();
    let n = 1 << 16;
    let reduce = ReduceSum::new(&ctx, n).unwrap();
    let x = ctx.buffer_from("x", &vec![1.0f32; n as usize]).unwrap();
    let out = ctx.create_buffer("out", 8).unwrap();
    let mut rec = ctx.recorder();
    rec.begin_scope("outer").unwrap();
    rec.begin_scope("reduce").unwrap();
    reduce.record(&mut rec, &x, n as u32, &out).unwrap();
    rec.end_scope().unwrap();
    rec.end_scope().unwrap();
    let timings = ctx.submit(rec).unwrap();
    assert_eq!(timings.len(), 2);
    assert_eq!(timings[0].name, "outer");
    assert_eq!(timings[1].name, "reduce");
    assert!(timings.iter().all(|t| t.ms.is_finite() && t.ms >= 0.0));
    assert!(timings[0].ms >= timings[1].ms);
    assert_eq!(ctx.download::<f32>(&out).unwrap()[0], n as f32);
    drop((reduce, x, out));
    common::finish(ctx);
}

#[test]
fn finish_refuses_while_buffers_live_and_uploads_are_bounded() {
    let ctx = common::context();
    let b = ctx.create_buffer("small", 8).unwrap();
    let err = ctx.upload(&b, &[0f32; 3]).unwrap_err().to_string();
    assert!(err.contains("small"), "{err}");
    let info = ctx.info().clone();
    assert!(info.subgroup_size >= 1 && info.max_shared_memory > 0);
    assert!(!format!("{info}").is_empty());
    // A buffer kept alive makes finish fail rather than leak silently.
    let kept = b;
    let err = ctx.finish().unwrap_err().to_string();
    assert!(err.contains("still alive"), "{err}");
    drop(kept);
}

#[test]
fn device_is_chosen_by_index_or_name_and_a_bad_selector_is_a_clear_error() {
    use vknerf::vk::{Context, ContextOptions};
    let devices = Context::list_devices().unwrap();
    assert!(!devices.is_empty(), "no Vulkan device: run tools/setup.sh");
    let err = Context::new(&ContextOptions {
        validation: true,
        device: Some("no-such-device-xyz".into()),
        ..ContextOptions::default()
    })
    .err()
    .expect("a selector that matches nothing must fail")
    .to_string();
    assert!(
        err.contains("matches none") && err.contains("tools/setup.sh"),
        "{err}"
    );
    let first = &devices[0];
    for selector in [first.index.to_string(), first.name[..3].to_lowercase()] {
        let ctx = Context::new(&ContextOptions {
            validation: true,
            device: Some(selector),
            ..ContextOptions::default()
        })
        .unwrap();
        assert_eq!(ctx.info().name, first.name);
        common::finish(ctx);
    }
}

/// The staging path (device memory the host cannot map, as on discrete GPUs):
/// forced on lavapipe, uploads, a kernel and downloads give the same bits as
/// the mapped path, with the copies' barriers clean under validation.
#[test]
fn staging_uploads_and_downloads_match_the_mapped_path() {
    use vknerf::vk::{Context, ContextOptions};
    let run = |force_staging: bool| {
        let options = ContextOptions {
            validation: true,
            force_staging,
            ..ContextOptions::from_env()
        };
        let ctx = Context::new(&options).unwrap();
        let n = 1000u32;
        let params: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
        let grads: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
        let adam = Adam::new(&ctx).unwrap();
        let p = ctx.buffer_from("params", &params).unwrap();
        assert_eq!(p.is_mapped(), !force_staging);
        let g = ctx.buffer_from("grads", &grads).unwrap();
        let m = ctx.create_buffer("m", 4 * n as u64).unwrap();
        let v = ctx.create_buffer("v", 4 * n as u64).unwrap();
        for step in 1..=2 {
            let mut rec = ctx.recorder();
            adam.record(
                &mut rec,
                &AdamConfig::default(),
                step,
                1.0,
                n,
                &p,
                &g,
                &m,
                &v,
            )
            .unwrap();
            ctx.submit(rec).unwrap();
        }
        let out = (
            ctx.download::<f32>(&p).unwrap(),
            ctx.download::<f32>(&v).unwrap(),
        );
        drop((adam, p, g, m, v));
        common::finish(ctx);
        out
    };
    assert_eq!(run(true), run(false));
}

/// Submissions share one command buffer and one descriptor pool, reset each
/// time and grown when a submission needs more sets than it holds: a run of
/// submissions of 1, 150, 2 and 400 dispatches gives the right sums and no
/// validation message (a set used after its pool was reset, or a command
/// buffer re-recorded while pending, would be one).
#[test]
fn submissions_reuse_a_command_buffer_and_a_growing_descriptor_pool() {
    let ctx = common::context();
    let n = 1000u32;
    let reduce = ReduceSum::new(&ctx, n as u64).unwrap();
    let x: Vec<f32> = (0..n).map(|i| (i % 7) as f32).collect();
    let want: f32 = x.iter().sum();
    let input = ctx.buffer_from("x", &x).unwrap();
    let outs: Vec<_> = (0..400)
        .map(|i| ctx.create_buffer(&format!("sum{i}"), 8).unwrap())
        .collect();
    for &dispatches in &[1usize, 150, 2, 400, 1] {
        let mut rec = ctx.recorder();
        for out in &outs[..dispatches] {
            reduce.record(&mut rec, &input, n, out).unwrap();
        }
        ctx.submit(rec).unwrap();
        for out in &outs[..dispatches] {
            let got = ctx.download::<f32>(out).unwrap();
            assert_eq!(got[0], want, "{dispatches} dispatches");
        }
        for out in &outs[..dispatches] {
            let mut rec = ctx.recorder();
            rec.fill(out, 0);
            ctx.submit(rec).unwrap();
        }
    }
    drop((reduce, input, outs));
    common::finish(ctx);
}
