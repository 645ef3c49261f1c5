#version 460
// march_scan: one level of an in-place exclusive prefix sum of u32 (the ray
// marcher's sample counts into offsets). Integer sums: exact in any order.
// Bindings: 0 data [n] u32 (read-write), 1 sums [ceil(n / (WG ITEMS))] u32.
// Push: n, phase.
// Phase 0: each workgroup scans a block of WG * ITEMS elements: every
//   invocation scans ITEMS consecutive elements in registers, the workgroup
//   scans the invocations' totals in shared memory (Hillis-Steele, log2(WG)
//   steps), data becomes the block-local exclusive prefix, sums[group] the
//   block total. Phase 1 (after the host scanned `sums` the same way, levels
//   recursively): data += sums[group].
// Oracle: src/oracle/march.rs (exclusive_scan).
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;
layout(constant_id = 3) const uint ITEMS = 4;
// Must equal the workgroup size.
layout(constant_id = 4) const uint WG = 256;

layout(std430, set = 0, binding = 0) buffer Data { uint data[]; };
layout(std430, set = 0, binding = 1) buffer Sums { uint sums[]; };

layout(push_constant) uniform Push {
    uint n;
    uint phase;
} pc;

shared uint scan[WG];

void main() {
    uint lid = gl_LocalInvocationID.x;
    uint base = (gl_WorkGroupID.x * WG + lid) * ITEMS;
    if (pc.phase == 1u) {
        uint add = sums[gl_WorkGroupID.x];
        for (uint k = 0u; k < ITEMS; ++k) {
            if (base + k < pc.n) {
                data[base + k] += add;
            }
        }
        return;
    }
    uint v[ITEMS];
    uint total = 0u;
    for (uint k = 0u; k < ITEMS; ++k) {
        uint x = base + k < pc.n ? data[base + k] : 0u;
        v[k] = total;
        total += x;
    }
    scan[lid] = total;
    barrier();
    for (uint offset = 1u; offset < WG; offset <<= 1u) {
        uint x = lid >= offset ? scan[lid - offset] : 0u;
        barrier();
        scan[lid] += x;
        barrier();
    }
    uint before = scan[lid] - total;
    for (uint k = 0u; k < ITEMS; ++k) {
        if (base + k < pc.n) {
            data[base + k] = before + v[k];
        }
    }
    if (lid == WG - 1u) {
        sums[gl_WorkGroupID.x] = scan[lid];
    }
}
