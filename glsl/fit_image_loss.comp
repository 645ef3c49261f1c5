#version 460
// fit_image_loss: the L2 loss of `vknerf fit-image` (TRAIN) and its
// full-image evaluation (EVAL). The network's raw output o maps to a colour
// c = out_scale * o + out_offset (1, 0 after a sigmoid; 0.5, 0.5 for SIREN's
// linear output in [-1, 1]).
// Bindings: 0 pred [n, 3] f32 (read): raw network outputs o;
//           1 indices [n] u32 (read, TRAIN): the target pixel of each sample;
//           2 target [P, 3] f32 (read);
//           3 d_pred [n, 3] f32 (written, TRAIN):
//             grad_scale * 2 * out_scale * (c - t), the gradient of
//             grad_scale * sum over samples and channels of (c - t)^2;
//           4 sq_err f32 (written): TRAIN sq_err[i] = sum_ch (c - t)^2;
//             EVAL sq_err[base + i] = sum_ch (clamp(c, 0, 1) - t)^2;
//           5 recon [P, 3] f32 (written, EVAL): recon[base + i] = clamp(c, 0, 1).
// Push: n, base (EVAL: target pixel of sample 0), out_scale, out_offset, grad_scale.
// Spec: 3 EVAL (bool). TRAIN reads target[indices[i]], EVAL target[base + i].
// Mapping: one invocation per sample; surplus invocations return.
// Oracle: src/fit_image.rs (fit_image_loss_train, fit_image_loss_eval).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const bool EVAL = false;

layout(std430, set = 0, binding = 0) readonly buffer Pred { float pred[]; };
layout(std430, set = 0, binding = 1) readonly buffer Indices { uint indices[]; };
layout(std430, set = 0, binding = 2) readonly buffer Target { float target_rgb[]; };
layout(std430, set = 0, binding = 3) writeonly buffer DPred { float d_pred[]; };
layout(std430, set = 0, binding = 4) writeonly buffer SqErr { float sq_err[]; };
layout(std430, set = 0, binding = 5) writeonly buffer Recon { float recon[]; };

layout(push_constant) uniform Push {
    uint n;
    uint base;
    float out_scale;
    float out_offset;
    float grad_scale;
} pc;

void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= pc.n) {
        return;
    }
    uint pixel = EVAL ? pc.base + i : indices[i];
    float err = 0.0;
    for (uint ch = 0u; ch < 3u; ++ch) {
        float c = pc.out_scale * pred[3u * i + ch] + pc.out_offset;
        if (EVAL) {
            c = clamp(c, 0.0, 1.0);
            recon[3u * pixel + ch] = c;
        }
        float d = c - target_rgb[3u * pixel + ch];
        err += d * d;
        if (!EVAL) {
            d_pred[3u * i + ch] = pc.grad_scale * 2.0 * pc.out_scale * d;
        }
    }
    sq_err[EVAL ? pixel : i] = err;
}
