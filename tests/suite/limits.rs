//! Device limits (issue 22, item 4), on contexts whose limits are lowered
//! artificially (`ContextOptions::limit_overrides`): per limit, an explicit
//! request over it is an `Error::Limit` naming the limit, the size asked for
//! and the flag that changes it, before anything is allocated; the default
//! batch adapts to it (`ModelConfig::for_device`, checked without a device
//! for each limit alone); and one model at the defaults adapted to all the
//! lowered limits at once trains a step (one compile of the tiny model: the
//! costly part of this file).

use crate::common;

use vknerf::kernels::mlp::FusedMlp;
use vknerf::nerf::config::ModelConfig;
use vknerf::nerf::trainer::Trainer;
use vknerf::vk::{Context, ContextOptions, DeviceInfo, LimitOverrides};
use vknerf::Error;

/// A validated context with `overrides`.
fn lowered(overrides: LimitOverrides) -> Context {
    Context::new(&ContextOptions {
        validation: true,
        limit_overrides: Some(overrides),
        ..ContextOptions::from_env()
    })
    .unwrap()
}

/// The tiny model with an explicit batch of `batch` samples.
fn tiny(batch: u32) -> ModelConfig {
    let mut cfg = common::tiny_config();
    cfg.batch_samples = batch;
    cfg
}

/// The error of building the tiny model with `batch` on `ctx`, as text.
fn build_error(ctx: &Context, train: &vknerf::data::Dataset, batch: u32) -> String {
    match Trainer::new(ctx, train, &tiny(batch), 1) {
        Ok(_) => panic!("a batch of {batch} samples built on lowered limits"),
        Err(e @ Error::Limit(_)) => e.to_string(),
        Err(e) => panic!("not a limit error: {e}"),
    }
}

/// The tiny model's default batch on a device with `info`'s limits, and the
/// note the CLI prints.
fn adapted(info: &DeviceInfo) -> (u32, Option<String>) {
    let cfg = common::tiny_config();
    let asked = cfg.batch_samples;
    let cfg = cfg.for_device(info);
    (cfg.batch_samples, cfg.batch_fit_note(asked, info))
}

/// A batch limit lowered by `lower`: an explicit batch of 2^14 samples
/// is refused with an error containing `wants`; the default batch adapts
/// below 8192 with a note containing `note`. Returns the adapted batch and
/// the context.
fn batch_limit(
    name: &str,
    lower: impl FnOnce(&mut LimitOverrides),
    wants: &[&str],
    note: &str,
) -> (u32, Context) {
    let dir = common::TempDir::new(name);
    let train = common::generated_train(dir.path(), 4, 16, 1);
    let mut overrides = LimitOverrides::default();
    lower(&mut overrides);
    let ctx = lowered(overrides);
    let err = build_error(&ctx, &train, 1 << 14);
    common::assert_contains(&err, wants);
    common::assert_contains(
        &err,
        &[
            "a batch of 16384 samples needs a buffer of",
            "--batch-samples",
        ],
    );
    let (batch, got) = adapted(ctx.info());
    assert!(batch < 1 << 13, "{batch}");
    common::assert_contains(&got.unwrap(), &[note]);
    (batch, ctx)
}

#[test]
fn storage_buffer_range() {
    let wants = ["maxStorageBufferRange is 1048576 bytes"];
    let range = |o: &mut LimitOverrides| o.max_storage_buffer_range = Some(1 << 20);
    let (batch, ctx) = batch_limit("range", range, &wants, "maxStorageBufferRange 1 MiB");
    let fit = tiny(batch).batch_fit(ctx.info());
    let (floats, _) = tiny(batch).floats_per_sample();
    assert!(batch <= fit.compacted, "{batch} {fit:?}");
    assert!(4 * floats * batch as u64 <= 1 << 20);
    common::finish(ctx);
}

