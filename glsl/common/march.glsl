// march.glsl: Instant-NGP's ray marcher over the cascaded occupancy bitfield,
// shared by march_count.comp and march_write.comp (which defines MARCH_WRITE
// and the sample buffers before including it). Every f32 operation matches
// src/oracle/march.rs in order (documented there); `precise` keeps compilers
// from contracting them into FMAs.
// Needs: buffers origins[], dirs[] (float), bitfield[] (uint).
#include "occupancy.glsl"

// Loop iterations per ray at most (each one sample, one empty cell jumped
// with constant steps, or one dt step through an empty cell with a cone
// angle): half of llvmpipe's 65535-iteration budget per invocation
// (LP_MAX_TGSI_LOOP_ITERATIONS).
const uint MAX_ITERATIONS = 32768u;

layout(push_constant) uniform Push {
    uint n_rays;
    // Sample slots in the output arrays (write pass).
    uint capacity;
    uint max_samples;
    uint res;
    uint cascades;
    // 1: jitter the first sample of ray r by calc_dt(t0) unit_float(hash3(seed, r, 0)).
    uint jitter;
    uint seed;
    float box_min_x;
    float box_min_y;
    float box_min_z;
    float inv_size_x;
    float inv_size_y;
    float inv_size_z;
    float dt_min;
    float dt_max;
    float cone_angle;
    float dt_to_cells;
    // Distance from the origin before which a ray takes no samples
    // (Instant-NGP's near_distance; 0: from the origin).
    float near;
#ifdef MARCH_PUSH_EXTRA
    // Members of a kernel that marches and does more (render_fused).
    MARCH_PUSH_EXTRA
#endif
} pc;

float calc_dt(float t) {
    return min(max(t * pc.cone_angle, pc.dt_min), pc.dt_max);
}

// frexp's exponent of a positive float, from its bits (0 gives -126).
int frexp_exponent(float x) {
    return int((floatBitsToUint(x) >> 23) & 0xffu) - 126;
}

uint mip_from_pos(vec3 u) {
    precise vec3 a = abs(u - 0.5);
    float m = max(max(a.x, a.y), a.z);
    return uint(clamp(frexp_exponent(m) + 1, 0, int(pc.cascades) - 1));
}

uint mip_from_dt(float dt, vec3 u) {
    int mip = int(mip_from_pos(u));
    precise float x = dt * pc.dt_to_cells;
    if (x < 1.0) {
        return uint(mip);
    }
    return uint(min(max(frexp_exponent(x), mip), int(pc.cascades) - 1));
}

uint cell_at(vec3 u, uint mip) {
    float s = pow2(-int(mip));
    float r = float(pc.res);
    precise vec3 uc = (u - 0.5) * s + 0.5;
    uvec3 xyz = uvec3(clamp(floor(uc * r), vec3(0.0), vec3(r - 1.0)));
    return mip * pc.res * pc.res * pc.res + xyz.x + pc.res * (xyz.y + pc.res * xyz.z);
}

bool occupied(uint cell) {
    return ((bitfield[cell >> 5u] >> (cell & 31u)) & 1u) != 0u;
}

// instant-ngp's distance_to_next_voxel in world t (see the oracle).
float distance_to_next_voxel(vec3 u, vec3 d_n, vec3 idir, uint mip) {
    float res_mip = float(pc.res) * pow2(-int(mip));
    float t = uintBitsToFloat(0x7f800000u);
    for (int k = 0; k < 3; ++k) {
        if (d_n[k] != 0.0) {
            precise float q = res_mip * (u[k] - 0.5);
            float sgn = d_n[k] > 0.0 ? 1.0 : -1.0;
            precise float boundary = floor(q + 0.5 + 0.5 * sgn);
            precise float tk = (boundary - q) * idir[k];
            t = min(t, tk);
        }
    }
    precise float scaled = t * (1.0 / res_mip);
    return max(scaled, 0.0);
}

// The ray's [t0, t1] in the march domain (t0 >= near); false if it misses.
bool ray_domain(vec3 o_n, vec3 d_n, vec3 idir, out float t0, out float t1) {
    float half_size = 0.5 * pow2(int(pc.cascades) - 1);
    float lo = 0.5 - half_size;
    float hi = 0.5 + half_size;
    t0 = pc.near;
    t1 = uintBitsToFloat(0x7f800000u);
    bool hit = true;
    for (int k = 0; k < 3; ++k) {
        if (d_n[k] == 0.0) {
            hit = hit && o_n[k] >= lo && o_n[k] <= hi;
        } else {
            precise float a = (lo - o_n[k]) * idir[k];
            precise float b = (hi - o_n[k]) * idir[k];
            t0 = max(t0, min(a, b));
            t1 = min(t1, max(a, b));
        }
    }
    return hit && t0 < t1;
}

