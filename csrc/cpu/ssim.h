// SSIM loss on the CPU (core/ssim.h): separable, zero-padded Gaussian blurs over channel
// planes, rows in parallel.
#pragma once

#include "../core/ssim.h"

namespace gs3lam::cpu {

// Returns the sum of the SSIM map over every pixel and channel; writes the map's
// derivatives with respect to the blurred statistics to partials, which the backward reads.
double ssim_forward(const SsimImages& in, float* scratch, float* partials, int num_threads);

// grad_image = d(upstream * mean of the map) / d image, upstream one float (the loss's
// gradient, read here rather than by the caller).
void ssim_backward(const SsimImages& in, const float* partials, const float* upstream,
                   float* scratch, float* grad_image, int num_threads);

}  // namespace gs3lam::cpu
