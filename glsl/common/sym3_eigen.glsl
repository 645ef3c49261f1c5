// sym3_eigen.glsl: the eigen-decomposition of a symmetric 3x3 matrix by
// cyclic Jacobi rotations (Numerical Recipes, 3rd ed., section 11.1: the
// stable rotation with t = sgn(tau) / (|tau| + sqrt(1 + tau^2)),
// tau = (a_qq - a_pp) / (2 a_pq)), JACOBI_SWEEPS sweeps of the pairs
// (0,1), (0,2), (1,2), with no convergence test. Jacobi converges
// quadratically: src/oracle/elastic_loss.rs states (and
// tests/elastic_loss.rs checks) what 5 sweeps leave; the oracle runs the
// same algorithm in f64.
// Oracle: src/oracle/elastic_loss.rs (sym3_eigen).
#ifndef VKNERF_SYM3_EIGEN_GLSL
#define VKNERF_SYM3_EIGEN_GLSL

const uint JACOBI_SWEEPS = 5u;

// One rotation of the pair (p, q) with r the third index: zeroes a_pq,
// updates the diagonal pair, the two off-diagonal entries with r, and the
// eigenvector columns vp, vq.
void jacobi_rotate(inout float app, inout float aqq, inout float apq, inout float arp,
                   inout float arq, inout vec3 vp, inout vec3 vq) {
    float tau = (aqq - app) / (2.0 * apq);
    float t = (tau >= 0.0 ? 1.0 : -1.0) / (abs(tau) + sqrt(1.0 + tau * tau));
    // a_pq = 0 (tau infinite or NaN): no rotation.
    t = apq == 0.0 ? 0.0 : t;
    float c = inversesqrt(1.0 + t * t);
    float s = t * c;
    app -= t * apq;
    aqq += t * apq;
    apq = 0.0;
    float rp = arp, rq = arq;
    arp = c * rp - s * rq;
    arq = s * rp + c * rq;
    vec3 p = vp, q = vq;
    vp = c * p - s * q;
    vq = s * p + c * q;
}

// The eigenvalues of the symmetric matrix with diagonal d and off-diagonal
// (a01, a02, a12) = o; v's columns are the eigenvectors, in the same order.
vec3 sym3_eigen(vec3 d, vec3 o, out mat3 v) {
    float a00 = d.x, a11 = d.y, a22 = d.z;
    float a01 = o.x, a02 = o.y, a12 = o.z;
    vec3 v0 = vec3(1.0, 0.0, 0.0), v1 = vec3(0.0, 1.0, 0.0), v2 = vec3(0.0, 0.0, 1.0);
    for (uint sweep = 0u; sweep < JACOBI_SWEEPS; ++sweep) {
        jacobi_rotate(a00, a11, a01, a02, a12, v0, v1);
        jacobi_rotate(a00, a22, a02, a01, a12, v0, v2);
        jacobi_rotate(a11, a22, a12, a01, a02, v1, v2);
    }
    v = mat3(v0, v1, v2);
    return vec3(a00, a11, a22);
}

#endif
