// exp(x) for the Gaussian falloff. On the CPU it is plain float arithmetic so
// the compiler can vectorise it across a row of pixels (libm's expf is a call
// it cannot vectorise); on the GPU it is the hardware exponential. Requires x
// in [-87, 88] (the rasterizer passes [-4.5, 0]); relative error below 2e-7
// there (1.8e-7 measured on [-4.6, 0]).
#pragma once

#include <cstring>

#include "common.h"

namespace gs3lam {

GS3LAM_HD float exp_approx(float x) {
#if defined(__CUDA_ARCH__)
  return __expf(x);  // the GPU's special-function unit: one instruction, ~2 ulp
#else
  // x = n ln2 + r, |r| <= ln2 / 2; n rounded with the 1.5 * 2^23 trick.
  const float kRound = 12582912.0f;
  const float n = (x * 1.44269504088896341f + kRound) - kRound;
  float r = x - n * 0.693145751953125f;  // ln2, high part (exact product)
  r = r - n * 1.42860682030941723e-6f;   // ln2, low part
  // Degree-5 near-minimax polynomial of exp(r) (relative error < 1.8e-7 in float).
  float p = 0.008290315046906471f;
  p = p * r + 0.04189793020486832f;
  p = p * r + 0.1666763573884964f;
  p = p * r + 0.4999915063381195f;
  p = p * r + 0.9999997019767761f;
  p = p * r + 1.0f;
  // Multiply by 2^n through the exponent bits.
  const int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
#endif
}

}  // namespace gs3lam
