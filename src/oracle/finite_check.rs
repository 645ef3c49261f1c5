//! Oracle of `glsl/finite_check.comp`: whether a buffer holds an infinite or
//! NaN value, and the flag word the kernel builds from several buffers.

/// Whether every value of `x` is finite.
pub fn all_finite(x: &[f32]) -> bool {
    x.iter().all(|v| v.is_finite())
}

/// The flag word over `buffers`: bit `i` set when `buffers[i]` holds a
/// non-finite value (as the kernel ORs each buffer's bit into one word).
pub fn finite_check(buffers: &[&[f32]]) -> u32 {
    buffers
        .iter()
        .enumerate()
        .filter(|(_, b)| !all_finite(b))
        .fold(0, |flag, (i, _)| flag | (1 << i))
}
