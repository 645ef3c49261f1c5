// geman_mcclure.glsl: Barron's general robust loss at alpha = -2
// (Geman-McClure; Barron 2019, "A General and Adaptive Robust Loss
// Function", eq. 1), on a squared residual, as Nerfies' regularisers use it
// (Park et al. 2021, section 3.3 and 3.4):
//   loss = weight c^2 rho, rho = 2 (r2 / c^2) / (r2 / c^2 + 4),
//   d loss / d r2 = 8 weight / (r2 / c^2 + 4)^2.
// Shared by elastic_loss.comp and background_loss.comp.
// Oracle: src/oracle/elastic_loss.rs (geman_mcclure).
#ifndef VKNERF_GEMAN_MCCLURE_GLSL
#define VKNERF_GEMAN_MCCLURE_GLSL

// The loss at squared residual r2 (x) and its derivative with respect to
// r2 (y).
vec2 geman_mcclure(float r2, float c, float weight) {
    float y = r2 / (c * c);
    float d = y + 4.0;
    return vec2(weight * c * c * 2.0 * y / d, 8.0 * weight / (d * d));
}

#endif
