//! Oracle of `glsl/reduce_sum.comp`: the sum and mean of a buffer (in f64, so it
//! is the exact reference the kernel's f32 tree sum is compared against).

/// `(sum, sum / n)`; the mean of an empty slice is 0.
pub fn reduce_sum(x: &[f32]) -> (f32, f32) {
    let sum: f64 = x.iter().map(|&v| v as f64).sum();
    let mean = if x.is_empty() {
        0.0
    } else {
        sum / x.len() as f64
    };
    (sum as f32, mean as f32)
}
