// contract.glsl: Mip-NeRF 360's scene contraction with the L-infinity norm
// (nerfstudio's SceneContraction(order=inf)), from the march domain's
// [0,1]^3 to the field's [0,1]^3. Mirrors src/oracle/scene_contract.rs
// (contract_to_field) operation for operation.
// y = scale (v - 0.5): the position in half-sizes of the uncontracted box,
// from its centre (scale = 2^cascades / inner: the march domain spans
// 2^(cascades-1) scene boxes, the uncontracted box `inner` of them).
// Inside the box (|y|_inf <= 1) the map is the identity; outside it is
// (2 - 1/m) y/m with m = |y|_inf, continuous at m = 1 and reaching the cube
// of half-size 2 only at infinity. u = (c + 2) / 4 puts that cube on [0,1]^3.

vec3 contract_to_field(vec3 v, float scale) {
    precise vec3 y = (v - 0.5) * scale;
    float m = max(max(abs(y.x), abs(y.y)), abs(y.z));
    precise vec3 c = m <= 1.0 ? y : (2.0 - 1.0 / m) * (y / m);
    precise vec3 u = (c + 2.0) * 0.25;
    return u;
}
