// CUDA implementations of the rasterizer stages: the same arithmetic as
// csrc/cpu (csrc/core), scheduled as kernels. Every pointer is device memory
// allocated by the caller (torch); every launch goes to `stream`.
#pragma once

#include <cuda_runtime.h>

#include <cstdint>

#include "../core/stage_io.h"  // the stage input/output structs are shared
#include "blend_plan.cuh"

namespace gs3lam::cuda {

// The camera is read on the device from viewmat [4, 4] and K [3, 3], so no
// host copy (and no sync) is needed.
struct DeviceCamera {
  const float* viewmat;
  const float* K;
  int width, height;
  float near_plane, far_plane;
};

// What the projection checks besides the camera: the inputs of the blend,
// which cannot be culled when they are not finite.
struct AppearanceInputs {
  const float* colors;      // [N, 3]
  const float* features;    // [N, C]
  int n_features;           // C
  const float* background;  // [3]
};

// What the projection reports to binning, in one 16-byte block of device
// memory that the host reads in one transfer: the InputStatus bits
// (core/stage_io.h; set, never cleared, by the kernels), the Gaussians that
// touch a tile (they rank first in the depth order, so tile emission need
// not visit the rest) and the intersection count (the sum of tiles_touched),
// summed in the kernel so that the host need not wait for the depth sort to
// learn them.
struct ProjectionReport {
  int32_t status;
  int32_t visible;
  int64_t intersections;
};
static_assert(sizeof(ProjectionReport) == 16, "two int64 on the Python side");

// What the blends read of a Gaussian that touches a tile, in one 32-byte
// sector (they take the Gaussians in tile order, where separate arrays would
// cost a scattered sector each; BlendInputs::records), and tile emission when
// it walks a footprint again (core/bin.h footprint; TileBox).
struct alignas(16) FootprintRecord {
  float4 mean_conic;     // mean2d x, y, conic a, b
  float4 conic_opacity;  // conic c, opacity, radius (int bits), depth
};

// What tile emission reads of a Gaussian that touches a tile, written by the
// projection as it counts the tiles: the footprint's pixel box (inclusive;
// core/bin.h Footprint), for the warps each entry reaches, and the tiles as a
// set over the box's tile rect (core/bin.h TileSet, bit (ty - y0) * width +
// (tx - x0)); 0 when the rect has more than 64 tiles, whose footprint emission
// walks again from the FootprintRecord.
struct alignas(16) TileBox {
  uint64_t tiles;
  uint16_t px0, px1, py0, py1;  // images are at most 32768 pixels across
};

// What the projection writes for binning as it goes (saving passes over the
// Gaussians): the depth sort's keys [N], the depth's bits (kCulledDepthKey,
// after every depth, for a Gaussian that touches no tile), and ids [N] = 0,
// 1, ..., N - 1; and, for the Gaussians that touch a tile only, footprints
// [N] (FootprintRecord) and boxes [N] (TileBox).
struct BinningInputs {
  uint32_t* keys;
  int32_t* ids;
  FootprintRecord* footprints;
  TileBox* boxes;
};
constexpr uint32_t kCulledDepthKey = 0xffffffffu;

// report: zeroed, then written by the kernel.
void project_forward(const GaussianInputs& g, const AppearanceInputs& appearance,
                     const DeviceCamera& cam, const ProjectOutputs& out,
                     const BinningInputs& binning, ProjectionReport* report, cudaStream_t stream);

// The Gaussians by depth (stable, so equal depths stay in index order; culled
// ones last) into depth_order [N], and offsets [N]: the inclusive prefix sum
// of their tiles_touched in that order. keys, ids: the projection's
// BinningInputs (left as they are); keys_sorted: [N] scratch.
// temp: scratch of presort_temp_bytes(n) bytes. Queues the work and returns.
// capacity -1: the projection's report is copied to the host before the
// sort, for read_report (the call's one sync), which waits for the
// projection only: the host sizes the binning's buffers while the GPU sorts.
// capacity >= 0: no copy; a count above the capacity sets
// kIntersectionOverflow in the report.
size_t presort_temp_bytes(int64_t n);
void presort(int64_t n, const int64_t* tiles_touched, int64_t capacity, ProjectionReport* report,
             const uint32_t* keys, uint32_t* keys_sorted, const int32_t* ids, int32_t* depth_order,
             int64_t* offsets, void* temp, size_t temp_bytes, cudaStream_t stream);

// Waits for the report that the last presort without a capacity, on this host
// thread and the current device, copied, and returns it; std::logic_error when
// no such presort was queued since the last read.
struct PresortReport {
  int64_t n_isect;
  int32_t status;
  int32_t visible;
};
PresortReport read_report();

// The two buffer pairs of a call's entries, [n_isect] each: tile emission
// writes keys[0] and ids[0], and the tile sort moves them between the pairs.
struct EntryBuffers {
  uint32_t* keys[2];
  int32_t* ids[2];
};

// After it: every (tile, Gaussian) entry emitted in depth order, stably
// sorted by tile into the pair bin_entries returns the index of: ids, and keys
// (tile id << kReachBits | the warps the entry reaches, warp_layout.cuh: the
// blend's BlendInputs::entry_keys); and tile_starts [n_tiles + 1]. temp:
// scratch of tile_sort_temp_bytes() bytes.
// device_count: null when n_isect is the intersection count; else n_isect is a
// capacity and *device_count the count (ProjectionReport::intersections, on the
// device): the entries past it are unused, those past the capacity dropped.
// n: the depth ranks to emit the entries of, the visible count
// (ProjectionReport::visible) or, where the host has not read it, all N.
size_t tile_sort_temp_bytes(int64_t n_isect, int width, int height);
int bin_entries(int64_t n, const FootprintRecord* footprints, const TileBox* boxes,
                const int32_t* depth_order, const int64_t* offsets, int width, int height,
                int64_t n_isect, const int64_t* device_count, EntryBuffers entries, void* temp,
                size_t temp_bytes, int64_t* tile_starts, cudaStream_t stream);

// The forward blend's work (blend_plan.cuh) from tile_starts, into a plan
// buffer of blend_plan_layout(n_tiles).words int32: the blocks and what each
// does, the longest lists split into segments of at most 4 chunks of at least
// min_chunk entries (rounded up to a multiple of 256, at most 65536), and
// tile_order, the tiles by decreasing list length (the order the backward
// takes them in, so that the longest start first and the kernel does not end
// on one started late).
void plan_blend(int width, int height, const int64_t* tile_starts, int64_t min_chunk,
                const BlendPlan& plan, cudaStream_t stream);

// Floats of the forward blend's scratch (BlendPlan::prefix_T and partials).
size_t blend_scratch_floats(int n_features);
void blend_forward(int width, int height, const BlendInputs& in, const BlendPlan& plan,
                   const BlendOutputs& out, cudaStream_t stream);

// Gradient outputs must be zeroed by the caller (atomics accumulate into them).
void blend_backward(int width, int height, const BlendInputs& in, const float* transmittance,
                    const int32_t* n_contrib, const BlendGradients& up,
                    const BlendInputGradients& out, cudaStream_t stream);

// out.viewmat must be zeroed by the caller (per-block partial sums are added).
void project_backward(const GaussianInputs& g, const DeviceCamera& cam, const int32_t* radii,
                      const ProjectGradients& up, const ProjectInputGradients& out,
                      cudaStream_t stream);

}  // namespace gs3lam::cuda
