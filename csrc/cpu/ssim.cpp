#include "ssim.h"

#include <algorithm>
#include <vector>

#include "../core/ssim.h"
#include "clones.h"

namespace gs3lam::cpu {

namespace {

constexpr int kStats = 3;  // blurred a, a^2, 2 a b; or their derivatives

int64_t plane_size(const SsimImages& in) {
  return static_cast<int64_t>(in.height) * in.width;
}

// out = the row blurred with zero padding: padded holds width + 2 radius floats, the
// row in the middle, so that the taps need no bounds.
GS3LAM_INLINE void blur_padded_row(const float* padded, const float* window, int radius, int width,
                                   float* out) {
  for (int x = 0; x < width; ++x) out[x] = 0.0f;
  for (int k = 0; k <= 2 * radius; ++k) {
    const float w = window[k];
    const float* src = padded + k;
    for (int x = 0; x < width; ++x) out[x] += w * src[x];
  }
}

// out[x] = sum over the window's rows y + k - radius inside the image of
// window[k] * plane[row][x].
GS3LAM_INLINE void blur_column(const float* plane, const SsimImages& in, int y, float* out) {
  const int w = in.width;
  for (int x = 0; x < w; ++x) out[x] = 0.0f;
  const int k0 = std::max(0, in.radius - y),
            k1 = std::min(2 * in.radius, in.height - 1 - y + in.radius);
  for (int k = k0; k <= k1; ++k) {
    const float weight = in.window[k];
    const float* src = plane + static_cast<int64_t>(y + k - in.radius) * w;
    for (int x = 0; x < w; ++x) out[x] += weight * src[x];
  }
}

// Row y of channel c: a, a^2 and 2 a b blurred along the row, into the scratch planes.
GS3LAM_CLONED GS3LAM_FLATTEN void forward_rows(const SsimImages& in, int c, int y, float* padded,
                                               float* scratch) {
  const int w = in.width, r = in.radius, C = in.channels;
  const int64_t row = static_cast<int64_t>(y) * w;
  const float* a = in.image + row * C + c;
  const float* tb = in.twice_reference + c * plane_size(in) + row;
  std::fill(padded, padded + w + 2 * r, 0.0f);
  for (int k = 0; k < kStats; ++k) {
    for (int x = 0; x < w; ++x) {
      const float v = a[static_cast<int64_t>(x) * C];
      padded[r + x] = k == 0 ? v : (k == 1 ? v * v : v * tb[x]);
    }
    blur_padded_row(padded, in.window, r, w, scratch + (k * C + c) * plane_size(in) + row);
  }
}

// Row y of channel c: the statistics blurred along the columns, the map and its partials.
GS3LAM_CLONED GS3LAM_FLATTEN double forward_columns(const SsimImages& in, int c, int y,
                                                    const float* scratch, float* stats,
                                                    float* partials) {
  const int w = in.width, C = in.channels;
  const int64_t n = plane_size(in), row = static_cast<int64_t>(y) * w;
  for (int k = 0; k < kStats; ++k) blur_column(scratch + (k * C + c) * n, in, y, stats + k * w);
  const int64_t at = c * n + row;
  double sum = 0.0;
  for (int x = 0; x < w; ++x) {
    const SsimReference ref{in.twice_mean[at + x], in.mean_squared_c1[at + x],
                            in.variance_c2[at + x]};
    const SsimPixel p = ssim_pixel(stats[x], stats[w + x], stats[2 * w + x], ref);
    partials[c * n + row + x] = p.d_mean;
    partials[(C + c) * n + row + x] = p.d_mean_square;
    partials[(2 * C + c) * n + row + x] = p.d_mean_product;
    sum += p.map;
  }
  return sum;
}

// Row y of channel c: the partials blurred along the row (the blur is its own adjoint).
GS3LAM_CLONED GS3LAM_FLATTEN void backward_rows(const SsimImages& in, const float* partials, int c,
                                                int y, float* padded, float* scratch) {
  const int w = in.width, r = in.radius, C = in.channels;
  const int64_t n = plane_size(in), row = static_cast<int64_t>(y) * w;
  std::fill(padded, padded + w + 2 * r, 0.0f);
  for (int k = 0; k < kStats; ++k) {
    const float* src = partials + (k * C + c) * n + row;
    std::copy(src, src + w, padded + r);
    blur_padded_row(padded, in.window, r, w, scratch + (k * C + c) * n + row);
  }
}

// Row y of channel c: the blurred partials along the columns, then the chain rule through
// a, a^2 and 2 a b.
GS3LAM_CLONED GS3LAM_FLATTEN void backward_columns(const SsimImages& in, int c, int y,
                                                   const float* scratch, float scale, float* stats,
                                                   float* grad_image) {
  const int w = in.width, C = in.channels;
  const int64_t n = plane_size(in), row = static_cast<int64_t>(y) * w;
  for (int k = 0; k < kStats; ++k) blur_column(scratch + (k * C + c) * n, in, y, stats + k * w);
  const float* a = in.image + row * C + c;
  const float* tb = in.twice_reference + c * n + row;
  float* g = grad_image + row * C + c;
  for (int x = 0; x < w; ++x) {
    const float v = a[static_cast<int64_t>(x) * C];
    g[static_cast<int64_t>(x) * C] =
        scale * (stats[x] + 2.0f * v * stats[w + x] + tb[x] * stats[2 * w + x]);
  }
}

}  // namespace

double ssim_forward(const SsimImages& in, float* scratch, float* partials, int num_threads) {
  const int rows = in.channels * in.height;
  std::vector<double> row_sums(rows);
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<float> buffer(std::max(in.width + 2 * in.radius, kStats * in.width));
#pragma omp for schedule(static)
    for (int i = 0; i < rows; ++i)
      forward_rows(in, i / in.height, i % in.height, buffer.data(), scratch);
#pragma omp for schedule(static)
    for (int i = 0; i < rows; ++i)
      row_sums[i] =
          forward_columns(in, i / in.height, i % in.height, scratch, buffer.data(), partials);
  }
  double sum = 0.0;  // in a fixed order: the same on any number of threads
  for (double s : row_sums) sum += s;
  return sum;
}

void ssim_backward(const SsimImages& in, const float* partials, const float* upstream,
                   float* scratch, float* grad_image, int num_threads) {
  const int rows = in.channels * in.height;
  const float scale = static_cast<float>(*upstream / (static_cast<double>(rows) * in.width));
#pragma omp parallel num_threads(num_threads)
  {
    std::vector<float> buffer(std::max(in.width + 2 * in.radius, kStats * in.width));
#pragma omp for schedule(static)
    for (int i = 0; i < rows; ++i)
      backward_rows(in, partials, i / in.height, i % in.height, buffer.data(), scratch);
#pragma omp for schedule(static)
    for (int i = 0; i < rows; ++i)
      backward_columns(in, i / in.height, i % in.height, scratch, scale, buffer.data(), grad_image);
  }
}

}  // namespace gs3lam::cpu
