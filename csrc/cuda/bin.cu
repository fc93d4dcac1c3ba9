#include <cub/block/block_scan.cuh>
#include <cub/device/device_radix_sort.cuh>
#include <cub/device/device_scan.cuh>

#include "../core/bin.h"
#include "check.cuh"
#include "stages.h"

namespace gs3lam::cuda {

namespace {

constexpr int kThreads = 256;

__device__ Camera image_camera(int width, int height) {
  Camera cam{};
  cam.width = width;
  cam.height = height;
  return cam;
}

// Gaussian i writes its entries at [offsets[i - 1], offsets[i]) in tile
// order, so equal keys stay in Gaussian order through the stable sort.
__global__ void emit_keys_kernel(int64_t n, FootprintInputs in, const int64_t* offsets, int width,
                                 int height, uint64_t* keys, int32_t* ids) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= n || in.radii[i] <= 0) return;
  const Camera cam = image_camera(width, height);
  const Sym2 conic{in.conics[3 * i], in.conics[3 * i + 1], in.conics[3 * i + 2]};
  const Footprint f = footprint(cam, Vec2{in.means2d[2 * i], in.means2d[2 * i + 1]}, conic,
                                in.opacities[i], in.radii[i]);
  // The projection counted the same tiles, so they end exactly at offsets[i].
  int64_t at = i == 0 ? 0 : offsets[i - 1];
  const float depth = in.depths[i];
  for_each_tile(cam, f, [&](int tile) {
    keys[at] = tile_depth_key(static_cast<uint32_t>(tile), depth);
    ids[at] = static_cast<int32_t>(i);
    ++at;
  });
}

// Entry i opens every tile between the previous entry's tile and its own.
__global__ void tile_starts_kernel(int64_t n_isect, int64_t n_tiles, const uint64_t* keys,
                                   int64_t* starts) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= n_isect) return;
  const int64_t tile = static_cast<int64_t>(keys[i] >> 32);
  const int64_t prev = i == 0 ? -1 : static_cast<int64_t>(keys[i - 1] >> 32);
  for (int64_t t = prev + 1; t <= tile; ++t) starts[t] = i;
  if (i == n_isect - 1)
    for (int64_t t = tile + 1; t <= n_tiles; ++t) starts[t] = n_isect;
}

// One block: a counting sort of the tiles on their list length, longest first,
// in kOrderBuckets buckets of equal width (within a bucket the order is
// arbitrary; no pixel depends on it).
constexpr int kOrderThreads = 1024, kOrderBuckets = kOrderThreads;

__global__ void __launch_bounds__(kOrderThreads)
    order_tiles_kernel(int64_t n_tiles, const int64_t* starts, int32_t* order) {
  using Scan = cub::BlockScan<int, kOrderThreads>;
  __shared__ typename Scan::TempStorage scan;
  __shared__ int cursor[kOrderBuckets];
  __shared__ unsigned long long longest;
  if (threadIdx.x == 0) longest = 0;
  cursor[threadIdx.x] = 0;
  __syncthreads();
  unsigned long long mine = 0;
  for (int64_t t = threadIdx.x; t < n_tiles; t += kOrderThreads)
    mine = max(mine, static_cast<unsigned long long>(starts[t + 1] - starts[t]));
  atomicMax(&longest, mine);
  __syncthreads();
  const unsigned long long top = longest;
  const auto bucket = [&](int64_t t) {  // 0 for the longest lists
    const auto length = static_cast<unsigned long long>(starts[t + 1] - starts[t]);
    return top == 0 ? 0 : static_cast<int>((top - length) * (kOrderBuckets - 1) / top);
  };
  for (int64_t t = threadIdx.x; t < n_tiles; t += kOrderThreads) atomicAdd(&cursor[bucket(t)], 1);
  __syncthreads();
  int first = cursor[threadIdx.x];
  Scan(scan).ExclusiveSum(first, first);
  cursor[threadIdx.x] = first;
  __syncthreads();
  for (int64_t t = threadIdx.x; t < n_tiles; t += kOrderThreads)
    order[atomicAdd(&cursor[bucket(t)], 1)] = static_cast<int32_t>(t);
}

int64_t tile_count(int width, int height) {
  return static_cast<int64_t>((width + kTileSize - 1) / kTileSize) *
         ((height + kTileSize - 1) / kTileSize);
}

}  // namespace

size_t scan_temp_bytes(int64_t n) {
  size_t bytes = 0;
  cub::DeviceScan::InclusiveSum(nullptr, bytes, static_cast<const int64_t*>(nullptr),
                                static_cast<int64_t*>(nullptr), n);
  return bytes;
}

void scan_tiles(int64_t n, const int64_t* tiles_touched, int64_t* offsets, void* temp,
                size_t temp_bytes, cudaStream_t stream) {
  if (n == 0) return;
  cub::DeviceScan::InclusiveSum(temp, temp_bytes, tiles_touched, offsets, n, stream);
  check_launch("prefix sum");
}

void emit_keys(int64_t n, const FootprintInputs& in, const int64_t* offsets, int width, int height,
               uint64_t* keys, int32_t* ids, cudaStream_t stream) {
  if (n == 0) return;
  emit_keys_kernel<<<blocks_for(n, kThreads), kThreads, 0, stream>>>(n, in, offsets, width, height,
                                                                     keys, ids);
  check_launch("key emission");
}

// Depth bits (32) plus as many bits as the largest tile id needs.
int sort_end_bit(int width, int height) {
  int bits = 0;
  while ((int64_t{1} << bits) < tile_count(width, height)) ++bits;
  return 32 + bits;
}

size_t sort_temp_bytes(int64_t n_isect, int width, int height) {
  size_t bytes = 0;
  cub::DeviceRadixSort::SortPairs(
      nullptr, bytes, static_cast<const uint64_t*>(nullptr), static_cast<uint64_t*>(nullptr),
      static_cast<const int32_t*>(nullptr), static_cast<int32_t*>(nullptr), n_isect, 0,
      sort_end_bit(width, height));
  return bytes;
}

void sort_keys(int64_t n_isect, int width, int height, const uint64_t* keys_in, uint64_t* keys_out,
               const int32_t* ids_in, int32_t* ids_out, void* temp, size_t temp_bytes,
               cudaStream_t stream) {
  if (n_isect == 0) return;
  cub::DeviceRadixSort::SortPairs(temp, temp_bytes, keys_in, keys_out, ids_in, ids_out, n_isect, 0,
                                  sort_end_bit(width, height), stream);
  check_launch("radix sort");
}

void tile_starts(int64_t n_isect, int width, int height, const uint64_t* sorted_keys,
                 int64_t* starts, cudaStream_t stream) {
  const int64_t n_tiles = tile_count(width, height);
  if (n_isect == 0) {
    cudaMemsetAsync(starts, 0, sizeof(int64_t) * (n_tiles + 1), stream);
    check_launch("tile ranges");
    return;
  }
  tile_starts_kernel<<<blocks_for(n_isect, kThreads), kThreads, 0, stream>>>(n_isect, n_tiles,
                                                                             sorted_keys, starts);
  check_launch("tile ranges");
}

void order_tiles(int width, int height, const int64_t* tile_starts, int32_t* tile_order,
                 cudaStream_t stream) {
  order_tiles_kernel<<<1, kOrderThreads, 0, stream>>>(tile_count(width, height), tile_starts,
                                                      tile_order);
  check_launch("tile order");
}

}  // namespace gs3lam::cuda
