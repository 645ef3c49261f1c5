//! Shared by the Vulkan tests: a context with the validation layer and
//! synchronization validation on, and a teardown that fails the test on any
//! validation message (leaked objects included).
#![allow(dead_code)]

use vknerf::vk::{Context, ContextOptions};

/// A validated context. Fails (never skips) when no Vulkan device is present.
pub fn context() -> Context {
    let options = ContextOptions {
        validation: true,
        ..ContextOptions::from_env()
    };
    match Context::new(&options) {
        Ok(ctx) => ctx,
        Err(e) => panic!(
            "cannot open a validated Vulkan context: {e}\n\
             The Vulkan tests need a Vulkan device (Mesa's lavapipe will do) and the \
             Khronos validation layer: run tools/setup.sh"
        ),
    }
}

/// Tears the context down and panics on any validation warning or error.
pub fn finish(ctx: Context) {
    let report = ctx
        .finish()
        .expect("all buffers and pipelines dropped before finish");
    assert!(report.enabled, "validation layer was not enabled");
    assert!(
        report.messages.is_empty(),
        "{} validation message(s):\n{}",
        report.messages.len(),
        report.messages.join("\n")
    );
}

/// Sizes that are not multiples of any workgroup size and span many workgroups.
pub const ODD_SIZES: [usize; 4] = [1, 37, 1000, 70_001];
