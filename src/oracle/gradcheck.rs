//! Central finite differences, to check every backward oracle on the CPU alone.

/// `d loss / d x[i]` for each `i` in `indices`, by central differences with
/// step `eps`: `(loss(x + eps e_i) - loss(x - eps e_i)) / (2 eps)`.
pub fn central_difference(
    x: &[f32],
    indices: &[usize],
    eps: f32,
    mut loss: impl FnMut(&[f32]) -> f64,
) -> Vec<f64> {
    let mut probe = x.to_vec();
    indices
        .iter()
        .map(|&i| {
            let orig = probe[i];
            probe[i] = orig + eps;
            let up = loss(&probe);
            probe[i] = orig - eps;
            let down = loss(&probe);
            probe[i] = orig;
            // Divide by the step actually taken after f32 rounding.
            let step = (orig + eps) as f64 - (orig - eps) as f64;
            (up - down) / step
        })
        .collect()
}

/// `sum_i w[i] * y[i]` in f64: a scalar loss whose gradient with respect to
/// `y` is `w`, used to pull a backward pass out of a forward one.
pub fn weighted_sum(y: &[f32], w: &[f32]) -> f64 {
    y.iter().zip(w).map(|(&a, &b)| a as f64 * b as f64).sum()
}

/// Panics unless each finite-difference value is within `rel` of the largest
/// analytic gradient magnitude (or within `abs`).
#[track_caller]
pub fn assert_gradients(what: &str, analytic: &[f32], numeric: &[f64], abs: f64, rel: f64) {
    assert_eq!(analytic.len(), numeric.len());
    let scale = analytic.iter().fold(0f64, |m, &a| m.max((a as f64).abs()));
    for (i, (&a, &n)) in analytic.iter().zip(numeric).enumerate() {
        let d = (a as f64 - n).abs();
        assert!(
            d <= abs || d <= rel * scale,
            "{what}: gradient [{i}] analytic {a} vs finite difference {n} (|diff| {d:.3e}, scale {scale:.3e})"
        );
    }
}