#[test]
fn memory_heap() {
    let wants = ["largest memory heap is 1048576 bytes"];
    let heap = |o: &mut LimitOverrides| o.max_heap_bytes = Some(1 << 20);
    let (_, ctx) = batch_limit("heap", heap, &wants, "largest heap 1 MiB");
    // Any one buffer over the heap: refused before allocating, named.
    let err = ctx
        .create_buffer("too big", 3 << 20)
        .err()
        .unwrap()
        .to_string();
    common::assert_contains(
        &err,
        &["buffer 'too big' of 3145728 bytes", "largest memory heap"],
    );
    common::finish(ctx);
}

#[test]
fn workgroup_count() {
    let wants = ["maxComputeWorkGroupCount[0] is 64", "256 workgroups of 64"];
    let groups = |o: &mut LimitOverrides| o.max_workgroup_count = Some([64, 65535, 65535]);
    let (batch, ctx) = batch_limit("groups", groups, &wants, "maxComputeWorkGroupCount[0] 64");
    assert!(batch <= 64 * 64 / 2, "{batch}");
    common::finish(ctx);
}

#[test]
fn shared_memory_and_push_constants() {
    let dir = common::TempDir::new("shared");
    let train = common::generated_train(dir.path(), 4, 16, 1);
    // The fused MLP (the networks' kernel where the device has float
    // atomics; lavapipe trains with mlp_fast, which takes no shared memory)
    // shrinks its workgroup to fit the shared memory, and errors, naming the
    // limit and the network's width, where not one subgroup's row fits.
    let cfg = common::tiny_config().network;
    let ctx = lowered(LimitOverrides {
        max_shared_memory: Some(256),
        ..Default::default()
    });
    let err = FusedMlp::new(&ctx, &cfg).err().unwrap().to_string();
    common::assert_contains(
        &err,
        &[
            "maxComputeSharedMemorySize",
            "n_neurons",
            "bytes of shared memory",
        ],
    );
    common::finish(ctx);
    let ctx = lowered(LimitOverrides {
        max_shared_memory: Some(8 << 10),
        ..Default::default()
    });
    {
        let m = FusedMlp::new(&ctx, &cfg).unwrap();
        let subgroups = m
            .workgroup_size()
            .div_ceil(ctx.info().min_subgroup_size.max(1));
        // Its partials (half the shared memory at most) and a whole row.
        assert!(
            subgroups * m.chunk() * 4 <= (8 << 10) / 2,
            "{subgroups} x {}",
            m.chunk()
        );
        assert!(m.chunk() >= cfg.n_neurons.max(cfg.n_input));
    }
    common::finish(ctx);
    // Push constants: no option changes them; the error says so.
    let ctx = lowered(LimitOverrides {
        max_push_constants: Some(8),
        ..Default::default()
    });
    let err = build_error(&ctx, &train, 1 << 12);
    common::assert_contains(
        &err,
        &["bytes of push constants", "maxPushConstantsSize is 8"],
    );
    common::finish(ctx);
}

#[test]
fn defaults_adapt_to_lowered_limits_and_train() {
    let dir = common::TempDir::new("adapt");
    let train = common::generated_train(dir.path(), 4, 16, 1);
    // Lowered so that the tiny model's default batch (8192) fits none of
    // them; the shared memory to a quarter of what the fused MLP's default
    // workgroup takes, so it shrinks its workgroup.
    let ctx = lowered(LimitOverrides {
        max_storage_buffer_range: Some(2 << 20),
        max_heap_bytes: Some(2 << 20),
        max_workgroup_count: Some([96, 65535, 65535]),
        max_shared_memory: Some(8 << 10),
        max_push_constants: None,
    });
    let (batch, note) = adapted(ctx.info());
    assert!(batch < 1 << 13, "{batch}");
    assert!(note.is_some());
    {
        let mut trainer = Trainer::new(&ctx, &train, &tiny(batch), 1).unwrap();
        assert!(
            trainer.sizes_summary().contains("sample compaction on"),
            "{}",
            trainer.sizes_summary()
        );
        let st = trainer.step(true).unwrap();
        assert!(st.loss.is_some_and(f32::is_finite), "{st:?}");
    }
    common::finish(ctx);
}
