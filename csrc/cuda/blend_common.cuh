// What the CUDA blending kernels share: the tile a block renders, batches of
// Gaussians staged in shared memory, and the feature-channel instantiations.
#pragma once

#include <cstdint>
#include <type_traits>

#include "../core/common.h"
#include "stages.h"
#include "warp_layout.cuh"

namespace gs3lam::cuda {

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

// One batch in shared memory, laid out for 128-bit broadcast loads: the
// alpha test reads geom and geom2, a contribution the channel vectors.
template <int NC, int Size = batch_size<NC>()>
struct Batch {
  static constexpr int kSize = Size;
  static constexpr int kVecs = (4 + NC) / 4;  // colour (3), depth (1), features (NC)
  static_assert((4 + NC) % 4 == 0, "channel counts are compiled in multiples of 4");
  static_assert(Size % 32 == 0, "a batch is made of whole reach words");
  float4 geom[kSize];       // mean2d x, y, conic a, b
  float2 geom2[kSize];      // conic c, opacity
  float4 ch[kSize][kVecs];  // channel c of entry k: component c % 4 of ch[k][c / 4]
  int32_t id[kSize];
  // Bit j of reach[w][s]: entry 32 s + j may reach a pixel of warp w (warps_reached);
  // each warp walks only its set bits.
  uint32_t reach[kWarps][kSize / 32];
};

struct PixelOfTile {
  int64_t tile;
  int px, py;
  bool inside;
};

// The pixel of this thread in tile `tile`.
__device__ __forceinline__ PixelOfTile pixel_of_tile(int width, int height, int64_t tile) {
  const int tiles_x = (width + kTileSize - 1) / kTileSize;
  const int warp = threadIdx.x / 32, lane = threadIdx.x % 32;
  PixelOfTile p;
  p.tile = tile;
  p.px = static_cast<int>(tile % tiles_x) * kTileSize + (warp % kWarpsAcross) * kWarpWidth +
         lane % kWarpWidth;
  p.py = static_cast<int>(tile / tiles_x) * kTileSize + (warp / kWarpsAcross) * kWarpHeight +
         lane / kWarpWidth;
  p.inside = p.px < width && p.py < height;
  return p;
}

// Block b renders tile tile_order[b] (row-major when null).
__device__ __forceinline__ PixelOfTile pixel_of_block(int width, int height,
                                                      const int32_t* tile_order) {
  return pixel_of_tile(width, height, tile_order != nullptr ? tile_order[blockIdx.x] : blockIdx.x);
}

// Whether a pass's NC features in each row of `rows` ([*, n] floats, from column
// f_offset) are NC / 4 aligned 16-byte vectors. They then move in 128-bit loads and
// stores: a warp's lanes access different rows, so each access touches a sector per
// lane, and a 128-bit one moves four floats for it. Uniform across the grid.
template <int NC>
__device__ __forceinline__ bool whole_vectors(const float* rows, int n, int f_offset, int f_count) {
  return NC > 0 && f_count == NC && n % 4 == 0 && f_offset % 4 == 0 &&
         reinterpret_cast<uintptr_t>(rows) % 16 == 0;
}

// Thread t stages entry `first + t` of the tile list (t < count); features
// [f_offset, f_offset + f_count) of the current pass, zero-padded to NC.
// Without kChannels only what alpha needs (geom, geom2). Returns the warps
// the entry reaches (its key's low bits, see warps_reached; all of them
// without keys).
template <int NC, int Size, bool kChannels = true>
__device__ __forceinline__ uint32_t stage_gaussian(const BlendInputs& in, int64_t entry, int t,
                                                   int f_offset, int f_count, Batch<NC, Size>& b) {
  const int32_t g = in.sorted_ids[entry];
  const FootprintRecord r = reinterpret_cast<const FootprintRecord*>(in.records)[g];
  b.geom[t] = r.mean_conic;
  b.geom2[t] = make_float2(r.conic_opacity.x, r.conic_opacity.y);
  const uint32_t reach = in.entry_keys != nullptr ? in.entry_keys[entry] & kReachMask : kReachMask;
  if (!kChannels) return reach;
  b.id[t] = g;
  const float* f = in.features + static_cast<int64_t>(in.n_features) * g + f_offset;
  b.ch[t][0] =
      make_float4(in.colors[3 * g], in.colors[3 * g + 1], in.colors[3 * g + 2], r.conic_opacity.w);
  if (whole_vectors<NC>(in.features, in.n_features, f_offset, f_count)) {
    const float4* f4 = reinterpret_cast<const float4*>(f);
#pragma unroll
    for (int q = 1; q < Batch<NC, Size>::kVecs; ++q) b.ch[t][q] = f4[q - 1];
  } else {
    // Four features per store, so that few loaded values are live at once.
#pragma unroll
    for (int q = 1; q < Batch<NC, Size>::kVecs; ++q) {
      const int c = 4 * (q - 1);
      b.ch[t][q] =
          make_float4(c < f_count ? f[c] : 0.0f, c + 1 < f_count ? f[c + 1] : 0.0f,
                      c + 2 < f_count ? f[c + 2] : 0.0f, c + 3 < f_count ? f[c + 3] : 0.0f);
    }
  }
  return reach;
}

// Stages entries [first, first + count) of the tile list (count <= Size) and their reach
// bits; every thread of the block calls it. The caller syncs before reading the batch.
template <int NC, int Size, bool kChannels = true>
__device__ __forceinline__ void stage_batch(const BlendInputs& in, int64_t first, int count,
                                            int f_offset, int f_count, Batch<NC, Size>& b) {
  const int t = threadIdx.x, stager = t / 32, lane = t % 32;
  const uint32_t bits =
      t < count ? stage_gaussian<NC, Size, kChannels>(in, first + t, t, f_offset, f_count, b) : 0u;
  if (stager >= Size / 32) return;  // warp-uniform: this warp stages nothing
#pragma unroll
  for (int w = 0; w < kWarps; ++w) {
    const uint32_t of_w = __ballot_sync(0xffffffffu, (bits >> w) & 1u);
    if (lane == w) b.reach[w][stager] = of_w;
  }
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
