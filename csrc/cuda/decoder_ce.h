// The SLAM's semantic decoder (a linear map of each pixel's rendered features to class
// logits, paper Eq. 8) and its per-pixel cross-entropy, fused on the GPU: neither the
// logits [P, K] nor their softmax is ever written. The twin of
// semantic_cross_entropy(decoder(features), targets) in gs3lam/slam/losses.py.
// Every pointer is device memory allocated by the caller (torch); every launch goes to
// `stream`.
#pragma once

#include <cuda_runtime.h>

#include <cstdint>

namespace gs3lam::cuda {

constexpr int64_t kLeftOutTarget = -100;  // losses.py LEFT_OUT: no loss at that pixel

struct DecoderCeInputs {
  int64_t pixels;          // P
  int features;            // F, one of decoder_ce_feature_counts()
  int classes;             // K, at most decoder_ce_max_classes(F)
  const float* feature;    // [P, F]
  const float* weight;     // [K, F]
  const float* bias;       // [K]
  const int64_t* targets;  // [P] class ids in [0, K), or kLeftOutTarget
};

// The feature counts compiled, and the most classes a block's shared memory holds.
bool decoder_ce_supports(int features, int classes);

// ce[p] = logsumexp_k(logit_pk) - logit_p,target, 0 where the target is left out and NaN
// where it is out of range; lse[p] = that logsumexp, for the backward.
void decoder_ce_forward(const DecoderCeInputs& in, float* ce, float* lse, cudaStream_t stream);

// From upstream [P] = dL/dce: d_feature [P, F] written; d_weight [K, F] and d_bias [K]
// added to (the caller zeroes them), or not computed when null. NaN from a pixel whose
// target is out of range. Pixels whose upstream is 0 are skipped (the plain form would
// spread a NaN logit there as 0 x NaN). feature, d_feature: 16-byte aligned.
void decoder_ce_backward(const DecoderCeInputs& in, const float* lse, const float* upstream,
                         float* d_feature, float* d_weight, float* d_bias, cudaStream_t stream);

}  // namespace gs3lam::cuda
