// Front-to-back alpha compositing of one Gaussian at one pixel centre.
// Forward and backward both call gaussian_alpha(), so they agree exactly on
// which Gaussians contributed to each pixel.
#pragma once

#include "common.h"
#include "exp.h"

namespace gs3lam {

// Exponent of the 2D Gaussian at offset d = pixel - mean2d.
GS3LAM_HD float gaussian_power(Sym2 conic, float dx, float dy) {
  return -0.5f * (conic.a * dx * dx + conic.c * dy * dy) - conic.b * dx * dy;
}

struct AlphaSample {
  float alpha;  // 0 = skipped
  float gauss;  // exp(power), for the backward pass
};

// alpha = min(0.99, opacity * exp(power)), or 0 when the pixel is outside the
// 3-sigma ellipse or the contribution is below 1/255 (skip it). Branch-free,
// so a row of pixels vectorises.
GS3LAM_HD AlphaSample gaussian_alpha(float opacity, float power) {
  // Written as nested selects (no fminf, no &&) so GCC if-converts the row loop.
  const bool inside = power >= kMaxPowerCut;  // false for NaN
  // power <= 0 for a positive definite conic; rounding can push it a hair above.
  const float exponent = power < 0.0f ? power : 0.0f;
  AlphaSample s;
  s.gauss = exp_approx(inside ? exponent : kMaxPowerCut);
  const float weighted = opacity * s.gauss;
  const float alpha = weighted < kAlphaMax ? weighted : kAlphaMax;
  const float kept = alpha >= kAlphaMin ? alpha : 0.0f;
  s.alpha = inside ? kept : 0.0f;
  return s;
}

}  // namespace gs3lam
