#include <thrust/iterator/permutation_iterator.h>

#include <cub/device/device_radix_sort.cuh>
#include <cub/device/device_scan.cuh>
#include <stdexcept>
#include <type_traits>

#include "../core/bin.h"
#include "check.cuh"
#include "stages.h"
#include "warp_layout.cuh"

// Binning in two sorts, as on the CPU: the Gaussians by depth once (N keys of
// 32 bits, before the host sync), then the tile entries, emitted in that
// order, by tile id alone with a stable sort (on the key's tile bits; its low
// bits say which warps the entry reaches, warp_layout.cuh). Each tile's list is
// then front to back, equal depths in Gaussian order, without sorting n_isect
// 64-bit keys.

namespace gs3lam::cuda {

namespace {

constexpr int kThreads = 256;

__device__ Camera image_camera(int width, int height) {
  Camera cam{};
  cam.width = width;
  cam.height = height;
  return cam;
}

// A call given a capacity (>= 0): a count above it is an error of the call.
__global__ void overflow_kernel(int64_t capacity, ProjectionReport* report) {
  if (report->intersections > capacity) report->status |= kIntersectionOverflow;
}

// The key of a slot that holds no entry: tile id n_tiles, which sorts after
// every tile and opens none.
__device__ uint32_t unused_key(int64_t n_tiles) {
  return static_cast<uint32_t>(n_tiles) << kReachBits;
}

// A warp's entries are one run of slots (its lanes hold consecutive depth
// ranks), staged in shared memory when they fit so that they reach global
// memory in whole sectors: each lane's own slots are a few words apart from
// its neighbours', which would make every store touch a dozen sectors.
constexpr int kWarpStagedSlots = 512;

// Row `bit / width` of a tile set (bit < 64, width <= 64) from 1 / width: the
// quotient of bit + 0.5 lies at least 1 / 128 from an integer, far beyond the
// rounding of the float reciprocal and product.
__device__ __forceinline__ int set_row(int bit, float inv_width) {
  return static_cast<int>((static_cast<float>(bit) + 0.5f) * inv_width);
}

// The Gaussian at depth rank j < n writes its entries at [offsets[j - 1],
// offsets[j]), so the entries are in depth order before the tile sort; none at
// or past capacity (a call whose count exceeds it fails, see overflow_kernel).
// n: the ranks that may touch a tile (culled Gaussians rank last). The tiles
// come from the projection's tile set, or for a box of more than 64 tiles from
// walking the footprint again.
__global__ void __launch_bounds__(kThreads)
    emit_entries_kernel(int64_t n, const FootprintRecord* footprints, const TileBox* boxes,
                        const int32_t* depth_order, const int64_t* offsets, int width, int height,
                        int64_t capacity, uint32_t* keys, int32_t* ids) {
  __shared__ uint32_t staged_keys[kThreads / 32][kWarpStagedSlots];
  __shared__ int32_t staged_ids[kThreads / 32][kWarpStagedSlots];
  const int64_t j = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  const int lane = threadIdx.x % 32, warp = threadIdx.x / 32;
  const int64_t first_rank = j - lane;
  if (first_rank >= n) return;  // the whole warp
  const int64_t begin = j < n && j > 0 ? offsets[j - 1] : 0;
  const int64_t stop = j < n ? offsets[j] : 0;
  // The warp's slots: [run_begin, run_end), those below the capacity written.
  const int64_t run_begin = __shfl_sync(0xffffffffu, begin, 0);
  const int last_lane = static_cast<int>(n - 1 - first_rank < 31 ? n - 1 - first_rank : 31);
  const int64_t run_end = min(__shfl_sync(0xffffffffu, stop, last_lane), capacity);
  const bool staged = run_end - run_begin <= kWarpStagedSlots;  // warp-uniform
  const auto put = [&](int64_t slot, uint32_t key, int32_t id) {
    if (staged) {
      staged_keys[warp][slot - run_begin] = key;
      staged_ids[warp][slot - run_begin] = id;
    } else {
      keys[slot] = key;
      ids[slot] = id;
    }
  };
  int64_t at = begin;
  const int64_t end = min(stop, capacity);
  // No slot to fill: a Gaussian that touches no tile or whose slots lie past the
  // capacity. Decided on the coalesced offsets, before any of its attributes are read.
  if (at < end) {
    const int32_t i = depth_order[j];
    const TileBox box = boxes[i];
    const Camera cam = image_camera(width, height);
    const int tiles_x = cam.tiles_x();
    const auto entry = [&](int tx, int ty) {
      put(at,
          static_cast<uint32_t>(ty * tiles_x + tx) << kReachBits |
              warps_reached(box.px0, box.px1, box.py0, box.py1, tx, ty),
          i);
    };
    if (box.tiles != 0) {
      const int x0 = box.px0 / kTileSize, y0 = box.py0 / kTileSize;
      const int set_width = box.px1 / kTileSize - x0 + 1;
      const float inv_width = 1.0f / static_cast<float>(set_width);
      for (uint64_t bits = box.tiles; bits != 0u && at < end; bits &= bits - 1u, ++at) {
        const int bit = __ffsll(static_cast<long long>(bits)) - 1;
        const int row = set_row(bit, inv_width);
        entry(x0 + bit - row * set_width, y0 + row);
      }
    } else {
      const FootprintRecord r = footprints[i];
      const Footprint f = footprint(cam, Vec2{r.mean_conic.x, r.mean_conic.y},
                                    Sym2{r.mean_conic.z, r.mean_conic.w, r.conic_opacity.x},
                                    r.conic_opacity.y, __float_as_int(r.conic_opacity.z));
      for_each_tile_xy(f, [&](int tx, int ty) {
        if (at < end) entry(tx, ty);
        ++at;
      });
    }
    // The projection counted these tiles (the set's bits, or a walk with the
    // same unfused arithmetic), so they fill [offsets[j - 1], offsets[j])
    // exactly. Should the two ever disagree, a tile would be lost or listed
    // empty, but no slot is written twice or left with the garbage that sends
    // the tile ranges astray.
    for (const uint32_t unused = unused_key(tile_count(width, height)); at < end; ++at)
      put(at, unused, 0);
  }
  if (!staged) return;
  __syncwarp();
  for (int64_t s = lane; s < run_end - run_begin; s += 32) {
    keys[run_begin + s] = staged_keys[warp][s];
    ids[run_begin + s] = staged_ids[warp][s];
  }
}

// The slots past the intersection count of a call given a capacity.
__global__ void unused_entries_kernel(int64_t capacity, const int64_t* count, int64_t n_tiles,
                                      uint32_t* keys, int32_t* ids) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= capacity || i < *count) return;
  keys[i] = unused_key(n_tiles);
  ids[i] = 0;
}

