#version 460
// density_grid: the lattice points at which a mesh export evaluates density.
// Bindings: 0 positions [n, 3] f32 (written; in the field's [0, 1]^3).
// Push: n, first (linear index of item 0), res_x, res_y, res_z (points per
//   axis, >= 2), step_x, step_y, step_z (= 1 / (res - 1), computed on the host
//   so that kernel and oracle multiply by the same f32), origin and span per
//   axis (where the scene box lies in the field's cube: (0, 1) when the field
//   spans just the box, a smaller span about the centre with outer cascades).
// Mapping: one invocation per point, linear index first + i, x fastest:
//   x = idx % res_x, y = (idx / res_x) % res_y, z = idx / (res_x res_y);
//   position = origin + (x step_x, y step_y, z step_z) span. Straight-line code: surplus
//   lanes clamp to item n - 1 and rewrite its (identical) values.
// Oracle: src/oracle/density_grid.rs (grid_positions).

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(std430, set = 0, binding = 0) writeonly buffer Positions { float positions[]; };

layout(push_constant) uniform Push {
    uint n;
    uint first;
    uint res_x;
    uint res_y;
    uint res_z;
    float step_x;
    float step_y;
    float step_z;
    float origin_x;
    float origin_y;
    float origin_z;
    float span_x;
    float span_y;
    float span_z;
} pc;

void main() {
    uint i = min(gl_GlobalInvocationID.x, pc.n - 1u);
    uint idx = pc.first + i;
    uint x = idx % pc.res_x;
    uint y = (idx / pc.res_x) % pc.res_y;
    uint z = idx / (pc.res_x * pc.res_y);
    precise float px = pc.origin_x + float(x) * pc.step_x * pc.span_x;
    precise float py = pc.origin_y + float(y) * pc.step_y * pc.span_y;
    precise float pz = pc.origin_z + float(z) * pc.step_z * pc.span_z;
    positions[3u * i + 0u] = px;
    positions[3u * i + 1u] = py;
    positions[3u * i + 2u] = pz;
}
