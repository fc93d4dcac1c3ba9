#include "../core/blend.h"
#include "blend_common.cuh"
#include "blend_plan.cuh"
#include "check.cuh"

namespace gs3lam::cuda {

namespace {

static_assert(kPlanPixels == kBlockPixels, "the plan's slots hold a value per thread");
static_assert(kChunkGranule % batch_size<0>() == 0 && kChunkGranule % batch_size<64>() == 0,
              "a chunk starts at a batch start");

// A call whose inputs or intersection capacity failed (BlendInputs::status):
// NaN outputs, no contributors.
__device__ void write_failed_pixel(int width, const PixelOfTile& pix, const BlendOutputs& out,
                                   int n_features, int f_offset, int f_count) {
  const float nan = __int_as_float(0x7fc00000);
  const int64_t p = static_cast<int64_t>(pix.py) * width + pix.px;
  if (f_offset == 0) {
    for (int c = 0; c < 3; ++c) out.color[3 * p + c] = nan;
    out.depth[p] = nan;
    out.transmittance[p] = nan;
    out.alpha[p] = nan;
    out.n_contrib[p] = 0;
  }
  for (int c = 0; c < f_count; ++c)
    out.features[static_cast<int64_t>(n_features) * p + f_offset + c] = nan;
}

// What a block of the forward blend does (blend_plan.cuh): blend a whole tile,
// a segment of a split one, or the transmittance of a chunk.
enum class Work { kIdle, kWhole, kSegment, kPrefix };

struct BlendWork {
  Work kind;
  int32_t tile, split, index;  // split tile, and its segment or chunk
  int64_t tile_start;
  int64_t first, end;  // list entries [first, end)
  int64_t chunk;       // the running transmittance restarts every `chunk` entries (0: never)
};

__device__ BlendWork blend_work(const BlendPlan& plan, const int64_t* tile_starts) {
  BlendWork w{};
  if (static_cast<int>(blockIdx.x) >= plan.header[0]) return w;  // Work::kIdle
  const int2 item = plan.items[blockIdx.x];
  w.tile = item.x;
  w.tile_start = tile_starts[item.x];
  const int64_t tile_end = tile_starts[item.x + 1];
  if (item.y == kWholeTile) {
    w.kind = Work::kWhole;
    w.first = w.tile_start;
    w.end = tile_end;
    return w;
  }
  w.split = item.y >> kSplitShift;
  w.index = (item.y >> 1) & ((1 << (kSplitShift - 1)) - 1);
  w.chunk = plan.header[1];
  const bool prefix = item.y & 1;
  w.kind = prefix ? Work::kPrefix : Work::kSegment;
  const int64_t span = prefix ? w.chunk : w.chunk * plan.splits[w.split].segment_chunks;
  w.first = w.tile_start + w.index * span;
  w.end = min(w.first + span, tile_end);
  return w;
}

// Alpha of staged entry k at pixel (px, py): one definition for every kind of
// block, so that prefix and segment blocks agree to the bit.
template <int NC>
__device__ __forceinline__ float staged_alpha(const Batch<NC>& b, int k, float px, float py) {
  const float4 g = b.geom[k];
  const float2 g2 = b.geom2[k];
  return gaussian_alpha(g2.y, gaussian_power(Sym2{g.z, g.w, g2.x}, px - g.x, py - g.y)).alpha;
}

// A prefix block: the product of (1 - alpha) over its chunk for each pixel,
// as a segment block walking it computes it, down to below kTransmittanceMin
// at most. Then it counts itself done for the segments waiting on it.
template <int NC>
__device__ void blend_prefix(int width, int height, const BlendInputs& in, const BlendPlan& plan,
                             const BlendWork& work, Batch<NC>& batch) {
  constexpr int kBatch = batch_size<NC>();
  const PixelOfTile pix = pixel_of_tile(width, height, work.tile);
  const float px = static_cast<float>(pix.px), py = static_cast<float>(pix.py);
  const int warp = threadIdx.x / 32;
  float T = 1.0f;
  bool done = !pix.inside;
  for (int64_t first = work.first; first < work.end; first += kBatch) {
    if (__syncthreads_count(done) == kBlockPixels) break;
    const int count = static_cast<int>(min(static_cast<int64_t>(kBatch), work.end - first));
    stage_batch<NC, kBatch, false>(in, first, count, 0, 0, batch);
    __syncthreads();
    for (int word = 0; 32 * word < count && !done; ++word) {
      for (uint32_t todo = batch.reach[warp][word]; todo != 0u && !done; todo &= todo - 1u) {
        const int k = 32 * word + __ffs(todo) - 1;
        const float alpha = staged_alpha(batch, k, px, py);
        if (alpha == 0.0f) continue;
        T = T * (1.0f - alpha);
        done = T < kTransmittanceMin;
      }
    }
  }
  const SplitTile& split = plan.splits[work.split];
  plan.prefix_T[static_cast<int64_t>(split.first_chunk + work.index) * kBlockPixels + threadIdx.x] =
      T;
  __threadfence();
  __syncthreads();
  if (threadIdx.x == 0) atomicAdd(&plan.counters[2 * work.split], 1);
}

// A segment block past the first: waits for the tile's prefix blocks (earlier
// in the grid, so running or done: blocks start in grid order, as CUB's
// single-pass scans also assume), then returns T in front of its segment.
__device__ float transmittance_before(const BlendPlan& plan, const BlendWork& work) {
  const SplitTile& split = plan.splits[work.split];
  if (threadIdx.x == 0) {
    const int prefixes = (split.segments - 1) * split.segment_chunks;
    while (atomicAdd(&plan.counters[2 * work.split], 0) < prefixes) __nanosleep(256);
    __threadfence();
  }
  __syncthreads();
  float T = 1.0f;
  const float* chunk_T = plan.prefix_T + static_cast<int64_t>(split.first_chunk) * kBlockPixels;
  for (int c = 0; c < work.index * split.segment_chunks; ++c)
    T = T * __ldcg(chunk_T + c * kBlockPixels + threadIdx.x);
  return T;
}

template <int NC>
struct PixelResult {
  float acc[4 + NC];  // colour, depth, features
  float T;
  int32_t last;
};

template <int NC>
__device__ void write_pixel(int width, const PixelOfTile& pix, const BlendInputs& in,
                            const BlendOutputs& out, const PixelResult<NC>& r, int f_offset,
                            int f_count, bool write_base) {
  if (!pix.inside) return;
  const int64_t p = static_cast<int64_t>(pix.py) * width + pix.px;
  if (write_base) {
    for (int c = 0; c < 3; ++c) out.color[3 * p + c] = r.acc[c] + r.T * in.background[c];
    out.depth[p] = r.acc[3];
    out.transmittance[p] = r.T;
    out.alpha[p] = 1.0f - r.T;
    out.n_contrib[p] = r.last;
  }
  float* f = out.features + static_cast<int64_t>(in.n_features) * p + f_offset;
  if (whole_vectors<NC>(out.features, in.n_features, f_offset, f_count)) {
#pragma unroll
    for (int q = 0; q < NC / 4; ++q)
      reinterpret_cast<float4*>(f)[q] =
          make_float4(r.acc[4 + 4 * q], r.acc[5 + 4 * q], r.acc[6 + 4 * q], r.acc[7 + 4 * q]);
  } else {
#pragma unroll
    for (int c = 0; c < NC; ++c)
      if (c < f_count) f[c] = r.acc[4 + c];
  }
}

// A segment block's result goes to its slot; the tile's last segment block to
// finish sums the slots in segment order into `r` and returns true. T of a
// pixel is that of the last segment it reached (-1 marks one it did not).
template <int NC>
__device__ bool merge_segments(const BlendPlan& plan, const BlendWork& work, bool reached,
                               PixelResult<NC>& r) {
  constexpr int kRows = partial_rows(NC);
  const SplitTile& split = plan.splits[work.split];
  float* slot = plan.partials + (static_cast<int64_t>(split.first_segment) * kRows) * kBlockPixels +
                threadIdx.x;
  float* mine = slot + static_cast<int64_t>(work.index) * kRows * kBlockPixels;
#pragma unroll
  for (int c = 0; c < 4 + NC; ++c) mine[c * kBlockPixels] = r.acc[c];
  mine[(4 + NC) * kBlockPixels] = reached ? r.T : -1.0f;
  mine[(5 + NC) * kBlockPixels] = __int_as_float(r.last);
  __threadfence();
  __shared__ bool last_one;
  __syncthreads();
  if (threadIdx.x == 0)
    last_one = atomicAdd(&plan.counters[2 * work.split + 1], 1) == split.segments - 1;
  __syncthreads();
  if (!last_one) return false;
  __threadfence();
  // Channel by channel, summed in segment order.
  const int64_t stride = static_cast<int64_t>(kRows) * kBlockPixels;
#pragma unroll
  for (int c = 0; c < 4 + NC; ++c) {
    float sum = 0.0f;
#pragma unroll 1
    for (int s = 0; s < split.segments; ++s) sum += __ldcg(slot + s * stride + c * kBlockPixels);
    r.acc[c] = sum;
  }
  r.T = 1.0f;
  r.last = 0;
#pragma unroll 1
  for (int s = 0; s < split.segments; ++s) {
    const float T = __ldcg(slot + s * stride + (4 + NC) * kBlockPixels);
    if (T >= 0.0f) r.T = T;
    r.last = max(r.last, __float_as_int(__ldcg(slot + s * stride + (5 + NC) * kBlockPixels)));
  }
  __syncthreads();
  if (threadIdx.x == 0)  // ready for the next channel pass
    plan.counters[2 * work.split] = plan.counters[2 * work.split + 1] = 0;
  return true;
}

// Blends list entries [work.first, work.end) into each pixel of the block's
// tile, front to back; kSplit: a segment of a split tile (T restarts every
// chunk, from T_enter; see blend_plan.cuh), else a whole tile (T_enter 1).
template <int NC, bool kSplit>
__device__ void blend_entries(const BlendInputs& in, const BlendWork& work, const PixelOfTile& pix,
                              float T_enter, int f_offset, int f_count, Batch<NC>& batch,
                              PixelResult<NC>& r) {
  constexpr int kBatch = batch_size<NC>();
  // 32-bit offsets from work.first (n_contrib is 32-bit too): fewer registers.
  const int length = static_cast<int>(work.end - work.first);
  const int offset = static_cast<int>(work.first - work.tile_start);
  const int chunk = static_cast<int>(work.chunk);
  const float px = static_cast<float>(pix.px), py = static_cast<float>(pix.py);
  const int warp = threadIdx.x / 32;
  r.last = 0;
#pragma unroll
  for (int c = 0; c < 4 + NC; ++c) r.acc[c] = 0.0f;
  // The product over the current chunk (what a prefix block computes); T is
  // T_enter * T_chunk, T_enter the product of the chunks before.
  float T_chunk = 1.0f;
  bool done = !pix.inside || T_enter < kTransmittanceMin;
  for (int at = 0; at < length; at += kBatch) {
    // Also the barrier before the batch is overwritten.
    if (__syncthreads_count(done) == kBlockPixels) break;
    if (kSplit && at > 0 && at % chunk == 0) {
      T_enter = T_enter * T_chunk;
      T_chunk = 1.0f;
    }
    const int count = min(kBatch, length - at);
    stage_batch<NC>(in, work.first + at, count, f_offset, f_count, batch);
    __syncthreads();
    const int32_t base = offset + at;
    // The entries that may reach this warp's pixels, 32 at a time, front to back.
    for (int word = 0; 32 * word < count && !done; ++word) {
      for (uint32_t todo = batch.reach[warp][word]; todo != 0u && !done; todo &= todo - 1u) {
        const int k = 32 * word + __ffs(todo) - 1;
        const float alpha = staged_alpha(batch, k, px, py);
        if (alpha == 0.0f) continue;
        const float next_chunk_T = T_chunk * (1.0f - alpha);
        const float next_T = kSplit ? T_enter * next_chunk_T : next_chunk_T;
        if (next_T < kTransmittanceMin) {
          done = true;
          break;
        }
        const float w = alpha * (kSplit ? T_enter * T_chunk : T_chunk);
#pragma unroll
        for (int q = 0; q < Batch<NC>::kVecs; ++q) {
          const float4 v = batch.ch[k][q];
          r.acc[4 * q] += w * v.x;
          r.acc[4 * q + 1] += w * v.y;
          r.acc[4 * q + 2] += w * v.z;
          r.acc[4 * q + 3] += w * v.w;
        }
        T_chunk = next_chunk_T;
        r.last = base + k + 1;
      }
    }
  }
  r.T = kSplit ? T_enter * T_chunk : T_chunk;
}

// One block per work item, one thread per pixel; the list's Gaussians are
// staged in shared memory batch by batch, and each warp walks those that can
// reach its pixels front to back.
// The blocks an SM the kernel had when it blended whole tiles only (4 up to 16
// channels, 3 at 32, 2 at 64): the segment paths would otherwise take
// registers the whole-tile loop does not need.
template <int NC>
__global__ void __launch_bounds__(kBlockPixels, NC >= 64 ? 2 : (NC >= 32 ? 3 : 4))
    blend_forward_kernel(int width, int height, BlendInputs in, BlendOutputs out, BlendPlan plan,
                         int f_offset, int f_count, bool write_base) {
  __shared__ Batch<NC> batch;
  const BlendWork work = blend_work(plan, in.tile_starts);
  if (work.kind == Work::kIdle) return;
  const PixelOfTile pix = pixel_of_tile(width, height, work.tile);
  if (in.status != nullptr && *in.status != 0) {  // the same word for the whole grid
    const bool writes =
        work.kind == Work::kWhole || (work.kind == Work::kSegment && work.index == 0);
    if (writes && pix.inside) write_failed_pixel(width, pix, out, in.n_features, f_offset, f_count);
    return;
  }
  PixelResult<NC> r;
  if (work.kind == Work::kWhole) {
    blend_entries<NC, false>(in, work, pix, 1.0f, f_offset, f_count, batch, r);
  } else if (work.kind == Work::kPrefix) {
    blend_prefix<NC>(width, height, in, plan, work, batch);
    return;
  } else {
    const float T_enter = work.index > 0 ? transmittance_before(plan, work) : 1.0f;
    blend_entries<NC, true>(in, work, pix, T_enter, f_offset, f_count, batch, r);
    // The work item read again rather than kept live through the walk: ptxas
    // spills more (at every NC) when it is.
    if (!merge_segments<NC>(plan, blend_work(plan, in.tile_starts), T_enter >= kTransmittanceMin,
                            r))
      return;
  }
  write_pixel<NC>(width, pix, in, out, r, f_offset, f_count, write_base);
}

}  // namespace

size_t blend_scratch_floats(int n_features) {
  int rows = 0;  // the widest pass's
  dispatch_channels(n_features < kMaxChannelsPerPass ? n_features : kMaxChannelsPerPass,
                    [&](auto nc) { rows = partial_rows(decltype(nc)::value); });
  return static_cast<size_t>(kMaxPrefixChunks + kMaxSegments * rows) * kBlockPixels;
}

void blend_forward(int width, int height, const BlendInputs& in, const BlendPlan& plan,
                   const BlendOutputs& out, cudaStream_t stream) {
  const auto blocks = static_cast<unsigned>(blend_plan_max_items(tile_count(width, height)));
  const int C = in.n_features;
  // Channel passes; the first also writes colour, depth and transmittance.
  for (int f_offset = 0; f_offset == 0 || f_offset < C; f_offset += kMaxChannelsPerPass) {
    const int f_count = C - f_offset < kMaxChannelsPerPass ? C - f_offset : kMaxChannelsPerPass;
    dispatch_channels(f_count, [&](auto nc) {
      blend_forward_kernel<decltype(nc)::value><<<blocks, kBlockPixels, 0, stream>>>(
          width, height, in, out, plan, f_offset, f_count, f_offset == 0);
    });
    check_launch("blending");
  }
}

}  // namespace gs3lam::cuda
