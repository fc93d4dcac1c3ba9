#include <cub/block/block_reduce.cuh>

#include "../core/bin.h"
#include "../core/project.h"
#include "check.cuh"
#include "stages.h"

namespace gs3lam::cuda {

namespace {

constexpr int kThreads = 256;

__device__ Camera load_camera(const DeviceCamera& c) {
  return make_camera(c.viewmat, c.K, c.width, c.height, c.near_plane, c.far_plane);
}

__device__ int32_t camera_status(const DeviceCamera& c) {
  bool view_ok =
      c.viewmat[12] == 0.f && c.viewmat[13] == 0.f && c.viewmat[14] == 0.f && c.viewmat[15] == 1.f;
  for (int i = 0; i < 16; ++i) view_ok = view_ok && isfinite(c.viewmat[i]);
  bool k_ok = c.K[0] > 0.f && c.K[4] > 0.f && c.K[1] == 0.f && c.K[3] == 0.f && c.K[6] == 0.f &&
              c.K[7] == 0.f && c.K[8] == 1.f;
  for (int i = 0; i < 9; ++i) k_ok = k_ok && isfinite(c.K[i]);
  int32_t bad = view_ok ? 0 : kBadViewmat;
  return k_ok ? bad : bad | kBadK;
}

// Gaussian i's appearance; thread 0 also checks the camera and the background.
__device__ int32_t input_status(int64_t i, const GaussianInputs& g, const AppearanceInputs& a,
                                const DeviceCamera& cam) {
  int32_t bad = 0;
  if (i == 0) {
    bad |= camera_status(cam);
    if (!all_finite(a.background, 3)) bad |= kBadBackground;
  }
  if (i < g.n) {
    if (!all_finite(g.opacities + i, 1)) bad |= kBadOpacities;
    if (a.colors && !all_finite(a.colors + 3 * i, 3)) bad |= kBadColors;
    const int64_t c = a.n_features;
    if (a.features && !all_finite(a.features + c * i, c)) bad |= kBadFeatures;
  }
  return bad;
}

// Gaussian i projected (project_store's arithmetic, kept in registers).
__device__ __forceinline__ ProjectedGaussian project_at(const GaussianInputs& g, const Camera& cam,
                                                        int64_t i) {
  return g.isotropic
             ? project_gaussian(cam, g.means + 3 * i, g.quats + 4 * i, g.scales + i, true)
             : project_gaussian(cam, g.means + 3 * i, g.quats + 4 * i, g.scales + 3 * i, false);
}

__global__ void __launch_bounds__(kThreads)
    project_forward_kernel(GaussianInputs g, AppearanceInputs appearance, DeviceCamera dcam,
                           ProjectOutputs out, BinningInputs binning, ProjectionReport* report) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  const int32_t bad = input_status(i, g, appearance, dcam);
  if (bad) atomicOr(&report->status, bad);  // rare: no contention in practice
  unsigned long long touched = 0;
  if (i < g.n) {
    const Camera cam = load_camera(dcam);
    const ProjectedGaussian p = project_at(g, cam, i);
    const float opacity = g.opacities[i];
    const Footprint f = footprint(cam, p.mean2d, p.conic, opacity, p.radius);
    uint64_t tiles = 0u;
    touched = static_cast<unsigned long long>(footprint_tile_mask(cam, f, tiles));
    // stages.project() keeps these; rasterize() reads the records instead.
    if (out.means2d != nullptr) store_mean_conic_depth(p, out, i);
    out.radii[i] = p.radius;
    out.tiles_touched[i] = static_cast<int64_t>(touched);
    binning.keys[i] = touched > 0 ? depth_key_bits(p.depth) : kCulledDepthKey;
    binning.ids[i] = static_cast<int32_t>(i);
    if (touched > 0) {
      binning.footprints[i] = {make_float4(p.mean2d.x, p.mean2d.y, p.conic.a, p.conic.b),
                               make_float4(p.conic.c, opacity, __int_as_float(p.radius), p.depth)};
      const auto pixel = [](float v) { return static_cast<uint16_t>(v); };
      binning.boxes[i] = {tiles, pixel(f.px0), pixel(f.px1), pixel(f.py0), pixel(f.py1)};
    }
  }
  // The visible Gaussians and the intersections: one atomic each per block.
  const int visible = __syncthreads_count(touched > 0);
  using Sum = cub::BlockReduce<unsigned long long, kThreads>;
  __shared__ typename Sum::TempStorage sum;
  const unsigned long long block_total = Sum(sum).Sum(touched);
  if (threadIdx.x == 0 && block_total != 0) {
    atomicAdd(&report->visible, visible);
    atomicAdd(reinterpret_cast<unsigned long long*>(&report->intersections), block_total);
  }
}

// Per-Gaussian input gradients, and the pose gradient reduced in the block
// (warp shuffles, then shared memory) before one atomicAdd per entry.
__global__ void project_backward_kernel(GaussianInputs g, DeviceCamera dcam, const int32_t* radii,
                                        ProjectGradients up, ProjectInputGradients out) {
  const int64_t i = static_cast<int64_t>(blockIdx.x) * blockDim.x + threadIdx.x;
  float pose[12];
  for (int k = 0; k < 12; ++k) pose[k] = 0.f;
  if (i < g.n) project_backward_one(g, load_camera(dcam), radii, up, out, i, pose);
  __shared__ float partial[kThreads / 32][12];
  const int lane = threadIdx.x % 32, warp = threadIdx.x / 32;
  for (int k = 0; k < 12; ++k) {
    const float s = warp_sum(pose[k]);
    if (lane == 0) partial[warp][k] = s;
  }
  __syncthreads();
  if (threadIdx.x < 12) {
    float s = 0.f;
    for (int w = 0; w < kThreads / 32; ++w) s += partial[w][threadIdx.x];
    atomicAdd(out.viewmat + threadIdx.x, s);
  }
}

}  // namespace

void project_forward(const GaussianInputs& g, const AppearanceInputs& appearance,
                     const DeviceCamera& cam, const ProjectOutputs& out,
                     const BinningInputs& binning, ProjectionReport* report, cudaStream_t stream) {
  cudaMemsetAsync(report, 0, sizeof(ProjectionReport), stream);
  // At least one block, so the camera is checked even for N = 0.
  const int blocks = g.n > 0 ? blocks_for(g.n, kThreads) : 1;
  project_forward_kernel<<<blocks, kThreads, 0, stream>>>(g, appearance, cam, out, binning, report);
  check_launch("projection");
}

void project_backward(const GaussianInputs& g, const DeviceCamera& cam, const int32_t* radii,
                      const ProjectGradients& up, const ProjectInputGradients& out,
                      cudaStream_t stream) {
  if (g.n == 0) return;
  project_backward_kernel<<<blocks_for(g.n, kThreads), kThreads, 0, stream>>>(g, cam, radii, up,
                                                                              out);
  check_launch("projection backward");
}

}  // namespace gs3lam::cuda
