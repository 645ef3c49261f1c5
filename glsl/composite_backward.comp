#version 460
// composite_backward: fused photometric loss and volume-rendering backward.
// Bindings: 0 rays [n_rays] uvec2 (offset, count), 1 sigma [S] f32,
//           2 rgb [S, 3] f32, 3 dt [S] f32, 4 target [n_rays, 3] f32,
//           5 color [n_rays, 3] f32 (the forward's output, background included),
//           6 samples_used [n_rays] u32 (the forward's output),
//           7 d_sigma [S] f32 (written), 8 d_rgb [S, 3] f32 (written),
//           9 loss [n_rays] f32 (written: per-ray loss times loss_scale),
//           10 t [S] f32 (the samples' distances, read for the distortion loss).
// The background enters only through C (it is already in the forward's colour).
// Every sample inside some ray's range is overwritten (zeros after the
// forward's termination point); samples outside every range are not touched.
// Push: n_rays, n_samples (= S; ranges are clipped to it), loss_kind
//       (0 L2, 1 Huber), huber_delta, loss_scale, distortion (the distortion
//       loss's weight, 0: none), distortion_scale (its s(t) = t / (t + scale)).
// Mapping: one invocation per ray. It computes r = C - target, the loss and
// g = dL/dC = loss_scale * loss'(r), then re-marches the first samples_used
// samples (the forward's termination) tracking T and the accumulated colour
// A_i = sum_{j <= i} w_j c_j, with no per-sample storage:
//   dL/dc_i     = w_i g
//   dL/dsigma_i = dt_i * dot(g, T_{i+1} c_i - suffix_i),
//   suffix_i    = sum_{j > i} w_j c_j + T_final background = C - A_i
// (C includes the background, so C - A_i equals
// (C_without_bg - A_i) + T_final * background).
// With a distortion weight (Mip-NeRF 360's loss against floaters; the
// formulas in src/oracle/composite.rs, DistortionLoss), one more pass first
// sums W = sum w, MW = sum w m, the main pass adds dt (T_{i+1} g_i + G_<=i)
// with g_i = dL_dist/dw_i, and a last pass subtracts dt G.
// Per-ray state lives in named scalars.
// Oracle: src/oracle/composite.rs (composite_backward).
#include "composite.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 1) readonly buffer Sigma { float sigma[]; };
layout(std430, set = 0, binding = 2) readonly buffer Rgb { float rgb[]; };
layout(std430, set = 0, binding = 3) readonly buffer Dt { float dt[]; };
layout(std430, set = 0, binding = 4) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 5) readonly buffer Color { float color[]; };
layout(std430, set = 0, binding = 6) readonly buffer Used { uint samples_used[]; };
layout(std430, set = 0, binding = 7) buffer DSigma { float d_sigma[]; };
layout(std430, set = 0, binding = 8) writeonly buffer DRgb { float d_rgb[]; };
layout(std430, set = 0, binding = 9) writeonly buffer Loss { float loss[]; };
layout(std430, set = 0, binding = 10) readonly buffer SampleT { float sample_t[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    uint n_samples;
    uint loss_kind;
    float huber_delta;
    float loss_scale;
    float distortion;
    float distortion_scale;
} pc;

// The middle and length of a sample's interval [t, t + dt] in
// s(t) = t / (t + distortion_scale).
vec2 distortion_interval(float t, float dts) {
    float lo = t / (t + pc.distortion_scale);
    float hi = (t + dts) / (t + dts + pc.distortion_scale);
    return vec2(0.5 * (lo + hi), hi - lo);
}

void main() {
    uint ray = gl_GlobalInvocationID.x;
    if (ray >= pc.n_rays) {
        return;
    }
    uvec2 range = rays[ray];
    uint begin = min(range.x, pc.n_samples);
    uint end = begin + min(range.y, pc.n_samples - begin);
    uint used_end = begin + min(samples_used[ray], end - begin);

    float col_r = color[3u * ray + 0u];
    float col_g = color[3u * ray + 1u];
    float col_b = color[3u * ray + 2u];
    float res_r = col_r - target[3u * ray + 0u];
    float res_g = col_g - target[3u * ray + 1u];
    float res_b = col_b - target[3u * ray + 2u];
    loss[ray] = pc.loss_scale * (loss_value(pc.loss_kind, res_r, pc.huber_delta)
        + loss_value(pc.loss_kind, res_g, pc.huber_delta)
        + loss_value(pc.loss_kind, res_b, pc.huber_delta));
    float g_r = pc.loss_scale * loss_grad(pc.loss_kind, res_r, pc.huber_delta);
    float g_g = pc.loss_scale * loss_grad(pc.loss_kind, res_g, pc.huber_delta);
    float g_b = pc.loss_scale * loss_grad(pc.loss_kind, res_b, pc.huber_delta);

    float lam = pc.distortion * pc.loss_scale;
    float w_all = 0.0;
    float mw_all = 0.0;
    if (pc.distortion > 0.0) {
        float Tz = 1.0;
        for (uint s = begin; s < used_end; ++s) {
            float dts = dt[s];
            float alpha = sample_alpha(sigma[s], dts);
            float w = Tz * alpha;
            float m = distortion_interval(sample_t[s], dts).x;
            w_all += w;
            mw_all += w * m;
            Tz *= 1.0 - alpha;
        }
    }
    float w_before = 0.0;
    float mw_before = 0.0;
    float g_upto = 0.0;
    float T = 1.0;
    float acc_r = 0.0, acc_g = 0.0, acc_b = 0.0;
    for (uint s = begin; s < used_end; ++s) {
        float dts = dt[s];
        float alpha = sample_alpha(sigma[s], dts);
        float w = T * alpha;
        float c_r = rgb[3u * s + 0u];
        float c_g = rgb[3u * s + 1u];
        float c_b = rgb[3u * s + 2u];
        acc_r += w * c_r;
        acc_g += w * c_g;
        acc_b += w * c_b;
        T *= 1.0 - alpha;
        float suffix_r = col_r - acc_r;
        float suffix_g = col_g - acc_g;
        float suffix_b = col_b - acc_b;
        float dot = g_r * (T * c_r - suffix_r) + g_g * (T * c_g - suffix_g)
            + g_b * (T * c_b - suffix_b);
        vec2 md = distortion_interval(sample_t[s], dts);
        float m = md.x;
        float spread = m * w_before - mw_before + (mw_all - mw_before - w * m)
            - m * (w_all - w_before - w);
        float gd = lam * (2.0 * spread + (2.0 / 3.0) * w * md.y);
        w_before += w;
        mw_before += w * m;
        g_upto += w * gd;
        d_sigma[s] = dts * dot + dts * (T * gd + g_upto);
        d_rgb[3u * s + 0u] = w * g_r;
        d_rgb[3u * s + 1u] = w * g_g;
        d_rgb[3u * s + 2u] = w * g_b;
    }
    if (pc.distortion > 0.0) {
        for (uint s = begin; s < used_end; ++s) {
            d_sigma[s] -= dt[s] * g_upto;
        }
    }
    for (uint s = used_end; s < end; ++s) {
        d_sigma[s] = 0.0;
        d_rgb[3u * s + 0u] = 0.0;
        d_rgb[3u * s + 1u] = 0.0;
        d_rgb[3u * s + 2u] = 0.0;
    }
}
