// Error handling and small device helpers shared by the CUDA stages.
#pragma once

#include <cuda_runtime.h>

#include <stdexcept>
#include <string>

namespace gs3lam::cuda {

// CUDA errors (of a runtime call, or of the last launch) become C++ exceptions
// (RuntimeError in Python) with a hint for the most common cause: a GPU the
// module was not compiled for.
inline void check_call(cudaError_t err, const char* what) {
  if (err == cudaSuccess) return;
  std::string msg = std::string("gs3lam CUDA ") + what + " failed: " + cudaGetErrorString(err);
  if (err == cudaErrorNoKernelImageForDevice || err == cudaErrorUnsupportedPtxVersion)
    msg +=
        ". This build has no kernels for this GPU: reinstall gs3lam from source on this machine "
        "(pip install . in a checkout) so nvcc targets it, or list its compute capability in "
        "GS3LAM_CUDA_ARCHITECTURES.";
  throw std::runtime_error(msg);
}

inline void check_launch(const char* what) {
  check_call(cudaGetLastError(), what);
}

inline int blocks_for(int64_t n, int threads) {
  return static_cast<int>((n + threads - 1) / threads);
}

template <typename T>
__device__ __forceinline__ T warp_sum(T v) {
  for (int offset = 16; offset > 0; offset >>= 1) v += __shfl_down_sync(0xffffffffu, v, offset);
  return v;
}

// Warp sums of M values at once (M a power of two <= 32): each halving step
// trades half of the vector with the partner lane, so M sums cost M - 1
// shuffles (plus 5 - log2(M) for the lanes left over) instead of 5 M. Lane l
// returns the sum of component reduce_scatter_component<M>(l). The steps are
// templates so every index is a compile-time constant (the vector stays in
// registers).
template <int M, int Half>
struct ReduceScatterStep {
  static __device__ __forceinline__ void run(float (&v)[M], int lane) {
    constexpr int kBit = M / (2 * Half);  // steps use lane bits 0, 1, 2, ...
    const bool upper = (lane & kBit) != 0;
#pragma unroll
    for (int j = 0; j < Half; ++j) {
      const float send = upper ? v[j] : v[j + Half];
      const float keep = upper ? v[j + Half] : v[j];
      v[j] = keep + __shfl_xor_sync(0xffffffffu, send, kBit);
    }
    ReduceScatterStep<M, Half / 2>::run(v, lane);
  }
};

template <int M>
struct ReduceScatterStep<M, 0> {
  static __device__ __forceinline__ void run(float (&)[M], int) {}
};

template <int M>
__device__ __forceinline__ float warp_reduce_scatter(float (&v)[M], int lane) {
  static_assert(M >= 1 && M <= 32 && (M & (M - 1)) == 0, "M must be a power of two <= 32");
  ReduceScatterStep<M, M / 2>::run(v, lane);
  float s = v[0];
#pragma unroll
  for (int bit = M; bit < 32; bit <<= 1) s += __shfl_xor_sync(0xffffffffu, s, bit);
  return s;
}

// The component whose sum lane l holds after warp_reduce_scatter<M>: the low
// log2(M) bits of l, reversed.
template <int M>
__device__ __forceinline__ int reduce_scatter_component(int lane) {
  int c = 0;
#pragma unroll
  for (int step = 0; (M >> step) > 1; ++step) c += ((lane >> step) & 1) * (M >> (step + 1));
  return c;
}

}  // namespace gs3lam::cuda
