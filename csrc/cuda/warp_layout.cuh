// How the blending kernels lay their warps on a tile, and which warps a tile
// entry can reach: binning tags each entry with them, so that a warp skips an
// entry that cannot touch its pixels without computing alpha for it.
#pragma once

#include <cstdint>

#include "../core/bin.h"
#include "../core/common.h"

namespace gs3lam::cuda {

constexpr int kBlockPixels = kTileSize * kTileSize;  // one thread per pixel of a 16 x 16 tile
constexpr int kWarps = kBlockPixels / 32;

// Each warp takes an 8 x 4 block of the tile's pixels rather than two rows of 16: a
// small Gaussian's footprint then meets fewer warps.
constexpr int kWarpWidth = 8, kWarpHeight = 4;
constexpr int kWarpsAcross = kTileSize / kWarpWidth;
static_assert(kWarpWidth * kWarpHeight == 32 && kTileSize % kWarpWidth == 0 &&
                  kTileSize % kWarpHeight == 0,
              "a tile is made of whole warp blocks");

// A tile entry's sort key: tile id << kReachBits | the warps it reaches. The tile
// sort orders on the id bits alone, so the low bits travel with the entry.
constexpr int kReachBits = kWarps;
constexpr uint32_t kReachMask = (1u << kReachBits) - 1u;
// Images of up to 32768 x 32768 pixels (validation.py) have under 2^22 tiles.
static_assert(kReachBits + 23 <= 32, "the reach bits and a tile id (and n_tiles) share 32 bits");

// Bit w set: the footprint's pixel box [px0, px1] x [py0, py1] (core/bin.h, clamped
// to the image; whole pixels) meets the 8 x 4 pixels of warp w in tile (tx, ty).
// Outside that box a pixel finds alpha below 1/255 or is beyond the 3-sigma cut (to
// the float rounding of the box: a needle a pixel or so wide and 100 across may have a
// faint pixel just outside, which the CPU's blend clips to the same box), so a warp
// whose bit is clear skips the entry.
__device__ __forceinline__ uint32_t warps_reached(int px0, int px1, int py0, int py1, int tx,
                                                  int ty) {
  uint32_t bits = 0u;
#pragma unroll
  for (int w = 0; w < kWarps; ++w) {
    const int x0 = tx * kTileSize + (w % kWarpsAcross) * kWarpWidth;
    const int y0 = ty * kTileSize + (w / kWarpsAcross) * kWarpHeight;
    const bool meets = (px0 <= x0 + (kWarpWidth - 1)) & (px1 >= x0) &
                       (py0 <= y0 + (kWarpHeight - 1)) & (py1 >= y0);
    bits |= static_cast<uint32_t>(meets) << w;
  }
  return bits;
}

}  // namespace gs3lam::cuda
