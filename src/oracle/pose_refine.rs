//! Oracle of `glsl/pose_refine.comp` and `glsl/pose_refine_backward.comp`
//! (shared math in `glsl/common/pose_refine.glsl`): the learned pose
//! correction of each training camera, as nerfstudio's camera optimiser
//! (SO3xR3) applies it to rays, and its gradient.
//!
//! Camera `c` has `(omega, tau)`, six floats; a ray `(o, d)` of its image
//! becomes `o' = o + tau`, `d' = exp(omega) d`: the camera turns about its
//! own centre by `exp(omega)` (the rotation of [`super::se3_warp::se3_exp`])
//! and moves by `tau`, so its corrected camera-to-world is
//! `[exp(omega) R | t + tau]`. A sample at distance `t_i` is at
//! `x_i = o' + t_i d'`; the backward takes `dL/dx_i` and returns, per camera,
//! `dL/dtau = sum dL/dx_i` and `dL/domega = sum J^T (t_i dL/dx_i)` with `J`
//! the Jacobian of `exp(omega) d` ([`super::se3_warp::se3_apply_backward`]
//! with `v = 0`), summed over the camera's rays in ray order.

use super::se3_warp::{se3_apply, se3_apply_backward, V3};

/// Floats per camera: `omega` (3), `tau` (3).
pub const POSE_PARAMS: usize = 6;

fn row3(buf: &[f32], i: usize) -> V3 {
    [
        buf[3 * i] as f64,
        buf[3 * i + 1] as f64,
        buf[3 * i + 2] as f64,
    ]
}

fn pose(poses: &[f32], cam: usize) -> (V3, V3) {
    let p = &poses[POSE_PARAMS * cam..POSE_PARAMS * (cam + 1)];
    (
        [p[0] as f64, p[1] as f64, p[2] as f64],
        [p[3] as f64, p[4] as f64, p[5] as f64],
    )
}

/// The corrected ray of `(o, d)` under `(omega, tau)`.
pub fn pose_refine_ray(omega: V3, tau: V3, o: V3, d: V3) -> (V3, V3) {
    (
        [o[0] + tau[0], o[1] + tau[1], o[2] + tau[2]],
        se3_apply(omega, [0.0; 3], d),
    )
}

/// The forward: `poses` `[C, 6]`, `pixel` `[R, 2]` u32 (image, pixel),
/// `origin`, `direction` `[R, 3]` -> the corrected `(origin, direction)`,
/// `[R, 3]` each. A ray whose image is at or past `C` is copied as it is.
pub fn pose_refine(
    poses: &[f32],
    pixel: &[u32],
    origin: &[f32],
    direction: &[f32],
    n_rays: usize,
) -> (Vec<f32>, Vec<f32>) {
    let cameras = poses.len() / POSE_PARAMS;
    let (mut o_out, mut d_out) = (
        Vec::with_capacity(3 * n_rays),
        Vec::with_capacity(3 * n_rays),
    );
    for r in 0..n_rays {
        let (mut o, mut d) = (row3(origin, r), row3(direction, r));
        let cam = pixel[2 * r] as usize;
        if cam < cameras {
            let (omega, tau) = pose(poses, cam);
            (o, d) = pose_refine_ray(omega, tau, o, d);
        }
        o_out.extend(o.iter().map(|&x| x as f32));
        d_out.extend(d.iter().map(|&x| x as f32));
    }
    (o_out, d_out)
}

/// What the backward reads besides the poses and the ray batch.
#[derive(Debug, Clone, Copy)]
pub struct PoseSamples<'a> {
    /// `[R]` (offset, count), the marcher's ranges.
    pub rays: &'a [[u32; 2]],
    /// `[S]` distance along the ray (world units).
    pub t: &'a [f32],
    /// `[S, 3]` the loss's gradient with respect to the samples' positions
    /// in the march domain's `[0, 1]^3` (the hash grid's position gradient).
    pub d_positions: &'a [f32],
    /// Samples that may be read (ranges are cut there).
    pub n_samples: usize,
    /// `1 /` the march domain's size per axis: `dL/dx_world = dL/dx01 * inv_size`.
    pub inv_size: [f32; 3],
}

/// The backward: `d_poses` `[C, 6]` f32 (`dL/domega`, `dL/dtau` per camera)
/// from the samples' position gradient, `direction` being the uncorrected
/// directions (the forward's input). Per ray in sample order, per camera
/// in ray order, as the kernel's two passes.
pub fn pose_refine_backward(
    poses: &[f32],
    pixel: &[u32],
    direction: &[f32],
    samples: &PoseSamples<'_>,
    n_rays: usize,
) -> Vec<f32> {
    let cameras = poses.len() / POSE_PARAMS;
    let inv = samples.inv_size.map(|x| x as f64);
    let mut d_poses = vec![0f64; POSE_PARAMS * cameras];
    for r in 0..n_rays {
        let cam = pixel[2 * r] as usize;
        if cam >= cameras {
            continue;
        }
        let [offset, count] = samples.rays[r];
        let end = (offset as usize + count as usize).min(samples.n_samples);
        let (mut g_o, mut g_d) = ([0f64; 3], [0f64; 3]);
        for i in offset as usize..end {
            let g = row3(samples.d_positions, i);
            let t = samples.t[i] as f64;
            for (((o, d), gk), ik) in g_o.iter_mut().zip(&mut g_d).zip(g).zip(inv) {
                *o += gk * ik;
                *d += t * gk * ik;
            }
        }
        let (omega, _) = pose(poses, cam);
        let (d_omega, _) = se3_apply_backward(omega, [0.0; 3], row3(direction, r), g_d);
        let out = &mut d_poses[POSE_PARAMS * cam..POSE_PARAMS * (cam + 1)];
        for (k, (a, b)) in d_omega.iter().zip(g_o).enumerate() {
            out[k] += a;
            out[3 + k] += b;
        }
    }
    d_poses.into_iter().map(|x| x as f32).collect()
}
