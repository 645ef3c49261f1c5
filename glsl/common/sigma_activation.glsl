// Density activations of the dense (NeRF-family) fields; the codes are
// SigmaActivation::code in src/oracle/dense_field_glue.rs.
// 0 softplus (Mip-NeRF), 1 ReLU (NeRF), 2 truncated exp (Instant-NGP).
float sigma_activation(uint act, float x) {
    if (act == 0u) {
        return max(x, 0.0) + log(1.0 + exp(-abs(x)));
    } else if (act == 1u) {
        return max(x, 0.0);
    }
    return exp(x);
}

float sigma_activation_derivative(uint act, float x) {
    if (act == 0u) {
        return 1.0 / (1.0 + exp(-x));
    } else if (act == 1u) {
        return x > 0.0 ? 1.0 : 0.0;
    }
    return exp(clamp(x, -15.0, 15.0));
}
