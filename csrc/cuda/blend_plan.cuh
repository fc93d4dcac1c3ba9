// How the forward blend's blocks share out a call's tiles. A block per tile,
// except that the longest lists are cut into segments of their own: a tile
// list is walked front to back by each pixel, so one deep tile would keep one
// block busy long after the rest of the grid has finished.
//
// A segment's pixels need the transmittance in front of it. The segments are
// cut into chunks, and blocks of their own ("prefix" blocks, first in the
// grid) take the product of (1 - alpha) over each chunk but the last
// segment's; a segment block waits for them, then blends with T starting at
// the product of the chunks before it. Every block of a split tile also
// restarts its running product at each chunk start, so its T is, bit for bit,
// the one the prefix blocks compose: a pixel stops (T below kTransmittanceMin)
// in the same place whichever block reaches it (against one unbroken walk, T
// differs in rounding only). That holds as long as every walk computes alpha
// alike: they share staged_alpha (blend.cu), whose PTX is the same in each;
// should ptxas fuse it differently in one, a pixel whose T meets the threshold
// could take one entry more or less. The last segment block of a tile to
// finish sums the segments' colours in order, so the result does not depend on
// which block that is.
#pragma once

#include <cuda_runtime.h>

#include <cstdint>

#include "../core/common.h"

namespace gs3lam::cuda {

constexpr int kPlanPixels = kTileSize * kTileSize;  // a block's threads (warp_layout.cuh)
constexpr int kChunksPerSegment = 4;
// Chunks are whole batches of the blend's shared memory (batch_size() <= 256).
constexpr int kChunkGranule = 256;
// Bounds over all the split tiles of a call (the scratch is sized for them);
// a call whose long lists would need more gets longer segments.
constexpr int kMaxSegments = 512;
constexpr int kMaxPrefixChunks = 1024;
constexpr int kMaxSplitTiles = kMaxSegments / 2;  // a split tile has two segments at least

struct SplitTile {
  int32_t tile, segments;
  int32_t segment_chunks;  // chunks per segment (the last may be shorter)
  int32_t first_segment;   // its segments' slots in BlendPlan::partials
  int32_t first_chunk;     // its chunks' slots in BlendPlan::prefix_T
};

// A list longer than kChunksPerSegment chunks is cut into the fewest segments of
// at most that many, all as long (in whole chunks) but the last. The prefix
// blocks take the chunks of all segments but the last.
struct SplitShape {
  int segments, segment_chunks;  // 0, 0: not split
  GS3LAM_HD int prefix_chunks() const { return (segments - 1) * segment_chunks; }
};
GS3LAM_HD SplitShape split_shape(int64_t length, int64_t chunk) {
  const int64_t most = chunk * kChunksPerSegment;
  if (length <= most) return {0, 0};
  const int64_t even = (length + (length + most - 1) / most - 1) / ((length + most - 1) / most);
  const int64_t chunks = (even + chunk - 1) / chunk;
  return {static_cast<int>((length + chunks * chunk - 1) / (chunks * chunk)),
          static_cast<int>(chunks)};
}

// A work item: int2 {tile, code}; code kWholeTile, or a split tile's segment
// or prefix chunk (split_code).
constexpr int32_t kWholeTile = -1;
constexpr int kSplitShift = 11;  // index < kMaxPrefixChunks = 2^10, one bit for "prefix"
GS3LAM_HD constexpr int32_t split_code(int split, int index, bool prefix) {
  return split << kSplitShift | index << 1 | static_cast<int32_t>(prefix);
}
static_assert(kMaxPrefixChunks <= (1 << (kSplitShift - 1)) && kMaxSegments <= kMaxPrefixChunks,
              "a chunk or segment index fits its bits");
static_assert((int64_t{kMaxSplitTiles} << kSplitShift) <= INT32_MAX, "a code is a positive int32");

// The plan in one int32 buffer (blend_plan_layout) and the blend's float
// scratch (blend_scratch_floats).
struct BlendPlan {
  int32_t* header;    // [4]: the items of the call, the chunk length, unused, unused
  SplitTile* splits;  // [kMaxSplitTiles]
  // [2 kMaxSplitTiles]: per split tile, prefix blocks done, segments done. So a
  // plan serves one blend at a time (one stream), as rasterize() uses it.
  int32_t* counters;
  int2* items;          // [max_items]: prefix chunks first, then the rest longest first
  int32_t* tile_order;  // [n_tiles]: the tiles longest list first (the backward's order)
  float* prefix_T;      // [kMaxPrefixChunks][kPlanPixels]
  float* partials;      // [kMaxSegments][4 + NC + 2][kPlanPixels]: channels, T, last
};

struct BlendPlanLayout {
  int64_t words;         // int32 words of the plan buffer
  int64_t order_offset;  // where tile_order starts in it
};

// header [4], splits and counters, then the 8-byte items, then tile_order.
constexpr int64_t kSplitWords = sizeof(SplitTile) / 4;
constexpr int64_t kPlanItemsAt = 4 + kSplitWords * kMaxSplitTiles + 2 * kMaxSplitTiles;
static_assert(kPlanItemsAt % 2 == 0, "items are 8-byte aligned");

GS3LAM_HD constexpr int64_t blend_plan_max_items(int64_t n_tiles) {
  return n_tiles + kMaxSegments + kMaxPrefixChunks;
}

GS3LAM_HD constexpr BlendPlanLayout blend_plan_layout(int64_t n_tiles) {
  const int64_t order_at = kPlanItemsAt + 2 * blend_plan_max_items(n_tiles);
  return {order_at + n_tiles, order_at};
}

// Rows of a segment's partial result in a pass of NC channels.
GS3LAM_HD constexpr int partial_rows(int nc) {
  return 4 + nc + 2;
}

inline BlendPlan blend_plan_at(int32_t* words, int64_t n_tiles, float* scratch) {
  BlendPlan p;
  p.header = words;
  p.splits = reinterpret_cast<SplitTile*>(words + 4);
  p.counters = words + 4 + kSplitWords * kMaxSplitTiles;
  p.items = reinterpret_cast<int2*>(words + kPlanItemsAt);
  p.tile_order = words + blend_plan_layout(n_tiles).order_offset;
  p.prefix_T = scratch;
  p.partials = scratch == nullptr ? nullptr : scratch + kMaxPrefixChunks * kPlanPixels;
  return p;
}

}  // namespace gs3lam::cuda