// Entry i opens every tile between the previous entry's tile and its own (up
// to tile n_tiles, the end, for the unused slots of a capacity).
__global__ void tile_starts_kernel(int64_t n_isect, int64_t n_tiles, const uint32_t* keys,
                                   int64_t* starts) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  if (i >= n_isect) return;
  const int64_t tile = keys[i] >> kReachBits;  // <= n_tiles, the unused slots' id
  const int64_t prev = i == 0 ? -1 : static_cast<int64_t>(keys[i - 1] >> kReachBits);
  for (int64_t t = prev + 1; t <= tile; ++t) starts[t] = i;
  if (i == n_isect - 1)
    for (int64_t t = tile + 1; t <= n_tiles; ++t) starts[t] = n_isect;
}

// The key bits the tile sort orders on: ids 0 to n_tiles, the unused-slot id
// included, above the reach bits.
int tile_bits(int width, int height) {
  int bits = 1;  // one at least: a sort over no bits is not a sort CUB promises
  while ((int64_t{1} << bits) <= tile_count(width, height)) ++bits;
  return bits;
}

// Tiles touched by the Gaussian at depth rank j.
auto ranked_counts(const int64_t* tiles_touched, const int32_t* depth_order) {
  return thrust::make_permutation_iterator(tiles_touched, depth_order);
}

}  // namespace

size_t presort_temp_bytes(int64_t n) {
  size_t sort_bytes = 0, scan_bytes = 0;
  cub::DeviceRadixSort::SortPairs(
      nullptr, sort_bytes, static_cast<const uint32_t*>(nullptr), static_cast<uint32_t*>(nullptr),
      static_cast<const int32_t*>(nullptr), static_cast<int32_t*>(nullptr), n);
  cub::DeviceScan::InclusiveSum(
      nullptr, scan_bytes,
      ranked_counts(static_cast<const int64_t*>(nullptr), static_cast<const int32_t*>(nullptr)),
      static_cast<int64_t*>(nullptr), n);
  return sort_bytes > scan_bytes ? sort_bytes : scan_bytes;
}

// Pinned host memory for the report and an event marking its copy, one pair
// per host thread and device (kept for the life of the process).
struct ReportReadback {
  ProjectionReport* host = nullptr;
  cudaEvent_t copied = nullptr;
  bool pending = false;  // a copy queued and not yet read
};

