//! Oracle of `glsl/scene_contract.comp`: Mip-NeRF 360's scene contraction
//! with the L-infinity norm (nerfstudio's `SceneContraction(order=inf)`, as
//! nerfacto uses it with a hash grid), from the march domain's `[0,1]^3` to
//! the field's `[0,1]^3`.
//!
//! With `y = scale (v - 0.5)` the position in half-sizes of the uncontracted
//! box from its centre (`scale = 2^cascades / inner`: the march domain spans
//! `2^(cascades-1)` scene boxes, the uncontracted box `inner` of them) and `m = |y|_inf`: `c = y` for `m <= 1`, else
//! `c = (2 - 1/m) y / m`; the field reads `u = (c + 2) / 4`. The scene box
//! fills the middle half of the field's cube along each axis; the shell
//! `1 < m < inf` is squeezed into the rest, so a point twice as far from the
//! box lands half as far from the cube's face.

/// `2^cascades`: the `scale` of a march domain of `cascades` cascades whose
/// uncontracted box is the scene box.
pub fn contract_scale(cascades: u32) -> f32 {
    contract_scale_with(cascades, 1.0)
}

/// `2^cascades / inner`: the `scale` of a march domain of `cascades`
/// cascades whose uncontracted box is `inner` scene boxes wide (1 up to
/// `2^(cascades-1)`, the whole domain), so that positions within `inner`
/// half-sides of the centre reach the field undistorted.
pub fn contract_scale_with(cascades: u32, inner: f32) -> f32 {
    (1u32 << cascades.clamp(1, 8)) as f32 / inner
}

/// One position, in the kernel's order of f32 operations.
pub fn contract_to_field(v: [f32; 3], scale: f32) -> [f32; 3] {
    let y = v.map(|x| (x - 0.5) * scale);
    let m = y[0].abs().max(y[1].abs()).max(y[2].abs());
    let c = if m <= 1.0 {
        y
    } else {
        y.map(|x| (2.0 - 1.0 / m) * (x / m))
    };
    c.map(|x| (x + 2.0) * 0.25)
}

/// `positions` [n, 3] -> contracted [n, 3].
pub fn scene_contract(positions: &[f32], scale: f32) -> Vec<f32> {
    positions
        .chunks_exact(3)
        .flat_map(|p| contract_to_field([p[0], p[1], p[2]], scale))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_inside_the_box_continuous_at_its_faces_and_bounded() {
        let scale = contract_scale(3); // domain of 4 boxes: y = 8 (v - 0.5)
                                       // The box is v in [0.375, 0.625]; it maps to u in [0.25, 0.75] linearly.
        let u = contract_to_field([0.5, 0.4, 0.6], scale);
        let want = [0.5, 0.25 + 0.5 * 0.1, 0.25 + 0.5 * 0.9];
        for k in 0..3 {
            assert!((u[k] - want[k]).abs() < 1e-6, "{u:?} {want:?}");
        }
        // Just inside and just outside a face agree.
        let a = contract_to_field([0.625 - 1e-6, 0.5, 0.5], scale);
        let b = contract_to_field([0.625 + 1e-6, 0.5, 0.5], scale);
        assert!((a[0] - b[0]).abs() < 1e-5);
        // The domain's corner stays inside the field's cube.
        let c = contract_to_field([1.0, 0.0, 1.0], scale);
        assert!(c.iter().all(|&x| (0.0..=1.0).contains(&x)), "{c:?}");
        // A point twice as far out (in box half-sizes) lands half as far from
        // the cube's face: m = 2 -> 1.5, m = 4 -> 1.75.
        let m2 = contract_to_field([0.5 + 2.0 / scale, 0.5, 0.5], scale)[0];
        let m4 = contract_to_field([0.5 + 4.0 / scale, 0.5, 0.5], scale)[0];
        assert!(((m2 * 4.0 - 2.0) - 1.5).abs() < 1e-6 && ((m4 * 4.0 - 2.0) - 1.75).abs() < 1e-6);
    }
}
