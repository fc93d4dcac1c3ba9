// Error handling and small device helpers shared by the CUDA stages.
#pragma once

#include <cuda_runtime.h>

#include <stdexcept>
#include <string>

namespace gs3lam::cuda {

// Launch errors become C++ exceptions (RuntimeError in Python) with a hint for
// the most common cause: a GPU the module was not compiled for.
inline void check_launch(const char* what) {
  const cudaError_t err = cudaGetLastError();
  if (err == cudaSuccess) return;
  std::string msg = std::string("gs3lam CUDA ") + what + " failed: " + cudaGetErrorString(err);
  if (err == cudaErrorNoKernelImageForDevice || err == cudaErrorUnsupportedPtxVersion)
    msg +=
        ". This build has no kernels for this GPU: reinstall gs3lam from source on this machine "
        "(pip install . in a checkout) so nvcc targets it, or list its compute capability in "
        "GS3LAM_CUDA_ARCHITECTURES.";
  throw std::runtime_error(msg);
}

inline int blocks_for(int64_t n, int threads) {
  return static_cast<int>((n + threads - 1) / threads);
}

template <typename T>
__device__ __forceinline__ T warp_sum(T v) {
  for (int offset = 16; offset > 0; offset >>= 1) v += __shfl_down_sync(0xffffffffu, v, offset);
  return v;
}

}  // namespace gs3lam::cuda
