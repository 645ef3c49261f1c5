// hierarchical.glsl: NeRF's hierarchical sampling, shared by
// hierarchical_stratified.comp and hierarchical_importance.comp. Every f32
// operation matches src/oracle/hierarchical.rs in order (the semantics are
// documented there); `precise` keeps compilers from contracting them into
// FMAs.
#include "occupancy.glsl"
#include "opaque.glsl"

// The ray o + t d in the box's normalised coordinates (o_n + t d_n, t in world
// units) and its [near, far] within the box u in [0, 1]^3, near starting at
// near_min. A ray that misses (near >= far) gets near = far = near_min: all
// its samples sit at t = near_min with dt = 0.
void ray_bounds(vec3 o, vec3 d, vec3 box_min, vec3 inv_size, float near_min,
                out vec3 o_n, out vec3 d_n, out float near, out float far) {
    precise vec3 on = (o - box_min) * inv_size;
    precise vec3 dn = d * inv_size;
    vec3 idir = 1.0 / dn;
    float t0 = near_min;
    float t1 = uintBitsToFloat(0x7f800000u);
    bool hit = true;
    for (int k = 0; k < 3; ++k) {
        if (dn[k] == 0.0) {
            hit = hit && on[k] >= 0.0 && on[k] <= 1.0;
        } else {
            precise float a = -on[k] * idir[k];
            precise float b = (1.0 - on[k]) * idir[k];
            t0 = max(t0, min(a, b));
            t1 = min(t1, max(a, b));
        }
    }
    hit = hit && t0 < t1;
    o_n = on;
    d_n = dn;
    near = hit ? t0 : near_min;
    far = hit ? t1 : near_min;
}

// A sample's position: clamp(o_n + t d_n, 0, 1).
vec3 sample_position(vec3 o_n, vec3 d_n, float t) {
    precise vec3 u = o_n + t * d_n;
    return clamp(u, vec3(0.0), vec3(1.0));
}
