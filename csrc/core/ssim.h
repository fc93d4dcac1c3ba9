// SSIM (Wang et al. 2004, Gaussian window) of an image a against a reference b whose
// local statistics are known: the per-pixel map and its derivatives with respect to the
// three blurred statistics that involve a. The loss is 1 - mean(map).
#pragma once

#include "common.h"

namespace gs3lam {

constexpr float kSsimC1 = 0.01f * 0.01f, kSsimC2 = 0.03f * 0.03f;  // stabilising constants

// The reference's statistics, in the form the map needs them: 2 mu_b, mu_b^2 + C1 and
// var_b + C2 (the factors 2 are exact, see gs3lam/slam/losses.py SsimTarget).
struct SsimReference {
  float twice_mean, mean_squared_c1, variance_c2;
};

struct SsimPixel {
  float map;
  float d_mean;          // d map / d mu_a
  float d_mean_square;   // d map / d blur(a^2)
  float d_mean_product;  // d map / d blur(2 a b)
};

// The buffers of the loss, contiguous and allocated by the caller: the image and its
// gradient [H, W, C], the reference's planes [C, H, W], and 3 C planes of [H, W] for the
// scratch and the partial derivatives (plane k * C + c: statistic k of channel c, in the
// order of SsimPixel's derivatives).
struct SsimImages {
  int height, width, channels;
  const float* image;            // a, [H, W, C]
  const float* twice_reference;  // 2 b, [C, H, W]
  const float* twice_mean;       // 2 mu_b
  const float* mean_squared_c1;  // mu_b^2 + C1
  const float* variance_c2;      // var_b + C2
  const float* window;           // 2 radius + 1 taps, normalised
  int radius;
};

// mu_a = blur(a), mean_square = blur(a^2), mean_product = blur(2 a b).
GS3LAM_HD SsimPixel ssim_pixel(float mu_a, float mean_square, float mean_product,
                               SsimReference ref) {
  const float twice_mu_ab = mu_a * ref.twice_mean;
  const float mu_aa = mu_a * mu_a;
  const float a1 = twice_mu_ab + kSsimC1;                  // 2 mu_a mu_b + C1
  const float a2 = mean_product - twice_mu_ab + kSsimC2;   // 2 cov_ab + C2
  const float b1 = mu_aa + ref.mean_squared_c1;            // mu_a^2 + mu_b^2 + C1
  const float b2 = mean_square - mu_aa + ref.variance_c2;  // var_a + var_b + C2
  const float inv_b1 = 1.0f / b1, inv_b2 = 1.0f / b2;
  SsimPixel p;
  p.map = (a1 * a2) * (inv_b1 * inv_b2);
  p.d_mean_product = a1 * inv_b1 * inv_b2;
  p.d_mean_square = -p.map * inv_b2;
  p.d_mean = ref.twice_mean * (a2 - a1) * inv_b1 * inv_b2 + 2.0f * mu_a * p.map * (inv_b2 - inv_b1);
  return p;
}

}  // namespace gs3lam
