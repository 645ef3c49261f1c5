#version 460
// hierarchical_importance: NeRF's importance (fine) samples drawn from the
// coarse samples' weights, merged with the coarse samples; or (push constant
// `intervals`) Mip-NeRF's resampling: N_f fine intervals drawn from the
// coarse intervals' blurred weights, replacing them.
// Bindings: 0 origins [R, 3] f32, 1 dirs [R, 3] f32 (unit, world units),
//           2 coarse_t [R Nc] f32 (sorted per ray, within [near, far]),
//           3 coarse_dt [R Nc] f32, 4 sigma [R Nc] f32 (>= 0),
//           5 rays [R] uvec2 (written: (r N, N), N = Nc + Nf; Mip-NeRF:
//             N = Nf),
//           6 positions [R N, 3] f32 (normalised to the box, [0,1]^3),
//           7 sample_dirs [R N, 3] f32, 8 t [R N] f32, 9 dt [R N] f32
//             (written; dt = t_{s+1} - t_s, far - t_s for the last sample).
// Push: see Push; inv_n_fine = 1 / Nf (computed on the host).
// Per ray: weights w_i = T_i (1 - exp(-sigma_i dt_i)); bin i of coarse sample
//   i spans [e_i, e_{i+1}], e_0 = near, e_i = 0.5 (t_{i-1} + t_i),
//   e_Nc = far, with mass w_i + 1e-5; fine sample k inverts the CDF at
//   u_k = (k + j_k) inv_n_fine (j_k = 0.5, or unit_float(hash3(seed, ray,
//   FINE_STREAM + k)) with jitter); coarse and fine t merged in order (a
//   coarse t first on a tie). The exact rules: src/oracle/hierarchical.rs.
// Mip-NeRF (intervals): coarse sample i is the interval t_i -+ dt_i / 2
//   (edges e_0 = t_0 - dt_0 / 2, e_{i+1} = max(e_i, t_i + dt_i / 2)); bin i
//   has mass 0.5 (max(w_{i-1}, w_i) + max(w_i, w_{i+1})) + 0.01 (w_{-1} =
//   w_0, w_Nc = w_{Nc-1}); Nf + 1 fine edges invert the CDF at u_k = (k +
//   j_k) inv_n_fine (j_k = 0 and inv_n_fine = 1 / Nf, or the hash and
//   1 / (Nf + 1) with jitter); fine sample k is t = 0.5 (f_k + f_{k+1}),
//   dt = f_{k+1} - f_k.
// Mapping: one invocation per ray. Its coarse t and CDF sit in private
//   arrays; the fine samples come in increasing order, so the bin search is
//   one forward scan over the whole ray and the merge streams: each output
//   sample is written once the next one (its dt) is known. Surplus
//   invocations of the last workgroup compute ray R-1 and store nothing.
// Oracle: src/oracle/hierarchical.rs (importance).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) readonly buffer Origins { float origins[]; };
layout(std430, set = 0, binding = 1) readonly buffer Dirs { float dirs[]; };
layout(std430, set = 0, binding = 2) readonly buffer CoarseT { float coarse_t[]; };
layout(std430, set = 0, binding = 3) readonly buffer CoarseDt { float coarse_dt[]; };
layout(std430, set = 0, binding = 4) readonly buffer Sigma { float sigma[]; };
layout(std430, set = 0, binding = 5) writeonly buffer Rays { uvec2 rays[]; };
layout(std430, set = 0, binding = 6) writeonly buffer Positions { float positions[]; };
layout(std430, set = 0, binding = 7) writeonly buffer SampleDirs { float sample_dirs[]; };
layout(std430, set = 0, binding = 8) writeonly buffer SampleT { float sample_t[]; };
layout(std430, set = 0, binding = 9) writeonly buffer SampleDt { float sample_dt[]; };

