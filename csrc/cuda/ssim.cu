// One block per 16 x 16 pixels of one channel: the tile and its halo in shared memory,
// blurred along the rows, then along the columns (zero outside the image, as on the CPU).
#include <stdexcept>

#include "check.cuh"
#include "ssim.h"

namespace gs3lam::cuda {

namespace {

constexpr int kTile = 16;
constexpr int kThreads = kTile * kTile;
constexpr int kStats = 3;  // blurred a, a^2, 2 a b; or the map's derivatives

dim3 ssim_grid(const SsimImages& in) {
  return dim3((in.width + kTile - 1) / kTile, (in.height + kTile - 1) / kTile, in.channels);
}

// Shared floats: the window, the three statistics over the tile and its halo (E x E,
// E = 16 + 2 radius), and their row blurs (E x 16).
size_t shared_bytes(int radius) {
  const int e = kTile + 2 * radius;
  return sizeof(float) * (2 * radius + 1 + kStats * e * e + kStats * e * kTile);
}

// stats[k][ey][ex] = value(k, y, x) at pixel (tile origin - radius + (ey, ex)), 0 off the
// image; then the blur along rows and columns. Returns the three blurred values of this
// thread's pixel (oy, ox) of the tile.
template <typename Value>
__device__ void blur_tile(const SsimImages& in, const float* window_in, float* shared, Value value,
                          float out[kStats]) {
  const int r = in.radius, e = kTile + 2 * r, taps = 2 * r + 1;
  float* window = shared;
  float* stats = window + taps;          // [kStats][e][e]
  float* rows = stats + kStats * e * e;  // [kStats][e][kTile]
  const int x0 = blockIdx.x * kTile - r, y0 = blockIdx.y * kTile - r;
  for (int i = threadIdx.x; i < taps; i += kThreads) window[i] = window_in[i];
  for (int i = threadIdx.x; i < e * e; i += kThreads) {
    const int y = y0 + i / e, x = x0 + i % e;
    const bool inside = x >= 0 && x < in.width && y >= 0 && y < in.height;
    float v[kStats] = {0.0f, 0.0f, 0.0f};
    if (inside) value(y, x, v);
    for (int k = 0; k < kStats; ++k) stats[k * e * e + i] = v[k];
  }
  __syncthreads();
  for (int i = threadIdx.x; i < e * kTile; i += kThreads) {
    const int ey = i / kTile, ox = i % kTile;
    for (int k = 0; k < kStats; ++k) {
      const float* src = stats + k * e * e + ey * e + ox;
      float sum = 0.0f;
      for (int j = 0; j < taps; ++j) sum += window[j] * src[j];
      rows[k * e * kTile + i] = sum;
    }
  }
  __syncthreads();
  const int oy = threadIdx.x / kTile, ox = threadIdx.x % kTile;
  for (int k = 0; k < kStats; ++k) {
    const float* src = rows + k * e * kTile + oy * kTile + ox;
    float sum = 0.0f;
    for (int j = 0; j < taps; ++j) sum += window[j] * src[j * kTile];
    out[k] = sum;
  }
}

__global__ void __launch_bounds__(kThreads)
    ssim_forward_kernel(SsimImages in, float* partials, float* block_sums) {
  extern __shared__ float shared[];
  const int c = blockIdx.z, C = in.channels;
  const int64_t n = static_cast<int64_t>(in.height) * in.width;
  float blurred[kStats];
  blur_tile(
      in, in.window, shared,
      [&](int y, int x, float v[kStats]) {
        const int64_t p = static_cast<int64_t>(y) * in.width + x;
        const float a = in.image[p * C + c];
        v[0] = a;
        v[1] = a * a;
        v[2] = a * in.twice_reference[c * n + p];
      },
      blurred);
  const int y = blockIdx.y * kTile + threadIdx.x / kTile;
  const int x = blockIdx.x * kTile + threadIdx.x % kTile;
  float map = 0.0f;
  if (x < in.width && y < in.height) {
    const int64_t p = static_cast<int64_t>(y) * in.width + x, at = c * n + p;
    const SsimReference ref{in.twice_mean[at], in.mean_squared_c1[at], in.variance_c2[at]};
    const SsimPixel s = ssim_pixel(blurred[0], blurred[1], blurred[2], ref);
    partials[at] = s.d_mean;
    partials[(C + c) * n + p] = s.d_mean_square;
    partials[(2 * C + c) * n + p] = s.d_mean_product;
    map = s.map;
  }
  // The block's sum, in a fixed order: warps, then their sums.
  __shared__ float warp_sums[kThreads / 32];
  map = warp_sum(map);
  if (threadIdx.x % 32 == 0) warp_sums[threadIdx.x / 32] = map;
  __syncthreads();
  if (threadIdx.x == 0) {
    float sum = 0.0f;
    for (int w = 0; w < kThreads / 32; ++w) sum += warp_sums[w];
    block_sums[(static_cast<int64_t>(blockIdx.z) * gridDim.y + blockIdx.y) * gridDim.x +
               blockIdx.x] = sum;
  }
}

__global__ void __launch_bounds__(kThreads)
    ssim_backward_kernel(SsimImages in, const float* partials, const float* upstream,
                         float* grad_image) {
  extern __shared__ float shared[];
  const int c = blockIdx.z, C = in.channels;
  const int64_t n = static_cast<int64_t>(in.height) * in.width;
  float blurred[kStats];
  blur_tile(
      in, in.window, shared,
      [&](int y, int x, float v[kStats]) {
        const int64_t p = static_cast<int64_t>(y) * in.width + x;
        for (int k = 0; k < kStats; ++k) v[k] = partials[(k * C + c) * n + p];
      },
      blurred);
  const int y = blockIdx.y * kTile + threadIdx.x / kTile;
  const int x = blockIdx.x * kTile + threadIdx.x % kTile;
  if (x >= in.width || y >= in.height) return;
  const int64_t p = static_cast<int64_t>(y) * in.width + x;
  const float scale = static_cast<float>(*upstream / (static_cast<double>(n) * C));
  const float a = in.image[p * C + c];
  grad_image[p * C + c] =
      scale * (blurred[0] + 2.0f * a * blurred[1] + in.twice_reference[c * n + p] * blurred[2]);
}

}  // namespace

int64_t ssim_blocks(const SsimImages& in) {
  const dim3 g = ssim_grid(in);
  return static_cast<int64_t>(g.x) * g.y * g.z;
}

void ssim_forward(const SsimImages& in, float* partials, float* block_sums, cudaStream_t stream) {
  if (in.radius < 0 || in.radius > kSsimMaxRadius)
    throw std::invalid_argument("the CUDA SSIM takes windows of 1 to 31 pixels");
  if (in.height <= 0 || in.width <= 0 || in.channels <= 0) return;
  ssim_forward_kernel<<<ssim_grid(in), kThreads, shared_bytes(in.radius), stream>>>(in, partials,
                                                                                    block_sums);
  check_launch("ssim forward");
}

void ssim_backward(const SsimImages& in, const float* partials, const float* upstream,
                   float* grad_image, cudaStream_t stream) {
  if (in.height <= 0 || in.width <= 0 || in.channels <= 0) return;
  ssim_backward_kernel<<<ssim_grid(in), kThreads, shared_bytes(in.radius), stream>>>(
      in, partials, upstream, grad_image);
  check_launch("ssim backward");
}

}  // namespace gs3lam::cuda