#ifdef MARCH_VISIT
bool march_visit(vec3 v, vec3 d, float dt, float t);
#endif

// Marches ray `ray`, at most `limit` samples (with MARCH_RESUME from
// t_state[ray], see below); with MARCH_WRITE writes them
// from slot `base`; with MARCH_VISIT calls `bool march_visit(vec3 v, vec3 d,
// float dt, float t)` on each (v in the march domain's [0,1]^3, as written),
// and stops after the sample where it returns false. Returns the number of
// samples.
uint march(uint ray, uint limit, uint base) {
    vec3 o = vec3(origins[3u * ray], origins[3u * ray + 1u], origins[3u * ray + 2u]);
    vec3 d = vec3(dirs[3u * ray], dirs[3u * ray + 1u], dirs[3u * ray + 2u]);
    vec3 box_min = vec3(pc.box_min_x, pc.box_min_y, pc.box_min_z);
    vec3 inv_size = vec3(pc.inv_size_x, pc.inv_size_y, pc.inv_size_z);
    precise vec3 o_n = (o - box_min) * inv_size;
    precise vec3 d_n = d * inv_size;
    vec3 idir = 1.0 / d_n;
    float t0, t1;
    if (!ray_domain(o_n, d_n, idir, t0, t1)) {
#ifdef MARCH_RESUME
        t_state[ray] = -1.0;
#endif
        return 0u;
    }
    precise float t = t0;
    if (pc.jitter != 0u) {
        precise float offset = calc_dt(t0) * unit_float(hash3(pc.seed, ray, 0u));
        t = t0 + offset;
    }
#ifdef MARCH_RESUME
    // Resumable marching (march_*_resume.comp): t_state[ray] is where the
    // ray's march goes on (0 at first), or negative once it is over (it left
    // the domain, or the compositor saw it terminate).
    float t_resume = t_state[ray];
    if (t_resume < 0.0) {
        return 0u;
    }
    t = max(t, t_resume);
#endif
    float t_skip = t;
    uint n = 0u;
#if defined(MARCH_RESUME) && !defined(MARCH_WRITE)
    float t_first = t;
#endif
#if defined(MARCH_WRITE) || defined(MARCH_VISIT)
    float domain_scale = pow2(1 - int(pc.cascades));
#endif
    for (uint it = 0u; it < MAX_ITERATIONS && t < t1 && n < limit; ++it) {
        float dt = calc_dt(t);
        if (t >= t_skip) {
            precise vec3 u = o_n + t * d_n;
            uint mip = mip_from_dt(dt, u);
            if (occupied(cell_at(u, mip))) {
#if defined(MARCH_WRITE) || defined(MARCH_VISIT)
                precise vec3 v = (u - 0.5) * domain_scale + 0.5;
                v = clamp(v, vec3(0.0), vec3(1.0));
#endif
#ifdef MARCH_WRITE
                uint s = base + n;
                positions[3u * s] = v.x;
                positions[3u * s + 1u] = v.y;
                positions[3u * s + 2u] = v.z;
                sample_dirs[3u * s] = d.x;
                sample_dirs[3u * s + 1u] = d.y;
                sample_dirs[3u * s + 2u] = d.z;
                sample_dt[s] = dt;
                sample_t[s] = t;
#endif
#if defined(MARCH_RESUME) && !defined(MARCH_WRITE)
                if (n == 0u) {
                    t_first = t;
                }
#endif
                n += 1u;
#ifdef MARCH_VISIT
                if (!march_visit(v, d, dt, t)) {
                    break;
                }
#endif
            } else {
                float dist = distance_to_next_voxel(u, d_n, idir, mip);
                if (pc.cone_angle == 0.0) {
                    // Constant steps: jump the whole steps at once.
                    precise float jump = ceil(max(dist / dt, 0.5)) * dt;
                    t += jump;
                    continue;
                }
                precise float skip = t + dist;
                t_skip = skip;
            }
        }
        t += dt;
    }
#if defined(MARCH_RESUME) && defined(MARCH_WRITE)
    // The write pass marches the count pass's n samples (limit = n) from
    // the first of them; fewer than the round's max_samples: the march is
    // over. Otherwise it resumes at t (t_skip <= t there, so resuming with
    // t_skip = t changes nothing).
    t_state[ray] = n < pc.max_samples ? -1.0 : t;
#elif defined(MARCH_RESUME)
    // The count pass leaves where the write pass starts: at the ray's first
    // sample (resuming there with t_skip = t gives the same samples, as
    // above), so the write pass does not walk the empty space before it
    // again; no sample: the march is over (the write pass writes none).
    t_state[ray] = n == 0u ? -1.0 : t_first;
#endif
    return n;
}
