// SSIM loss on the GPU (core/ssim.h), the twin of csrc/cpu/ssim.h. Every pointer is device
// memory allocated by the caller (torch); every launch goes to `stream`.
#pragma once

#include <cuda_runtime.h>

#include "../core/ssim.h"

namespace gs3lam::cuda {

constexpr int kSsimMaxRadius = 15;  // the tile and its halo fit in shared memory (34 KB)

// Blocks of the launches: block_sums holds one float per block, whose sum is the sum of
// the SSIM map (the caller adds them: no host sync, the same order every time).
int64_t ssim_blocks(const SsimImages& in);

// Writes the map's derivatives with respect to the blurred statistics to partials
// (3 C planes of [H, W]) and the per-block sums of the map to block_sums.
void ssim_forward(const SsimImages& in, float* partials, float* block_sums, cudaStream_t stream);

// grad_image = d(upstream * mean of the map) / d image, upstream one float on the device.
void ssim_backward(const SsimImages& in, const float* partials, const float* upstream,
                   float* grad_image, cudaStream_t stream);

}  // namespace gs3lam::cuda
