// What the CUDA blending kernels share: the tile a block renders, batches of
// Gaussians staged in shared memory, and the feature-channel instantiations.
#pragma once

#include <cstdint>
#include <type_traits>

#include "../core/common.h"
#include "stages.h"

namespace gs3lam::cuda {

constexpr int kBlockPixels = kTileSize * kTileSize;  // one thread per pixel of a 16 x 16 tile

// Feature channels are accumulated in registers, so kernels are compiled for
// a few channel counts NC; C <= NC runs with the smallest such NC, and larger
// C in passes of kMaxChannelsPerPass.
constexpr int kMaxChannelsPerPass = 64;

// Gaussians staged per batch: fewer when each carries many channels, to keep
// shared memory under 48 KB.
template <int NC>
constexpr int batch_size() {
  return NC <= 16 ? 256 : (NC <= 32 ? 128 : 64);
}

// The backward also keeps per-Gaussian gradient sums of the batch in shared
// memory, so it stages half as many.
template <int NC>
constexpr int backward_batch_size() {
  return batch_size<NC>() / 2;
}

// One batch in shared memory; ch[k] = color (3), depth (1), features (NC).
template <int NC, int Size = batch_size<NC>()>
struct Batch {
  static constexpr int kSize = Size;
  int32_t id[kSize];
  float2 xy[kSize];
  float3 conic[kSize];
  float opacity[kSize];
  float ch[kSize][4 + NC];
};

struct PixelOfTile {
  int64_t tile;
  int px, py;
  bool inside;
};

__device__ __forceinline__ PixelOfTile pixel_of_block(int width, int height) {
  const int tiles_x = (width + kTileSize - 1) / kTileSize;
  PixelOfTile p;
  p.tile = blockIdx.x;
  p.px = static_cast<int>(p.tile % tiles_x) * kTileSize + threadIdx.x % kTileSize;
  p.py = static_cast<int>(p.tile / tiles_x) * kTileSize + threadIdx.x / kTileSize;
  p.inside = p.px < width && p.py < height;
  return p;
}

// Thread t stages entry `first + t` of the tile list (t < count); features
// [f_offset, f_offset + f_count) of the current pass, zero-padded to NC.
template <int NC, int Size>
__device__ __forceinline__ void stage_gaussian(const BlendInputs& in, int64_t entry, int t,
                                               int f_offset, int f_count, Batch<NC, Size>& b) {
  const int32_t g = in.sorted_ids[entry];
  b.id[t] = g;
  b.xy[t] = make_float2(in.means2d[2 * g], in.means2d[2 * g + 1]);
  b.conic[t] = make_float3(in.conics[3 * g], in.conics[3 * g + 1], in.conics[3 * g + 2]);
  b.opacity[t] = in.opacities[g];
  b.ch[t][0] = in.colors[3 * g];
  b.ch[t][1] = in.colors[3 * g + 1];
  b.ch[t][2] = in.colors[3 * g + 2];
  b.ch[t][3] = in.depths[g];
  const float* f = in.features + static_cast<int64_t>(in.n_features) * g + f_offset;
#pragma unroll
  for (int c = 0; c < NC; ++c) b.ch[t][4 + c] = c < f_count ? f[c] : 0.0f;
}

// Calls fn(std::integral_constant<int, NC>) for the smallest compiled NC >= c.
template <typename Fn>
void dispatch_channels(int c, Fn&& fn) {
  if (c == 0)
    fn(std::integral_constant<int, 0>{});
  else if (c <= 4)
    fn(std::integral_constant<int, 4>{});
  else if (c <= 8)
    fn(std::integral_constant<int, 8>{});
  else if (c <= 16)
    fn(std::integral_constant<int, 16>{});
  else if (c <= 32)
    fn(std::integral_constant<int, 32>{});
  else
    fn(std::integral_constant<int, 64>{});
}

}  // namespace gs3lam::cuda
