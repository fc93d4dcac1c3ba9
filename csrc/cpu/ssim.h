// SSIM loss on the CPU (core/ssim.h): separable, zero-padded Gaussian blurs over channel
// planes, rows in parallel. Every buffer is contiguous and allocated by the caller: the
// image and its gradient [H, W, C], the reference's planes [C, H, W], and 3 C planes of
// [H, W] for the scratch and the partial derivatives (plane k * C + c: statistic k of
// channel c, in the order of SsimPixel's derivatives).
#pragma once

#include <cstdint>

namespace gs3lam::cpu {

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

// Returns the sum of the SSIM map over every pixel and channel; writes the map's
// derivatives with respect to the blurred statistics to partials, which the backward reads.
double ssim_forward(const SsimImages& in, float* scratch, float* partials, int num_threads);

// grad_image = d(upstream * mean of the map) / d image, upstream one float (the loss's
// gradient, read here rather than by the caller).
void ssim_backward(const SsimImages& in, const float* partials, const float* upstream,
                   float* scratch, float* grad_image, int num_threads);

}  // namespace gs3lam::cpu