ReportReadback& report_readback() {
  constexpr int kMaxDevices = 64;
  thread_local ReportReadback slots[kMaxDevices];
  int device = 0;
  cudaGetDevice(&device);
  if (device < 0 || device >= kMaxDevices) throw std::runtime_error("gs3lam: CUDA device index");
  ReportReadback& r = slots[device];
  if (r.host == nullptr) {
    void* host = nullptr;
    check_call(cudaMallocHost(&host, sizeof(ProjectionReport)), "pinned report");
    const cudaError_t err = cudaEventCreateWithFlags(&r.copied, cudaEventDisableTiming);
    if (err != cudaSuccess) cudaFreeHost(host);
    check_call(err, "report event");
    r.host = static_cast<ProjectionReport*>(host);
  }
  return r;
}

void presort(int64_t n, const int64_t* tiles_touched, int64_t capacity, ProjectionReport* report,
             const uint32_t* keys, uint32_t* keys_sorted, const int32_t* ids, int32_t* depth_order,
             int64_t* offsets, void* temp, size_t temp_bytes, cudaStream_t stream) {
  if (capacity < 0) {  // queued first: the host waits for the projection, not the sort
    ReportReadback& readback = report_readback();
    check_call(cudaMemcpyAsync(readback.host, report, sizeof(ProjectionReport),
                               cudaMemcpyDeviceToHost, stream),
               "intersection count");
    check_call(cudaEventRecord(readback.copied, stream), "intersection count");
    readback.pending = true;
  }
  if (n > 0) {
    check_call(cub::DeviceRadixSort::SortPairs(temp, temp_bytes, keys, keys_sorted, ids,
                                               depth_order, n, 0, 32, stream),
               "depth sort");
    check_launch("depth sort");
    check_call(cub::DeviceScan::InclusiveSum(
                   temp, temp_bytes, ranked_counts(tiles_touched, depth_order), offsets, n, stream),
               "prefix sum");
    check_launch("prefix sum");
  }
  if (capacity >= 0) {  // the caller reads the report later, if at all
    overflow_kernel<<<1, 1, 0, stream>>>(capacity, report);
    check_launch("intersection count");
  }
}

PresortReport read_report() {
  ReportReadback& readback = report_readback();
  if (!readback.pending)
    throw std::logic_error("gs3lam: read_report without a presort (no capacity) to read");
  check_call(cudaEventSynchronize(readback.copied), "intersection count");
  readback.pending = false;
  return {readback.host->intersections, readback.host->status, readback.host->visible};
}

size_t tile_sort_temp_bytes(int64_t n_isect, int width, int height) {
  size_t bytes = 0;
  cub::DoubleBuffer<uint32_t> keys(nullptr, nullptr);
  cub::DoubleBuffer<int32_t> ids(nullptr, nullptr);
  cub::DeviceRadixSort::SortPairs(nullptr, bytes, keys, ids, n_isect, kReachBits,
                                  kReachBits + tile_bits(width, height));
  return bytes;
}

int bin_entries(int64_t n, const FootprintRecord* footprints, const TileBox* boxes,
                const int32_t* depth_order, const int64_t* offsets, int width, int height,
                int64_t n_isect, const int64_t* device_count, EntryBuffers entries, void* temp,
                size_t temp_bytes, int64_t* starts, cudaStream_t stream) {
  const int64_t n_tiles = tile_count(width, height);
  if (n_isect == 0) {
    cudaMemsetAsync(starts, 0, sizeof(int64_t) * (n_tiles + 1), stream);
    check_launch("tile ranges");
    return 0;
  }
  uint32_t* keys = entries.keys[0];
  int32_t* ids = entries.ids[0];
  if (n > 0) {  // none with room for some (a capacity): every slot is unused
    emit_entries_kernel<<<blocks_for(n, kThreads), kThreads, 0, stream>>>(
        n, footprints, boxes, depth_order, offsets, width, height, n_isect, keys, ids);
    check_launch("tile entries");
  }
  if (device_count != nullptr) {
    unused_entries_kernel<<<blocks_for(n_isect, kThreads), kThreads, 0, stream>>>(
        n_isect, device_count, n_tiles, keys, ids);
    check_launch("unused entries");
  }
  // Sorted between the two pairs, with no copy of them in CUB's storage.
  cub::DoubleBuffer<uint32_t> key_pair(keys, entries.keys[1]);
  cub::DoubleBuffer<int32_t> id_pair(ids, entries.ids[1]);
  check_call(
      cub::DeviceRadixSort::SortPairs(temp, temp_bytes, key_pair, id_pair, n_isect, kReachBits,
                                      kReachBits + tile_bits(width, height), stream),
      "tile sort");
  check_launch("tile sort");
  tile_starts_kernel<<<blocks_for(n_isect, kThreads), kThreads, 0, stream>>>(
      n_isect, n_tiles, key_pair.Current(), starts);
  check_launch("tile ranges");
  return key_pair.selector;
}

}  // namespace gs3lam::cuda
