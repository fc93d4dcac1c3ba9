// Front-to-back alpha compositing of one Gaussian at one pixel centre.
// Forward and backward both call gaussian_alpha(), so they agree exactly on
// which Gaussians contributed to each pixel.
#pragma once

#include "common.h"

namespace gs3lam {

// Exponent of the 2D Gaussian at offset d = pixel - mean2d.
GS3LAM_HD float gaussian_power(Sym2 conic, float dx, float dy) {
  return -0.5f * (conic.a * dx * dx + conic.c * dy * dy) - conic.b * dx * dy;
}

// alpha = min(0.99, opacity * exp(power)), or 0 when the pixel is outside the
// 3-sigma ellipse or the contribution is below 1/255 (skip it).
GS3LAM_HD float gaussian_alpha(float opacity, float power) {
  if (!(power >= kMaxPowerCut)) return 0.0f;
  const float alpha = fminf(kAlphaMax, opacity * expf(power));
  return alpha < kAlphaMin ? 0.0f : alpha;
}

}  // namespace gs3lam