layout(push_constant) uniform Push {
    uint n_rays;
    // Nc, coarse samples per ray (<= MAX_COARSE).
    uint n_coarse;
    // Nf, fine samples per ray.
    uint n_fine;
    // 1: jitter the fine samples from seed.
    uint jitter;
    uint seed;
    // 0 at run time (opaque_store_value).
    uint zero;
    // 1: Mip-NeRF's intervals, blurred weights, fine intervals alone.
    uint intervals;
    float box_min_x;
    float box_min_y;
    float box_min_z;
    float inv_size_x;
    float inv_size_y;
    float inv_size_z;
    float near_min;
    // 1 / Nf (NeRF, or Mip-NeRF without jitter), 1 / (Nf + 1) (Mip-NeRF
    // with jitter).
    float inv_n_fine;
} pc;

#include "hierarchical.glsl"

// src/oracle/hierarchical.rs: MAX_COARSE, WEIGHT_PADDING, RESAMPLE_PADDING,
// FINE_STREAM.
const uint MAX_COARSE = 128u;
const float WEIGHT_PADDING = 1e-5;
const float RESAMPLE_PADDING = 0.01;
const uint FINE_STREAM = 65536u;

// The ray's coarse t, the edges of its bins and the unnormalised CDF of its
// padded weights (cdf[0] = 0, cdf[i + 1] = cdf[i] + (w_i + 1e-5); Mip-NeRF:
// + (w_blur_i + 0.01)).
float tc[MAX_COARSE];
float ec[MAX_COARSE + 1u];
float cdf[MAX_COARSE + 1u];

float near;
float far;
// The bin of the last fine sample drawn (fine samples come in order).
uint bin;
// Merge state: next coarse sample, next fine sample and its t.
uint next_coarse;
uint next_fine;
float fine;

// Fine sample k of ray `ray` by inverse CDF (k in increasing order).
float fine_sample(uint ray, uint k) {
    float jk = pc.jitter != 0u
        ? unit_float(hash3(pc.seed, ray, FINE_STREAM + k))
        : (pc.intervals != 0u ? 0.0 : 0.5);
    precise float u = (float(k) + jk) * pc.inv_n_fine;
    precise float c = u * cdf[pc.n_coarse];
    while (bin + 1u < pc.n_coarse && cdf[bin + 1u] <= c) {
        bin += 1u;
    }
    float c0 = cdf[bin];
    float c1 = cdf[bin + 1u];
    float e0 = ec[bin];
    float e1 = ec[bin + 1u];
    precise float f = (c - c0) / (c1 - c0);
    f = min(max(f, 0.0), 1.0);
    precise float t = e0 + f * (e1 - e0);
    return min(max(t, e0), e1);
}

// The next t of the merged list (a coarse t first on a tie).
float merge_next(uint ray) {
    bool take_coarse = next_coarse < pc.n_coarse
        && (next_fine >= pc.n_fine || tc[min(next_coarse, pc.n_coarse - 1u)] <= fine);
    float t;
    if (take_coarse) {
        t = tc[next_coarse];
        next_coarse += 1u;
    } else {
        t = fine;
        next_fine += 1u;
        if (next_fine < pc.n_fine) {
            fine = fine_sample(ray, next_fine);
        }
    }
    return t;
}

// Writes sample s (at base + s) of a ray: position, direction, t, dt.
void write_sample(bool live, uint so, vec3 o_n, vec3 d_n, vec3 d, float t, float dt) {
    vec3 p = opaque_store_value(sample_position(o_n, d_n, t), pc.zero);
    float t_out = opaque_store_value(t, pc.zero);
    float dt_out = opaque_store_value(dt, pc.zero);
    if (live) {
        positions[3u * so] = p.x;
        positions[3u * so + 1u] = p.y;
        positions[3u * so + 2u] = p.z;
        sample_dirs[3u * so] = d.x;
        sample_dirs[3u * so + 1u] = d.y;
        sample_dirs[3u * so + 2u] = d.z;
        sample_t[so] = t_out;
        sample_dt[so] = dt_out;
    }
}

