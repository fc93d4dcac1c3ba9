// exp(x) for the Gaussian falloff. On the CPU it is plain float arithmetic so
// the compiler can vectorise it across a row of pixels (libm's expf is a call
// it cannot vectorise); on the GPU it is the hardware exponential. Requires x in [-87, 88] (the
// rasterizer passes
// [-4.5, 0]); relative error below 2e-7 there.
#pragma once

#include <cstring>

#include "common.h"

namespace gs3lam {

GS3LAM_HD float exp_approx(float x) {
#if defined(__CUDA_ARCH__)
  // The special-function unit's 2^x (~2 ulp), flushing subnormals: __expf's
  // guard for results below 2^-126 costs three instructions and never fires here.
  float y;
  asm("ex2.approx.ftz.f32 %0, %1;" : "=f"(y) : "f"(x * 1.44269504088896341f));
  return y;
#else
  // x = n ln2 + r, |r| <= ln2 / 2; n rounded with the 1.5 * 2^23 trick.
  const float kRound = 12582912.0f;
  const float n = (x * 1.44269504088896341f + kRound) - kRound;
  float r = x - n * 0.693145751953125f;  // ln2, high part (exact product)
  r = r - n * 1.42860682030941723e-6f;   // ln2, low part
  // Taylor series of exp(r) to r^7 (remainder < 5e-9 for |r| <= 0.35).
  float p = 1.0f / 5040.0f;
  p = p * r + 1.0f / 720.0f;
  p = p * r + 1.0f / 120.0f;
  p = p * r + 1.0f / 24.0f;
  p = p * r + 1.0f / 6.0f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  // Multiply by 2^n through the exponent bits.
  const int32_t bits = (static_cast<int32_t>(n) + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
#endif
}

}  // namespace gs3lam
