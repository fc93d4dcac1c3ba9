// Gradient of one Gaussian's alpha at one pixel with respect to its 2D mean,
// conic and opacity (the per-pixel step of the blending backward pass).
#pragma once

#include "blend.h"
#include "common.h"

namespace gs3lam {

struct AlphaGradient {
  Vec2 mean2d;
  Sym2 conic;
  float opacity;
};

// d_alpha: dL/dalpha at this pixel; gauss = exp(power) from gaussian_alpha().
// The clamp at 0.99 has zero gradient.
GS3LAM_HD AlphaGradient alpha_backward(float opacity, float gauss, Sym2 conic, float dx, float dy,
                                       float d_alpha) {
  AlphaGradient g{{0.0f, 0.0f}, {0.0f, 0.0f, 0.0f}, 0.0f};
  if (opacity * gauss > kAlphaMax) return g;
  g.opacity = d_alpha * gauss;
  const float d_power = d_alpha * opacity * gauss;
  // power = -0.5 (a dx^2 + c dy^2) - b dx dy with dx = px - u.
  g.mean2d = {d_power * (conic.a * dx + conic.b * dy), d_power * (conic.c * dy + conic.b * dx)};
  g.conic = {-0.5f * dx * dx * d_power, -dx * dy * d_power, -0.5f * dy * dy * d_power};
  return g;
}

}  // namespace gs3lam