void main() {
    uint gid = gl_GlobalInvocationID.x;
    bool live = gid < pc.n_rays;
    uint ray = min(gid, pc.n_rays - 1u);
    vec3 o = vec3(origins[3u * ray], origins[3u * ray + 1u], origins[3u * ray + 2u]);
    vec3 d = vec3(dirs[3u * ray], dirs[3u * ray + 1u], dirs[3u * ray + 2u]);
    vec3 box_min = vec3(pc.box_min_x, pc.box_min_y, pc.box_min_z);
    vec3 inv_size = vec3(pc.inv_size_x, pc.inv_size_y, pc.inv_size_z);
    vec3 o_n, d_n;
    ray_bounds(o, d, box_min, inv_size, pc.near_min, o_n, d_n, near, far);
    bool intervals = pc.intervals != 0u;

    // Weights as the compositor computes them; the bins' edges. NeRF: padded
    // into the CDF at once; Mip-NeRF: the weights kept in cdf[i + 1] for
    // the blur below.
    uint cbase = ray * pc.n_coarse;
    float transmittance = 1.0;
    float c = 0.0;
    cdf[0] = 0.0;
    if (intervals) {
        precise float e0 = coarse_t[cbase] - 0.5 * coarse_dt[cbase];
        ec[0] = e0;
    } else {
        ec[0] = near;
    }
    for (uint i = 0u; i < pc.n_coarse; ++i) {
        float ti = coarse_t[cbase + i];
        float dti = coarse_dt[cbase + i];
        tc[i] = ti;
        precise float alpha = 1.0 - exp(-(sigma[cbase + i] * dti));
        precise float w = transmittance * alpha;
        precise float tr = transmittance * (1.0 - alpha);
        transmittance = tr;
        precise float cn = c + (w + WEIGHT_PADDING);
        c = cn;
        cdf[i + 1u] = intervals ? w : c;
        precise float upper = ti + 0.5 * dti;
        if (intervals) {
            ec[i + 1u] = max(ec[i], upper);
        } else if (i > 0u) {
            precise float m = 0.5 * (tc[i - 1u] + ti);
            ec[i] = m;
        }
    }
    if (!intervals) {
        ec[pc.n_coarse] = far;
    } else {
        // Mip-NeRF's blur (2-tap max, 2-tap average) plus 0.01, into the CDF.
        float prev = cdf[1];
        c = 0.0;
        for (uint i = 0u; i < pc.n_coarse; ++i) {
            float wi = cdf[i + 1u];
            float wn = i + 1u < pc.n_coarse ? cdf[min(i + 2u, pc.n_coarse)] : wi;
            precise float blur = 0.5 * (max(prev, wi) + max(wi, wn));
            precise float cn = c + (blur + RESAMPLE_PADDING);
            c = cn;
            cdf[i + 1u] = c;
            prev = wi;
        }
    }

    uint n = intervals ? pc.n_fine : pc.n_coarse + pc.n_fine;
    uint base = ray * n;
    if (live) {
        rays[ray] = uvec2(base, n);
    }
    bin = 0u;
    if (intervals) {
        // Nf + 1 fine edges; sample k is the interval between edges k, k + 1.
        float e = fine_sample(ray, 0u);
        for (uint k = 0u; k < pc.n_fine; ++k) {
            float e_next = fine_sample(ray, k + 1u);
            precise float t = 0.5 * (e + e_next);
            precise float dt = e_next - e;
            write_sample(live, base + k, o_n, d_n, d, t, dt);
            e = e_next;
        }
    } else {
        next_coarse = 0u;
        next_fine = 0u;
        fine = fine_sample(ray, 0u);
        float t = merge_next(ray);
        for (uint s = 0u; s < n; ++s) {
            float t_next = s + 1u < n ? merge_next(ray) : far;
            precise float dt = t_next - t;
            write_sample(live, base + s, o_n, d_n, d, t, dt);
            t = t_next;
        }
    }
}
