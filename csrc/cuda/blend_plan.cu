#include <cub/block/block_scan.cuh>

#include "blend_plan.cuh"
#include "check.cuh"
#include "stages.h"

namespace gs3lam::cuda {

namespace {

// One block plans the call: it reads the tile lengths (into shared memory
// when they fit), picks the chunk length, and counting-sorts the work longest
// first in kBuckets buckets of equal width (within a bucket the order is
// arbitrary; no pixel depends on it, nor on where a split tile's slots are).
constexpr int kThreads = 1024, kBuckets = kThreads;
constexpr int kSharedTiles = 8192;  // 1920 x 1080 has 8160 tiles
// A call's chunks are about its entries / kChunksPerCall long (at least the
// caller's minimum): a call's split tiles then make a few hundred blocks.
constexpr int64_t kChunksPerCall = 8192;
// Chunk lengths tried: the first and its doublings, the first that fits the
// plan's bounds is taken (none: no tile is split).
constexpr int kChunkChoices = 12;

// Bucket 0 holds the longest work; monotone in the length.
struct Buckets {
  int top;
  float scale;
  __device__ explicit Buckets(int longest)
      : top(longest), scale(longest == 0 ? 0.0f : (kBuckets - 1.0f) / longest) {}
  __device__ int operator()(int length) const {
    return min(kBuckets - 1, static_cast<int>(static_cast<float>(top - length) * scale));
  }
};

// cursor[b] := the first position of bucket b (from the counts in cursor).
__device__ void bucket_offsets(int* cursor) {
  using Scan = cub::BlockScan<int, kThreads>;
  __shared__ typename Scan::TempStorage scan;
  __syncthreads();
  int first = cursor[threadIdx.x];
  Scan(scan).ExclusiveSum(first, first);
  cursor[threadIdx.x] = first;
  __syncthreads();
}

__global__ void __launch_bounds__(kThreads)
    plan_blend_kernel(int n_tiles, const int64_t* starts, int64_t min_chunk, BlendPlan plan) {
  __shared__ int shared_lengths[kSharedTiles];
  __shared__ int cursor[kBuckets];
  __shared__ int longest, choice_segments[kChunkChoices], choice_prefixes[kChunkChoices];
  __shared__ int splits, segments, chunks;
  const bool in_shared = n_tiles <= kSharedTiles;
  // List lengths are 32-bit, as n_contrib is.
  const auto length = [&](int t) {
    return in_shared ? shared_lengths[t] : static_cast<int>(starts[t + 1] - starts[t]);
  };
  if (threadIdx.x == 0) longest = splits = 0;
  if (threadIdx.x < kChunkChoices) choice_segments[threadIdx.x] = choice_prefixes[threadIdx.x] = 0;
  cursor[threadIdx.x] = 0;
  int mine = 0;
  for (int t = threadIdx.x; t < n_tiles; t += kThreads) {
    const int l = static_cast<int>(starts[t + 1] - starts[t]);
    if (in_shared) shared_lengths[t] = l;
    mine = max(mine, l);
  }
  __syncthreads();
  atomicMax(&longest, mine);

  // The chunk length: the first choice whose split tiles fit the plan's bounds.
  const int64_t wanted =
      min(max(max(min_chunk, int64_t{kChunkGranule}), starts[n_tiles] / kChunksPerCall),
          int64_t{1} << 16);
  const int64_t base_chunk = (wanted + kChunkGranule - 1) / kChunkGranule * kChunkGranule;
  for (int t = threadIdx.x; t < n_tiles; t += kThreads) {  // few tiles are long
    const int l = length(t);
    for (int i = 0; i < kChunkChoices; ++i) {
      const SplitShape shape = split_shape(l, base_chunk << i);
      if (shape.segments == 0) break;  // nor with longer chunks
      atomicAdd(&choice_segments[i], shape.segments);
      atomicAdd(&choice_prefixes[i], shape.prefix_chunks());
    }
  }
  __syncthreads();
  int choice = kChunkChoices;  // none fits: no tile is split
  for (int i = kChunkChoices - 1; i >= 0; --i)
    if (choice_segments[i] <= kMaxSegments && choice_prefixes[i] <= kMaxPrefixChunks) choice = i;
  const bool splits_some = choice < kChunkChoices;
  const int chunk = splits_some ? static_cast<int>(base_chunk << choice) : 0;
  const int n_prefix = splits_some ? choice_prefixes[choice] : 0;
  const Buckets bucket(longest);
  const auto shape_of = [&](int l) {
    return splits_some ? split_shape(l, chunk) : SplitShape{0, 0};
  };

  // The backward's order: the tiles, longest list first.
  for (int t = threadIdx.x; t < n_tiles; t += kThreads) atomicAdd(&cursor[bucket(length(t))], 1);
  bucket_offsets(cursor);
  for (int t = threadIdx.x; t < n_tiles; t += kThreads)
    plan.tile_order[atomicAdd(&cursor[bucket(length(t))], 1)] = t;
  __syncthreads();

  // The forward's items: the prefix chunks, then whole tiles and segments, longest first.
  cursor[threadIdx.x] = 0;
  if (threadIdx.x == 0) segments = chunks = 0;
  __syncthreads();
  for (int t = threadIdx.x; t < n_tiles; t += kThreads) {
    const int l = length(t);
    const SplitShape shape = shape_of(l);
    const int segment = shape.segments == 0 ? l : shape.segment_chunks * chunk;
    for (int s = 0; s < max(shape.segments, 1); ++s)
      atomicAdd(&cursor[bucket(min(segment, l - s * segment))], 1);
  }
  bucket_offsets(cursor);
  int2* sorted = plan.items + n_prefix;
  for (int t = threadIdx.x; t < n_tiles; t += kThreads) {
    const int l = length(t);
    const SplitShape shape = shape_of(l);
    if (shape.segments == 0) {
      sorted[atomicAdd(&cursor[bucket(l)], 1)] = make_int2(t, kWholeTile);
      continue;
    }
    const int segment = shape.segment_chunks * chunk, n_chunks = shape.prefix_chunks();
    const int j = atomicAdd(&splits, 1);
    const int first_segment = atomicAdd(&segments, shape.segments);
    const int first_chunk_slot = atomicAdd(&chunks, n_chunks);
    plan.splits[j] =
        SplitTile{t, shape.segments, shape.segment_chunks, first_segment, first_chunk_slot};
    plan.counters[2 * j] = plan.counters[2 * j + 1] = 0;
    for (int s = 0; s < shape.segments; ++s)
      sorted[atomicAdd(&cursor[bucket(min(segment, l - s * segment))], 1)] =
          make_int2(t, split_code(j, s, false));
    for (int c = 0; c < n_chunks; ++c)
      plan.items[first_chunk_slot + c] = make_int2(t, split_code(j, c, true));
  }
  __syncthreads();
  if (threadIdx.x == 0) {
    plan.header[0] = n_prefix + n_tiles - splits + segments;
    plan.header[1] = chunk;
  }
}

}  // namespace

void plan_blend(int width, int height, const int64_t* tile_starts, int64_t min_chunk,
                const BlendPlan& plan, cudaStream_t stream) {
  plan_blend_kernel<<<1, kThreads, 0, stream>>>(static_cast<int>(tile_count(width, height)),
                                                tile_starts, min_chunk, plan);
  check_launch("blend plan");
}

}  // namespace gs3lam::cuda
